import hashlib
from pathlib import Path

from ..deck import render_deck
from ..scene import load_scene

HELP = "render a case file into a LIGGGHTS deck (and its meshes)"


def add_arguments(p):
    p.add_argument("case", help="scene file (TOML)")
    p.add_argument("-o", "--out", default=None, help="directory to write the deck into")
    p.add_argument("--dry-run", action="store_true", help="print the deck, write nothing")


def main(args) -> int:
    scene = load_scene(args.case)
    deck = render_deck(scene)
    if args.dry_run or args.out is None:
        print(deck.text, end="")
        for rel, tris in deck.meshes.items():
            print(f"# mesh {rel}: {len(tris)} triangles (not written: dry run)")
        return 0
    path = deck.write(Path(args.out))
    print(path)
    return 0
