"""Start-up (issue 12): the virtual-bus start of arrivals and the measurement window (warm-up)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from safestop.cli.main import FLAGS, main
from safestop.errors import ConfigError, ScenarioError
from safestop.experiments.compare.run import compare, parse_policies, with_startup
from safestop.model.builtin import builtin_scenario, corridor_scenario
from safestop.model.plant import PlantModel
from safestop.model.randomness import ExogenousProcess
from safestop.model.scenario import Scenario
from safestop.model.startup import arrival_start_s
from safestop.plants.builtin import BuiltinPlant
from safestop.policies import make_policy
from safestop.policies.holding import scenario_for
from safestop.sim.measure_window import measured_trips, window_tables
from safestop.sim.service_measures import headway_table
from safestop.sim.simulator import simulate

H = 146.25  # bellaire-4bus


def with_start(name: str, **startup: object) -> Scenario:
    data = builtin_scenario(name).model_dump()
    data["startup"] = {**data["startup"], **startup}
    return Scenario.from_dict(data)


# --- the virtual bus ------------------------------------------------------------------------
def test_the_virtual_bus_runs_one_headway_ahead_of_the_first_trip() -> None:
    sc = with_start("bellaire-4bus", arrivals="after_virtual_bus")
    model = PlantModel(sc)
    # trip 0 leaves the depot at 30 s, stop 1 at 170 s, stop 2 at 320 s, stop 3 at 465 s
    assert model.timetable.departure_s[0].tolist() == [30, 170, 320, 465]
    assert model.arrivals_start_s == [round(30 - H), round(170 - H), round(320 - H), round(465 - H)]
    # a virtual bus that holds 10 s at every street stop is 10 s later at each stop after the first
    held = PlantModel(with_start("bellaire-4bus", arrivals="after_virtual_bus", virtual_hold_s=10))
    assert held.arrivals_start_s == [round(30 - H), round(170 - H), round(330 - H), round(485 - H)]
    assert arrival_start_s(builtin_scenario("bellaire-4bus"), model.timetable) is None


def test_before_the_virtual_bus_a_stop_expects_nobody() -> None:
    """The controllers' expectation (PlantModel.batch_distribution) agrees with the draws."""
    sc = with_start("bellaire-4bus", arrivals="after_virtual_bus")
    model = PlantModel(sc)
    exo = ExogenousProcess(sc, 0)
    start = model.arrivals_start_s
    assert start is not None
    assert start[0] < 0  # the depot: the virtual bus left it before 0 s, so its riders arrive from the start
    for m in range(1, model.n_stops):
        before = (start[m] // 60) * 60
        after = (start[m] // 60 + 1) * 60
        assert model.batch_distribution(m, before).mean == 0.0 == exo.batch_distribution(m, before).mean
        assert exo.arrivals(m, before) == 0
        assert model.batch_distribution(m, after).mean == pytest.approx(2.09)  # the paper's batch mean
        assert exo.batch_distribution(m, after).mean == model.batch_distribution(m, after).mean


def test_the_virtual_bus_only_decides_from_when_the_draws_count() -> None:
    """Common random numbers: with the start, a seed's passengers are the same ones, less the early batches."""
    plain, started = builtin_scenario("bellaire-peak"), with_start("bellaire-peak", arrivals="after_virtual_bus")
    for name in ("no-control", "forward-headway"):
        policy = make_policy(name)
        a = simulate(policy, BuiltinPlant(scenario_for(plain, policy)), seed=7,
                     record_timing=False).tables["passengers"]
        policy = make_policy(name)
        # the policy's virtual bus holds as its buses do (forward-headway: its 20 s slack a stop)
        adapted = scenario_for(started, policy)
        start = PlantModel(adapted).arrivals_start_s
        assert start is not None
        b = simulate(policy, BuiltinPlant(adapted), seed=7, record_timing=False).tables["passengers"]
        late = a[a["arrival_s"].to_numpy() > np.asarray(start)[a["stop"].to_numpy()]]
        counts = late.groupby(["stop", "arrival_s"]).size()
        pd.testing.assert_series_equal(counts, b.groupby(["stop", "arrival_s"]).size())
        assert len(b) < len(a)


def test_with_a_warm_start_the_first_bus_finds_one_headway_of_riders() -> None:
    """A 10-stop corridor: without the start the first bus meets queues that built up since 0 s."""
    policy = make_policy("no-control")
    warm = corridor_scenario(stops=10, hours=1.0)
    data = warm.model_dump()
    data["startup"]["arrivals"] = "from_start"
    cold = Scenario.from_dict(data)
    boarded = {}
    for label, sc in (("warm", warm), ("cold", cold)):
        deps = simulate(policy, BuiltinPlant(sc), seed=0, duration_s=2000, record_timing=False).tables["departures"]
        boarded[label] = deps[(deps["trip"] == 0) & deps["stop"].between(1, 9)].set_index("stop")["boarded"]
    assert boarded["warm"].max() <= 40  # about 20 riders, one headway's worth at 4 a minute
    assert boarded["cold"][9] > 45  # the queue of the 800 s or more since 0 s


# --- the measurement window -------------------------------------------------------------------
def test_the_measures_cover_the_window_only() -> None:
    sc = with_start("bellaire-4bus", warmup_s=1200, measure_until_s=2700)
    policy = make_policy("no-control")
    sc = scenario_for(sc, policy)
    result = simulate(policy, BuiltinPlant(sc), seed=2, record_timing=False)
    model = PlantModel(sc)
    tables, summary = result.tables, result.summary
    pax = tables["passengers"]
    inside = pax[(pax["arrival_s"] >= 1200) & (pax["arrival_s"] < 2700)]
    assert summary["totals"]["arrived"] == len(inside) < len(pax)
    waits = (inside["board_s"].dropna().astype("int64") - inside.loc[inside["board_s"].notna(), "arrival_s"])
    assert summary["service"]["route"]["mean_wait_s"] == pytest.approx(float(waits.mean()))
    stops = tables["stops"]
    assert summary["totals"]["passenger_seconds"] == float(
        stops.loc[(stops["t_s"] >= 1200) & (stops["t_s"] < 2700), "waiting"].sum())
    # headways between the trips dispatched in the window (scheduled depot departure in [1200, 2700))
    keep = measured_trips(model)
    starts = model.timetable.departure_s[:, 0]
    assert keep.tolist() == ((starts >= 1200) & (starts < 2700)).tolist()
    deps = tables["departures"]
    mine = deps[deps["trip"].isin(np.flatnonzero(keep).tolist())]
    heads = headway_table(mine)
    for m in range(model.n_stops):
        assert summary["service"]["stops"][m]["headways"] == int((heads["stop"] == m).sum())
    assert summary["window"]["warmup_s"] == 1200
    windowed = window_tables(model, tables)
    assert windowed["trajectory"] is tables["trajectory"]  # the tables themselves are never cut
    assert len(windowed["departures"]) == len(mine)


def test_without_a_window_nothing_changes() -> None:
    sc = builtin_scenario("bellaire")
    result = simulate(make_policy("baseline"), BuiltinPlant(sc), seed=1, duration_s=900, record_timing=False)
    assert window_tables(PlantModel(sc), result.tables) is result.tables
    assert "window" not in result.summary


@pytest.mark.parametrize(("startup", "match"), [
    ({"warmup_s": 600, "measure_until_s": 600}, r"`startup.measure_until_s` must be after startup.warmup_s"),
    ({"arrivals": "later"}, r"`startup.arrivals`"),
    ({"warmup_s": -1}, r"`startup.warmup_s`"),
    ({"virtual_hold_s": -5}, r"`startup.virtual_hold_s`"),
])
def test_bad_startup_is_a_one_line_error(startup: dict[str, object], match: str) -> None:
    data = builtin_scenario("bellaire").model_dump()
    data["startup"] = {**data["startup"], **startup}
    with pytest.raises(ScenarioError, match=match):
        Scenario.from_dict(data)


def test_the_startup_section_round_trips_through_toml() -> None:
    sc = builtin_scenario("corridor-35")
    text = sc.to_toml()
    assert "[startup]" in text and 'arrivals = "after_virtual_bus"' in text
    assert Scenario.from_toml(text) == sc


def test_the_corridor_is_the_testbed_corridor() -> None:
    sc = builtin_scenario("corridor-35")
    assert sc.n_stops == 36 and sc.route.loop_length_m == 36_000
    assert sc.run_times == [50] * 36 and sc.headway == 300
    model = PlantModel(sc)
    assert model.timetable.n_trips == 48 and model.n_buses == 48  # one bus a trip, none reused
    assert model.timetable.departure_s[:, 0].tolist() == list(range(300, 14401, 300))
    assert int(measured_trips(model).sum()) == 20  # dispatched 3000 s to 8700 s
    assert [model.batch_distribution(m, 20_000).mean for m in (0, 1, 34, 35)] == pytest.approx(
        [0.0, 4 / 60, 4 / 60, 0.0])
    assert corridor_scenario(stops=10, hours=3).n_stops == 11
    # as the testbed ships it: link times N(50, 5) s, boarding times N(2, 0.5) s rounded to the second
    assert sc.traffic.link_time_cv == 0.1
    assert sc.boarding.board_time_s is not None and sc.boarding.board_time_s.values == [1, 2, 3]
    assert model.board_time is not None and model.board_time.mean == pytest.approx(2.0, abs=1e-3)
    quiet = corridor_scenario(noise=False)
    assert quiet.traffic.link_time_cv == 0 and quiet.boarding.board_time_s is None


def link_times(sc: Scenario, seed: int) -> np.ndarray:
    """Seconds from each departure to the next arrival of the same bus (the runs over the links)."""
    deps = simulate(make_policy("no-control"), BuiltinPlant(sc), seed=seed, duration_s=2400,
                    record_timing=False).tables["departures"].dropna(subset=["departure_s"])
    deps = deps.sort_values(["bus", "arrival_s"])
    runs = deps.groupby("bus")["arrival_s"].shift(-1) - deps["departure_s"]
    return runs.dropna().to_numpy(float)


def test_link_noise_draws_each_run_over_a_link_from_its_own_stream() -> None:
    """traffic.link_time_cv: the run times spread by about the cv; arrivals and draws stay the seed's."""
    quiet = corridor_scenario(stops=6, hours=1.0, noise=False)
    data = quiet.model_dump()
    data["traffic"]["link_time_cv"] = 0.1
    data["route"]["zone_half_width_m"] = 25.0  # room for a faster run's 1 s step
    noisy = Scenario.from_dict(data)
    fixed, drawn = link_times(quiet, 0), link_times(noisy, 0)
    assert np.ptp(fixed) <= 1  # 50 s runs give or take the zone's second
    assert drawn.std() / drawn.mean() == pytest.approx(0.1, abs=0.03) and drawn.mean() == pytest.approx(50, abs=2)
    assert not np.array_equal(link_times(noisy, 1), drawn)  # another seed, other runs
    assert np.array_equal(link_times(noisy, 0), drawn)  # the same seed, the same runs
    # the link draws come from a stream of their own: the riders' arrivals are the seed's as without them
    a = simulate(make_policy("no-control"), BuiltinPlant(quiet), seed=0, duration_s=2400,
                 record_timing=False).tables["passengers"]
    b = simulate(make_policy("no-control"), BuiltinPlant(noisy), seed=0, duration_s=2400,
                 record_timing=False).tables["passengers"]
    assert a.groupby(["stop", "arrival_s"]).size().equals(b.groupby(["stop", "arrival_s"]).size())


def test_link_noise_needs_a_zone_a_faster_run_fits() -> None:
    """With link noise a fixed factor may be beaten: the zone bounds the fastest run, as for drawn factors."""
    data = corridor_scenario(stops=4, hours=1.0, noise=False).model_dump()
    data["traffic"]["link_time_cv"] = 0.1
    sc = Scenario.from_dict(data)
    assert sc.max_traffic_mps == 20.0  # the zone (20 m) allows no faster step: runs are only slowed
    data["route"]["zone_half_width_m"] = 25.0
    assert Scenario.from_dict(data).max_traffic_mps == 50.0
    data["traffic"]["link_time_cv"] = -0.1
    with pytest.raises(ScenarioError, match="link_time_cv"):
        Scenario.from_dict(data)


# --- compare and the command line -------------------------------------------------------------
def test_compare_overrides_the_startup_and_says_which_it_used(tmp_path: Path) -> None:
    out = tmp_path / "cmp"
    result = compare(builtin_scenario("bellaire-4bus"), parse_policies("no-control,forward-headway"), runs=2,
                     duration_s=900, workers=1, timing=False, out=out, warmup_s=300, arrivals="after_virtual_bus")
    assert result.scenario.startup.warmup_s == 300
    assert result.scenario.startup.arrivals == "after_virtual_bus"
    text = (out / "report.md").read_text()
    assert "after_virtual_bus" in text and "warm-up 300 s" in text
    first = result.runs("no-control")[0].summary
    assert first["window"]["warmup_s"] == 300
    plain = compare(builtin_scenario("bellaire-4bus"), parse_policies("no-control"), runs=1, duration_s=300,
                    workers=1, timing=False, out=tmp_path / "plain")
    assert "no warm-up" in (tmp_path / "plain" / "report.md").read_text()
    assert plain.scenario.startup.arrivals == "from_start"


@pytest.mark.parametrize(("kwargs", "field", "match"), [
    ({"warmup_s": -3}, "warmup_s", r"^--warmup must be a number of seconds from 0 to 604800, got -3$"),
    ({"warmup_s": 10**9}, "warmup_s", r"^--warmup must be a number of seconds from 0 to 604800, got 1000000000$"),
    ({"warmup_s": True}, "warmup_s", r"^--warmup must be a number of seconds from 0 to 604800, got True$"),
    ({"arrivals": "soon"}, "arrivals", r"^--arrivals must be one of from_start, after_virtual_bus, got 'soon'$"),
])
def test_bad_startup_options(kwargs: dict[str, object], field: str, match: str) -> None:
    # the library names the field; the command line words the same error with the flag
    with pytest.raises(ConfigError) as info:
        with_startup(builtin_scenario("bellaire"), **kwargs)  # type: ignore[arg-type]
    assert info.value.field == field
    assert str(info.value).startswith(f"`{field}` must be ")
    assert re.match(match, info.value.worded(FLAGS))


def test_cli_compare_takes_the_startup_flags(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cmp"
    main(["compare", "--scenario", "bellaire", "--policies", "no-control", "--runs", "2", "--duration", "600",
          "--workers", "1", "--out", str(out), "--no-timing", "--warmup", "120", "--arrivals", "after_virtual_bus"])
    text = (out / "report.md").read_text()
    assert "--warmup 120 --arrivals after_virtual_bus" in text
    capsys.readouterr()
    with pytest.raises(SystemExit) as info:
        main(["compare", "--scenario", "bellaire", "--runs", "2", "--out", str(tmp_path / "bad"),
              "--arrivals", "never"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("safestop: --arrivals must be") and err.count("\n") == 1
    # a warm-up as long as the run leaves the measures nothing: refused by the flag, nothing written
    with pytest.raises(SystemExit) as info:
        main(["compare", "--scenario", "bellaire", "--policies", "no-control", "--runs", "2", "--duration", "600",
              "--out", str(tmp_path / "late"), "--warmup", "600"])
    assert info.value.code == 2
    assert capsys.readouterr().err == (
        "safestop: --warmup must be before the end of the run (600 s), or the measures cover nothing; got 600\n")
    assert not (tmp_path / "late").exists()


def test_a_sweep_sets_and_sweeps_the_startup(tmp_path: Path) -> None:
    from safestop.cli.sweep import load_plan

    path = tmp_path / "sweep.toml"
    path.write_text("""
name = "startup"
scenario = "bellaire-4bus"
policies = ["no-control"]
seeds = [0]
duration_s = 600
[set]
"startup.arrivals" = "after_virtual_bus"
[[grid]]
"startup.warmup_s" = [0, 300]
""", encoding="utf-8")
    plan = load_plan(path)
    assert [s.scenario["startup"]["warmup_s"] for s in plan.slots] == [0, 300]
    assert all(s.scenario["startup"]["arrivals"] == "after_virtual_bus" for s in plan.slots)


def test_the_dynamic_programs_expectation_knows_the_virtual_bus() -> None:
    """The look-ahead's expected arrivals come from PlantModel.batch_distribution: none before the start."""
    from safestop.control.dp import exogenous_cost
    from safestop.model.plant import initial_state

    plain, started = builtin_scenario("bellaire-4bus"), with_start("bellaire-4bus", arrivals="after_virtual_bus")
    # at 60 s the depot (start -116 s) and stop 1 (24 s) are past their start, stops 2 and 3 (174, 319 s) not
    for sc, expected in ((plain, 4 * 2.09), (started, 2 * 2.09)):
        model = PlantModel(sc)
        state = initial_state(model, ExogenousProcess(sc, 0))
        state.queues = [0] * model.n_stops
        state.t_s = 59
        # one batch, at 60 s, in the queues of second 60 only (horizon 2 s: seconds 59 and 60)
        assert exogenous_cost(model, state, 2) == pytest.approx(model.a1 * expected)
    # and the look-ahead runs on the started scenario within the plant's rules
    result = simulate(make_policy("lookahead", horizon_s=3), BuiltinPlant(started), seed=0, duration_s=600,
                      record_timing=False)
    start = PlantModel(started).arrivals_start_s
    assert start is not None
    pax = result.tables["passengers"]
    assert (pax["arrival_s"].to_numpy() > np.asarray(start)[pax["stop"].to_numpy()]).all()
