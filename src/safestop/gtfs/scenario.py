"""The scenario an imported route becomes: values from the feed, and documented assumptions.

:class:`Assumptions` holds what a scenario needs and GTFS does not give (stop-zone size, speed
grid, demand, doors, capacity, the extra dwell an on-time bus may take); every one is marked
``assumed`` in the written file (:func:`mark_assumed`) so that a user knows what to edit.
"""

from __future__ import annotations

import datetime as dt
import math
import re
from dataclasses import dataclass

import numpy as np

from safestop.errors import Remark
from safestop.gtfs.demand import (
    DEFAULT_PEAK_LOAD_SHARE,
    FULL_PROBABILITY,
    DemandTable,
    default_rate_per_h,
    load_profile,
    shares_from_counts,
)
from safestop.gtfs.feed import Feed, GtfsError, Pattern, TripTimes, format_clock
from safestop.gtfs.geometry import StopDistances
from safestop.model.scenario import AlightingConfig

__all__ = [
    "IMPLAUSIBLE_SPEED_MPS",
    "Assumptions",
    "TripSchedule",
    "assumed_notes",
    "iso_date",
    "mark_assumed",
    "scenario_data",
    "SpreadRun",
    "median_running_s",
    "segment_speeds",
    "spread_zero_runs",
]

TripSchedule = tuple[list[int], list[int], int]
"""A trip's arrivals and departures at the scenario's stops and its end, seconds after midnight."""


@dataclass(frozen=True)
class Assumptions:
    """What a scenario needs and GTFS does not say: safestop's defaults, marked assumed in the file."""

    zone_half_width_m: float = 7.5
    """A 15 m stop zone: one 12 m bus and a margin (the paper's is 10 m)."""
    level_step: float = 0.5
    """The paper's speed step: levels 0, 0.5, 1, ... times the traffic factor."""
    max_level: float | None = None
    """None: the smallest multiple of the step from 2 (the paper's) to 4 whose top speed is 1.2 times
    the fastest segment the schedule times over at least 2 minutes (see :func:`top_level`)."""
    passengers_per_headway: float | None = None
    """Mean passengers arriving at a stop between two buses (Poisson, batches every 60 s); None: the
    number that loads a bus to ``peak_load_share`` of its capacity at its busiest stop."""
    peak_load_share: float = DEFAULT_PEAK_LOAD_SHARE
    """The default demand's expected load leaving the busiest stop, as a share of the capacity."""
    capacity: int = 100
    board_rate_pps: float = 0.5
    alight_rate_pps: float = 0.5
    extra_dwell_s: int = 60
    """GTFS gives most stops no dwell and times to the minute: a bus still within its scheduled
    minute may wait past departure for its queue."""
    late_from_s: int = 0
    """``operations.late_from_s``: a bus that stops after its scheduled departure serves its doors
    (docs/model.md), so that stopping later inside the scheduled minute never leaves it fewer seconds
    of doors (SPEC.md's rule, ``extra_dwell_s``, gave a bus stopping 59 s late one second)."""


def _median_int(values: list[int] | np.ndarray) -> int:
    return int(round(float(np.median(values))))


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-") or "gtfs"


MIN_TOP_LEVEL, MAX_TOP_LEVEL = 2.0, 4.0
SPEED_MARGIN = 1.2
"""Top speed over the fastest scheduled segment speed: room to accelerate and brake at one step a second."""
TIMED_RUN_S = 120
"""Segments timed over less than this are left out of the top speed: to-the-minute times make them noise."""
IMPLAUSIBLE_SPEED_MPS = 30.0
"""A bus in city service does not reach 108 km/h: a top speed above this points at wrong distances or times."""


POOLED_RUN_S = 60
"""Segments timed under this share the pace of the segments after them (see :func:`segment_speeds`)."""


def scheduled_paces(gaps_m: list[float], runs_s: list[int]) -> tuple[list[float], int]:
    """Each segment's scheduled pace, m/s: its length over its median scheduled run, short runs pooled.

    GTFS times to the minute make a short run noise (0 s where both stops fall in one minute), so a
    segment timed under :data:`POOLED_RUN_S` is pooled with the segments after it until the pool is
    timed at least that long (the last pool, if still short, joins the one before), and every
    segment of a pool gets the pool's length over its time (``inf`` for a pool timed 0 s). Returns
    the paces and how many segments were pooled.
    """
    pools: list[list[int]] = []
    current: list[int] = []
    for m in range(len(runs_s)):
        current.append(m)
        if sum(max(runs_s[k], 0) for k in current) >= POOLED_RUN_S:
            pools.append(current)
            current = []
    if current:
        if pools and sum(max(runs_s[k], 0) for k in current) < POOLED_RUN_S:
            pools[-1] += current
        else:
            pools.append(current)
    paces = [0.0] * len(runs_s)
    pooled = 0
    for pool in pools:
        run = sum(max(runs_s[k], 0) for k in pool)
        pace = sum(gaps_m[k] for k in pool) / run if run > 0 else math.inf
        if len(pool) > 1:
            pooled += len(pool)
        for k in pool:
            paces[k] = pace
    return paces, pooled


