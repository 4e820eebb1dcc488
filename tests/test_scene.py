"""Scene loading and validation: every bad case gets one clear error naming file, field, reason."""
from __future__ import annotations

import math
import subprocess
from pathlib import Path

import pytest

from helpers import CASES, ROOT, TEST_CASES, case_dict, lgh_command, mutate, write_case
from wrapper.errors import SceneError
from wrapper.scene import load_scene, scene_from_dict

ALL_CASES = sorted(CASES.glob("*.toml")) + sorted(TEST_CASES.glob("*.toml"))


@pytest.mark.parametrize("path", ALL_CASES, ids=lambda p: p.stem)
def test_shipped_cases_validate(path):
    scene = load_scene(path)
    assert scene.timestep > 0
    assert scene.stage_names()[0] == "fill"


def test_required_cases_exist():
    for name in ("hopper_small", "silo_flat", "packing_box"):
        assert (CASES / f"{name}.toml").is_file()


# (dotted path, bad value, substrings the one error line must contain)
BAD = [
    ("materials.glass.poisson_ratio", 0.7, ["materials.glass.poisson_ratio", "(0, 0.5)", "0.7"]),
    ("materials.glass.youngs_modulus", 1e6, ["materials.glass.youngs_modulus", "5e+06", "LIGGGHTS"]),
    ("materials.glass.density", -1.0, ["materials.glass.density", "greater than 0"]),
    ("contacts.0.restitution", 1.5, ["contacts.0.restitution", "(0, 1]"]),
    ("contacts.0.restitution", 0.0, ["contacts.0.restitution", "(0, 1]"]),
    ("contacts.0.friction", -0.1, ["contacts.0.friction", "greater than or equal to 0"]),
    ("contacts.0.cohesion_energy_density", -1.0,
     ["contacts.0.cohesion_energy_density", "greater than or equal to 0"]),
    ("contacts.0.cohesion_energy_density", "1e5 rolling_friction cdt",
     ["contacts.0.cohesion_energy_density", "valid number"]),
    # glass beads this soft, this cohesive, would rest at ~160 % overlap (SJKR against Hertz)
    ("contacts.0.cohesion_energy_density", 1e7,
     ["contacts[0].cohesion_energy_density", "1e+07 J/m^3", "glass-glass", "numerics.max_overlap"]),
    ("particles.material", "sand", ["particles.material", "unknown material 'sand'"]),
    ("walls.0.orifice_diameter", 0.005, ["walls[0].orifice_diameter", "clog"]),
    ("walls.0.kind", "cone", ["walls.0", "cone"]),
    ("numerics.timestep", 1e-4, ["numerics", "Rayleigh time", "unstable"]),
    ("stages.0.count", 100000, ["stages[0]", "solid fraction"]),
    ("stages.0.region.z_max", 0.5, ["stages[0].region", "inside the domain"]),
    ("stages.2.remove", ["lid"], ["stages[2].remove", "no wall named 'lid'"]),
    ("measure.outlet.z", 1.0, ["measure.outlet.z", "inside the domain"]),
    ("domain.lo", [0.1, 0.0, 0.0], ["domain", "lo must be below hi"]),
    # Beads this soft overlap ~20 % of their radius in a worst-case impact.
    ("materials.glass.youngs_modulus", 6e6, ["numerics.max_overlap", "raise youngs_modulus"]),
]


@pytest.mark.parametrize("path,value,expect", BAD, ids=[b[0] + "=" + str(b[1]) for b in BAD])
def test_bad_field_named_with_reason(tmp_path, path, value, expect):
    data = case_dict("hopper_small")
    if path == "numerics.timestep":
        data["numerics"].pop("timestep_rayleigh_fraction")
    p = write_case(tmp_path, mutate(data, path, value))
    with pytest.raises(SceneError) as err:
        load_scene(p)
    msg = str(err.value)
    assert msg.startswith(str(p) + ": "), msg
    assert "\n" not in msg
    for s in expect:
        assert s in msg, f"{s!r} not in {msg!r}"


def test_unknown_key_rejected(tmp_path):
    data = case_dict("hopper_small")
    data["materials"]["glass"]["youngs_modulu"] = 5e7  # the classic misspelling
    p = write_case(tmp_path, data)
    with pytest.raises(SceneError, match=r"materials\.glass\.youngs_modulu: Extra inputs are not permitted"):
        load_scene(p)


def test_unknown_top_level_table_rejected(tmp_path):
    data = case_dict("hopper_small")
    data["launch"] = {"np": 4}  # how to launch never belongs in a scene
    with pytest.raises(SceneError, match="launch: Extra inputs are not permitted"):
        load_scene(write_case(tmp_path, data))


def test_missing_contact_pair(tmp_path):
    data = case_dict("hopper_small")
    data["contacts"] = data["contacts"][:1]
    with pytest.raises(SceneError, match=r"no entry for the pair \(glass, steel\)"):
        load_scene(write_case(tmp_path, data))


