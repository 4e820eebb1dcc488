"""numba's kernel cache shared by processes, and the suite's kernel variants compiled ahead."""
from __future__ import annotations

import json
import multiprocessing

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
    wrong = [(k, files.load(k)) for who in "ab" for i in range(count)
             for k in [f"{who}-{i}"] if files.load(k) != (who, i)]
    if locked:
        assert not wrong, wrong[:5]
        assert jit.lock_cache_writes()  # installed once: installing again changes nothing
        assert caching.IndexDataCacheFile.save is locked_save
    else:
        # 2 x 150 saves at once lost or mixed entries in every trial run (tens of them);
        # if this ever sees none, the race is gone from numba and the lock not needed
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
