"""Batch jobs: submit points to Slurm, ask their state, collect their Results.

Write, execute, parse stay three steps sharing only the run directory:

``submit``   prepares each point's run directory exactly as ``run_scene`` does
             (runs.start_run_dir: same hash-named folder, scene.json, run.json;
             then the deck and meshes), renders one batch script (a job array
             for several points), ``sbatch``-es it and records the job id in
             ``run.json`` (status "submitted") and ``job.json``.
``status``   asks Slurm what became of the jobs of uncollected run directories.
``collect``  turns a finished job's directory into the same Result files a local
             run writes (runs.log_to_result on the engine log plus what the
             batch script recorded in engine_exit.json), status ok or failed
             with the engine's own error line, or with Slurm's reason when
             Slurm ended the job (time limit, cancel, node failure).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from . import deck as deckmod
from .batch import EXIT_FILE, LOG_NAME, SCRIPT_NAME, BatchPoint, launch_command, render_batch_script
from .errors import LghError
from .launch import Execution, now_iso
from .locks import holder
from .logparse import parse_log_file
from .profiles import SlurmProfile
from .result import Result, write_json_atomic
from .runs import finished_ok, log_to_result, refuse_if_submitted, start_run_dir
from .slurm import JobState, Slurm
from .sweep import MANIFEST_NAME, Outcome, Point, Sweep, refresh_summary, write_summary

JOB_FILE = "job.json"


@dataclass
class Submission:
    """What ``submit`` did (or, for a dry run, would do)."""

    script: str  # the batch script's text
    script_path: Path | None  # where it was written (None: dry run, or nothing to submit)
    job_id: str | None  # Slurm's job id (array job id for several points)
    outcomes: list[Outcome]  # one per point: submitted, or ok + skipped
    sweep_dir: Path | None  # the sweep folder (several points), else None


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def submit(points: list[Point], profile: SlurmProfile, profile_name: str, *, out: Path,
           dry_run: bool = False, force: bool = False, slurm: Slurm | None = None) -> Submission:
    """Submit ``points`` as one Slurm job (one point) or one job array (several).

    Points that finished ok are skipped unless ``force``; a point whose run
    directory still waits for an uncollected job is refused (LghError) unless
    ``force``.  ``dry_run`` renders the script and writes nothing.
    """
    out = Path(out)
    sweep = Sweep(points, out) if len(points) > 1 else None
    outcomes, todo = [], []
    for point in points:
        run_dir, case_hash = point.locate(out)
        meta = _read_json(run_dir / "run.json") or {}
        if not force:
            refuse_if_submitted(run_dir, case_hash)
        if not force and finished_ok(run_dir, case_hash):
            outcomes.append(Outcome(point.label, point.params, run_dir, "ok", wall_s=meta.get("wall_s"),
                                    skipped=True))
            continue
        outcome = Outcome(point.label, point.params, run_dir, "submitted")
        outcomes.append(outcome)
        todo.append((point, run_dir, case_hash, outcome))
    log_dir = sweep.dir if sweep is not None else (todo[0][1] if todo else out)
    if not todo:
        if sweep is not None and not dry_run:  # the summary still says where every point is
            sweep.write_manifest()
            write_summary(outcomes, sweep.dir)
        return Submission("", None, None, outcomes, sweep.dir if sweep else None)
    batch_points = [BatchPoint(run_dir, p.np, launch_command(profile, p.np)) for p, run_dir, _, _ in todo]
    scene_name = points[0].scene.name
    script = render_batch_script(profile, profile_name, batch_points, scene_name=scene_name,
                                 log_dir=log_dir, array=sweep is not None)
    if dry_run:
        return Submission(script, None, None, outcomes, sweep.dir if sweep else None)

    slurm = slurm or Slurm()
    slurm.require("sbatch")  # before anything is written
    # Write: every run directory first (as run_scene would), then the script.
    metas = []
    for (point, run_dir, case_hash, _), bp in zip(todo, batch_points):
        _, _, meta = start_run_dir(point.scene, point.settings, out, status="submitting",
                                   extra={"scheduler": "slurm", "profile": profile_name})
        deckmod.render_deck(point.scene, case_hash).write(run_dir)
        metas.append(meta)
    log_dir.mkdir(parents=True, exist_ok=True)
    script_path = log_dir / SCRIPT_NAME
    script_path.write_text(script)
    if sweep is not None:
        sweep.write_manifest({"script": str(script_path), "profile": profile_name})
    try:
        job_id = slurm.submit(script_path)
    except LghError as err:
        for meta in metas:
            meta.update(status="failed", error=f"not submitted: {err}", finished=now_iso())
            write_json_atomic(meta, Path(meta["run_dir"]) / "run.json")
        raise
    submitted = now_iso()
    for k, ((point, run_dir, case_hash, outcome), bp, meta) in enumerate(zip(todo, batch_points, metas)):
        jid = f"{job_id}_{k}" if sweep is not None else job_id
        slurm_out = log_dir / (f"slurm-{job_id}_{k}.out" if sweep is not None else f"slurm-{job_id}.out")
        job = {"scheduler": "slurm", "job_id": jid, "array_job_id": job_id if sweep else None,
               "array_task": k if sweep else None, "submitted": submitted, "script": str(script_path),
               "output": str(slurm_out), "np": bp.np, "command": list(bp.command),
               "profile": profile_name, "profile_settings": profile.model_dump(mode="json"),
               "expect_discharge": point.scene.measure.outlet is not None}
        write_json_atomic(job, run_dir / JOB_FILE)
        meta.update(status="submitted", job_id=jid, submitted=submitted, workers=bp.np)
        write_json_atomic(meta, run_dir / "run.json")
        outcome.job_id = jid
    if sweep is not None:
        write_summary(outcomes, sweep.dir)
    return Submission(script, script_path, job_id, outcomes, sweep.dir if sweep else None)


# ------------------------------------------------------------------ status / collect
def find_run_dirs(path: Path) -> list[Path]:
    """Run directories under ``path``: itself, a sweep's points, or its children with run.json."""
    path = Path(path)
    if (path / "run.json").is_file():
        return [path]
    if (path / MANIFEST_NAME).is_file():
        return [Path(r["run_dir"]) for r in json.loads((path / MANIFEST_NAME).read_text())["points"]]
    if path.is_dir():
        dirs = sorted(d for d in path.iterdir() if (d / "run.json").is_file())
        if dirs:
            return dirs
    raise LghError(f"{path}: no run directory (run.json) or sweep (sweep.json) here")


