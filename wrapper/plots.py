"""Plots of Result tables (matplotlib, no display needed)."""
from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

ENGINE_STYLE = {"liggghts": dict(color="tab:blue"), "reference": dict(color="tab:orange")}


def discharge_plot(runs: list[tuple[str, object, object]], path: Path, title: str) -> Path:
    """Discharged mass against time, one line per (label, Result, SteadyRate|None)."""
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120)
    for label, res, rate in runs:
        engine = res.meta.get("engine", "")
        style = ENGINE_STYLE.get(engine, {})
        d = res.discharge
        ax.plot(d["time"], d["mass_out"] * 1e3, label=label, lw=1.6, **style)
        if rate is not None:
            t0, t1 = rate.t_start, rate.t_end
            sel = d[(d["time"] >= t0) & (d["time"] <= t1)]
            m0 = sel["mass_out"].iloc[0] if len(sel) else 0.0
            ax.plot([t0, t1], [m0 * 1e3, (m0 + rate.rate * (t1 - t0)) * 1e3], ls="--", lw=1.0,
                    color=style.get("color", "k"),
                    label=f"{label}: steady {rate.rate * 1e3:.1f} ± {rate.stderr * 1e3:.1f} g/s")
    ax.set_xlabel("simulated time t (s)")
    ax.set_ylabel("discharged mass (g)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path


def verify_plots(measured, out: Path) -> list[Path]:
    """Plots of the impact benchmarks: Hertz errors (tests 1-2), restitution (3), oblique (4)."""
    from .verify import Impact, hertz, rigid_body_oblique

    out = Path(out)
    paths = []
    if measured is None or len(measured) == 0:
        return paths
    fields = set(Impact.__dataclass_fields__)
    imp_of = lambda row: Impact(**{k: row[k] for k in fields})
    # Tests 1-2: relative error of each Hertz quantity, per case and engine.
    t12 = measured[measured["test"].isin([1, 2])]
    if len(t12):
        fig, ax = plt.subplots(figsize=(7, 4), dpi=120)
        labels, xs = [], 0
        for (case, engine), row in t12.set_index(["case", "engine"]).iterrows():
            h = hertz(imp_of({**row.to_dict(), "case": case}))
            errs = [abs(row[q] / h[q] - 1) for q in ("max_force_N", "max_overlap_m", "contact_time_s")]
            ax.bar([xs + k * 0.25 for k in range(3)], errs, width=0.25,
                   color=["tab:red", "tab:green", "tab:purple"],
                   label=["max force", "max overlap", "contact time"] if xs == 0 else None)
            labels.append(f"{case}\n{engine}")
            xs += 1
        ax.set_xticks([i + 0.25 for i in range(xs)], labels, fontsize=7)
        ax.set_ylabel("|measured / Hertz - 1|")
        ax.set_yscale("log")
        ax.set_title("Chung & Ooi tests 1-2: elastic normal impact against Hertz theory")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3, axis="y")
        fig.tight_layout()
        paths.append(out / "verify_t1_t2.png")
        fig.savefig(paths[-1])
        plt.close(fig)
    t3 = measured[measured["test"] == 3]
    if len(t3):
        fig, ax = plt.subplots(figsize=(5.5, 4.5), dpi=120)
        for (engine, mat), g in t3.groupby(["engine", "material"]):
            marker = "o" if engine == "liggghts" else "x"
            ax.plot(g["restitution_in"], g["restitution_out"], marker=marker, ls="-",
                    label=f"{engine}, {mat}", **ENGINE_STYLE.get(engine, {}))
        ax.plot([0, 1], [0, 1], "k--", lw=1, label="measured = input")
        ax.set_xlabel("input coefficient of restitution e")
        ax.set_ylabel("measured coefficient of restitution")
        ax.set_title("Chung & Ooi test 3: restitution")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        paths.append(out / "verify_t3.png")
        fig.savefig(paths[-1])
        plt.close(fig)
    t4 = measured[measured["test"] == 4]
    if len(t4):
        fig, axs = plt.subplots(1, 2, figsize=(10, 4), dpi=120)
        angs = np.linspace(1, 85, 200)
        ref = t4.iloc[0].to_dict()
        ana = [rigid_body_oblique(imp_of({**ref, "angle_deg": float(a)})) for a in angs]
        axs[0].plot(angs, [a["rebound_vt_m_s"] for a in ana], "k--", lw=1, label="rigid-body theory")
        axs[1].plot(angs, [a["rebound_omega_rad_s"] for a in ana], "k--", lw=1, label="rigid-body theory")
        for engine, g in t4.groupby("engine"):
            marker = "o" if engine == "liggghts" else "x"
            st = ENGINE_STYLE.get(engine, {})
            axs[0].plot(g["angle_deg"], g["rebound_vt_m_s"], marker=marker, ls="none", label=engine, **st)
            axs[1].plot(g["angle_deg"], g["rebound_omega_rad_s"], marker=marker, ls="none", label=engine, **st)
        axs[0].set_ylabel("tangential rebound velocity (m/s)")
        axs[1].set_ylabel("rebound angular velocity (rad/s)")
        for ax in axs:
            ax.set_xlabel("incident angle from the normal (deg)")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
        fig.suptitle("Chung & Ooi test 4: oblique impact on a rigid plane (alumina, mu = 0.092, e = 0.98)")
        fig.tight_layout()
        paths.append(out / "verify_t4.png")
        fig.savefig(paths[-1])
        plt.close(fig)
    return paths


