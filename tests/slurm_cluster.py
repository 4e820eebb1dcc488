"""A real one-node Slurm on localhost for tests: munged, slurmctld, slurmd in a temporary folder.

The recipe is the one in shared/LIGGGHTS-NOTES.md ("Slurm on one machine"):
proctrack/linuxproc, task/none, SlurmUser = SlurmdUser = the current user
(root in CI), every state/spool/log/pid path inside the folder,
``NodeName=<hostname -s> CPUs=<nproc>``, one partition.  Ports are picked free
so that a second cluster (another test session) on the same machine cannot clash.

Used by tests/test_slurm.py through a fixture; also runnable by hand
(``python tests/slurm_cluster.py DIR`` starts one and prints SLURM_CONF;
``python tests/slurm_cluster.py DIR --stop`` stops it).
"""
from __future__ import annotations

import getpass
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

DAEMONS = ("sbatch", "squeue", "scontrol", "sinfo", "slurmctld", "slurmd", "munged", "munge")
PARTITION = "lghtest"
# slurmd registers within 1-2 s here; 30 s leaves room for a loaded, shared 2-core machine.
NODE_IDLE_TIMEOUT_S = 30.0


def missing_programs() -> list[str]:
    return [p for p in DAEMONS if shutil.which(p) is None]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _munge_works() -> bool:
    try:
        enc = subprocess.run(["munge", "-n"], capture_output=True, timeout=10)
        if enc.returncode != 0:
            return False
        dec = subprocess.run(["unmunge"], input=enc.stdout, capture_output=True, timeout=10)
        return dec.returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


def _read_pid(path: Path) -> int | None:
    try:
        return int(path.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    # A zombie still answers kill(0); it is dead for our purposes.
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except (OSError, IndexError):
        return True


class SlurmCluster:
    """One controller + one compute node on localhost, configured under ``root``."""

    def __init__(self, root: Path):
        self.root = Path(root)
        self.conf = self.root / "slurm.conf"
        self.node = socket.gethostname().split(".")[0]
        self.cpus = os.cpu_count() or 1
        self.started_munged: int | None = None

    @property
    def env(self) -> dict[str, str]:
        return {**os.environ, "SLURM_CONF": str(self.conf)}

    def write_conf(self) -> Path:
        for sub in ("state", "spool", "log"):
            (self.root / sub).mkdir(parents=True, exist_ok=True)
        user = getpass.getuser()
        r = self.root
        self.conf.write_text(f"""\
# One-node Slurm for lgh's tests (tests/slurm_cluster.py); see shared/LIGGGHTS-NOTES.md.
ClusterName=lghtest
SlurmctldHost={self.node}(127.0.0.1)
SlurmctldPort={_free_port()}
SlurmdPort={_free_port()}
AuthType=auth/munge
SlurmUser={user}
SlurmdUser={user}
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
MpiDefault=none
StateSaveLocation={r}/state
SlurmdSpoolDir={r}/spool
SlurmctldPidFile={r}/slurmctld.pid
SlurmdPidFile={r}/slurmd.pid
SlurmctldLogFile={r}/log/slurmctld.log
SlurmdLogFile={r}/log/slurmd.log
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
NodeName={self.node} NodeAddr=127.0.0.1 CPUs={self.cpus} State=UNKNOWN
PartitionName={PARTITION} Nodes={self.node} Default=YES MaxTime=INFINITE State=UP
""")
        return self.conf

    def start(self) -> None:
        self.write_conf()
        self._start_munged()
        for daemon, pidfile in (("slurmctld", "slurmctld.pid"), ("slurmd", "slurmd.pid")):
            proc = subprocess.run([daemon, "-f", str(self.conf)], capture_output=True, text=True,
                                  env=self.env, timeout=30)
            if proc.returncode != 0:
                raise RuntimeError(f"{daemon} did not start (exit {proc.returncode}): "
                                   f"{(proc.stderr or proc.stdout).strip()[-500:]}; {self.log_tail(daemon)}")
            self._wait_pidfile(self.root / pidfile, daemon)
        self.wait_idle()

    def _start_munged(self) -> None:
        if _munge_works():
            return
        run_dir = Path("/run/munge")
        run_dir.mkdir(parents=True, exist_ok=True)
        proc = subprocess.run(["munged", "--force"], capture_output=True, text=True, timeout=30)
        if proc.returncode != 0:
            raise RuntimeError(f"munged did not start: {proc.stderr.strip()[-500:]}")
        deadline = time.monotonic() + 10  # munged answers within a fraction of a second
        while not _munge_works():
            if time.monotonic() > deadline:
                raise RuntimeError("munged started but munge -n | unmunge still fails")
            time.sleep(0.1)
        self.started_munged = _read_pid(run_dir / "munged.pid")

    def _wait_pidfile(self, path: Path, daemon: str) -> None:
        deadline = time.monotonic() + 10  # daemons write their pid file right after forking
        while _read_pid(path) is None:
            if time.monotonic() > deadline:
                raise RuntimeError(f"{daemon} wrote no pid file {path}; {self.log_tail(daemon)}")
            time.sleep(0.1)

    def wait_idle(self, timeout: float = NODE_IDLE_TIMEOUT_S) -> None:
        deadline = time.monotonic() + timeout
        state = ""
        while time.monotonic() < deadline:
            proc = subprocess.run(["sinfo", "-h", "-n", self.node, "-o", "%T"], capture_output=True,
                                  text=True, env=self.env, timeout=30)
            state = proc.stdout.strip() or proc.stderr.strip()
            if state == "idle":
                return
            time.sleep(0.3)
        raise RuntimeError(f"node {self.node} not idle after {timeout:.0f} s (sinfo: {state!r}); "
                           f"{self.log_tail('slurmd')}")

    def log_tail(self, daemon: str, lines: int = 5) -> str:
        try:
            text = (self.root / "log" / f"{daemon}.log").read_text(errors="replace").splitlines()
        except OSError:
            return f"no {daemon} log"
        return f"{daemon} log: " + " | ".join(text[-lines:])

    def stop(self) -> None:
        """Stop the daemons this cluster started (by their pid files), munged only if we started it."""
        pids = [_read_pid(self.root / "slurmd.pid"), _read_pid(self.root / "slurmctld.pid"),
                self.started_munged]
        for pid in pids:
            if pid is not None and _alive(pid):
                os.kill(pid, signal.SIGTERM)
        deadline = time.monotonic() + 10  # both daemons exit within a second of SIGTERM
        for pid in pids:
            while pid is not None and _alive(pid) and time.monotonic() < deadline:
                time.sleep(0.1)
            if pid is not None and _alive(pid):
                os.kill(pid, signal.SIGKILL)


if __name__ == "__main__":
    cluster = SlurmCluster(Path(sys.argv[1]).resolve())
    if "--stop" in sys.argv:
        cluster.stop()
    else:
        cluster.start()
        print(f"export SLURM_CONF={cluster.conf}")
