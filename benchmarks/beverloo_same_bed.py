"""Is a gap between the engines' discharge rates the bed or the flow?

Usage (from the repository root)::

    .venv/bin/python benchmarks/beverloo_same_bed.py [--case cases/silo_flat.toml]
        [--orifice 0.021] [--seeds 4242,7,11] [--out runs/beverloo-same-bed]

For each seed, each engine fills and settles the silo (the case with that seed
and that orifice, as ``lgh beverloo`` runs it), saves its bed and discharges it
("own"); then each engine discharges each of the two beds from rest with empty
contact history (``load`` + ``open`` + ``discharge``).  That is nine discharges
an engine for three seeds: three of its own fills, three of each bed it shares
with the other engine.  The steady rates (``analysis.steady_rate``, as ``lgh
beverloo`` takes them) go to ``same_bed.csv``; at the end the engines' means are
judged as ``lgh compare --seeds`` judges seed means (``compare.seed_mean_row``: 2
sigma of their difference), and the paired differences on the shared beds given.
Finished runs are kept and skipped on rerun.

Why: a granular discharge is chaotic, so two runs of the same bed on two engines
are two realisations, not one trajectory; but a bed both engines discharge
takes the packing (which insertion and settling make) out of the difference.
Session 29 (2026-12-24, a 2-vCPU AMD EPYC Zen 3 VM, 31 min, one run at a time):
7 diameters, seeds 4242 / 7 / 11: LIGGGHTS 83.60 +- 0.63 g/s (sd 1.90, n 9),
reference 83.31 +- 0.34 g/s (sd 1.01, n 9), 0.36 % apart (tolerance 1.71 %:
agree); on the shared beds LIGGGHTS minus reference -0.47 +- 0.80 g/s (six
pairs).  The 2.2 % of the three own fills alone (session 28) was three
realisations' chance.
Session 32 (a Zen 3 VM, 19 min): ``--case cases/hopper_cohesive.toml --orifice
0.018 --seeds 1,2,3,4`` (the hopper, 6 diameters, SJKR cohesion): LIGGGHTS 58.45
g/s, reference 58.06 g/s over 12 discharges each, 0.67 % apart (tolerance 1.92 %:
agree); on the shared beds LIGGGHTS minus reference +1.29 +- 0.70 g/s (eight
pairs), against the reference's +2 % on six own fills of lgh compare (session 33:
over 36 own fills 58.18 / 58.33 g/s, 0.25 % apart: both gaps were chance).
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from wrapper.analysis import steady_rate  # noqa: E402
from wrapper.beverloo import orifice_scene  # noqa: E402
from wrapper.compare import seed_mean_row  # noqa: E402
from wrapper.result import write_csv_atomic  # noqa: E402
from wrapper.runs import run_scene  # noqa: E402
from wrapper.scene import load_scene, scene_from_dict  # noqa: E402

ENGINES = ("liggghts", "reference")


def discharge(base, seed: int, engine: str, out: Path, bed_from: str | None) -> dict:
    """One discharge: the case's own fill (``bed_from`` None) or a saved bed of ``bed_from``."""
    data = base.model_dump(mode="json")
    data["numerics"]["seed"] = seed
    if bed_from is None:
        suffix = f"_s{seed}"
    else:
        i_open = next(i for i, s in enumerate(data["stages"]) if s["kind"] == "open")
        bed = out / f"bed_{bed_from}_{seed}.dump"
        data["stages"] = [{"kind": "load", "file": str(bed)}] + data["stages"][i_open:]
        suffix = f"_s{seed}_{bed_from[0]}bed"  # on LIGGGHTS' (l) or the reference's (r) bed
    data["name"] = base.name[:32 - len(suffix)] + suffix  # a scene name has 32 characters at most
    scene = scene_from_dict(data, source=f"{base.name} seed {seed}", source_dir=str(out))
    res = run_scene(scene, engine, out=out / "runs")
    run_dir = Path(res.meta["run_dir"])
    if not res.ok:
        raise SystemExit(f"{run_dir}: {res.meta.get('error')}")
    if bed_from is None:
        (out / f"bed_{engine}_{seed}.dump").write_bytes((run_dir / "bed.dump").read_bytes())
    sr = steady_rate(res.discharge)
    row = dict(seed=seed, bed=bed_from or "own fill", engine=engine,
               rate_g_s=sr.rate * 1e3, stderr_g_s=sr.stderr * 1e3, run_dir=str(run_dir))
    kept = "  (finished before, kept)" if res.meta.get("skipped") else ""
    print(f"seed {seed:>5}  {row['bed']:>9} bed  {engine:>9}: {row['rate_g_s']:.2f} "
          f"+- {row['stderr_g_s']:.2f} g/s{kept}", flush=True)
    return row


def summary(table: pd.DataFrame) -> str:
    # the engines' means judged by lgh compare's rule for seed means (2 sigma of their
    # difference), then the paired differences on the beds both engines discharged
    rates = {e: list(table[table.engine == e].rate_g_s / 1e3) for e in ENGINES}
    row = seed_mean_row(rates)
    lines = [f"means: LIGGGHTS {row['value_a'] * 1e3:.2f} g/s, reference "
             f"{row['value_b'] * 1e3:.2f} g/s, {row['rel_err']:.2%} apart (tolerance {row['tolerance']:.2%}: "
             f"{'agree' if row['passed'] else 'DIFFER'}); {row['reason']}"]
    shared = table[table.bed != "own fill"].pivot_table(index=["seed", "bed"], columns="engine",
                                                        values="rate_g_s")
    d = (shared.liggghts - shared.reference).to_numpy()
    lines.append(f"shared beds, LIGGGHTS - reference: {d.mean():+.2f} +- "
                 f"{d.std(ddof=1) / math.sqrt(len(d)):.2f} g/s over {len(d)} pairs "
                 f"({', '.join(f'{x:+.2f}' for x in d)})")
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="cases/silo_flat.toml")
    ap.add_argument("--orifice", type=float, default=0.021, help="orifice diameter, m")
    ap.add_argument("--seeds", default="4242,7,11")
    ap.add_argument("--out", default="runs/beverloo-same-bed")
    a = ap.parse_args(argv)
    seeds = [int(s) for s in a.seeds.split(",")]
    if len(seeds) < 2:
        ap.error("--seeds: give at least two (the spread needs them)")
    out = Path(a.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    base = orifice_scene(load_scene(Path(a.case)), a.orifice)
    rows = [discharge(base, s, e, out, None) for s in seeds for e in ENGINES]
    rows += [discharge(base, s, e, out, b) for s in seeds for b in ENGINES for e in ENGINES]
    table = pd.DataFrame(rows)
    write_csv_atomic(table, out / "same_bed.csv")
    print(summary(table))
    print(f"wrote {out / 'same_bed.csv'}")


if __name__ == "__main__":
    main()
