"""Long horizons and the whole trip: the same program with the passenger process aggregated.

Past ``controller.exact_limit_s`` seconds the exact state (the queue and riders of every stop the
bus may reach, branching at every batch and alighting draw) grows too large to solve every second.
This solver keeps the program over (second, lattice position, level) for the moving bus exactly as
the exact solver has it, and replaces what is random by its expectation (certainty equivalence):

* the queue found on arriving at a stop by its exact distribution (the dwell's value is the
  expectation over it: the departure rule is not smooth in the queue), the batches during the dwell
  by their mean, so from the arrival the queue is a real number (a fluid) that boards at the door
  rate; a queue is "empty" below 1e-9;
* the alighting draw by its mean (with alighting shares, the stop's share of the riders on board)
  capped by the riders on board; with an origin-destination table the riders on board bound for
  the stop, as observed (riders who board within the horizon are not counted); the riders on board at later
  stops by their number now (only the door time and the capacity depend on them);
* with boarding times per rider (``boarding.board_time_s``) the boarding door by the rate rule at
  the mean rate ``1 / E[s]`` (``PlantModel.board_rate``), the long-run rate of a door serving one
  rider after another;
* the dwell by the plant's departure rule applied to that fluid (in headway mode: the bus leaves as
  soon as it may);
* a stop is served once within the horizon (a horizon past one round trip sees it unserved again).

The route is cut into segments, one per stop ahead; each segment's grid is swept backward once
(:func:`safestop.control.kernels.segment_sweep`), the value of arriving at a stop at each second
coming from the fluid dwell there and the value of leaving it from the next segment's sweep.
docs/controller.md measures what the aggregation costs against the exact solver.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from safestop.control.dp import Plan, entry_lattice, exogenous_cost
from safestop.control.kernels import DwellParams, Lattice, fluid_arrivals, segment_sweep
from safestop.model import rules
from safestop.model.plant import DWELL, MOVE, BusState, PlantModel, PlantState

__all__ = ["solve_long", "solve_trip", "trip_horizon_s"]

_TAIL = 1e-6  # arrival-queue outcomes less likely than this are dropped (docs/controller.md)


@dataclass
class _Segment:
    base_m: float  # cumulative position where the segment starts (lattice point)
    stop: int  # the stop it ends at
    ordinal: int  # the bus's trip count while on it
    dist0_m: float  # from the base to the stop's zone
    r_star: int  # lattice steps from the base to the first point inside the zone
    earliest_arrival: int  # seconds from now
    step_m: float  # the lattice step on it: lam times the segment's metres a second at level 1


def trip_horizon_s(model: PlantModel, state: PlantState, bus_index: int) -> int:
    """The upper-level observer's horizon: seconds until the bus is back at the depot.

    The larger of the timetable's remaining time on this trip and what the route takes at the
    traffic factor (level 1: ``c`` m/s) plus the scheduled dwells still ahead; 1 s to
    :data:`safestop.model.rules.MAX_HORIZON_S`.
    """
    bus = state.buses[bus_index]
    tt = model.timetable
    ordinal = bus.ordinal
    trip = tt.trip_of(bus.index, ordinal)
    if trip is None:
        return 1
    end_s = int(tt.end_s[trip])
    remaining_m = (ordinal + 1) * model.loop_m - bus.position_m
    if bus.mode == MOVE:
        ahead = range(bus.stop, model.n_stops) if bus.stop else range(0)
    else:
        ahead = range(bus.stop + 1, model.n_stops)
    dwells = sum(model.scenario.route.stops[m].dwell_s for m in ahead)
    if model.segment_speeds is None:
        observed = remaining_m / max(bus.traffic_mps, 1e-6) + dwells
    else:
        observed = _level1_time_s(model, bus) + dwells
    return int(min(rules.MAX_HORIZON_S, max(1, end_s - state.t_s, math.ceil(observed))))


def _level1_time_s(model: PlantModel, bus: BusState) -> float:
    """Seconds at level 1 from the bus to the depot, each segment at its own speed (c_s * f[h])."""
    ends = [*model.theta[1:], model.loop_m]  # where segment s ends, within the loop
    base = bus.ordinal * model.loop_m
    if bus.mode == MOVE:
        first = (bus.stop - 1) % model.n_stops
        end_m = base + ends[first]
        seconds = max(end_m - bus.position_m, 0.0) / max(bus.traffic_mps, 1e-6)
        if bus.stop == 0:
            return seconds
    else:
        first, seconds = bus.stop - 1, 0.0
    for seg in range(first + 1, model.n_stops):
        seconds += (ends[seg] - model.theta[seg]) / max(model.segment_mps(bus, seg), 1e-6)
    return seconds


def solve_trip(model: PlantModel, state: PlantState, bus: int, *, terminal: Literal["zero", "schedule"] = "zero",
               terminal_window_s: int = 60) -> Plan:
    """Solve over the rest of the round trip (:func:`trip_horizon_s`), tracking the timetable's pd."""
    return solve_long(model, state, bus, trip_horizon_s(model, state, bus), terminal=terminal,
                      terminal_window_s=terminal_window_s)


