"""The look-ahead controller against the brute-force oracle, its feasibility and its behaviour."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from oracle import assert_equals_oracle, walk_states
from safestop import BuiltinPlant, Scenario, builtin_scenario, make_policy, simulate
from safestop.control import LookaheadProblem, brute_force, solve
from safestop.control.kernels import DwellParams, fluid_dwell
from safestop.control.trip import solve_long, solve_trip, trip_horizon_s
from safestop.model.builtin import _bellaire
from safestop.model.distributions import CountDistribution
from safestop.model.plant import DWELL, MOVE, BusState, PlantModel, PlantState, advance, initial_state
from safestop.model.randomness import ExogenousProcess


def _small_scenario(rng: np.random.Generator, tiny: bool = False, segments: bool = False) -> Scenario:
    """A random one-bus scenario with small distributions, so the oracle stays tractable.

    ``tiny`` keeps the oracle's tree small for the longest horizons: two stops, at most two
    values per distribution and batches at least 5 s apart. ``segments`` gives every segment its
    own speed at level 1 (half to twice the traffic factor) and draws the factor per trip
    (lognormal) half of the time, so the bus's relative factor differs from 1.
    """
    n_stops = 2 if tiny else int(rng.integers(2, 4))
    spacing = float(rng.choice([40.0, 60.0, 100.0]))
    loop = spacing * n_stops
    level_step = float(rng.choice([0.5, 1.0]))
    max_level = level_step * int(rng.integers(2, 5))
    c = float(rng.choice([2.0, 2.5, 3.0, 4.0]))
    delta = max(level_step * c / 2 + 0.5, float(rng.choice([2.0, 5.0])))
    n_g = int(rng.integers(1, 3 if tiny else 4))
    g_values = sorted(rng.choice(np.arange(0, 6), size=n_g, replace=False).tolist())
    g_cdf = np.cumsum(rng.dirichlet(np.ones(n_g))).tolist()
    g_cdf[-1] = 1.0
    n_a = int(rng.integers(1, 3))
    a_values = sorted(rng.choice(np.arange(0, 4), size=n_a, replace=False).tolist())
    a_cdf = np.cumsum(rng.dirichlet(np.ones(n_a))).tolist()
    a_cdf[-1] = 1.0
    data = {
        "name": "oracle",
        "route": {
            "loop_length_m": loop,
            "zone_half_width_m": delta,
            "stops": [{"name": f"s{m}", "position_m": m * spacing, "dwell_s": int(rng.integers(0, 12))}
                      for m in range(n_stops)],
        },
        "speed": {"level_step": level_step, "max_level": max_level},
        "traffic": {"factor_mps": c},
        "timetable": {"nominal_speed_mps": c * float(rng.choice([0.8, 1.0, 1.5])), "buses": 1,
                      "service_span_s": 600},
        "demand": {"period_s": int(rng.integers(5 if tiny else 3, 15)), "values": g_values, "cdf": g_cdf},
        "alighting": {"values": a_values, "cdf": a_cdf},
        "boarding": {"board_rate_pps": float(rng.choice([0.3, 0.5, 1.0, 2.0])),
                     "alight_rate_pps": float(rng.choice([0.5, 1.0])), "capacity": int(rng.integers(2, 12))},
        "operations": {"mode": str(rng.choice(["schedule", "headway"])), "extra_dwell_s": int(rng.integers(0, 3)),
                       "max_hold_s": int(rng.integers(0, 6))},
        "cost": {"a1": float(rng.uniform(0, 10)), "a2": float(rng.uniform(0, 1)), "a3": float(rng.uniform(0, 3))},
    }
    if segments:  # drawn after everything above, so the scenarios without segment speeds are unchanged
        speeds = [c * float(rng.choice([0.5, 1.0, 1.5, 2.0])) for _ in range(n_stops)]
        route = data["route"]
        assert isinstance(route, dict)
        route["segment_speeds_mps"] = speeds
        top = 1.0
        if rng.random() < 0.5:
            top = 1.25
            data["traffic"] = {"factor_mps": c, "distribution": "lognormal", "cv": 0.2, "min_mps": 0.8 * c,
                               "max_mps": top * c}
        route["zone_half_width_m"] = max(float(route["zone_half_width_m"]), level_step * max(speeds) * top / 2 + 0.5)
    return Scenario.from_dict(data)


def _reachable_states(rng: np.random.Generator, count: int, tiny: bool = False,
                      segments: bool = False) -> list[tuple[PlantModel, PlantState]]:
    """States reached by random feasible play from t = 0, on random scenarios."""
    out: list[tuple[PlantModel, PlantState]] = []
    while len(out) < count:
        sc = _small_scenario(rng, tiny, segments)
        model = PlantModel(sc)
        exo = ExogenousProcess(sc, int(rng.integers(0, 10**6)))
        state = initial_state(model, exo)
        out += [(model, st) for st in walk_states(model, state, exo, rng, int(rng.integers(5, 200)))]
    return out[:count]


def _late_states(rng: np.random.Generator, count: int,
                 late_from: bool = False) -> list[tuple[PlantModel, PlantState]]:
    """States with a late bus (dwelling after d + extra_dwell, or still driving to a stop past its d).

    Random tiny scenarios with a random ``max_late_dwell_s``; the bus crawls at the lowest level
    most of the time, so it falls behind the timetable and the late-bus rule decides its dwells.
    ``late_from``: an extra dwell of 4 to 15 s and a random ``operations.late_from_s`` below it, the
    bus crawling less, and the dwelling states kept are those after ``d`` (inside the extra dwell too).
    """
    out: list[tuple[PlantModel, PlantState]] = []
    while len(out) < count:
        data = _small_scenario(rng, tiny=True).model_dump()
        data["operations"]["max_late_dwell_s"] = int(rng.integers(0, 15))
        data["operations"]["mode"] = "schedule"
        if late_from:
            extra = int(rng.integers(4, 16))
            data["operations"]["extra_dwell_s"] = extra
            data["operations"]["late_from_s"] = int(rng.integers(0, extra))
        sc = Scenario.from_dict(data)
        model = PlantModel(sc)
        exo = ExogenousProcess(sc, int(rng.integers(0, 10**6)))
        state = initial_state(model, exo)
        for _ in range(int(rng.integers(20, 300))):
            bus = state.buses[0]
            options = model.feasible_levels(state, bus)
            crawl = 0.6 if late_from else 0.9  # late_from: less behind, so that it arrives inside the extra dwell
            advance(model, state, [min(options) if rng.random() < crawl else int(rng.choice(options))], exo)
            bus = state.buses[0]
            sched = model.schedule_of(bus)
            if sched is None:
                break
            ordinal_sched = model.timetable.scheduled(bus.index, bus.ordinal + (bus.stop == 0), bus.stop)
            late_dwelling = bus.mode == DWELL and bus.arrival_s > sched[1] + (0 if late_from else
                                                                           sc.operations.extra_dwell_s)
            late_moving = bus.mode == MOVE and ordinal_sched is not None and state.t_s > ordinal_sched[1]
            if (late_dwelling or late_moving) and rng.random() < 0.3:
                out.append((model, state.copy()))
    return out[:count]


def test_the_oracle_enumerates_exactly_the_draws_the_plant_makes() -> None:
    """The replay finds every draw of a second: a stopping bus's alighting and every stop's batch.

    The outcomes are the product of the distributions of the draws the second makes, and their
    probabilities sum to 1.
    """
    from safestop.control.bruteforce import _outcomes

    rng = np.random.default_rng(77)
    stopping = batches = 0
    for model, state in _reachable_states(rng, 400):
        bus = state.buses[0]
        for level in model.feasible_levels(state, bus):
            outcomes = _outcomes(model, state, level)
            assert sum(p for p, _, _ in outcomes) == pytest.approx(1.0, abs=1e-12)
            expected = 1
            if (state.t_s + 1) % model.period == 0:
                for m in range(model.n_stops):
                    expected *= len(model.batch_distribution(m, state.t_s + 1).values)
            stops = bus.mode == MOVE and level == 0 and bus.stop != 0
            if stops:
                expected *= len(model.alighting_distribution(bus.stop, bus.onboard).values)
            assert len(outcomes) == expected
            stopping += stops
            batches += (state.t_s + 1) % model.period == 0
    assert stopping > 0 and batches > 0


@pytest.mark.parametrize("horizon_s", [1, 3, 5, 7])
def test_dp_equals_brute_force_oracle_with_late_buses(horizon_s: int) -> None:
    """The late-bus rule (a late bus serves its doors up to max_late_dwell_s) in the DP and the oracle."""
    rng = np.random.default_rng(2000 + horizon_s)
    states = _late_states(rng, 60)
    for model, state in states:
        assert_equals_oracle(model, state, horizon_s)


@pytest.mark.parametrize("horizon_s", [1, 3, 5, 7])
def test_dp_equals_brute_force_oracle_with_late_from(horizon_s: int) -> None:
    """operations.late_from_s below the extra dwell: a bus arriving after d serves its doors, in both."""
    rng = np.random.default_rng(2100 + horizon_s)
    states = _late_states(rng, 60, late_from=True)
    assert any(s.buses[0].mode == DWELL and m.scenario.operations.late_from_s is not None
               and (sched := m.schedule_of(s.buses[0])) is not None
               and sched[1] < s.buses[0].arrival_s < sched[1] + m.extra_dwell for m, s in states)
    for model, state in states:
        assert_equals_oracle(model, state, horizon_s)


@pytest.mark.slow
@pytest.mark.parametrize("horizon_s", range(1, 9))
def test_dp_equals_brute_force_oracle(horizon_s: int) -> None:
    rng = np.random.default_rng(1000 + horizon_s)
    states = _reachable_states(rng, 500, tiny=horizon_s >= 6)
    for model, state in states:
        assert_equals_oracle(model, state, horizon_s)


@pytest.mark.parametrize("horizon_s", range(1, 8))
def test_dp_equals_brute_force_oracle_with_segment_speeds(horizon_s: int) -> None:
    """The exact program with per-segment speeds: the step switches as the bus departs onto a segment."""
    rng = np.random.default_rng(2000 + horizon_s)
    states = _reachable_states(rng, 150, tiny=horizon_s >= 5, segments=True)
    switching = 0
    for model, state in states:
        bus = state.buses[0]
        assert model.segment_speeds is not None
        if bus.mode == DWELL:
            # departing within the horizon onto a segment of another speed than the one it came by
            sched = model.schedule_of(bus)
            here, onto = model.segment_speeds[(bus.stop - 1) % model.n_stops], model.segment_speeds[bus.stop]
            if sched is not None and sched[1] < state.t_s + horizon_s - 1 and here != onto:
                switching += 1
        assert_equals_oracle(model, state, horizon_s)
    if horizon_s >= 3:
        assert switching >= 5, switching


def test_dp_equals_oracle_on_the_paper_scenario() -> None:
    sc = builtin_scenario("bellaire")
    model = PlantModel(sc)
    exo = ExogenousProcess(sc, 7)
    state = initial_state(model, exo)
    rng = np.random.default_rng(0)
    checked = 0
    for t in range(900):
        if t % 11 == 5:
            for horizon_s in (1, 3, 5):
                oracle = brute_force(model, state, horizon_s)
                plan = solve(LookaheadProblem(model, state, 0, horizon_s))
                assert plan.expected_cost == pytest.approx(oracle.expected_cost, rel=1e-9)
                assert plan.first_level in oracle.optimal_first_levels
                checked += 1
        options = model.feasible_levels(state, state.buses[0])
        advance(model, state, [int(rng.choice(options))], exo)
    assert checked > 200


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10**6), horizon=st.one_of(st.integers(1, 120), st.just("trip")),
       scenario_seed=st.integers(0, 10**6), segments=st.booleans())
def test_controller_never_asks_for_an_infeasible_level(seed: int, horizon: int | str, scenario_seed: int,
                                                       segments: bool) -> None:
    sc = _small_scenario(np.random.default_rng(scenario_seed), segments=segments)
    # simulate() lets the plant check every level; an infeasible one would raise.
    result = simulate(make_policy("lookahead", horizon_s=horizon), BuiltinPlant(sc), seed=seed, duration_s=150)
    for bus in result.summary["buses"]:
        if sc.operations.mode == "schedule":
            assert bus["departures_before_schedule"] == 0


def test_controller_reaches_stops_early_and_cuts_waiting_at_every_stop() -> None:
    sc = builtin_scenario("bellaire")
    for seed in (0, 1, 2):
        base = simulate(make_policy("baseline"), BuiltinPlant(sc), seed=seed, duration_s=1800, record_timing=False)
        ctrl = simulate(make_policy("lookahead", horizon_s=5), BuiltinPlant(sc),
                        seed=seed, duration_s=1800, record_timing=False)
        deps = ctrl.tables["departures"]
        stops = deps[(deps["stop"] > 0) & deps["scheduled_arrival_s"].notna()]
        early = (stops["arrival_s"] < stops["scheduled_arrival_s"].astype("int64")).mean()
        assert early > 0.8
        assert ctrl.summary["buses"][0]["departures_before_schedule"] == 0
        for b, c in zip(base.summary["stops"], ctrl.summary["stops"], strict=True):
            assert c["passenger_seconds"] < b["passenger_seconds"], (seed, b["stop"])
        assert ctrl.summary["buses"][0]["moving_share_in_speed_range"] > 0.8


def test_aggregated_solver_returns_a_feasible_level_on_long_horizons() -> None:
    sc = builtin_scenario("bellaire-4bus")
    model = PlantModel(sc)
    exo = ExogenousProcess(sc, 3)
    state = initial_state(model, exo)
    policy = make_policy("baseline")
    policy.reset(model)
    for t in range(1200):
        if t % 13 == 0:
            for h, bus in enumerate(state.buses):
                options = model.feasible_levels(state, bus)
                for horizon in (30, 120, 600):
                    assert solve_long(model, state, h, horizon).first_level in options
                if bus.mode != 0:
                    assert 1 <= trip_horizon_s(model, state, h) <= 600
                    assert solve_trip(model, state, h).first_level in options
        advance(model, state, policy.decide(state), exo)


@pytest.mark.parametrize(("queue", "onboard", "to_alight", "max_late_dwell_s"),
                         [(3, 0, 0, 60), (100, 0, 0, 60), (100, 0, 0, 0), (100, 0, 0, 10), (0, 9, 6, 60), (4, 9, 6, 5)])
def test_the_fluid_dwell_leaves_when_the_plant_does_for_a_late_bus(
        queue: int, onboard: int, to_alight: int, max_late_dwell_s: int) -> None:
    """The compiled fluid dwell applies the plant's departure rule, the late-bus rule included."""
    data = _bellaire()
    data["operations"] = {"max_late_dwell_s": max_late_dwell_s}
    sc = Scenario.from_dict(data)
    model = PlantModel(sc)
    t0 = 330  # stop 2 is due 290-320 s: 40 s late
    state = PlantState(t0, [BusState(0)], [0, 0, queue, 0])
    bus = state.buses[0]
    bus.mode, bus.stop, bus.arrival_s, bus.position_m, bus.traffic_mps = DWELL, 2, t0, model.theta[2], 5.0
    bus.onboard, bus.to_alight = onboard, to_alight

    class _NoArrivals:
        def arrivals(self, stop: int, t_s: int) -> int:
            return 0

        def alighting(self, bus: int, visit: int, dist: CountDistribution | None = None) -> int:
            return 0

        def boarding_done(self, bus: int, n: int, elapsed_s: int, dist: CountDistribution) -> bool:
            return elapsed_s >= int(dist.values[0])

        def traffic(self, bus: int, ordinal: int) -> float:
            return 5.0

        def destination(self, stop: int, rider: int, dist: CountDistribution) -> int:
            return int(dist.values[0])

    while bus.mode == DWELL:
        departed_s = state.t_s
        advance(model, state, [max(model.feasible_levels(state, bus))], _NoArrivals())
    n_sec = 200
    params = DwellParams(
        board_rate=0.5, alight_rate=0.5, capacity=100.0, can_board=True, onboard=float(onboard),
        to_alight=float(to_alight), sched_arrival_s=290 - t0, sched_departure_s=320 - t0, timetable_rule=True,
        extra_dwell_s=0, max_hold_s=300, max_late_dwell_s=max_late_dwell_s, late_from_s=0, a1=1.0, a2=0.0,
        dwell_speed_cost=0.0, arrival_speed_cost=0.0)
    _, j_dep = fluid_dwell(n_sec, 0, np.zeros(n_sec + 1), float(queue), np.zeros(n_sec + 1), params)
    assert t0 + j_dep == departed_s