@dataclass
class JobRow:
    """One run directory's state: its run.json status and, for a batch job, Slurm's word."""

    run_dir: Path
    status: str  # run.json status: submitted, ok, failed, running, ...; interrupted: running, held by no process
    job_id: str | None
    slurm_state: str | None  # Slurm's state (the last one seen, once collected); None for local runs
    error: str | None = None
    reason: str | None = None


def _pending_jobs(run_dirs: list[Path]) -> dict[Path, tuple[dict, dict]]:
    """Run directories whose run.json says submitted: their (meta, job) records."""
    out = {}
    for d in run_dirs:
        meta, job = _read_json(d / "run.json"), _read_json(d / JOB_FILE)
        if meta and job and meta.get("status") == "submitted":
            out[d] = (meta, job)
    return out


def status(path: Path, *, slurm: Slurm | None = None) -> list[JobRow]:
    """State of every run directory under ``path``; asks Slurm only about uncollected jobs."""
    run_dirs = find_run_dirs(path)
    pending = _pending_jobs(run_dirs)
    states = (slurm or Slurm()).query([job["job_id"] for _, job in pending.values()]) if pending else {}
    rows = []
    for d in run_dirs:
        meta = _read_json(d / "run.json") or {}
        if d in pending:
            st = states[pending[d][1]["job_id"]]
            if st.state == "UNKNOWN" and (d / EXIT_FILE).is_file():
                word = "ENDED"  # Slurm forgot it, but the script finished: collect will parse it
            else:
                word = st.state
            rows.append(JobRow(d, "submitted", st.job_id, word, reason=st.reason))
        elif meta.get("status") == "running" and not meta.get("scheduler"):
            # a local run: its lgh holds the run directory's claim while it runs
            who = holder(d)
            if who:
                rows.append(JobRow(d, "running", None, None, reason=who))
            else:
                rows.append(JobRow(d, "interrupted", None, None,
                                   error="no process runs it: its lgh ended before the run finished "
                                         "(killed?); a rerun runs it again"))
        else:
            rows.append(JobRow(d, meta.get("status", "?"), meta.get("job_id"), meta.get("slurm_state"),
                               meta.get("error")))
    return rows


