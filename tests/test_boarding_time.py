"""Boarding time per rider (issue 12, item 4): ``boarding.board_time_s`` and the door rule that reads it.

The rule (docs/model.md, "Boarding time per rider"; ``rules.board_time_step``): the door serves one
rider at a time; a boarding starts when the door is free, someone waits, there is space and the bus
has a trip to run; each second the door works adds a second to the boarding's elapsed time; the
rider is on (boarded that second) when the elapsed time reaches its boarding time, the bus's n-th
boarding taking draw n of the bus's stream; a boarding in progress is abandoned when the bus
departs or the queue or the space runs out (the rider stays at the head of the queue, the draw is
used up). The hand-worked cases use the paper's ``bellaire`` (stop 1 due 150-170 s) and the
scripted process of ``conftest.py``, which gives bus h's n-th boarding ``board_times[(h, n)]`` s.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest

from oracle import assert_equals_oracle
from safestop import BuiltinPlant, builtin_scenario, make_policy, simulate
from safestop.control import LookaheadProblem, solve
from safestop.control.dp import _Solver
from safestop.errors import ScenarioError
from safestop.model import rules
from safestop.model.distributions import CountDistribution
from safestop.model.events import Boarded, Departed
from safestop.model.plant import DWELL, MOVE, BusState, PlantModel, PlantState, advance, initial_state
from safestop.model.randomness import ExogenousProcess
from safestop.model.scenario import Scenario
from safestop.policies.holding import scenario_for

TIMES = {"values": [1, 2, 3, 4], "cdf": [0.2, 0.6, 0.9, 1.0]}  # mean 2.3 s


def _with(data: dict[str, Any], **boarding: Any) -> Scenario:
    data = json.loads(json.dumps(data))
    data["boarding"].update(boarding)
    return Scenario.from_dict(data, source="test")


def _dwelling(model: PlantModel, t_s: int, queue: int, *, stop: int = 1, arrival_s: int = 150, onboard: int = 0,
              buses: int = 1) -> PlantState:
    state = PlantState(t_s, [BusState(h) for h in range(buses)], [0] * model.n_stops)
    state.queues[stop] = queue
    bus = state.buses[0]
    bus.mode, bus.stop, bus.arrival_s, bus.position_m = DWELL, stop, arrival_s, model.theta[stop]
    bus.traffic_mps = bus.traffic_draw_mps = 5.0
    bus.onboard = onboard
    return state


# --- the scenario field ----------------------------------------------------------------------------------


def test_the_field_reads_from_toml_and_json_and_writes_back(bellaire_data):
    sc = _with(bellaire_data, board_time_s=TIMES)
    assert sc.boarding.board_time_distribution().mean == pytest.approx(2.3)
    assert sc.boarding.mean_board_rate_pps == pytest.approx(1 / 2.3)
    text = sc.to_toml()
    assert "board_time_s = { values = [1, 2, 3, 4], cdf = [0.2, 0.6, 0.9, 1.0] }" in text
    assert Scenario.from_toml(text) == sc
    assert Scenario.from_dict(json.loads(sc.model_dump_json()), strict=True) == sc
    # a table of its own in a hand-written file
    hand = builtin_scenario("bellaire").to_toml() + "\n[boarding.board_time_s]\nvalues = [1, 2, 3, 4]\n" \
                                                    "cdf = [0.2, 0.6, 0.9, 1.0]\n"
    assert Scenario.from_toml(hand).boarding.board_time_s == sc.boarding.board_time_s
    # off by default, and the rate rule's scenario writes it as unset
    assert builtin_scenario("bellaire").boarding.board_time_s is None
    assert "# board_time_s = (unset)" in builtin_scenario("bellaire").to_toml()


@pytest.mark.parametrize(("times", "rate", "message"), [
    ({"values": [0, 2], "cdf": [0.5, 1.0]}, None,
     "`boarding.board_time_s.values[0]` must be greater than or equal to 1, got 0"),
    ({"values": [1, 2], "cdf": [1.0]}, None,
     "`boarding.board_time_s.values` and `boarding.board_time_s.cdf` must have the same, non-zero length"),
    ({"values": [], "cdf": []}, None,
     "`boarding.board_time_s.values` and `boarding.board_time_s.cdf` must have the same, non-zero length"),
    ({"values": [1, 2], "cdf": [0.5, 0.9]}, None, "`boarding.board_time_s.cdf` must end at 1, got 0.9"),
    ({"values": [1, 2], "cdf": [0.7, 0.5]}, None, "`boarding.board_time_s.cdf` must be non-decreasing from at least 0"),
    ({"values": [1.5], "cdf": [1.0]}, None, "`boarding.board_time_s.values[0]` must be an integer, got 1.5"),
    ({"values": [3601], "cdf": [1.0]}, None,
     "`boarding.board_time_s.values[0]` must be less than or equal to 3600, got 3601"),
    ({"values": [2]}, None, "missing key `boarding.board_time_s.cdf`"),
    ({"values": [2], "cdf": [1.0], "mean": 2}, None, "unknown key `boarding.board_time_s.mean`"),
    ({"values": [2], "cdf": [1.0]}, 1.0,
     "`boarding.board_rate_pps` must be left at its default 0.5 when boarding.board_time_s is set "
     "(board_time_s replaces it), got 1"),
])
def test_bad_boarding_times_are_one_line_errors_naming_the_field(bellaire_data, times, rate, message):
    data = json.loads(json.dumps(bellaire_data))
    data["boarding"]["board_time_s"] = times
    if rate is not None:
        data["boarding"]["board_rate_pps"] = rate
    with pytest.raises(ScenarioError) as err:
        Scenario.from_dict(data, strict=True)
    assert str(err.value) == f"scenario: {message}"
    assert "\n" not in str(err.value)


def test_a_copy_of_a_scenario_with_boarding_times_validates_again(bellaire_data):
    # policies, compare and the envs copy a scenario through model_dump: board_rate_pps is in it
    sc = _with(bellaire_data, board_time_s=TIMES)
    headway = scenario_for(sc, make_policy("forward-headway"))
    assert headway.operations.mode == "headway" and headway.boarding == sc.boarding


def test_the_command_line_shows_the_boarding_times_and_refuses_bad_ones_in_one_line(bellaire_data, tmp_path,
                                                                                    capsys):
    from cli_support import run_cli

    good = tmp_path / "good.toml"
    good.write_text(_with(bellaire_data, board_time_s=TIMES).to_toml(), encoding="utf-8")
    code, out, _ = run_cli(capsys, "scenario", "show", str(good))
    assert code == 0 and "boarding 1-4 s a rider (mean 2.3 s)" in out
    bad = tmp_path / "bad.toml"
    bad.write_text(good.read_text(encoding="utf-8").replace("values = [1, 2, 3, 4]", "values = [0, 2, 3, 4]"),
                   encoding="utf-8")
    code, _, err = run_cli(capsys, "scenario", "validate", str(bad))
    assert code == 2 and err == (f"safestop: {bad}: `boarding.board_time_s.values[0]` must be greater than or "
                                 "equal to 1, got 0\n")


def test_the_reproduce_fast_boarding_check_replaces_boarding_times_by_its_rate(bellaire_data):
    from safestop.experiments.reproduce.run import _with_board_rate, fast_boarding_rate

    sc = _with(bellaire_data, board_time_s=TIMES)
    rate = fast_boarding_rate(sc)
    assert rate is not None and rate > sc.boarding.mean_board_rate_pps
    fast = _with_board_rate(sc, rate)
    assert fast.boarding.board_time_s is None and fast.boarding.board_rate_pps == rate


# --- the rule, clause by clause ----------------------------------------------------------------------------


def test_the_rule_functions():
    assert rules.board_time_step(3, 5, 0, True) == 1  # a free door starts a boarding
    assert rules.board_time_step(3, 5, 2, True) == 3  # each second of work adds one
    for queue, space, can in ((0, 5, True), (3, 0, True), (3, 5, False)):
        assert rules.board_time_step(queue, space, 2, can) == 0  # idle: a boarding in progress is abandoned
    assert rules.board_time_end(3, True) == (1, 0) and rules.board_time_end(3, False) == (0, 3)
    dist = CountDistribution.from_cdf(TIMES["values"], TIMES["cdf"])
    hazards = [rules.boarding_hazard(dist, e) for e in (1, 2, 3, 4)]
    assert hazards == pytest.approx([0.2, 0.4 / 0.8, 0.3 / 0.4, 1.0])
    # the hazards rebuild the distribution: P(s = e) = h(e) * prod_{j<e} (1 - h(j))
    survive, pmf = 1.0, []
    for h in hazards:
        pmf.append(survive * h)
        survive *= 1.0 - h
    assert pmf == pytest.approx(dist.probs.tolist(), abs=1e-15)
    assert rules.boarding_hazard(CountDistribution.from_cdf([2, 4], [0.5, 1.0]), 3) == 0.0


def test_one_rider_at_a_time_each_on_when_its_time_is_up(make_scenario, scripted, driver):
    model = PlantModel(make_scenario(boarding={"board_time_s": TIMES}))
    state = _dwelling(model, 150, 5)
    exo = scripted(board_times={(0, 0): 3, (0, 1): 1, (0, 2): 2, (0, 3): 4, (0, 4): 1})
    drv = driver(model, state, exo)
    drv.run(12)
    boarded = drv.of_kind(Boarded)
    # 150-152 the first rider (3 s), 153 the second (1 s), 154-155 the third, 156-159 the fourth, 160 the fifth
    assert [(ev.t_s, ev.n, ev.boarding_time_s) for ev in boarded] == [
        (152, 1, 3), (153, 1, 1), (155, 1, 2), (159, 1, 4), (160, 1, 1)]
    # the n-th boarding the door starts asks draw n, once a second of work, with the elapsed seconds
    assert exo.boarding_calls == [(0, 0, 1), (0, 0, 2), (0, 0, 3), (0, 1, 1), (0, 2, 1), (0, 2, 2),
                                  (0, 3, 1), (0, 3, 2), (0, 3, 3), (0, 3, 4), (0, 4, 1)]
    assert state.buses[0].boardings == 5 and state.buses[0].onboard == 5 and state.queues[1] == 0


def test_a_rider_counts_as_boarded_in_the_second_its_boarding_completes(make_scenario, scripted, driver):
    model = PlantModel(make_scenario(boarding={"board_time_s": TIMES}))
    state = _dwelling(model, 150, 1)
    drv = driver(model, state, scripted(board_times={(0, 0): 2}))
    drv.step([0])
    assert state.buses[0].onboard == 0 and state.queues[1] == 1 and state.buses[0].board_elapsed_s == 1
    drv.step([0])
    assert state.buses[0].onboard == 1 and state.queues[1] == 0 and state.buses[0].board_elapsed_s == 0
    assert [ev.t_s for ev in drv.of_kind(Boarded)] == [151]


def test_no_boarding_starts_without_a_queue_space_or_a_trip(make_scenario, scripted, driver):
    model = PlantModel(make_scenario(boarding={"board_time_s": TIMES, "capacity": 3}))
    for queue, onboard, ordinal in ((0, 0, 0), (4, 3, 0), (4, 0, 99)):
        state = _dwelling(model, 150, queue, onboard=onboard)
        state.buses[0].ordinal = ordinal  # 99: past its last trip, parked
        exo = scripted()
        driver(model, state, exo).step([0])
        assert exo.boarding_calls == [] and state.buses[0].boardings == 0 and state.queues[1] == queue


def test_a_departure_abandons_the_boarding_in_progress_and_uses_its_draw_up(make_scenario, scripted, driver):
    model = PlantModel(make_scenario(boarding={"board_time_s": TIMES}))
    state = _dwelling(model, 165, 2, arrival_s=150)
    exo = scripted(board_times={(0, 0): 3, (0, 1): 4, (0, 2): 2})
    drv = driver(model, state, exo)
    drv.run(5)  # 165-167 the first rider, 168-169 two seconds of the second's 4; departs at 170
    assert [ev.t_s for ev in drv.of_kind(Boarded)] == [167]
    assert state.buses[0].board_elapsed_s == 2
    drv.step([1])
    (dep,) = drv.of_kind(Departed)
    assert dep.t_s == 170 and dep.left_behind == 1  # the rider stays at the head of the queue
    bus = state.buses[0]
    assert bus.mode == MOVE and bus.board_elapsed_s == 0 and bus.boardings == 2
    # at the next stop the door starts the bus's third boarding: draw 2, not draw 1 again
    state.queues[2] = 1
    drv.run_until(lambda s: s.buses[0].mode == DWELL)
    drv.run(2)
    assert exo.boarding_calls[-2:] == [(0, 2, 1), (0, 2, 2)]
    assert state.buses[0].onboard == 2


def test_a_queue_that_runs_out_abandons_the_boarding_in_progress(make_scenario, scripted, driver):
    # Two buses at stop 1: bus 1 (there first, served first) works on a 10 s boarding while bus 0 boards
    # the queue's two riders in a second each; then the queue is empty and bus 1's boarding is abandoned.
    model = PlantModel(make_scenario(timetable={"buses": 2}, boarding={"board_time_s": TIMES}))
    state = _dwelling(model, 152, 2, arrival_s=152, buses=2)
    other = state.buses[1]
    other.mode, other.stop, other.arrival_s, other.position_m = DWELL, 1, 150, model.theta[1]
    other.traffic_mps = other.traffic_draw_mps = 5.0
    other.board_elapsed_s, other.boardings = 2, 1  # two seconds into its first boarding
    exo = scripted(board_times={(1, 0): 10, (0, 0): 1, (0, 1): 1})
    drv = driver(model, state, exo)
    drv.run(2)
    assert [(ev.bus, ev.t_s) for ev in drv.of_kind(Boarded)] == [(0, 152), (0, 153)]
    assert other.board_elapsed_s == 4
    drv.run(1)
    assert other.board_elapsed_s == 0 and other.onboard == 0 and other.boardings == 1
    state.queues[1] = 1  # a new rider: bus 1 starts its second boarding, with draw 1
    drv.run(1)
    assert (1, 1, 1) in exo.boarding_calls


def test_at_most_one_rider_a_second(make_scenario, scripted, driver):
    model = PlantModel(make_scenario(boarding={"board_time_s": {"values": [1], "cdf": [1.0]}}))
    state = _dwelling(model, 150, 8)
    drv = driver(model, state, scripted())
    drv.run(5)
    assert [(ev.t_s, ev.n) for ev in drv.of_kind(Boarded)] == [(t, 1) for t in range(150, 155)]


def test_the_real_process_draws_the_nth_boarding_from_the_buses_own_stream(bellaire_data):
    sc = _with(bellaire_data, board_time_s=TIMES)
    dist = sc.boarding.board_time_distribution()
    a, b = ExogenousProcess(sc, 11), ExogenousProcess(sc, 11)
    times_a = [min(e for e in range(1, 5) if a.boarding_done(0, n, e, dist)) for n in range(200)]
    times_b = [min(e for e in range(1, 5) if b.boarding_done(0, n, e, dist)) for n in reversed(range(200))]
    assert times_a == times_b[::-1]  # draw n is the same whatever is asked first
    counts = np.bincount(times_a, minlength=5)[1:] / 200
    assert counts == pytest.approx([0.2, 0.4, 0.3, 0.1], abs=0.1)
    # its own stream: the arrival, alighting and traffic draws are those of the three streams before it
    old = np.random.SeedSequence(11).spawn(3)
    u = np.random.Generator(np.random.PCG64(old[1].spawn(1)[0])).random(3)
    plain = ExogenousProcess(builtin_scenario("bellaire"), 11)
    assert [plain.alighting(0, v) for v in range(3)] == [sc.alighting.distribution().quantile(x) for x in u]
    assert [a.arrivals(m, 60) for m in range(4)] == [plain.arrivals(m, 60) for m in range(4)]


# --- a fixed boarding time is the rate rule -----------------------------------------------------------------


def _tables(sc: Scenario, policy: str, seed: int, duration_s: int, **params: Any) -> tuple[dict[str, str], float]:
    pol = make_policy(policy, **params)
    result = simulate(pol, BuiltinPlant(scenario_for(sc, pol)), seed=seed, duration_s=duration_s,
                      record_timing=False)
    out = {}
    for name, table in result.tables.items():
        out[name] = table.drop(columns=["decision_ms", "boarding_time_s"], errors="ignore").to_csv(index=False)
    return out, float(result.cost.sum())


@pytest.mark.parametrize(("seconds", "rate"), [(2, 0.5), (1, 1.0), (3, 1 / 3)])
@pytest.mark.parametrize(("scenario", "policy", "params"), [
    ("bellaire", "baseline", {}),
    ("bellaire", "lookahead", {"horizon_s": 5}),
    ("bellaire-4bus", "forward-headway", {}),
    ("bellaire-4bus", "lookahead", {"horizon_s": 5}),
])
def test_a_fixed_boarding_time_of_s_is_the_rate_rule_at_one_over_s(scenario, policy, params, seconds, rate):
    data = builtin_scenario(scenario).model_dump()
    data["boarding"]["board_rate_pps"] = rate
    by_rate = Scenario.from_dict(data)
    data["boarding"]["board_rate_pps"] = 0.5
    data["boarding"]["board_time_s"] = {"values": [seconds], "cdf": [1.0]}
    by_time = Scenario.from_dict(data)
    duration = 1200
    assert _tables(by_time, policy, 4, duration, **params) == _tables(by_rate, policy, 4, duration, **params)


def test_the_measured_seconds_per_boarding_of_a_fixed_time(bellaire_data):
    sc = _with(bellaire_data, board_time_s={"values": [2], "cdf": [1.0]})
    result = simulate(make_policy("baseline"), BuiltinPlant(sc), seed=2, duration_s=1200, record_timing=False)
    deps = result.tables["departures"]
    assert (deps["boarding_time_s"] == 2 * deps["boarded"]).all()
    assert all(s["mean_boarding_time_s"] == 2.0 for s in result.summary["stops"] if s["boarded"])
    assert result.summary["totals"]["mean_boarding_time_s"] == 2.0
    # without the option the tables and the summary are as they always were
    plain = simulate(make_policy("baseline"), BuiltinPlant(builtin_scenario("bellaire")), seed=2, duration_s=60)
    assert "boarding_time_s" not in plain.tables["departures"] and "mean_boarding_time_s" not in plain.summary["totals"]
    assert all("mean_boarding_time_s" not in s for s in plain.summary["stops"])


# --- random boarding times in runs --------------------------------------------------------------------------


class _Logged:
    """The run's exogenous process, logging every boarding draw's answer: (bus, n, elapsed_s, done)."""

    def __init__(self, exo: ExogenousProcess) -> None:
        self.exo, self.log = exo, []

    def arrivals(self, stop: int, t_s: int) -> int:
        return self.exo.arrivals(stop, t_s)

    def alighting(self, bus: int, visit: int, dist: CountDistribution | None = None) -> int:
        return self.exo.alighting(bus, visit, dist)

    def traffic(self, bus: int, ordinal: int) -> float:
        return self.exo.traffic(bus, ordinal)

    def boarding_done(self, bus: int, n: int, elapsed_s: int, dist: CountDistribution) -> bool:
        done = self.exo.boarding_done(bus, n, elapsed_s, dist)
        self.log.append((bus, n, elapsed_s, done))
        return done


def _drive(sc: Scenario, policy: str, seed: int, duration_s: int, **params: Any) -> _Logged:
    pol = make_policy(policy, **params)
    model = PlantModel(scenario_for(sc, pol))
    exo = _Logged(ExogenousProcess(model.scenario, seed))
    state = initial_state(model, exo)
    pol.reset(model)
    for _ in range(duration_s):
        advance(model, state, pol.decide(state), exo)
    return exo


def test_two_policies_see_the_same_boarding_time_for_each_buses_nth_boarding():
    data = builtin_scenario("bellaire-4bus").model_dump()
    data["boarding"]["board_time_s"] = TIMES
    sc = Scenario.from_dict(data)
    a = _drive(sc, "baseline", 5, 1500)
    b = _drive(sc, "lookahead", 5, 1500, horizon_s=5)
    done_a = {(h, n): e for h, n, e, done in a.log if done}
    done_b = {(h, n): e for h, n, e, done in b.log if done}
    both = done_a.keys() & done_b.keys()
    assert len(both) > 100
    assert all(done_a[k] == done_b[k] for k in both)
    # and a boarding abandoned under one policy had not reached its time under the other
    longest_b = {}
    for h, n, e, _ in b.log:
        longest_b[(h, n)] = max(e, longest_b.get((h, n), 0))
    assert all(longest_b[k] < done_a[k] for k in done_a.keys() & longest_b.keys() if k not in done_b)


def test_the_long_run_seconds_per_boarding_is_the_mean_boarding_time(bellaire_data):
    # A long extra dwell lets every bus clear its queue, so no boarding is abandoned and the completed
    # boardings are an unbiased sample of the distribution (mean 2.3 s, sd 0.9 s).
    data = json.loads(json.dumps(bellaire_data))
    data["operations"] = {"extra_dwell_s": 600, "max_late_dwell_s": 600}
    data["timetable"]["service_span_s"] = 10_800
    sc = _with(data, board_time_s=TIMES)
    result = simulate(make_policy("baseline"), BuiltinPlant(sc), seed=8, duration_s=10_800, record_timing=False)
    totals = result.summary["totals"]
    deps = result.tables["departures"]
    boarded = int(deps["boarded"].sum())
    assert boarded == totals["boarded"] > 1200
    assert deps["left_behind"].sum() == 0  # no departure cut a boarding short
    sd = 0.9
    assert abs(totals["mean_boarding_time_s"] - 2.3) < 4 * sd / np.sqrt(boarded)
    per_stop = [s["mean_boarding_time_s"] for s in result.summary["stops"] if s["boarded"] > 200]
    assert len(per_stop) == 4 and all(abs(m - 2.3) < 4 * sd / np.sqrt(200) for m in per_stop)


def test_the_same_seed_gives_byte_identical_tables(bellaire_data):
    data = builtin_scenario("bellaire-4bus").model_dump()
    data["boarding"]["board_time_s"] = TIMES
    sc = Scenario.from_dict(data)
    assert _tables(sc, "lookahead", 9, 900, horizon_s=5) == _tables(sc, "lookahead", 9, 900, horizon_s=5)
    assert _tables(sc, "lookahead", 9, 900, horizon_s=5) != _tables(sc, "lookahead", 10, 900, horizon_s=5)


# --- the exact program against the oracle --------------------------------------------------------------------


def _oracle_model(data: dict[str, Any], times: dict[str, list[Any]] | None = TIMES, **ops: Any) -> PlantModel:
    data = json.loads(json.dumps(data))
    data["operations"] = {**data.get("operations", {}), **ops}
    data["demand"] = {"period_s": 4, "values": [0, 1], "cdf": [0.5, 1.0]}
    data["alighting"] = {"values": [0, 1], "cdf": [0.6, 1.0]}
    if times is not None:
        data["boarding"]["board_time_s"] = times
    return PlantModel(Scenario.from_dict(data))


def _agree(model: PlantModel, state: PlantState, horizon_s: int) -> float:
    return assert_equals_oracle(model, state, horizon_s).expected_cost


@pytest.mark.parametrize("elapsed", [0, 1, 3])
@pytest.mark.parametrize("t_s", [160, 166])
def test_the_program_equals_the_oracle_dwelling_with_a_queue(bellaire_data, t_s, elapsed):
    model = _oracle_model(bellaire_data)
    state = _dwelling(model, t_s, 3, onboard=2)
    state.buses[0].board_elapsed_s = elapsed
    _agree(model, state, 7)


def test_the_program_equals_the_oracle_for_a_bus_arriving_within_the_horizon(bellaire_data):
    # 5 m before stop 1's zone at level 1: in the zone in two seconds, boards at 5 s and more of door time
    model = _oracle_model(bellaire_data)
    for t_s, horizon in ((150, 7), (166, 8)):  # the departure after the horizon's end (the approach), and before
        state = PlantState(t_s, [BusState(0)], [0, 2, 0, 0])
        bus = state.buses[0]
        bus.mode, bus.stop, bus.level, bus.onboard = MOVE, 1, 1, 2
        bus.traffic_mps = bus.traffic_draw_mps = 5.0
        bus.position_m = model.zone_start(bus) - 5.0
        _agree(model, state, horizon)


def test_the_renewal_door_of_a_long_queue_equals_the_oracle(bellaire_data, monkeypatch):
    # A queue longer than the boardings the horizon can hold: the arrival's value is the renewal
    # closed form (the door works every second), checked against the oracle through the approach.
    model = _oracle_model(bellaire_data)
    used: list[float | None] = []
    renewal = _Solver._arrival_renewal

    def spy(self: _Solver, k_a: int, pos: float, queue: float) -> float | None:
        used.append(renewal(self, k_a, pos, queue))
        return used[-1]

    monkeypatch.setattr(_Solver, "_arrival_renewal", spy)
    for t_s, queue in ((150, 12), (150, 3)):
        state = PlantState(t_s, [BusState(0)], [0, queue, 0, 0])
        bus = state.buses[0]
        bus.mode, bus.stop, bus.level, bus.onboard = MOVE, 1, 1, 2
        bus.traffic_mps = bus.traffic_draw_mps = 5.0
        bus.position_m = model.zone_start(bus) - 5.0
        used.clear()
        _agree(model, state, 8)
        # a long queue: every arrival second in closed form; a short one only where at most 3 seconds are
        # left, the general program before
        assert used and (all(v is not None for v in used) if queue == 12 else None in used)


@pytest.mark.parametrize("elapsed", [0, 2])
def test_the_program_equals_the_oracle_in_headway_mode_where_the_release_waits_for_the_door(bellaire_data, elapsed):
    # Headway mode: once its scheduled dwell is over the bus may leave only when its doors are done,
    # which is when the boarding in progress and the queue behind it are through.
    model = _oracle_model(bellaire_data, mode="headway", max_hold_s=30)
    state = _dwelling(model, 168, 2, onboard=1)
    state.buses[0].board_elapsed_s = elapsed
    _agree(model, state, 7)


def test_the_program_equals_the_oracle_on_random_small_cases():
    from test_controller import _small_scenario

    rng = np.random.default_rng(1212)
    checked = 0
    while checked < 12:
        data = _small_scenario(rng, tiny=True).model_dump()
        n = int(rng.integers(1, 3))
        values = sorted(rng.choice(np.arange(1, 5), size=n, replace=False).tolist())
        cdf = np.cumsum(rng.dirichlet(np.ones(n))).tolist()
        cdf[-1] = 1.0
        data["boarding"]["board_rate_pps"] = 0.5
        data["boarding"]["board_time_s"] = {"values": values, "cdf": cdf}
        sc = Scenario.from_dict(data)
        model = PlantModel(sc)
        exo = ExogenousProcess(sc, int(rng.integers(0, 10**6)))
        state = initial_state(model, exo)
        for _ in range(int(rng.integers(5, 150))):
            advance(model, state, [int(rng.choice(model.feasible_levels(state, state.buses[0])))], exo)
        if state.buses[0].mode != DWELL and rng.random() < 0.5:
            continue
        _agree(model, state, int(rng.integers(3, 7)))
        checked += 1


def test_a_fixed_boarding_time_gives_the_rate_rules_expectation(bellaire_data):
    for seconds, rate in ((2, 0.5), (1, 1.0)):
        data = json.loads(json.dumps(bellaire_data))
        data["boarding"]["board_rate_pps"] = rate
        by_rate = _oracle_model(data, times=None)
        by_time = _oracle_model(bellaire_data, times={"values": [seconds], "cdf": [1.0]})
        for t_s in (150, 160, 166):
            state = _dwelling(by_rate, t_s, 4, onboard=2)
            cost_rate = solve(LookaheadProblem(by_rate, state, 0, 9)).expected_cost
            assert _agree(by_time, state, 9) == cost_rate


def test_the_deterministic_door_is_used_only_for_a_single_boarding_time(bellaire_data):
    state = _dwelling(_oracle_model(bellaire_data), 150, 20)
    random = _Solver(LookaheadProblem(_oracle_model(bellaire_data), state, 0, 9))
    assert random._arrival_without_chance(152, 600.0, 20.0) is None
    fixed_model = _oracle_model(bellaire_data, times={"values": [2], "cdf": [1.0]})
    fixed = _Solver(LookaheadProblem(fixed_model, state, 0, 9))
    data = json.loads(json.dumps(bellaire_data))
    data["boarding"]["board_rate_pps"] = 0.5
    rate = _Solver(LookaheadProblem(_oracle_model(data, times=None), state, 0, 9))
    assert fixed._arrival_without_chance(152, 600.0, 20.0) == rate._arrival_without_chance(152, 600.0, 20.0)
    assert fixed._arrival_without_chance(152, 600.0, 20.0) is not None
