"""The SUMO plant: agreement with the built-in plant, invariants in traffic, the CLI, the pieces."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

pytest.importorskip("libsumo", reason="the sumo extra is not installed")

from safestop import BuiltinPlant, builtin_scenario, make_policy, simulate  # noqa: E402
from safestop.cli.main import main  # noqa: E402
from safestop.errors import ConfigError  # noqa: E402
from safestop.model.scenario import Scenario  # noqa: E402
from safestop.plants.backends import make_plant  # noqa: E402
from safestop.plants.sumo import BackgroundTraffic, TrafficFactorEstimator, build_network, load_traffic  # noqa: E402
from safestop.plants.sumo._lazy import libsumo  # noqa: E402
from safestop.policies import POLICIES  # noqa: E402
from safestop.sim.results import write_run

CONTROLLER = "lookahead" if "lookahead" in POLICIES else "baseline"


def _policy(name: str):  # type: ignore[no-untyped-def]
    return make_policy(name, horizon_s=5) if name == "lookahead" else make_policy(name)


def _run(scenario: Scenario, policy: str, *, seed: int, duration_s: int, traffic: str | None = None):  # type: ignore[no-untyped-def]
    """A run on the built-in plant (traffic None) or on SUMO; returns (result, plant)."""
    if traffic is None:
        return simulate(_policy(policy), BuiltinPlant(scenario), seed=seed, duration_s=duration_s), None
    plant = make_plant("sumo", scenario, traffic=traffic)
    return simulate(_policy(policy), plant, seed=seed, duration_s=duration_s), plant


def _with(scenario: Scenario, **sections: dict[str, object]) -> Scenario:
    data = scenario.model_dump()
    for key, changes in sections.items():
        data[key] = {**data[key], **changes}
    return Scenario.from_dict(data)


# --- agreement with the built-in plant -----------------------------------------------------------
@pytest.mark.parametrize("policy", sorted({"baseline", CONTROLLER}))
def test_empty_street_and_perfect_driver_reproduce_the_builtin_plant(policy: str) -> None:
    sc = builtin_scenario("bellaire")
    builtin, _ = _run(sc, policy, seed=4, duration_s=1300)
    sumo, plant = _run(sc, policy, seed=4, duration_s=1300, traffic="none")
    keys = ["bus", "trip", "stop"]
    b = builtin.tables["departures"].set_index(keys)
    s = sumo.tables["departures"].set_index(keys)
    assert b.index.equals(s.index) and len(b) >= 8
    arrival_gap = (s["arrival_s"] - b["arrival_s"]).abs()
    departure_gap = (s["departure_s"].astype("float64") - b["departure_s"].astype("float64")).abs()
    assert arrival_gap.max() <= 2 and np.nanmax(departure_gap.to_numpy()) <= 2
    assert sumo.summary["totals"]["passenger_seconds"] == pytest.approx(builtin.summary["totals"]["passenger_seconds"],
                                                                         rel=0.01)
    speeds = plant.speeds()
    moving = speeds[speeds["mode"] == "move"]
    assert np.allclose(moving["achieved_speed_mps"], moving["commanded_speed_mps"], atol=1e-3)
    assert np.allclose(speeds["traffic_factor_mps"], sc.traffic.factor_mps)
    # SUMO's own stop output saw every stop visit at the second the plant did
    stops = plant.stop_table()
    visits = sumo.tables["departures"]
    assert len(stops) == len(visits)
    assert np.array_equal(np.sort(stops["started_s"].to_numpy()), np.sort(visits["arrival_s"].to_numpy(float)))


def test_segment_speeds_on_an_empty_street_reproduce_the_builtin_plant() -> None:
    """Per-segment speeds: SUMO is commanded ``level * lam * c_s * f`` and the estimate stays at the draw."""
    speeds = [4.0, 8.0, 2.0, 5.0]
    sc = _with(builtin_scenario("bellaire"), route={"segment_speeds_mps": speeds})
    builtin, _ = _run(sc, CONTROLLER, seed=4, duration_s=900)
    sumo, plant = _run(sc, CONTROLLER, seed=4, duration_s=900, traffic="none")
    keys = ["bus", "trip", "stop"]
    b = builtin.tables["departures"].set_index(keys)
    s = sumo.tables["departures"].set_index(keys)
    assert b.index.equals(s.index) and len(b) >= 5
    assert (s["arrival_s"] - b["arrival_s"]).abs().max() <= 2
    table = plant.speeds()
    moving = table[(table["mode"] == "move") & (table["speed_ratio"] > 0)]
    assert np.allclose(moving["achieved_speed_mps"], moving["commanded_speed_mps"], atol=1e-3)
    per_level = (moving["commanded_speed_mps"] / moving["speed_ratio"]).round(9)
    assert set(per_level) == set(speeds)  # every segment at its own speed, relative factor 1
    assert np.allclose(table["traffic_factor_mps"], sc.traffic.factor_mps)


# --- invariants with background traffic ---------------------------------------------------------
def _check_invariants(scenario: Scenario, result, plant) -> None:  # type: ignore[no-untyped-def]
    deps = result.tables["departures"]
    done = deps[deps["departure_s"].notna() & deps["scheduled_departure_s"].notna()]
    assert (done["departure_s"] >= done["scheduled_departure_s"]).all(), "a bus left before its timetable"
    assert all(b["departures_before_schedule"] == 0 for b in result.summary["buses"])
    pax = result.tables["passengers"]
    final = plant.state
    for m in range(scenario.n_stops):
        p = pax[pax["stop"] == m]
        # conservation at stops: whoever arrived has boarded or is in the stop's queue at the end
        assert int(p["board_s"].isna().sum()) == final.queues[m]
    traj = result.tables["trajectory"]
    assert traj["onboard"].max() <= scenario.boarding.capacity
    assert (traj["onboard"] >= 0).all()
    # conservation on board: boarded minus alighted is who is still riding
    for h, bus in enumerate(final.buses):
        mine = deps[deps["bus"] == h]
        assert int(mine["boarded"].sum() - mine["alighted"].sum()) == bus.onboard
        assert int((pax["bus"] == h).sum()) == int(mine["boarded"].sum())
        assert int(((pax["bus"] == h) & pax["alight_s"].isna()).sum()) == bus.onboard
    speeds = plant.speeds()
    assert (speeds["achieved_speed_mps"] <= speeds["commanded_speed_mps"] + 1e-3).all(), "SUMO outran the command"
    assert speeds["traffic_factor_mps"].between(scenario.traffic.min_mps, scenario.max_traffic_mps).all()
    # the trajectory's positions are what SUMO drove: never backwards
    for _, tr in traj.groupby("bus"):
        assert (np.diff(tr.sort_values("t_s")["position_m"].to_numpy()) >= -1e-9).all()


def test_invariants_hold_in_heavy_traffic_with_a_binding_capacity() -> None:
    sc = _with(builtin_scenario("bellaire-4bus"), boarding={"capacity": 12})
    result, plant = _run(sc, CONTROLLER, seed=2, duration_s=900, traffic="heavy")
    _check_invariants(sc, result, plant)
    speeds = plant.speeds()
    moving = speeds[speeds["mode"] == "move"]
    held_back = moving[moving["achieved_speed_mps"] < moving["commanded_speed_mps"] - 0.1]
    assert len(held_back) > 0, "heavy traffic should hold the buses back at least once"
    assert (result.tables["trajectory"]["onboard"] == 12).any(), "the capacity should bind"


@settings(max_examples=3, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), preset=st.sampled_from(["light", "medium", "heavy"]))
# Seeds where rounding SUMO's position to the micrometre put a bus in a zone its command stopped
# 1e-8 m short of, so it entered at 2 lam and could not stop in a second ("SUMO outran the command");
# about 2 in 100 heavy-traffic seeds did, so the random draws met it now and then.
@example(seed=15, preset="heavy")
@example(seed=124, preset="heavy")
def test_invariants_hold_for_any_seed_and_traffic_level(seed: int, preset: str) -> None:
    sc = builtin_scenario("bellaire")
    result, plant = _run(sc, "baseline", seed=seed, duration_s=700, traffic=preset)
    _check_invariants(sc, result, plant)


def test_same_seed_same_run_other_seed_other_traffic() -> None:
    sc = builtin_scenario("bellaire")
    first, p1 = _run(sc, "baseline", seed=11, duration_s=500, traffic="medium")
    again, p2 = _run(sc, "baseline", seed=11, duration_s=500, traffic="medium")
    other, p3 = _run(sc, "baseline", seed=12, duration_s=500, traffic="medium")
    pd.testing.assert_frame_equal(first.tables["trajectory"].drop(columns="decision_ms"),
                                  again.tables["trajectory"].drop(columns="decision_ms"))
    pd.testing.assert_frame_equal(p1.speeds(), p2.speeds())
    assert not p1.speeds()["sumo_speed_mps"].equals(p3.speeds()["sumo_speed_mps"])
    assert not first.tables["passengers"].equals(other.tables["passengers"])


def test_policies_share_the_passengers_of_a_seed() -> None:
    sc = builtin_scenario("bellaire")
    a, _ = _run(sc, "baseline", seed=5, duration_s=400, traffic="light")
    b, _ = _run(sc, CONTROLLER, seed=5, duration_s=400, traffic="heavy")
    assert not a.tables["trajectory"]["position_m"].equals(b.tables["trajectory"]["position_m"])
    cols = ["stop", "arrival_s"]
    pd.testing.assert_frame_equal(a.tables["passengers"][cols], b.tables["passengers"][cols])


# --- end to end -----------------------------------------------------------------------------------
def test_cli_runs_a_short_cosimulation_end_to_end(tmp_path: Path) -> None:
    out = tmp_path / "run"
    main(["simulate", "--backend", "sumo", "--traffic", "light", "--policy", CONTROLLER, "--duration", "400",
          "--seed", "3", "--out", str(out), "--figures", "none"])
    for name in ("trajectory", "passengers", "stops", "departures", "sumo_speeds", "sumo_stops"):
        assert len(pd.read_parquet(out / f"{name}.parquet")) > 0
    for name in ("loop.net.xml", "loop.rou.xml", "stops.add.xml", "loop.sumocfg", "sumo_stops.xml"):
        assert (out / "sumo" / name).stat().st_size > 0
    assert 'name = "light"' in (out / "traffic.toml").read_text()
    assert '"backend": "sumo"' in (out / "summary.json").read_text()


@pytest.mark.parametrize(("argv", "message"), [
    (["--backend", "bogus"], "--backend must be one of builtin, sumo, got 'bogus'"),
    (["--traffic", "heavy"], "--traffic heavy needs the sumo backend"),
    (["--backend", "sumo", "--traffic", "rush"], "--traffic must be one of none, light, medium, heavy"),
])
def test_cli_bad_backend_or_traffic_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as exc:
        main(["simulate", *argv, "--duration", "10", "--out", str(out)])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err
    assert not out.exists()


def test_write_run_adds_the_plant_outputs_atomically(tmp_path: Path) -> None:
    sc = builtin_scenario("bellaire")
    result, plant = _run(sc, "baseline", seed=1, duration_s=120, traffic="none")
    out = write_run(result, plant, tmp_path / "run", figures=False)
    speeds = pd.read_parquet(out / "sumo_speeds.parquet")
    assert {"commanded_speed_mps", "achieved_speed_mps", "traffic_factor_mps"} <= set(speeds.columns)
    assert not list(tmp_path.glob(".run.*")), "no temporary folder left behind"
    builtin = make_plant("builtin", sc)
    assert builtin.name == "builtin"


# --- the pieces -----------------------------------------------------------------------------------
def test_estimator_stays_at_nominal_when_commands_are_achieved_and_tracks_when_held_back() -> None:
    est = TrafficFactorEstimator(5.0, 0.5, 5.0)
    for _ in range(20):
        est.update(1.0, 5.0)
    assert est.value == 5.0
    for _ in range(30):
        est.update(1.0, min(1.0 * est.value, 2.0))  # a car ahead at 2 m/s
    assert 2.0 <= est.value <= 2.6  # at the car's speed or probing just above it
    for _ in range(30):
        est.update(1.0, 0.0)  # a red light
    assert est.value == 0.5  # clipped at the scenario's minimum
    for _ in range(20):
        est.update(2.0, 2.0 * est.value)  # released: every command achieved again
    assert est.value == pytest.approx(5.0, abs=0.01)
    before = est.value
    assert est.update(0.0, 0.0) == before  # standing still tells nothing


def test_estimator_rejects_bad_bounds() -> None:
    with pytest.raises(ValueError, match="min_mps must be positive"):
        TrafficFactorEstimator(5.0, 6.0, 5.0)


def test_network_lengths_and_stops_follow_the_scenario(tmp_path: Path) -> None:
    sc = _with(builtin_scenario("bellaire"), route={
        "loop_length_m": 1000.0,
        "stops": [{"name": "Depot", "position_m": 0.0, "dwell_s": 10}, {"name": "Far", "position_m": 400.0,
                                                                        "dwell_s": 10}],
    })
    net = build_network(sc, load_traffic("medium"), tmp_path)
    text = net.net_file.read_text()
    lengths = [float(x) for x in __import__("re").findall(r'<lane id="e\d_0"[^>]*length="([\d.]+)"', text)]
    assert sum(lengths) == pytest.approx(1000.0, abs=0.05)
    assert net.depot_lane_pos_m == pytest.approx(300.0)  # halfway between the last stop (400) and L (1000)
    add = net.additional_file.read_text()
    assert 'id="stop1"' in add and 'startPos="195.000"' in add and 'endPos="205.000"' in add
    assert "<tlLogic" in text  # medium traffic has signals


def test_traffic_config_validation(tmp_path: Path) -> None:
    assert load_traffic(None).cars_per_hour == 0.0
    assert load_traffic("heavy").signals
    bad = tmp_path / "t.toml"
    bad.write_text("cars_per_hour = 100\nlane = 2\n")
    with pytest.raises(ConfigError, match="unknown key `lane`"):
        load_traffic(str(bad))
    bad.write_text("cars_per_hour = -1\n")
    with pytest.raises(ConfigError, match="cars_per_hour"):
        load_traffic(str(bad))
    with pytest.raises(ValueError, match="bus_lane"):
        BackgroundTraffic(cars_per_hour=100, lanes=1, bus_lane=True)
    good = tmp_path / "street.toml"
    good.write_text("cars_per_hour = 600\nlanes = 3\nbus_lane = true\n")
    assert load_traffic(str(good)).name == "street"


def test_missing_sumo_is_a_one_line_install_hint(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "libsumo", None)
    with pytest.raises(ConfigError, match=r"pip install safestop\[sumo\]"):
        libsumo()


def test_bus_lane_keeps_buses_clear_of_cars() -> None:
    sc = builtin_scenario("bellaire")
    street = BackgroundTraffic(cars_per_hour=1600, lanes=2, bus_lane=True, signals=False)
    plant = make_plant("sumo", sc, traffic=street)
    result = simulate(make_policy("baseline"), plant, seed=0, duration_s=600)
    builtin = simulate(make_policy("baseline"), BuiltinPlant(sc), seed=0, duration_s=600)
    gap = (result.tables["departures"]["arrival_s"] - builtin.tables["departures"]["arrival_s"]).abs()
    assert gap.max() <= 2
    assert (plant.speeds().query("in_sumo")["lane"] == 0).all()


def test_comparison_table_puts_the_controller_beside_the_baseline(tmp_path: Path) -> None:
    from safestop.cli.sumo_compare import main as compare_main
    from safestop.experiments.sumo_compare import compare_on_sumo, comparison_markdown

    runs = compare_on_sumo("bellaire", ["none"], [0, 1], controller=CONTROLLER, duration_s=300)
    assert len(runs) == 4 and set(runs["policy"]) == {"baseline", CONTROLLER}
    assert (runs["early_departures"] == 0).all()
    table = comparison_markdown(runs, CONTROLLER)
    assert table.count("\n") == 3 and table.splitlines()[2].startswith("| none |")
    with pytest.raises(SystemExit) as exc:
        compare_main(["--traffic", "rush", "--seeds", "1", "--out", str(tmp_path / "cmp")])
    assert exc.value.code == 2 and not (tmp_path / "cmp").exists()


def test_a_rising_estimate_never_leaves_a_bus_without_a_feasible_level() -> None:
    from safestop.model.plant import MOVE, BusState, PlantState

    plant = make_plant("sumo", builtin_scenario("bellaire"))
    model = plant.model
    bus = BusState(0)
    bus.mode, bus.stop, bus.level, bus.traffic_mps = MOVE, 1, 4, 5.0
    bus.position_m = model.zone_start(bus) - 7.0  # chose level 4 under a lower estimate; now 7 m to go
    state = PlantState(100, [bus], [0] * model.n_stops)
    assert model.feasible_levels(state, bus) == ()  # at c = 5 even slowing to level 3 cannot brake in time
    plant._keep_brakeable(bus)  # type: ignore[attr-defined]
    bus.traffic_mps = plant._est[0].value  # type: ignore[attr-defined]
    assert bus.traffic_mps < 5.0 and model.feasible_levels(state, bus) == (3,)
