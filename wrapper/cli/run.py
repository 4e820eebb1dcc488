import warnings
from pathlib import Path

from ..errors import ProfileError, RunFailed
from ..profiles import LocalProfile, get_profile
from ..runs import reused_line, run_scene
from ..scene import load_scene
from .args import count
from .profiles import add_profiles_argument

HELP = "run a case file on an engine and write its run directory"


def add_arguments(p):
    p.add_argument("case", help="scene file (TOML)")
    p.add_argument("--engine", choices=["liggghts", "reference"], default="liggghts")
    p.add_argument("--np", type=count, default=None,
                   help="MPI ranks for LIGGGHTS (default: the profile's np, 1 for the built-in 'local')")
    p.add_argument("--profile", default="local",
                   help="a local run profile: ranks, hostfile, binding (see lgh profiles)")
    add_profiles_argument(p)
    p.add_argument("--threads", type=count, default=1, help="threads for the reference solver")
    p.add_argument("--strategy", choices=["owner", "pair"], default="owner",
                   help="reference solver force strategy")
    p.add_argument("--out", default="runs", help="parent directory of run directories (default runs/)")
    p.add_argument("--timeout", type=float, default=None, help="wall-clock limit in seconds")
    p.add_argument("--force", action="store_true", help="rerun even if an identical run finished ok")


def main(args) -> int:
    profile = get_profile(args.profile, args.profiles)
    if not isinstance(profile, LocalProfile):
        raise ProfileError(f"profile '{args.profile}' is a {profile.kind} profile: "
                           f"use 'lgh submit CASE --profile {args.profile}'")
    scene = load_scene(args.case)
    res = run_scene(scene, args.engine, out=Path(args.out), np=args.np or profile.np,
                    threads=args.threads, strategy=args.strategy, force=args.force,
                    timeout=args.timeout or profile.timeout, mpi_args=profile.mpirun_args())
    report(res)
    return 0


def report(res) -> None:
    m = res.meta
    if m.get("skipped"):
        print(reused_line(m))
    if not res.ok:
        raise RunFailed(f"{m.get('engine')} run failed: {m.get('error')} (see {m['run_dir']})")
    d = res.discharge
    if len(d):
        print(f"discharged {d['mass_out'].iloc[-1]:.4g} kg ({int(d['count_out'].iloc[-1])} particles) "
              f"by t = {d['time'].iloc[-1]:.4g} s")
    print(f"{m.get('engine')} {m.get('engine_version', '')}: wall {m.get('wall_s', 0):.1f} s, "
          f"loop {m.get('loop_s', 0):.1f} s")
    for w in m.get("warnings") or ():
        warnings.warn(f"{m.get('engine')}: {w}")
    apr = m.get("atoms_per_rank")
    if apr:
        print(f"MPI ranks (longest run): {apr['procs']} ranks held {apr['min']:.0f} to "
              f"{apr['max']:.0f} of {apr['atoms']} atoms")
        if apr["atoms"] and apr["max"] > 1.5 * apr["atoms"] / apr["procs"]:
            warnings.warn(f"the MPI ranks were unbalanced: one held {apr['max']:.0f} of "
                          f"{apr['atoms']} atoms ({apr['atoms'] / apr['procs']:.0f} each if even); "
                          "the extra ranks gained little")
    print(m["run_dir"])
