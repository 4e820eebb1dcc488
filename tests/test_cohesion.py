"""SJKR cohesion (``cohesion sjkr``) end to end: the scene field, the deck, ``lgh check``,
and both engines on a small hopper whose beads are cohesive enough to arch.

The contact law itself (the cohesion force, where LIGGGHTS adds it and what the Coulomb
limit sees) is checked step by step against LIGGGHTS in test_reference_liggghts.py
(case "cohesion")."""
from __future__ import annotations

import math
import subprocess
from pathlib import Path

import pytest

from wrapper import load_scene, run_scene
from wrapper.deck import render_deck
from wrapper.hertz import effective_modulus
from wrapper.scene import scene_from_dict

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
        "sjkr: 1e+06 J/m^3 (glass-glass; at rest ~1.56% overlap), 1e+06 J/m^3 (glass-steel; at rest ~1.21% overlap)"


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


#: J/m^3: cohesive, yet the tiny hopper still flows (LIGGGHTS lets 126 of 200 out in 0.2 s)
FLOWING = 3e5


@pytest.mark.liggghts
def test_cohesive_bed_discharges_on_the_same_trajectory_in_both_engines(tmp_path):
    # The decks as the wrapper renders them, not hand-written ones: LIGGGHTS fills and
    # settles the cohesive tiny hopper and saves the bed; both engines load it, pull the
    # plug and discharge 0.025 s (~2200 steps) with thermo every 44 steps.  Many beads,
    # pair and mesh-wall cohesion, neighbour-list rebuilds: the kinetic energies must
    # agree to LIGGGHTS' printed digits until the flow's chaos parts them.
    data = case_dict("tiny_hopper")
    for c in data["contacts"]:
        c["cohesion_energy_density"] = FLOWING
    bed_data = dict(data, name="tiny_cohesive_bed", stages=data["stages"][:2] + [{"kind": "save"}])
    bed_run = run_scene(scene_from_dict(bed_data), "liggghts", out=tmp_path)
    assert bed_run.ok, bed_run.meta["error"]
    bed = Path(bed_run.meta["run_dir"]) / "bed.dump"
    stages = [{"kind": "load", "file": str(bed)}, {"kind": "open", "remove": ["plug"]},
              {"kind": "discharge", "duration": 0.025}]
    scene = scene_from_dict(dict(data, name="tiny_cohesive_from_bed", stages=stages,
                                 measure=dict(data["measure"], thermo_interval=0.0005)))
    runs = {e: run_scene(scene, e, out=tmp_path) for e in ("liggghts", "reference")}
    for e, r in runs.items():
        assert r.ok, (e, r.meta["error"])
    m = runs["liggghts"].thermo.merge(runs["reference"].thermo, on="step", suffixes=("_l", "_r"))
    early = m[m["step"] <= 2000]
    assert len(early) >= 40 and early["ke_l"].min() > 0
    rel = ((early["ke_r"] - early["ke_l"]).abs() / early["ke_l"]).max()
    # 1e-6 over 2000 steps: measured 3.1e-8 (LIGGGHTS prints 8 digits) to step 2000, 4.6e-8
    # to 2500, 1.8e-7 to 3000; 1e-6 is first passed at step 3476, as the flow amplifies
    # rounding.  Cohesion 10 % weaker in the reference gave 3e-2 at step 44, 1 % weaker 7e-4
    # at 44 and 2e-2 by step 440, none at all a factor 5, wall cohesion alone 1 % weaker
    # 5.5e-2: any difference in the rendered deck or the law shows.
    assert rel < 1e-6, rel


def _rest_overlap(force, d_max):
    # the overlap d at which Hertz repulsion and the cohesion force cancel (bisection)
    lo, hi = 0.0, d_max
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if force(mid) < 0 else (lo, mid)
    return lo


@pytest.mark.parametrize("ced", [3e5, 2e6])
def test_rest_overlap_estimate_against_the_contact_law(tmp_path, ced):
    # Scene.cohesion_overlaps (what lgh check refuses on) against the overlap where the
    # solver's own SJKR force and LIGGGHTS' Hertz force 4/3 E* sqrt(R*) d^1.5 cancel, for the
    # glass pair and the glass-steel wall of tiny_hopper (r 1.5 mm)
    from reference_solver.contact import sjkr_pair, sjkr_wall
    pair_f = getattr(sjkr_pair, "py_func", sjkr_pair)
    wall_f = getattr(sjkr_wall, "py_func", sjkr_wall)
    scene = load_scene(cohesive_hopper(tmp_path, ced))
    r = scene.min_radius
    g, st = scene.materials["glass"], scene.materials["steel"]
    e_gg = effective_modulus(g.youngs_modulus, g.poisson_ratio, g.youngs_modulus, g.poisson_ratio)
    e_gs = effective_modulus(g.youngs_modulus, g.poisson_ratio, st.youngs_modulus, st.poisson_ratio)
    exact = {
        0: _rest_overlap(lambda d: 4 / 3 * e_gg * math.sqrt(r / 2) * d**1.5 + pair_f(2 * r - d, r, r, ced), r) / r,
        1: _rest_overlap(lambda d: 4 / 3 * e_gs * math.sqrt(r) * d**1.5 + wall_f(r - d, r, ced), r) / r,
    }
    est = dict(scene.cohesion_overlaps())
    assert est.keys() == exact.keys()
    for i, frac in est.items():
        # the estimate takes the contact circle's area to first order (2 pi R* d); the exact
        # area is smaller by a fraction d/(4 r) (pair) or d/(2 r) (wall), and the rest overlap
        # goes as the area squared: so it overstates by about half the overlap fraction (pair)
        # or the fraction itself (wall), never understates (measured, pair / wall: 0.07 % /
        # 0.11 % at 3e5 J/m^3, 3.1 % / 4.8 % at 2e6, where the fractions are 6.2 % / 4.8 %)
        assert exact[i] <= frac <= exact[i] * (1 + 1.5 * frac), (i, frac, exact[i])


def test_cohesion_that_would_crush_the_beads_is_refused(tmp_path):
    # 1e7 J/m^3 on these soft beads: at rest about 160 % overlap; refused before anything runs
    path = cohesive_hopper(tmp_path, 1e7)
    out = subprocess.run(lgh_command() + ["check", str(path)], capture_output=True, text=True)
    assert out.returncode != 0
    assert str(path) in out.stderr and "contacts[0].cohesion_energy_density" in out.stderr, out.stderr
    assert "contacts[1].cohesion_energy_density" in out.stderr, out.stderr
