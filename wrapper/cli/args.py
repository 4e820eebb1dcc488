"""Argument types and list parsers shared by the subcommands.

The argparse types refuse a bad value before anything runs (exit 2, the option named,
with the usage line); the list parsers raise :class:`LghError` naming the option.
"""
from __future__ import annotations

import argparse

from ..errors import LghError


def count(text: str) -> int:
    """argparse type of a count (``--np``, ``--threads``, ``--repeats``, ``--steps``): a whole
    number >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}")
    return value


def add_round_checks(p) -> None:
    """``--round-checks/--no-round-checks`` (``lgh scaling``, ``lgh bench``): the machine
    check before every round after the first too, or only before and after the runs."""
    p.add_argument("--round-checks", action=argparse.BooleanOptionalAction, default=True,
                   help="run the machine check before every round after the first, too "
                        "(default yes; ~2.5 s a worker count a round)")


def counts(text: str) -> list[int]:
    """argparse type of a comma list of counts, e.g. ``1,2,4`` (worker counts, bed sizes)."""
    parts = [p.strip() for p in text.split(",") if p.strip()]
    if not parts:
        raise argparse.ArgumentTypeError(f"expected comma-separated whole numbers >= 1, got {text!r}")
    return [count(p) for p in parts]


def positive_floats(text: str, what: str) -> tuple[float, ...]:
    """``"0.5,1"`` -> (0.5, 1.0), every value > 0; raises LghError naming ``what``."""
    try:
        vals = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise LghError(f"{what}: expected comma-separated numbers, got {text!r}") from None
    if not vals or any(not v > 0 for v in vals):
        raise LghError(f"{what}: values must be positive numbers, got {text!r}")
    return tuple(vals)


def parse_int_list(text: str, what: str) -> list[int]:
    """``"1,2,4"`` -> [1, 2, 4] (seeds, test numbers; counts go through :func:`counts`);
    raises LghError naming ``what``."""
    try:
        values = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise LghError(f"{what}: expected comma-separated integers, got {text!r}") from None
    if not values:
        raise LghError(f"{what}: no values in {text!r}")
    return values


def strategies(text: str, what: str) -> tuple[str, ...]:
    """``"owner,pair"`` -> ("owner", "pair"): reference force strategies; raises LghError
    naming ``what`` for an empty list or an unknown name."""
    names = tuple(s.strip() for s in text.split(",") if s.strip())
    bad = [s for s in names if s not in ("owner", "pair")]
    if bad or not names:
        raise LghError(f"{what}: unknown strategy {(bad or [text])[0]!r}: use owner and/or pair")
    return names
