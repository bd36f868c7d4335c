"""Run a policy on a plant, second by second, and record everything that happened."""

from __future__ import annotations

import gc
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from safestop.errors import ConfigError
from safestop.model.events import Alighted, Arrived, Boarded, Departed, Event, PassengersArrived
from safestop.model.plant import DWELL, GARAGE, MOVE, PlantModel, PlantState
from safestop.model.randomness import check_seed
from safestop.plants.builtin import BuiltinPlant, Plant
from safestop.policies.base import Policy
from safestop.sim.realtime_gc import DecisionGC
from safestop.sim.results import RunResult

__all__ = ["BuiltinPlant", "Plant", "simulate"]

# The trajectory's columns and their types, in table order (loop_position_m is derived at the end).
_TRAJECTORY: dict[str, type] = {
    "t_s": np.int64, "bus": np.int64, "trip": np.int64, "position_m": np.float64, "speed_ratio": np.float64,
    "speed_mps": np.float64, "desired_position_m": np.float64, "stop": np.int64, "onboard": np.int64,
    "decision_ms": np.float64,
}


@dataclass
class _Visit:
    """One stop visit of a bus, open from its arrival to its departure."""

    bus: int
    ordinal: int
    stop: int
    arrival_s: int
    boarded: int = 0
    alighted: int = 0
    departure_s: int = -1
    left_behind: int = 0
    boarding_time_s: int = 0  # boarding times per rider: the seconds the visit's boardings took


class _Recorder:
    """Turns states, decisions and events into the run's tables."""

    def __init__(self, model: PlantModel, duration_s: int, initial: PlantState) -> None:
        self.model = model
        # Python lists made into arrays once at the end: appending is several times cheaper than
        # writing array elements one at a time, and gives the same values.
        self.traj: dict[str, list[Any]] = {name: [] for name in _TRAJECTORY}
        self.waiting = np.zeros((duration_s, model.n_stops), np.int64)
        self.cost = np.zeros(duration_s)
        # passenger ledger: first come first served at stops, first in first out on buses
        self.p_stop: list[int] = []
        self.p_arr: list[int] = []
        self.p_board: list[int] = []
        self.p_bus: list[int] = []
        self.p_alight_stop: list[int] = []
        self.p_alight: list[int] = []
        self.stop_fifo: list[deque[int]] = [deque() for _ in range(model.n_stops)]
        self.bus_fifo: list[deque[int]] = [deque() for _ in range(model.n_buses)]
        # With an origin-destination table a bus lets off its riders bound for the stop, not its
        # first boarders: each bus's riders by destination, first in first out within one.
        self.bus_to: list[list[deque[int]]] | None = (
            [[deque() for _ in range(model.n_stops)] for _ in range(model.n_buses)] if model.od else None)
        self.visits: dict[int, _Visit] = {}  # open stop visit per bus
        self.departures: list[_Visit] = []
        for m, q in enumerate(initial.queues):
            self._new_pax(m, 0, q)
        for bus in initial.buses:
            if bus.mode == DWELL:
                self.visits[bus.index] = _Visit(bus.index, 0, 0, 0)

    def _new_pax(self, stop: int, t: int, n: int) -> None:
        for _ in range(n):
            self.stop_fifo[stop].append(len(self.p_stop))
            self.p_stop.append(stop)
            self.p_arr.append(t)
            self.p_board.append(-1)
            self.p_bus.append(-1)
            self.p_alight_stop.append(-1)
            self.p_alight.append(-1)

    def record(self, state: PlantState, levels: list[int], decision_ms: float) -> None:
        t = state.t_s
        model = self.model
        self.waiting[t] = state.queues
        t_col, bus_col, trip_col, position, speed_ratio, speed_mps, desired, stop, onboard, ms = (
            self.traj[name] for name in _TRAJECTORY)
        for bus, level in zip(state.buses, levels, strict=True):
            if bus.mode == GARAGE:
                continue
            trip = model.timetable.trip_of(bus.index, bus.ordinal)
            t_col.append(t)
            bus_col.append(bus.index)
            trip_col.append(-1 if trip is None else trip)
            position.append(bus.position_m)
            u = level * model.lam if bus.mode == MOVE or level else 0.0
            speed_ratio.append(u)
            # a departing bus moves onto the next segment, at that segment's speed (a call only then)
            speed_mps.append(u * model.segment_mps(bus, bus.stop) if u and bus.mode == DWELL else u * bus.traffic_mps)
            desired.append(model.desired_position(bus.index, t))
            stop.append(bus.stop if bus.mode == DWELL else -1)
            onboard.append(bus.onboard)
            ms.append(decision_ms)

    def events(self, events: list[Event], state: PlantState) -> None:
        for ev in events:
            if isinstance(ev, PassengersArrived):
                self._new_pax(ev.stop, ev.t_s, ev.n)
            elif isinstance(ev, Boarded):
                stop_fifo, bus_fifo = self.stop_fifo[ev.stop], self.bus_fifo[ev.bus]
                for i in range(ev.n):
                    pid = stop_fifo.popleft()
                    self.p_board[pid] = ev.t_s + 1
                    self.p_bus[pid] = ev.bus
                    if self.bus_to is None:
                        bus_fifo.append(pid)
                    else:
                        self.bus_to[ev.bus][ev.destinations[i]].append(pid)
                visit = self.visits[ev.bus]
                visit.boarded += ev.n
                visit.boarding_time_s += ev.boarding_time_s
            elif isinstance(ev, Alighted):
                if self.bus_to is None:
                    bus_fifo = self.bus_fifo[ev.bus]
                elif ev.stop == 0:  # the depot empties the bus
                    bus_fifo = deque(sorted(pid for riders in self.bus_to[ev.bus] for pid in riders))
                    for riders in self.bus_to[ev.bus]:
                        riders.clear()
                else:
                    bus_fifo = self.bus_to[ev.bus][ev.stop]
                for _ in range(ev.n):
                    pid = bus_fifo.popleft()
                    self.p_alight[pid] = ev.t_s + 1
                    self.p_alight_stop[pid] = ev.stop
                self.visits[ev.bus].alighted += ev.n
            elif isinstance(ev, Arrived):
                self.visits[ev.bus] = _Visit(ev.bus, state.buses[ev.bus].ordinal, ev.stop, ev.t_s)
            elif isinstance(ev, Departed):
                if self.bus_to is not None and ev.stop and self.bus_to[ev.bus][ev.stop]:
                    # riders the forced departure did not let off alight at the next stop (rules.od_depart;
                    # at the depot the riders bound for it are the next trip's, who ride the whole loop)
                    by_stop = self.bus_to[ev.bus]
                    nxt = (ev.stop + 1) % self.model.n_stops
                    by_stop[nxt] = deque(sorted((*by_stop[nxt], *by_stop[ev.stop])))
                    by_stop[ev.stop].clear()
                visit = self.visits.pop(ev.bus)
                visit.departure_s, visit.left_behind = ev.t_s, ev.left_behind
                self.departures.append(visit)

    def finish(self, state: PlantState, duration_s: int) -> dict[str, pd.DataFrame]:
        self.departures.extend(self.visits.values())  # visits still open at the end
        tt = self.model.timetable
        tr: dict[str, np.ndarray] = {name: np.asarray(self.traj[name], dtype) for name, dtype in _TRAJECTORY.items()}
        traj = pd.DataFrame(tr)
        traj.insert(4, "loop_position_m", np.mod(traj["position_m"].to_numpy(), self.model.loop_m))
        traj["stop"] = _nullable(tr["stop"])
        traj = traj.sort_values(["t_s", "bus"], kind="stable").reset_index(drop=True)
        pax = pd.DataFrame({
            "passenger_id": np.arange(len(self.p_stop), dtype=np.int64),
            "stop": np.asarray(self.p_stop, np.int64),
            "arrival_s": np.asarray(self.p_arr, np.int64),
            "board_s": _nullable(self.p_board),
            "bus": _nullable(self.p_bus),
            "alight_stop": _nullable(self.p_alight_stop),
            "alight_s": _nullable(self.p_alight),
        })
        n_stops = self.model.n_stops
        stops = pd.DataFrame({
            "t_s": np.repeat(np.arange(duration_s, dtype=np.int64), n_stops),
            "stop": np.tile(np.arange(n_stops, dtype=np.int64), duration_s),
            "waiting": self.waiting.reshape(-1),
        })
        rows: list[tuple[int, ...]] = []
        for v in self.departures:
            trip = tt.trip_of(v.bus, v.ordinal)
            stop = v.stop
            sa, sd = (int(tt.arrival_s[trip, stop]), int(tt.departure_s[trip, stop])) if trip is not None else (-1, -1)
            rows.append((v.bus, -1 if trip is None else trip, stop, sa, v.arrival_s, sd, v.departure_s, v.boarded,
                         v.alighted, v.left_behind, v.boarding_time_s))
        columns = ["bus", "trip", "stop", "scheduled_arrival_s", "arrival_s", "scheduled_departure_s",
                   "departure_s", "boarded", "alighted", "left_behind"]
        if self.model.board_time is None:  # the rate rule times no boarding: the table as it always was
            rows = [row[:-1] for row in rows]
        else:
            columns.append("boarding_time_s")
        deps = pd.DataFrame(rows, columns=columns)
        for col in columns:
            deps[col] = deps[col].astype(np.int64)
        for col in ("trip", "scheduled_arrival_s", "scheduled_departure_s", "departure_s"):
            deps[col] = _nullable(deps[col].to_numpy())
        deps = deps.sort_values(["bus", "arrival_s", "stop"], kind="stable").reset_index(drop=True)
        return {"trajectory": traj, "passengers": pax, "stops": stops, "departures": deps}


