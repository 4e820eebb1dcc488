"""Typed errors of the reference solver.

Library code never prints or exits; it raises :class:`SimulationError` with
enough context (step, simulated time, particle id, cause) for a CLI to print
one clear line.
"""
from __future__ import annotations

import math

#: cause codes written by the numba kernels into their error slots
#: (0 means "no error"); the text is what :class:`SimulationError` reports.
CAUSES = {
    1: "non-finite position/velocity/angular velocity (NaN or inf)",
    2: "particle-particle overlap beyond the allowed fraction of the smaller radius",
    3: "particle-wall overlap beyond the allowed fraction of the particle radius",
    4: "particle left the domain box",
    5: "particle centre crossed through a wall",
    6: "particle moved more than the neighbour skin in one step (time step too large or skin too small)",
}

NONFINITE = 1
OVERLAP_PAIR = 2
OVERLAP_WALL = 3
LEFT_DOMAIN = 4
CROSSED_WALL = 5
MOVED_TOO_FAR = 6


class SimulationError(RuntimeError):
    """A simulation state that LIGGGHTS would silently mishandle; we stop.

    Attributes
    ----------
    step : int
        Time step (LIGGGHTS ``step`` counter) at which the problem was detected.
    time : float
        Simulated time at that step (s).
    particle_id : int or None
        Stable particle id (LIGGGHTS atom id) of the first offending particle.
    cause : str
        Human-readable cause.
    code : int
        Machine-readable cause code (see :data:`CAUSES`).
    detail : float
        Cause-specific number (e.g. overlap / smaller radius), NaN if none.
    """

    def __init__(self, step: int, time: float, particle_id, cause: str,
                 code: int = 0, detail: float = math.nan):
        self.step = int(step)
        self.time = float(time)
        self.particle_id = None if particle_id is None else int(particle_id)
        self.cause = str(cause)
        self.code = int(code)
        self.detail = float(detail)
        extra = "" if math.isnan(self.detail) else f" (value {self.detail:.6g})"
        super().__init__(
            f"step {self.step} (t = {self.time:.9g} s), particle {self.particle_id}: "
            f"{self.cause}{extra}"
        )
