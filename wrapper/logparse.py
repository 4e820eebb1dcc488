"""Parse what LIGGGHTS writes: its log file and the file of ``fix massflow/mesh``.

Pure functions: text (or a path) in, data out.  Nothing here launches the
engine, and nothing raises on a damaged log: a log cut anywhere (a killed run
leaves a block-buffered file that usually ends mid-line) or with foreign lines
mixed in still parses, and returns whatever rows it holds.

Formats, as LIGGGHTS-PUBLIC 3.8.0 writes them (see tests/data/logs/README.md
for the logs these were read from):

* First line ``LIGGGHTS (Version LIGGGHTS-PUBLIC 3.8.0, compiled ... )``.
* Input lines are echoed into the log (LIGGGHTS' default ``echo log``); a line
  with ``${var}`` is echoed once per substitution, the last echo is final.
* A thermo block is a header line starting with ``Step`` followed by rows of
  numbers, one per thermo step; ``INFO:``, ``WARNING:``, insertion progress
  and ``print`` output can appear between rows.  It ends at
  ``Loop time of T on P procs for N steps with A atoms, finish time <date>``.
* Header names are not the ``thermo_style`` keywords: ``ke`` prints as
  ``KinEng``, ``vol`` as ``Volume``, and ``c_ID`` / ``f_ID[i]`` / ``v_ID`` print
  as ``ID`` / ``ID[i]`` / ``ID`` without the prefix, cut to 8 characters (so
  ``f_massflow[1]`` and ``f_massflow[2]`` both print as ``massflow``).  Column
  names are therefore taken from the echoed ``thermo_style custom`` command
  when it matches the header, and mapped back from the header otherwise.
* After ``Loop time``: ``Pair  time (%) = 0.865347 (72.441)`` and likewise
  ``Neigh``, ``Comm ``, ``Outpt``, ``Other`` (LIGGGHTS 3.8 prints no ``Modify``
  line: fix time is inside ``Other``, which is the loop time minus the rest),
  then ``Nlocal/Nghost/Neighs`` histograms, ``Total # of neighbors = N``,
  ``Ave neighs/atom = x`` (left out when there are no atoms),
  ``Neighbor list builds = n`` and ``Dangerous builds = n``.
* ``WARNING: ... (./src/file.cpp:123)``, ``ERROR: ... (./src/file.cpp:123)``
  or ``ERROR on proc N: ...``.
* Our decks add ``print`` lines ``LGH_STAGE <name>`` and ``LGH_VAR <name> <value>``.
"""
from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
import pandas as pd

from .result import DISCHARGE_COLUMNS, TIMINGS_COLUMNS, empty_frame

__all__ = [
    "LogData",
    "parse_log",
    "parse_log_file",
    "parse_massflow_file",
    "discharge_from_thermo",
    "thermo_column_name",
]

# thermo_style keyword -> header LIGGGHTS prints (src/thermo.cpp, parse_fields).
KEYWORD_TO_HEADER = {
    "step": "Step", "elapsed": "Elapsed", "elaplong": "Elaplong", "dt": "Dt",
    "time": "Time", "cpu": "CPU", "tpcpu": "T/CPU", "spcpu": "S/CPU",
    "cpuremain": "CPULeft", "part": "Part", "cu": "Cu", "atoms": "Atoms",
    "temp": "Temp", "press": "Press", "pe": "PotEng", "ke": "KinEng",
    "etotal": "TotEng", "enthalpy": "Enthalpy", "evdwl": "E_vdwl",
    "ecoul": "E_coul", "epair": "E_pair", "ebond": "E_bond", "eangle": "E_angle",
    "edihed": "E_dihed", "eimp": "E_impro", "emol": "E_mol", "elong": "E_long",
    "etail": "E_tail", "vol": "Volume", "density": "Density", "lx": "Lx",
    "ly": "Ly", "lz": "Lz", "xlo": "Xlo", "xhi": "Xhi", "ylo": "Ylo",
    "yhi": "Yhi", "zlo": "Zlo", "zhi": "Zhi", "xy": "Xy", "xz": "Xz", "yz": "Yz",
    "xlat": "Xlat", "ylat": "Ylat", "zlat": "Zlat", "pxx": "Pxx", "pyy": "Pyy",
    "pzz": "Pzz", "pxy": "Pxy", "pxz": "Pxz", "pyz": "Pyz", "fmax": "Fmax",
    "fnorm": "Fnorm", "cella": "Cella", "cellb": "Cellb", "cellc": "Cellc",
    "cellalpha": "CellAlpha", "cellbeta": "CellBeta", "cellgamma": "CellGamma",
}
HEADER_TO_KEYWORD = {v: k for k, v in KEYWORD_TO_HEADER.items()}
# Keywords LIGGGHTS prints as integers.
INTEGER_KEYWORDS = {"step", "elapsed", "elaplong", "atoms", "part"}
# Predefined styles (src/thermo.cpp); "multi" prints no header and is not parsed.
THERMO_STYLE_ONE = ["step", "temp", "epair", "emol", "etotal", "press"]