def _engine_style(res) -> dict:
    return ENGINE_STYLE.get(res.meta.get("engine", ""), {})


def _stage_starts(thermo) -> list[tuple[str, float]]:
    """(stage, start time s) in order: a stage starts at the last record before its first."""
    out, prev_t, prev_stage = [], None, None
    for stage, t in zip(thermo["stage"].astype(str), thermo["time"].astype(float)):
        if stage != prev_stage:
            out.append((stage, prev_t if prev_t is not None else t))
            prev_stage = stage
        prev_t = t
    return out


def thermo_plot(runs: list[tuple[str, object]], path: Path, title: str) -> Path:
    """Kinetic energy (J, log scale: translational solid, rotational dashed) and particles in
    the domain against simulated time, one colour per (label, Result); the start of each stage
    is a dotted line in the run's colour, named at the top."""
    fig, (ax, ax_n) = plt.subplots(2, 1, figsize=(7, 5.6), dpi=120, sharex=True,
                                   gridspec_kw={"height_ratios": [2.2, 1]})
    tmax = 0.0
    labels = []  # (stage, start) of the first run's stages after the first
    for k, (label, res) in enumerate(runs):
        th = res.thermo
        if not len(th):
            continue
        style = _engine_style(res)
        color = style.get("color", f"C{k}")
        t = th["time"].astype(float)
        tmax = max(tmax, float(t.max()))
        # Log axes cannot show zeros (before the fill, or a frozen bed); mask them.
        ke = th["ke"].astype(float).where(th["ke"] > 0)
        ax.plot(t, ke, color=color, lw=1.4, label=f"{label}: translational")
        if "rke" in th:
            rke = th["rke"].astype(float).where(th["rke"] > 0)
            ax.plot(t, rke, color=color, lw=1.0, ls="--", label=f"{label}: rotational")
        ax_n.plot(t, th["atoms"], color=color, lw=1.4, label=label)
        for i, (stage, t0) in enumerate(_stage_starts(th)):
            if i == 0:
                continue  # the first stage starts at t = 0
            for a in (ax, ax_n):
                a.axvline(t0, color=color, ls=":", lw=1.0)
            if k == 0:
                labels.append((stage, t0))
    # name the stages of the first run; where stages follow each other closely (a drum's
    # short rotate and save stages) only the first of a run of them, so names never overlap
    last = None
    for stage, t0 in labels:
        if last is None or t0 - last >= 0.06 * (tmax or 1.0):
            ax.annotate(stage, (t0, 1.0), xycoords=("data", "axes fraction"), xytext=(3, -3),
                        textcoords="offset points", va="top", fontsize=8, color="0.25")
            last = t0
    ax.set_yscale("log")
    lo, hi = ax.get_ylim()
    # Seven decades below the peak show settling and flow; the first step after an
    # insertion (KE ~ 0) would otherwise stretch the axis over many empty decades.
    ax.set_ylim(max(lo, hi * 1e-7), hi)
    ax.set_ylabel("kinetic energy (J)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower left")
    ax_n.set_xlabel("simulated time t (s)")
    ax_n.set_ylabel("particles in domain")
    ax_n.grid(alpha=0.3)
    ax_n.set_xlim(0, tmax or 1.0)
    fig.tight_layout()
    return _save(fig, path)


#: one colour per phase in every plot of phases (timings here, the profile of speedup.png)
PHASE_COLORS = {"pair": "tab:red", "walls": "tab:purple", "neigh": "tab:green", "integrate": "tab:cyan",
                "comm": "tab:olive", "output": "tab:brown", "modify": "tab:pink", "other": "tab:gray"}


