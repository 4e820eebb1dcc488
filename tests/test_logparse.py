"""Unit tests of wrapper.logparse against real LIGGGHTS 3.8.0 logs (tests/data/logs/README.md).

Thermo values are compared with ``==``: the parser turns the printed decimal
into a float with float() and does no arithmetic, so the value is exactly
float(<the text in the log>).
"""
from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from wrapper.logparse import (
    LogData,
    discharge_from_thermo,
    parse_log,
    parse_log_file,
    parse_massflow_file,
)
from wrapper.result import DISCHARGE_COLUMNS, TIMINGS_COLUMNS

LOGS = Path(__file__).parent / "data" / "logs"


def read(name: str) -> str:
    return (LOGS / name).read_text()


def row(log: LogData, run_index: int, step: int) -> pd.Series:
    rows = log.thermo[(log.thermo.run_index == run_index) & (log.thermo.step == step)]
    assert len(rows) == 1
    return rows.iloc[0]


# ------------------------------------------------------------------ thermo


def test_version():
    log = parse_log_file(LOGS / "packing.log")
    assert log.version == "3.8.0"
    assert log.version_line.startswith("LIGGGHTS (Version LIGGGHTS-PUBLIC 3.8.0, compiled")


def test_packing_thermo_blocks_and_values():
    log = parse_log_file(LOGS / "packing.log")
    # thermo_style custom step atoms ke c_1 vol: header "Step Atoms KinEng 1 Volume"
    assert list(log.thermo.columns) == ["run_index", "stage", "step", "atoms", "ke", "c_1", "vol"]
    # run 1 (insertion), run 50000 (growth), run 20000 (relax); thermo every 1000 steps
    assert log.thermo.groupby("run_index").size().to_dict() == {0: 2, 1: 52, 2: 22}
    assert log.thermo.stage.isna().all()  # the tutorial prints no LGH_STAGE marker
    r = row(log, 1, 35000)  # log line 166
    assert r.atoms == 338
    assert r.ke == 0.0095466871
    assert r.c_1 == 0.0069296167
    assert r.vol == 0.0015
    # The last row of a run is repeated as the first row of the next: both kept.
    assert row(log, 1, 50001).ke == row(log, 2, 50001).ke == 0.018859332
    assert log.thermo.step.dtype == np.int64 and log.thermo.atoms.dtype == np.int64
    assert not log.ended_mid_run
    assert log.errors == [] and log.error_line is None


def test_mpi_log_thermo_and_runs():
    log = parse_log_file(LOGS / "chute_wear_np2.log")
    assert (log.runs.procs == 2).all()
    r = row(log, 1, 98000)  # log line 399
    assert (r.atoms, r.ke, r.c_1, r.vol) == (835, 0.046589083, 0.0078034648, 0.132)
    last = log.runs.iloc[-1]
    assert (last.run_index, last.steps, last.atoms) == (1, 99999, 837)
    assert (last.total_neighbors, last.neighbor_list_builds, last.dangerous_builds) == (447, 2122, 0)
    assert last.ave_neighs_per_atom == 0.53405
    # the ranks' atom counts (log lines 87 and 415): 13 and 0 atoms, then 477 and 360
    assert list(log.runs.atoms_per_rank_max) == [13.0, 477.0]
    assert list(log.runs.atoms_per_rank_min) == [0.0, 360.0]


def test_columns_change_between_blocks_stages_and_variables():
    log = parse_log_file(LOGS / "outlet.log")
    # fill: custom step atoms ke; discharge: custom step time atoms ke f_mf[1] f_mf[2]
    # (header "Step Time Atoms KinEng mf[1] mf[2]"; names come from the echoed command)
    assert list(log.thermo.columns) == [
        "run_index", "stage", "step", "atoms", "ke", "time", "f_mf[1]", "f_mf[2]"]
    fill = log.thermo[log.thermo.run_index == 0]
    discharge = log.thermo[log.thermo.run_index == 1]
    assert fill[["time", "f_mf[1]", "f_mf[2]"]].isna().all().all()
    assert discharge[["time", "f_mf[1]", "f_mf[2]"]].notna().all().all()
    assert log.thermo.atoms.dtype == np.int64  # every block prints atoms: no missing value
    r = row(log, 1, 10000)  # log line 110
    assert (r.time, r.atoms, r.ke, r["f_mf[1]"], r["f_mf[2]"]) == (0.1, 146, 0.047078871, 0.036191147, 54)
    assert row(log, 0, 3000).ke == 0.00580289

    # Only the bare printed lines count: not the echoed `print "LGH_STAGE fill"`,
    # nor the comment "# LGH_STAGE / LGH_VAR markers" echoed from the deck.
    assert log.stages == [("fill", 0), ("discharge", 1)]
    assert set(fill.stage) == {"fill"} and set(discharge.stage) == {"discharge"}
    assert log.variables == {"mass_out": [0.134041286553164], "count_out": [200.0]}
    assert log.warnings == [
        "WARNING: New thermo_style command, previous thermo_modify settings will be lost "
        "(./src/output.cpp:725)"]