def solve_long(model: PlantModel, state: PlantState, bus_index: int, horizon_s: int, *,
               terminal: Literal["zero", "schedule"] = "zero", terminal_window_s: int = 60,
               desired_m: Sequence[float] | None = None) -> Plan:
    """The aggregated program over ``horizon_s`` seconds for one bus.

    ``desired_m`` is the desired position at seconds ``t, ..., t + horizon_s`` (the timetable's
    ``pd`` by default), as :class:`~safestop.control.dp.LookaheadProblem` has it.
    """
    bus = state.buses[bus_index]
    options = model.feasible_levels(state, bus)
    if len(options) == 1:
        return Plan(options[0], float("nan"), True, horizon_s, 0, {options[0]: float("nan")})
    n_sec = horizon_s
    t0 = state.t_s
    track = desired_m if desired_m is not None else model.desired_track(bus.index, t0, n_sec)
    pd = np.array(track, dtype=float)
    weight = model.a2 * terminal_window_s if terminal == "schedule" else 0.0
    sc = np.array(model.speed_cost, dtype=float)
    exo = exogenous_cost(model, state, n_sec)
    if bus.mode == DWELL:
        # Headway mode, free to leave: compare leaving now with leaving one second later.
        base = bus.position_m
        segs = _segments(model, state, bus_index, base, bus.stop + 1, n_sec, start=1)
        depart = _sweep(model, state, bus_index, segs, pd, sc, weight, n_sec)
        stop_cost = model.a3 * sc[1] if bus.stop else 0.0
        leave = model.a2 * (pd[0] - base) + stop_cost + depart[1]
        hold_cost = model.a3 * sc[0] if bus.stop else 0.0
        hold = model.a2 * (pd[0] - base) + hold_cost + model.a2 * (pd[1] - base) + stop_cost + depart[2]
        total = {0: hold + exo, 1: leave + exo}
        best = min(total, key=lambda lv: (total[lv], lv))
        return Plan(best, total[best], True, n_sec, n_sec * len(segs), total)
    segs = _segments(model, state, bus_index, bus.position_m, bus.stop, n_sec, start=0)
    first = _sweep(model, state, bus_index, segs, pd, sc, weight, n_sec, want_first=True)
    q = {lv: model.a2 * (pd[0] - bus.position_m) + model.a3 * sc[lv] + first[lv] + exo for lv in options}
    best = min(q, key=lambda lv: (q[lv], lv))
    return Plan(best, q[best], bool(np.isfinite(q[best])), n_sec, n_sec * sum(s.r_star for s in segs), q)


def _segments(model: PlantModel, state: PlantState, bus_index: int, base_m: float, stop: int, n_sec: int,
              start: int) -> list[_Segment]:
    """The stops ahead that the bus may reach within the horizon, plus the one after them.

    Each segment has its own lattice step: the bus's observed ``traffic_mps`` on the segment it
    is on (``start=0``), and ``c_s * f[h]`` (:meth:`PlantModel.segment_mps`) on every segment it
    departs onto; with one speed for the loop every step is the bus's ``traffic_mps``.
    """
    bus = state.buses[bus_index]
    n = model.n_levels
    stop %= model.n_stops
    ordinal = bus.ordinal
    earliest = start
    segs: list[_Segment] = []
    for idx in range(2 * model.n_stops):
        c = bus.traffic_mps if idx == start == 0 else model.segment_mps(bus, (stop - 1) % model.n_stops)
        step = model.lam * c
        zone = rules.zone_start_m(ordinal, stop, model.theta[stop], model.loop_m, model.delta)
        dist0 = zone - base_m
        r_star = entry_lattice(dist0, step)
        arrive = earliest + math.ceil(r_star / n)
        segs.append(_Segment(base_m, stop, ordinal, dist0, r_star, arrive, step))
        if arrive >= n_sec:
            break
        at_ordinal = ordinal + 1 if stop == 0 else ordinal
        sched = model.timetable.scheduled(bus.index, at_ordinal, stop)
        if sched is None:
            break
        leave = arrive + 1
        if model.schedule_mode or stop == 0:
            leave = max(leave, sched[1] - state.t_s)
        earliest = leave + 1
        base_m = base_m + r_star * step
        ordinal = at_ordinal
        stop = (stop + 1) % model.n_stops
    return segs


