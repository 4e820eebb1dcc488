"""Plots of Result tables (matplotlib, no display needed)."""
from __future__ import annotations

from pathlib import Path

import matplotlib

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