def segment_speeds(gaps_m: list[float], runs_s: list[int], max_mps: float) -> tuple[list[float], int]:
    """Each segment's speed at level 1 (``route.segment_speeds_mps``): its scheduled pace, capped.

    The pace is :func:`scheduled_paces`' (short runs pooled); speeds are capped at ``max_mps`` (one
    level step must fit a stop zone). Returns the speeds, rounded to mm/s, and how many segments were
    pooled.
    """
    paces, pooled = scheduled_paces(gaps_m, runs_s)
    return [round(min(p, max_mps), 3) for p in paces], pooled


def median_running_s(times: list[TripSchedule]) -> float:
    """The trips' median scheduled running time: first departure to end, less the dwell at the later stops."""
    return float(np.median([end - dep[0] - sum(d - a_ for a_, d in zip(arr[1:], dep[1:], strict=True))
                            for arr, dep, end in times]))


@dataclass(frozen=True)
class SpreadRun:
    """A run the schedule times 0 s that the route's pace cannot cover in time, spread (:func:`spread_zero_runs`)."""

    stop: int
    """The stop (scenario stop index) the run leaves."""
    gap_m: float
    needed_s: float
    """The run at the pattern's median pace."""
    until: int
    """The first stop after it whose time the feed gives later than the stop's departure (n: the trip's end)."""
    spread_s: int
    """The time from the stop's departure to that stop, spread by distance over the stops before it (first trip)."""
    trips: list[str]
    """The trips whose times were spread."""


def spread_zero_runs(times: list[TripSchedule], positions_m: list[float], loop_m: float, late_s: float,
                     labels: list[str]) -> tuple[list[TripSchedule], list[SpreadRun]]:
    """Spread the time of every implausible 0 s run over the stops that share its time.

    GTFS times are often to the minute, and a feed may give a stop the previous stop's own time
    for a run no bus drives in the minute (AtB 2940: 1,018 m in 0 s out of the far terminal, 1,507 m
    inside its inbound trip). A bus that leaves the previous stop on time is then late there, on
    every trip. Such a run is implausible when the pattern's median pace (loop length over
    :func:`median_running_s`) needs more than ``late_s`` for it (the extra dwell: how late a bus may
    be and still count as on time); a shorter one is the minute's rounding and is left as the feed
    gives it. For such a run the stops that share the departure time are given times by distance up
    to the first stop the feed times later (as GTFS consumers interpolate stops that share a time);
    a later departure the feed gives one of them is kept. The stops are taken in order, so a run
    already spread is not looked at again. Returns the trips' times and each spread run (one entry
    a segment, in stop order).
    """
    pace = loop_m / median_running_s(times) if times else 0.0
    n = len(positions_m)
    where = [*positions_m, loop_m]
    out: list[TripSchedule] = []
    found: dict[int, SpreadRun] = {}
    for (arr, dep, end), label in zip(times, labels, strict=True):
        arr, dep = list(arr), list(dep)
        for k in range(n):
            run = (arr[k + 1] if k + 1 < n else end) - dep[k]
            gap = where[k + 1] - where[k]
            if run > 0 or pace <= 0 or gap / pace - run <= late_s:
                continue
            j = next((i for i in range(k + 2, n + 1) if (arr[i] if i < n else end) > dep[k]), None)
            if j is None:
                continue
            total = (arr[j] if j < n else end) - dep[k]
            for i in range(k + 1, j):
                t = max(dep[k] + int(round(total * (where[i] - where[k]) / (where[j] - where[k]))), dep[i - 1])
                arr[i], dep[i] = t, max(t, dep[i])
            if k in found:
                found[k].trips.append(label)
            else:
                found[k] = SpreadRun(k, gap, gap / pace, j, total, [label])
        out.append((arr, dep, end))
    return out, [found[k] for k in sorted(found)]


