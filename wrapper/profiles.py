"""Run profiles: where and how a scene runs, kept out of the scene file.

A profile is picked by name on the command line (``--profile NAME``) from a
user config file, TOML, looked up in this order:

1. ``--profiles FILE`` (``load_profiles(path=...)``),
2. ``$LGH_PROFILES``,
3. ``$XDG_CONFIG_HOME/lgh/profiles.toml`` (default ``~/.config/lgh/profiles.toml``).

A missing default file is fine (only the built-in ``local`` profile exists
then); a file named explicitly must exist.  Format::

    [profiles.workstation]          # mpirun on this machine, or across hosts
    kind = "local"
    np = 4
    bind_to = "core"                # mpirun --bind-to core
    hostfile = "hosts.txt"          # mpirun --hostfile (relative to this file)

    [profiles.cluster]
    kind = "slurm"
    partition = "compute"
    nodes = 2
    ntasks_per_node = 32
    time = "02:00:00"
    account = "dem-lab"
    modules = ["openmpi/4.1.5", "liggghts/3.8.0"]
    extra_sbatch = ["--mem-per-cpu=2G", "--constraint=skylake"]

Validation is done here once, like scenes: unknown keys are rejected and each
problem reads ``FILE: profiles.NAME.field: reason (got VALUE)``.  Every string
that can end up in a batch script (partition, account, module names, extra
``#SBATCH`` lines, binaries, environment values, mpirun arguments) is limited
to characters a shell and Slurm read literally, because a batch script runs
whatever its lines say.
"""
from __future__ import annotations

import os
import re
import tomllib
from pathlib import Path
from typing import Annotated, Literal, Union

from pydantic import (AfterValidator, BaseModel, ConfigDict, Field, ValidationError, field_validator,
                      model_validator)

from .errors import ProfileError

# Letters, digits and . _ - only: partition, account, QOS names and the like.
SAFE_NAME = r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}$"
# Module names as Lmod / Environment Modules spell them ("openmpi/4.1.5-gcc-12", "LIGGGHTS/3.8.0+foss").
MODULE_NAME = r"^[A-Za-z0-9_][A-Za-z0-9_.+/-]{0,127}$"
# Values that a shell and sbatch both read literally (no spaces, quotes, $, `, ;, &, |, <, >, %, #, *).
SAFE_VALUE = r"^[A-Za-z0-9_.,:/@+=^-]+$"
# One extra "#SBATCH" line: --key=value only.
SBATCH_LINE = r"^--[a-z][a-z0-9-]*=[A-Za-z0-9_.,:/@+=-]+$"
# A program name or path (no leading '-': it must not read as an option).
PROGRAM = r"^[A-Za-z0-9_./+][A-Za-z0-9_./+-]{0,255}$"
ENV_NAME = r"^[A-Za-z_][A-Za-z0-9_]{0,63}$"
# Slurm's --time formats: M, M:S, H:M:S, D-H, D-H:M, D-H:M:S.
SLURM_TIME = r"^(\d+|\d+:\d{2}|\d+:\d{2}:\d{2}|\d+-\d+|\d+-\d+:\d{2}|\d+-\d+:\d{2}:\d{2})$"

# #SBATCH options lgh sets itself from profile fields or the run; setting them
# again through extra_sbatch would silently fight the generated lines.
MANAGED_SBATCH = {
    "job-name": "set by lgh from the scene name",
    "output": "set by lgh (slurm-%j.out in the run or sweep directory)",
    "error": "set by lgh (merged into the output file)",
    "chdir": "set by lgh (the run directory)",
    "array": "set by lgh for sweeps",
    "ntasks": "use --np on the command line or the profile's np",
    "nodes": "use the profile field nodes",
    "ntasks-per-node": "use the profile field ntasks_per_node",
    "cpus-per-task": "use the profile field cpus_per_task",
    "partition": "use the profile field partition",
    "account": "use the profile field account",
    "qos": "use the profile field qos",
    "time": "use the profile field time",
    "wrap": "lgh submits a script, not a command",
    "parsable": "set by lgh when it submits",
}

def _safe(pattern: str, allowed: str):
    """A str type that must match ``pattern``; the error says which characters are allowed."""
    rx = re.compile(pattern)

    def check(v: str) -> str:
        if not rx.match(v):
            raise ValueError(f"{allowed}: it goes into a batch script or a command line")
        return v

    return Annotated[str, AfterValidator(check)]


