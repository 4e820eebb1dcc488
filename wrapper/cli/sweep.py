import signal
from pathlib import Path

from ..errors import ProfileError, RunFailed
from ..profiles import LocalProfile, get_profile
from ..runs import finished_ok
from ..scene import load_scene
from ..sweep import Sweep, grid_points, run_local
from .args import counts, parse_int_list
from .profiles import add_profiles_argument

HELP = "run a sweep over --np and/or --seeds here, point after point; a rerun skips finished points"


def add_arguments(p):
    p.add_argument("case", help="scene file (TOML)")
    p.add_argument("--np", type=counts, default=None, help="comma list of MPI ranks (default: the profile's np)")
    p.add_argument("--seeds", default=None, help="comma list of numerics.seed values")
    p.add_argument("--profile", default="local", help="a local profile (default: the built-in 'local')")
    add_profiles_argument(p)
    p.add_argument("--out", default="runs", help="parent directory of run directories (default runs/)")
    p.add_argument("--timeout", type=float, default=None, help="wall-clock limit per point in seconds")
    p.add_argument("--force", action="store_true", help="rerun points that finished ok")
    p.add_argument("--dry-run", action="store_true", help="list the points and their run directories, run nothing")


def _sigterm_as_interrupt(signum, frame):
    # A batch system or a user's kill sends SIGTERM: stop the engine and record the point
    # as the same interrupted run as Ctrl-C does, instead of dying with a run left "running".
    raise KeyboardInterrupt


def main(args) -> int:
    profile = get_profile(args.profile, args.profiles)
    if not isinstance(profile, LocalProfile):
        raise ProfileError(f"profile '{args.profile}' is a {profile.kind} profile: "
                           f"use 'lgh submit CASE --profile {args.profile}' (a job array) instead")
    scene = load_scene(args.case)
    nps = args.np or [profile.np]
    seeds = parse_int_list(args.seeds, "--seeds") if args.seeds else None
    sweep = Sweep(grid_points(scene, np=nps, seeds=seeds), Path(args.out))
    n = len(sweep.points)
    if args.dry_run:
        for i, (p, (d, h)) in enumerate(zip(sweep.points, sweep.located)):
            done = "finished ok, would skip" if finished_ok(d, h) and not args.force else "would run"
            print(f"[{i + 1}/{n}] {p.label}: {done}: {d}")
        print(f"# summary would go to {sweep.dir / 'sweep.csv'} (dry run: nothing written)")
        return 0

    def report(i, o):
        if o.skipped:
            what = "skipped (finished ok before)"
        elif o.status == "ok":
            what = f"ok ({o.wall_s:.1f} s)"
        else:
            what = f"{o.status.upper()}: {o.error}"
        print(f"[{i + 1}/{n}] {o.label}: {what}: {o.run_dir}", flush=True)

    previous = signal.signal(signal.SIGTERM, _sigterm_as_interrupt)
    try:
        outcomes = run_local(sweep, mpi_args=profile.mpirun_args(), force=args.force,
                             timeout=args.timeout or profile.timeout, on_point=report)
    finally:
        signal.signal(signal.SIGTERM, previous)
    print(sweep.dir / "sweep.csv")
    failed = [o for o in outcomes if o.status != "ok"]
    if failed:
        f = failed[0]
        raise RunFailed(f"{len(failed)} of {n} points did not finish ok; first: {f.label}: {f.error} "
                        f"(see {sweep.dir / 'sweep.csv'})")
    return 0