# Timing breakdown name in the log -> phase name in the Result schema.
TIMING_PHASES = {
    "Pair": "pair", "Neigh": "neigh", "Comm": "comm", "Outpt": "output",
    "Output": "output", "Modify": "modify", "Other": "other",
    "Bond": "bond", "Kspce": "kspace",
}
SCHEMA_PHASES = ["pair", "neigh", "comm", "output", "modify", "other"]

RUN_COLUMNS = (
    ["run_index", "loop_s", "procs", "steps", "atoms"]
    + [f"{p}_{u}" for p in SCHEMA_PHASES for u in ("s", "pct")]
    + ["total_neighbors", "ave_neighs_per_atom", "neighbor_list_builds",
       "dangerous_builds", "started", "finish_time", "memory_mb",
       "atoms_per_rank_max", "atoms_per_rank_min"]
)

_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|[-+]?(?:nan|inf)", re.I)
_VERSION = re.compile(r"^(?:LIGGGHTS|LAMMPS)\s*\((?:Version\s+)?(?P<inner>[^,)]*)")
_VERSION_NUMBER = re.compile(r"\d+(?:\.\d+)+")
_LOOP = re.compile(
    r"^Loop time of (?P<loop>\S+) on (?P<procs>\d{1,18}) procs?"  # 18 digits: fits int64
    r"(?: \(\d+ OpenMP threads\))?"
    r" for (?P<steps>\d{1,18}) steps with (?P<atoms>\d{1,18}) atoms"
    r"(?:, finish time (?P<finish>.*\S))?\s*$"
)
_NLOCAL = re.compile(r"^Nlocal:\s+(?P<ave>\S+) ave (?P<max>\S+) max (?P<min>\S+) min\s*$")
_TIMING = re.compile(r"^(?P<name>\w+)\s+time \(%\) = (?P<sec>\S+) \((?P<pct>\S+)\)\s*$")
_NEIGHBOR_LINES = {
    "Total # of neighbors": ("total_neighbors", int),
    "Ave neighs/atom": ("ave_neighs_per_atom", float),
    "Neighbor list builds": ("neighbor_list_builds", int),
    "Dangerous builds": ("dangerous_builds", int),
}


def _is_number(token: str) -> bool:
    return _NUMBER.fullmatch(token) is not None


def thermo_column_name(keyword: str) -> str:
    """Column name this module gives a ``thermo_style custom`` keyword (``f_MF[1]`` -> ``f_mf[1]``)."""
    return keyword.lower()


def _expected_header(keyword: str) -> str | None:
    """Header text LIGGGHTS prints for one thermo_style keyword (None: unknown keyword)."""
    if keyword[:2] in ("c_", "f_", "v_"):
        return keyword[2:10]  # ID (with any [i]) cut to 8 characters, as thermo.cpp does
    return KEYWORD_TO_HEADER.get(keyword)


def _column_names(header: list[str], keywords: list[str] | None) -> list[str]:
    """Column names for a thermo header, from the echoed thermo_style when it matches."""
    if keywords is not None:
        expected = [_expected_header(k) for k in keywords]
        if expected == header:
            return [thermo_column_name(k) for k in keywords]
        # Styles other than custom get a Volume column added when the box changes.
        if expected + ["Volume"] == header:
            return [thermo_column_name(k) for k in keywords] + ["vol"]
    names = []
    for token in header:
        names.append(HEADER_TO_KEYWORD.get(token, token.lower()))
    # A header can repeat a name (two IDs sharing their first 8 characters).
    seen: dict[str, int] = {}
    unique = []
    for name in names:
        if name in seen:
            seen[name] += 1
            unique.append(f"{name}_{seen[name]}")
        else:
            seen[name] = 0
            unique.append(name)
    return unique


