"""Run a scene (or a user's own deck) and turn what the engine wrote into a Result.

Write, execute, parse are three steps sharing only the run directory.  A run
directory is named ``<scene>-<engine>-<hash>``, the hash covering the resolved
scene and the engine settings, so an identical rerun is found and skipped.
``run.json`` is written first with status "running" and last with the final
status, so a killed session never leaves a run that looks finished.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
from pathlib import Path

import pandas as pd

from . import deck as deckmod
from .errors import LghError
from .launch import Execution, execute, liggghts_command, liggghts_version, now_iso
from .locks import claimed
from .logparse import LogData, parse_log_file
from .progress import Progress, last_thermo_step
from .result import THERMO_COLUMNS, Result, empty_frame, write_json_atomic
from .scene import Scene

LOG_NAME = "log.liggghts"

#: LIGGGHTS warnings that our own decks cause on purpose, and why each is harmless; they
#: stay in the engine's log but are not a run's ``warnings`` (which ``lgh run`` prints
#: and the study reports list): every run of every deck printed the first one
DECK_WARNINGS = {
    "Changing thermo_temp compute object":
        "the deck's 'compute_modify thermo_temp dynamic yes', so that thermo's ke follows "
        "the particles inserted and removed; LIGGGHTS calls modifying that compute "
        "deprecated, which changes nothing in the values",
}


def liggghts_settings(np: int) -> dict:
    """Engine settings of a LIGGGHTS run on ``np`` ranks (part of the run's hash)."""
    return {"engine": "liggghts", "np": int(np)}


def reference_settings(threads: int = 1, strategy: str = "owner") -> dict:
    """Engine settings of a reference-solver run (part of the run's hash)."""
    return {"engine": "reference", "threads": int(threads), "strategy": strategy}


def engine_settings(engine: str, *, np: int = 1, threads: int = 1, strategy: str = "owner") -> dict:
    """The settings of a run of ``engine`` that :func:`run_scene` hashes (np for LIGGGHTS,
    threads and strategy for the reference solver)."""
    if engine == "liggghts":
        return liggghts_settings(np)
    if engine == "reference":
        return reference_settings(threads, strategy)
    raise LghError(f"unknown engine '{engine}': use liggghts or reference")


def run_dir_for(scene: Scene, engine_settings: dict, out: Path) -> tuple[Path, str]:
    h = scene.case_hash(engine_settings)
    return Path(out) / f"{scene.name}-{engine_settings['engine']}-{h}", h


def finished_ok(run_dir: Path, case_hash: str) -> bool:
    """True when ``run_dir`` holds a finished, successful run of ``case_hash``."""
    try:
        meta = json.loads((Path(run_dir) / "run.json").read_text())
    except (OSError, ValueError):
        return False
    return meta.get("status") == "ok" and meta.get("case_hash") == case_hash


def refuse_if_submitted(run_dir: Path, case_hash: str) -> None:
    """LghError when ``run_dir`` waits for an uncollected Slurm job of ``case_hash`` (its job
    writes there, on a node, holding no claim here: running it again would wipe its files)."""
    try:
        meta = json.loads((Path(run_dir) / "run.json").read_text())
    except (OSError, ValueError):
        return
    if meta.get("status") == "submitted" and meta.get("case_hash") == case_hash:
        raise LghError(f"{run_dir}: already submitted as Slurm job {meta.get('job_id')} and not "
                       f"collected: run 'lgh collect {run_dir}' (or rerun with --force)")


def _fresh_dir(run_dir: Path) -> None:
    if run_dir.exists():
        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True)


def start_run_dir(scene: Scene, settings: dict, out: Path, *, status: str = "running",
                  extra: dict | None = None) -> tuple[Path, str, dict]:
    """Create the (fresh) run directory of ``scene`` + ``settings``: scene.json, then run.json.

    Returns (run_dir, case_hash, meta).  Every way of running a scene (here, a
    local sweep, a Slurm batch job) starts its directory through this function,
    so the same scene and settings always give the same directory and files.
    """
    run_dir, case_hash = run_dir_for(scene, settings, out)
    _fresh_dir(run_dir)
    write_json_atomic(scene.resolved(), run_dir / "scene.json")
    meta = {"engine": settings["engine"], "case_hash": case_hash, "scene": scene.name,
            "run_dir": str(run_dir), "status": status, "started": now_iso(),
            "timestep": scene.timestep, "settings": settings, **(extra or {})}
    write_json_atomic(meta, run_dir / "run.json")
    return run_dir, case_hash, meta