def test_header_names_without_echoed_thermo_style():
    # With `echo none` the thermo_style command is not in the log: names are mapped
    # back from the header, where f_mf[1] prints as "mf[1]".
    text = "\n".join(l for l in read("outlet.log").split("\n") if not l.startswith("thermo_style"))
    log = parse_log(text + "\n")
    assert list(log.thermo.columns) == [
        "run_index", "stage", "step", "atoms", "ke", "time", "mf[1]", "mf[2]"]
    assert row(log, 1, 10000)["mf[2]"] == 54


def test_killed_run_keeps_rows_so_far():
    text = read("chute_wear_killed.log")
    assert not text.endswith("\n")  # SIGKILL left a block-buffered log cut mid-line
    log = parse_log(text)
    assert log.ended_mid_run
    assert log.runs.run_index.tolist() == [0]  # only the 1-step run finished
    complete_rows = re.findall(r"^ +(\d+) +\d+ +\S+ +\S+ +\S+ *$", text.rsplit("\n", 1)[0], re.M)
    assert log.thermo.step.iloc[-1] == int(complete_rows[-1])
    assert log.thermo.run_index.iloc[-1] == 1
    assert log.error_line is None


def test_failed_run_error_line():
    log = parse_log_file(LOGS / "outlet_failed.log")
    assert log.error_line == (
        "ERROR: Fix massflow/mesh (id mf): expecting keyword 'vec_side' "
        "(./src/fix_massflow_mesh.cpp:232)")
    assert log.errors == [log.error_line]
    assert log.thermo.run_index.unique().tolist() == [0]  # the fill run finished, then the error
    assert len(log.runs) == 1
    assert log.stages == [("fill", 0), ("discharge", 1)]  # the marker came before the failing fix


def test_error_on_proc_and_later_errors():
    # Synthetic: the format of error->one(), which no golden log triggers.
    log = parse_log(
        "LIGGGHTS (Version LIGGGHTS-PUBLIC 3.8.0, compiled x)\n"
        "ERROR on proc 1: Out of range atoms - cannot compute PPPM (./src/pppm.cpp:1)\n"
        "ERROR: second one\n")
    assert log.error_line == "ERROR on proc 1: Out of range atoms - cannot compute PPPM (./src/pppm.cpp:1)"
    assert len(log.errors) == 2


# ------------------------------------------------------------------ timings


def test_timing_breakdown_values():
    # Numbers from chute_wear_np2.log lines 406-413 (change them if the log is regenerated).
    last = parse_log_file(LOGS / "chute_wear_np2.log").runs.iloc[-1]
    assert last.loop_s == 12.1603
    assert (last.pair_s, last.pair_pct) == (0.262715, 2.16043)
    assert (last.other_s, last.other_pct) == (7.17863, 59.0332)
    assert math.isnan(last.modify_s)  # LIGGGHTS 3.8 prints no Modify line


@pytest.mark.parametrize("name", ["packing.log", "chute_wear_np2.log", "outlet.log", "outlet_np2.log"])
def test_timings_fractions_sum_to_one(name):
    log = parse_log_file(LOGS / name)
    timings = log.timings()
    assert list(timings.columns) == TIMINGS_COLUMNS
    assert timings.phase.tolist() == ["pair", "neigh", "comm", "output", "other"]
    # Other is printed as loop time minus the other phases, so the phases add up to
    # the loop time except for print rounding: seconds and percents are printed with
    # 6 significant digits, i.e. up to 5e-6 relative error per printed number.
    assert timings.fraction.sum() == pytest.approx(1.0, abs=1e-4)
    pct = log.runs[[f"{p}_pct" for p in ["pair", "neigh", "comm", "output", "other"]]].sum(axis=1)
    assert np.allclose(pct, 100.0, atol=1e-2)  # same reason: percents rounded to 6 digits
    assert timings.seconds.sum() == pytest.approx(log.runs.loop_s.sum(), rel=1e-4)  # same reason


def test_timings_of_log_without_runs_is_empty():
    timings = parse_log("").timings()
    assert timings.empty and list(timings.columns) == TIMINGS_COLUMNS