@pytest.mark.parametrize(("late", "segment_speeds", "dwell_s", "horizon_s"), [
    (False, None, None, 15), (True, None, None, 15), (False, [4.0, 8.0, 2.0, 5.0], None, 15),
    (False, [4.0, 8.0, 2.0, 5.0], 2, 40), (False, [6.0, 3.0, 9.0, 2.5], 1, 40)])
def test_exact_and_aggregated_agree_when_nothing_is_random(late: bool, segment_speeds: list[float] | None,
                                                           dwell_s: int | None, horizon_s: int) -> None:
    """With point-mass distributions the fluid model is the exact one: both solvers agree.

    ``late``: a timetable faster than the bus can drive (12 m/s against at most 10 m/s), so the
    bus reaches its stops after their scheduled departure and the late-bus rule sets its dwells.
    Also with per-segment speeds; with short dwells the bus departs onto the next segment (a
    lattice of another step) within the horizon.
    """
    data = _bellaire()
    data["demand"] = {"values": [2], "cdf": [1.0]}
    data["alighting"] = {"values": [1], "cdf": [1.0]}
    data["cost"] = {"a1": 10.0, "a2": 0.1, "a3": 2.5}
    if late:
        data["timetable"]["nominal_speed_mps"] = 12.0
        data["operations"] = {"max_late_dwell_s": 25}
    if segment_speeds is not None:
        data["route"]["segment_speeds_mps"] = segment_speeds
    if dwell_s is not None:
        for stop in data["route"]["stops"][1:]:
            stop["dwell_s"] = dwell_s
    sc = Scenario.from_dict(data)
    model = PlantModel(sc)
    exo = ExogenousProcess(sc, 0)
    state = initial_state(model, exo)
    policy = make_policy("lookahead", horizon_s=5)
    policy.reset(model)
    compared = 0
    for t in range(700):
        bus = state.buses[0]
        if len(model.feasible_levels(state, bus)) > 1 and t % 3 == 0:
            exact = solve(LookaheadProblem(model, state, 0, horizon_s))
            fluid = solve_long(model, state, 0, horizon_s)
            assert fluid.expected_cost == pytest.approx(exact.expected_cost, rel=1e-9)
            assert fluid.first_level == exact.first_level
            compared += 1
        advance(model, state, policy.decide(state), exo)
    assert compared > 50


