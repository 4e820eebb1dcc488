"""wrapper.dumpparse: a text dump written by write_dump_frame (the reference solver's
bed.dump and trace.dump, in LIGGGHTS' ``dump custom`` layout) reads back to the same
doubles, frame by frame, and a truncated last frame (a killed run) is dropped, not read
as garbage.  A settled bed is saved and loaded this way between the stages of a study,
so one rounded digit would start every timed run from another state."""
from __future__ import annotations

import numpy as np

from wrapper.dumpparse import read_dump, write_dump_frame

COLUMNS = ["id", "type", "radius", "x", "y", "z"]


def frame(rng, n):
    data = np.empty((n, len(COLUMNS)))
    data[:, 0] = np.arange(1, n + 1)
    data[:, 1] = 1
    data[:, 2:] = rng.uniform(-1.0, 1.0, (n, 4)) * 10.0 ** rng.integers(-12, 3, (n, 4))
    # values whose decimal form is hardest to read back: the smallest subnormal, one
    # near the largest double, negative zero, and 17 significant digits that need all 17
    data[0, 2:] = [5e-324, 1.7976931348623157e308, -0.0, 0.1 + 0.2]
    return data


def test_frames_read_back_to_the_same_doubles(tmp_path):
    rng = np.random.default_rng(3)
    frames = [frame(rng, 500), frame(rng, 7)]
    path = tmp_path / "bed.dump"
    with open(path, "w") as fh:
        for step, data in zip((0, 40), frames):
            write_dump_frame(fh, step, (-1.0, -1.0, -1.0), (1.0, 1.0, 1.0), COLUMNS, data)
        # a killed run: the header of a third frame and two of its five rows
        fh.write("ITEM: TIMESTEP\n80\nITEM: NUMBER OF ATOMS\n5\nITEM: BOX BOUNDS ff ff ff\n"
                 "-1 1\n-1 1\n-1 1\nITEM: ATOMS id type radius x y z \n1 1 0.1 0 0 0 \n"
                 "2 1 0.1 0 0 0 \n")
    df = read_dump(path)
    assert sorted(df.step.unique()) == [0, 40]
    for step, data in zip((0, 40), frames):
        got = df[df.step == step]
        assert got.id.dtype.kind == "i" and got.type.dtype.kind == "i"
        assert np.array_equal(got.id, data[:, 0].astype(int))
        # exact: every bit, and the sign of the zero
        values = got[COLUMNS[2:]].to_numpy()
        assert np.array_equal(values.view(np.int64), data[:, 2:].view(np.int64))
