"""The measures every run reports (SPEC.md), computed from the run's tables alone.

Both plants produce the same tables, so these functions are the single definition of every
number in a summary or a report.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from safestop.model.plant import PlantModel
from safestop.sim.measure_window import window_tables
from safestop.sim.service_measures import rider_table, service_summary

__all__ = ["decision_measures", "stop_measures", "bus_measures", "summarise"]


def _stats(values: np.ndarray) -> dict[str, float | None]:
    if values.size == 0:
        return {"mean": None, "p95": None, "max": None}
    return {
        "mean": float(np.mean(values)),
        "p95": float(np.percentile(values, 95)),
        "max": float(np.max(values)),
    }


def stop_measures(model: PlantModel, tables: dict[str, pd.DataFrame],
                  full: dict[str, pd.DataFrame] | None = None) -> list[dict[str, Any]]:
    """Per stop: arrivals, boardings, riders never picked up, passenger-seconds, waits, left behind.

    The run covers the seconds of ``stops.parquet`` (``0 .. duration - 1``): riders of the batch at
    ``t = duration`` arrive after the run and are not counted (see :mod:`safestop.sim.service_measures`).
    ``wait_s`` is over the riders picked up; ``mean_wait_incl_unserved_s`` counts every rider, the
    ones never picked up with their wait up to the end of the run. ``left_behind`` counts each rider
    a departing bus left once; ``left_behind_departures`` counts them at every such departure.

    ``tables`` are the rows the measures count (a measurement window's, see
    :mod:`safestop.sim.measure_window`), ``full`` the whole run's (by default ``tables``): the riders are
    those who arrive in the window, followed to the end of the run and left behind by any bus, while
    ``left_behind_departures``, a bus event, counts the measured trips' departures.

    With boarding times per rider (``boarding.board_time_s``) each stop also has ``mean_boarding_time_s``: the
    realised seconds per boarding, the door seconds of the completed boardings (the departures
    table's ``boarding_time_s``) over the riders they boarded, on the measured trips.
    """
    full = tables if full is None else full
    pax, stops, deps = tables["passengers"], tables["stops"], tables["departures"]
    duration = int(full["stops"]["t_s"].max()) + 1 if len(full["stops"]) else 0
    riders = rider_table(pax, full["departures"], duration)
    out = []
    for m in range(model.n_stops):
        r = riders[riders["stop"] == m]
        picked = r["picked_up"].to_numpy()
        waits = r["wait_s"].to_numpy()
        w = stops.loc[stops["stop"] == m, "waiting"].to_numpy()
        d = deps[deps["stop"] == m]
        row: dict[str, Any] = {
            "stop": m,
            "name": model.scenario.route.stops[m].name,
            "arrived": int(len(r)),
            "boarded": int(picked.sum()),
            "never_picked_up": int((~picked).sum()),
            # the same riders: still waiting when the run ends (after the boarding of its last second)
            "waiting_at_end": int((~picked).sum()),
            "passenger_seconds": float(w.sum()),
            "wait_s": _stats(waits[picked]),
            "mean_wait_incl_unserved_s": float(waits.mean()) if waits.size else None,
            "left_behind": int(r["left_behind"].sum()),
            "left_behind_departures": int(d["left_behind"].sum()),
        }
        if "boarding_time_s" in d:
            row["mean_boarding_time_s"] = _per_boarding(d)
        out.append(row)
    return out


def _per_boarding(deps: pd.DataFrame) -> float | None:
    """Door seconds per rider boarded over the visits ``deps`` (None if nobody boarded)."""
    boarded = int(deps["boarded"].sum())
    return float(deps["boarding_time_s"].sum()) / boarded if boarded else None


def bus_measures(model: PlantModel, tables: dict[str, pd.DataFrame]) -> list[dict[str, Any]]:
    """Per bus: early departures, schedule deviations, share of moving time in ud, speed changes."""
    traj, deps = tables["trajectory"], tables["departures"]
    out = []
    for h in range(model.n_buses):
        d = deps[(deps["bus"] == h) & deps["departure_s"].notna() & deps["scheduled_departure_s"].notna()]
        dep_dev = (d["departure_s"].astype("int64") - d["scheduled_departure_s"].astype("int64")).to_numpy(float)
        a = deps[(deps["bus"] == h) & deps["scheduled_arrival_s"].notna()]
        arr_dev = (a["arrival_s"] - a["scheduled_arrival_s"].astype("int64")).to_numpy(float)
        tr = traj[traj["bus"] == h]
        # Moving seconds are those with a speed: a row is the state at the start of its second with
        # the level applied during it, so the second a bus stops in a zone has no stop yet but speed
        # 0, and the second it departs still has its stop but speed lam.
        ratios = tr["speed_ratio"].to_numpy()
        u = ratios[ratios > 0]
        inside = (u >= model.ud_min - 1e-9) & (u <= model.ud_max + 1e-9)
        changes = int(np.count_nonzero(np.diff(u))) if len(u) > 1 else 0
        out.append({
            "bus": h,
            "stop_visits": int(len(a)),
            "departures": int(len(d)),
            "departures_before_schedule": int(np.count_nonzero(dep_dev < 0)),
            "departure_deviation_s": {**_stats(dep_dev), "min": float(dep_dev.min()) if dep_dev.size else None},
            "arrival_deviation_s": {**_stats(arr_dev), "min": float(arr_dev.min()) if arr_dev.size else None},
            "arrivals_before_schedule_share": float(np.mean(arr_dev < 0)) if arr_dev.size else None,
            "moving_s": int(len(u)),
            "moving_share_in_speed_range": float(inside.mean()) if len(u) else None,
            "speed_changes": changes,
        })
    return out


def decision_measures(tables: dict[str, pd.DataFrame]) -> dict[str, Any]:
    """Wall time of the policy's decisions, one per simulated second."""
    traj = tables["trajectory"]
    ms = traj.drop_duplicates("t_s")["decision_ms"].to_numpy(float)
    if ms.size == 0:
        return {"count": 0, "mean_ms": None, "p99_ms": None, "max_ms": None}
    return {
        "count": int(ms.size),
        "mean_ms": float(ms.mean()),
        "p99_ms": float(np.percentile(ms, 99)),
        "max_ms": float(ms.max()),
    }


def summarise(model: PlantModel, tables: dict[str, pd.DataFrame], cost: np.ndarray) -> dict[str, Any]:
    """Every measure of SPEC.md for one run (over the scenario's measurement window, if it has one)."""
    full = tables
    tables = window_tables(model, full)
    stops = stop_measures(model, tables, full=full)
    arrived = sum(s["arrived"] for s in stops)
    total_wait = sum(s["mean_wait_incl_unserved_s"] * s["arrived"] for s in stops if s["arrived"])
    out: dict[str, Any] = {
        "totals": {
            "arrived": arrived,
            "boarded": sum(s["boarded"] for s in stops),
            "never_picked_up": sum(s["never_picked_up"] for s in stops),
            "waiting_at_end": sum(s["waiting_at_end"] for s in stops),
            "passenger_seconds": float(sum(s["passenger_seconds"] for s in stops)),
            "mean_wait_incl_unserved_s": float(total_wait / arrived) if arrived else None,
            "left_behind": sum(s["left_behind"] for s in stops),
            "left_behind_departures": sum(s["left_behind_departures"] for s in stops),
            "cost_J": float(np.sum(cost)),
        },
        "stops": stops,
        "buses": bus_measures(model, tables),
        "decisions": decision_measures(tables),
        "service": service_summary(model, tables, full=full),
    }
    if "boarding_time_s" in tables["departures"]:
        out["totals"]["mean_boarding_time_s"] = _per_boarding(tables["departures"])
    from safestop.sim.measure_registry import computed

    extra = computed(model, tables)  # the registered measures computed from the tables (none of safestop's own)
    if extra:
        out["measures"] = extra
    su = model.scenario.startup
    if su.windowed:
        out["window"] = {"warmup_s": su.warmup_s, "measure_until_s": su.measure_until_s,
                         "note": "trips dispatched and passengers arriving in [warmup_s, measure_until_s)"}
    return out