def _sweep(model: PlantModel, state: PlantState, bus_index: int, segs: list[_Segment], pd: np.ndarray,
           sc: np.ndarray, weight: float, n_sec: int, want_first: bool = False) -> np.ndarray:
    """Sweep the segments from the last back; return ``first`` of segment 0 or its ``depart`` table."""
    bus = state.buses[bus_index]
    t0 = state.t_s
    n = model.n_levels
    ali = model.scenario.alighting
    alight_mean = ali.distribution().mean
    depart_next = np.full(n_sec + 1, np.inf)
    first = np.full(n + 1, np.inf)
    depart = depart_next
    for idx in range(len(segs) - 1, -1, -1):
        seg = segs[idx]
        step = seg.step_m
        stop_m = seg.base_m + seg.r_star * step
        arrival = np.full(n_sec, np.inf)
        if seg.earliest_arrival < n_sec:
            at_ordinal = seg.ordinal + 1 if seg.stop == 0 else seg.ordinal
            sched = model.timetable.scheduled(bus.index, at_ordinal, seg.stop)
            arrivals = np.zeros(n_sec + 1)
            for j in range(1, n_sec + 1):
                if (t0 + j) % model.period == 0:
                    arrivals[j] = model.batch_distribution(seg.stop, t0 + j).mean
            queue_values, queue_probs = _arrival_queues(model, t0, n_sec, seg.stop, state.queues[seg.stop])
            if model.od:  # the riders on board bound for the stop, as observed (riders boarding later: none)
                onboard, known, _ = rules.od_arrival(seg.stop, float(bus.onboard), bus.onboard_to)
                to_alight = float(known)
            else:
                drawn = rules.expected_alighting(float(bus.onboard), ali.share_at(seg.stop), alight_mean)
                onboard, to_alight = rules.riders_at_arrival(seg.stop, float(bus.onboard), drawn)
            pd_rel = pd - stop_m
            dwell = DwellParams(
                board_rate=float(model.board_rate), alight_rate=float(model.alight_rate),
                capacity=float(model.capacity), can_board=sched is not None,
                onboard=float(onboard), to_alight=float(to_alight),
                sched_arrival_s=int(sched[0] - t0) if sched is not None else 0,
                sched_departure_s=int(sched[1] - t0) if sched is not None else 0,
                timetable_rule=model.schedule_mode or seg.stop == 0,
                extra_dwell_s=int(model.extra_dwell), max_hold_s=int(model.max_hold),
                max_late_dwell_s=int(model.max_late_dwell),
                late_from_s=int(model.late_from),
                a1=float(model.a1), a2=float(model.a2),
                dwell_speed_cost=float(model.a3 * sc[0]) if seg.stop else 0.0,
                arrival_speed_cost=float(model.a3 * sc[0]),
            )
            leave_cost = model.a3 * sc[1] if seg.stop else 0.0
            # Every level moves at least one lattice step a second, so the bus on its first segment is in
            # the zone by second r_star: later arrivals cannot happen and are not valued.
            last = seg.r_star if idx == 0 and want_first else n_sec - 1
            fluid_arrivals(n_sec, max(1, seg.earliest_arrival), last, pd_rel, queue_values, queue_probs, arrivals,
                           dwell, leave_cost, weight, depart_next, arrival)
        grid = Lattice(seg.dist0_m, step, n, seg.r_star, pd - seg.base_m, model.a2, model.a3, sc)
        first, depart = segment_sweep(n_sec, grid, arrival, weight,
                                      max(1, seg.earliest_arrival - math.ceil(seg.r_star / n)),
                                      idx == 0 and want_first)
        depart_next = depart
    return first if want_first else depart


def _arrival_queues(model: PlantModel, t0: int, n_sec: int, stop: int, queue0: int) -> tuple[np.ndarray, np.ndarray]:
    """The distribution of the queue at ``stop`` at each second ``j`` of the horizon, nobody boarding.

    Row ``j`` of the two tables holds the values and probabilities (zero-padded) of the observed
    queue plus the batches of seconds ``1 .. j`` (the batch of second ``j`` included, as in the
    state at the start of that second), from the batches' exact distributions; outcomes less likely
    than ``_TAIL`` at either end are dropped as each batch is added.
    """
    pmf, low = np.ones(1), int(queue0)
    rows: list[tuple[int, np.ndarray, int]] = [(0, pmf, low)]  # (first second, pmf, lowest value)
    for j in range(1, n_sec + 1):
        if (t0 + j) % model.period:
            continue
        batch = model.batch_distribution(stop, t0 + j)
        dense = np.zeros(int(batch.values[-1]) - int(batch.values[0]) + 1)
        dense[batch.values - batch.values[0]] = batch.probs
        pmf, low = np.convolve(pmf, dense), low + int(batch.values[0])
        keep = np.flatnonzero(pmf >= _TAIL)
        pmf, low = pmf[keep[0]:keep[-1] + 1], low + int(keep[0])
        pmf = pmf / pmf.sum()
        rows.append((j, pmf, low))
    width = max(len(r[1]) for r in rows)
    values = np.zeros((n_sec + 1, width))
    probs = np.zeros((n_sec + 1, width))
    for i, (j, row, lo) in enumerate(rows):
        until = rows[i + 1][0] if i + 1 < len(rows) else n_sec + 1
        values[j:until, :len(row)] = np.arange(lo, lo + len(row), dtype=float)
        probs[j:until, :len(row)] = row
    return values, probs
