"""Invariants of every run, on random valid scenarios and seeds, checked from the run's tables.

The tables' conventions: a trajectory row is the state at the start of second ``t_s`` with the
level applied during it; ``waiting`` is a stop's queue at the start of ``t_s``; a passenger who
boards (alights) during second ``t`` has ``board_s`` (``alight_s``) ``t + 1``.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from safestop.errors import InfeasibleActionError
from safestop.model.plant import PlantModel, advance, initial_state, transition
from safestop.model.randomness import ExogenousProcess
from safestop.model.scenario import Scenario
from safestop.policies.base import Policy
from safestop.policies.baseline import TimetablePolicy
from safestop.sim.measure_window import window_bounds, window_tables
from safestop.sim.results import RunResult
from safestop.sim.simulator import BuiltinPlant, simulate
from strategies import RandomFeasiblePolicy, scenarios, seeds

SETTINGS = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
durations = st.integers(min_value=30, max_value=400)


def _ints(series: pd.Series, fill: int = -1) -> np.ndarray:
    return series.astype("Int64").fillna(fill).to_numpy(np.int64)


def _grid(traj: pd.DataFrame, column: str, n_buses: int, duration: int, fill: float = np.nan) -> np.ndarray:
    """``column`` as a (bus, second) array; ``fill`` where the bus was not in service."""
    out = np.full((n_buses, duration), fill, dtype=float)
    values = traj[column].astype("Float64").fillna(-1).to_numpy(float)
    out[traj["bus"].to_numpy(), traj["t_s"].to_numpy()] = values
    return out


def _counts_by(times: np.ndarray, horizon: int) -> np.ndarray:
    """For t = 0..horizon-1: how many of ``times`` are <= t."""
    return np.searchsorted(np.sort(times), np.arange(horizon), side="right")


def _most_per_second(buses: np.ndarray, times: np.ndarray) -> int:
    """The most passengers one bus moved through a door in one second."""
    if not len(times):
        return 0
    _, counts = np.unique(buses * (int(times.max()) + 1) + times, return_counts=True)
    return int(counts.max())


def _in_zone(model: PlantModel, loop_pos: np.ndarray, stops: np.ndarray) -> np.ndarray:
    """``theta - delta <= P < theta + delta`` (mod L), give or take float noise.

    The plant counts a bus as in the zone from 1e-9 m before its start (positions are sums of floats,
    so a bus meant to land on the start may land a hair short of it); ``tol`` allows for that.
    """
    tol = 1e-6
    theta = np.asarray(model.theta)[stops]
    past_start = np.mod(loop_pos - (theta - model.delta) + tol, model.loop_m)
    return past_start < 2 * model.delta + tol


def check_invariants(result: RunResult, scenario: Scenario) -> None:
    """Every invariant of issue 2, from ``result``'s tables."""
    model = PlantModel(scenario)
    duration, n_buses, n_stops = result.duration_s, model.n_buses, model.n_stops
    traj, pax = result.tables["trajectory"], result.tables["passengers"]
    stops, deps = result.tables["stops"], result.tables["departures"]
    lam, capacity = model.lam, model.capacity

    arrival = pax["arrival_s"].to_numpy(np.int64)
    board = _ints(pax["board_s"])
    alight = _ints(pax["alight_s"])
    bus_of = _ints(pax["bus"])
    stop_of = pax["stop"].to_numpy(np.int64)
    boarded = board >= 0

    # waits >= 0 (a boarding takes its second), nobody alights before boarding
    assert (arrival >= 0).all() and (arrival <= duration).all()
    assert (board[boarded] > arrival[boarded]).all()
    assert ((alight < 0) | (alight > board)).all()
    assert ((alight < 0) | boarded).all() and ((bus_of >= 0) == boarded).all()

    # conservation: at every second each stop's queue is exactly who arrived and has not boarded
    waiting = stops["waiting"].to_numpy(np.int64).reshape(duration, n_stops)
    for m in range(n_stops):
        here = stop_of == m
        expected = _counts_by(arrival[here], duration) - _counts_by(board[here & boarded], duration)
        np.testing.assert_array_equal(waiting[:, m], expected, err_msg=f"queue of stop {m}")
        # passenger-seconds: the area under the waiting curve is the sum of the (censored) waits
        in_window = here & (arrival < duration)
        waited = np.where(boarded[in_window], np.minimum(board[in_window], duration), duration) - arrival[in_window]
        assert waiting[:, m].sum() == waited.sum()
    summary = result.summary
    for row in summary["stops"]:
        assert row["arrived"] == row["boarded"] + row["waiting_at_end"]
    # the measures count the passengers who arrived in the measurement window (all without one) and
    # within the run, the seconds of stops.parquet: the batch at t = duration comes after it
    lo, hi = window_bounds(model)
    assert summary["totals"]["arrived"] == int(((arrival >= lo) & (arrival < min(hi, duration))).sum())
    measured = window_tables(model, result.tables)["passengers"]
    assert int((measured["arrival_s"] < duration).sum()) == summary["totals"]["arrived"]
    # a virtual-bus start: nobody arrives at a stop before the virtual bus has been there
    if model.arrivals_start_s is not None:
        start = np.asarray(model.arrivals_start_s)[stop_of]
        assert (arrival > start).all(), "a passenger arrived before the virtual bus passed"

    onboard = _grid(traj, "onboard", n_buses, duration)
    speed = _grid(traj, "speed_ratio", n_buses, duration)
    speed_mps = _grid(traj, "speed_mps", n_buses, duration)
    position = _grid(traj, "position_m", n_buses, duration)
    loop_pos = _grid(traj, "loop_position_m", n_buses, duration)
    stop_at = _grid(traj, "stop", n_buses, duration, fill=-2)
    present = ~np.isnan(onboard)

    # riders on board = boarded - alighted, at every second; capacity never exceeded
    for h in range(n_buses):
        mine = bus_of == h
        expected = _counts_by(board[mine], duration) - _counts_by(alight[mine & (alight >= 0)], duration)
        np.testing.assert_array_equal(onboard[h][present[h]], expected[present[h]], err_msg=f"bus {h} on board")
    assert (onboard[present] <= capacity).all()

    # boarding only while the bus dwells at the passenger's stop (rows t and t + 1 of that bus)
    for kind, times, where in (("board", board, stop_of), ("alight", alight, _ints(pax["alight_stop"]))):
        sel = times >= 0
        h, t, m = bus_of[sel], times[sel] - 1, where[sel]
        assert present[h, t].all(), kind
        assert (speed[h, t] == 0).all(), f"{kind} while moving"
        assert _in_zone(model, loop_pos[h, t], m).all(), f"{kind} outside the stop's zone"
        later = t + 1 < duration
        assert (stop_at[h[later], t[later] + 1] == m[later]).all(), f"{kind} at another stop"
    # and at most ceil(l) a second per bus and door (the depot's riders all leave on arrival)
    assert _most_per_second(bus_of[boarded], board[boarded]) <= math.ceil(model.board_rate - 1e-9)
    off = (alight >= 0) & (_ints(pax["alight_stop"]) != 0)
    assert _most_per_second(bus_of[off], alight[off]) <= math.ceil(model.alight_rate - 1e-9)

    for h in range(n_buses):
        p, u, u_mps, s, lp = position[h], speed[h], speed_mps[h], stop_at[h], loop_pos[h]
        rows = present[h]
        if not rows.any():
            continue
        first = int(np.argmax(rows))
        assert rows[first:].all(), "a bus in service stays in the trajectory"
        p, u, u_mps, s, lp = p[first:], u[first:], u_mps[first:], s[first:], lp[first:]
        # position_m never decreases and moves by speed_mps each second
        assert (np.diff(p) >= 0).all()
        np.testing.assert_allclose(np.diff(p), u_mps[:-1], atol=1e-6)
        # speed changes by at most one level step between consecutive moving seconds
        both_moving = (u[:-1] > 0) & (u[1:] > 0)
        assert (np.abs(np.diff(u))[both_moving] <= lam + 1e-9).all()
        # the levels are the grid's; a dwelling bus stands or leaves at lam
        assert np.allclose(u / lam, np.round(u / lam)) and (u <= model.n_levels * lam + 1e-9).all()
        dwelling = s >= 0
        assert ((u[dwelling] == 0) | np.isclose(u[dwelling], lam)).all()
        # between stops never 0: a moving row at speed 0 is the second the bus stops in a zone, entered at lam
        stopping = np.flatnonzero(~dwelling & (u == 0))
        next_stop = np.where(dwelling, s, -1)
        if len(stopping):
            assert (stopping > 0).all()
            assert np.isclose(u[stopping - 1], lam).all(), "entered a zone above lam"
            inner = stopping[stopping + 1 < len(s)]
            assert (s[inner + 1] >= 0).all(), "stopped without dwelling"
            assert _in_zone(model, lp[inner], next_stop[inner + 1].astype(np.int64)).all()

        # metres a second at level 1: c_s * f, the speed of the segment the bus last departed onto
        # (c_s = traffic.factor_mps without segment speeds) times the trip's relative factor f,
        # which is 1 for a fixed factor and one value over each trip (from one depot departure on)
        moving = u > 0
        if moving.any():
            c_s = np.asarray(scenario.route.segment_speeds_mps or [scenario.traffic.factor_mps] * n_stops)
            last = np.maximum.accumulate(np.where(s >= 0, np.arange(len(s)), 0))
            segment = s[last].astype(np.int64)
            relative = u_mps[moving] / u[moving] / c_s[segment[moving]]
            trip = np.cumsum((s == 0) & (u > 0))[moving]
            for n in np.unique(trip):
                np.testing.assert_allclose(relative[trip == n], relative[trip == n][0], rtol=1e-9)
            if scenario.traffic.distribution == "fixed":
                np.testing.assert_allclose(relative, 1.0, rtol=1e-12)

    # departures: never before schedule; at the latest the forced time; earlier only when done
    dep = deps[deps["departure_s"].notna() & deps["scheduled_departure_s"].notna()]
    t_dep = dep["departure_s"].astype("int64").to_numpy()
    t_arr = dep["arrival_s"].to_numpy(np.int64)
    sa = dep["scheduled_arrival_s"].astype("int64").to_numpy()
    sd = dep["scheduled_departure_s"].astype("int64").to_numpy()
    at_depot = dep["stop"].to_numpy() == 0
    ruled = at_depot | (scenario.operations.mode == "schedule")
    assert (t_dep[ruled] >= sd[ruled]).all(), "departure before schedule"
    ops = scenario.operations
    # the late-bus rule: from the second d + extra_dwell on (that second counts as late, docs/model.md)
    # a bus serves its doors up to max(d - a, max_late_dwell_s)
    late = t_arr >= sd + ops.extra_dwell_s
    forced = np.where(late, t_arr + np.maximum(sd - sa, ops.max_late_dwell_s),
                      np.maximum(sd + ops.extra_dwell_s, t_arr + (sd - sa)))
    assert (t_dep[ruled] <= np.maximum(forced[ruled], t_arr[ruled] + 1)).all(), "held past the forced time"
    left = dep["left_behind"].to_numpy()
    load = onboard[dep["bus"].to_numpy(), np.minimum(t_dep, duration - 1)]
    early = np.where(ruled, t_dep < forced, t_dep - t_arr < sd - sa)
    assert ((left[early] == 0) | (load[early] >= capacity)).all(), "left early with passengers waiting"
    if scenario.operations.mode == "schedule":
        assert all(b["departures_before_schedule"] == 0 for b in summary["buses"])
    # the departures table accounts for every boarding
    assert deps["boarded"].sum() == boarded.sum()
    times = scenario.boarding.board_time_s
    if times is not None:  # boarding times per rider: one rider at a time, each in a time the distribution has
        riders, door_s = deps["boarded"].to_numpy(), deps["boarding_time_s"].to_numpy()
        assert ((door_s >= riders * min(times.values)) & (door_s <= riders * max(times.values))).all()
    if scenario.alighting.od is not None:
        # origin-destination alighting: a rider alights downstream of its stop on the trip, or at the depot
        alighted = alight >= 0
        where = _ints(pax["alight_stop"])[alighted]
        assert ((where == 0) | (where > stop_of[alighted])).all(), "alighted upstream of its boarding stop"


