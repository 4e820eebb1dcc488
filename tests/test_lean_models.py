"""Modelling only what a scene needs: the bench's model variants and what `lgh check` says."""
import subprocess

from wrapper.bench import MODELS, bench_case
from wrapper.deck import render_deck
from wrapper.scene import load_scene

from helpers import CASES, lgh_command


def test_bench_models_differ_only_in_the_contact_model(tmp_path):
    scenes = {m: load_scene(bench_case(500, tmp_path / "bed", 50, m)) for m in MODELS}
    # same bed, same numerics: only the contact table differs
    dumps = {m: s.model_dump(exclude={"contacts", "name"}) for m, s in scenes.items()}
    assert dumps["full"] == dumps["sliding"] == dumps["frictionless"]
    assert scenes["full"].rolling_friction and not scenes["sliding"].rolling_friction
    assert max(c.friction for c in scenes["frictionless"].contacts) == 0.0
    # the deck omits rolling friction where no contact sets it
    assert "rolling_friction cdt" in render_deck(scenes["full"]).text
    assert "rolling_friction" not in render_deck(scenes["sliding"]).text
    feats = {m: s.features() for m, s in scenes.items()}
    assert feats["full"]["rolling friction"].startswith("cdt: set for")
    assert feats["sliding"]["rolling friction"] == "off: no contact sets rolling_friction"
    assert feats["frictionless"]["friction"].startswith("off: every contact has friction = 0")


def test_check_prints_what_is_modelled_and_why():
    out = subprocess.run(lgh_command() + ["check", str(CASES / "hard" / "elastic_long.toml")],
                         capture_output=True, text=True, check=True).stdout
    for line in ("friction         off: every contact has friction = 0",
                 "damping          off: every restitution is 1 (elastic)",
                 "rolling friction off: no contact sets rolling_friction",
                 "mesh walls       off: no mesh wall",
                 "gravity          off: domain.gravity is zero"):
        assert line in out, out