SafeName = _safe(SAFE_NAME, "may only hold letters, digits and . _ - (not starting with . or -)")
PartitionName = _safe(r"^[A-Za-z0-9_][A-Za-z0-9_.,-]{0,127}$", "may only hold letters, digits and . _ - , (a list)")
ModuleName = _safe(MODULE_NAME, "may only hold letters, digits and . _ + / - (not starting with -)")
SafeValue = _safe(SAFE_VALUE, "may only hold letters, digits and . _ , : / @ + = ^ -")
SbatchLine = _safe(SBATCH_LINE, "must be --key=value, the value of letters, digits and . _ , : / @ + = - only")
Program = _safe(PROGRAM, "may only hold letters, digits and . _ / + - (a program name or path, not starting with -)")
EnvName = _safe(ENV_NAME, "may only hold letters, digits and _ (not starting with a digit)")
SlurmTime = _safe(SLURM_TIME, "must be a Slurm time: M, M:S, H:M:S, D-H, D-H:M or D-H:M:S")
MpiArg = SafeValue
BindTo = Literal["none", "hwthread", "core", "l1cache", "l2cache", "l3cache", "socket", "numa", "board"]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class LocalProfile(_Strict):
    """Run on this machine: serial, or ``mpirun -np N`` (across hosts with a hostfile)."""

    kind: Literal["local"]
    np: Annotated[int, Field(ge=1, le=100_000)] = 1
    hostfile: str | None = None  # mpirun --hostfile; relative paths resolve against the profiles file
    bind_to: BindTo | None = None  # mpirun --bind-to
    map_by: SafeValue | None = None  # mpirun --map-by, e.g. "ppr:2:socket"
    mpi_args: tuple[MpiArg, ...] = ()  # further mpirun arguments, one token each
    timeout: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = None  # s, wall-clock limit per run

    def mpirun_args(self) -> tuple[str, ...]:
        """Arguments for mpirun between ``-np N`` and the binary."""
        args: list[str] = []
        if self.hostfile:
            args += ["--hostfile", self.hostfile]
        if self.bind_to:
            args += ["--bind-to", self.bind_to]
        if self.map_by:
            args += ["--map-by", self.map_by]
        return (*args, *self.mpi_args)

    def describe(self) -> str:
        parts = [f"np {self.np}"]
        if self.hostfile:
            parts.append(f"hostfile {self.hostfile}")
        if self.bind_to:
            parts.append(f"bind-to {self.bind_to}")
        if self.map_by:
            parts.append(f"map-by {self.map_by}")
        if self.mpi_args:
            parts.append("mpirun " + " ".join(self.mpi_args))
        return ", ".join(parts)


class SlurmProfile(_Strict):
    """Submit batch jobs to Slurm with ``sbatch``; ranks started by mpirun (default) or srun."""

    kind: Literal["slurm"]
    partition: PartitionName | None = None
    account: SafeName | None = None
    qos: SafeName | None = None
    nodes: Annotated[int, Field(ge=1, le=100_000)] = 1
    ntasks_per_node: Annotated[int, Field(ge=1, le=100_000)] | None = None
    cpus_per_task: Annotated[int, Field(ge=1, le=1024)] = 1
    np: Annotated[int, Field(ge=1, le=10_000_000)] | None = None  # default MPI ranks
    time: SlurmTime | None = None  # None: the partition's default
    modules: tuple[ModuleName, ...] = ()
    extra_sbatch: tuple[SbatchLine, ...] = ()
    array_max_running: Annotated[int, Field(ge=1)] | None = None  # sweeps: --array=0-N%K
    env: dict[EnvName, SafeValue] = {}
    # Open MPI's mpirun reads the Slurm allocation by itself and works with any
    # Slurm; srun starts MPI ranks directly only where Slurm's PMI matches the MPI
    # library (Debian's slurm-wlm + openmpi do not: "OMPI was not built with
    # SLURM's PMI support"), hence mpirun by default.
    launcher: Literal["mpirun", "srun"] = "mpirun"
    srun_mpi: SafeName | None = None  # srun --mpi=..., e.g. pmix
    mpi_args: tuple[MpiArg, ...] = ()
    liggghts: Program = "liggghts"  # found on the compute node's PATH
    mpirun: Program = "mpirun"

    @field_validator("extra_sbatch")
    @classmethod
    def _not_managed(cls, lines: tuple[str, ...]) -> tuple[str, ...]:
        for line in lines:
            key = line[2:].split("=", 1)[0]
            if key in MANAGED_SBATCH:
                raise ValueError(f"'{line}': --{key} is {MANAGED_SBATCH[key]}")
        return lines

    @model_validator(mode="after")
    def _ranks(self):
        if self.np is not None:
            self.check_np(self.np)
        if self.srun_mpi is not None and self.launcher != "srun":
            raise ValueError("srun_mpi is only used with launcher = \"srun\"")
        return self

    @property
    def max_tasks(self) -> int | None:
        return self.nodes * self.ntasks_per_node if self.ntasks_per_node else None

    def default_np(self) -> int:
        return self.np or self.max_tasks or 1

    def check_np(self, np: int) -> None:
        """Raise ValueError when ``np`` ranks do not fit the profile's node layout."""
        if np < self.nodes:
            raise ValueError(f"np = {np} is fewer ranks than nodes = {self.nodes}")
        if self.max_tasks is not None and np > self.max_tasks:
            raise ValueError(f"np = {np} exceeds nodes * ntasks_per_node = {self.max_tasks}")

    def describe(self) -> str:
        parts = [f"partition {self.partition or '(default)'}", f"nodes {self.nodes}"]
        if self.ntasks_per_node:
            parts.append(f"{self.ntasks_per_node} tasks/node")
        parts.append(f"np {self.default_np()}")
        if self.time:
            parts.append(f"time {self.time}")
        if self.account:
            parts.append(f"account {self.account}")
        if self.modules:
            parts.append("modules " + " ".join(self.modules))
        parts.append(f"via {self.launcher}")
        return ", ".join(parts)