def collect_run(run_dir: Path, state: JobState) -> Result | None:
    """Result of a finished batch job's run directory (written there), or None while it runs."""
    run_dir = Path(run_dir)
    meta = _read_json(run_dir / "run.json")
    job = _read_json(run_dir / JOB_FILE)
    if meta is None or job is None:
        raise LghError(f"{run_dir}: not a submitted run (no run.json or {JOB_FILE})")
    if state.active:
        return None
    record = _read_json(run_dir / EXIT_FILE)  # written by the script once the engine ended
    ex = Execution(
        command=list(job.get("command", [])),
        host=(record or {}).get("host") or state.nodes or "unknown",
        started=(record or {}).get("started") or job.get("submitted", ""),
        finished=(record or {}).get("finished") or now_iso(),
        wall_s=record["wall_ns"] / 1e9 if record else (state.elapsed_s or 0.0),
        exit_code=record["exit_code"] if record else state.exit_code,
        timed_out=state.state == "TIMEOUT",
        signal=None,
    )
    log_path = run_dir / LOG_NAME
    log = parse_log_file(log_path) if log_path.exists() else None
    meta.update(workers=job.get("np"), job_id=state.job_id)
    result = log_to_result(log, ex, meta, meta.get("timestep"), expect_done=True,
                           expect_discharge=bool(job.get("expect_discharge")),
                           screen=run_dir / "screen.txt")
    # The engine's own ERROR line says most; otherwise Slurm's word on why the job ended.
    if log is None or log.error_line is None:
        if state.state == "TIMEOUT":
            result.meta["error"] = (f"timed out after {ex.wall_s:.0f} s: Slurm job {state.job_id} "
                                    "reached its time limit (killed)")
        elif state.finished and state.state not in ("COMPLETED", "FAILED"):
            why = f" ({state.reason})" if state.reason else ""
            result.meta["error"] = (f"Slurm job {state.job_id} ended {state.state}{why} "
                                    "before the engine finished")
        elif record is None and state.state == "UNKNOWN":
            result.meta["error"] = (f"Slurm no longer knows job {state.job_id} and the batch script "
                                    f"left no {EXIT_FILE}: killed before the engine ended, or never started")
        elif record is None:
            result.meta["error"] = (f"missing output: the batch script left no {EXIT_FILE} "
                                    f"(see {job.get('output')})")
    result.meta["status"] = "ok" if result.meta["error"] is None else "failed"
    result.meta.update(slurm_state=state.state, collected=now_iso())
    result.write(run_dir)
    return result


def collect(path: Path, *, slurm: Slurm | None = None) -> tuple[list[JobRow], Path | None]:
    """Collect every finished, uncollected batch job under ``path``.

    Returns one row per run directory (status now ok/failed, or still
    submitted with Slurm's state) and, for a sweep folder, the path of its
    refreshed sweep.csv.
    """
    path = Path(path)
    run_dirs = find_run_dirs(path)
    pending = _pending_jobs(run_dirs)
    states = (slurm or Slurm()).query([job["job_id"] for _, job in pending.values()]) if pending else {}
    rows = []
    for d in run_dirs:
        if d in pending:
            st = states[pending[d][1]["job_id"]]
            res = collect_run(d, st)
            if res is None:
                rows.append(JobRow(d, "submitted", st.job_id, st.state, reason=st.reason))
            else:
                rows.append(JobRow(d, res.meta["status"], st.job_id, st.state, res.meta.get("error")))
        else:
            meta = _read_json(d / "run.json") or {}
            rows.append(JobRow(d, meta.get("status", "?"), meta.get("job_id"), meta.get("slurm_state"),
                               meta.get("error")))
    summary = refresh_summary(path)[0] if (path / MANIFEST_NAME).is_file() else None
    return rows, summary

