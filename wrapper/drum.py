"""Rotating drum: the dynamic angle of repose of the flowing bed.

A drum scene has one ``drum`` wall turned by ``rotate`` stages.  The angle is
measured on the particle files the runs write (``save`` stages, the same in both
engines): every ``save`` stage that comes right after a ``rotate`` stage holds
the bed as it flows (the save's ``run 0`` moves nothing).

Definitions (SI units, angles in degrees):

- the cross-section: ``up`` is minus gravity with its part along the drum's axis
  taken off, ``across`` = axis x up; a particle's coordinates are
  ``u = (x - c).across``, ``w = (x - c).up`` about the drum's centre ``c``.  Only
  particles at least two largest diameters from both end caps count (the caps'
  friction holds the bed up next to them).
- the free surface: the bed's extent in ``u`` (its outermost particles) is cut
  into bins one largest diameter wide, of which the middle 60 % are used (the
  ends of the chord curl along the drum wall); a bin's surface height is the top
  (``w + r``) of its third highest particle, so that one or two beads in flight
  do not lift it.
- the angle: ``atan |slope|`` of the least-squares line through the bins'
  heights against ``u``, with the standard error of the slope carried through.
  A run's angle is the mean over its flowing states; their spread is reported.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import LghError
from .scene import DrumWall, RotateStage, SaveStage, Scene

#: fraction of the surface's extent used for the fit (its middle)
MIDDLE = 0.6
#: a bin's surface is its k-th highest particle top
KTH_TOP = 3


@dataclass(frozen=True)
class Surface:
    angle_deg: float
    angle_err_deg: float  # standard error from the fit
    u: np.ndarray  # bin centres (m)
    top: np.ndarray  # bin surface heights (m)
    slope: float
    intercept: float  # m


def drum_wall(scene: Scene) -> DrumWall | None:
    """The drum of a drum scene (one drum wall turned by a rotate stage), else None."""
    drums = [w for w in scene.walls if isinstance(w, DrumWall)]
    if len(drums) != 1 or not any(isinstance(s, RotateStage) and s.wall == drums[0].name
                                  for s in scene.stages):
        return None
    return drums[0]


def flow_saves(scene: Scene) -> list[str]:
    """Names of the save stages that come right after a rotate stage (the flowing bed)."""
    return [s.name for prev, s in zip(scene.stages, scene.stages[1:])
            if isinstance(s, SaveStage) and isinstance(prev, RotateStage)]


def _frame(scene: Scene, drum: DrumWall):
    g = np.asarray(scene.domain.gravity, dtype=float)
    a = np.asarray(drum.axis_vector, dtype=float)
    up = -(g - (g @ a) * a)
    norm = float(np.linalg.norm(up))
    if norm < 1e-9 * max(float(np.linalg.norm(g)), 1e-300):
        raise LghError(f"{scene.name}: gravity has no part across the drum's axis ({drum.axis}): "
                       "no angle of repose")
    up /= norm
    return a, up, np.cross(a, up)


def away_from_caps(drum: DrumWall, rel: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Mask of the particles (positions ``rel`` (n, 3) m about the drum's centre) at least
    two largest diameters from both end caps: the ones the surface is measured on."""
    d = 2.0 * float(radius.max())
    return np.abs(rel @ np.asarray(drum.axis_vector, dtype=float)) + radius <= drum.length / 2 - 2 * d


def surface(scene: Scene, x: np.ndarray, radius: np.ndarray) -> Surface:
    """The free surface and its angle of the particles at ``x`` (n, 3) m with ``radius``
    (n,) m, in the scene's drum (module docstring)."""
    drum = drum_wall(scene)
    if drum is None:
        raise LghError(f"{scene.name}: not a drum scene (one drum wall and a rotate stage)")
    _, up, across = _frame(scene, drum)
    d = 2.0 * float(radius.max())
    rel = np.asarray(x, dtype=float) - np.asarray(drum.center, dtype=float)
    keep = away_from_caps(drum, rel, radius)
    if keep.sum() < 20:
        raise LghError(f"{scene.name}: {int(keep.sum())} particles away from the drum's end caps; "
                       "too few for a surface (a longer drum, or more particles)")
    u, w = rel[keep] @ across, rel[keep] @ up + radius[keep]
    lo, hi = float(u.min()), float(u.max())
    half = 0.5 * MIDDLE * (hi - lo)
    mid = 0.5 * (lo + hi)
    edges = np.arange(mid - half, mid + half + 0.5 * d, d)
    centres, tops = [], []
    for b0, b1 in zip(edges[:-1], edges[1:]):
        col = np.sort(w[(u >= b0) & (u < b1)])
        if len(col) >= KTH_TOP:
            centres.append(0.5 * (b0 + b1))
            tops.append(col[-KTH_TOP])
    if len(centres) < 4:
        raise LghError(f"{scene.name}: the surface spans {len(centres)} bins of one diameter; "
                       "too few to fit a slope (fill the drum more)")
    cu, ct = np.array(centres), np.array(tops)
    (slope, icpt), cov = np.polyfit(cu, ct, 1, cov=True)
    err = math.sqrt(max(cov[0, 0], 0.0))
    angle = math.degrees(math.atan(abs(slope)))
    # d atan(s) / ds = 1 / (1 + s^2)
    return Surface(angle, math.degrees(err / (1.0 + slope * slope)), cu, ct, float(slope), float(icpt))


