"""Figures of a comparison, the ones practitioners read: time-space, headways, waits, regularity."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from safestop.model.scenario import Scenario
from safestop.stats import mean_ci

__all__ = ["cv_figure", "headway_figure", "timespace_figure", "wait_figure"]


class RunRecordView(Protocol):
    """What a figure reads of one run's record (:class:`~safestop.experiments.compare.run.RunRecord`)."""

    @property
    def label(self) -> str: ...
    @property
    def seed(self) -> int: ...
    @property
    def summary(self) -> dict[str, Any]: ...
    @property
    def waits_s(self) -> np.ndarray: ...
    @property
    def headways(self) -> pd.DataFrame: ...
    @property
    def trajectory(self) -> pd.DataFrame | None: ...


class PolicyView(Protocol):
    """What a figure reads of a compared policy: its label."""

    @property
    def label(self) -> str: ...


class CompareView(Protocol):
    """What a figure reads of a comparison (:class:`~safestop.experiments.compare.run.CompareResult` is one).

    Protocols rather than the classes, so that the comparison can draw its figures without this
    module importing it back.
    """

    @property
    def scenario(self) -> Scenario: ...
    @property
    def specs(self) -> Sequence[PolicyView]: ...
    @property
    def seeds(self) -> Sequence[int]: ...
    def runs(self, label: str) -> Sequence[RunRecordView]: ...


def _breaks(pos: np.ndarray, loop: float) -> np.ndarray:
    """Positions with NaN where the loop wraps, so a line does not cross the panel."""
    out = pos.astype(float).copy()
    out[np.flatnonzero(np.diff(out) < -loop / 2) + 1] = np.nan
    return out


def _first_seed(result: CompareView) -> list[RunRecordView]:
    """Return the record of the first seed of every policy, in the order given."""
    return [result.runs(s.label)[0] for s in result.specs]


def timespace_figure(result: CompareView) -> Figure:
    """Position along the loop of every bus over time, one panel per policy (first seed)."""
    records = _first_seed(result)
    sc = result.scenario
    loop = sc.route.loop_length_m
    fig, axes = plt.subplots(len(records), 1, figsize=(10, 2.3 * len(records) + 0.8), sharex=True,
                             squeeze=False, layout="constrained")
    colors = plt.get_cmap("tab10")
    for ax, rec in zip(axes[:, 0], records, strict=True):
        traj = rec.trajectory
        if traj is not None:
            buses = traj["bus"].to_numpy()
            for bus in np.unique(buses):
                group = traj[buses == bus]
                ax.plot(group["t_s"], _breaks(group["loop_position_m"].to_numpy(), loop), lw=1.0,
                        color=colors(int(bus) % 10), label=f"bus {bus}")
        for stop in sc.route.stops:
            ax.axhline(stop.position_m, color="0.6", lw=0.5, ls=":")
        ax.set_ylim(0, loop)
        ax.set_ylabel("position (m)", fontsize=8)
        ax.set_title(rec.label, fontsize=9, loc="left")
    axes[0, 0].legend(loc="upper right", fontsize=7, ncol=min(sc.timetable.buses, 6))
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(f"Time-space diagram, {sc.name}, seed {result.seeds[0]}")
    return fig


def headway_figure(result: CompareView) -> Figure:
    """Departure headway at each stop against departure time, every policy (first seed)."""
    records = _first_seed(result)
    sc = result.scenario
    n = sc.n_stops
    fig, axes = plt.subplots(n, 1, figsize=(10, 1.9 * n + 0.8), sharex=True, squeeze=False, layout="constrained")
    for m, ax in enumerate(axes[:, 0]):
        target = None
        for rec in records:
            h = rec.headways[rec.headways["stop"] == m]
            ax.plot(h["departure_s"], h["headway_s"], marker=".", ms=3, lw=0.9, label=rec.label)
            target = rec.summary["service"]["stops"][m]["target_headway_s"]
        if target is not None:
            ax.axhline(target, color="0.3", lw=0.8, ls="--")
            ax.axhline(target / 4, color="tab:red", lw=0.8, ls=":")
        ax.set_ylabel(f"{sc.route.stops[m].name}\nheadway (s)", fontsize=8)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=7, ncol=min(len(records), 4))
    axes[-1, 0].set_xlabel("departure time (s)")
    fig.suptitle(f"Headways at each stop, {sc.name}, seed {result.seeds[0]}")
    return fig


def wait_figure(result: CompareView) -> Figure:
    """Passenger waits of every run per policy: cumulative share, and a box plot."""
    fig, (ecdf, box) = plt.subplots(1, 2, figsize=(11, 4.2), layout="constrained",
                                    gridspec_kw={"width_ratios": [1.4, 1]})
    data = []
    for spec in result.specs:
        waits = np.concatenate([r.waits_s for r in result.runs(spec.label)]) / 60.0
        data.append(waits)
        if waits.size:
            x = np.sort(waits)
            ecdf.step(x, np.arange(1, x.size + 1) / x.size, where="post", lw=1.2, label=spec.label)
    for limit in (5, 10):
        ecdf.axvline(limit, color="0.4", lw=0.8, ls=":")
    ecdf.set_xlabel("wait (min)")
    ecdf.set_ylabel("share of passengers who waited at most this long")
    ecdf.grid(alpha=0.3)
    ecdf.legend(loc="lower right", fontsize=8)
    box.boxplot(data, showfliers=True, flierprops={"markersize": 2})
    box.set_xticks(range(1, len(data) + 1), [s.label for s in result.specs], fontsize=7, rotation=25,
                   ha="right")
    box.set_ylabel("wait (min)")
    box.grid(alpha=0.3, axis="y")
    fig.suptitle(f"Passenger waits, {result.scenario.name}, {len(result.seeds)} run(s) per policy")
    return fig


def cv_figure(result: CompareView) -> Figure:
    """Headway coefficient of variation at each stop along the route, mean and 95% interval."""
    sc = result.scenario
    fig, ax = plt.subplots(figsize=(8, 4), layout="constrained")
    stops = np.arange(sc.n_stops)
    width = 0.8 / max(len(result.specs), 1)
    for i, spec in enumerate(result.specs):
        means: list[float] = []
        errs: list[list[float]] = [[], []]
        for m in stops:
            v = [r.summary["service"]["stops"][m]["headway_cv"] for r in result.runs(spec.label)]
            v = [x for x in v if x is not None]
            mean, lo, hi = mean_ci(v) if v else (np.nan, np.nan, np.nan)
            means.append(mean)
            errs[0].append(mean - lo)
            errs[1].append(hi - mean)
        x = stops + (i - (len(result.specs) - 1) / 2) * width * 0.9
        ax.errorbar(x, means, yerr=errs, marker="o", ms=4, capsize=3, lw=1.2, label=spec.label)
    ax.set_xticks(stops, [f"{m}\n{s.name}" for m, s in enumerate(sc.route.stops)], fontsize=8)
    ax.set_ylabel("headway coefficient of variation")
    ax.set_title(f"Headway regularity along the route, {sc.name}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig
