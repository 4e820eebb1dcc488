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
    assert dumps["full"] == dumps["sliding"] == dumps["frictionless"] == dumps["cohesive"]
    assert scenes["full"].rolling_friction and not scenes["sliding"].rolling_friction
    assert scenes["cohesive"].cohesion and not any(scenes[m].cohesion for m in
                                                   ("full", "sliding", "frictionless"))
    assert "cohesion sjkr" in render_deck(scenes["cohesive"]).text
    assert "cohesion" not in render_deck(scenes["sliding"]).text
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


def test_bench_table_ratios_efficiency_and_unmeasured_cells():
    """The bench table's derived columns come from the medians of its own rows; a cell with
    nothing to compare with says so ('–') rather than printing nan."""
    import pandas as pd

    from wrapper.bench import markdown_table
    rows = []
    for engine, strategy, workers, rates, loops in (
            ("liggghts", "mpi", 1, (4e6, 5e6, 6e6), (2.0, 2.0, 2.0)),
            ("reference", "owner", 1, (8e6, 9e6, 10e6), (1.0, 1.1, 1.2)),
            ("reference", "owner", 2, (15e6, 15e6, 1e6), (0.5, 0.5, 0.6))):
        for rep, (rate, loop) in enumerate(zip(rates, loops)):
            rows.append(dict(particles=1000, model="sliding", engine=engine, strategy=strategy,
                             workers=workers, repeat=rep, status="ok", particle_steps_per_s=rate,
                             contact_steps_per_s=2 * rate, peak_rss_mb=100.0, compile_s=0.1,
                             loop_s=loop))
    rows.append(dict(rows[-1], repeat=3, status="failed", particle_steps_per_s=99e6, loop_s=9.0))
    lines = markdown_table(pd.DataFrame(rows)).splitlines()
    cells = [[c.strip() for c in line.split("|")[1:-1]] for line in lines[2:]]
    assert [c[7] for c in cells] == ["1.00", "1.80", "3.00"]  # medians 5, 9, 15 M over 5 M
    assert [c[8] for c in cells] == ["–", "–", "83 %"]  # 15 / 9 / 2 workers; the failed run is out
    # round by round: each run against its own round's LIGGGHTS 1-rank and 1-worker runs
    # (owner x1: 8/4, 9/5, 10/6; x2: 15/4, 15/5, 1/6, and 15/8/2, 15/9/2, 1/10/2)
    assert [c[9] for c in cells] == ["base / –", "1.80 (1.67-2.00) / –",
                                     "3.00 (0.17-3.75) / 83 % (5-94 %)"]
    assert {c[10] for c in cells} == {"–"}  # no 'full' model row to compare with
    # the repeats' spread, (max - min) / median loop time, of the ok runs only
    assert [c[12] for c in cells] == ["3 (0 %)", "3 (18 %)", "3 (20 %)"]
    assert "nan" not in "\n".join(lines)
