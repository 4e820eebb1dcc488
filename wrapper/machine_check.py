"""How many cores the machine delivers right now: the ceiling of a speedup curve.

A speedup curve measured on a shared machine mixes two things: how well the
engine parallelises, and how much of the other cores it actually got.  This
check measures the second alone.  It starts ``n`` independent processes at
once, each running the same fixed loop in C (SHA-256 over a buffer in cache:
no memory traffic, no communication, nothing to parallelise badly), and times
the loop inside each process (start-up excluded).  On ``n`` free cores every
copy takes as long as one copy alone: efficiency 100 %.  When other jobs hold
cores, or the machine's cores are hyperthreads of fewer physical cores, the
copies slow down, and no engine can beat that figure.

On this project's 2-vCPU VM on a calm evening (2026-12-16): 98-104 % for 2
copies in three checks of four, 77 % in the fourth; 4 copies on its 2 cores
43-54 %.  (In session 6 a Python busy loop on the same VM took 90-175 ms from
one second to the next, and 2-worker runs of both engines were unusable.)
"""
from __future__ import annotations

import statistics
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd

# A fixed amount of work in C (SHA-256 of a 256 kB buffer, which stays in the core's
# cache, 600 times: ~0.1 s on the VM), started by every copy at the same wall-clock
# instant (argv[1]), after its start-up.  A pure-Python loop varied 10-30 % from one
# process to the next on an idle machine; this varies ~2 %.
_LOOP = """
import hashlib, sys, time
buf = bytes(262144)
start = float(sys.argv[1])
while time.time() < start:
    time.sleep(0.001)
t0 = time.perf_counter()
for _ in range(600):
    hashlib.sha256(buf).digest()
print(time.perf_counter() - t0)
"""

#: rounds per worker count (the medians are reported)
ROUNDS = 5


def _run_copies(n: int) -> list[float]:
    """Run ``n`` copies of the loop at once; each one's own loop time (s)."""
    start = time.time() + 0.3 + 0.02 * n  # after every copy's interpreter start-up
    procs = [subprocess.Popen([sys.executable, "-c", _LOOP, repr(start)], stdout=subprocess.PIPE,
                              text=True) for _ in range(n)]
    times = []
    for p in procs:
        out, _ = p.communicate()
        if p.returncode != 0:
            raise RuntimeError(f"machine check: a copy of the loop exited with {p.returncode}")
        times.append(float(out.strip()))
    return times


def machine_check(workers, label: str = "") -> pd.DataFrame:
    """One row per worker count: ``label, workers, loop_s`` (the copies' median loop
    time), ``slowest_s`` (the slowest copy) and ``efficiency`` = one copy alone /
    the slowest of ``workers`` copies at once (1 for one worker by definition);
    medians of :data:`ROUNDS` rounds.  About 2.5 s per worker count."""
    alone = statistics.median(t for _ in range(ROUNDS) for t in _run_copies(1))
    rows = [dict(label=label, workers=1, loop_s=alone, slowest_s=alone, efficiency=1.0)]
    for n in sorted({int(w) for w in workers if int(w) > 1}):
        rounds = [_run_copies(n) for _ in range(ROUNDS)]
        slowest = statistics.median(max(t) for t in rounds)
        rows.append(dict(label=label, workers=n,
                         loop_s=statistics.median(x for t in rounds for x in t),
                         slowest_s=slowest, efficiency=alone / slowest))
    return pd.DataFrame(rows)


#: the label of a check run between a study's rounds (``lgh scaling``, ``lgh bench``):
#: ``round 3``; the checks before and after the runs have other labels
ROUND = "round "


def is_round(check: pd.DataFrame) -> pd.Series:
    """Which rows of a check table came from a check between rounds."""
    return check.label.astype(str).str.startswith(ROUND)


def outer_checks(check: pd.DataFrame | None) -> pd.DataFrame | None:
    """The checks before and after the runs (the rounds' checks left out: the reports
    give those round by round)."""
    if check is None or not len(check):
        return check
    return check[~is_round(check)]