def top_level(gaps_m: list[float], runs_s: list[int], factor_mps: float | list[float], level_step: float) -> float:
    """Pick the top speed level: enough for the schedule's fastest well-timed segment, from 2 to 4.

    ``factor_mps`` is the speed at level 1: one for the loop, or one per segment.
    """
    factors = factor_mps if isinstance(factor_mps, list) else [factor_mps] * len(gaps_m)
    timed = [g / r / c for g, r, c in zip(gaps_m, runs_s, factors, strict=True) if r >= TIMED_RUN_S]
    need = SPEED_MARGIN * max(timed) if timed else 0.0
    level = math.ceil(need / level_step - 1e-9) * level_step
    return min(max(level, MIN_TOP_LEVEL), MAX_TOP_LEVEL)


def cruise_weight_a3(level_step: float, max_level: float, factor_mps: float, horizon_s: int = 5,
                     a2: float = 0.1) -> float:
    """The speed weight ``a3`` with which the controller cruises at the top of its speed range.

    Choosing one level more at the first second of an ``N``-second horizon gains
    ``R = a2 * lam * c * (N - 1)`` of the position term and costs ``a3`` times the rise of the speed
    term ``s(u) = (u - 1)^2 + (u - (U - lam))^2``. The bus climbs to ``U - lam`` (the top of ``ud``,
    where real timetables often need it) but not to ``U`` when ``a3 * ds_in < R < a3 * ds_out``, with
    ``ds_in = s(U - lam) - s(U - 2 lam)`` and ``ds_out = s(U) - s(U - lam)``: ``a3`` is taken at their
    geometric middle, ``R / sqrt(ds_in * ds_out)``; with ``ds_in = 0`` (``U = 2 lam + 1``, the paper's
    grid) twice the least ``R / ds_out``. On the paper's scenario this gives 2.0 (its default is 2.5).
    """
    top, lam = max_level, level_step

    def s(u: float) -> float:
        return (u - 1.0) ** 2 + (u - (top - lam)) ** 2

    reward = a2 * lam * factor_mps * (horizon_s - 1)
    ds_in, ds_out = s(top - lam) - s(top - 2 * lam), s(top) - s(top - lam)
    a3 = 2.0 * reward / ds_out if ds_in <= 1e-12 else reward / math.sqrt(ds_in * ds_out)
    return round(a3, 3)


def too_fast_segments(gaps_m: list[float], runs_s: list[int], top_mps: float | list[float]) -> list[int]:
    """Segments the schedule times faster than the top speed (one, or one per segment; 0 s runs included)."""
    tops = top_mps if isinstance(top_mps, list) else [top_mps] * len(gaps_m)
    return [m for m, (g, r, top) in enumerate(zip(gaps_m, runs_s, tops, strict=True)) if r <= 0 or g / r > top]


def iso_date(day: str) -> str:
    """YYYYMMDD as YYYY-MM-DD."""
    return f"{day[:4]}-{day[4:6]}-{day[6:]}"


