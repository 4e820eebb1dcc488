"""Execute an engine command in a run directory: serial or ``mpirun -np N``.

A launcher never parses physics.  It starts the process in its own session
(so a timeout or Ctrl-C kills the whole MPI job), streams the engine's screen
output to ``screen.txt``, reports progress through a callback, and returns
what happened (exit code, wall time, timeout, signal).
"""
from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import time
from dataclasses import asdict, dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

from .errors import EngineNotFound


def now_iso() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def find_liggghts(binary: str | None = None) -> str:
    """Path of the LIGGGHTS binary (``$LGH_LIGGGHTS`` or ``liggghts`` on PATH)."""
    name = binary or os.environ.get("LGH_LIGGGHTS", "liggghts")
    path = shutil.which(name)
    if path is None:
        raise EngineNotFound(
            f"LIGGGHTS binary '{name}' not found: install it with "
            "'apt-get install -y liggghts openmpi-bin' (or run 'make test', which does)")
    return path


def liggghts_version(binary: str | None = None) -> str:
    """First line LIGGGHTS prints for ``-h``, e.g. 'LIGGGHTS (Version LIGGGHTS-PUBLIC 3.8.0, ...)'."""
    out = subprocess.run([find_liggghts(binary), "-log", "none", "-h"], capture_output=True, text=True, timeout=60)
    for line in out.stdout.splitlines():
        if line.startswith("LIGGGHTS"):
            return line.strip()
    return "unknown"


def mpi_env() -> dict[str, str]:
    """Environment for mpirun: Open MPI refuses to run as root unless told it may."""
    env = dict(os.environ)
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        env.setdefault("OMPI_ALLOW_RUN_AS_ROOT", "1")
        env.setdefault("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
    return env


def liggghts_args(deck: str, log: str = "log.liggghts") -> list[str]:
    """Arguments after the binary, the same for every launcher (serial, mpirun, srun, batch)."""
    return ["-in", deck, "-log", log, "-nocite"]


def liggghts_command(deck: str, np: int = 1, binary: str | None = None,
                     log: str = "log.liggghts", mpi_args: tuple[str, ...] = ()) -> list[str]:
    """Command line that runs ``deck`` (relative to the run directory) on ``np`` ranks."""
    exe = find_liggghts(binary)
    cmd = [exe, *liggghts_args(deck, log)]
    if np <= 1:
        return cmd
    mpirun = shutil.which("mpirun")
    if mpirun is None:
        raise EngineNotFound("mpirun not found: install it with 'apt-get install -y openmpi-bin'")
    extra = list(mpi_args)
    if np > (os.cpu_count() or 1) and "--oversubscribe" not in extra:
        extra.append("--oversubscribe")
    return [mpirun, "-np", str(np), *extra, *cmd]


@dataclass
class Execution:
    command: list[str]
    host: str
    started: str
    finished: str
    wall_s: float
    exit_code: int | None
    timed_out: bool
    signal: str | None  # name of the signal that killed the engine, if any
    interrupted: bool = False

    def to_dict(self) -> dict:
        return asdict(self)


def execute(command: list[str], cwd: Path, *, timeout: float | None = None,
            env: dict[str, str] | None = None,
            poll: Callable[[], None] | None = None, poll_every: float = 1.0) -> Execution:
    """Run ``command`` in ``cwd``; stdout+stderr go to ``cwd/screen.txt``.

    ``poll`` is called about every ``poll_every`` seconds while it runs (for
    progress).  On timeout or KeyboardInterrupt the whole process group is
    killed and the Execution says so (KeyboardInterrupt is re-raised after the
    caller had a chance to record it: see ``interrupted``).
    """
    cwd = Path(cwd)
    started, t0 = now_iso(), time.monotonic()
    timed_out = interrupted = False
    with open(cwd / "screen.txt", "wb") as screen:
        proc = subprocess.Popen(command, cwd=cwd, stdout=screen, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, env=env or mpi_env(),
                                start_new_session=True, preexec_fn=die_with_parent)
        try:
            while True:
                try:
                    proc.wait(timeout=poll_every)
                    break
                except subprocess.TimeoutExpired:
                    if poll is not None:
                        poll()
                    if timeout is not None and time.monotonic() - t0 > timeout:
                        timed_out = True
                        _kill_group(proc)
                        break
        except KeyboardInterrupt:
            interrupted = True
            _kill_group(proc)
    code = proc.returncode
    sig = signal.Signals(-code).name if code is not None and code < 0 else None
    return Execution(command=command, host=socket.gethostname(), started=started,
                     finished=now_iso(), wall_s=time.monotonic() - t0, exit_code=code,
                     timed_out=timed_out, signal=sig, interrupted=interrupted)


def die_with_parent() -> None:
    """In the child, before exec: ask Linux to SIGTERM it when lgh dies.

    The engine runs in its own session (so Ctrl-C and timeouts can kill the
    whole MPI job), which also means a SIGKILLed lgh would leave it running,
    still writing into a run directory that a resumed sweep is about to
    recreate.  PR_SET_PDEATHSIG closes that gap; mpirun passes the SIGTERM
    on to its ranks.  ``lgh bench``'s point processes use it too.  Elsewhere than Linux
    this does nothing.
    """
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _kill_group(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    except ProcessLookupError:
        pass
