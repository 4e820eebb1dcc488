from ..profiles import default_profiles_path, load_profiles

HELP = "list the run profiles (built-in 'local' plus those in the profiles file)"


def add_profiles_argument(p):
    """--profiles FILE, shared by every command that takes --profile."""
    p.add_argument("--profiles", default=None, metavar="FILE",
                   help="profiles file (default: $LGH_PROFILES or ~/.config/lgh/profiles.toml)")


def add_arguments(p):
    add_profiles_argument(p)


def main(args) -> int:
    profiles = load_profiles(args.profiles)
    source = args.profiles or default_profiles_path()
    for name, prof in sorted(profiles.items()):
        print(f"{name:<16} {prof.kind:<6} {prof.describe()}")
    print(f"# from {source} (and the built-in 'local')")
    return 0