def round_figures(check: pd.DataFrame | None) -> tuple[dict, float]:
    """What a study's runs record of the check run before their round: ``machine_eff``
    by worker count, and ``machine_loop_s``, the loop's time for one copy alone (the
    machine's own speed: a slower machine that slows every copy alike leaves the
    efficiencies at 100 %).  For a round with no check (``None``): 1 for one worker by
    definition, NaN otherwise."""
    if check is None:
        return {1: 1.0}, float("nan")
    alone = check.loop_s[check.workers == 1]
    return dict(zip(check.workers, check.efficiency)), float(alone.iloc[0]) if len(alone) else float("nan")


def summary(check: pd.DataFrame) -> str:
    """One line per label: ``before: 2 workers 99 %, 4 workers 61 %`` (no prefix for an
    empty label)."""
    parts = []
    for label, g in check.groupby("label", sort=False):
        many = g[g.workers > 1]
        if len(many):
            parts.append((f"{label}: " if label else "") + ", ".join(f"{int(r.workers)} workers {100 * r.efficiency:.0f} %"
                                                   for r in many.itertuples()))
    return "; ".join(parts)


def report_line(check: pd.DataFrame | None) -> str:
    """The sentence reports print (empty when no check or only one worker count)."""
    if check is None or not summary(check):
        return ""
    return ("Machine check (machine_check.csv: n copies of a fixed loop at once, each timed "
            "against one copy alone; no engine can scale better than this): "
            + summary(check) + ".")


# -- steal time: the hypervisor running other guests on this VM's cores ---------------------
# The loop above measures the cores at two moments; a run between them can still lose its
# cores.  On a VM the kernel counts the time its virtual CPUs wanted to run but the
# hypervisor ran someone else ("steal", /proc/stat's 8th column): each point's share of it
# is recorded (steal_pct), so that a slow repeat can be told apart from a slow engine.
# A slowdown with no steal came from elsewhere (caches and memory shared with other guests
# are not counted anywhere a guest can read).

#: a run's steal share above this (per cent) is named in the reports: two 10 ms clock ticks
#: in a 4 s run on 2 cores is 0.25 %, so 1 % is well above the counter's own resolution
STEAL_NOTE = 1.0


def cpu_ticks(stat: Path = Path("/proc/stat")) -> tuple[int, int] | None:
    """``(total, steal)`` CPU time of the whole machine so far in clock ticks, from the
    first line of /proc/stat (user nice system idle iowait irq softirq steal; guest time
    is already inside user), or None where there is no such file (not Linux)."""
    try:
        first = stat.read_text().split("\n", 1)[0].split()
    except OSError:
        return None
    if len(first) < 9 or first[0] != "cpu":
        return None
    ticks = [int(x) for x in first[1:9]]
    return sum(ticks), ticks[7]


def steal_pct(before: tuple[int, int] | None, after: tuple[int, int] | None) -> float:
    """Per cent of the machine's CPU time between two :func:`cpu_ticks` readings that was
    stolen; NaN where either reading is missing or no tick passed."""
    if before is None or after is None or after[0] <= before[0]:
        return float("nan")
    return 100.0 * (after[1] - before[1]) / (after[0] - before[0])


def steal_note(table: pd.DataFrame, limit: float = STEAL_NOTE) -> str:
    """A sentence on the steal time of a study's runs (a ``steal_pct`` column, one row a
    run): its median and maximum, and the runs above ``limit``; '' where not measured."""
    if "steal_pct" not in table:
        return ""
    v = table["steal_pct"].astype(float)
    runs = int(v.notna().sum())
    if runs == 0:
        return ""
    head = "Steal time (/proc/stat: this VM's cores running other guests instead) during the runs"
    if v.max() == 0:
        return (f"{head}: none in any of the {runs} runs, so no run lost its cores to the "
                "hypervisor (what caches and memory shared with other guests cost is counted "
                "nowhere a guest can read; column steal_pct).")
    worst = table.loc[v.idxmax()]
    size = f"{int(worst['particles'])} particles, " if "particles" in table else ""
    line = (f"{head}: median {v.median():.1f} %, at most {v.max():.1f} % ({size}{worst['engine']} "
            f"{worst['strategy']} x{int(worst['workers'])} repeat {int(worst['repeat'])})")
    above = int((v > limit).sum())
    if above:
        return line + (f"; {above} of {runs} runs above {limit:g} %: those ran on cores the "
                       "hypervisor shared out (column steal_pct).")
    return line + (f"; none above {limit:g} %: steal explains no more than that of any run's "
                   "time (column steal_pct).")