def test_horizon_validation() -> None:
    from safestop.errors import ConfigError

    for bad in (0, 601, -3, "week", 2.5, True):
        with pytest.raises(ConfigError, match="horizon_s"):
            make_policy("lookahead", horizon_s=bad)


def test_the_problem_tracks_the_desired_position_it_is_given() -> None:
    """pd is part of the problem: by default the timetable's, else the track the policy gives."""
    sc = builtin_scenario("bellaire")
    model = PlantModel(sc)
    exo = ExogenousProcess(sc, 3)
    state = initial_state(model, exo)
    while state.t_s < 60 or len(model.feasible_levels(state, state.buses[0])) < 2:
        advance(model, state, [max(model.feasible_levels(state, state.buses[0]))], exo)
    horizon = 6
    own = solve(LookaheadProblem(model, state, 0, horizon))
    track = model.desired_track(0, state.t_s, horizon)
    assert list(LookaheadProblem(model, state, 0, horizon).desired_m) == track
    assert solve(LookaheadProblem(model, state, 0, horizon, desired_m=track)) == own
    # a track 10 m further on at every second adds a2 * 10 m to each of the horizon's seconds
    ahead = solve(LookaheadProblem(model, state, 0, horizon, desired_m=[p + 10.0 for p in track]))
    assert ahead.expected_cost == pytest.approx(own.expected_cost + sc.cost.a2 * 10.0 * horizon, rel=1e-12)
    with pytest.raises(ValueError, match="desired_m must hold horizon_s \\+ 1 = 7 positions, got 3"):
        LookaheadProblem(model, state, 0, horizon, desired_m=[0.0, 1.0, 2.0])


