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


def test_cpu_ticks_reads_the_first_line_of_proc_stat(tmp_path):
    from wrapper.machine_check import cpu_ticks, steal_pct

    # /proc/stat's layout (proc(5)): user nice system idle iowait irq softirq steal guest
    # guest_nice; guest time is already counted in user, so the total stops at steal
    stat = tmp_path / "stat"
    stat.write_text("cpu  100 1 20 300 4 0 5 70 9 9\ncpu0 50 0 10 150 2 0 2 35 0 0\n")
    assert cpu_ticks(stat) == (500, 70)
    assert cpu_ticks(tmp_path / "missing") is None
    stat.write_text("intr 1 2 3\n")
    assert cpu_ticks(stat) is None
    # 30 of 120 ticks stolen between the readings; no tick passed, or a reading missing: NaN
    assert steal_pct((500, 70), (620, 100)) == 25.0
    assert math.isnan(steal_pct((500, 70), (500, 70)))
    assert math.isnan(steal_pct(None, (620, 100)))


def test_cpu_ticks_of_this_machine_count_a_busy_loop():
    import time

    from wrapper.machine_check import cpu_ticks, steal_pct

    before = cpu_ticks()
    if before is None:
        import pytest
        pytest.skip("no /proc/stat here (not Linux): steal time is not recorded")
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < 0.3:
        pass
    after = cpu_ticks()
    # 0.3 s of one busy core is 30 ticks at the usual 100 Hz; 15 leaves room for the tick
    # phase, and a total that did not grow (a wrong column read) fails
    assert after[0] - before[0] >= 15
    assert 0.0 <= steal_pct(before, after) <= 100.0


def test_steal_note_names_the_worst_run_and_those_above_the_limit():
    import pandas as pd

    from wrapper.machine_check import steal_note

    rows = [dict(engine="reference", strategy="owner", workers=w, repeat=r, steal_pct=s)
            for (w, r, s) in [(1, 0, 0.0), (2, 0, 0.2), (1, 1, 0.1), (2, 1, 3.5), (1, 2, 0.1)]]
    note = steal_note(pd.DataFrame(rows))
    assert "median 0.1 %, at most 3.5 % (reference owner x2 repeat 1)" in note
    assert "1 of 5 runs above 1 %" in note
    calm = steal_note(pd.DataFrame(rows[:3]))
    assert "at most 0.2 %" in calm and "none above 1 %" in calm
    assert "none in any of the 5 runs" in steal_note(pd.DataFrame(rows).assign(steal_pct=0.0))
    assert steal_note(pd.DataFrame(rows).drop(columns="steal_pct")) == ""
    assert steal_note(pd.DataFrame(rows).assign(steal_pct=float("nan"))) == ""
