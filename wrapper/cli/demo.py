from . import compare

HELP = "the main job: a small hopper discharge on both engines, with its report"


def add_arguments(p):
    compare.add_arguments(p)


def main(args) -> int:
    return compare.main(args)