def scenario_data(fd: Feed, route_id: str, label: str, day: str, pat: Pattern, kept: list[int],
                  positions: np.ndarray, dist: StopDistances, trips: list[TripTimes],
                  times: list[TripSchedule], origin: int, buses: int,
                  trip_bus: list[int], a: Assumptions,
                  demand_table: DemandTable | None = None,
                  terminals: list[int] | None = None) -> tuple[dict[str, object], list[str], list[str]]:
    """Build the scenario's plain data: GTFS-derived values, and the assumptions for the rest.

    ``times[n]`` holds trip n's (arrivals, departures, end) at the ``kept`` stops in seconds after
    midnight; scenario times are relative to ``origin``. ``demand_table`` (ridership counts) replaces
    the default demand. ``terminals`` are the scenario stops where every rider alights besides the
    depot (the far terminal of an out-and-back cycle). Also returns notes and warnings for the user.
    """
    n = len(kept)
    arr = np.array([t[0] for t in times]) - origin
    dep = np.array([t[1] for t in times]) - origin
    end = np.array([t[2] for t in times]) - origin
    nxt = np.column_stack([arr[:, 1:], end])
    dwell = [_median_int(dep[:, m] - arr[:, m]) for m in range(n)]
    runs = [_median_int(nxt[:, m] - dep[:, m]) for m in range(n)]
    running = median_running_s(times)
    if running <= 0:
        raise GtfsError(f"route {label}: the scheduled running time of its trips is 0 s, no speed can be derived")
    loop_m = round(dist.loop_length_m, 1)
    nominal = round(loop_m / running, 3)
    rounded = [0.0] + [round(float(x), 1) for x in positions[1:]]
    gaps = [b - a_ for a_, b in zip(rounded, [*rounded[1:], loop_m], strict=True)]
    # Level 1 on each segment keeps its scheduled pace (SPEC.md, "Segment speeds"); the traffic
    # factor stays the loop's mean, fixed, so each bus's relative factor is 1.
    speeds, pooled = segment_speeds(gaps, runs, 2.0 * a.zone_half_width_m / a.level_step)
    top = a.max_level if a.max_level is not None else top_level(gaps, runs, speeds, a.level_step)
    warnings: list[str] = []
    notes = [f"segment speeds at level 1 (route.segment_speeds_mps): {min(speeds):.1f} to {max(speeds):.1f} m/s, "
             f"each segment's length over its median scheduled running time"
             + (f" ({pooled} segments timed under {POOLED_RUN_S} s pooled with their neighbours)" if pooled else "")]
    fast = too_fast_segments(gaps, runs, [top * c for c in speeds])
    if fast:
        m = fast[0]
        notes.append(f"{len(fast)} of {n} segments are scheduled faster than the top speed {top * speeds[m]:.1f} m/s "
                     f"(e.g. {gaps[m]:.0f} m in {runs[m]} s after stop {m}; GTFS times are often to the minute): "
                     "buses run late there")
    starts = dep[:, 0]
    headway = float(np.median(np.diff(starts))) if len(starts) > 1 else None
    per_headway = headway if headway else float(np.median(end - arr[:, 0]))
    street = [m for m in range(1, n) if m not in (terminals or [])]
    warnings += _timetable_warnings(gaps, runs, (dep - arr)[:, [0, *street]], top, a.level_step, speeds,
                                    a.extra_dwell_s)
    stop_names = [f"{fd.stop_name(pat.stop_ids[k])} ({pat.stop_ids[k]})" for k in kept]
    if demand_table is None:
        demand, alighting, demand_notes = _default_demand(n, per_headway, a, terminals)
        demand_label = "the default demand"
    else:
        demand, alighting, demand_notes = _table_demand(demand_table, [pat.stop_ids[k] for k in kept], stop_names,
                                                        origin, int(end.max()))
        demand_label = f"the demand of {demand_table.source}"
    if terminals:
        alighting["terminal_stops"] = list(terminals)
    notes += demand_notes
    fill, peak_note = _fill_warnings(demand, alighting, a.capacity, starts, per_headway, origin, stop_names,
                                     demand_label)
    warnings += fill
    startup_warnings, startup_note = _startup_check(demand, alighting, a.capacity, dep, origin, stop_names,
                                                    demand_label)
    warnings += startup_warnings
    notes.append(startup_note)
    if demand_table is not None:
        notes.append(peak_note)
    short = _text_short(fd, route_id)
    weekday = dt.date(int(day[:4]), int(day[4:6]), int(day[6:])).strftime("%a")
    agency = fd.agency_name()
    data: dict[str, object] = {
        "name": _slug(f"{fd.source.stem}-{short}"),
        "description": (f"GTFS {fd.source.name}{f' ({agency})' if agency else ''}: route {label}, "
                        f"{'loop pattern' if not terminals else 'out-and-back pattern pair'} "
                        f"{pat.number}, {iso_date(day)} ({weekday}), {len(trips)} trips; time 0 is "
                        f"{format_clock(origin)}"),
        "route": {
            "loop_length_m": loop_m,
            "zone_half_width_m": a.zone_half_width_m,
            "stops": [
                {"name": f"{fd.stop_name(pat.stop_ids[k])} ({pat.stop_ids[k]})",
                 "position_m": rounded[m], "dwell_s": max(dwell[m], 0)}
                for m, k in enumerate(kept)
            ],
            "segment_speeds_mps": speeds,
        },
        "speed": {"level_step": a.level_step, "max_level": top},
        "traffic": {"factor_mps": nominal, "distribution": "fixed", "min_mps": min(0.5, nominal)},
        "timetable": {
            "nominal_speed_mps": nominal,
            "run_times_s": runs,
            "buses": buses,
            "headway_s": headway,
            "start_s": 0,
            "service_span_s": int(end.max()),
            "trips": [
                {"arrival_s": arr[i].tolist(), "departure_s": dep[i].tolist(), "end_s": int(end[i]),
                 "bus": trip_bus[i], "label": trips[i].trip_id}
                for i in range(len(trips))
            ],
        },
        "demand": demand,
        "alighting": alighting,
        "boarding": {"board_rate_pps": a.board_rate_pps, "alight_rate_pps": a.alight_rate_pps,
                     "capacity": a.capacity},
        "operations": {"mode": "schedule", "extra_dwell_s": a.extra_dwell_s, "late_from_s": a.late_from_s},
        "cost": {"a1": 10.0, "a2": 0.1, "a3": cruise_weight_a3(a.level_step, top, nominal)},
    }
    return data, notes, warnings


