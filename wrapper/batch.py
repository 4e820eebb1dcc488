"""Render batch scripts (Jinja2, templates/batch/) that run prepared run directories.

One script runs one point, or one point per task of a job array.  Everything
in it is formatted here: directive values come from a validated profile
(wrapper.profiles restricts them to literal characters), paths and command
words are shell-quoted, and paths that must appear in ``#SBATCH`` lines
(which Slurm reads without a shell) are refused unless they are plain.
The templates run under StrictUndefined (deck._environment), so a missing
value is an error, never an empty line.
"""
from __future__ import annotations

import re
import shlex
from dataclasses import dataclass, field
from pathlib import Path

from .deck import DECK_NAME, _environment
from .errors import LghError
from .launch import liggghts_args
from .profiles import SlurmProfile
from .runs import LOG_NAME

EXIT_FILE = "engine_exit.json"
SCRIPT_NAME = "job.sh"
# Paths Slurm reads from #SBATCH lines literally (no spaces, quotes, %, $ ...).
DIRECTIVE_PATH = re.compile(r"^/[A-Za-z0-9_./+,@:=-]*$")


@dataclass(frozen=True)
class BatchPoint:
    """One run directory and the command (argv) the script runs in it."""

    run_dir: Path
    np: int
    command: tuple[str, ...] = field(default=())


def launch_command(profile: SlurmProfile, np: int) -> tuple[str, ...]:
    """argv that runs the deck of a run directory on ``np`` ranks inside a Slurm allocation.

    mpirun (the default) takes hosts and slots from the allocation itself; one
    rank runs the binary directly, as locally.  srun starts every rank itself.
    """
    engine = (profile.liggghts, *liggghts_args(DECK_NAME, LOG_NAME))
    if profile.launcher == "srun":
        mpi = (f"--mpi={profile.srun_mpi}",) if profile.srun_mpi else ()
        return ("srun", "--ntasks", str(np), *mpi, *profile.mpi_args, *engine)
    if np <= 1:
        return engine
    return (profile.mpirun, "-np", str(np), *profile.mpi_args, *engine)


def directive_path(path: Path, what: str) -> str:
    """``path`` (absolute) for an #SBATCH line; raises LghError if Slurm could misread it."""
    s = str(Path(path).resolve())
    if not DIRECTIVE_PATH.match(s):
        raise LghError(f"{s}: the {what} path goes into an #SBATCH line and may only hold letters, "
                       "digits and . _ / + , @ : = - (no spaces or quotes): choose another --out")
    return s


def sbatch_lines(profile: SlurmProfile, *, job_name: str, ntasks: int, log_dir: Path,
                 n_points: int, array: bool) -> list[str]:
    """The ``#SBATCH`` options (without the prefix), in a fixed order."""
    out = directive_path(log_dir, "output")
    lines = [f"--job-name={job_name}"]
    if profile.partition:
        lines.append(f"--partition={profile.partition}")
    if profile.account:
        lines.append(f"--account={profile.account}")
    if profile.qos:
        lines.append(f"--qos={profile.qos}")
    lines += [f"--nodes={profile.nodes}", f"--ntasks={ntasks}"]
    if profile.ntasks_per_node:
        lines.append(f"--ntasks-per-node={profile.ntasks_per_node}")
    lines.append(f"--cpus-per-task={profile.cpus_per_task}")
    if profile.time:
        lines.append(f"--time={profile.time}")
    lines.append(f"--chdir={out}")
    if array:
        throttle = f"%{profile.array_max_running}" if profile.array_max_running else ""
        lines += [f"--array=0-{n_points - 1}{throttle}", f"--output={out}/slurm-%A_%a.out"]
    else:
        lines.append(f"--output={out}/slurm-%j.out")
    lines += list(profile.extra_sbatch)
    return lines


def render_batch_script(profile: SlurmProfile, profile_name: str, points: list[BatchPoint], *,
                        scene_name: str, log_dir: Path, array: bool | None = None) -> str:
    """Text of the Slurm batch script running ``points``, as a job array if ``array``.

    ``array`` defaults to "more than one point"; a sweep of which only one point
    is left to run is still an array (of one task), so its job ids keep their form.
    ``log_dir`` holds Slurm's output files: the run directory for one point,
    the sweep directory for an array.  Writes nothing.
    """
    if not points:
        raise LghError("nothing to submit: no points")
    if array is None:
        array = len(points) > 1
    ntasks = max(p.np for p in points)  # an array shares one request: the largest point's
    for p in points:
        try:
            profile.check_np(p.np)
        except ValueError as err:
            raise LghError(f"profile '{profile_name}': {err}") from None
    ctx = {
        "scheduler": "slurm",
        "profile_name": profile_name,
        "scene_name": scene_name,
        "deck_name": DECK_NAME,
        "exit_file": EXIT_FILE,
        "point_var": "${SLURM_ARRAY_TASK_ID:-0}",
        "sbatch": sbatch_lines(profile, job_name=f"lgh-{scene_name}", ntasks=ntasks, log_dir=log_dir,
                               n_points=len(points), array=array),
        "modules": list(profile.modules),
        "env": [(k, shlex.quote(v)) for k, v in sorted(profile.env.items())],
        "points": [{"run_dir": shlex.quote(str(Path(p.run_dir).resolve())),
                    "command": " ".join(shlex.quote(c) for c in (p.command or launch_command(profile, p.np)))}
                   for p in points],
    }
    text = _environment().get_template("batch/slurm.sh.j2").render(**ctx)
    return "\n".join(line.rstrip() for line in text.splitlines()) + "\n"
