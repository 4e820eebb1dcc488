"""Live progress of a running engine: step of total, simulated time, ETA.

Written to stderr on one refreshed line when stderr is a terminal; silent
otherwise (CI logs and pipes stay clean).
"""
from __future__ import annotations

import sys
import time
from pathlib import Path


def last_thermo_step(log_path: Path, tail_bytes: int = 8192) -> int | None:
    """Step number of the last complete thermo row in a (growing) LIGGGHTS log."""
    try:
        with open(log_path, "rb") as fh:
            fh.seek(0, 2)
            size = fh.tell()
            fh.seek(max(0, size - tail_bytes))
            lines = fh.read().decode(errors="replace").splitlines()
    except OSError:
        return None
    for line in reversed(lines[:-1]):  # the last line may be half-written
        fields = line.split()
        if len(fields) >= 3 and fields[0].isdigit():
            try:
                [float(f) for f in fields[1:]]
            except ValueError:
                continue
            return int(fields[0])
    return None


class Progress:
    """Reports ``label: step N/TOTAL (P %) t = T s, ETA E s``."""

    def __init__(self, label: str, total_steps: int, dt: float, stream=None, enabled: bool | None = None):
        self.label, self.total, self.dt = label, max(1, total_steps), dt
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.t0 = time.monotonic()
        self._shown = False

    def update(self, step: int | None) -> None:
        if not self.enabled or step is None:
            return
        elapsed = time.monotonic() - self.t0
        frac = min(1.0, step / self.total)
        eta = elapsed * (1 - frac) / frac if frac > 0 else float("nan")
        self.stream.write(f"\r{self.label}: step {step}/{self.total} ({100 * frac:4.1f} %) "
                          f"t = {step * self.dt:.4g} s, ETA {eta:5.0f} s (upper bound)   ")
        self.stream.flush()
        self._shown = True

    def close(self) -> None:
        if self._shown:
            self.stream.write("\n")
            self.stream.flush()


class TaskProgress:
    """Reports ``label: frame K/TOTAL (P %) WHAT, ETA E s`` for a known number of like tasks.

    Same rules as :class:`Progress`: one refreshed line on stderr when it is a
    terminal, silent otherwise.  Call :meth:`start` before each task (it shows what
    is being worked on) and :meth:`close` at the end.
    """

    def __init__(self, label: str, total: int, noun: str = "frame", stream=None,
                 enabled: bool | None = None):
        self.label, self.total, self.noun = label, max(1, total), noun
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.t0 = time.monotonic()
        self.done = 0
        self._shown = False

    def start(self, what: str) -> None:
        """Task number ``done + 1`` begins; ``what`` says what it is."""
        if self.enabled:
            elapsed = time.monotonic() - self.t0
            eta = f"{elapsed / self.done * (self.total - self.done):.0f} s" if self.done else "?"
            self.stream.write(f"\r{self.label}: {self.noun} {self.done + 1}/{self.total} "
                              f"({100 * self.done / self.total:4.1f} %) {what}, ETA {eta}\033[K")
            self.stream.flush()
            self._shown = True
        self.done += 1

    def close(self) -> None:
        if self._shown:
            self.stream.write(f"\r{self.label}: {self.total} {self.noun}s in "
                              f"{time.monotonic() - self.t0:.1f} s\033[K\n")
            self.stream.flush()
