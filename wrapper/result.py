"""The one Result schema that both engines return.

A run directory holds these files; comparisons only ever read them:

``thermo.csv``    stage (str), step (int), time (s), atoms (int), ke (J), plus any
                  further thermo columns the engine printed (lower-cased names).
``discharge.csv`` time (s), mass_out (kg, cumulative), count_out (cumulative).
``timings.csv``   phase (str), seconds (s), fraction (of loop time, 0..1).
``run.json``      metadata: engine, engine_version, command, workers, host,
                  started, finished, wall_s, loop_s, exit_code, status ("ok" or
                  "failed"), error (the engine's own error line or null),
                  case_hash, and engine-specific extras.

Files are written atomically (temporary name, then rename), so a killed run
never leaves a half-written table, and with the permissions any other file the
user makes gets (the umask), as the reports and plots beside them have.
"""
from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

THERMO_COLUMNS = ["stage", "step", "time", "atoms", "ke"]
DISCHARGE_COLUMNS = ["time", "mass_out", "count_out"]
TIMINGS_COLUMNS = ["phase", "seconds", "fraction"]


def empty_frame(columns: list[str]) -> pd.DataFrame:
    return pd.DataFrame({c: pd.Series(dtype="float64") for c in columns})


@dataclass
class Result:
    """Tables and metadata of one engine run (see module docstring for units)."""

    meta: dict
    thermo: pd.DataFrame = field(default_factory=lambda: empty_frame(THERMO_COLUMNS))
    discharge: pd.DataFrame = field(default_factory=lambda: empty_frame(DISCHARGE_COLUMNS))
    timings: pd.DataFrame = field(default_factory=lambda: empty_frame(TIMINGS_COLUMNS))

    @property
    def ok(self) -> bool:
        return self.meta.get("status") == "ok"

    def write(self, run_dir: Path) -> None:
        run_dir = Path(run_dir)
        write_csv_atomic(self.thermo, run_dir / "thermo.csv")
        write_csv_atomic(self.discharge, run_dir / "discharge.csv")
        write_csv_atomic(self.timings, run_dir / "timings.csv")
        write_json_atomic(self.meta, run_dir / "run.json")

    @classmethod
    def read(cls, run_dir: Path) -> "Result":
        run_dir = Path(run_dir)
        meta = json.loads((run_dir / "run.json").read_text())

        def opt(name, cols):
            p = run_dir / name
            return pd.read_csv(p) if p.exists() and p.stat().st_size else empty_frame(cols)

        return cls(
            meta=meta,
            thermo=opt("thermo.csv", THERMO_COLUMNS),
            discharge=opt("discharge.csv", DISCHARGE_COLUMNS),
            timings=opt("timings.csv", TIMINGS_COLUMNS),
        )


def _umask() -> int:
    """This process's umask: from /proc on Linux (reading it there changes nothing), else
    by setting and restoring it."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _atomic_write_text(text: str, path: Path) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        # mkstemp makes the file private (0600): every table and run.json was unreadable to
        # the user's group, on a cluster's shared project directory too
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_csv_atomic(frame: pd.DataFrame, path: Path) -> None:
    _atomic_write_text(frame.to_csv(index=False), path)


def write_json_atomic(data: dict, path: Path) -> None:
    _atomic_write_text(json.dumps(data, indent=2, sort_keys=True, default=str) + "\n", path)