def _nullable(values: list[int] | np.ndarray) -> pd.Series:
    """Integers with -1 meaning 'none' as a nullable Int64 column."""
    arr = np.asarray(values, np.int64)
    return pd.Series(arr, dtype="Int64").mask(arr < 0)


def simulate(
    policy: Policy,
    plant: Plant,
    *,
    seed: int,
    duration_s: int | None = None,
    record_timing: bool = True,
    progress: Callable[[int], None] | None = None,
) -> RunResult:
    """Run ``policy`` on ``plant`` (and so on the plant's scenario) for ``duration_s`` seconds.

    ``duration_s`` defaults to the scenario's service span. ``progress`` is called with the
    number of seconds done every 100 simulated seconds. The plant is closed at the end.
    """
    check_seed(seed)
    model = plant.model
    duration = model.scenario.timetable.service_span_s if duration_s is None else duration_s
    if isinstance(duration, bool) or not isinstance(duration, int) or duration < 1:
        raise ConfigError(f"must be a positive number of seconds, got {duration!r}", field="duration_s")
    from safestop.model.limits import check_run_fits

    # before the first array of the run: the policy's look-ahead extends the timetable lookup
    check_run_fits(model.scenario, duration, horizon_s=policy.horizon_s or 0)
    state, _ = plant.reset(seed=seed)
    policy.reset(model)
    recorder = _Recorder(model, duration, state)
    clock = time.perf_counter
    # No garbage collection inside a decision: the heap is frozen after the policy's warm-up (its
    # reset) and the collector's work runs between seconds instead (safestop.sim.realtime_gc).
    with DecisionGC() as collector:
        due, allocations = collector.due_after, gc.get_count
        try:
            for t in range(duration):
                start = clock()
                levels = policy.decide(state)
                elapsed_ms = (clock() - start) * 1e3 if record_timing else 0.0
                recorder.record(state, levels, elapsed_ms)
                state, cost, info = plant.step(levels)
                recorder.cost[t] = cost
                recorder.events(info.events, state)
                if allocations()[0] >= due:
                    collector.between_ticks()
                if progress is not None and (t + 1) % 100 == 0:
                    progress(t + 1)
        finally:
            plant.close()
    tables = recorder.finish(state, duration)
    return RunResult.from_tables(model, policy.describe(), seed, duration, plant.name, tables, recorder.cost)