Profile = Annotated[Union[LocalProfile, SlurmProfile], Field(discriminator="kind")]

# No config file needed for a serial run on this machine.
BUILTIN = {"local": LocalProfile(kind="local")}


class ProfilesFile(_Strict):
    profiles: dict[SafeName, Profile] = {}


def _format_errors(path: Path, err: ValidationError) -> str:
    """One line: ``FILE: profiles.NAME.field: reason (got VALUE)`` per problem, joined by '; '."""
    lines = []
    for e in err.errors(include_url=False):
        loc = [str(x) for x in e["loc"]]
        # A discriminated union puts its tag ("local"/"slurm") after the profile name.
        if len(loc) >= 3 and loc[0] == "profiles" and loc[2] in ("local", "slurm"):
            del loc[2]
        msg = e["msg"].removeprefix("Value error, ")
        inp = e.get("input")
        got = "" if isinstance(inp, dict) or e["type"] == "missing" else f" (got {inp!r})"
        lines.append(f"{path}: {'.'.join(loc) or '<file>'}: {msg}{got}")
    return "; ".join(lines)


def default_profiles_path() -> Path:
    env = os.environ.get("LGH_PROFILES")
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "lgh" / "profiles.toml"


def load_profiles(path: str | Path | None = None) -> dict[str, LocalProfile | SlurmProfile]:
    """All profiles: the built-in ``local`` plus those in the config file (which may override it).

    ``path`` None means ``$LGH_PROFILES`` or the default path; raises
    ProfileError for an invalid file or an explicitly named file that is missing.
    """
    explicit = path is not None or bool(os.environ.get("LGH_PROFILES"))
    p = Path(path).expanduser() if path is not None else default_profiles_path()
    profiles: dict = dict(BUILTIN)
    try:
        text = p.read_text()
    except FileNotFoundError:
        if explicit:
            raise ProfileError(f"{p}: no such profiles file") from None
        return profiles
    except OSError as err:
        raise ProfileError(f"{p}: cannot read: {err.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ProfileError(f"{p}: not valid TOML: {err}") from None
    try:
        parsed = ProfilesFile.model_validate(data)
    except ValidationError as err:
        raise ProfileError(_format_errors(p, err)) from None
    for name, prof in parsed.profiles.items():
        if isinstance(prof, LocalProfile) and prof.hostfile:
            hf = (p.parent / prof.hostfile).resolve()
            if not hf.is_file():
                raise ProfileError(f"{p}: profiles.{name}.hostfile: no such file {hf}")
            prof = prof.model_copy(update={"hostfile": str(hf)})
        profiles[name] = prof
    return profiles


def get_profile(name: str, path: str | Path | None = None) -> LocalProfile | SlurmProfile:
    """The profile called ``name`` (see :func:`load_profiles` for where it is looked up)."""
    profiles = load_profiles(path)
    if name not in profiles:
        where = Path(path) if path is not None else default_profiles_path()
        raise ProfileError(f"{where}: no profile named '{name}' (have: {', '.join(sorted(profiles))})")
    return profiles[name]