@dataclass(frozen=True)
class DrumAngle:
    angle_deg: float  # mean over the flowing states
    spread_deg: float  # their standard deviation (0 for one state)
    states: tuple[str, ...]
    angles: tuple[float, ...]


def run_angle(scene: Scene, run_dir: Path) -> DrumAngle:
    """The dynamic angle of repose of a finished run directory (its flowing states)."""
    from .bed import saved_bed

    names = flow_saves(scene)
    if not names:
        raise LghError(f"{scene.name}: no save stage right after a rotate stage (the flowing bed)")
    angles = []
    for n in names:
        bed = saved_bed(run_dir, n)
        angles.append(surface(scene, bed.x, bed.radius).angle_deg)
    arr = np.array(angles)
    return DrumAngle(float(arr.mean()), float(arr.std(ddof=1)) if len(arr) > 1 else 0.0,
                     tuple(names), tuple(angles))


def drum_plot(scene: Scene, runs: dict[str, Path], path: Path) -> Path:
    """Cross-section of each run's last flowing state: the beads away from the caps,
    the bins' surface heights and the fitted line, with the angle."""
    import matplotlib.pyplot as plt

    from .plots import _save

    from .bed import read_bed

    drum = drum_wall(scene)
    _, up, across = _frame(scene, drum)
    last = flow_saves(scene)[-1]
    fig, axes = plt.subplots(1, len(runs), figsize=(5.2 * len(runs), 5.0), squeeze=False)
    for ax, (engine, run_dir) in zip(axes[0], runs.items()):
        bed = read_bed(Path(run_dir) / f"{last}.dump")
        s = surface(scene, bed.x, bed.radius)
        rel = bed.x - np.asarray(drum.center)
        ax.add_patch(plt.Circle((0, 0), drum.radius * 1e3, fill=False, color="0.3"))
        sel = away_from_caps(drum, rel, bed.radius)
        ax.scatter(rel[sel] @ across * 1e3, rel[sel] @ up * 1e3, s=6, color="tab:blue", alpha=0.5,
                   label="beads (away from the caps)")
        ax.plot(s.u * 1e3, s.top * 1e3, "o", color="tab:red", ms=4, label="surface (bins)")
        uu = np.array([s.u.min(), s.u.max()])
        ax.plot(uu * 1e3, (s.slope * uu + s.intercept) * 1e3, "-", color="black",
                label=f"fit: {s.angle_deg:.1f} +- {s.angle_err_deg:.1f} deg")
        ax.set_aspect("equal")
        lim = drum.radius * 1.05e3
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_xlabel("across the drum (mm)")
        ax.set_ylabel("up (mm)")
        ax.set_title(f"{engine}: '{last}'")
        ax.legend(loc="upper left", fontsize=8)
    fig.suptitle(f"{scene.name}: dynamic angle of repose")
    fig.tight_layout()
    return _save(fig, path, dpi=110)


#: relative tolerance of the engines' angles in `lgh compare`, one insertion seed each.
#: Measured on cases/drum.toml (8 flowing states a run, 3 seeds per engine, session 35):
#: LIGGGHTS 29.60 +- 0.64 deg, reference 29.53 +- 0.59 (seed-to-seed std): one run's angle
#: scatters by ~2 %, the difference of two runs by ~3 %, so 8 % is ~3 sigma of it; a drum
#: turned the other way, or one engine without rolling friction, is off by far more.
DRUM_TOLERANCE = 0.08
DRUM_REASON = ("two random beds, one per engine: seed-to-seed std 0.6 deg (2 %) per engine "
               "(cases/drum.toml, 3 seeds each), so 8 % is ~3 sigma of a difference")