def _thermo_keywords(line: str) -> list[str] | None:
    """Keywords of an echoed ``thermo_style`` command; None when not parseable."""
    tokens = line.split("#", 1)[0].split()
    if len(tokens) < 2 or tokens[0] != "thermo_style" or "${" in line or "$(" in line:
        return None
    if tokens[1] == "custom" and len(tokens) > 2:
        return tokens[2:]
    if tokens[1] == "one" and len(tokens) == 2:
        return list(THERMO_STYLE_ONE)
    return None


@dataclass
class _Block:
    run_index: int
    columns: list[str]
    rows: list[list[float]] = field(default_factory=list)
    stages: list[str | None] = field(default_factory=list)
    started: str | None = None
    memory_mb: float | None = None


@dataclass
class LogData:
    """What one LIGGGHTS log holds.

    thermo   one row per thermo line of every run: ``run_index`` (0-based count of
             thermo blocks, i.e. of ``run`` commands that printed a header),
             ``stage`` (last ``LGH_STAGE`` name before the row, None before any),
             then the thermo columns named by their thermo_style keywords,
             lower-cased (``step``, ``atoms``, ``ke``, ``c_1``, ``f_mf[1]``, ...).
             Units are the deck's (SI for our decks: ``ke`` in J, ``time`` in s).
             A block without its ``Loop time`` line (killed run) is included.
    runs     one row per ``Loop time`` line: run_index, loop_s (s), procs, steps,
             atoms, <phase>_s (s) and <phase>_pct (% of loop time, as printed)
             for pair, neigh, comm, output, modify, other (NaN where not
             printed: LIGGGHTS 3.8 prints no modify line), total_neighbors,
             ave_neighs_per_atom, neighbor_list_builds, dangerous_builds,
             started / finish_time (the engine's date strings), memory_mb
             (memory per processor, Mbytes), atoms_per_rank_max / _min (the
             ``Nlocal`` line: the most and fewest atoms a rank held at the end,
             the MPI load balance).
    stages   (name, run_index) per ``LGH_STAGE`` line: the run open at the
             marker, or the index the next run gets when none is open.
    variables  ``LGH_VAR name value`` lines, values in print order.
    ended_mid_run  the log stops inside a thermo block (no ``Loop time``):
             a killed run, or an error during a run.
    """

    version: str | None = None
    version_line: str | None = None
    thermo: pd.DataFrame = field(default_factory=lambda: _thermo_frame([]))
    runs: pd.DataFrame = field(default_factory=lambda: _runs_frame([]))
    warnings: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    error_line: str | None = None
    stages: list[tuple[str, int]] = field(default_factory=list)
    variables: dict[str, list[float]] = field(default_factory=dict)
    ended_mid_run: bool = False

    def timings(self) -> pd.DataFrame:
        """Result timings table: phase, seconds (s, summed over runs), fraction of loop time.

        Only phases the log printed are listed (LIGGGHTS 3.8 has no modify line;
        that time is in other).  The denominator is the summed loop time of the
        runs whose breakdown was printed, so a log cut between a ``Loop time``
        line and its breakdown does not skew the fractions.
        """
        runs = self.runs
        if runs.empty:
            return empty_frame(TIMINGS_COLUMNS)
        phases = [p for p in SCHEMA_PHASES if runs[f"{p}_s"].notna().any()]
        extra = sorted(
            c[:-2] for c in runs.columns
            if c.endswith("_s") and c not in ("loop_s",) and c[:-2] not in SCHEMA_PHASES
            and runs[c].notna().any()
        )
        phases += extra
        if not phases:
            return empty_frame(TIMINGS_COLUMNS)
        has_breakdown = runs[[f"{p}_s" for p in phases]].notna().any(axis=1)
        total = float(runs.loc[has_breakdown, "loop_s"].sum())
        seconds = [float(runs.loc[has_breakdown, f"{p}_s"].sum()) for p in phases]
        fraction = [s / total if total > 0 else math.nan for s in seconds]
        return pd.DataFrame({"phase": phases, "seconds": seconds, "fraction": fraction})