def _timetable_warnings(gaps: list[float], runs: list[int], dwells: np.ndarray, top: float, step: float,
                        speeds_mps: list[float], extra_dwell_s: int) -> list[str]:
    """Warn where the timetable asks for what the model cannot give it (docs/gtfs.md, "Warnings").

    ``speeds_mps`` are the segments' speeds at level 1 (``route.segment_speeds_mps``): the top of
    ``ud`` on a segment is ``(top - step)`` times its speed, and its top speed ``top`` times it.
    """
    out = []
    paces, _ = scheduled_paces(gaps, runs)
    ud_tops = [(top - step) * c for c in speeds_mps]
    # speeds are rounded to mm/s: a pace within that of the top of ud is the top of ud
    need = [m for m, (p, u) in enumerate(zip(paces, ud_tops, strict=True)) if p > u + 1e-3]
    if need:
        m = max(need, key=lambda k: paces[k] / ud_tops[k] if ud_tops[k] > 0 else math.inf)
        out.append(f"the timetable needs more than the top of ud on {len(need)} of {len(gaps)} segments (e.g. "
                   f"{paces[m]:.1f} m/s scheduled after stop {m}, {gaps[m]:.0f} m in {runs[m]} s, over the top of ud "
                   f"{ud_tops[m]:.1f} m/s there, level {top - step:g} of its {speeds_mps[m]:g} m/s, capped so a level "
                   "step fits a stop zone): a controller that keeps inside ud falls behind there")
    if dwells.shape[1] > 1 and not dwells[:, 1:].any():
        out.append(f"every scheduled dwell at the street stops is 0 s (the feed gives one time a stop): an on-time "
                   f"bus may wait {extra_dwell_s} s past departure for its queue, a later one serves only what "
                   "the model's late-bus rule allows")
    # The schedule's own pace (before the zone cap) tells wrong distances or times; the top speed,
    # a margin of levels over it, tells a model that may drive a late bus faster than a bus goes.
    quickest = max(range(len(paces)), key=lambda k: paces[k])
    fastest = max(range(len(speeds_mps)), key=lambda k: speeds_mps[k])
    if paces[quickest] > IMPLAUSIBLE_SPEED_MPS:
        out.append(Remark(f"the schedule's pace after stop {quickest} is {paces[quickest]:.1f} m/s "
                          f"({gaps[quickest]:.0f} m in {runs[quickest]} s, pooled with its neighbours if timed under "
                          f"a minute), above {IMPLAUSIBLE_SPEED_MPS:g} m/s, implausible for a bus: check the "
                          "distances ({dist_units}) and the times", ("dist_units",)))
    elif top * speeds_mps[fastest] > IMPLAUSIBLE_SPEED_MPS:
        over = sum(1 for c in speeds_mps if top * c > IMPLAUSIBLE_SPEED_MPS)
        out.append(f"the top speed is above {IMPLAUSIBLE_SPEED_MPS:g} m/s on {over} of {len(gaps)} segments (up to "
                   f"{top * speeds_mps[fastest]:.1f} m/s after stop {fastest}, {top:g} x its scheduled "
                   f"{speeds_mps[fastest]:g} m/s): a late bus may be told to go faster than a bus drives; lower "
                   "speed.max_level or that segment's speed in route.segment_speeds_mps if it matters")
    return out


def _default_demand(n_stops: int, headway_s: float, a: Assumptions,
                    terminals: list[int] | None = None) -> tuple[dict[str, object], dict[str, object], list[str]]:
    """The default demand: Poisson, the same rate at every stop, loading a bus to ``a.peak_load_share``.

    Every rider alights at the ``terminals`` (an out-and-back cycle's far terminal) as at the depot.
    """
    alighting = AlightingConfig(terminal_stops=terminals or None)
    if a.passengers_per_headway is not None:
        rate = a.passengers_per_headway * 3600.0 / headway_s
        profile = load_profile([a.passengers_per_headway] * n_stops, alighting.distribution_at, a.capacity)
        how = f"{a.passengers_per_headway:g} passengers a stop per headway (given)"
    else:
        rate, profile = default_rate_per_h(n_stops, headway_s, alighting.distribution_at, a.capacity,
                                           a.peak_load_share)
        how = f"the rate whose expected peak load is {a.peak_load_share:.0%} of the capacity"
    rate = round(rate, 2)
    note = (f"demand: Poisson {rate:g}/h at every stop, {how}: {rate * headway_s / 3600:.2f} riders a stop per "
            f"headway of {headway_s:g} s; expected load leaving the busiest stop (stop {profile.peak_stop}) "
            f"{profile.peak_mean:.0f} of {a.capacity}, with the paper's alighting draw (docs/gtfs.md)")
    return ({"kind": "poisson", "period_s": 60, "rate_per_h": rate},
            {"values": alighting.values, "cdf": alighting.cdf}, [note])