def reused_line(meta: dict) -> str:
    """What a command says of a run it found finished ok and did not run again
    (``meta['skipped']``, :func:`run_scene`): its figures are from when it ran."""
    return (f"already finished ok, not run again (--force reruns): {meta.get('run_dir')}, "
            f"started {meta.get('started')}")


def run_scene(scene: Scene, engine: str = "liggghts", *, out: Path = Path("runs"), np: int = 1,
              threads: int = 1, strategy: str = "owner", force: bool = False,
              timeout: float | None = None, progress: bool | None = None,
              mpi_args: tuple[str, ...] = (), side_by_side: int = 1) -> Result:
    """Run ``scene`` on ``engine`` ("liggghts" or "reference"); returns its Result.

    The Result is also written to the run directory (``result.meta['run_dir']``).
    A previous ok run with the same hash is returned unchanged unless ``force``.
    ``mpi_args`` go to mpirun when ``np > 1`` (hostfile, binding: see
    wrapper.profiles); like the host, they are not part of the run's hash.
    ``side_by_side`` > 1 records in run.json that the run shared the machine with
    that many runs in all (``lgh compare --jobs``): its speed is no measurement.
    """
    settings = engine_settings(engine, np=np, threads=threads, strategy=strategy)
    run_dir, case_hash = run_dir_for(scene, settings, out)
    with claimed(run_dir, what="this run"):  # no second process wipes it while it runs
        if not force:
            refuse_if_submitted(run_dir, case_hash)
            if finished_ok(run_dir, case_hash):
                res = Result.read(run_dir)
                res.meta["skipped"] = True
                return res
        extra = {"mpi_args": list(mpi_args)} if mpi_args else {}
        if side_by_side > 1:
            extra["side_by_side"] = int(side_by_side)
        return _run_scene_here(scene, engine, settings, out, np=np, threads=threads,
                               strategy=strategy, timeout=timeout, progress=progress,
                               mpi_args=mpi_args, extra=extra)


def _run_scene_here(scene: Scene, engine: str, settings: dict, out: Path, *, np: int, threads: int,
                    strategy: str, timeout: float | None, progress: bool | None,
                    mpi_args: tuple[str, ...], extra: dict) -> Result:
    if engine == "reference":
        # numba import only when needed, and before run.json says running: an interrupt
        # during it leaves no directory that claims to run
        from reference_solver.runner import run_reference
    run_dir, case_hash, meta = start_run_dir(scene, settings, out, extra=extra or None)
    try:
        if engine == "reference":
            result = run_reference(scene, run_dir, threads=threads, strategy=strategy,
                                   meta=meta, progress=progress)
        else:
            deck = deckmod.render_deck(scene, case_hash)
            deck.write(run_dir)
            result = _run_liggghts(run_dir, deckmod.DECK_NAME, np=np, timeout=timeout, meta=meta,
                                   dt=scene.timestep, planned_steps=deck.planned_steps,
                                   progress=progress, expect_done=True,
                                   expect_discharge=scene.measure.outlet is not None,
                                   mpi_args=mpi_args)
        # inside the try: an interrupt while the finished run's tables are written (run.json
        # last) left it "running" for good
        result.write(run_dir)
    except KeyboardInterrupt:
        # one that came before the engine's own handling of it (writing the deck, the
        # solver's set-up) or after it (writing the tables): as the engines' handlers do
        mark_failed(run_dir, "interrupted by the user", meta=dict(meta, exit_code=1))
        raise
    return result


def mark_failed(run_dir: Path, error: str, *, meta: dict | None = None) -> bool:
    """Record as failed, with ``error``, a run whose run.json still says "running" when
    whatever ran it has ended without recording it (interrupted before or after its engine,
    or its process killed); ``meta`` adds to what run.json holds.  True when it wrote;
    a run that recorded its own end is left as it is."""
    path = Path(run_dir) / "run.json"
    try:
        now = json.loads(path.read_text())
    except (OSError, ValueError):
        return False
    if now.get("status") != "running":
        return False
    write_json_atomic({**now, **(meta or {}), "status": "failed", "error": error,
                       "finished": now_iso()}, path)
    return True