def _uneven_pace_loop(segment_speeds: bool) -> Scenario:
    """Eight 400 m segments timed fast then slow (10 m/s on five, 2.9 m/s on the last three), zero dwell.

    Real timetables look like this (issue 11): the loop's mean speed is 4.5 m/s, so with one speed
    for the loop the top of ``ud`` (1.5 times it) is below the timetable's pace on the fast segments.
    """
    n, gap = 8, 400.0
    runs = [40] * 5 + [140] * 3
    mean = round(n * gap / sum(runs), 3)
    route: dict[str, object] = {
        "loop_length_m": n * gap, "zone_half_width_m": 5.0,
        "stops": [{"name": f"s{m}", "position_m": m * gap, "dwell_s": 60 if m == 0 else 0} for m in range(n)]}
    if segment_speeds:
        route["segment_speeds_mps"] = [gap / r for r in runs]
    return Scenario.from_dict({
        "name": "uneven", "route": route, "speed": {"level_step": 0.5, "max_level": 2.0},
        "traffic": {"factor_mps": mean},
        "timetable": {"nominal_speed_mps": mean, "run_times_s": runs, "buses": 2, "service_span_s": 1800},
        "demand": {"kind": "poisson", "rate_per_h": 30.0, "period_s": 60},
    })


def _lateness(result) -> tuple[float, int]:  # type: ignore[no-untyped-def]
    """(mean, largest) seconds an arrival at a stop came after its scheduled arrival."""
    deps = result.tables["departures"]
    deps = deps[deps["scheduled_arrival_s"].notna()]
    late = deps["arrival_s"] - deps["scheduled_arrival_s"].astype("int64")
    return float(late.mean()), int(late.max())


