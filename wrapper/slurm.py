"""Talk to Slurm: submit a batch script, ask what became of jobs.

Launching and parsing stay apart: :class:`Slurm` only runs ``sbatch``,
``scontrol`` and ``sacct``; the ``parse_*`` functions take their text and
return data, and know nothing about processes.

Job ids are strings: ``"123"`` for a job, ``"123_4"`` for task 4 of array job 123.
A job's state is looked up with ``scontrol show job`` first (the controller
remembers finished jobs for MinJobAge, 300 s by default), then with
``sacct`` (needs accounting storage); when neither knows it, the state is
``UNKNOWN`` and the caller decides from the files the batch script left.
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

from .errors import SchedulerError

# Slurm job states (squeue/scontrol/sacct spell them the same way).
ACTIVE_STATES = {
    "PENDING", "CONFIGURING", "RUNNING", "COMPLETING", "SUSPENDED", "STOPPED", "REQUEUED",
    "REQUEUE_HOLD", "REQUEUE_FED", "RESIZING", "SIGNALING", "STAGE_OUT", "RESV_DEL_HOLD",
}
FINISHED_STATES = {
    "COMPLETED", "FAILED", "TIMEOUT", "CANCELLED", "NODE_FAIL", "OUT_OF_MEMORY", "PREEMPTED",
    "BOOT_FAIL", "DEADLINE", "REVOKED", "SPECIAL_EXIT",
}
JOB_ID = re.compile(r"^\d+(_\d+)?$")
# scontrol/sacct calls answer in well under a second; 60 s covers a busy controller.
QUERY_TIMEOUT_S = 60


@dataclass(frozen=True)
class JobState:
    """What Slurm says about one job (or array task)."""

    job_id: str
    state: str  # a Slurm state word (RUNNING, COMPLETED, TIMEOUT, ...) or UNKNOWN
    exit_code: int | None = None  # the batch script's exit code
    signal: int | None = None  # signal that ended it (second field of ExitCode)
    reason: str | None = None  # Slurm's Reason (why pending, why failed), None when "None"
    elapsed_s: float | None = None  # s, run time so far or in total
    nodes: str | None = None
    source: str = "none"  # scontrol, sacct or none

    @property
    def active(self) -> bool:
        return self.state in ACTIVE_STATES

    @property
    def finished(self) -> bool:
        return self.state in FINISHED_STATES


# ------------------------------------------------------------------ parsers
def parse_sbatch_parsable(text: str) -> str:
    """Job id from ``sbatch --parsable`` output (``"123"`` or ``"123;cluster"``)."""
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    if not lines:
        raise SchedulerError("sbatch printed no job id")
    job_id = lines[-1].split(";")[0]
    if not re.fullmatch(r"\d+", job_id):
        raise SchedulerError(f"sbatch printed no job id: {lines[-1]!r}")
    return job_id


def parse_duration(text: str | None) -> float | None:
    """Seconds in a Slurm duration: ``MM:SS``, ``HH:MM:SS``, ``D-HH:MM:SS`` (None if not one)."""
    if not text:
        return None
    m = re.fullmatch(r"(?:(\d+)-)?(?:(\d+):)?(\d+):(\d+)(?:\.\d+)?", text.strip())
    if not m:
        return None
    d, h, mi, s = (int(x) if x else 0 for x in m.groups())
    return float(((d * 24 + h) * 60 + mi) * 60 + s)


def expand_task_ids(spec: str) -> list[int]:
    """Array task ids in a Slurm spec: ``"3"``, ``"0-2"``, ``"1,4-6"``, ``"0-9%2"``, ``"0-8:2"``."""
    ids: list[int] = []
    spec = spec.split("%")[0].strip("[]")
    for part in filter(None, spec.split(",")):
        m = re.fullmatch(r"(\d+)(?:-(\d+)(?::(\d+))?)?", part)
        if not m:
            raise ValueError(f"not an array task spec: {spec!r}")
        lo = int(m.group(1))
        hi = int(m.group(2)) if m.group(2) else lo
        ids.extend(range(lo, hi + 1, int(m.group(3) or 1)))
    return ids


def parse_scontrol_records(text: str) -> list[dict[str, str]]:
    """Records of ``scontrol show job -o`` (one line each) as key -> value dicts.

    A value may contain spaces (a job name, a command path); a token without
    ``=`` continues the previous value.
    """
    records = []
    for line in text.splitlines():
        if not line.strip():
            continue
        rec: dict[str, str] = {}
        key = None
        for tok in line.split(" "):
            k, sep, v = tok.partition("=")
            if sep and re.fullmatch(r"[A-Za-z][A-Za-z0-9_/:]*", k):
                key = k
                rec[key] = v
            elif key is not None and tok:
                rec[key] += " " + tok
        if rec:
            records.append(rec)
    return records


def _exit_pair(text: str | None) -> tuple[int | None, int | None]:
    m = re.fullmatch(r"(\d+):(\d+)", (text or "").strip())
    return (int(m.group(1)), int(m.group(2))) if m else (None, None)


def _none(v: str | None) -> str | None:
    return None if v in (None, "", "None", "(null)") else v


def states_from_scontrol(text: str) -> dict[str, JobState]:
    """Job id (``"123"`` or ``"123_4"``) -> JobState, from ``scontrol show job -o`` text.

    A pending array keeps its not-yet-started tasks in one record whose
    ArrayTaskId is a range; each task in it gets that record's state.
    """
    out: dict[str, JobState] = {}
    for rec in parse_scontrol_records(text):
        state = rec.get("JobState", "UNKNOWN").split()[0]
        code, sig = _exit_pair(rec.get("ExitCode"))
        common = dict(state=state, exit_code=code, signal=sig, reason=_none(rec.get("Reason")),
                      elapsed_s=parse_duration(rec.get("RunTime")), nodes=_none(rec.get("NodeList")),
                      source="scontrol")
        if "ArrayJobId" in rec and "ArrayTaskId" in rec:
            for task in expand_task_ids(rec["ArrayTaskId"]):
                jid = f"{rec['ArrayJobId']}_{task}"
                out[jid] = JobState(job_id=jid, **common)
        elif "JobId" in rec:
            out[rec["JobId"]] = JobState(job_id=rec["JobId"], **common)
    return out


SACCT_FIELDS = "JobID,State,ExitCode,ElapsedRaw,NodeList,Reason"


def states_from_sacct(text: str) -> dict[str, JobState]:
    """Job id -> JobState from ``sacct -n -X -P -o JobID,State,ExitCode,ElapsedRaw,NodeList,Reason``."""
    out: dict[str, JobState] = {}
    for line in text.splitlines():
        f = line.split("|")
        if len(f) < 5 or not f[0]:
            continue
        state = f[1].split()[0] if f[1] else "UNKNOWN"  # "CANCELLED by 0" -> CANCELLED
        code, sig = _exit_pair(f[2])
        common = dict(state=state, exit_code=code, signal=sig,
                      reason=_none(f[5]) if len(f) > 5 else None,
                      elapsed_s=float(f[3]) if f[3].isdigit() else None,
                      nodes=_none(f[4]), source="sacct")
        m = re.fullmatch(r"(\d+)_\[?([0-9,\-%:]+)\]?", f[0])
        if m:
            for task in expand_task_ids(m.group(2)):
                jid = f"{m.group(1)}_{task}"
                out[jid] = JobState(job_id=jid, **common)
        elif re.fullmatch(r"\d+", f[0]):
            out[f[0]] = JobState(job_id=f[0], **common)
    return out


# ------------------------------------------------------------------ commands
class Slurm:
    """The Slurm client commands on PATH (``SLURM_CONF`` and the rest come from the environment)."""

    def __init__(self, env: dict[str, str] | None = None):
        self.env = env

    def require(self, program: str = "sbatch") -> str:
        """Path of a Slurm client command; raises SchedulerError when it is not installed."""
        exe = shutil.which(program, path=(self.env or os.environ).get("PATH"))
        if exe is None:
            raise SchedulerError(
                f"'{program}' not found: this machine has no Slurm client commands "
                "(on a cluster, submit from a login node; here: apt-get install -y slurm-wlm munge)")
        return exe

    def _run(self, args: list[str], *, check: bool = True, cwd: Path | None = None,
             timeout: float = QUERY_TIMEOUT_S) -> subprocess.CompletedProcess:
        exe = self.require(args[0])
        try:
            proc = subprocess.run([exe, *args[1:]], capture_output=True, text=True, cwd=cwd,
                                  env=self.env, timeout=timeout, stdin=subprocess.DEVNULL)
        except subprocess.TimeoutExpired:
            raise SchedulerError(f"{args[0]} did not answer within {timeout:.0f} s") from None
        if check and proc.returncode != 0:
            msg = (proc.stderr or proc.stdout).strip().splitlines()
            raise SchedulerError(f"{args[0]} failed (exit {proc.returncode}): "
                                 f"{msg[-1] if msg else 'no message'}")
        return proc

    def submit(self, script: Path, *, test_only: bool = False) -> str:
        """``sbatch`` the script (from its own folder); returns the job id.

        ``test_only`` asks Slurm whether and when it would run the job, submitting
        nothing; returns sbatch's answer line instead of a job id.
        """
        script = Path(script)
        if test_only:
            proc = self._run(["sbatch", "--test-only", str(script)], cwd=script.parent)
            return (proc.stderr or proc.stdout).strip()
        proc = self._run(["sbatch", "--parsable", str(script)], cwd=script.parent)
        return parse_sbatch_parsable(proc.stdout)

    def cancel(self, job_id: str) -> None:
        self._run(["scancel", job_id])

    def query(self, job_ids: list[str]) -> dict[str, JobState]:
        """State of each job id (``UNKNOWN`` where Slurm no longer knows it)."""
        bad = [j for j in job_ids if not JOB_ID.match(j)]
        if bad:
            raise SchedulerError(f"not a Slurm job id: {bad[0]!r}")
        found: dict[str, JobState] = {}
        # One scontrol call per array (or plain job) lists all its tasks at once.
        for base in sorted({j.split("_")[0] for j in job_ids}, key=int):
            proc = self._run(["scontrol", "show", "job", "-o", base], check=False)
            if proc.returncode == 0:
                found.update(states_from_scontrol(proc.stdout))
            elif "Invalid job id" not in proc.stderr:
                # Not "forgotten" but "could not ask" (controller down, no config): never
                # let that read as a vanished job, which collect would record as failed.
                msg = (proc.stderr or proc.stdout).strip().splitlines()
                raise SchedulerError(f"scontrol failed (exit {proc.returncode}): "
                                     f"{msg[-1] if msg else 'no message'}")
        missing = [j for j in job_ids if j not in found]
        if missing and shutil.which("sacct", path=(self.env or os.environ).get("PATH")):
            bases = sorted({j.split("_")[0] for j in missing}, key=int)
            proc = self._run(["sacct", "-n", "-X", "-P", "-o", SACCT_FIELDS, "-j", ",".join(bases)],
                             check=False)
            if proc.returncode == 0:  # accounting disabled: exit 1, "storage is disabled"
                found.update({k: v for k, v in states_from_sacct(proc.stdout).items() if k in missing})
        return {j: found.get(j, JobState(job_id=j, state="UNKNOWN")) for j in job_ids}
