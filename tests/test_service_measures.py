"""The operators' measures against a small run worked out by hand, and on a real run's summary."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from safestop.model.builtin import builtin_scenario
from safestop.model.plant import PlantModel
from safestop.policies import make_policy
from safestop.policies.holding import scenario_for
from safestop.sim.service_measures import headway_table, holding_table, rider_table, service_summary
from safestop.sim.simulator import BuiltinPlant, simulate

DURATION = 1000


def hand_tables() -> dict[str, pd.DataFrame]:
    """Three visits of stop 1 on bellaire-4bus (scheduled departures there: 170, 316, 462, 609, 755, 901 s).

    A: bus 0 arrives at 95 s, one rider alights (off at 97 s), three board (on at 98, 100, 102 s), it leaves at
       its scheduled 170 s: free from 102 s, so 68 s of holding, load 3.
    B: bus 1 arrives at 175 s to nobody, leaves at 180 s, 136 s before its 316 s: early, holding 4 s, load 0.
    C: bus 0 arrives full (100 on board) at 600 s with 5 waiting and leaves them at 700 s (due 755 s):
       free (full) from 601 s, holding 99 s, load 100, 5 left behind.
    """
    t = np.arange(DURATION)
    waiting = np.zeros((DURATION, 4), np.int64)
    waiting[95:98, 1], waiting[98:100, 1], waiting[100:102, 1] = 3, 2, 1
    waiting[600:, 1] = 5
    stops = pd.DataFrame({"t_s": np.repeat(t, 4), "stop": np.tile(np.arange(4), DURATION),
                          "waiting": waiting.reshape(-1)})
    onboard0 = np.zeros(DURATION, np.int64)
    onboard0[20:97], onboard0[98:100], onboard0[100:102], onboard0[102:600], onboard0[600:] = 1, 1, 2, 3, 100
    traj = pd.DataFrame({"t_s": np.concatenate([t, t]), "bus": np.repeat([0, 1], DURATION),
                         "onboard": np.concatenate([onboard0, np.zeros(DURATION, np.int64)])})
    na = pd.NA
    pax = pd.DataFrame({
        "passenger_id": range(9), "stop": [0, 1, 1, 1, 1, 1, 1, 1, 1],
        "arrival_s": [0, 95, 95, 95, 600, 600, 600, 600, 600],
        "board_s": pd.array([20, 98, 100, 102, na, na, na, na, na], dtype="Int64"),
        "bus": pd.array([0, 0, 0, 0, na, na, na, na, na], dtype="Int64"),
        "alight_stop": pd.array([1, na, na, na, na, na, na, na, na], dtype="Int64"),
        "alight_s": pd.array([97, na, na, na, na, na, na, na, na], dtype="Int64"),
    })
    deps = pd.DataFrame({
        "bus": [0, 1, 0], "trip": [0, 1, 4], "stop": [1, 1, 1], "scheduled_arrival_s": [150, 296, 735],
        "arrival_s": [95, 175, 600], "scheduled_departure_s": [170, 316, 755], "departure_s": [170, 180, 700],
        "boarded": [3, 0, 0], "alighted": [1, 0, 0], "left_behind": [0, 0, 5],
    })
    return {"trajectory": traj, "passengers": pax, "stops": stops, "departures": deps}


@pytest.fixture(scope="module")
def model() -> PlantModel:
    return PlantModel(builtin_scenario("bellaire-4bus"))


def test_holding_and_load_of_each_visit(model: PlantModel) -> None:
    visits = holding_table(model, hand_tables())
    assert visits["holding_s"].tolist() == [68, 4, 99]
    assert visits["load"].tolist() == [3, 0, 100]


def test_headways_are_between_departures_of_any_bus() -> None:
    heads = headway_table(hand_tables()["departures"])
    assert heads["headway_s"].tolist() == [10, 520]
    assert heads["bus"].tolist() == [1, 0]


def test_service_summary_by_hand(model: PlantModel) -> None:
    summary = service_summary(model, hand_tables())
    stop1 = summary["stops"][1]
    scheduled = np.array([146, 146, 147, 146, 146], float)
    assert stop1["target_headway_s"] == pytest.approx(scheduled.mean())
    assert stop1["headways"] == 2
    assert stop1["headway_mean_s"] == 265.0
    assert stop1["headway_sd_s"] == pytest.approx(np.std([10, 520], ddof=1))
    assert stop1["headway_cv"] == pytest.approx(np.std([10, 520], ddof=1) / 265.0)
    assert stop1["bunching_events"] == 1  # 10 s < 146.2 / 4
    assert stop1["awt_s"] == pytest.approx((10**2 + 520**2) / (2 * 530))
    assert stop1["swt_s"] == pytest.approx((scheduled**2).sum() / (2 * scheduled.sum()))
    assert stop1["ewt_s"] == pytest.approx(stop1["awt_s"] - stop1["swt_s"])
    assert stop1["mean_wait_s"] == 5.0  # 3, 5 and 7 s
    assert stop1["on_time_share"] == pytest.approx(2 / 3)  # 0 and -55 s in, -136 s early
    assert stop1["early_share"] == pytest.approx(1 / 3)
    assert stop1["holding_s"] == 171
    assert stop1["left_behind"] == 5 and stop1["left_behind_departures"] == 5
    assert stop1["never_picked_up"] == 5  # the five left at 700 s still wait at 1000 s
    assert stop1["mean_wait_incl_unserved_s"] == pytest.approx((3 + 5 + 7 + 5 * 400) / 8)
    assert summary["stops"][2]["headway_cv"] is None  # no departures there
    route = summary["route"]
    assert route["headway_cv_mean"] == stop1["headway_cv"]
    assert route["headway_cv_last_stop"] is None
    assert route["bunching_events"] == 1 and route["bunching_share"] == 0.5
    assert route["awt_s"] == stop1["awt_s"]
    assert route["mean_wait_s"] == 8.75  # 20, 3, 5, 7 s
    assert route["excess_wait_s"] == pytest.approx(8.75 - route["swt_s"])
    assert route["on_time_share"] == pytest.approx(2 / 3) and route["late_share"] == 0.0
    # departures 170, 180, 700 s against 170, 316, 755 s: 0, 136 s early and 55 s early
    assert route["lateness_mean_s"] == pytest.approx((0 - 136 - 55) / 3) and route["lateness_max_s"] == 0.0
    assert route["holding_s"] == 171 and route["holding_per_visit_s"] == 57.0
    assert route["load_mean"] == pytest.approx(103 / 3) and route["load_max"] == 100
    assert route["left_behind"] == 5 and route["left_behind_departures"] == 5
    assert route["never_picked_up"] == 5
    assert route["mean_wait_incl_unserved_s"] == pytest.approx((20 + 3 + 5 + 7 + 5 * 400) / 9)
    assert route["passenger_seconds"] == float(hand_tables()["stops"]["waiting"].sum())
    assert route["share_waited_over_5_min"] == pytest.approx(5 / 9)  # still waiting after 400 s
    assert route["share_waited_over_10_min"] == 0.0
    assert summary["buses"][0] == {"bus": 0, "departures": 2, "load_mean": 51.5, "load_max": 100, "holding_s": 167}


def test_every_summary_holds_the_service_measures_as_json() -> None:
    policy = make_policy("no-control")
    sc = scenario_for(builtin_scenario("bellaire-peak"), policy)
    result = simulate(policy, BuiltinPlant(sc), seed=2, duration_s=1800, record_timing=False)
    service = json.loads(json.dumps(result.summary["service"], allow_nan=False))
    assert [s["stop"] for s in service["stops"]] == [0, 1, 2, 3]
    assert len(service["buses"]) == 4
    route = service["route"]
    # the totals agree with the SPEC measures of the same run
    assert route["left_behind"] == result.summary["totals"]["left_behind"]
    assert route["passenger_seconds"] == result.summary["totals"]["passenger_seconds"]
    assert route["holding_s"] == 0  # no control never holds a bus that could leave
    waits = result.tables["passengers"]
    assert 0.0 <= route["share_waited_over_10_min"] <= route["share_waited_over_5_min"] <= 1.0
    assert route["mean_wait_s"] == pytest.approx(
        float((waits["board_s"] - waits["arrival_s"]).dropna().astype(float).mean()))


def test_a_rider_left_by_two_buses_is_left_behind_once(model: PlantModel) -> None:
    tables = hand_tables()
    deps = tables["departures"]
    # A fourth visit of stop 1: bus 1 arrives at 800 s, full too, and leaves the same five at 850 s.
    extra = pd.DataFrame({"bus": [1], "trip": [5], "stop": [1], "scheduled_arrival_s": [881], "arrival_s": [800],
                          "scheduled_departure_s": [901], "departure_s": [850], "boarded": [0], "alighted": [0],
                          "left_behind": [5]})
    tables["departures"] = pd.concat([deps, extra], ignore_index=True)
    route = service_summary(model, tables)["route"]
    assert route["left_behind"] == 5 and route["left_behind_departures"] == 10
    riders = rider_table(tables["passengers"], tables["departures"], DURATION)
    assert riders["left_behind"].tolist() == [False] * 4 + [True] * 5
    assert riders["picked_up"].tolist() == [True] * 4 + [False] * 5


def test_riders_left_behind_agree_with_the_departures_on_a_run() -> None:
    # The paper's baseline on bellaire leaves queues behind at its scheduled departures, some riders twice.
    result = simulate(make_policy("baseline"), BuiltinPlant(builtin_scenario("bellaire")), seed=2, duration_s=3600,
                      record_timing=False)
    totals, pax, deps = result.summary["totals"], result.tables["passengers"], result.tables["departures"]
    assert 0 < totals["left_behind"] < totals["left_behind_departures"] == int(deps["left_behind"].sum())
    # Every departure's count is the riders of the ledger waiting at it.
    done = deps[deps["departure_s"].notna()]
    for row in done[done["left_behind"] > 0].head(20).itertuples():
        t = int(row.departure_s)
        waiting = pax[(pax["stop"] == row.stop) & (pax["arrival_s"] <= t)
                      & (pax["board_s"].isna() | (pax["board_s"].fillna(0) > t + 1))]
        assert len(waiting) == row.left_behind
    assert totals["never_picked_up"] + totals["boarded"] == totals["arrived"]


def test_reports_put_the_riders_never_served_beside_passenger_seconds_before_on_time() -> None:
    from safestop.experiments.compare.run import METRICS
    from safestop.experiments.sweep.report import HEADLINE_MEASURES

    keys = [k for k, _, _ in METRICS]
    for key in ("never_picked_up", "mean_wait_incl_unserved_s", "left_behind"):
        assert keys.index("passenger_seconds") < keys.index(key) < keys.index("on_time_pct")
    assert keys.index("left_behind_departures") > keys.index("on_time_pct")
    headline = [k for k, _ in HEADLINE_MEASURES]
    assert headline[:4] == ["passenger_seconds", "never_picked_up", "mean_wait_incl_unserved_s", "left_behind"]
