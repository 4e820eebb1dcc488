"""Particle-impact benchmarks with analytic answers (Chung & Ooi 2011, tests 1-4).

C. Chung and J. Y. Ooi, "Benchmark tests for verifying discrete element
modelling codes at particle impact level", Granular Matter 13 (2011) 643-656.

Each benchmark is an ordinary Scene (a ``place`` stage and a ``run``) run on
both engines with a full-precision per-step trace; the measured maximum force,
maximum overlap, contact duration, restitution, rebound velocity and spin are
compared with Hertz theory and rigid-body impact theory.  Writes ``verify.csv``
(test, case, engine, quantity, measured, expected, rel_err, tolerance, passed,
note) and a plot per test.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from .dumpparse import read_dump
from .hertz import effective_modulus
from .result import write_csv_atomic
from .runs import run_scene
from .scene import Scene, scene_from_dict

# Chung & Ooi's materials (SI).  A "rigid" plane is a wall material so stiff
# that it adds under 1e-6 to 1/E* (LIGGGHTS needs a finite modulus).
MATERIALS = {
    "glass": dict(density=2800.0, youngs_modulus=4.8e10, poisson_ratio=0.20),
    "limestone": dict(density=2500.0, youngs_modulus=2.0e10, poisson_ratio=0.25),
    "aluminium": dict(density=2700.0, youngs_modulus=7.0e10, poisson_ratio=0.33),
    "magnesium": dict(density=1800.0, youngs_modulus=4.0e10, poisson_ratio=0.35),
    "alumina": dict(density=4000.0, youngs_modulus=3.8e11, poisson_ratio=0.23),
    "castiron": dict(density=7000.0, youngs_modulus=1.0e11, poisson_ratio=0.25),
    "rigid": dict(density=7800.0, youngs_modulus=1.0e18, poisson_ratio=0.25),
}

STEPS_PER_CONTACT = 200  # time step = Hertz contact time / 200


@dataclass(frozen=True)
class Impact:
    test: int
    case: str
    material: str
    radius: float  # m
    speed: float  # m/s, magnitude of the (relative) impact velocity
    angle_deg: float = 0.0  # incidence from the plane normal (test 4)
    wall: bool = False  # sphere against a rigid plane, else two identical spheres
    restitution: float = 1.0
    friction: float = 0.0


def effective(imp: Impact) -> tuple[float, float, float]:
    """(E* Pa, R* m, m* kg) as LIGGGHTS defines them for this impact."""
    m = MATERIALS[imp.material]
    e, nu = m["youngs_modulus"], m["poisson_ratio"]
    mass = m["density"] * 4.0 / 3.0 * math.pi * imp.radius**3
    if imp.wall:
        w = MATERIALS["rigid"]
        return effective_modulus(e, nu, w["youngs_modulus"], w["poisson_ratio"]), imp.radius, mass
    return effective_modulus(e, nu, e, nu), imp.radius / 2, mass / 2


def hertz(imp: Impact) -> dict[str, float]:
    """Hertz theory of an elastic normal impact at the normal speed of ``imp``."""
    from .hertz import hertz_impact

    estar, rstar, mstar = effective(imp)
    return hertz_impact(estar, rstar, mstar, imp.speed * math.cos(math.radians(imp.angle_deg)))


def rigid_body_oblique(imp: Impact) -> dict[str, float]:
    """Rebound of a sphere on a rigid plane with Coulomb friction (rigid-body impulse theory).

    Gross sliding throughout when tan(angle) >= 7/2 mu (1+e): the tangential
    velocity drops by mu (1+e) v_n and the spin is 5 mu (1+e) v_n / (2 R).
    Otherwise the contact point ends rolling: v_t' = 5/7 v_t, omega' = v_t'/R.
    (Tangential compliance, as in Maw, Barber & Fawcett, changes the small-angle
    end; there only the engines are compared with each other.)
    """
    th = math.radians(imp.angle_deg)
    vn, vt = imp.speed * math.cos(th), imp.speed * math.sin(th)
    e, mu, r = imp.restitution, imp.friction, imp.radius
    sliding = math.tan(th) >= 3.5 * mu * (1 + e)
    if sliding:
        vt_out = vt - mu * (1 + e) * vn
        omega = 5 * mu * (1 + e) * vn / (2 * r)
    else:
        vt_out = 5.0 / 7.0 * vt
        omega = vt_out / r
    return {"rebound_vt_m_s": vt_out, "rebound_omega_rad_s": omega, "sliding": float(sliding)}


def impact_scene(imp: Impact) -> Scene:
    """The Scene of one impact: gravity off, the sphere(s) placed just apart, run past rebound."""
    h = hertz(imp)
    dt = h["contact_time_s"] / STEPS_PER_CONTACT
    r = imp.radius
    gap = 0.002 * r
    th = math.radians(imp.angle_deg)
    vn, vt = imp.speed * math.cos(th), imp.speed * math.sin(th)
    flight = gap / vn
    duration = 2 * flight + 1.6 * h["contact_time_s"]
    mats = {"p": MATERIALS[imp.material]}
    contacts = [{"materials": ["p", "p"], "restitution": imp.restitution, "friction": imp.friction}]
    walls = []
    if imp.wall:
        mats["w"] = MATERIALS["rigid"]
        contacts.append({"materials": ["p", "w"], "restitution": imp.restitution, "friction": imp.friction})
        walls = [{"kind": "plane", "name": "floor", "material": "w", "axis": "z", "position": 0.0}]
        placed = [{"position": [0.0, 0.0, r + gap], "radius": r, "velocity": [vt, 0.0, -vn]}]
        lo, hi = [-4 * r, -4 * r, -0.5 * r], [4 * r + vt * duration, 4 * r, 4 * r]
    else:
        placed = [{"position": [-(r + gap / 2), 0.0, 0.0], "radius": r, "velocity": [vn / 2, 0.0, 0.0]},
                  {"position": [r + gap / 2, 0.0, 0.0], "radius": r, "velocity": [-vn / 2, 0.0, 0.0]}]
        lo, hi = [-4 * r, -2 * r, -2 * r], [4 * r, 2 * r, 2 * r]
    data = {
        "name": f"verify_{imp.case}",
        "description": f"Chung & Ooi test {imp.test}: {imp.case}",
        "domain": {"lo": lo, "hi": hi, "gravity": [0.0, 0.0, 0.0]},
        "materials": mats,
        "contacts": contacts,
        "particles": {"material": "p", "size": {"kind": "constant", "radius": r}},
        "walls": walls,
        "stages": [{"kind": "place", "particles": placed}, {"kind": "run", "duration": duration}],
        "measure": {"thermo_interval": dt * 50, "trace_every": 1},
        "numerics": {"timestep": dt, "skin": 0.5 * r},
    }
    return scene_from_dict(data, source=f"verify:{imp.case}")


def benchmarks() -> list[Impact]:
    out = []
    for mat in ("glass", "limestone"):  # test 1
        out.append(Impact(1, f"t1_{mat}", mat, 0.010, 10.0))
    for mat in ("aluminium", "magnesium"):  # test 2
        out.append(Impact(2, f"t2_{mat}", mat, 0.10, 0.2, wall=True))
    for e in (0.2, 0.4, 0.6, 0.8, 1.0):  # test 3
        for mat in ("alumina", "castiron"):
            out.append(Impact(3, f"t3_{mat}_e{int(round(10 * e)):02d}", mat, 0.0025, 3.9, wall=True, restitution=e))
    for ang in (5, 10, 20, 30, 45, 60, 80):  # test 4
        out.append(Impact(4, f"t4_alumina_{ang}deg", "alumina", 0.0025, 3.9, angle_deg=ang, wall=True,
                          restitution=0.98, friction=0.092))
    return out


def measure(imp: Impact, trace: pd.DataFrame, dt: float) -> dict[str, float]:
    """Measured quantities of one impact from its per-step trace."""
    r = imp.radius
    if imp.wall:
        p = trace[trace["id"] == 1].sort_values("step")
        overlap = r - p["z"].to_numpy()
        force = np.hypot(np.hypot(p["fx"], p["fy"]), p["fz"]).to_numpy()
        fn = p["fz"].to_numpy()
        vn_series = -p["vz"].to_numpy()
        vt_series = p["vx"].to_numpy()
        omega = p["omegay"].to_numpy()
    else:
        a = trace[trace["id"] == 1].sort_values("step")
        b = trace[trace["id"] == 2].sort_values("step")
        dist = np.sqrt((b["x"].to_numpy() - a["x"].to_numpy()) ** 2 + (b["y"].to_numpy() - a["y"].to_numpy()) ** 2
                       + (b["z"].to_numpy() - a["z"].to_numpy()) ** 2)
        overlap = 2 * r - dist
        force = np.hypot(np.hypot(a["fx"], a["fy"]), a["fz"]).to_numpy()
        fn = -a["fx"].to_numpy()
        vn_series = a["vx"].to_numpy() - b["vx"].to_numpy()
        vt_series = np.zeros_like(vn_series)
        omega = np.zeros_like(vn_series)
    touching = overlap > 0
    out = {"max_overlap_m": float(overlap.max()), "max_force_N": float(force.max()),
           "contact_time_s": float(touching.sum() * dt)}
    first, last = vn_series[0], vn_series[-1]
    out["restitution"] = float(-last / first)
    out["momentum_change"] = float("nan")
    if not imp.wall:
        # Total momentum of the pair (equal masses) before and after: must not change.
        a_v = trace[trace["id"] == 1].sort_values("step")["vx"].to_numpy()
        b_v = trace[trace["id"] == 2].sort_values("step")["vx"].to_numpy()
        out["momentum_change"] = float(abs((a_v[-1] + b_v[-1]) - (a_v[0] + b_v[0])) / abs(a_v[0] - b_v[0]))
    out["rebound_vt_m_s"] = float(vt_series[-1])
    out["rebound_omega_rad_s"] = float(omega[-1])  # friction at the bottom spins a +x sphere about +y
    out["min_normal_force_N"] = float(fn[touching].min()) if touching.any() else 0.0
    return out


# Tolerances, each with its reason.
TOL = {
    # 200 steps per contact: the sampled peak of a smooth maximum is within
    # (pi/200)^2/2 ~ 1.2e-4 of the true one; velocity Verlet's O(dt^2) error
    # adds the same order.  5e-3 leaves room for both and the 2.868 constant.
    "max_overlap_m": 5e-3,
    "max_force_N": 5e-3,
    # Duration counted in whole steps: +-1 step of 200 is 5e-3; 1e-2 covers it
    # and the rounding of Hertz' 2.868 prefactor.
    "contact_time_s": 1e-2,
    # Elastic impacts (e = 1) must give back the energy to integrator accuracy.
    "restitution_elastic": 2e-3,
    # Momentum is exchanged by equal and opposite forces: rounding only.
    "momentum_change": 1e-12,
    # Gross sliding: the tangential spring is at its Coulomb cap for nearly all
    # the contact; the few steps before it reaches the cap cost up to ~2 %.
    "rebound_sliding": 3e-2,
}


def compare_one(imp: Impact, engine: str, m: dict[str, float]) -> list[dict]:
    rows = []

    def add(q, measured, expected, tol, note=""):
        rel = abs(measured - expected) / abs(expected) if expected else abs(measured)
        rows.append(dict(test=imp.test, case=imp.case, engine=engine, quantity=q, measured=measured,
                         expected=expected, rel_err=rel, tolerance=tol,
                         passed=(bool(rel <= tol) if tol is not None else None), note=note))

    h = hertz(imp)
    if imp.test in (1, 2) or (imp.test == 3 and imp.restitution == 1.0):
        for q in ("max_overlap_m", "max_force_N", "contact_time_s"):
            add(q, m[q], h[q], TOL[q], "Hertz theory")
        add("restitution", m["restitution"], 1.0, TOL["restitution_elastic"], "elastic: energy returned")
    if imp.test == 1:
        add("momentum_change", m["momentum_change"], 0.0, TOL["momentum_change"],
            "relative change of total momentum")
    if imp.test == 3 and imp.restitution < 1.0:
        add("restitution", m["restitution"], imp.restitution, None,
            "input e; LIGGGHTS' Hertz damping (gamma from the linear-spring formula) does not "
            "reproduce it exactly: the deviation is measured, not a failure")
    if imp.test == 4:
        a = rigid_body_oblique(imp)
        sliding = bool(a["sliding"])
        tol = TOL["rebound_sliding"] if sliding else None
        note = "rigid-body gross sliding" if sliding else "sticking regime: tangential compliance (MBF) differs from the rigid-body value"
        add("rebound_vt_m_s", m["rebound_vt_m_s"], a["rebound_vt_m_s"], tol, note)
        add("rebound_omega_rad_s", m["rebound_omega_rad_s"], a["rebound_omega_rad_s"], tol, note)
    return rows


AGREE_QUANTITIES = ("max_overlap_m", "max_force_N", "contact_time_s", "restitution_out",
                    "rebound_vt_m_s", "rebound_omega_rad_s")


def engine_agreement(measured: pd.DataFrame) -> list[dict]:
    """Reference against LIGGGHTS for every case and quantity, sticking regime included.

    Tolerance 1e-9: both engines evaluate the same formulas in the same order
    and both traces print 17 significant digits, so they agree to rounding
    (measured: exactly) while theory is only met to the time-step error.
    """
    rows = []
    if measured.empty or set(measured["engine"]) < {"liggghts", "reference"}:
        return rows
    a = measured[measured.engine == "liggghts"].set_index("case")
    b = measured[measured.engine == "reference"].set_index("case")
    for case in a.index.intersection(b.index):
        for q in AGREE_QUANTITIES:
            va, vb = float(a.loc[case, q]), float(b.loc[case, q])
            if va == 0.0 and vb == 0.0:
                continue
            rel = abs(vb - va) / abs(va) if va else abs(vb)
            rows.append(dict(test=int(a.loc[case, "test"]), case=case, engine="reference vs liggghts",
                             quantity=q, measured=vb, expected=va, rel_err=rel, tolerance=1e-9,
                             passed=bool(rel <= 1e-9), note="same physics, step for step"))
    return rows


def run_verify(out: Path, engines=("liggghts", "reference"), tests=(1, 2, 3, 4),
               progress: bool | None = None) -> pd.DataFrame:
    """Run the benchmarks on the engines; write verify.csv and plots into ``out``."""
    out = Path(out)
    rows, measured = [], []
    for imp in benchmarks():
        if imp.test not in tests:
            continue
        scene = impact_scene(imp)
        for engine in engines:
            res = run_scene(scene, engine, out=out / "runs", progress=progress)
            if not res.ok:
                rows.append(dict(test=imp.test, case=imp.case, engine=engine, quantity="run",
                                 measured=float("nan"), expected=float("nan"), rel_err=float("nan"),
                                 tolerance=None, passed=False, note=res.meta.get("error")))
                continue
            trace = read_dump(Path(res.meta["run_dir"]) / "trace.dump")
            m = measure(imp, trace, scene.timestep)
            measured.append(dict(imp.__dict__, engine=engine, restitution_in=imp.restitution,
                                 restitution_out=m["restitution"],
                                 **{k: v for k, v in m.items() if k != "restitution"}))
            rows += compare_one(imp, engine, m)
    rows += engine_agreement(pd.DataFrame(measured))
    table = pd.DataFrame(rows)
    write_csv_atomic(table, out / "verify.csv")
    write_csv_atomic(pd.DataFrame(measured), out / "verify_measured.csv")
    from .plots import verify_plots

    pngs = verify_plots(pd.DataFrame(measured), out)
    write_verify_report(table, pngs, out)
    return table


def write_verify_report(table: pd.DataFrame, pngs: list[Path], out: Path) -> Path:
    """report.md and a self-contained report.html: checks, every deviation explained, plots."""
    from .htmlpage import markdown_to_html, page

    def fmt(v):
        return "–" if v is None or (isinstance(v, float) and v != v) else (f"{v:.6g}" if isinstance(v, float) else str(v))

    checked = table[table["passed"].notna()]
    lines = ["# Impact benchmarks (Chung & Ooi 2011, tests 1-4)", "",
             "| engine | analytic checks passed |", "|---|---|"]
    for eng, g in checked.groupby("engine"):
        lines.append(f"| {eng} | {int((g['passed'] == True).sum())} of {len(g)} |")  # noqa: E712
    failed = checked[checked["passed"] != True]  # noqa: E712
    lines += ["", "## Beyond tolerance", ""]
    if failed.empty:
        lines.append("None: every check with a tolerance passed.")
    else:
        for _, r in failed.iterrows():
            lines.append(f"- {r.case} {r.engine} {r.quantity}: measured {fmt(r.measured)}, expected "
                         f"{fmt(r.expected)} (rel {fmt(r.rel_err)} > {fmt(r.tolerance)}): {r.note}")
    info = table[table["passed"].isna()]
    lines += ["", "## Measured deviations without a pass/fail (explained)", "",
              "| test | case | engine | quantity | measured | expected | rel. error | why |",
              "|---|---|---|---|---|---|---|---|"]
    for _, r in info.iterrows():
        lines.append(f"| {r.test} | {r.case} | {r.engine} | {r.quantity} | {fmt(r.measured)} | "
                     f"{fmt(r.expected)} | {fmt(r.rel_err)} | {r.note} |")
    for p in pngs:
        lines += ["", f"![{Path(p).stem}]({Path(p).name})"]
    md = "\n".join(lines) + "\n"
    (out / "report.md").write_text(md)
    path = out / "report.html"
    path.write_text(page("lgh verify", markdown_to_html(md, out)))
    return path
