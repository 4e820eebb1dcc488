"""numba's kernel cache shared by processes, and the suite's kernel variants compiled ahead."""
from __future__ import annotations

import json
import multiprocessing
import os
import subprocess
import sys
from pathlib import Path

import pytest

from reference_solver import variants
from reference_solver.variants import KernelFeatures

import warm_kernels


def _save_many(cache_dir, who, count, start):
    from numba.core.caching import IndexDataCacheFile

    files = IndexDataCacheFile(str(cache_dir), "kernel", "stamp")
    start.wait()
    for i in range(count):
        files.save(f"{who}-{i}", (who, i))


@pytest.mark.parametrize("locked", [True, False])
def test_processes_saving_at_once_keep_every_kernel_their_own(tmp_path, locked, monkeypatch):
    # two processes saving signatures of one kernel at once (numba reads the index, takes
    # the first free data-file number, writes both): unlocked, they take the same number
    # and an index entry names the other process's code, or is lost; with the solver's
    # lock (reference_solver._jit.lock_cache_writes) every entry loads its own data
    from numba.core import caching

    import reference_solver._jit as jit

    locked_save = caching.IndexDataCacheFile.save
    assert hasattr(locked_save, "numba_save")  # installed when the solver is imported
    if not locked:  # numba's own save, to show what the lock prevents
        monkeypatch.setattr(caching.IndexDataCacheFile, "save", locked_save.numba_save)
    ctx = multiprocessing.get_context("fork")  # the patched (or unpatched) class goes along
    start = ctx.Event()
    count = 150
    procs = [ctx.Process(target=_save_many, args=(tmp_path, who, count, start)) for who in "ab"]
    for p in procs:
        p.start()
    start.set()
    for p in procs:
        p.join(60)
        assert p.exitcode == 0
    files = caching.IndexDataCacheFile(str(tmp_path), "kernel", "stamp")
    loads = {(who, i): files.load(f"{who}-{i}") for who in "ab" for i in range(count)}
    wrong = [(key, got) for key, got in loads.items() if got != key]
    if locked:
        assert not wrong, wrong[:5]
        assert jit.lock_cache_writes()  # installed once: installing again changes nothing
        assert caching.IndexDataCacheFile.save is locked_save
    else:
        # 2 x 150 saves at once, five trials (session 37): 16-33 entries lost and 5-15
        # naming the other process's data, every time; if this ever sees none, the race
        # is gone from numba (or too rare to show here) and the lock may be dropped
        assert wrong


def test_the_suite_s_variant_list_is_feature_sets_cut_into_whole_shares(tmp_path):
    # tests/warm_kernels.py compiles these before the suite (make test): each must be a
    # feature set of today's solver, and the shares must hold each variant once, the
    # variants of one step-kernel type in one share (one compiles it, no other)
    listed = warm_kernels.load_variants()
    assert listed and all(isinstance(v, KernelFeatures) for v in listed)
    assert len(set(listed)) == len(listed)
    for jobs in (1, 2, 3):
        cut = warm_kernels.shares(listed, jobs)
        assert len(cut) == jobs and all(cut)
        assert sorted(map(str, sum(cut, []))) == sorted(map(str, listed))
        costly = [{tuple(getattr(v, k) for k in warm_kernels.COSTLY) for v in share} for share in cut]
        assert sum(map(len, costly)) == len(set().union(*costly))
    # a list of another solver's feature sets is refused by name, not half used
    stale = tmp_path / "kernel_variants.json"
    stale.write_text(json.dumps({"variants": [dict(listed[0]._asdict(), spin=True)]}))
    with pytest.raises(SystemExit, match=r"variants\[0\].*make kernel-variants"):
        warm_kernels.load_variants(stale)


def test_a_warm_up_records_its_feature_set(tmp_path):
    log = tmp_path / "variants.log"
    f = KernelFeatures(2, True, False, "pair", True, False, True, False, True, True, True)
    variants.record(f, environ={variants.VARIANT_LOG: str(log)})
    variants.record(f._replace(strategy="owner"), environ={variants.VARIANT_LOG: str(log)})
    variants.record(f, environ={})  # not asked for: nothing written
    rows = [KernelFeatures(**json.loads(line)) for line in log.read_text().splitlines()]
    assert rows == [f, f._replace(strategy="owner")]


_LOOP_LOADS_NOTHING = r"""
import sys
sys.path.insert(0, {tests!r})
import test_reference_core as t
from helpers import kernel_dispatchers

def loaded():
    return {{(m, n): len(d.overloads) for m, n, d in kernel_dispatchers()}}

if {scene!r} == "polydisperse bed":
    sim = t.load_bed(strategy="owner")
elif {scene!r} == "turning drum":
    sim, drum, _ = t.turning_drum("pair")
    sim.set_mesh_rotation(drum, [0, 0, 0], [0, 1, 0], 0.2)
else:
    sim = t.two_body(mu=0.0, strategy="pair")
sim.run(0)  # the warm-up (and the setup)
before = loaded()
sim.run(400)
grown = sorted(f"{{m}}.{{n}}" for (m, n), k in loaded().items() if k > before.get((m, n), 0))
print("compile_seconds", sim.compile_seconds, "loaded in the loop:", grown)
assert not grown, grown
"""


@pytest.mark.parametrize("scene", ["polydisperse bed", "turning drum", "frictionless pair"])
def test_a_run_s_loop_loads_no_kernel_its_warm_up_did_not(scene):
    # compile time is reported apart (compile_seconds), from the warm-up's tiny copy of the
    # scene (variants.compile_kernels): in a fresh process, a kernel first called (compiled,
    # or loaded from numba's cache) in the run itself would put that time in the loop
    script = _LOOP_LOADS_NOTHING.format(tests=str(Path(__file__).parent), scene=scene)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=600, env={**os.environ, "NUMBA_NUM_THREADS": "1"})
    print(proc.stdout, proc.stderr[-3000:])
    assert proc.returncode == 0, proc.stderr[-3000:]
