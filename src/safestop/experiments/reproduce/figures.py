"""The figures of ``safestop reproduce``: the paper's Figs. 4 and 5 from single runs, and the runs' statistics.

The single-run figures reuse :mod:`safestop.sim.figures` on runs read back from their folders; the
others are drawn from the tables of :mod:`safestop.experiments.reproduce.tables`.
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from safestop.experiments.reproduce import tables as paper
from safestop.experiments.reproduce.tables import ReproduceTables
from safestop.model.scenario import Scenario
from safestop.sim import figures as plots
from safestop.sim.results import TABLES, RunResult

__all__ = ["decision_figure", "duration_figure", "load_run", "position_figure", "queue_figure", "reduction_figure",
           "waiting_figure"]


def load_run(folder: Path) -> RunResult:
    """Read a run folder (as ``safestop simulate`` writes it) back into a :class:`RunResult`."""
    summary = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
    scenario = Scenario.from_toml((folder / "scenario.toml").read_text(encoding="utf-8"), source=str(folder))
    tables = {name: pd.read_parquet(folder / f"{name}.parquet") for name in TABLES}
    return RunResult(scenario, summary["policy"], int(summary["seed"]), int(summary["duration_s"]),
                     summary["backend"], tables, np.zeros(int(summary["duration_s"])), summary)


def position_figure(ctrl: RunResult, base: RunResult, until_s: int | None = None) -> Figure:
    """Draw the paper's Fig. 4: the controller's bus position against the baseline's and the timetable's."""
    fig = plots.position_figure(ctrl, others={"baseline (follows the timetable)": base})
    ax = fig.axes[0]
    if until_s is not None:
        ax.set_xlim(0, until_s)
    ax.set_title(f"Bus position: look-ahead {ctrl.policy.get('horizon_s')} s against the baseline, "
                 f"seed {ctrl.seed}" + ("" if until_s is None else f", first {until_s} s"))
    return fig


def waiting_figure(ctrl: RunResult, base: RunResult) -> Figure:
    """Draw the paper's Fig. 5: waiting passengers per stop, controller and baseline (shaded: controller dwells)."""
    fig = plots.waiting_figure(ctrl, others={"baseline": base})
    fig.axes[0].set_title(f"Waiting passengers per stop, seed {ctrl.seed} (shaded: the controller's bus at the stop)")
    return fig


def decision_figure(tables: ReproduceTables) -> Figure:
    """Decision time per horizon in the seconds a bus moves, wall and CPU time side by side, on a log scale."""
    fig, ax = plt.subplots(figsize=(8, 3.8), layout="constrained")
    hs = tables.horizons
    x = np.arange(len(hs))
    for shift, samples, color, label in ((-0.18, tables.decision_samples, "tab:blue", "wall time"),
                                         (0.18, tables.decision_cpu_samples, "tab:orange", "CPU time")):
        data = [np.maximum(samples[h], 1e-4) for h in hs]
        parts = ax.boxplot(data, positions=x + shift, widths=0.3, whis=(1, 99), showfliers=True, patch_artist=True,
                           flierprops={"marker": ".", "markersize": 2, "alpha": 0.3, "markeredgecolor": color},
                           medianprops={"color": "black"})
        for box in parts["boxes"]:
            box.set_facecolor(color)
            box.set_alpha(0.6)
        ax.plot([], [], color=color, lw=6, alpha=0.6, label=label)
    ax.set_xticks(x, [f"{h} s" for h in hs])
    ax.set_yscale("log")
    bound = paper.PAPER_DECISION_MS
    ax.axhline(bound, color="tab:red", ls="--", lw=1, label=f"paper: under {bound:g} ms")
    ax.set_xlabel("look-ahead horizon")
    ax.set_ylabel("decision time (ms)")
    ax.set_title("Controller decision time in the seconds a bus moves")
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(alpha=0.3, axis="y")
    return fig


