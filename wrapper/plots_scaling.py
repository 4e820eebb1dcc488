"""Speedup, efficiency and per-phase profile plots of a scaling table."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .bench import ROUNDS_BY, median_efficiency  # noqa: E402
from .machine_check import is_round  # noqa: E402
from .plots import PHASE_COLORS  # noqa: E402
from .scaling import (LOSSES, MACHINE_FULL, REPORT_PARALLEL_FRACTION, REPORT_SPEEDUP,  # noqa: E402
                      SLOW_ROUND, amdahl, slow_rounds)

COLORS = {("liggghts", "mpi"): "tab:blue", ("reference", "owner"): "tab:orange",
          ("reference", "pair"): "tab:green"}


def speedup_plot(table, prof, path: Path, title: str, check=None) -> Path:
    """Speedup (with ideal, Amdahl and the report's curve), efficiency (with the machine
    check's ceiling when given), the phase profile, and the reference solver's loss budget."""
    fig, axs = plt.subplots(1, 4, figsize=(20, 4.6), dpi=110,
                            gridspec_kw={"width_ratios": [1.25, 1, 1, 0.8]})
    ok = table[table.status == "ok"]
    nmax = max(8, int(ok.workers.max()) if len(ok) else 1)
    n = np.arange(1, nmax + 1)
    ax = axs[0]
    ax.plot(n, n, "k:", lw=1, label="ideal")
    ax.plot(n, amdahl(REPORT_PARALLEL_FRACTION, n), color="grey", ls="--", lw=1,
            label=f"report's Amdahl bound ({REPORT_PARALLEL_FRACTION:.0%} parallel: 3.3x at 8)")
    for w, s in REPORT_SPEEDUP.items():
        ax.plot([w], [s], "s", color="grey", ms=8, label=f"report's measurement ({s}x at {w} threads)")
    for (engine, strat), g in ok.groupby(["engine", "strategy"]):
        c = COLORS.get((engine, strat), None)
        med = g.groupby("workers")[["speedup", "amdahl_speedup"]].median()
        lab = f"{engine} ({'MPI ranks' if strat == 'mpi' else strat + ' threads'})"
        ax.plot(med.index, med["speedup"], "o-", color=c, label=lab)
        # spread of repeats: speedup of each repeat against the median 1-worker time
        t1 = g[g.workers == 1]["loop_s"].median()
        ax.plot(g["workers"], t1 / g["loop_s"], ".", color=c, alpha=0.5)
        if med["amdahl_speedup"].notna().any():
            pf = g["parallel_fraction"].dropna().iloc[0]
            ax.plot(n, amdahl(pf, n), color=c, ls="--", lw=0.8,
                    label=f"{lab}: Amdahl from its profile ({pf:.1%} parallel)")
    ax.set_xlabel("workers (threads or MPI ranks)")
    ax.set_ylabel("speedup (median loop time, 1 worker / n)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    mark_cores(ax, ok, table)
    ax.legend(fontsize=6.5, loc="upper left")
    ax = axs[1]
    top = 115.0
    for k, ((engine, strat), g) in enumerate(ok.groupby(["engine", "strategy"])):
        c = COLORS.get((engine, strat))
        med = g.groupby("workers")["efficiency"].median()
        ax.plot(med.index, med.values * 100, "o-", color=c, label=f"{engine} {strat}")
        if "round_efficiency" in g:
            # each run against its own round's 1-worker run (wrapper.scaling.round_ratio)
            # (shifted a little per engine and strategy, so that the points of one worker
            # count stay apart)
            many = g[g.workers > 1]
            ax.plot(many["workers"] * (1 + 0.02 * (k - 1)), many["round_efficiency"] * 100, ".",
                    color=c, alpha=0.6)
            top = max(top, float(np.nanmax(many["round_efficiency"], initial=0)) * 100 + 5)
    ax.axhline(100, color="k", ls=":", lw=1)
    ax.plot([8], [2.92 / 8 * 100], "s", color="grey", label="report (36.5 % at 8)")
    if check is not None and len(check):
        rounds = is_round(check)
        for (label, g), marker in zip(check[~rounds].groupby("label", sort=False), ("v", "^", "x")):
            ax.plot(g["workers"], g["efficiency"] * 100, marker, color="black", ms=6, ls="none",
                    label=f"machine check {label} the runs (ceiling)")
        if (rounds & (check.workers > 1)).any():
            g = check[rounds & (check.workers > 1)]  # one worker: 100 % by definition
            ax.plot(g["workers"] * 0.97, g["efficiency"] * 100, "_", color="black", ms=8,
                    ls="none", label="machine check before each later round")
    ax.set_xlabel("workers")
    ax.set_ylabel("parallel efficiency (%): median loop times;\n"
                  "dots: each run against its round's 1-worker run", fontsize=8)
    ax.set_ylim(0, min(top, 150))
    ax.grid(alpha=0.3)
    mark_cores(ax, ok, table)
    ax.legend(fontsize=7)
    ax = axs[2]
    if len(prof):
        p1 = prof[prof.workers == prof.groupby(["engine", "strategy"]).workers.transform("min")]
        med = p1.groupby(["engine", "strategy", "workers", "phase"])["seconds"].median().unstack("phase").fillna(0)
        frac = med.div(med.sum(axis=1), axis=0) * 100
        labels = [f"{e}\n{s}, {w} worker" for e, s, w in frac.index]
        bottom = np.zeros(len(frac))
        # the phases in the order and colours of the run reports' timings plot (the
        # default colour cycle drew the pair phase purple in a study without LIGGGHTS)
        order = [p for p in PHASE_COLORS if p in frac.columns] + \
                [p for p in frac.columns if p not in PHASE_COLORS]
        for phase in order:
            ax.bar(labels, frac[phase].values, bottom=bottom, label=phase,
                   color=PHASE_COLORS.get(phase))
            bottom += frac[phase].values
        ax.set_ylabel("share of the loop time (%)")
        ax.set_title("per-phase profile (single worker)")
        ax.legend(fontsize=7, loc="upper right")
        ax.tick_params(axis="x", labelsize=7)
    loss_panel(axs[3], ok)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path


def mark_cores(ax, ok, table) -> None:
    """Where a study ran more workers than the machine's cores (column ``cores``), a line
    on ``ax`` between the core count and the next worker count: the points beyond it
    share cores (their runs' warnings, in the report, say so too)."""
    cores = int(table["cores"].iloc[0]) if "cores" in table and len(table) else 0
    if cores and len(ok) and ok.workers.max() > cores:
        ax.axvline(cores + 0.5, color="red", ls="-.", lw=1,
                   label=f"{cores} cores: more workers share them")


# neither a phase colour (PHASE_COLORS, the panel beside) nor an engine's
LOSS_COLORS = {"loss_wait": "#f2c14e", "loss_work": "#5b5b5b", "loss_outside": "#c8c8c8"}


def loss_panel(ax, ok) -> None:
    """Stacked bars: each multi-thread reference point's efficiency and its losses
    (wrapper.scaling.add_loss_budget), adding up to 100 % (a loss below zero hatched,
    down from the top of the others)."""
    rows = ok[ok.loss_wait.notna()] if "loss_wait" in ok else ok.iloc[0:0]
    ax.set_title("reference solver: where the efficiency went", fontsize=9)
    if rows.empty:
        ax.text(0.5, 0.5, "no multi-thread reference point", ha="center", va="center",
                transform=ax.transAxes, fontsize=8)
        ax.set_axis_off()
        return
    med = rows.groupby(["strategy", "workers"])[["efficiency", *LOSSES]].median()
    labels = [f"{s} x{w}" for s, w in med.index]
    colors = [COLORS.get(("reference", s), "tab:orange") for s, _ in med.index]
    ax.bar(labels, med.efficiency * 100, color=colors, label="efficiency (its strategy's colour)")
    bottom = med.efficiency.values * 100
    names = {"loss_wait": "waiting at region ends", "loss_work": "slower work (same work, more time)",
             "loss_outside": "outside the regions (rebuilds, serial)"}
    for col in LOSSES:
        h = np.clip(med[col].values * 100, 0, None)
        ax.bar(labels, h, bottom=bottom, color=LOSS_COLORS[col], label=names[col])
        bottom = bottom + h
    # a loss below zero (that part faster than on one thread: a round's 1-thread run slowed,
    # or caches that hold a thread's half and not the whole) is drawn hatched, down from the
    # top of the others, so that each bar still ends at 100 %; unfilled, so that the parts it
    # cancels still show under it (hopper_seed, session 28: a white fill hid 6 points of
    # waiting)
    for col in LOSSES:
        h = np.clip(med[col].values * 100, None, 0)
        if (h < 0).any():
            ax.bar(labels, h, bottom=bottom, facecolor="none", edgecolor=LOSS_COLORS[col],
                   hatch="///", label="below zero (hatched; edge: which loss)")
            bottom = bottom + h
    ax.axhline(100, color="k", ls=":", lw=1)
    ax.set_ylabel("share of n threads' time (%)")
    ax.set_ylim(0, 140)
    ax.set_yticks(range(0, 101, 20))
    ax.legend(fontsize=6.5, loc="upper center", ncol=2)
    ax.tick_params(axis="x", labelsize=7)


def bench_plot(table, path: Path, title: str) -> Path:
    """Throughput of every (engine, strategy, workers) at each bed size (and contact model,
    when several were measured): medians as bars, each repeat as a dot, the ratio to
    LIGGGHTS on 1 rank (same bed, same model) written above each bar; below, each
    multi-worker point's parallel efficiency under its bar, round by round, beside the
    machine check of each round (bench_efficiency_panel)."""
    ok = table[table.status == "ok"].copy()
    if "model" not in ok:
        ok["model"] = "sliding"
    models = list(dict.fromkeys(ok.model))  # in the order they were measured
    groups = sorted({(int(r.particles), r.model) for r in ok.itertuples()},
                    key=lambda g: (g[0], models.index(g[1])))
    several = len({m for _, m in groups}) > 1
    configs = sorted({(r.engine, r.strategy, int(r.workers)) for r in ok.itertuples()},
                     key=lambda c: (c[0] != "liggghts", c[1], c[2]))
    many = any(w > 1 for _, _, w in configs)
    fig, axs = plt.subplots(2 if many else 1, 1, squeeze=False, dpi=110,
                            figsize=(min(15, max(8.5, 0.8 * len(groups) * len(configs) + 2)),
                                     9.0 if many else 4.8),
                            gridspec_kw={"height_ratios": [1.15, 1] if many else [1]})
    ax = axs[0, 0]
    width = 0.8 / max(1, len(configs))

    def xpos(i, j):
        return i + (j - (len(configs) - 1) / 2) * width

    for j, (engine, strat, w) in enumerate(configs):
        base = COLORS.get((engine, strat), "tab:grey")
        label = f"{engine} {'MPI' if strat == 'mpi' else strat} x{w}"
        for i, (n, model) in enumerate(groups):
            here = ok[(ok.particles == n) & (ok.model == model)]
            g = here[(here.engine == engine) & (here.strategy == strat) & (here.workers == w)]
            if g.empty:
                continue
            med = g.particle_steps_per_s.median() / 1e6
            ax.bar(xpos(i, j), med, width * 0.92, color=base, alpha=0.45 + 0.55 * (w == 1),
                   hatch="" if w == 1 else "//", edgecolor="k", lw=0.5, label=label if i == 0 else None)
            ax.plot([xpos(i, j)] * len(g), g.particle_steps_per_s / 1e6, "k.", ms=3)
            ref = here[(here.engine == "liggghts") & (here.workers == 1)]
            if len(ref):
                ratio = g.particle_steps_per_s.median() / ref.particle_steps_per_s.median()
                ax.text(xpos(i, j), med, f"{ratio:.2f}x", ha="center", va="bottom", fontsize=7)
    ticks = [f"{n:,} particles" + (f"\n{model}" if several else "") for n, model in groups]
    ax.set_xticks(range(len(groups)), ticks)
    ax.set_ylabel("million particle-steps per second")
    ax.set_title(f"{title}\nbars: median of repeats, dots: each repeat;\n"
                 "labels: ratio to LIGGGHTS on 1 rank (same bed, same run)", fontsize=9)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.grid(axis="y", alpha=0.3)
    if many:
        bench_efficiency_panel(axs[1, 0], ok, groups, configs, xpos, width)
        axs[1, 0].set_xticks(range(len(groups)), ticks)
        axs[1, 0].set_xlim(ax.get_xlim())
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def bench_efficiency_panel(ax, ok, groups, configs, xpos, width) -> None:
    """Each multi-worker point's efficiency, under its throughput bar (``xpos(i, j)``,
    ``width`` apart): the bar from the medians (bench.median_efficiency), a dot for each round
    (``round_efficiency``: against the 1-worker run of its own round), hollow where that
    round's machine check read below MACHINE_FULL at n workers or its machine ran more
    than SLOW_ROUND slower than in the bench's median round (scaling.slow_rounds, the rule
    of bench.md's note), and a black
    dash for each round's machine check (``machine_eff``) at the left of its bed."""
    top = 110.0
    doubt_label = (f"hollow: its machine check read < {100 * MACHINE_FULL:.0f} %, or the machine "
                   f"ran > {100 * SLOW_ROUND:.0f} % slower than in the median round")
    labelled = set()

    def once(name):
        if name in labelled:
            return None
        labelled.add(name)
        return name

    # the rounds the bench's note names slow (scaling.machine_speed_clause: against the
    # median over every bed's rounds)
    slow = set(slow_rounds(ok, [*ROUNDS_BY, "repeat"]).index)
    effs = median_efficiency(ok)
    for i, (n, model) in enumerate(groups):
        here = ok[(ok.particles == n) & (ok.model == model)]
        slow_repeats = {r for (pn, pm, r) in slow if pn == n and pm == model}
        for j, (engine, strat, w) in enumerate(configs):
            if w == 1:
                continue
            g = here[(here.engine == engine) & (here.strategy == strat) & (here.workers == w)]
            eff = 100 * effs.get((n, model, engine, strat, w), np.nan)  # keyed by bench.POINT
            if g.empty or np.isnan(eff):
                continue
            c = COLORS.get((engine, strat), "tab:grey")
            ax.bar(xpos(i, j), eff, width * 0.92, color=c, alpha=0.45,
                   hatch="//", edgecolor="k", lw=0.5)
            ax.text(xpos(i, j), 2, f"{eff:.0f} %", ha="center", va="bottom", fontsize=7)
            if "round_efficiency" not in g:
                continue
            # a round without a check (--no-round-checks, or a bench.csv from before the
            # column: NaN) is not in doubt for it
            low = g.reindex(columns=["machine_eff"]).machine_eff < MACHINE_FULL
            doubt = low | g.repeat.isin(slow_repeats)
            re = g.round_efficiency * 100
            ax.plot([xpos(i, j)] * int((~doubt).sum()), re[~doubt], "o", color="k", ms=3.5,
                    ls="none", label=once("a round: against that round's 1-worker run"))
            if doubt.any():
                ax.plot([xpos(i, j)] * int(doubt.sum()), re[doubt], "o", mfc="none", mec="red",
                        ms=5, ls="none", label=once(doubt_label))
            top = max(top, float(np.nanmax(re, initial=0)) + 8)
        checks = (here[here.workers > 1].reindex(columns=["workers", "repeat", "machine_eff"])
                  .groupby(["workers", "repeat"]).machine_eff.first().dropna())
        if len(checks):
            ax.plot([i - 0.45] * len(checks), checks.values * 100, "_", color="k", ms=12, mew=1.5,
                    ls="none", label=once("machine check before each round (the ceiling)"))
    ax.axhline(100, color="k", ls=":", lw=1)
    ax.set_ylabel("parallel efficiency (%)\nbars: from the medians", fontsize=8)
    ax.set_ylim(0, min(top, 150))
    ax.set_title("efficiency of each multi-worker point (under its bar above); dots: round by round",
                 fontsize=9)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=3)