def run_deck(deck_path: Path, *, out: Path = Path("runs"), np: int = 1, force: bool = False,
             timeout: float | None = None, progress: bool | None = None) -> Result:
    """Copy a user's deck folder into a run directory, run it there, parse our tables."""
    deck_path = Path(deck_path).resolve()
    if not deck_path.is_file():
        raise LghError(f"{deck_path}: no such deck")
    src = deck_path.parent
    digest = hashlib.sha256()
    for f in sorted(p for p in src.rglob("*") if p.is_file()):
        if f.stat().st_size < 50_000_000:
            digest.update(str(f.relative_to(src)).encode())
            digest.update(f.read_bytes())
    digest.update(json.dumps({"engine": "liggghts", "np": np}).encode())
    case_hash = digest.hexdigest()[:12]
    name = re.sub(r"[^A-Za-z0-9_]+", "_", deck_path.stem.removeprefix("in."))[:40] or "deck"
    run_dir = Path(out) / f"{name}-liggghts-{case_hash}"
    with claimed(run_dir, what="this run"):
        if not force and finished_ok(run_dir, case_hash):
            res = Result.read(run_dir)
            res.meta["skipped"] = True
            return res
        return _run_deck_here(deck_path, run_dir, case_hash, name, np=np, timeout=timeout,
                              progress=progress)


def _run_deck_here(deck_path: Path, run_dir: Path, case_hash: str, name: str, *, np: int,
                   timeout: float | None, progress: bool | None) -> Result:
    src = deck_path.parent
    if run_dir.exists():
        shutil.rmtree(run_dir)
    shutil.copytree(src, run_dir, ignore=shutil.ignore_patterns("log.*", "*.vtk", "post"))
    for sub in ("post",):
        (run_dir / sub).mkdir(exist_ok=True)
    text = deck_path.read_text(errors="replace")
    dt = _deck_timestep(text)
    meta = {"engine": "liggghts", "case_hash": case_hash, "scene": name, "run_dir": str(run_dir),
            "deck": str(deck_path), "status": "running", "started": now_iso(), "timestep": dt,
            "settings": {"engine": "liggghts", "np": np}}
    write_json_atomic(meta, run_dir / "run.json")
    try:
        result = _run_liggghts(run_dir, deck_path.name, np=np, timeout=timeout, meta=meta, dt=dt,
                               planned_steps=_deck_planned_steps(text), progress=progress,
                               expect_done=False, expect_discharge=False)
        result.write(run_dir)
    except KeyboardInterrupt:  # as _run_scene_here
        mark_failed(run_dir, "interrupted by the user", meta=dict(meta, exit_code=1))
        raise
    return result


def _deck_timestep(text: str) -> float | None:
    m = re.findall(r"^\s*timestep\s+([0-9.eE+-]+)\s*$", text, flags=re.M)
    try:
        return float(m[-1]) if m else None
    except ValueError:
        return None


def _deck_planned_steps(text: str) -> int:
    return sum(int(n) for n in re.findall(r"^\s*run\s+(\d+)", text, flags=re.M))


def _run_liggghts(run_dir: Path, deck_name: str, *, np: int, timeout: float | None, meta: dict,
                  dt: float | None, planned_steps: int, progress: bool | None,
                  expect_done: bool, expect_discharge: bool,
                  mpi_args: tuple[str, ...] = ()) -> Result:
    command = liggghts_command(deck_name, np=np, log=LOG_NAME, mpi_args=tuple(mpi_args))
    meta.update(engine_version=liggghts_version(), workers=np, command=command)
    bar = Progress(f"liggghts -np {np}", planned_steps, dt or 0.0, enabled=progress)
    log_path = run_dir / LOG_NAME
    try:
        ex = execute(command, run_dir, timeout=timeout,
                     poll=lambda: bar.update(last_thermo_step(log_path)))
    finally:
        bar.close()
    log = parse_log_file(log_path) if log_path.exists() else None
    result = log_to_result(log, ex, meta, dt, expect_done=expect_done,
                           expect_discharge=expect_discharge, screen=run_dir / "screen.txt")
    cores = os.cpu_count() or 1
    if np > cores:
        # as the reference solver says of threads (reference_solver.runner)
        result.meta.setdefault("warnings", []).append(
            f"{np} ranks on {cores} cores: the ranks share cores (mpirun --oversubscribe), "
            f"so no speedup beyond {cores}x is possible")
    if ex.interrupted:
        result.write(run_dir)
        raise KeyboardInterrupt
    return result


def _screen_error(screen: Path) -> str | None:
    try:
        lines = screen.read_text(errors="replace").splitlines()
    except OSError:
        return None
    for line in lines:
        if line.startswith("ERROR"):
            return line.strip()
    for line in lines:  # a launcher's own complaint, e.g. 'mpirun: Error: unknown option "-x"'
        if re.match(r"^[\w./-]+: (error|Error|ERROR)\b", line):
            return line.strip()
    for line in reversed(lines):
        if line.strip():
            return line.strip()
    return None


