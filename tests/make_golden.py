"""Regenerate the golden decks in tests/golden/ (run explicitly: `make golden`).

Each golden deck is what `lgh render` produces for a shipped case; tests fail
when rendering changes, so a change to a deck is always a reviewed change.
"""
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from wrapper.deck import render_deck  # noqa: E402
from wrapper.scene import load_scene  # noqa: E402

GOLDEN = ROOT / "tests" / "golden"
CASE_FILES = sorted((ROOT / "cases").glob("*.toml")) + sorted((ROOT / "tests" / "cases").glob("*.toml"))


def batch_golden_inputs() -> dict[str, str]:
    """Golden batch script name -> its text, rendered from fixed profiles and paths.

    Shared with tests/test_batch.py, which renders the same inputs and compares.
    """
    from wrapper.batch import BatchPoint, render_batch_script
    from wrapper.profiles import SlurmProfile

    cluster = SlurmProfile(kind="slurm", partition="compute", account="dem-lab", nodes=2,
                           ntasks_per_node=32, time="02:00:00", modules=("openmpi/4.1.5", "liggghts/3.8.0"),
                           extra_sbatch=("--mem-per-cpu=2G", "--constraint=skylake"),
                           env={"OMP_NUM_THREADS": "1"})
    srun = SlurmProfile(kind="slurm", partition="short", time="30", launcher="srun", srun_mpi="pmix",
                        array_max_running=2)
    base = Path("/scratch/lgh/runs")
    return {
        "slurm_single.sh": render_batch_script(
            cluster, "cluster", [BatchPoint(base / "hopper_small-liggghts-0123456789ab", 64)],
            scene_name="hopper_small", log_dir=base / "hopper_small-liggghts-0123456789ab"),
        "slurm_array_srun.sh": render_batch_script(
            srun, "short", [BatchPoint(base / f"tiny_hopper-liggghts-00000000000{k}", n)
                            for k, n in enumerate((1, 2, 4))],
            scene_name="tiny_hopper", log_dir=base / "sweep-tiny_hopper-000000000000"),
    }


def main() -> None:
    GOLDEN.mkdir(exist_ok=True)
    for case in CASE_FILES:
        deck = render_deck(load_scene(case))
        out = GOLDEN / f"{case.stem}.lgh"
        out.write_text(deck.text)
        print(out.relative_to(ROOT))
    (GOLDEN / "batch").mkdir(exist_ok=True)
    for name, text in batch_golden_inputs().items():
        out = GOLDEN / "batch" / name
        out.write_text(text)
        print(out.relative_to(ROOT))


if __name__ == "__main__":
    main()