def run(scenario: Scenario, policy: Policy, seed: int, duration_s: int) -> RunResult:
    return simulate(policy, BuiltinPlant(scenario), seed=seed, duration_s=duration_s, record_timing=False)


@SETTINGS
@given(scenario=scenarios(), seed=seeds, duration_s=durations)
def test_invariants_under_the_baseline(scenario, seed, duration_s):
    check_invariants(run(scenario, TimetablePolicy(), seed, duration_s), scenario)


@SETTINGS
@given(scenario=scenarios(), seed=seeds, policy_seed=seeds, duration_s=durations)
def test_invariants_under_a_random_feasible_policy(scenario, seed, policy_seed, duration_s):
    """The plant accepts whatever ``feasible_levels`` offers, and the invariants hold however it drives."""
    check_invariants(run(scenario, RandomFeasiblePolicy(policy_seed), seed, duration_s), scenario)


@settings(max_examples=10, deadline=None)
@given(scenario=scenarios(mode="headway"), seed=seeds, duration_s=durations)
def test_invariants_under_the_baseline_in_headway_mode(scenario, seed, duration_s):
    """In headway mode the baseline chooses when to leave; it must only ever leave when allowed."""
    check_invariants(run(scenario, TimetablePolicy(), seed, duration_s), scenario)


@settings(max_examples=15, deadline=None)
@given(scenario=scenarios(), seed=seeds, policy_seed=seeds)
def test_the_plant_accepts_exactly_what_feasible_levels_offers(scenario, seed, policy_seed):
    """Along a random run, each bus's every level is tried alone: accepted if offered, refused (state intact) if not."""
    model = PlantModel(scenario)
    exo = ExogenousProcess(scenario, seed)
    state = initial_state(model, exo)
    policy = RandomFeasiblePolicy(policy_seed)
    policy.reset(model)
    for t in range(200):
        levels = policy.decide(state)
        if t % 7 == 0:
            for h, bus in enumerate(state.buses):
                offered = model.feasible_levels(state, bus)
                for level in range(-1, model.n_levels + 2):
                    trial = [*levels[:h], level, *levels[h + 1:]]
                    before = state.key()
                    if level in offered:
                        transition(model, state, trial, exo)
                    else:
                        with pytest.raises(InfeasibleActionError):
                            transition(model, state, trial, exo)
                    assert state.key() == before
        advance(model, state, levels, exo)
