"""Read LIGGGHTS text dumps (``dump custom``) such as the scene's ``trace.dump``.

Both engines write ``trace.dump`` in this format (the reference solver writes
it itself), so per-step comparisons read one format.  Pure parser.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd


def read_dump(path: str | Path) -> pd.DataFrame:
    """All frames of a text dump as one frame: step, then the ATOMS columns (id, x, ...)."""
    frames = []
    lines = Path(path).read_text().splitlines()
    i = 0
    while i < len(lines):
        if lines[i].startswith("ITEM: TIMESTEP"):
            try:
                step = int(lines[i + 1])
                n = int(lines[i + 3])
                cols = lines[i + 8].split()[2:]
                body = lines[i + 9:i + 9 + n]
            except (IndexError, ValueError):
                break  # truncated final frame
            if len(body) < n:
                break
            # numpy's C parser: the same doubles as float() (both round correctly), 6x faster
            # (a 900k bed: 2.5 s against 6.8 s, session 28, as RESULTS.md says)
            data = np.loadtxt(body, dtype=float, ndmin=2) if n else np.empty((0, len(cols)))
            df = pd.DataFrame(data, columns=cols)
            df.insert(0, "step", step)
            frames.append(df)
            i += 9 + n
        else:
            i += 1
    if not frames:
        return pd.DataFrame()
    out = pd.concat(frames, ignore_index=True)
    for c in ("id", "type"):
        if c in out:
            out[c] = out[c].astype(int)
    return out


def write_dump_frame(fh, step: int, box_lo, box_hi, columns: list[str], data: np.ndarray) -> None:
    """Append one frame in LIGGGHTS' ``dump custom`` layout (floats at 17 significant digits)."""
    fh.write(f"ITEM: TIMESTEP\n{step}\nITEM: NUMBER OF ATOMS\n{len(data)}\nITEM: BOX BOUNDS ff ff ff\n")
    for a, b in zip(box_lo, box_hi):
        fh.write(f"{a!r} {b!r}\n")
    fh.write("ITEM: ATOMS " + " ".join(columns) + " \n")
    for row in data:
        fh.write(f"{int(row[0])} {int(row[1])} " + " ".join(f"{x:.17g}" for x in row[2:]) + " \n")
