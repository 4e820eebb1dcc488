"""A particle bed read from a LIGGGHTS text dump, written as a LIGGGHTS data file.

This lets both engines start from the very same state (a settled bed made
once), which is what scaling runs, benchmarks and like-for-like discharge
comparisons need.  The bed keeps positions, radii and velocities; contact
history is not carried (both engines start with none).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .dumpparse import read_dump
from .errors import LghError


@dataclass(frozen=True)
class Bed:
    x: np.ndarray  # (n, 3) m
    v: np.ndarray  # (n, 3) m/s
    omega: np.ndarray  # (n, 3) rad/s
    radius: np.ndarray  # (n,) m

    @property
    def n(self) -> int:
        return len(self.radius)


def read_bed(path: str | Path) -> Bed:
    """The last frame of a text dump with at least id, radius, x, y, z (sorted by id)."""
    df = read_dump(path)
    if df.empty:
        raise ValueError(f"{path}: no complete frame in the dump")
    missing = {"id", "radius", "x", "y", "z"} - set(df.columns)
    if missing:
        raise ValueError(f"{path}: dump lacks columns {sorted(missing)}")
    df = df[df["step"] == df["step"].max()].sort_values("id")

    def cols(names):
        return (df[names].to_numpy(float) if set(names) <= set(df.columns)
                else np.zeros((len(df), len(names))))

    return Bed(x=cols(["x", "y", "z"]), v=cols(["vx", "vy", "vz"]),
               omega=cols(["omegax", "omegay", "omegaz"]), radius=df["radius"].to_numpy(float))


def saved_bed(run_dir: str | Path, name: str, hint: str = "") -> Bed:
    """The bed a ``save`` stage named ``name`` wrote in a run directory (``name.dump``); an
    :class:`LghError` naming the directory and the file (and ``hint``) where it is missing."""
    path = Path(run_dir) / f"{name}.dump"
    if not path.is_file():
        raise LghError(f"{run_dir}: no {path.name}{' ' + hint if hint else ''}")
    return read_bed(path)


def write_data_file(bed: Bed, path: Path, *, ntypes: int, lo, hi, density: float) -> None:
    """LIGGGHTS data file (atom_style granular: id type diameter density x y z, Velocities)."""
    with open(path, "w") as fh:
        fh.write("LIGGGHTS data file written by lgh from a particle bed\n\n")
        fh.write(f"{bed.n} atoms\n{ntypes} atom types\n\n")
        for a, b, ax in zip(lo, hi, "xyz"):
            fh.write(f"{float(a)!r} {float(b)!r} {ax}lo {ax}hi\n")
        fh.write("\nAtoms\n\n")
        # tolist() gives Python floats, whose repr is the shortest exact decimal.
        for i, (r, x) in enumerate(zip(bed.radius.tolist(), bed.x.tolist())):
            fh.write(f"{i + 1} 1 {2 * r!r} {float(density)!r} {x[0]!r} {x[1]!r} {x[2]!r}\n")
        fh.write("\nVelocities\n\n")
        for i, (v, w) in enumerate(zip(bed.v.tolist(), bed.omega.tolist())):
            fh.write(f"{i + 1} {v[0]!r} {v[1]!r} {v[2]!r} {w[0]!r} {w[1]!r} {w[2]!r}\n")


def worst_overlap(x: np.ndarray, radius: np.ndarray) -> tuple[float, int, int]:
    """(overlap / smaller radius, i, j) of the most overlapping pair of spheres (0-based
    indices; (0.0, -1, -1) when none touch).  Cell grid of the largest diameter, vectorised
    over the 27 neighbour cells, so a 900k bed takes seconds, not minutes."""
    n = len(radius)
    if n < 2:
        return 0.0, -1, -1
    x = np.asarray(x, float)
    r = np.asarray(radius, float)
    cell = 2.0 * float(r.max())
    keys = np.floor((x - x.min(axis=0)) / cell).astype(np.int64) + 1
    dims = keys.max(axis=0) + 2
    lin = (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]
    order = np.argsort(lin, kind="stable")
    slin = lin[order]
    best = (0.0, -1, -1)
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dz in (-1, 0, 1):
                target = lin + (dx * dims[1] + dy) * dims[2] + dz
                lo = np.searchsorted(slin, target, "left")
                counts = np.searchsorted(slin, target, "right") - lo
                total = int(counts.sum())
                if total == 0:
                    continue
                ii = np.repeat(np.arange(n), counts)
                first = np.repeat(np.cumsum(counts) - counts, counts)
                jj = order[np.repeat(lo, counts) + (np.arange(total) - first)]
                keep = ii < jj
                ii, jj = ii[keep], jj[keep]
                d = np.sqrt(((x[ii] - x[jj]) ** 2).sum(axis=1))
                frac = (r[ii] + r[jj] - d) / np.minimum(r[ii], r[jj])
                if len(frac):
                    k = int(np.argmax(frac))
                    if frac[k] > best[0]:
                        best = (float(frac[k]), int(ii[k]), int(jj[k]))
    return best
