"""Chung & Ooi impact benchmarks on both engines (tests 1 and 4 here; `lgh verify` runs 1-4)."""
import math

import pandas as pd
import pytest

from wrapper.verify import Impact, hertz, rigid_body_oblique, run_verify

pytestmark = pytest.mark.liggghts


def test_hertz_closed_forms():
    imp = Impact(1, "x", "glass", 0.01, 10.0)
    h = hertz(imp)
    # Fmax = 4/3 E* sqrt(R*) dmax^1.5 and tc = 2.868 (m*^2 / (R* E*^2 v))^0.2, by hand:
    estar = 1 / (2 * (1 - 0.2**2) / 4.8e10)
    m = 2800 * 4 / 3 * math.pi * 0.01**3 / 2
    dmax = (15 * m * 100 / (16 * estar * math.sqrt(0.005))) ** 0.4
    assert h["max_overlap_m"] == pytest.approx(dmax, rel=1e-12)
    assert h["max_force_N"] == pytest.approx(4 / 3 * estar * math.sqrt(0.005) * dmax**1.5, rel=1e-12)


def test_rigid_body_regimes():
    slide = rigid_body_oblique(Impact(4, "x", "alumina", 0.0025, 3.9, 60, True, 0.98, 0.092))
    stick = rigid_body_oblique(Impact(4, "x", "alumina", 0.0025, 3.9, 10, True, 0.98, 0.092))
    assert slide["sliding"] == 1.0 and stick["sliding"] == 0.0
    vn = 3.9 * math.cos(math.radians(60))
    assert slide["rebound_omega_rad_s"] == pytest.approx(5 * 0.092 * 1.98 * vn / (2 * 0.0025), rel=1e-12)


@pytest.fixture(scope="module")
def table(tmp_path_factory):
    return run_verify(tmp_path_factory.mktemp("verify"), tests=(1, 4))


def test_analytic_checks_pass_on_both_engines(table):
    checked = table[table["passed"].notna() & (table["engine"] != "reference vs liggghts")]
    assert set(checked["engine"]) == {"liggghts", "reference"}
    assert len(checked) >= 2 * (2 * 5 + 3 * 2)  # t1: 2 cases x 5 checks; t4: 3 sliding angles x 2
    bad = checked[checked["passed"] != True]  # noqa: E712
    assert bad.empty, bad[["case", "engine", "quantity", "rel_err", "tolerance"]].to_string()


def test_engines_agree_step_for_step(table):
    agree = table[table["engine"] == "reference vs liggghts"]
    # every case (sticking regime included) and quantity is compared
    assert set(agree["case"]) == set(table.loc[table["test"].isin([1, 4]), "case"])
    assert (agree["passed"] == True).all(), agree[agree["passed"] != True].to_string()  # noqa: E712


def test_report_lists_every_deviation(table, tmp_path_factory):
    out = next(p for p in tmp_path_factory.getbasetemp().iterdir() if p.name.startswith("verify"))
    md = (out / "report.md").read_text()
    informative = table[table["passed"].isna()]
    assert len(informative) > 0
    # every informative row (sticking regime) appears with its reason
    for case in informative["case"].unique():
        assert case in md
    assert "sticking regime" in md and (out / "report.html").stat().st_size > 10_000
