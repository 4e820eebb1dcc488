"""Vibrated compaction: a bed's bulk packing before and after shaking (the Hausner ratio).

A compaction scene has one ``die_table`` wall (the cup: its die) shaken by ``wiggle``
stages (and moved by ``move`` stages, if at all: never turned), and no feed shoe.  The beds are measured on the particle files the runs
write (``save`` stages, the same in both engines): the last ``save`` before the
cup's first wiggle holds the poured bed, the last one after its last wiggle the
shaken bed.

Definitions (SI units):

- the cup at a saved state: the die's footprint ``die_lo``..``die_hi`` and its floor
  ``z - die_depth``, both moved by the cup's move and wiggle stages up to that state
  (:meth:`Scene.wall_offset`); only the beads whose centres lie over the footprint
  and below its rim count (the rest spilled onto the table).
- the solid-fraction profile: the beads' volume in horizontal slabs a quarter of a
  largest diameter thick (each sphere cut exactly by the slab's planes) over the
  slab's volume over the footprint.
- the bed height ``H``: where, coming down from the top, the profile first reaches
  half of the bed's own solid fraction (the profile's median between two largest
  diameters over the floor and two under the highest bead top), interpolated in
  the slab: the middle of the rough surface, as a graduated cylinder's level is
  read.
- the bulk packing fraction ``phi = V / (A H)``: the beads' solid volume over the
  footprint's area times the height; the bulk density is ``phi`` x the bead density.
- the Hausner ratio: ``phi_shaken / phi_poured`` (tapped over poured density; above 1
  where the shaking compacted the bed).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import LghError
from .scene import DieTableWall, RiggleStage, RotateStage, SaveStage, Scene, ShoeWall, WiggleStage

#: slabs of the solid-fraction profile, in largest diameters
SLAB_DIAMETERS = 0.25


def cup_wall(scene: Scene) -> DieTableWall | None:
    """The cup of a compaction scene (one die_table wall shaken by a wiggle stage, no
    shoe, never turned: its footprint is where its translations put it), else None."""
    tables = [w for w in scene.walls if isinstance(w, DieTableWall)]
    if len(tables) != 1 or any(isinstance(w, ShoeWall) for w in scene.walls):
        return None
    on_cup = [s for s in scene.stages if getattr(s, "wall", None) == tables[0].name]
    if not any(isinstance(s, WiggleStage) for s in on_cup) or any(
            isinstance(s, (RotateStage, RiggleStage)) for s in on_cup):
        return None
    return tables[0]


def bed_states(scene: Scene) -> tuple[int, int] | None:
    """Stage indices of the save stages holding the poured and the shaken bed, or None."""
    cup = cup_wall(scene)
    if cup is None:
        return None
    shakes = [i for i, s in enumerate(scene.stages) if isinstance(s, WiggleStage) and s.wall == cup.name]
    before = [i for i, s in enumerate(scene.stages[:shakes[0]]) if isinstance(s, SaveStage)]
    after = [i for i, s in enumerate(scene.stages) if isinstance(s, SaveStage) and i > shakes[-1]]
    if not before or not after:
        return None
    return before[-1], after[-1]


@dataclass(frozen=True)
class Bed:
    packing: float  # bulk solid fraction V / (A H)
    height: float  # m, the surface's half-solid point over the floor
    count: int  # beads in the cup
    spilled: int  # beads outside it
    floor: float  # m
    lo: np.ndarray  # footprint (x, y) m
    hi: np.ndarray
    z: np.ndarray  # bead centres in the cup, height over the floor (m)
    r: np.ndarray


def measure_bed(scene: Scene, stage: int, x: np.ndarray, radius: np.ndarray) -> Bed:
    """The bed of beads at ``x`` (n, 3) m with ``radius`` (n,) m in the scene's cup as it
    stands at save stage ``stage`` (module docstring)."""
    cup = cup_wall(scene)
    if cup is None:
        raise LghError(f"{scene.name}: not a compaction scene (one die_table wall shaken by a "
                       "wiggle stage, no shoe)")
    off = np.asarray(scene.wall_offset(cup.name, stage))
    lo = np.asarray(cup.die_lo, float) + off[:2]
    hi = np.asarray(cup.die_hi, float) + off[:2]
    floor = cup.z - cup.die_depth + off[2]
    x = np.asarray(x, float)
    r = np.asarray(radius, float)
    inside = (np.all((x[:, :2] > lo) & (x[:, :2] < hi), axis=1)
              & (x[:, 2] > floor) & (x[:, 2] < cup.z + off[2]))
    if inside.sum() < 20:
        raise LghError(f"{scene.name}: {int(inside.sum())} beads in the cup; too few for a bed")
    xi, ri = x[inside], r[inside]
    d = 2.0 * float(r.max())
    bed = Bed(float("nan"), float("nan"), int(inside.sum()), int((~inside).sum()), floor, lo, hi,
              xi[:, 2] - floor, ri)
    zc, phi = solid_profile(bed, SLAB_DIAMETERS * d)
    core = phi[(zc > 2 * d) & (zc < float((bed.z + bed.r).max()) - 2 * d)]
    if core.size < 4:
        raise LghError(f"{scene.name}: the bed in the cup is under five bead diameters deep; too "
                       "shallow for a bulk packing")
    half = 0.5 * float(np.median(core))
    k = int(np.nonzero(phi >= half)[0].max())  # the highest slab at or above half
    if k + 1 < phi.size:
        height = float(zc[k] + (zc[k + 1] - zc[k]) * (phi[k] - half) / (phi[k] - phi[k + 1]))
    else:
        height = float(zc[k])
    area = float(np.prod(hi - lo))
    volume = float((4.0 / 3.0 * math.pi * ri ** 3).sum())
    return Bed(volume / (area * height), height, bed.count, bed.spilled, floor, lo, hi, bed.z, ri)


def solid_profile(bed: Bed, dz: float) -> tuple[np.ndarray, np.ndarray]:
    """(slab centres over the floor m, solid fraction) of ``bed`` in slabs ``dz`` m thick,
    each sphere cut exactly by the slabs' planes."""
    top = float((bed.z + bed.r).max())
    edges = np.arange(0.0, top + dz, dz)
    a, b = edges[:-1, None], edges[1:, None]
    zc, r = bed.z[None, :], bed.r[None, :]
    u1 = np.clip(a - zc, -r, r)
    u2 = np.clip(b - zc, -r, r)
    vol = math.pi * ((r * r * u2 - u2 ** 3 / 3) - (r * r * u1 - u1 ** 3 / 3))
    area = float(np.prod(bed.hi - bed.lo))
    return 0.5 * (edges[:-1] + edges[1:]), vol.sum(axis=1) / (area * dz)


