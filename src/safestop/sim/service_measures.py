"""The measures transit operators report, computed from a run's tables alone.

``service_summary`` is what a run's ``summary.json`` holds under ``"service"``:

- headways (time between successive departures from a stop, whatever the bus): mean, standard
  deviation and coefficient of variation at each stop, and *bunching events*, headways under a
  quarter of the target (the timetable's headway at that stop);
- waiting: the average waiting time of random arrivals implied by the headways,
  ``AWT = sum h^2 / (2 sum h)``, against the scheduled one ``SWT`` from the timetable's headways,
  and their difference, the excess waiting time ``EWT = AWT - SWT``; beside them the passengers'
  own mean wait and its excess over ``SWT``;
- on-time departures: within one minute early and five minutes late of the timetable, and the
  shares early (more than a minute) and late (more than five);
- holding: the seconds a bus stayed at a stop after it could have left (its riders off and nobody
  waiting, or full);
- load: riders on board as a bus leaves a stop, mean and max, per bus and over the route;
- riders never picked up: still waiting when the run ends; the mean wait *including* them, each
  counted with their wait up to the end of the run (``mean_wait_incl_unserved_s``, a lower bound
  on their real wait), beside the mean wait of the riders who boarded (``mean_wait_s``);
- riders left behind by a departing bus, each counted once however many buses left them
  (``left_behind``), and the count at every departure (``left_behind_departures``, a rider left by
  three buses counts three times);
- exposure: passenger-seconds waited, and the shares of passengers who waited over 5 and over 10
  minutes (a passenger still waiting at the end counts with the wait so far).

A run covers the seconds ``0 .. duration - 1``; riders of the batch at ``t = duration`` (the end of
the last second) arrive after it and are in no measure, as they are in no row of ``stops.parquet``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from safestop.model.plant import PlantModel
from safestop.sim.measure_window import measured_trips

__all__ = ["EARLY_LIMIT_S", "LATE_LIMIT_S", "headway_table", "holding_table", "rider_table", "service_summary"]

EARLY_LIMIT_S = 60
LATE_LIMIT_S = 300
_BUNCHING_FRACTION = 0.25


def _num(x: float) -> float | None:
    """Return a JSON-safe float: None for NaN or infinity."""
    return float(x) if np.isfinite(x) else None


def _share(mask: np.ndarray) -> float | None:
    return float(np.mean(mask)) if mask.size else None


def _int(series: pd.Series) -> np.ndarray:
    values: np.ndarray = series.astype("int64").to_numpy()
    return values


def headway_table(deps: pd.DataFrame) -> pd.DataFrame:
    """Departure headways: one row per departure after the first at its stop.

    Columns: ``stop``, ``bus``, ``departure_s``, ``headway_s`` (seconds since the previous
    departure from the stop, of any bus).
    """
    d = deps[deps["departure_s"].notna()]
    stops, all_times, all_buses = _int(d["stop"]), _int(d["departure_s"]), _int(d["bus"])
    frames = []
    for stop in np.unique(stops):
        at = stops == stop
        order = np.argsort(all_times[at], kind="stable")
        times, buses = all_times[at][order], all_buses[at][order]
        frames.append(pd.DataFrame({
            "stop": np.full(times.size - 1, stop, np.int64),
            "bus": buses[1:], "departure_s": times[1:], "headway_s": np.diff(times),
        }))
    if not frames:
        return pd.DataFrame({"stop": [], "bus": [], "departure_s": [], "headway_s": []}, dtype="int64")
    return pd.concat(frames, ignore_index=True)


def rider_table(pax: pd.DataFrame, deps: pd.DataFrame, duration_s: int) -> pd.DataFrame:
    """One row per rider who arrived within the run (``arrival_s < duration_s``).

    Columns: ``stop``, ``arrival_s``, ``picked_up`` (boarded by the end of the run), ``wait_s`` (to
    boarding, or to the end of the run for a rider never picked up) and ``left_behind`` (a bus left
    the stop while the rider waited: at a departure in second ``d`` the riders who had arrived by
    ``d`` and had not boarded by its end, the queue the departures table counts).
    """
    p = pax[pax["arrival_s"] < duration_s]
    stop = _int(p["stop"])
    arrival = _int(p["arrival_s"])
    picked = p["board_s"].notna().to_numpy()
    board = p["board_s"].fillna(duration_s).astype("int64").to_numpy()
    # A rider boards in second board_s - 1; one never picked up waits past the run's last second.
    boarded_in = np.where(picked, board - 1, np.iinfo(np.int64).max)
    left = np.zeros(len(p), dtype=bool)
    d = deps[deps["departure_s"].notna()]
    dep_stop, dep_t = _int(d["stop"]), _int(d["departure_s"])
    for m in np.unique(stop):
        times = np.sort(dep_t[dep_stop == m])
        mine = stop == m
        if not times.size:
            continue
        first = np.searchsorted(times, arrival[mine], side="left")  # first departure at or after arrival
        nxt = times[np.minimum(first, times.size - 1)]
        left[mine] = (first < times.size) & (nxt < boarded_in[mine])
    return pd.DataFrame({"stop": stop, "arrival_s": arrival, "picked_up": picked,
                         "wait_s": (board - arrival).astype(float), "left_behind": left})


def _scheduled_headways(model: PlantModel, stop: int, duration_s: int) -> np.ndarray:
    """Return the timetable's headways at ``stop`` between departures scheduled within the run."""
    times = model.timetable.departure_s[:, stop]
    if model.scenario.startup.windowed:
        times = times[measured_trips(model)]  # the measured trips only (safestop.sim.measure_window)
    times = np.sort(times)
    times = times[times < duration_s]
    return np.diff(times).astype(float)


