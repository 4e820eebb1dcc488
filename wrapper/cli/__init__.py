"""The ``lgh`` command line: one module per subcommand behind ``main(argv=None)``.

Library code raises typed errors and never prints; here each error becomes one
clear line on stderr and a non-zero exit status.  Commands that write results
print the path of what they wrote as their last line.
"""
from __future__ import annotations

import argparse
import sys
import warnings

from ..errors import Interrupted, LghError
from ..workers import allow_threads
from . import (accuracy, bench, beverloo, check, collect, compare, demo, diefill, doctor, profiles, render,
               run, run_deck, status, scaling, stress, submit, sweep, verify)

COMMANDS = {
    "check": check,
    "render": render,
    "run": run,
    "run-deck": run_deck,
    "doctor": doctor,
    "compare": compare,
    "demo": demo,
    "verify": verify,
    "scaling": scaling,
    "bench": bench,
    "beverloo": beverloo,
    "diefill": diefill,
    "profiles": profiles,
    "submit": submit,
    "status": status,
    "collect": collect,
    "sweep": sweep,
    "accuracy": accuracy,
    "stress": stress,
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lgh", description="LIGGGHTS workflow wrapper and validation harness")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, mod in COMMANDS.items():
        p = sub.add_parser(name, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(func=mod.main, check=getattr(mod, "check_args", None))
    return parser


def _warning_line(message, category, filename, lineno, file=None, line=None):
    print(f"lgh: warning: {message}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    warnings.showwarning = _warning_line
    try:
        if args.check is not None:  # a command's own checks of its arguments, before all else
            args.check(args)
        # reference threads asked for (bench: --workers are ranks and threads), before numba starts
        for option in ("threads", "workers"):
            asked = getattr(args, option, None)
            if asked:
                allow_threads(max(asked) if isinstance(asked, list) else asked, f"--{option}")
        return int(args.func(args) or 0)
    except LghError as err:
        print(f"lgh: error: {err}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into head & co.
        return 0
    except KeyboardInterrupt as err:
        said = str(err) if isinstance(err, Interrupted) else "the run is recorded as failed"
        print(f"lgh: interrupted; {said}", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