def _demand_note(text: str) -> Remark:
    """A note about the ridership counts, led by the setting that gave them (``demand``: ``--demand``)."""
    return Remark("{demand}: " + text, ("demand",))


def _table_demand(table: DemandTable, stop_ids: list[str], names: list[str], origin: int,
                  last_s: int) -> tuple[dict[str, object], dict[str, object], list[str]]:
    """Hourly demand (and alighting shares) from ridership counts, mapped onto the scenario's stops."""
    known = set(stop_ids)
    stray = [s for s in table.rates_per_h if s not in known]
    if stray:
        raise GtfsError(f"{table.source}: stop_id {stray[0]!r} is not a stop of the imported pattern "
                        f"(its stops: {', '.join(stop_ids[:6])}{', ...' if len(stop_ids) > 6 else ''})", field="demand")
    notes: list[str] = []
    served = {s: stop_ids.count(s) for s in known}
    twice = sorted(s for s, c in served.items() if c > 1)
    if twice:
        notes.append(_demand_note(f"stops served twice by the pattern ({', '.join(twice)}) get half their counts at "
                                  "each visit"))
    absent = [names[m] for m, s in enumerate(stop_ids) if s not in table.rates_per_h]
    if absent:
        notes.append(_demand_note(f"{len(absent)} stops have no counts, so no riders: {', '.join(absent[:4])}"
                                  f"{', ...' if len(absent) > 4 else ''}"))
    gaps = [(s, h) for s, h in table.missing if s in known]
    if gaps:
        s, h = gaps[0]
        notes.append(_demand_note(f"{len(gaps)} stop-hours between the table's first and last hour have no row, so "
                                  f"no riders arrive then (rate 0; e.g. stop {s} at {h:02d}:00)"))
    zero = [0.0] * table.hours
    rows = [[round(r / served[s], 4) for r in table.rates_per_h.get(s, zero)] for s in stop_ids]
    start_s = table.first_hour * 3600 - origin
    demand: dict[str, object] = {"kind": "hourly", "period_s": 60, "hourly_start_s": start_s,
                                 "hourly_rates_per_h": rows}
    covered = (start_s, start_s + 3600 * table.hours)
    if covered[0] > 0 or covered[1] < last_s:
        notes.append(_demand_note(f"the counts cover {format_clock(origin + covered[0])} to "
                                  f"{format_clock(origin + covered[1])}, the service {format_clock(origin)} to "
                                  f"{format_clock(origin + last_s)}: no riders arrive outside the counts"))
    ends = (origin + last_s) / 3600
    after = [h for h in range(table.first_hour, table.first_hour + table.hours) if h >= ends]
    late = sum(table.rates_per_h.get(s, zero)[h - table.first_hour] for s in known for h in after)
    if late > 0:
        notes.append(_demand_note(f"{late:.0f} riders counted from {after[0]:02d}:00 to {after[-1] + 1:02d}:00, after "
                                  f"the end of service ({format_clock(origin + last_s)}): the scenario ends before "
                                  "them"))
    alighting: dict[str, object] = {}
    if table.alighting_share is not None:
        alighting = {"share": [1.0] + [table.alighting_share.get(s, 0.0) for s in stop_ids[1:]]}
    elif table.alightings is not None:
        ons = [sum(r) for r in rows]
        offs = [table.alightings.get(s, 0.0) / served[s] for s in stop_ids]
        alighting = {"share": [round(x, 6) for x in shares_from_counts(ons, offs, names, table.source)]}
    else:
        alighting = {"values": AlightingConfig().values, "cdf": AlightingConfig().cdf}
    notes.append(f"demand: {table.source}, boardings by stop and hour {table.first_hour:02d}:00 to "
                 f"{table.first_hour + table.hours:02d}:00 ({sum(map(sum, rows)):.0f} riders), alighting "
                 + ("shares from the counts" if "share" in alighting else "the paper's draw"))
    return demand, alighting, notes