def _awt(headways: np.ndarray) -> float:
    """Average wait of passengers arriving at random: sum h^2 / (2 sum h)."""
    total = float(headways.sum())
    return float((headways**2).sum() / (2.0 * total)) if total > 0 else float("nan")


def holding_table(model: PlantModel, tables: dict[str, pd.DataFrame]) -> pd.DataFrame:
    """Every completed stop visit with its holding time.

    A bus is free to leave at the first second, from the one after its arrival, at which every
    rider who alights there is off and nobody waits at the stop (or it is full); ``holding_s`` is
    its departure minus that second (0 if it left before being free, leaving riders behind).
    """
    deps, pax, stops, traj = tables["departures"], tables["passengers"], tables["stops"], tables["trajectory"]
    duration = int(stops["t_s"].max()) + 1 if len(stops) else 0
    waiting = np.zeros((duration, model.n_stops), np.int64)
    if duration:
        waiting[_int(stops["t_s"]), _int(stops["stop"])] = _int(stops["waiting"])
    onboard = np.zeros((model.n_buses, duration), np.int64)
    onboard[_int(traj["bus"]), _int(traj["t_s"])] = _int(traj["onboard"])
    alighted = pax[pax["alight_s"].notna()]
    al_bus, al_stop, al_t = _int(alighted["bus"]), _int(alighted["alight_stop"]), _int(alighted["alight_s"])
    rows = []
    done = deps[deps["departure_s"].notna()]
    for bus, stop, arr, dep in zip(_int(done["bus"]).tolist(), _int(done["stop"]).tolist(),
                                   _int(done["arrival_s"]).tolist(), _int(done["departure_s"]).tolist(), strict=True):
        mine = al_t[(al_bus == bus) & (al_stop == stop) & (al_t >= arr) & (al_t <= dep)]
        start = max(arr + 1, int(mine.max()) if mine.size else 0)
        holding = 0
        if start <= dep:
            span = slice(start, dep + 1)
            free = (waiting[span, stop] == 0) | (onboard[bus, span] >= model.capacity)
            hits = np.flatnonzero(free)
            if hits.size:
                holding = dep - (start + int(hits[0]))
        load = int(onboard[bus, dep]) if dep < duration else int(onboard[bus, -1])
        rows.append((bus, stop, arr, dep, holding, load))
    return pd.DataFrame(rows, columns=["bus", "stop", "arrival_s", "departure_s", "holding_s", "load"]).astype("int64")


