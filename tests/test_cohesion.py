"""SJKR cohesion (``cohesion sjkr``) end to end: the scene field, the deck, ``lgh check``,
and both engines on a small hopper whose beads are cohesive enough to arch.

The contact law itself (the cohesion force, where LIGGGHTS adds it and what the Coulomb
limit sees) is checked step by step against LIGGGHTS in test_reference_liggghts.py
(case "cohesion")."""
from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from wrapper import load_scene, run_scene
from wrapper.deck import render_deck

from helpers import TEST_CASES, case_dict, lgh_command, to_toml

#: J/m^3: at this energy density the beads of tiny_hopper (r 1.5 mm, 5 diameters of
#: orifice) arch over the orifice in both engines (measured: 0 beads out of 200 in 0.2 s
#: of discharge, against 153 (LIGGGHTS) and 140 (reference) without cohesion; 3e5 J/m^3
#: still let 126 out in LIGGGHTS)
ARCHING = 1e6


def cohesive_hopper(tmp_path: Path, ced: float | None) -> Path:
    data = case_dict("tiny_hopper")
    name = "tiny_hopper_plain" if ced is None else "tiny_hopper_cohesive"
    data["name"] = name
    if ced is not None:
        for c in data["contacts"]:
            c["cohesion_energy_density"] = ced
    path = tmp_path / f"{name}.toml"
    path.write_text(to_toml(data))
    return path


def test_deck_has_cohesion_only_when_set(tmp_path):
    plain = render_deck(load_scene(TEST_CASES / "tiny_hopper.toml")).text
    assert "cohesion" not in plain
    text = render_deck(load_scene(cohesive_hopper(tmp_path, ARCHING))).text
    assert "pair_style      gran model hertz tangential history cohesion sjkr\n" in text
    # the pair style and both walls (the hopper mesh and the plug)
    assert text.count("tangential history cohesion sjkr") == 3
    # types 1 = glass, 2 = steel; steel-steel never meets (placeholder 0)
    assert ("fix             m6 all property/global cohesionEnergyDensity peratomtypepair 2 "
            "1000000.0 1000000.0 1000000.0 0.0\n") in text


def test_check_says_what_cohesion_is_modelled(tmp_path):
    def line(path):
        out = subprocess.run(lgh_command() + ["check", str(path)], capture_output=True,
                             text=True, check=True).stdout
        return next(x for x in out.splitlines() if x.strip().startswith("cohesion"))
    assert line(TEST_CASES / "tiny_hopper.toml").split(None, 1)[1] == \
        "off: no contact sets cohesion_energy_density"
    assert line(cohesive_hopper(tmp_path, ARCHING)).split(None, 1)[1] == \
        "sjkr: 1e+06 J/m^3 (glass-glass), 1e+06 J/m^3 (glass-steel)"


@pytest.mark.liggghts
@pytest.mark.parametrize("engine", ["liggghts", "reference"])
def test_cohesive_beads_arch_over_the_orifice(engine, tmp_path):
    # the same hopper, the same fill: without cohesion the beads flow (>= 100 of 200 in
    # 0.2 s; measured 153 / 140), with it none leaves (an arch holds)
    counts = {}
    for ced in (None, ARCHING):
        res = run_scene(load_scene(cohesive_hopper(tmp_path, ced)), engine, out=tmp_path / "runs")
        assert res.meta["status"] == "ok", res.meta
        counts[ced] = int(res.discharge["count_out"].iloc[-1])
    assert counts[None] >= 100, counts
    assert counts[ARCHING] == 0, counts
