"""Nothing in the reference solver assumes two threads (issue 5: a 16-core machine).

numba fixes its thread limit when it starts (the core count here: 2), so these runs
are a subprocess with ``NUMBA_NUM_THREADS=6``: 3 and 6 threads share this machine's
cores.  What more threads than two change, and what is checked here:

* the spinning barrier of the one-region steps (``stepper.one_region``, sync.py) with
  3 and 6 threads arriving, the last one doing the step's serial part;
* splits into 3 and 6 chunks, so thin (on this 1000-sphere bed ~170 particles, under
  two layers) that one particle is named by the lists of *two or more* later chunks,
  whose shares ``pair.boundary_sum`` must add in entry order -- the case that
  hopper_small split 16 ways (~190 beads a thread) is full of, and that no 2-thread
  run has (counted here, so the test is not vacuous);
* the pair strategy's reduction over 6 per-thread buffers.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

TESTS = Path(__file__).parent

SCRIPT = r"""
import json, sys
sys.path.insert(0, sys.argv[1])
import numpy as np
from test_reference_core import STATE, load_bed

def multi_named(sim):
    # particles that entries of two or more later chunks name, at the first list build
    b, start = sim._bounds_pair, sim._nb_start
    chunks = {}
    for c in range(1, b.size - 1):
        k = slice(start[b[c]], start[b[c + 1]])
        named = np.concatenate([sim._nb_owner[k], sim._nb_idx[k]])
        for p in np.unique(named[named < b[c]]):
            chunks.setdefault(int(p), set()).add(c)
    return sum(len(s) >= 2 for s in chunks.values())

one = load_bed(strategy="owner", threads=1)
one.run(150)
out = {"builds": one.neigh_builds}
for strategy, n in (("owner", 3), ("owner", 6), ("pair", 6)):
    sim = load_bed(strategy=strategy, threads=n)
    first = load_bed(strategy=strategy, threads=n)
    first.run(0)  # the first list build and its split
    sim.run(150)
    dx = np.abs(sim.positions - one.positions).max() / one.radii.min()
    out[f"{strategy}{n}"] = dict(
        same=[bool(np.array_equal(getattr(one, f), getattr(sim, f))) for f in STATE],
        dx=float(dx), regions=sim.step_regions, why=sim.step_regions_reason,
        nchunk=sim._nchunk, multi=multi_named(first), builds=sim.neigh_builds)
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def runs():
    env = dict(os.environ, NUMBA_NUM_THREADS="6")
    env.pop("OMP_WAIT_POLICY", None)  # the solver picks it, as in a user's run
    p = subprocess.run([sys.executable, "-c", SCRIPT, str(TESTS)], capture_output=True,
                       text=True, env=env, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("threads", [3, 6])
def test_owner_strategy_bit_identical_on_more_threads_than_two(runs, threads):
    r = runs[f"owner{threads}"]
    assert r["nchunk"] == threads
    assert runs["builds"] > 1 and r["builds"] == runs["builds"]  # lists rebuilt, re-sorted
    assert all(r["same"]), r["same"]  # positions, velocities, spins, forces, torques
    if threads == 6:
        # the thin chunks: some particles get shares from two later chunks
        assert r["multi"] > 0


def test_the_barrier_serves_more_threads_than_two(runs):
    # the one-region steps ran (not the two-region fallback), unless the solver said why
    # not: with OpenMP's waiting threads set to sleep (busy cores at import) it must
    for key in ("owner3", "owner6", "pair6"):
        r = runs[key]
        if r["regions"] == 2:
            assert "PASSIVE" in r["why"] or "did not all start" in r["why"], r["why"]
        else:
            assert r["regions"] == 1 and "barrier" in r["why"], r["why"]


def test_pair_strategy_on_six_buffers_agrees_with_owner_to_rounding(runs):
    r = runs["pair6"]
    assert r["nchunk"] == 6
    # only the order of the force sums differs (~1e-16 relative a step); after 150 steps
    # of the stirred bed far below 1e-9 of the smallest radius (as on 2 threads,
    # test_reference_core), yet not zero: the 6 buffers were really summed
    assert 0 < r["dx"] < 1e-9
