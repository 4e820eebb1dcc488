"""Pareto plot of an accuracy sweep: error against wall time, both engines."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .plots import ENGINE_STYLE, _save  # noqa: E402

KNOB_MARKERS = {"dt_fraction": "o", "skin": "s", "youngs_scale": "D", "strategy": "^", "seed": "P"}
ERROR_FLOOR = 1e-5  # errors of exactly 0 are drawn at this floor (a third of the smallest error, when larger)


def pareto_plot(points, front_of, path: Path, title: str, max_error: float | None = None) -> Path:
    """Headline error against wall time, one colour per engine, one marker per knob.

    Each engine's Pareto front is a step line; rings mark runs where LIGGGHTS warned
    about the time step, crosses runs with dangerous neighbour builds; failed and
    refused runs sit in a strip above the plot (failed at their wall time)."""
    fig, ax = plt.subplots(figsize=(10.5, 6.5), dpi=110)
    # a two-body impact's loop can round to 0 s: drawn at 0.1 ms on the log axis
    points = points.assign(loop_s=points.loop_s.astype(float).clip(lower=1e-4))
    ok = points[(points.status == "ok") & points.error.notna()]
    bad = points[points.status != "ok"]
    x_all = points.loop_s.dropna()
    xmin = float(x_all.min()) if len(x_all) else 0.1
    xmax = float(x_all.max()) if len(x_all) else 1.0
    positive = ok.error[ok.error > 0]
    global_floor = max(ERROR_FLOOR, float(positive.min()) / 3) if len(positive) else ERROR_FLOOR
    errs = ok.error.clip(lower=global_floor)
    ymax = float(errs.max()) if len(errs) else 1.0
    top = max(ymax, max_error or 0) * 4
    for engine, g in ok.groupby("engine"):
        color = ENGINE_STYLE.get(engine, {}).get("color", "k")
        ref = g[g.is_reference] if "is_reference" in g else g.iloc[0:0]
        ax.scatter(ref.loop_s, ref.error.clip(lower=global_floor), marker="*", s=160, color=color, zorder=4,
                   label=f"{engine}: reference run (finest dt, error 0)" if len(ref) else None)
        for knob, gk in g.groupby("knob"):
            if knob == "seed":
                ax.scatter(gk.loop_s, gk.error.clip(lower=global_floor), marker="P", facecolors="none",
                           edgecolors=color, s=50, zorder=3)
                continue
            ax.scatter(gk.loop_s, gk.error.clip(lower=global_floor), marker=KNOB_MARKERS.get(knob, "o"),
                       color=color, s=36, alpha=0.85, zorder=3)
            for _, r in gk.iterrows():
                if knob != "seed":
                    ax.annotate(f"{r.knob_value:g}" if isinstance(r.knob_value, float) else str(r.knob_value),
                                (r.loop_s, max(r.error, global_floor)), textcoords="offset points",
                                xytext=(4, 3), fontsize=6.5, color=color)
        warned = g[g.warned]
        ax.scatter(warned.loop_s, warned.error.clip(lower=global_floor), s=160, facecolors="none",
                   edgecolors="red", linewidths=1.2, zorder=4)
        danger = g[g.dangerous_builds.fillna(0) > 0]
        ax.scatter(danger.loop_s, danger.error.clip(lower=global_floor), s=110, marker="x", color="k",
                   linewidths=1.2, zorder=5)
        front = front_of(g)
        if len(front):
            fx = np.r_[front.loop_s.to_numpy(), xmax * 1.5]
            fy = np.r_[front.error.clip(lower=global_floor).to_numpy(), front.error.clip(lower=global_floor).iloc[-1]]
            ax.step(fx, fy, where="post", color=color, lw=1.5, alpha=0.8, label=f"{engine}: Pareto front")
        noise = g.noise.dropna()
        if len(noise):
            ax.axhline(float(noise.max()), color=color, ls=":", lw=1.2,
                       label=f"{engine}: seed-to-seed spread {float(noise.max()):.1%}")
    refused = []
    for i, (_, r) in enumerate(bad.iterrows()):
        color = ENGINE_STYLE.get(r.engine, {}).get("color", "k")
        if r.status == "failed" and r.loop_s == r.loop_s and r.loop_s is not None:
            ax.scatter([r.loop_s], [top], marker="v", color=color, s=70, zorder=5)
            ax.annotate(f"{r.knob} {r.knob_value}", (r.loop_s, top), textcoords="offset points",
                        xytext=(3, 4), fontsize=6, color=color)
        else:
            refused.append(f"{r.engine} {r.knob} = {r.knob_value}: {r.status}")
    if refused:
        ax.text(1.02, 0.0, "not run:\n" + "\n".join(refused), transform=ax.transAxes, fontsize=6.5,
                va="bottom", ha="left")
    if max_error:
        ax.axhline(max_error, color="grey", ls="--", lw=1, label=f"stated error {max_error:.1%}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_ylim(global_floor * 0.5, top * 3)
    ax.set_xlim(xmin * 0.6, xmax * 2.2)
    ax.set_xlabel("loop time per run (s, wall clock of the time-stepping loop; start-up and compile apart)")
    ax.set_ylabel("largest relative error")
    ax.set_title(title, fontsize=10)
    from matplotlib.lines import Line2D

    extra = [Line2D([], [], marker=m, ls="", color="grey",
                    label=k if k != "seed" else "other seeds, base setting (noise)")
             for k, m in KNOB_MARKERS.items() if k in set(points.knob)]
    extra += [Line2D([], [], marker="o", ls="", markerfacecolor="none", markeredgecolor="red", markersize=10,
                     label="LIGGGHTS warned (time step or skin)"),
              Line2D([], [], marker="x", ls="", color="k", label="dangerous neighbour builds"),
              Line2D([], [], marker="v", ls="", color="grey", label="failed (blew up / engine error)")]
    h, lab = ax.get_legend_handles_labels()
    ax.legend(h + extra, lab + [e.get_label() for e in extra], fontsize=7, loc="upper left",
              bbox_to_anchor=(1.01, 1.0), frameon=False)
    if (ok.error == 0).any():
        ax.text(0.01, 0.01, f"errors of 0 (the reference run itself) drawn at {global_floor:.2g}",
                transform=ax.transAxes, fontsize=6, color="grey")
    fig.tight_layout()
    return _save(fig, path)
