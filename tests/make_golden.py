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


def main() -> None:
    GOLDEN.mkdir(exist_ok=True)
    for case in CASE_FILES:
        deck = render_deck(load_scene(case))
        out = GOLDEN / f"{case.stem}.lgh"
        out.write_text(deck.text)
        print(out.relative_to(ROOT))


if __name__ == "__main__":
    main()