def log_to_result(log: LogData | None, ex: Execution, meta: dict, dt: float | None, *,
                  expect_done: bool, expect_discharge: bool, screen: Path) -> Result:
    """Combine the parsed log and the execution record into a Result (status + tables)."""
    meta = dict(meta)
    meta.update(host=ex.host, started=ex.started, finished=ex.finished, wall_s=ex.wall_s,
                exit_code=ex.exit_code, command=" ".join(ex.command))
    thermo = empty_frame(THERMO_COLUMNS)
    discharge = empty_frame(["time", "mass_out", "count_out"])
    timings = empty_frame(["phase", "seconds", "fraction"])
    error = None
    if log is not None:
        meta["engine_version"] = log.version or meta.get("engine_version")
        meta["warnings"] = sorted({w for w in log.warnings
                                   if not any(k in w for k in DECK_WARNINGS)})
        runs = log.runs
        meta["loop_s"] = float(runs["loop_s"].sum()) if len(runs) else 0.0
        meta["steps"] = int(runs["steps"].sum()) if len(runs) else 0
        for col, key in (("neighbor_list_builds", "neighbor_builds"), ("dangerous_builds", "dangerous_builds")):
            if col in runs and len(runs):
                meta[key] = int(pd.to_numeric(runs[col], errors="coerce").fillna(0).sum())
        meta["variables"] = {k: v for k, v in log.variables.items()}
        if len(runs) and runs["procs"].max() > 1 and runs["atoms_per_rank_max"].notna().any():
            # the MPI load balance of the longest run (LIGGGHTS' Nlocal line at its end)
            r = runs.loc[runs["loop_s"].idxmax()]
            meta["atoms_per_rank"] = {"procs": int(r.procs), "atoms": int(r.atoms),
                                      "max": float(r.atoms_per_rank_max),
                                      "min": float(r.atoms_per_rank_min)}
        thermo = _tidy_thermo(log.thermo, dt)
        timings = log.timings()
        if "mass_out" in thermo:
            discharge = thermo[["time", "mass_out", "count_out"]].reset_index(drop=True)
        error = log.error_line
    if error is None:
        if ex.timed_out:
            error = f"timed out after {ex.wall_s:.0f} s (killed)"
        elif ex.interrupted:
            error = "interrupted by the user (killed)"
        elif ex.signal:
            error = f"engine killed by {ex.signal}"
        elif ex.exit_code != 0:
            error = f"exit code {ex.exit_code}: {_screen_error(screen) or 'no message'}"
        elif log is None:
            error = "missing output: the engine wrote no log"
        elif expect_done and not _has_done_marker(screen):
            error = "missing output: the deck did not reach its end (no LGH_DONE)"
        elif len(thermo) == 0:
            error = "missing output: no thermo rows in the log"
        elif expect_discharge and len(discharge) == 0:
            error = "missing output: no discharge data (f_outlet) in the thermo output"
    meta["status"] = "ok" if error is None else "failed"
    meta["error"] = error
    return Result(meta=meta, thermo=thermo, discharge=discharge, timings=timings)


def _has_done_marker(screen: Path) -> bool:
    """Our decks print LGH_DONE as their last act; it reaches the screen output."""
    try:
        return any(line.strip() == "LGH_DONE" for line in screen.read_text(errors="replace").splitlines())
    except OSError:
        return False


def _tidy_thermo(raw: pd.DataFrame, dt: float | None) -> pd.DataFrame:
    """Result-schema thermo: stage, step, time, atoms, ke, then the other columns.

    LIGGGHTS prints the last row of one ``run`` and the first of the next at the
    same step; those duplicates are dropped (the first row, ending the earlier stage, is kept).
    """
    if raw is None or len(raw) == 0:
        return empty_frame(THERMO_COLUMNS)
    df = raw.copy()
    if "stage" not in df:
        df["stage"] = ""
    df["stage"] = df["stage"].fillna("")
    if "time" not in df:
        df["time"] = df["step"] * dt if dt is not None else float("nan")
    # Our decks' columns get the names the reference solver uses: one schema.
    df = df.rename(columns={"c_rke": "rke", "f_outlet[1]": "mass_out", "f_outlet[2]": "count_out"})
    rest = [c for c in df.columns if c not in THERMO_COLUMNS and c != "run_index"]
    cols = [c for c in THERMO_COLUMNS if c in df] + rest
    df = df.drop_duplicates(subset=["step"], keep="first")[cols].reset_index(drop=True)
    return df