def reduction_figure(tables: ReproduceTables) -> Figure:
    """Reduction of the area under the waiting curve per stop with its 95% CI, one marker per horizon."""
    fig, ax = plt.subplots(figsize=(8, 4), layout="constrained")
    frame = tables.reduction_by_horizon
    names = list(tables.waiting["name"])
    hs = tables.horizons
    width = 0.7 / max(len(hs), 1)
    for i, h in enumerate(hs):
        f = frame[frame["horizon_s"] == h].set_index("name").loc[names]
        x = np.arange(len(names)) + (i - (len(hs) - 1) / 2) * width
        y = f["reduction_pct"].to_numpy(float)
        err = np.vstack([y - f["ci_low_pct"].to_numpy(float), f["ci_high_pct"].to_numpy(float) - y])
        bold = h == tables.featured_horizon_s
        ax.errorbar(x, y, yerr=err, fmt="o" if bold else ".", capsize=2, ms=6 if bold else 4,
                    label=f"{h} s" + (" (the paper's final runs)" if bold else ""))
    low, high = paper.PAPER_REDUCTION_PCT
    ax.axhspan(low, high, color="0.85", zorder=0, label=f"paper: {low:g}% to {high:g}%")
    ax.set_xticks(range(len(names)), names)
    ax.set_ylabel("reduction of passenger-seconds waited (%)")
    ax.set_ylim(0, 100)
    ax.set_title(f"Waiting reduction over {tables.duration_s} s, mean and 95% CI over {len(tables.seeds)} seeds")
    ax.legend(fontsize=7, ncol=2, loc="lower right")
    ax.grid(alpha=0.3, axis="y")
    return fig


def duration_figure(tables: ReproduceTables) -> Figure:
    """Reduction per stop against the length of the period measured: the paper's runs and both checks."""
    curve = tables.duration_curve
    names = [*tables.waiting["name"]]
    styles = ((paper.LONG_VARIANT, "tab:green", "-", 3.0, f"{paper.LONG_FACTOR} x as long"),
              (paper.PAPER_VARIANT, "tab:blue", "-", 1.4, "the paper's scenario"),
              (paper.FAST_VARIANT, "tab:orange", "--", 1.4, "fast boarding"))
    fig, axes = plt.subplots(1, len(names), figsize=(10, 3.4), sharey=True, layout="constrained")
    for ax, name in zip(np.atleast_1d(axes), names, strict=True):
        for variant, color, style, width, label in styles:
            c = curve[(curve["variant"] == variant) & (curve["name"] == name)]
            if c.empty:
                continue
            minutes = c["until_s"] / 60.0
            ax.plot(minutes, c["reduction_pct"], color=color, ls=style, lw=width, alpha=0.5 if width > 2 else 1.0,
                    label=label)
            ax.fill_between(minutes, c["ci_low_pct"], c["ci_high_pct"], color=color, alpha=0.2, lw=0)
        for v in paper.PAPER_REDUCTION_PCT:
            ax.axhline(v, color="tab:red", ls=":", lw=1)
        ax.set_title(name, fontsize=9)
        ax.grid(alpha=0.3)
        ax.set_ylim(0, 100)
    first = np.atleast_1d(axes)[0]
    first.set_ylabel("reduction (%), 95% CI")
    first.legend(fontsize=7, loc="upper left")
    fig.supxlabel("measured over the first T minutes of the run", fontsize=9)
    fig.suptitle(f"Reduction against the period measured (dotted: the paper's {paper.PAPER_REDUCTION_PCT[0]:g}% and "
                 f"{paper.PAPER_REDUCTION_PCT[1]:g}%)", fontsize=10)
    return fig


def queue_figure(tables: ReproduceTables) -> Figure:
    """Mean passengers waiting at each stop, minute by minute, over every seed: the baseline's queues grow."""
    curve = tables.queue_curve
    names = [n for n in tables.waiting["name"] if n != paper.ALL]
    fig, axes = plt.subplots(1, len(names), figsize=(10, 3.2), sharey=True, layout="constrained")
    for ax, name in zip(np.atleast_1d(axes), names, strict=True):
        for policy, group in curve[curve["name"] == name].groupby("policy", sort=False):
            base = policy == "baseline"  # colours as in the single-run figures: controller blue, baseline orange
            ax.plot(group["minute"], group["waiting"], lw=1.4, ls="-." if base else "-",
                    color="tab:orange" if base else "tab:blue", label=str(policy))
        ax.set_title(name, fontsize=9)
        ax.grid(alpha=0.3)
    first = np.atleast_1d(axes)[0]
    first.set_ylabel("passengers waiting (mean)")
    first.legend(fontsize=7, loc="upper left")
    fig.supxlabel("minute of the run", fontsize=9)
    fig.suptitle(f"Mean queue at each stop over {len(tables.seeds)} seeds", fontsize=10)
    return fig