def parse_log_file(path: str | os.PathLike) -> LogData:
    """Parse a LIGGGHTS log file (bytes that are not UTF-8 are replaced, not fatal)."""
    data = Path(path).read_bytes()
    return parse_log(data.decode("utf-8", errors="replace"))


def parse_log(text: str) -> LogData:
    """Parse the text of a LIGGGHTS log; never raises on damaged or foreign content."""
    out = LogData()
    lines = text.split("\n")
    # A text not ending in a newline was cut mid-line (a killed run): its last
    # line may hold a cut number, so it is used only for WARNING/ERROR text.
    last_is_partial = not text.endswith("\n")

    thermo_keywords: list[str] | None = None
    blocks: list[_Block] = []
    block: _Block | None = None  # open thermo block (header seen, no Loop time yet)
    run_count = 0
    runs: list[dict] = []
    last_run: dict | None = None
    stage: str | None = None
    started: str | None = None
    memory_mb: float | None = None

    for number, raw in enumerate(lines):
        line = raw.rstrip("\r")
        s = line.strip()
        if not s:
            continue
        partial = last_is_partial and number == len(lines) - 1
        first = s[0]

        # Thermo rows are most of a log: try them first.
        if block is not None and (first.isdigit() or first in "-+."):
            if not partial:
                tokens = s.split()
                if len(tokens) == len(block.columns) and all(map(_is_number, tokens)):
                    block.rows.append([float(t) for t in tokens])
                    block.stages.append(stage)
            continue

        if s.startswith("WARNING"):
            out.warnings.append(s)
            continue
        if s.startswith("ERROR"):
            out.errors.append(s)
            continue
        if partial:
            continue

        if s.startswith("LGH_STAGE"):
            tokens = s.split()
            if tokens[0] == "LGH_STAGE" and len(tokens) == 2:
                stage = tokens[1]
                out.stages.append((stage, block.run_index if block is not None else run_count))
            continue
        if s.startswith("LGH_VAR"):
            tokens = s.split()
            if tokens[0] == "LGH_VAR" and len(tokens) == 3 and _is_number(tokens[2]):
                out.variables.setdefault(tokens[1], []).append(float(tokens[2]))
            continue
        if s.startswith("thermo_style"):
            keywords = _thermo_keywords(s)
            if keywords is not None:
                thermo_keywords = keywords
            continue
        if s.startswith("Step"):
            tokens = s.split()
            # Not "no number in the header": c_1 prints as a header named "1".
            if tokens[0] == "Step":
                block = _Block(run_count, _column_names(tokens, thermo_keywords),
                               started=started, memory_mb=memory_mb)
                started = memory_mb = None
                blocks.append(block)
                run_count += 1
            continue
        if s.startswith("Loop time of"):
            m = _LOOP.match(s)
            if m is None or not _is_number(m["loop"]):
                continue
            if block is None:  # a Loop line with no header of its own
                block = _Block(run_count, [])
                run_count += 1
            last_run = {
                "run_index": block.run_index,
                "loop_s": float(m["loop"]),
                "procs": int(m["procs"]),
                "steps": int(m["steps"]),
                "atoms": int(m["atoms"]),
                "started": block.started,
                "finish_time": m["finish"],
                "memory_mb": block.memory_mb,
            }
            runs.append(last_run)
            block = None
            continue
        if s.startswith("Setting up run at"):
            started = s[len("Setting up run at"):].strip() or None
            continue
        if s.startswith("Memory usage per processor"):
            tokens = s.split()
            if len(tokens) >= 6 and _is_number(tokens[5]):
                memory_mb = float(tokens[5])
            continue
        if out.version_line is None and (s.startswith("LIGGGHTS (") or s.startswith("LAMMPS (")):
            out.version_line = s
            m = _VERSION.match(s)
            if m:
                inner = m["inner"].strip()
                num = _VERSION_NUMBER.search(inner)
                out.version = num.group(0) if num else (inner or None)
            continue

        if last_run is not None:
            m = _TIMING.match(s)
            if m:
                phase = TIMING_PHASES.get(m["name"], m["name"].lower())
                if (f"{phase}_s" not in last_run and _is_number(m["sec"])
                        and _is_number(m["pct"])):
                    last_run[f"{phase}_s"] = float(m["sec"])
                    last_run[f"{phase}_pct"] = float(m["pct"])
                continue
            m = _NLOCAL.match(s)
            if m:
                if "atoms_per_rank_max" not in last_run and all(
                        _is_number(m[k]) for k in ("max", "min")):
                    last_run["atoms_per_rank_max"] = float(m["max"])
                    last_run["atoms_per_rank_min"] = float(m["min"])
                continue
            key, sep, value = s.partition(" = ")
            if sep and key in _NEIGHBOR_LINES:
                name, kind = _NEIGHBOR_LINES[key]
                value = value.strip()
                if _is_number(value) and name not in last_run:
                    number_value = float(value)
                    if kind is int and number_value.is_integer() and abs(number_value) < 2**53:
                        last_run[name] = int(number_value)
                    elif kind is float:
                        last_run[name] = number_value

    out.ended_mid_run = block is not None and bool(block.columns)
    out.error_line = out.errors[0] if out.errors else None
    out.thermo = _thermo_frame(blocks)
    out.runs = _runs_frame(runs)
    return out


