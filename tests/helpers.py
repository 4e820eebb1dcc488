"""Small helpers shared by the tests (no fixtures with side effects)."""
from __future__ import annotations

import copy
import json
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CASES = ROOT / "cases"
TEST_CASES = ROOT / "tests" / "cases"
#: the reference solver's modules that hold numba kernels
KERNEL_MODULES = ("contact", "finish", "integrate", "motion", "neighbor", "pair", "stepper", "sync",
                  "walls")


def kernel_dispatchers():
    """``(module name, function name, dispatcher)`` of every numba kernel the reference
    solver defines (each once: under the module that defines it, not those importing it)."""
    import importlib

    from numba.core.registry import CPUDispatcher

    for name in KERNEL_MODULES:
        module = importlib.import_module("reference_solver." + name)
        for fn_name, fn in vars(module).items():
            if isinstance(fn, CPUDispatcher) and fn.__module__ == module.__name__:
                yield name, fn_name, fn


def lgh_command() -> list[str]:
    """The installed console script, as a user runs it (falls back to python -m wrapper)."""
    exe = Path(sys.executable).parent / "lgh"
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "wrapper"]


def case_dict(name: str) -> dict:
    for d in (TEST_CASES, CASES):
        p = d / f"{name}.toml"
        if p.exists():
            return tomllib.loads(p.read_text())
    raise FileNotFoundError(name)


def mini_hopper() -> dict:
    """tiny_hopper cut down to ~0.6 s of LIGGGHTS: 100 beads, 0.04 s of settle and discharge."""
    data = case_dict("tiny_hopper")
    for path, value in (("stages.0.count", 100), ("stages.1.max_time", 0.04), ("stages.3.duration", 0.04)):
        data = mutate(data, path, value)
    return data


def endless_hopper() -> dict:
    """tiny_hopper whose settle never meets its threshold and lasts 5 s of simulated time
    (25x its usual 0.2 s: half a minute of LIGGGHTS here): for timeout tests, which must
    not finish first on a fast machine."""
    data = case_dict("tiny_hopper")
    for path, value in (("stages.1.max_time", 5.0), ("stages.1.ke_threshold", 1e-30)):
        data = mutate(data, path, value)
    return data


def mutate(data: dict, path: str, value) -> dict:
    """Copy of ``data`` with the dotted ``path`` set to ``value`` (ints index lists)."""
    out = copy.deepcopy(data)
    node = out
    keys = [int(k) if k.isdigit() else k for k in path.split(".")]
    for k in keys[:-1]:
        node = node[k]
    node[keys[-1]] = value
    return out


def to_toml(data: dict) -> str:
    """Minimal TOML writer for test case files (tables, arrays of tables, inline values)."""
    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)  # JSON string escapes are valid TOML basic-string escapes
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {val(x)}" for k, x in v.items()) + " }"
        raise TypeError(v)

    lines = []
    scalars = {k: v for k, v in data.items() if not isinstance(v, dict) and not (
        isinstance(v, list) and v and isinstance(v[0], dict))}
    for k, v in scalars.items():
        lines.append(f"{k} = {val(v)}")
    for k, v in data.items():
        if k in scalars:
            continue
        if isinstance(v, dict):
            if all(isinstance(x, dict) for x in v.values()) and k == "materials":
                for name, sub in v.items():
                    lines.append(f"[{k}.{name}]")
                    lines += [f"{a} = {val(b)}" for a, b in sub.items()]
            else:
                lines.append(f"[{k}]")
                lines += [f"{a} = {val(b)}" for a, b in v.items()]
        else:
            for item in v:
                lines.append(f"[[{k}]]")
                lines += [f"{a} = {val(b)}" for a, b in item.items()]
    return "\n".join(lines) + "\n"


def write_case(tmp_path: Path, data: dict, name="bad.toml") -> Path:
    """``data`` written as a case file ``name`` in ``tmp_path``; its path."""
    p = tmp_path / name
    p.write_text(to_toml(data))
    return p


def assert_refused_in_one_line(path: Path, expect) -> None:
    """Loading the case file ``path`` raises one SceneError line that names the file and
    holds every substring of ``expect``."""
    import pytest

    from wrapper.errors import SceneError
    from wrapper.scene import load_scene

    with pytest.raises(SceneError) as err:
        load_scene(path)
    msg = str(err.value)
    assert msg.startswith(str(path) + ": ") and "\n" not in msg, msg
    for s in expect:
        assert s in msg, f"{s!r} not in {msg!r}"