def test_first_stage_must_fill(tmp_path):
    data = case_dict("hopper_small")
    data["stages"] = data["stages"][1:]
    with pytest.raises(SceneError, match="first stage must be a fill"):
        load_scene(write_case(tmp_path, data))


def test_count_and_mass_exclusive(tmp_path):
    data = mutate(case_dict("hopper_small"), "stages.0.mass", 0.1)
    with pytest.raises(SceneError, match="exactly one of count or mass"):
        load_scene(write_case(tmp_path, data))


def test_missing_stl_named(tmp_path):
    data = case_dict("hopper_small")
    data["walls"].append({"kind": "stl", "name": "funnel", "material": "steel",
                          "file": "nothere.stl", "units": "mm"})
    with pytest.raises(SceneError, match=r"walls\[2\]\.file: no such file .*nothere\.stl"):
        load_scene(write_case(tmp_path, data))


def test_not_toml(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text("name = \n")
    with pytest.raises(SceneError, match="broken.toml: not valid TOML"):
        load_scene(p)


HOSTILE = [
    "glass\nshell rm -rf /",  # a newline would start a new deck command
    "glass # comment",
    "gl$ass",  # variable expansion
    "gl&ass",  # line continuation
    "shell",  # a LIGGGHTS command word
    "run",
    "a" * 40,
    "",
]


@pytest.mark.parametrize("name", HOSTILE, ids=repr)
@pytest.mark.parametrize("where", ["material", "wall", "scene"])
def test_hostile_names_rejected(tmp_path, name, where):
    data = case_dict("hopper_small")
    if where == "material":
        data["materials"][name] = data["materials"].pop("steel")
    elif where == "wall":
        data["walls"][1]["name"] = name
    else:
        data["name"] = name
    with pytest.raises(SceneError) as err:
        load_scene(write_case(tmp_path, data))
    assert "\n" not in str(err.value)


def test_description_never_reaches_deck():
    from wrapper.deck import render_deck

    data = case_dict("tiny_hopper")
    data["description"] = "x\nshell touch /tmp/pwned\n# $(whoami) & more"
    scene = scene_from_dict(data, source="inline")
    text = render_deck(scene).text
    assert "shell" not in text and "pwned" not in text and "whoami" not in text


def test_cli_bad_case_one_line_and_writes_nothing(tmp_path):
    data = mutate(case_dict("tiny_hopper"), "materials.glass.poisson_ratio", 0.5)
    p = write_case(tmp_path, data)
    out = tmp_path / "runs"
    proc = subprocess.run([*lgh_command(), "run", str(p), "--out", str(out)],
                          capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"lgh: error: {p}: materials.glass.poisson_ratio")
    assert not out.exists()


def test_rayleigh_time_formula():
    scene = load_scene(TEST_CASES / "tiny_hopper.toml")
    g = 5e7 / (2 * 1.25)
    expected = math.pi * 0.0015 * math.sqrt(2500 / g) / (0.1631 * 0.25 + 0.8766)
    # rel 1e-12: the same closed formula, only evaluation order differs.
    assert scene.rayleigh_time() == pytest.approx(expected, rel=1e-12)
    assert scene.timestep == pytest.approx(0.2 * expected, rel=1e-12)


def test_lognormal_classes():
    scene = load_scene(CASES / "packing_box.toml")
    radii, fractions, basis = scene.particles.classes()
    assert len(radii) == 5 and basis == "number"
    assert all(0.0008 < r < 0.002 for r in radii)
    assert list(radii) == sorted(radii)
    # 1e-12: fractions are normalised in double precision.
    assert sum(fractions) == pytest.approx(1.0, abs=1e-12)
    # The median bin (containing r = 1.2 mm) carries the most particles.
    assert radii[max(range(5), key=lambda i: fractions[i])] == pytest.approx(0.0012, rel=0.1)


def test_mass_basis_shifts_weight_to_coarse():
    data = case_dict("packing_box")
    data["particles"]["size"]["basis"] = "mass"
    mass = scene_from_dict(data).particles.classes()[1]
    number = load_scene(CASES / "packing_box.toml").particles.classes()[1]
    assert mass[-1] > number[-1] and mass[0] < number[0]


def test_hash_changes_with_physics_not_with_comments():
    a = scene_from_dict(case_dict("tiny_hopper"))
    b = scene_from_dict(case_dict("tiny_hopper"), source_dir="/elsewhere")
    c = scene_from_dict(mutate(case_dict("tiny_hopper"), "contacts.0.friction", 0.3))
    assert a.case_hash() == b.case_hash()
    assert a.case_hash() != c.case_hash()
    assert a.case_hash({"engine": "liggghts", "np": 1}) != a.case_hash({"engine": "liggghts", "np": 2})