def test_modify_line_and_loop_line_variants():
    # Synthetic: LAMMPS-style "Modify time" and a Loop line without "finish time".
    log = parse_log(
        "Step Atoms\n0 1\n10 1\n"
        "Loop time of 2 on 1 procs for 10 steps with 1 atoms\n"
        "Pair  time (%) = 1 (50)\nModify time (%) = 0.5 (25)\nOther time (%) = 0.5 (25)\n")
    t = log.timings().set_index("phase")
    assert t.loc["modify", "seconds"] == 0.5 and t.loc["modify", "fraction"] == 0.25
    assert log.runs.finish_time.iloc[0] is None


# ------------------------------------------------------------------ robustness

FULL_LOGS = {name: read(name) for name in ["outlet.log", "packing.log", "outlet_failed.log"]}
FULL = {name: parse_log(text) for name, text in FULL_LOGS.items()}


def assert_thermo_prefix(part: pd.DataFrame, full: pd.DataFrame) -> None:
    expected = full.iloc[: len(part)][list(part.columns)].reset_index(drop=True)
    pd.testing.assert_frame_equal(part.reset_index(drop=True), expected, check_dtype=False)


@settings(max_examples=200, deadline=None)  # deadline off: parse time varies with CI load
@given(name=st.sampled_from(sorted(FULL_LOGS)), cut=st.floats(0, 1))
def test_truncated_log_is_a_prefix(name, cut):
    text = FULL_LOGS[name]
    part = parse_log(text[: int(cut * len(text))])
    full = FULL[name]
    assert_thermo_prefix(part.thermo, full.thermo)
    core = ["run_index", "loop_s", "procs", "steps", "atoms"]
    pd.testing.assert_frame_equal(part.runs[core], full.runs[core].iloc[: len(part.runs)])
    assert part.stages == full.stages[: len(part.stages)]
    for k, v in part.variables.items():
        assert v == full.variables[k][: len(v)]
    # The last WARNING/ERROR line may itself be cut: it is kept as a prefix of the full line.
    for got, want in ((part.warnings, full.warnings), (part.errors, full.errors)):
        assert got[:-1] == want[: len(got) - 1]
        if got:
            assert want[len(got) - 1].startswith(got[-1])
    part.timings()


NOISE = [
    "insertion: proc 0 at 10 %",
    "INFO: Particle insertion ins: inserted 13 particle templates (mass 9.725847e-04) at step 1",
    " - a total of 435 particle templates (mass 3.435986e-02) inserted so far.",
    'print "LGH_STAGE bogus"',  # an echoed print command: not a marker
    "# LGH_VAR bogus 1",
    "The radius grow rate is 1.00026291903569",
    "Histogram: 1 0 0 0 0 0 0 0 0 0",
    "**FixMassflowMesh: > 1 process -  will write to multiple files",
    "1000 338 abc",  # starts like a row, is not one
    "7 8",  # numbers, but fewer than any header here has
    "",
]
# Free text that cannot be read as any line the parser acts on: it starts with "x".
noise_line = st.one_of(
    st.sampled_from(NOISE),
    st.text(st.characters(blacklist_categories=["Cs"], blacklist_characters="\n\r"), max_size=40)
    .map(lambda s: "x" + s),
)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(name=st.sampled_from(sorted(FULL_LOGS)), data=st.data())
def test_interleaved_noise_lines_change_nothing(name, data):
    lines = FULL_LOGS[name].split("\n")
    inserts = data.draw(st.lists(st.tuples(st.integers(0, len(lines) - 1), noise_line), max_size=30))
    for at, noise in sorted(inserts, reverse=True):
        lines.insert(at, noise)
    log = parse_log("\n".join(lines))
    full = FULL[name]
    pd.testing.assert_frame_equal(log.thermo, full.thermo)
    pd.testing.assert_frame_equal(log.runs, full.runs)
    assert (log.stages, log.variables, log.warnings, log.errors) == (
        full.stages, full.variables, full.warnings, full.errors)


@settings(max_examples=200, deadline=None)  # as above
@given(name=st.sampled_from(sorted(FULL_LOGS)), data=st.data())
def test_arbitrary_garbage_never_raises(name, data):
    text = FULL_LOGS[name]
    pieces = data.draw(st.lists(st.tuples(st.integers(0, len(text)), st.one_of(
        st.text(max_size=80),
        st.sampled_from(["\nStep Atoms\n", "\nLoop time of x on 1 procs", "\nPair  time (%) = a (b)\n",
                         "\nLGH_VAR a\n", "\nLGH_STAGE\n", "\nthermo_style custom\n", "\nDangerous builds = 1.5\n",
                         "\nTotal # of neighbors = nan\n", "\x00\ufffd", "\r\n", "\nStep\n1\n2 3\n"]))),
        max_size=20))
    for at, junk in sorted(pieces, reverse=True):
        text = text[:at] + junk + text[at:]
    log = parse_log(text)
    assert list(log.thermo.columns[:2]) == ["run_index", "stage"]
    assert set(log.timings().columns) == set(TIMINGS_COLUMNS)


