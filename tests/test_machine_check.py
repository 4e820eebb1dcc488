"""The machine check: n copies of a fixed loop at once, against one alone."""
import math
import os

from wrapper.machine_check import machine_check, summary


def test_oversubscribed_copies_share_the_cores():
    # twice as many copies as cores must run concurrently and share them: efficiency near
    # 1/2.  0.75 leaves room for the copies' start-up skew and a noisy machine, while copies
    # run one after another (or not at once) would give ~1.
    cores = os.cpu_count() or 1
    check = machine_check([1, 2 * cores], "now")
    assert list(check.workers) == [1, 2 * cores]
    one, many = check.iloc[0], check.iloc[1]
    assert one.efficiency == 1.0 and one.loop_s > 0 and math.isfinite(one.loop_s)
    assert 0.0 < many.efficiency < 0.75
    assert many.slowest_s >= many.loop_s
    assert summary(check) == f"now: {2 * cores} workers {100 * many.efficiency:.0f} %"
