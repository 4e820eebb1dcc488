"""Sweeps: a list of points, each (scene, engine settings) -> one run directory.

A :class:`Point` is a scene plus the engine settings that go into its run
hash (``{"engine": "liggghts", "np": 2}``), plus the parameters it varies
(for the summary).  Its run directory is exactly the one ``run_scene`` uses,
so a point already run by ``lgh run`` (or by another sweep) is found and
skipped.  Builders make point lists (:func:`grid_points` for ranks x seeds);
other studies (scaling, accuracy) build their own lists and reuse
:func:`run_local`, :mod:`wrapper.jobs` (Slurm arrays) and the summary.

A sweep survives failure: a failed point is recorded with its cause and the
rest go on; a rerun skips the points that finished ok; ``sweep.csv``
(point, run_dir, status, error, wall_s, skipped, job_id, then the varied
parameters) is rewritten atomically after every point, so a kill never leaves
a half-written table.  It lives in ``<out>/sweep-<scene>-<hash>/`` beside
``sweep.json``, the manifest listing every point's run directory.
"""
from __future__ import annotations

import hashlib
import itertools
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import pandas as pd

from .errors import Interrupted, LghError
from .launch import now_iso
from .result import write_csv_atomic, write_json_atomic
from .runs import finished_ok, liggghts_settings, mark_failed, run_dir_for, run_scene
from .scene import FillStage, Scene, scene_from_dict

SUMMARY_NAME = "sweep.csv"
MANIFEST_NAME = "sweep.json"
SUMMARY_COLUMNS = ["point", "run_dir", "status", "error", "wall_s", "skipped", "job_id"]


@dataclass(frozen=True)
class Point:
    """One point of a sweep: what runs (scene + engine settings) and what it varies."""

    scene: Scene
    settings: dict  # engine settings, part of the run hash, as run_scene builds them
    params: dict = field(default_factory=dict)  # the varied values, e.g. {"np": 2, "seed": 3}

    @property
    def label(self) -> str:
        return ",".join(f"{k}={v}" for k, v in self.params.items()) or "base"

    @property
    def np(self) -> int:
        return int(self.settings.get("np", 1))

    def locate(self, out: Path) -> tuple[Path, str]:
        """(run directory, case hash) under ``out``: the same as run_scene's."""
        return run_dir_for(self.scene, self.settings, out)


def with_seed(scene: Scene, seed: int) -> Scene:
    """``scene`` with numerics.seed = ``seed``, validated again (a new scene, a new hash)."""
    for i, s in enumerate(scene.stages):
        if isinstance(s, FillStage) and s.seed is not None:
            raise LghError(f"scene '{scene.name}': stages[{i}].seed = {s.seed} overrides numerics.seed, "
                           "so a seed sweep would not change that fill: remove it from the stage")
    data = scene.model_dump(mode="json")
    data["numerics"]["seed"] = int(seed)
    return scene_from_dict(data, source=f"{scene.name} (seed {seed})", source_dir=scene.source_dir)


def grid_points(scene: Scene, *, np: Iterable[int] = (1,), seeds: Iterable[int] | None = None) -> list[Point]:
    """Points for every (seed, np) combination, seeds outermost; LIGGGHTS engine settings."""
    nps = list(dict.fromkeys(int(n) for n in np))
    if not nps or any(n < 1 for n in nps):
        raise LghError(f"np values must be >= 1, got {nps}")
    if seeds is None:
        return [Point(scene, liggghts_settings(n), {"np": n}) for n in nps]
    seed_list = list(dict.fromkeys(int(s) for s in seeds))
    if not seed_list or any(s < 1 for s in seed_list):
        raise LghError(f"seeds must be >= 1, got {seed_list}")
    scenes = {s: with_seed(scene, s) for s in seed_list}
    return [Point(scenes[s], liggghts_settings(n), {"np": n, "seed": s})
            for s, n in itertools.product(seed_list, nps)]


@dataclass
class Outcome:
    """What became of one point (one row of sweep.csv)."""

    label: str
    params: dict
    run_dir: Path
    status: str  # ok, failed, pending (not run yet), submitted (batch job not collected)
    error: str | None = None
    wall_s: float | None = None  # s, engine wall time
    skipped: bool = False  # finished ok before this sweep ran: not run again
    job_id: str | None = None


class Sweep:
    """Points that belong together, their shared folder, manifest and summary."""

    def __init__(self, points: list[Point], out: Path):
        if not points:
            raise LghError("a sweep needs at least one point")
        self.points = list(points)
        self.out = Path(out)
        self.located = [p.locate(self.out) for p in self.points]
        digest = hashlib.sha256(json.dumps([[p.label, h] for p, (_, h) in zip(self.points, self.located)])
                                .encode()).hexdigest()[:12]
        self.dir = self.out / f"sweep-{self.points[0].scene.name}-{digest}"

    def records(self) -> list[dict]:
        return [{"point": p.label, "params": p.params, "settings": p.settings, "run_dir": str(d),
                 "case_hash": h} for p, (d, h) in zip(self.points, self.located)]

    def write_manifest(self, extra: dict | None = None) -> Path:
        path = self.dir / MANIFEST_NAME
        write_json_atomic({"scene": self.points[0].scene.name, "created": now_iso(),
                           "points": self.records(), **(extra or {})}, path)
        return path

    def outcomes_on_disk(self) -> list[Outcome]:
        return [outcome_from_disk(r["point"], r["params"], Path(r["run_dir"]), r["case_hash"])
                for r in self.records()]