@pytest.mark.slow
def test_with_segment_speeds_the_controller_keeps_up_with_an_uneven_timetable() -> None:
    sc = _uneven_pace_loop(segment_speeds=True)
    for seed in (0, 1, 2):  # paired seeds: the same passengers for both policies
        base = simulate(make_policy("baseline"), BuiltinPlant(sc), seed=seed, duration_s=1800, record_timing=False)
        ctrl = simulate(make_policy("lookahead", horizon_s=5), BuiltinPlant(sc),
                        seed=seed, duration_s=1800, record_timing=False)
        (base_mean, base_max), (ctrl_mean, ctrl_max) = _lateness(base), _lateness(ctrl)
        assert ctrl_max <= max(base_max, 0) and ctrl_mean <= base_mean, (seed, base_mean, ctrl_mean)
        assert ctrl.summary["totals"]["passenger_seconds"] < base.summary["totals"]["passenger_seconds"]
        assert all(b["departures_before_schedule"] == 0 for b in ctrl.summary["buses"])
    # The aggregated program (the whole-trip horizon) keeps up too: early on average. It may reach a
    # zero-dwell stop a few seconds late on purpose, to still be boarding when a batch arrives (J
    # rewards it over a trip-long window: docs/controller.md, "The queue found on arrival"), so its
    # largest lateness is bounded by a batch period, not by the baseline's.
    base = simulate(make_policy("baseline"), BuiltinPlant(sc), seed=0, duration_s=1800, record_timing=False)
    trip = simulate(make_policy("lookahead", horizon_s="trip"), BuiltinPlant(sc), seed=0, duration_s=1800,
                    record_timing=False)
    assert _lateness(trip)[0] <= _lateness(base)[0] - 10.0
    assert _lateness(trip)[1] < sc.demand.period_s
    assert trip.summary["totals"]["passenger_seconds"] < base.summary["totals"]["passenger_seconds"]
    # The same loop with one speed: the controller falls behind on the fast segments (issue 11).
    one_speed = simulate(make_policy("lookahead", horizon_s=5), BuiltinPlant(_uneven_pace_loop(segment_speeds=False)),
                         seed=0, duration_s=1800, record_timing=False)
    assert _lateness(one_speed)[1] > 30