def _fill_warnings(demand: dict[str, object], alighting: dict[str, object], capacity: int, starts: np.ndarray,
                   headway_s: float, origin: int, names: list[str], label: str) -> tuple[list[str], str]:
    """Warn when a trip would leave its busiest stop full (chance above FULL_PROBABILITY) under ``demand``.

    Each trip's bus is taken to find the riders who gathered since the previous trip's start, at the
    rates of the trip's start. Also returns a note with the highest expected peak load of any trip.
    """
    from safestop.model.scenario import DemandConfig

    dem = DemandConfig.model_validate(demand)
    ali = AlightingConfig.model_validate(alighting)
    n = len(names)
    gaps = np.diff(starts) if len(starts) > 1 else np.array([headway_s])
    later = starts[1:] if len(starts) > 1 else starts[:1]
    cache: dict[int, np.ndarray] = {}
    seen: dict[tuple[float, ...], tuple[float, float, int]] = {}
    worst: tuple[float, float, int, int, int] | None = None  # (P full, mean peak, peak stop, trip start, gap)
    full_trips = 0
    busiest: tuple[float, int, int] = (-1.0, 0, 0)  # (mean peak, stop, trip start)
    for start, gap in zip(later.tolist(), gaps.tolist(), strict=True):
        per_s = [dem.batch_key(int(start), m) / dem.period_s for m in range(n)]
        key = tuple(round(x * gap, 6) for x in per_s)
        if key not in seen:
            prof = load_profile(list(key), ali.distribution_at, capacity, cache)
            seen[key] = (prof.peak_full_probability, prof.peak_mean, prof.peak_stop)
        p_full, mean, stop = seen[key]
        if mean > busiest[0]:
            busiest = (mean, stop, int(start))
        if p_full > FULL_PROBABILITY:
            full_trips += 1
            if worst is None or p_full > worst[0]:
                worst = (p_full, mean, stop, int(start), int(gap))
    note = (f"expected load leaving the busiest stop: at most {busiest[0]:.0f} of {capacity} (the "
            f"{format_clock(origin + busiest[2])} trip, leaving {names[busiest[1]]})")
    if worst is None:
        return [], note
    p_full, mean, stop, start, gap = worst
    return [f"{label} fills the buses: {full_trips} of {len(gaps)} trips leave their busiest stop full more often "
            f"than {FULL_PROBABILITY:.0%} of the time (worst: the {format_clock(origin + start)} trip, {gap} s after "
            f"the previous one, expected load {mean:.0f} of {capacity} leaving {names[stop]}, full {p_full:.0%}); "
            "riders will be left behind"], note


STARTUP_TRIPS = 12
"""The start-up check follows at most this many first trips (it stops once they leave no one behind)."""