def _thermo_frame(blocks: list[_Block]) -> pd.DataFrame:
    frames = []
    columns: list[str] = ["run_index", "stage"]
    for b in blocks:
        for c in b.columns:
            if c not in columns:
                columns.append(c)
        if not b.rows:
            continue
        frame = pd.DataFrame(np.array(b.rows, dtype="float64").reshape(len(b.rows), len(b.columns)),
                             columns=b.columns)
        frame.insert(0, "stage", pd.Series(b.stages, dtype="object"))
        frame.insert(0, "run_index", b.run_index)
        frames.append(frame)
    if not frames:
        dtypes = {"run_index": "int64", "stage": "object"}
        return pd.DataFrame({c: pd.Series(dtype=dtypes.get(c, "float64")) for c in columns})
    thermo = pd.concat(frames, ignore_index=True, sort=False).reindex(columns=columns)
    thermo["run_index"] = thermo["run_index"].astype("int64")
    thermo["stage"] = thermo["stage"].astype("object")
    for c in columns[2:]:
        if c in INTEGER_KEYWORDS:
            col = thermo[c]
            whole = col.dropna()
            # Integers only if they are whole and exact in float64 (garbage can hold inf).
            if (np.isfinite(whole) & (whole == np.round(whole)) & (whole.abs() < 2**53)).all():
                thermo[c] = col.astype("int64") if col.notna().all() else col.astype("Int64")
    return thermo


def _runs_frame(runs: list[dict]) -> pd.DataFrame:
    columns = list(RUN_COLUMNS)
    for r in runs:
        for k in r:
            if k not in columns:
                columns.append(k)
    frame = pd.DataFrame(runs, columns=columns)
    for c in ("started", "finish_time"):
        frame[c] = frame[c].astype("object")
    for c in ("run_index", "procs", "steps", "atoms"):
        frame[c] = frame[c].astype("int64")
    for c in ("total_neighbors", "neighbor_list_builds", "dangerous_builds"):
        frame[c] = frame[c].astype("Int64")
    for c in columns:
        if c.endswith("_s") or c.endswith("_pct") or c in ("ave_neighs_per_atom", "memory_mb",
                                                            "atoms_per_rank_max",
                                                            "atoms_per_rank_min"):
            frame[c] = frame[c].astype("float64")
    return frame


# ---------------------------------------------------------------- massflow