def timings_plot(runs: list[tuple[str, object]], path: Path, title: str) -> Path:
    """Loop time (s) per phase, one horizontal stacked bar per (label, Result), each
    segment labelled with its share of that run's loop time."""
    fig, ax = plt.subplots(figsize=(7, 1.9 + 0.6 * len(runs)), dpi=120)
    phases = []
    for _, res in runs:
        phases += [p for p in res.timings["phase"].astype(str) if p not in phases]
    order = [p for p in PHASE_COLORS if p in phases] + [p for p in phases if p not in PHASE_COLORS]
    labels = []
    # the longest bar sets the axis: a segment's room for a label is its share of that
    widest = max((float(res.timings["seconds"].sum()) for _, res in runs), default=0.0)
    for y, (label, res) in enumerate(runs):
        labels.append(label)
        t = res.timings.set_index(res.timings["phase"].astype(str))
        left = 0.0
        for p in order:
            if p not in t.index:
                continue
            sec = float(t.loc[p, "seconds"])
            ax.barh(y, sec, left=left, color=PHASE_COLORS.get(p, None), edgecolor="white",
                    label=p if y == 0 or p not in phases[: order.index(p)] else None)
            frac = float(t.loc[p, "fraction"])
            if sec >= 0.045 * widest:  # narrower segments have no room for a label
                ax.text(left + sec / 2, y, f"{100 * frac:.0f} %", ha="center", va="center", fontsize=7,
                        color="white")
            left += sec
    handles, names = ax.get_legend_handles_labels()
    uniq = dict(zip(names, handles))
    ax.legend(uniq.values(), uniq.keys(), fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5),
              frameon=False, title="phase", title_fontsize=7)
    ax.set_yticks(range(len(labels)), labels, fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel("loop time (s)")
    ax.set_title(title)
    ax.grid(alpha=0.3, axis="x")
    fig.tight_layout()
    return _save(fig, path)


def comparison_plot(table, path: Path, title: str) -> Path | None:
    """Relative error |b - a| / |a| of each compared metric (log scale) against its tolerance
    (black tick; none for informative metrics); green passed, red failed, grey informative.
    Returns None when no metric has a finite relative error."""
    import math

    rows = [r for _, r in table.iterrows()
            if r["rel_err"] is not None and not math.isnan(float(r["rel_err"]))]
    if not rows:
        return None
    fig, ax = plt.subplots(figsize=(7, 1.4 + 0.42 * len(rows)), dpi=120)
    floor = 1e-6  # a log axis cannot show 0; exact agreement is drawn at this floor and said so
    for y, r in enumerate(rows):
        rel = max(float(r["rel_err"]), floor)
        passed = r["passed"]
        color = "0.6" if passed is None or (isinstance(passed, float) and math.isnan(passed)) else (
            "tab:green" if bool(passed) else "tab:red")
        ax.barh(y, rel, color=color, left=floor * 0.5)
        tol = r["tolerance"]
        if tol is not None and not (isinstance(tol, float) and math.isnan(tol)):
            ax.plot([max(float(tol), floor)] * 2, [y - 0.4, y + 0.4], color="k", lw=2)
        ax.text(rel * 1.15, y, f"{float(r['rel_err']):.3g}", va="center", fontsize=7)
    ax.set_xscale("log")
    ax.set_xlim(floor * 0.5, max(1.0, max(float(r["rel_err"]) for r in rows) * 10))
    ax.set_yticks(range(len(rows)), [str(r["metric"]) for r in rows], fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel("relative difference |reference - liggghts| / |liggghts| (log; 0 drawn at 1e-6)")
    ax.set_title(title)
    ax.grid(alpha=0.3, axis="x")
    from matplotlib.patches import Patch
    from matplotlib.lines import Line2D

    ax.legend([Patch(color="tab:green"), Patch(color="tab:red"), Patch(color="0.6"),
               Line2D([], [], color="k", lw=2)], ["passed", "failed", "informative", "tolerance"],
              fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5), frameon=False)
    fig.tight_layout()
    return _save(fig, path)


def _save(fig, path: Path, dpi=None) -> Path:
    """Write ``fig`` to ``path`` (its folder made; ``dpi`` None: the figure's own) and close it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, **({"dpi": dpi} if dpi else {}))
    plt.close(fig)
    return path


def beverloo_plot(table, d: float, c: float, k: float, g: float, path: Path, title: str) -> Path:
    """Measured discharge rate against orifice diameter, with Beverloo's curve."""
    from .analysis import beverloo_rate

    fig, ax = plt.subplots(figsize=(6.5, 4.5), dpi=120)
    ok = table.dropna(subset=["rate_kg_s"]) if "rate_kg_s" in table else table.iloc[0:0]
    if len(ok):
        dd = np.linspace(max(k * d * 1.01, ok.orifice_m.min() * 0.8), ok.orifice_m.max() * 1.1, 100)
        rho_b = ok.bulk_density.mean()
        ax.plot(dd * 1e3, [beverloo_rate(x, d, rho_b, c, k, g) * 1e3 for x in dd], "k--", lw=1,
                label=f"Beverloo C = {c}, k = {k}, rho_b = {rho_b:.0f} kg/m3")
        for e, grp in ok.groupby("engine"):
            st = ENGINE_STYLE.get(e, {})
            ax.errorbar(grp.orifice_m * 1e3, grp.rate_kg_s * 1e3, yerr=2 * grp.rate_stderr * 1e3, fmt="o",
                        capsize=3, label=f"{e} (2 sigma of the steady window)", **st)
            cf = grp.fitted_c.iloc[0]
            ax.plot(dd * 1e3, [beverloo_rate(x, d, rho_b, cf, k, g) * 1e3 for x in dd], ls=":",
                    color=st.get("color", "k"), label=f"{e}: fitted C = {cf:.3f}")
    ax.set_xlabel("orifice diameter D0 (mm)")
    ax.set_ylabel("discharge rate (g/s)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return Path(path)


DIE_ENGINE_STYLE = {"liggghts": dict(color="C0", marker="o"), "reference": dict(color="C1", marker="s")}


def fill_ratio_plot(table, threshold: float, crit: dict, path: Path, title: str) -> Path:
    """Fill ratio against shoe speed per engine, the 'filled' threshold and critical speeds."""
    fig, ax = plt.subplots(figsize=(6, 4), layout="constrained")
    ok = table[table.status == "ok"] if "fill_ratio" in table else table.iloc[0:0]
    for e, grp in ok.groupby("engine"):
        g = grp.sort_values("speed_m_s")
        st = DIE_ENGINE_STYLE.get(e, {})
        ax.plot(g.speed_m_s, g.fill_ratio, label=e, **st)
        v = crit.get(e, float("nan"))
        if v == v and v > 0:
            ax.axvline(v, color=st.get("color", "k"), ls=":", lw=1)
            below = e == "reference"
            ax.annotate(f"{e}: v_c = {v:.3g} m/s", (v, threshold), textcoords="offset points",
                        xytext=(30, 50 if below else 25), ha="left", fontsize=8,
                        color=st.get("color", "k"), arrowprops=dict(arrowstyle="-", lw=0.6,
                                                                    color=st.get("color", "k")))
    ax.axhline(threshold, color="k", ls="--", lw=1, label=f"filled: fill ratio >= {threshold:g}")
    ax.set_xlim(left=0)
    ax.set_xlabel("shoe speed (m/s)")
    ax.set_ylabel("fill ratio\n(die mass / die volume x poured bulk density)", fontsize=9)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower left")
    return _save(fig, path)


def density_map_plot(maps: dict, path: Path, title: str) -> Path:
    """Cell bulk density / poured bulk density in the die (x by z), one panel per
    (engine, speed): rows engines, columns speeds, one colour scale."""
    engines = [e for e in ("liggghts", "reference") if any(k[0] == e for k in maps)]
    speeds = sorted({k[1] for k in maps})
    fig, axes = plt.subplots(len(engines), len(speeds), squeeze=False, layout="constrained",
                             figsize=(2.3 * len(speeds) + 1.0, 1.45 * len(engines) + 0.5),
                             sharex=True, sharey=True)
    vmin, vmax = 0.0, max(1.1, max(float((m.cell_density / m.bulk_density).max()) for m in maps.values()))
    im = None
    for i, e in enumerate(engines):
        for j, v in enumerate(speeds):
            ax = axes[i][j]
            m = maps.get((e, v))
            if m is None:
                ax.set_visible(False)
                continue
            rel = (m.cell_density / m.bulk_density).T
            im = ax.pcolormesh(m.cell_edges_x * 1e3, m.cell_edges_z * 1e3, rel, vmin=vmin, vmax=vmax,
                               cmap="viridis")
            for (a, b), val in np.ndenumerate(rel):
                xc = 0.5 * (m.cell_edges_x[b] + m.cell_edges_x[b + 1]) * 1e3
                zc = 0.5 * (m.cell_edges_z[a] + m.cell_edges_z[a + 1]) * 1e3
                ax.text(xc, zc, f"{val:.2f}", ha="center", va="center", fontsize=6,
                        color="w" if val < 0.6 * vmax else "k")
            ax.set_aspect("equal")
            ax.set_title(f"{e}, {v:g} m/s\nfill {m.fill_ratio:.2f}, spread {m.density_cv:.1%}", fontsize=7)
            ax.tick_params(labelsize=6)
            if i == len(engines) - 1:
                ax.set_xlabel("x (mm)", fontsize=7)
            if j == 0:
                ax.set_ylabel("z (mm)", fontsize=7)
    if im is not None:
        cb = fig.colorbar(im, ax=axes, shrink=0.8)
        cb.set_label("cell density / poured bulk density", fontsize=7)
        cb.ax.tick_params(labelsize=6)
    fig.suptitle(title, fontsize=9)
    return _save(fig, path)
