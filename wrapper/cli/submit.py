import sys
from pathlib import Path

from ..errors import ProfileError
from ..jobs import submit
from ..profiles import SlurmProfile, get_profile
from ..scene import load_scene
from ..sweep import grid_points
from .args import counts, parse_int_list
from .profiles import add_profiles_argument

HELP = "submit a case (or a sweep over --np / --seeds, as a job array) to Slurm"


def add_arguments(p):
    p.add_argument("case", help="scene file (TOML)")
    p.add_argument("--profile", required=True, help="name of a slurm profile (see lgh profiles)")
    add_profiles_argument(p)
    p.add_argument("--np", type=counts, default=None,
                   help="MPI ranks, or a comma list (1,2,4) for a sweep (default: the profile's)")
    p.add_argument("--seeds", default=None, help="comma list of numerics.seed values: one point each")
    p.add_argument("--out", default="runs", help="parent directory of run directories (default runs/)")
    p.add_argument("--dry-run", action="store_true", help="print the batch script, write nothing")
    p.add_argument("--force", action="store_true",
                   help="submit even points that finished ok or wait for an uncollected job")


def main(args) -> int:
    profile = get_profile(args.profile, args.profiles)
    if not isinstance(profile, SlurmProfile):
        raise ProfileError(f"profile '{args.profile}' is a {profile.kind} profile: run it with "
                           f"'lgh run --profile {args.profile}' or 'lgh sweep --profile {args.profile}'")
    scene = load_scene(args.case)
    nps = args.np or [profile.default_np()]
    seeds = parse_int_list(args.seeds, "--seeds") if args.seeds else None
    points = grid_points(scene, np=nps, seeds=seeds)
    sub = submit(points, profile, args.profile, out=Path(args.out), dry_run=args.dry_run, force=args.force)
    skipped = [o for o in sub.outcomes if o.skipped]
    if args.dry_run:
        for o in skipped:
            print(f"lgh: dry run: {o.label} already finished ok, not submitted: {o.run_dir}", file=sys.stderr)
        print(sub.script, end="")
        return 0
    for o in sub.outcomes:
        if o.skipped:
            print(f"{o.label}: already finished ok (use --force to rerun): {o.run_dir}")
        else:
            print(f"{o.label}: submitted as Slurm job {o.job_id}: {o.run_dir}")
    if sub.job_id is None:
        print("nothing to submit")
    print(sub.sweep_dir if sub.sweep_dir is not None else sub.outcomes[0].run_dir)
    return 0