@dataclass(frozen=True)
class Compaction:
    poured: Bed
    shaken: Bed

    @property
    def hausner(self) -> float:
        return self.shaken.packing / self.poured.packing


def run_compaction(scene: Scene, run_dir: Path) -> Compaction:
    """The poured and shaken beds of a finished run directory."""
    from .bed import saved_bed

    states = bed_states(scene)
    if states is None:
        raise LghError(f"{scene.name}: not a compaction scene, or no save stage before and after "
                       "its cup's wiggle stages")
    beds = []
    for i in states:
        b = saved_bed(run_dir, scene.stages[i].name)
        beds.append(measure_bed(scene, i, b.x, b.radius))
    return Compaction(*beds)


def compaction_plot(scene: Scene, runs: dict[str, Path], path: Path) -> Path:
    """Solid fraction against height in the cup, poured and shaken, for each run, with
    the bulk packing and the bed height."""
    import matplotlib.pyplot as plt

    from .plots import _save

    fig, axes = plt.subplots(1, len(runs), figsize=(4.6 * len(runs), 4.8), squeeze=False, sharey=True)
    for ax, (engine, run_dir) in zip(axes[0], runs.items()):
        c = run_compaction(scene, Path(run_dir))
        d = 2.0 * float(c.poured.r.max())
        for bed, name, colour in ((c.poured, "poured", "tab:orange"), (c.shaken, "shaken", "tab:blue")):
            zc, phi = solid_profile(bed, SLAB_DIAMETERS * d)
            ax.plot(phi, zc * 1e3, "-", color=colour, lw=1.2,
                    label=f"{name}: phi = {bed.packing:.3f}, H = {bed.height * 1e3:.2f} mm")
            ax.axhline(bed.height * 1e3, color=colour, ls=":", lw=1)
        ax.set_xlim(0.0, 0.9)
        ax.set_xlabel(f"solid fraction (slabs of {SLAB_DIAMETERS:g} d)")
        ax.set_title(f"{engine}: Hausner ratio {c.hausner:.3f}")
        ax.legend(loc="upper right", fontsize=8)
    axes[0][0].set_ylabel("height over the cup's floor (mm)")
    fig.suptitle(f"{scene.name}: vibrated compaction (dotted: bed heights, the surface's half-solid point)")
    fig.tight_layout()
    return _save(fig, path, dpi=110)


#: relative tolerances of the engines' figures in `lgh compare`, one insertion seed each.
#: Measured on cases/vibrated_cup.toml (5 seeds per engine, session 36; seed-to-seed std):
#: Hausner ratio LIGGGHTS 1.0652 +- 0.0079, reference 1.0599 +- 0.0094 (0.75 and 0.89 %),
#: so the difference of two runs scatters by ~1.2 % and 3.5 % is ~3 sigma of it; poured
#: packing 0.5554 +- 0.0025 and 0.5580 +- 0.0037 (0.45, 0.67 %: 0.8 % for a difference),
#: shaken 0.5916 +- 0.0022 and 0.5914 +- 0.0020, so 2.5 % is ~3 sigma of the poured one's.
#: A cup that does not shake (Hausner ratio 1) is 6 % off.
COMPACTION_TOLERANCE = {"hausner": 0.035, "packing": 0.025}
COMPACTION_REASON = {
    "hausner": "shaken over poured packing; two random beds, one per engine: seed-to-seed std "
               "0.75-0.9 % per engine (vibrated_cup, 5 seeds each), so 3.5 % is ~3 sigma of a "
               "difference",
    "packing": "bed volume / (cup area x bed height); seed-to-seed std 0.3-0.7 % per engine "
               "(vibrated_cup, 5 seeds each), so 2.5 % is ~3 sigma of a difference",
}