def _gathered(dem: object, stop: int, t0: float, t1: float) -> float:
    """Mean riders arriving at ``stop`` in the batches of ``(t0, t1]`` (scenario seconds)."""
    from safestop.model.scenario import DemandConfig

    assert isinstance(dem, DemandConfig)
    p = dem.period_s
    first = int(t0 // p + 1) * p
    return float(sum(dem.batch_key(t, stop) for t in range(first, int(t1) + 1, p)))


def _startup_check(demand: dict[str, object], alighting: dict[str, object], capacity: int, dep: np.ndarray,
                   origin: int, names: list[str], label: str) -> tuple[list[str], str]:
    """The first trips: riders gather at every stop from time 0, so the first bus meets more than a headway's.

    Trip by trip from the first, each stop's queue is the riders arriving since the previous trip
    left it (since time 0 for the first trip) plus those the previous trip left behind (its
    expected overflow, :attr:`LoadProfile.left_behind`); the check stops once a trip leaves no one
    behind on average, after at most :data:`STARTUP_TRIPS`. Returns a warning if one of them
    fills, and a note for the summary with the riders the first trip meets.
    """
    from safestop.model.scenario import DemandConfig

    dem = DemandConfig.model_validate(demand)
    ali = AlightingConfig.model_validate(alighting)
    n_trips, n = dep.shape
    order = np.argsort(dep[:, 0], kind="stable")
    cache: dict[int, np.ndarray] = {}
    since = np.zeros(n)
    carry = np.zeros(n)
    checked: list[tuple[int, float, float, float, int, float]] = []  # (trip, met, P full, mean peak, stop, left)
    for k, i in enumerate(order[:STARTUP_TRIPS].tolist()):
        queue = [_gathered(dem, m, since[m], dep[i, m]) + carry[m] for m in range(n)]
        prof = load_profile(queue, ali.distribution_at, capacity, cache)
        assert prof.left_behind is not None
        carry = prof.left_behind
        since = np.maximum(since, dep[i])
        checked.append((i, float(sum(queue)), prof.peak_full_probability, prof.peak_mean, prof.peak_stop,
                        float(carry.sum())))
        if k >= 1 and carry.sum() < 0.5:
            break
    first, met, _, _, _, _ = checked[0]
    usual = ""
    if n_trips > 1:
        j = int(order[n_trips // 2])
        prev = int(order[n_trips // 2 - 1])
        typical = sum(_gathered(dem, m, dep[prev, m], dep[j, m]) for m in range(n))
        usual = f", a trip in mid-service meets {typical:.0f}"
    left = checked[0][5]
    clear = next((k for k, c in enumerate(checked) if c[5] < 0.5), None)
    until = (f"the first bus to leave no one behind is trip {clear + 1}" if clear is not None else
             f"the first {len(checked)} trips all leave riders behind")
    note = (f"start-up: riders gather at every stop from time 0 (startup.arrivals = \"from_start\"), so the first trip "
            f"({format_clock(origin + int(dep[first, 0]))}) meets {met:.0f} riders under {label}{usual}; "
            + (f"it leaves about {left:.0f} behind and {until}" if left >= 0.5 else
               "it leaves no one behind on average"))
    full = [c for c in checked if c[2] > FULL_PROBABILITY]
    if not full:
        return [], note
    worst = max(full, key=lambda c: c[2])
    i, w_met, p_full, mean, stop, _ = worst
    return [f"start-up: {len(full)} of the first {len(checked)} trips fill under {label} (riders gather from time 0, "
            f"before the first bus; worst: the {format_clock(origin + int(dep[i, 0]))} trip meets {w_met:.0f} riders, "
            f"expected load {mean:.0f} of {capacity} leaving {names[stop]}, full {p_full:.0%}); the first trip leaves "
            f"about {left:.0f} riders behind and {until}. startup.arrivals = \"after_virtual_bus\" starts each stop "
            "one headway before its first bus (docs/model.md)"], note


def _text_short(fd: Feed, route_id: str) -> str:
    row = fd.routes[fd.routes["route_id"].astype(str) == route_id]
    if "route_short_name" in row and not row.empty:
        value = row["route_short_name"].iloc[0]
        if isinstance(value, str) and value.strip():
            return value.strip()
    return route_id


def assumed_notes(a: Assumptions, demand_from_counts: bool = False,
                  shares_from_counts: bool = False) -> dict[tuple[str, str], str]:
    """Map each assumed (section, key) of the written file to the comment that marks it.

    With ``demand_from_counts`` the demand came from ridership counts and is not marked, nor is the
    alighting with ``shares_from_counts``.
    """
    demand = (f"assumed: {a.passengers_per_headway:g} passengers a stop per headway" if a.passengers_per_headway
              is not None else f"assumed: loads a bus to {a.peak_load_share:.0%} of its capacity at its busiest stop")
    notes = {
        ("route", "zone_half_width_m"): "assumed: a 15 m stop zone",
        ("speed", "level_step"): "assumed: the paper's speed grid",
        ("speed", "max_level"): "assumed: 2 to 4, enough for the schedule's fastest segment",
        ("cost", "a3"): "assumed: the controller cruises at the top of ud at a 5 s horizon (docs/gtfs.md)",
        ("traffic", "factor_mps"): "assumed: the scheduled speed (level 1 keeps the timetable's pace)",
        ("traffic", "distribution"): "assumed",
        ("traffic", "min_mps"): "assumed",
        ("demand", "kind"): "assumed",
        ("demand", "period_s"): "assumed",
        ("demand", "rate_per_h"): demand,
        ("alighting", "values"): "assumed: the paper's distribution",
        ("alighting", "cdf"): "assumed: the paper's distribution",
        ("boarding", "board_rate_pps"): "assumed: 2 s a passenger",
        ("boarding", "alight_rate_pps"): "assumed: 2 s a passenger",
        ("boarding", "capacity"): "assumed",
        ("operations", "extra_dwell_s"): "assumed: GTFS gives most stops no dwell; an on-time bus waits this "
                                         "long for its queue",
        ("operations", "late_from_s"): "assumed: a bus that stops after its departure time serves its doors",
    }
    if demand_from_counts:
        for key in [k for k in notes if k[0] == "demand" or (shares_from_counts and k[0] == "alighting")]:
            del notes[key]
    return notes


def mark_assumed(toml_text: str, notes: dict[tuple[str, str], str]) -> str:
    """Append ``# assumed ...`` to the lines of ``toml_text`` that set the keys in ``notes``."""
    section = ""
    out = []
    for line in toml_text.splitlines():
        header = re.fullmatch(r"\[\[?([A-Za-z0-9_.]+)\]\]?", line.strip())
        if header:
            section = header[1] if not line.startswith("[[") else f"{header[1]}[]"
        key = line.split("=", 1)[0].strip() if "=" in line and not line.lstrip().startswith("#") else ""
        note = notes.get((section, key))
        out.append(f"{line}  # {note}" if note else line)
    return "\n".join(out) + "\n"
