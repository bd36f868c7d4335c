"""Figures of a run: bus position against the timetable, and waiting passengers per stop."""

from __future__ import annotations

from pathlib import Path
from typing import Any, BinaryIO, Protocol

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from safestop.model.scenario import Scenario  # noqa: E402

__all__ = ["RunView", "position_figure", "save", "waiting_figure"]


class RunView(Protocol):
    """What a figure reads of a run (:class:`safestop.sim.results.RunView` is one).

    A protocol rather than the result class, so that the result can draw its figures
    (``RunView.plot``) without this module importing it back.
    """

    @property
    def scenario(self) -> Scenario: ...
    @property
    def policy(self) -> dict[str, Any]: ...
    @property
    def seed(self) -> int: ...
    @property
    def duration_s(self) -> int: ...
    @property
    def tables(self) -> dict[str, pd.DataFrame]: ...


def save(fig: Figure, path: Path | str | BinaryIO) -> None:
    """Save a PNG with no varying metadata (same run, same bytes) and close the figure."""
    fig.savefig(path, format="png", dpi=110, metadata={"Software": None})
    plt.close(fig)


def position_figure(result: RunView, *, others: dict[str, RunView] | None = None) -> Figure:
    """Position along the loop (m) over time, with the timetable's desired position.

    ``others`` adds the first bus of other runs (for instance the baseline) for comparison.
    """
    fig, ax = plt.subplots(figsize=(9, 4.2), layout="constrained")
    traj = result.tables["trajectory"]
    loop = result.scenario.route.loop_length_m
    first = traj[traj["bus"] == 0]
    ax.plot(first["t_s"], _breaks(np.mod(first["desired_position_m"].to_numpy(), loop), loop), color="0.55",
            lw=1.2, ls="--", label="timetable pd(k)")
    for bus, group in traj.groupby("bus"):
        label = f"{result.policy['name']}" + (f" bus {bus}" if result.scenario.timetable.buses > 1 else "")
        ax.plot(group["t_s"], _breaks(group["loop_position_m"].to_numpy(), loop), lw=1.4, label=label)
    for name, other in (others or {}).items():
        t = other.tables["trajectory"]
        t = t[t["bus"] == 0]
        ax.plot(t["t_s"], _breaks(t["loop_position_m"].to_numpy(), loop), lw=1.2, ls="-.", label=name)
    for stop in result.scenario.route.stops:
        ax.axhline(stop.position_m, color="tab:red", lw=0.5, alpha=0.4)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("position along the loop (m)")
    ax.set_title(f"Bus position, {result.scenario.name}, seed {result.seed}")
    ax.legend(loc="upper right", fontsize=8)
    return fig


def _breaks(pos: np.ndarray, loop: float) -> np.ndarray:
    """Insert NaN where the loop position wraps, so lines do not cross the plot."""
    out = pos.astype(float).copy()
    wrap = np.flatnonzero(np.diff(out) < -loop / 2) + 1
    out[wrap] = np.nan
    return out


def waiting_figure(result: RunView, *, others: dict[str, RunView] | None = None) -> Figure:
    """Waiting passengers at each stop over time; shaded where a bus dwells there."""
    sc = result.scenario
    n = sc.n_stops
    fig, axes = plt.subplots(n, 1, figsize=(9, 1.6 * n + 0.8), sharex=True, layout="constrained")
    stops = result.tables["stops"]
    deps = result.tables["departures"]
    for m, ax in enumerate(np.atleast_1d(axes)):
        s = stops[stops["stop"] == m]
        ax.step(s["t_s"], s["waiting"], where="post", lw=1.2, label=result.policy["name"])
        for name, other in (others or {}).items():
            o = other.tables["stops"]
            o = o[o["stop"] == m]
            ax.step(o["t_s"], o["waiting"], where="post", lw=1.0, ls="-.", label=name)
        for _, d in deps[deps["stop"] == m].iterrows():
            dep = d["departure_s"]
            end = dep if dep is not None and not _isna(dep) else result.duration_s
            ax.axvspan(d["arrival_s"], end, color="tab:red", alpha=0.15, lw=0)
        ax.set_ylabel(sc.route.stops[m].name, fontsize=8)
        ax.grid(alpha=0.3)
    axes_list = np.atleast_1d(axes)
    axes_list[0].legend(loc="upper right", fontsize=8)
    axes_list[0].set_title(f"Waiting passengers per stop (shaded: a bus dwells), seed {result.seed}")
    axes_list[-1].set_xlabel("time (s)")
    return fig


def _isna(value: object) -> bool:
    try:
        return bool(np.isnan(value))  # type: ignore[call-overload]  # any value: the TypeError below is the test
    except TypeError:
        return value is None or str(value) == "<NA>"
