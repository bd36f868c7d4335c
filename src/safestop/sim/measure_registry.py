"""The measures the commands report, declared once: name, label, unit, how runs aggregate, where the value is.

A :class:`Measure` says what a number is (``key``, ``label``, ``unit``), how the runs of a policy
combine (``aggregate``: ``mean`` with its 95% interval, ``sum`` or ``max``) and where its value
comes from: ``read`` takes it from a run's summary, or ``compute`` computes it from the run's
tables (:func:`safestop.sim.measures.summarise` then keeps it in the summary's ``measures``).
``headline`` words it in ``safestop simulate``'s one-line output.

Everything that shows measures reads them here: ``simulate``'s line (:func:`headline`), compare's
table and report (``METRICS``), the sweep's runs table and figures, reproduce's runs table.
A measure registered with :func:`register_measure` at run time is in all of them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

if TYPE_CHECKING:
    import pandas as pd

    from safestop.model.plant import PlantModel

__all__ = ["BUILTIN", "MEASURES", "Measure", "computed", "extra_measures", "headline", "measure_values",
           "register_measure"]

Aggregate = Literal["mean", "sum", "max"]
Summary = Mapping[str, Any]


@dataclass(frozen=True)
class Measure:
    """One measure: what it is, how runs combine, and where its value is."""

    key: str
    label: str
    unit: str = ""
    aggregate: Aggregate = "mean"
    read: Callable[[Summary], float | None] | None = None
    compute: Callable[[PlantModel, dict[str, pd.DataFrame]], float | None] | None = None
    headline: str | None = None  # e.g. "{:.0f} passenger-seconds waited"
    compare: bool = True  # a row of compare's table

    def value(self, summary: Summary) -> float | None:
        """The measure of one run, from its summary (None: not defined for the run)."""
        if self.read is not None:
            return self.read(summary)
        value = summary.get("measures", {}).get(self.key)
        return None if value is None else float(value)


MEASURES: dict[str, Measure] = {}
"""Every registered measure by key, in the order registered (the order of the tables)."""


def register_measure(measure: Measure) -> Measure:
    """Register ``measure`` (a key already taken by another measure is an error)."""
    if measure.read is None and measure.compute is None:
        raise TypeError(f"measure {measure.key!r} needs `read` (from the summary) or `compute` (from the tables)")
    if measure.aggregate not in ("mean", "sum", "max"):
        raise TypeError(f"measure {measure.key!r}: aggregate must be mean, sum or max, got {measure.aggregate!r}")
    if MEASURES.get(measure.key, measure) != measure:
        raise TypeError(f"measure {measure.key!r} is already registered")
    MEASURES[measure.key] = measure
    return measure


def _total(key: str) -> Callable[[Summary], float | None]:
    return lambda s: s["totals"][key]


def _route(key: str) -> Callable[[Summary], float | None]:
    return lambda s: s["service"]["route"][key]


def _percent(key: str) -> Callable[[Summary], float | None]:
    return lambda s: None if s["service"]["route"][key] is None else 100.0 * s["service"]["route"][key]


def _decisions(key: str) -> Callable[[Summary], float | None]:
    return lambda s: s["decisions"][key]


for _m in (
    Measure("arrived", "passengers arrived", "passengers", read=_total("arrived"), headline="{:.0f} passengers",
            compare=False),
    Measure("passenger_seconds", "passenger-seconds waited", "passenger-s", read=_total("passenger_seconds"),
            headline="{:.0f} passenger-seconds waited"),
    # Beside passenger-seconds and before any on-time figure: riders the buses never served.
    Measure("never_picked_up", "riders never picked up by the end of the run", "riders",
            read=_route("never_picked_up")),
    Measure("mean_wait_incl_unserved_s", "mean wait incl. riders never picked up (waits to the end of the run, s)",
            "s", read=_route("mean_wait_incl_unserved_s")),
    Measure("left_behind", "riders left behind by a departing bus (each once)", "riders", read=_route("left_behind")),
    Measure("mean_wait_s", "mean wait of riders picked up (s)", "s", read=_route("mean_wait_s")),
    Measure("awt_s", "average wait from headways, AWT (s)", "s", read=_route("awt_s")),
    Measure("ewt_s", "excess wait, EWT = AWT - SWT (s)", "s", read=_route("ewt_s")),
    Measure("over_5_min_pct", "waited over 5 min (%)", "%", read=_percent("share_waited_over_5_min")),
    Measure("over_10_min_pct", "waited over 10 min (%)", "%", read=_percent("share_waited_over_10_min")),
    Measure("headway_cv_mean", "headway cv, mean over stops", "", read=_route("headway_cv_mean")),
    Measure("headway_cv_last", "headway cv, last stop", "", read=_route("headway_cv_last_stop")),
    Measure("bunching_events", "bunching events (headway < H/4)", "events", read=_route("bunching_events")),
    Measure("on_time_pct", "on-time departures, -1/+5 min (%)", "%", read=_percent("on_time_share")),
    Measure("early_pct", "early departures, > 1 min (%)", "%", read=_percent("early_share")),
    Measure("holding_s", "holding at street stops (s)", "s", read=_route("holding_s")),
    Measure("load_mean", "load leaving a stop, mean", "riders", read=_route("load_mean")),
    Measure("load_max", "load leaving a stop, max", "riders", read=_route("load_max")),
    Measure("left_behind_departures", "left behind, counted at every departure", "riders",
            read=_route("left_behind_departures")),
    Measure("before_schedule", "departures before schedule", "departures",
            read=lambda s: float(sum(b["departures_before_schedule"] for b in s["buses"]))),
    Measure("decision_mean_ms", "decision time, mean (ms)", "ms", read=_decisions("mean_ms"),
            headline="decision mean {:.3f} ms"),
    Measure("decision_max_ms", "decision time, max (ms)", "ms", read=_decisions("max_ms"),
            headline="decision max {:.3f} ms"),
):
    register_measure(_m)

BUILTIN = frozenset(MEASURES)
"""The keys of safestop's own measures (the reports that have their own columns add only the others)."""


def extra_measures() -> list[Measure]:
    """The measures registered beyond safestop's own, in the order registered."""
    return [m for key, m in MEASURES.items() if key not in BUILTIN]


def measure_values(summary: Summary, measures: list[Measure] | None = None) -> dict[str, float]:
    """``measures`` (default: every registered one) of one run, NaN where a measure is undefined."""
    out = {}
    for m in MEASURES.values() if measures is None else measures:
        value = m.value(summary)
        out[m.key] = math.nan if value is None else float(value)
    return out


def headline(summary: Summary) -> str:
    """``simulate``'s one line: every measure with a ``headline``, worded by it."""
    parts = []
    for m in MEASURES.values():
        if m.headline is not None:
            value = m.value(summary)
            parts.append(m.headline.format(math.nan if value is None else value))
    return ", ".join(parts)


def computed(model: PlantModel, tables: dict[str, pd.DataFrame]) -> dict[str, float | None]:
    """The measures that compute their value from a run's tables (the summary keeps them in ``measures``)."""
    return {m.key: m.compute(model, tables) for m in MEASURES.values() if m.compute is not None}