def test_log_file_with_bad_bytes(tmp_path):
    p = tmp_path / "log.liggghts"
    p.write_bytes(read("outlet.log").encode() + b"\xff\xfe garbage \x00\n")
    pd.testing.assert_frame_equal(parse_log_file(p).thermo, FULL["outlet.log"].thermo)


# ------------------------------------------------------------------ massflow


def test_massflow_file_serial():
    log = parse_log_file(LOGS / "outlet.log")
    flow = parse_massflow_file(LOGS / "outlet_massflow.txt", density=2500.0)
    assert list(flow.columns) == DISCHARGE_COLUMNS
    assert flow.count_out.tolist() == list(range(1, 201))
    assert flow.time.is_monotonic_increasing
    assert flow.time.iloc[0] == 0.07751  # first data line: "90  0.07751  0.008 ..."
    # All 200 spheres have d = 0.008 m, printed exactly by %4.4g: the mass matches the
    # fix's own total (printed with 15 digits) up to summation rounding.
    assert flow.mass_out.iloc[-1] == pytest.approx(log.variables["mass_out"][0], rel=1e-12)
    assert flow.mass_out.is_monotonic_increasing


def test_massflow_file_agrees_with_thermo_count():
    log = parse_log_file(LOGS / "outlet.log")
    flow = parse_massflow_file(LOGS / "outlet_massflow.txt")
    assert flow.mass_out.isna().all()  # no density given: the file holds no mass
    discharge = log.thermo[log.thermo.run_index == 1]
    for t, count in zip(discharge.time, discharge["f_mf[2]"]):
        # The file prints time with 4 significant digits (%4.4g): an event within
        # 5e-4 relative of a thermo time may lie on either side of it.
        lo = (flow.time < t * (1 - 5e-4)).sum()
        hi = (flow.time <= t * (1 + 5e-4)).sum()
        assert lo <= count <= hi


def test_massflow_per_rank_files_are_merged():
    flow = parse_massflow_file(str(LOGS / "outlet_np2_massflow.txt"), density=2500.0)
    ranks = [parse_massflow_file(LOGS / f"outlet_np2_massflow.txt.{r}") for r in (0, 1)]
    assert all(len(r) > 0 for r in ranks)  # `processors * 1 1` split the outlet between ranks
    assert len(flow) == sum(len(r) for r in ranks) == 200
    assert flow.time.is_monotonic_increasing
    np2 = parse_log_file(LOGS / "outlet_np2.log")
    assert flow.mass_out.iloc[-1] == pytest.approx(np2.variables["mass_out"][0], rel=1e-12)  # as above


def test_massflow_text_truncated_and_empty():
    text = read("outlet_massflow.txt")
    lines = text.split("\n")
    cut = "\n".join(lines[:11]) + "\n" + lines[11][:9]  # header, 10 events, a cut line
    assert len(parse_massflow_file(cut)) == 10
    empty = parse_massflow_file(lines[0] + "\n")  # header only (a rank that counted nothing)
    assert empty.empty and list(empty.columns) == DISCHARGE_COLUMNS
    # Without writeTime there is no time column in the file.
    no_time = parse_massflow_file("# ID diameter x y z u v w  (ex ey ez, color)\n"
                                  "90 0.008 0.00235 -0.02156 -0.02 0 0 -0.7603\n", density=1000.0)
    assert math.isnan(no_time.time.iloc[0])
    assert no_time.mass_out.iloc[0] == pytest.approx(1000.0 * math.pi / 6 * 0.008**3, rel=1e-15)  # float rounding


def test_massflow_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError):
        parse_massflow_file(tmp_path / "nothing.txt")


def test_discharge_from_thermo_columns():
    log = parse_log_file(LOGS / "outlet.log")
    discharge = discharge_from_thermo(log.thermo, "mf")
    assert list(discharge.columns) == DISCHARGE_COLUMNS
    assert discharge.time.iloc[0] == 0.03 and discharge.time.is_unique
    assert discharge.mass_out.is_monotonic_increasing and discharge.count_out.is_monotonic_increasing
    assert (discharge.mass_out.iloc[-1], discharge.count_out.iloc[-1]) == (0.13404129, 200)
    assert discharge_from_thermo(log.thermo, "nosuchfix").empty