def outcome_from_disk(label: str, params: dict, run_dir: Path, case_hash: str | None = None) -> Outcome:
    """The outcome a run directory records (pending when it has no run.json yet)."""
    try:
        meta = json.loads((Path(run_dir) / "run.json").read_text())
    except (OSError, ValueError):
        return Outcome(label, params, Path(run_dir), "pending")
    status = meta.get("status", "pending")
    if case_hash is not None and meta.get("case_hash") != case_hash:
        status = "pending"
    elif status in ("running", "submitting"):
        # A run.json still saying running after its sweep ended: the run was killed.
        status = "pending"
    return Outcome(label, params, Path(run_dir), status, error=meta.get("error"),
                   wall_s=meta.get("wall_s"), job_id=meta.get("job_id"))


def summary_frame(outcomes: list[Outcome]) -> pd.DataFrame:
    """sweep.csv as a frame: SUMMARY_COLUMNS, then one column per varied parameter."""
    param_names = list(dict.fromkeys(k for o in outcomes for k in o.params))
    rows = []
    for o in outcomes:
        row = {"point": o.label, "run_dir": str(o.run_dir), "status": o.status, "error": o.error,
               "wall_s": o.wall_s, "skipped": o.skipped, "job_id": o.job_id}
        row.update({k: o.params.get(k) for k in param_names})
        rows.append(row)
    return pd.DataFrame(rows, columns=SUMMARY_COLUMNS + param_names)


def write_summary(outcomes: list[Outcome], sweep_dir: Path) -> Path:
    """Write ``sweep_dir/sweep.csv`` atomically; returns its path."""
    path = Path(sweep_dir) / SUMMARY_NAME
    write_csv_atomic(summary_frame(outcomes), path)
    return path


def read_manifest(sweep_dir: Path) -> list[dict]:
    try:
        return json.loads((Path(sweep_dir) / MANIFEST_NAME).read_text())["points"]
    except (OSError, ValueError, KeyError):
        raise LghError(f"{sweep_dir}: not a sweep folder (no readable {MANIFEST_NAME})") from None


def refresh_summary(sweep_dir: Path) -> tuple[Path, list[Outcome]]:
    """Rebuild sweep.csv from the run directories a manifest lists (after collect)."""
    outcomes = [outcome_from_disk(r["point"], r["params"], Path(r["run_dir"]), r.get("case_hash"))
                for r in read_manifest(sweep_dir)]
    return write_summary(outcomes, sweep_dir), outcomes


def run_local(sweep: Sweep, *, mpi_args: tuple[str, ...] = (), timeout: float | None = None,
              force: bool = False, progress: bool | None = None,
              on_point: Callable[[int, Outcome], None] | None = None) -> list[Outcome]:
    """Run the sweep's points here, one after another; returns one Outcome per point.

    Points that finished ok are skipped (``skipped``) unless ``force``; a point
    that fails is recorded with its cause and the next one starts; a point
    whose run directory waits for an uncollected batch job is left alone.
    ``sweep.csv`` is rewritten after each point.  KeyboardInterrupt (Ctrl-C,
    or SIGTERM turned into it by the CLI) stops the engine, records the point
    as failed and is raised again, as Interrupted, after the summary is
    written; one that lands between two points records nothing as failed.
    """
    sweep.write_manifest()
    outcomes = sweep.outcomes_on_disk()
    write_summary(outcomes, sweep.dir)
    for i in range(len(sweep.points)):
        try:
            _run_point(sweep, i, outcomes[i], mpi_args=mpi_args, timeout=timeout, force=force,
                       progress=progress)
            write_summary(outcomes, sweep.dir)
            if on_point is not None:
                on_point(i, outcomes[i])
        except Interrupted:  # the point in progress, recorded as failed
            write_summary(outcomes, sweep.dir)
            raise
        except KeyboardInterrupt:
            write_summary(outcomes, sweep.dir)
            # Between two points nothing runs: the finished ones are kept, the rest stay pending.
            raise Interrupted("between two points; the finished points are kept, "
                              "the others stay pending") from None
    return outcomes


def _run_point(sweep: Sweep, i: int, outcome: Outcome, *, mpi_args: tuple[str, ...],
               timeout: float | None, force: bool, progress: bool | None) -> None:
    """Run point ``i`` (or skip it) and record the result in ``outcome``."""
    point, (run_dir, case_hash) = sweep.points[i], sweep.located[i]
    if not force and outcome.status == "submitted":
        outcome.error = (f"submitted to Slurm as job {outcome.job_id}: "
                         f"run 'lgh collect {run_dir}' first (or --force)")
    elif not force and finished_ok(run_dir, case_hash):
        outcome.skipped = True
    else:
        try:
            res = run_scene(point.scene, point.settings["engine"], out=sweep.out, np=point.np,
                            threads=int(point.settings.get("threads", 1)),
                            strategy=point.settings.get("strategy", "owner"),
                            force=force, timeout=timeout, progress=progress, mpi_args=mpi_args)
            outcome.status = res.meta["status"]
            outcome.error = res.meta.get("error")
            outcome.wall_s = res.meta.get("wall_s")
            outcome.skipped = bool(res.meta.get("skipped"))
            outcome.job_id = None
        except KeyboardInterrupt:
            outcome.status, outcome.error = "failed", "interrupted by the user (killed)"
            mark_failed(run_dir, outcome.error)
            raise Interrupted("the run is recorded as failed") from None
        except Exception as err:  # noqa: BLE001 - any cause is recorded; the sweep goes on
            outcome.status = "failed"
            outcome.error = str(err) if isinstance(err, LghError) else f"{type(err).__name__}: {err}"
            mark_failed(run_dir, outcome.error)
