"""Deck rendering: golden decks, exact numbers, seeds, strictness, meshes."""
from __future__ import annotations

import re

import jinja2
import numpy as np
import pytest

from helpers import CASES, ROOT, TEST_CASES, case_dict
from wrapper import geometry
from wrapper.deck import _environment, is_prime, prime_seed, processor_grid, render_deck
from wrapper.scene import load_scene, scene_from_dict

GOLDEN = ROOT / "tests" / "golden"
CASE_FILES = sorted(CASES.glob("*.toml")) + sorted(TEST_CASES.glob("*.toml"))


@pytest.mark.parametrize("case", CASE_FILES, ids=lambda p: p.stem)
def test_matches_golden_deck(case):
    golden = GOLDEN / f"{case.stem}.lgh"
    assert golden.exists(), f"no golden deck for {case.name}: run `make golden` and review it"
    assert render_deck(load_scene(case)).text == golden.read_text()


def test_timestep_and_moduli_exact():
    scene = load_scene(CASES / "hopper_small.toml")
    text = render_deck(scene).text
    dt = float(re.search(r"^timestep\s+(\S+)$", text, re.M).group(1))
    assert dt == scene.timestep  # exact: floats are written with repr
    e = re.search(r"youngsModulus peratomtype (\S+) (\S+)", text).groups()
    assert [float(x) for x in e] == [5.0e7, 2.0e8]


def test_seeds_are_distinct_primes():
    text = render_deck(load_scene(CASES / "packing_box.toml")).text
    seeds = [int(s) for s in re.findall(r"particletemplate/sphere (\d+)", text)]
    seeds += [int(s) for s in re.findall(r"particledistribution/discrete/\w+ (\d+)", text)]
    seeds += [int(s) for s in re.findall(r"insert/pack seed (\d+)", text)]
    assert len(seeds) == 5 + 2
    assert len(set(seeds)) == len(seeds)
    assert all(s > 10000 and is_prime(s) for s in seeds)


def test_prime_seed_deterministic():
    assert prime_seed(1, 2) == prime_seed(1, 2)
    assert prime_seed(1, 2) != prime_seed(2, 2)


def test_strict_undefined():
    tmpl = _environment().from_string("fix x all gravity {{ missing }}")
    with pytest.raises(jinja2.UndefinedError):
        tmpl.render()


def test_rolling_friction_only_when_set():
    plain = render_deck(load_scene(CASES / "hopper_small.toml")).text
    rolling = render_deck(load_scene(CASES / "packing_box.toml")).text
    assert "rolling_friction" not in plain and "coefficientRollingFriction" not in plain
    assert "pair_style      gran model hertz tangential history rolling_friction cdt" in rolling
    assert rolling.count("rolling_friction cdt") == 1 + 5  # pair style and the five walls


def test_every_line_is_a_known_command():
    """No line of a rendered deck starts with anything but a command we generate."""
    allowed = {"atom_style", "atom_modify", "boundary", "newton", "communicate", "units",
               "processors", "region",
               "create_box", "neighbor", "neigh_modify", "fix", "pair_style", "pair_coeff",
               "timestep", "variable", "compute", "thermo_style", "thermo", "thermo_modify",
               "compute_modify", "dump", "dump_modify", "undump", "print", "run", "label", "if",
               "next", "jump", "unfix"}
    for case in CASE_FILES:
        for line in render_deck(load_scene(case)).text.splitlines():
            if line and not line.startswith("#"):
                assert line.split()[0] in allowed, line


def test_processor_grid_never_cuts_along_gravity():
    # one rank along an axis-aligned gravity, whichever axis and sign; LIGGGHTS chooses otherwise
    assert processor_grid((0.0, 0.0, -9.81)) == "* * 1"
    assert processor_grid((9.81, 0.0, 0.0)) == "1 * *"
    assert processor_grid((0.0, -1.0, 0.0)) == "* 1 *"
    assert processor_grid((0.0, 3.0, -9.81)) == "* * *"
    assert processor_grid((0.0, 0.0, 0.0)) == "* * *"
    data = case_dict("hopper_small")
    data["domain"]["gravity"] = [-9.81, 0.0, 0.0]
    assert "\nprocessors      1 * *\n" in render_deck(scene_from_dict(data)).text


def test_hopper_mesh_geometry():
    scene = load_scene(CASES / "hopper_small.toml")
    w = scene.wall("hopper")
    tris = geometry.hopper_triangles(w)
    assert tris.shape == (4 * w.segments, 3, 3)
    pts = tris.reshape(-1, 3)
    r = np.hypot(pts[:, 0], pts[:, 1])
    z = pts[:, 2]
    # Vertices lie on the two design radii at their heights (1e-12 m: rounding of cos/sin).
    at_orifice = np.isclose(z, w.z_orifice)
    assert np.allclose(r[at_orifice], w.orifice_diameter / 2, atol=1e-12)
    assert np.allclose(r[~at_orifice], w.barrel_diameter / 2, atol=1e-12)
    # No degenerate triangles.
    area = 0.5 * np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1)
    assert area.min() > 0


def test_stl_round_trip(tmp_path):
    tris = geometry.hopper_triangles(load_scene(CASES / "silo_flat.toml").wall("silo"))
    geometry.write_stl(tris, tmp_path / "m.stl")
    back = geometry.read_stl(tmp_path / "m.stl")
    assert back.shape == tris.shape
    # 1e-15 m: ASCII STL written with repr round-trips doubles exactly, up to -0.0 vs 0.0.
    assert np.allclose(back, tris, atol=1e-15, rtol=0)


def test_user_stl_scaled(tmp_path):
    tris = geometry.square_triangles((0.0, 0.0), 10.0, 5.0)  # in mm
    geometry.write_stl(tris, tmp_path / "lid.stl")
    data = case_dict("tiny_hopper")
    data["walls"].append({"kind": "stl", "name": "lid", "material": "steel", "file": "lid.stl",
                          "units": "mm"})
    scene = scene_from_dict(data, source_dir=str(tmp_path))
    deck = render_deck(scene)
    assert "fix             mesh_lid all mesh/surface file meshes/lid.stl type 2" in deck.text
    assert np.allclose(deck.meshes["meshes/lid.stl"], tris * 1e-3)