def service_summary(model: PlantModel, tables: dict[str, pd.DataFrame],
                    full: dict[str, pd.DataFrame] | None = None) -> dict[str, Any]:
    """Compute the operator's measures of one run (see the module docstring).

    ``tables`` are the rows the measures count (a measurement window's, see
    :mod:`safestop.sim.measure_window`); ``full`` the whole run's, which the holding times need (a
    visit's queue and load every second), by default ``tables``.
    """
    full = tables if full is None else full
    deps, pax, stops = tables["departures"], tables["passengers"], tables["stops"]
    duration = int(full["stops"]["t_s"].max()) + 1 if len(full["stops"]) else 0
    heads = headway_table(deps)
    visits = holding_table(model, full)
    if full is not tables:  # the measured trips' visits only
        measured = deps[["bus", "stop", "arrival_s"]].astype("int64")
        visits = visits.merge(measured, on=["bus", "stop", "arrival_s"], how="inner")
    # The riders who arrive in the window, followed to the end of the run (and left behind by any bus).
    riders = rider_table(pax, full["departures"], duration)
    boarded = riders["picked_up"].to_numpy()
    waits = riders["wait_s"].to_numpy()  # unboarded: the wait so far
    left = riders["left_behind"].to_numpy()
    pax_stop = riders["stop"].to_numpy()
    sched = deps[deps["departure_s"].notna() & deps["scheduled_departure_s"].notna()]
    dev = (_int(sched["departure_s"]) - _int(sched["scheduled_departure_s"])).astype(float)
    dev_stop = _int(sched["stop"])
    passenger_seconds = stops.groupby("stop")["waiting"].sum() if len(stops) else pd.Series(dtype="int64")

    per_stop: list[dict[str, Any]] = []
    all_h: list[np.ndarray] = []
    all_sched: list[np.ndarray] = []
    for m in range(model.n_stops):
        h = heads.loc[heads["stop"] == m, "headway_s"].to_numpy(float)
        sh = _scheduled_headways(model, m, duration)
        target = float(sh.mean()) if sh.size else float(model.scenario.headway)
        all_h.append(h)
        all_sched.append(sh)
        mean = float(h.mean()) if h.size else float("nan")
        sd = float(h.std(ddof=1)) if h.size > 1 else float("nan")
        awt, swt = _awt(h), _awt(sh)
        mine = pax_stop == m
        w = waits[mine & boarded]
        d = dev[dev_stop == m]
        v = visits[visits["stop"] == m]
        per_stop.append({
            "stop": m,
            "name": model.scenario.route.stops[m].name,
            "target_headway_s": target,
            "headways": int(h.size),
            "headway_mean_s": _num(mean),
            "headway_sd_s": _num(sd),
            "headway_cv": _num(sd / mean) if h.size > 1 and mean > 0 else None,
            "bunching_events": int(np.count_nonzero(h < _BUNCHING_FRACTION * target)),
            "awt_s": _num(awt),
            "swt_s": _num(swt),
            "ewt_s": _num(awt - swt),
            "mean_wait_s": _num(float(w.mean())) if w.size else None,
            "never_picked_up": int(np.count_nonzero(mine & ~boarded)),
            "mean_wait_incl_unserved_s": _num(float(waits[mine].mean())) if mine.any() else None,
            "on_time_share": _share((d >= -EARLY_LIMIT_S) & (d <= LATE_LIMIT_S)),
            "early_share": _share(d < -EARLY_LIMIT_S),
            "holding_s": int(v["holding_s"].sum()),
            "passenger_seconds": float(passenger_seconds.get(m, 0)),
            "left_behind": int(np.count_nonzero(mine & left)),
            "left_behind_departures": int(deps.loc[deps["stop"] == m, "left_behind"].sum()),
        })

    h_all, sh_all = np.concatenate(all_h), np.concatenate(all_sched)
    awt, swt = _awt(h_all), _awt(sh_all)
    observed = waits[boarded]
    street = visits[visits["stop"] != 0]
    cvs: list[float] = [s["headway_cv"] for s in per_stop if s["headway_cv"] is not None]
    buses = []
    for b in range(model.n_buses):
        v = visits[visits["bus"] == b]
        loads = v["load"].to_numpy(float)
        buses.append({
            "bus": b,
            "departures": int(len(v)),
            "load_mean": _num(float(loads.mean())) if loads.size else None,
            "load_max": int(loads.max()) if loads.size else None,
            "holding_s": int(v.loc[v["stop"] != 0, "holding_s"].sum()),
        })
    loads = visits["load"].to_numpy(float)
    route = {
        "target_headway_s": float(model.scenario.headway),
        "headway_cv_mean": _num(float(np.mean(cvs))) if cvs else None,
        "headway_cv_last_stop": per_stop[-1]["headway_cv"],
        "bunching_events": int(sum(s["bunching_events"] for s in per_stop)),
        "bunching_share": _share(np.concatenate([
            all_h[m] < _BUNCHING_FRACTION * per_stop[m]["target_headway_s"] for m in range(model.n_stops)])),
        "awt_s": _num(awt),
        "swt_s": _num(swt),
        "ewt_s": _num(awt - swt),
        "mean_wait_s": _num(float(observed.mean())) if observed.size else None,
        "never_picked_up": int(np.count_nonzero(~boarded)),
        "mean_wait_incl_unserved_s": _num(float(waits.mean())) if waits.size else None,
        "excess_wait_s": _num(float(observed.mean()) - swt) if observed.size else None,
        "scheduled_departures": int(dev.size),
        "on_time_share": _share((dev >= -EARLY_LIMIT_S) & (dev <= LATE_LIMIT_S)),
        "early_share": _share(dev < -EARLY_LIMIT_S),
        "late_share": _share(dev > LATE_LIMIT_S),
        "holding_s": int(street["holding_s"].sum()),
        "holding_per_visit_s": _num(float(street["holding_s"].mean())) if len(street) else None,
        "load_mean": _num(float(loads.mean())) if loads.size else None,
        "load_max": int(loads.max()) if loads.size else None,
        "left_behind": int(np.count_nonzero(left)),
        "left_behind_departures": int(deps["left_behind"].sum()),
        "passenger_seconds": float(stops["waiting"].sum()) if len(stops) else 0.0,
        "share_waited_over_5_min": _share(waits > 300.0),
        "share_waited_over_10_min": _share(waits > 600.0),
    }
    return {"route": route, "stops": per_stop, "buses": buses}
