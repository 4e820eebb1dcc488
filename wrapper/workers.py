"""Reference-solver threads asked for on the command line: numba allowed that many.

numba starts at most ``NUMBA_NUM_THREADS`` worker threads (default: the core
count) and reads that limit once, when it is first imported.  A command that
asks for more reference-solver threads than the machine has cores (an
oversubscribed point of a scaling study, a check on a laptop of a 16-thread
setting) gets them, as LIGGGHTS ranks above the core count get
``mpirun --oversubscribe`` (launch.py): :func:`allow_threads` raises the limit
before numba is imported, and the run records that its threads shared cores.
Without this, such a command died after its first points with a traceback from
deep inside the solver.
"""
from __future__ import annotations

import os
import sys

from .errors import LghError


def allow_threads(n: int, option: str = "--threads") -> None:
    """Let numba start ``n`` threads in this process (``option`` names the request in errors).

    Before numba is imported the limit is raised to ``n`` where it is lower;
    afterwards, or where the user set ``NUMBA_NUM_THREADS`` lower, a request
    above it is an error that says what to do.
    """
    if "numba" in sys.modules:
        import numba

        limit = numba.config.NUMBA_NUM_THREADS
        if n > limit:
            raise LghError(f"{option}: {n} threads, but numba was started with at most {limit} in this "
                           f"process; set NUMBA_NUM_THREADS={n} before running")
        return
    env = os.environ.get("NUMBA_NUM_THREADS")
    if env is not None:
        try:
            limit = int(env)
        except ValueError:
            raise LghError(f"NUMBA_NUM_THREADS: expected a whole number, got {env!r}") from None
        if n > limit:
            raise LghError(f"{option}: {n} threads, but NUMBA_NUM_THREADS={env} allows at most {limit}; "
                           f"raise it or ask for fewer threads")
        return
    if n > (os.cpu_count() or 1):
        os.environ["NUMBA_NUM_THREADS"] = str(n)
