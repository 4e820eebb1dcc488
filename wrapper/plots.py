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