def parse_massflow_file(
    path_or_text: str | os.PathLike | Sequence[str | os.PathLike],
    density: float | None = None,
) -> pd.DataFrame:
    """Discharge table from the ``file`` output of ``fix massflow/mesh``.

    That file has one line per particle crossing the mesh, not totals::

        # ID time  diameter x y z u v w  (ex ey ez, color)
        90  0.07751  0.008 0.00235 -0.02156 -0.02    0    0 -0.7603

    (``time`` only with the fix's ``writeTime`` keyword; it is timestep *
    step, printed like every field with ``%4.4g``, i.e. 4 significant
    digits).  With more than one MPI rank each rank writes ``NAME.<rank>``;
    given ``NAME`` that does not exist, all ``NAME.<rank>`` files are merged.

    path_or_text: a path (str without newline, or PathLike), a sequence of
        paths, or the file's text (a str containing a newline).
    density: particle density (kg/m^3).  The file holds no mass; with a
        density, each crossing adds density * pi/6 * diameter^3 (kg, from a
        4-digit diameter); without one mass_out is NaN.

    Returns DataFrame(time (s, NaN without writeTime), mass_out (kg,
    cumulative), count_out (cumulative)), one row per crossing, by time.
    """
    if isinstance(path_or_text, str) and "\n" in path_or_text:
        texts = [path_or_text]
    elif isinstance(path_or_text, (str, os.PathLike)):
        texts = [p.read_bytes().decode("utf-8", errors="replace")
                 for p in _massflow_paths(Path(path_or_text))]
    else:
        texts = [Path(p).read_bytes().decode("utf-8", errors="replace") for p in path_or_text]

    times: list[float] = []
    diameters: list[float] = []
    for text in texts:
        t, d = _massflow_events(text)
        times += t
        diameters += d
    if not times:
        return empty_frame(DISCHARGE_COLUMNS)
    frame = pd.DataFrame({"time": times, "diameter": diameters})
    if frame["time"].notna().all():
        frame = frame.sort_values("time", kind="stable", ignore_index=True)
    if density is None:
        mass = np.full(len(frame), np.nan)
    else:
        mass = np.cumsum(density * math.pi / 6.0 * frame["diameter"].to_numpy() ** 3)
    return pd.DataFrame({
        "time": frame["time"].astype("float64"),
        "mass_out": mass,
        "count_out": np.arange(1, len(frame) + 1, dtype="int64"),
    })


def _massflow_paths(path: Path) -> list[Path]:
    if path.exists():
        return [path]
    ranks = sorted(
        (p for p in path.parent.glob(path.name + ".*") if p.suffix[1:].isdigit()),
        key=lambda p: int(p.suffix[1:]),
    )
    if not ranks:
        raise FileNotFoundError(f"{path}: no massflow file (nor per-rank {path.name}.<rank> files)")
    return ranks


def _massflow_events(text: str) -> tuple[list[float], list[float]]:
    """(time, diameter) of each complete crossing line; time is NaN without writeTime."""
    has_time: bool | None = None
    times: list[float] = []
    diameters: list[float] = []
    lines = text.split("\n")
    if not text.endswith("\n"):
        lines = lines[:-1]  # cut mid-line: the last numbers may be cut too
    for line in lines:
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            names = s.lstrip("#").split("(", 1)[0].split()
            if names[:1] == ["ID"]:
                has_time = "time" in names
            continue
        tokens = s.split()
        if not all(map(_is_number, tokens)):
            continue
        timed = has_time if has_time is not None else len(tokens) >= 9
        need = 9 if timed else 8
        if len(tokens) < need:
            continue
        if timed:
            times.append(float(tokens[1]))
            diameters.append(float(tokens[2]))
        else:
            times.append(math.nan)
            diameters.append(float(tokens[1]))
    return times, diameters


def discharge_from_thermo(thermo: pd.DataFrame, fix_id: str) -> pd.DataFrame:
    """Discharge table from thermo columns ``f_<fix_id>[1]`` (mass, kg) and ``[2]`` (count).

    fix massflow/mesh's global vector: [1] mass that crossed the mesh (kg,
    cumulative), [2] particle count (cumulative), [3] mass rate and [4]
    count rate since the last output, [5] mass and [6] count deleted.
    Rows from runs before the fix existed (NaN) are dropped, and so is the
    first row of a run that repeats the step of the previous run's last row.
    ``time`` comes from the thermo ``time`` column (NaN when not printed).
    """
    mass_col = thermo_column_name(f"f_{fix_id}[1]")
    count_col = thermo_column_name(f"f_{fix_id}[2]")
    if mass_col not in thermo or count_col not in thermo:
        return empty_frame(DISCHARGE_COLUMNS)
    rows = thermo[thermo[mass_col].notna() & thermo[count_col].notna()]
    if "step" in rows:
        rows = rows.drop_duplicates(subset="step", keep="last")
    time = rows["time"] if "time" in rows else pd.Series(np.nan, index=rows.index)
    return pd.DataFrame({
        "time": time.astype("float64").to_numpy(),
        "mass_out": rows[mass_col].astype("float64").to_numpy(),
        "count_out": rows[count_col].astype("float64").to_numpy(),
    })
