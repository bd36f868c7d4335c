"""The dispatcher's board: headways ahead and behind, bunching, lateness, the shape, the last hour's positions."""

from __future__ import annotations

import math

import pytest
from fastapi.testclient import TestClient
from hypothesis import given, settings
from hypothesis import strategies as st

from safestop.model.builtin import builtin_scenario
from safestop.model.scenario import Scenario
from safestop.serve.app import create_app
from safestop.serve.board import BUNCHING_SHARE, TRAIL_SPAN_S, TRAIL_STEP_S, Trail, headways
from safestop.serve.engine import AdvisoryService, Route
from safestop.serve.feed import VehicleReport, encode_feed
from serve_support import BASE, EPOCH, PB


def _route(name: str = "bellaire-4bus") -> Route:
    sc = builtin_scenario("bellaire-4bus")
    if name != sc.name:
        sc = Scenario.from_dict({**sc.model_dump(), "name": name})
    return Route.build(sc, None, "lookahead", 5)


def report(route: Route, bus: int, t_s: int, position_m: float, vehicle: str | None = None) -> VehicleReport:
    """Bus ``bus`` at cumulative ``position_m`` at scenario second ``t_s``, on the trip of that round."""
    tt = route.model.timetable
    trips = tt.bus_trips[bus]
    trip = route.estimator.trip_ids[trips[min(int(position_m // tt.loop_length_m), len(trips) - 1)]]
    lat, lon = route.estimator.shape.point_at(position_m)
    return VehicleReport(vehicle or f"{route.name}-v{bus}", trip, None, EPOCH + t_s, lat, lon, None, 5.0)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(0.0, 999.9, allow_nan=False), min_size=1, max_size=12), st.floats(0.1, 3.0))
def test_headways_go_round_the_loop_once(positions: list[float], pace: float) -> None:
    loop = 1000.0
    gaps = headways(dict(enumerate(positions)), loop, pace)
    assert set(gaps) == set(range(len(positions)))
    assert all(a >= 0 and b >= 0 for a, b in gaps.values())
    if len(positions) > 1:
        assert math.isclose(sum(a for a, _ in gaps.values()), loop * pace, rel_tol=1e-9)
        assert sorted(a for a, _ in gaps.values()) == sorted(b for _, b in gaps.values())  # each gap twice
    else:
        assert gaps[0] == (loop * pace, loop * pace)


def test_headways_name_the_bus_ahead_and_behind() -> None:
    gaps = headways({0: 100.0, 1: 150.0, 2: 900.0}, 1000.0, 2.0)
    assert gaps[0] == (100.0, 400.0) and gaps[1] == (1500.0, 100.0) and gaps[2] == (400.0, 1500.0)


def test_the_trail_keeps_one_sample_per_step_and_only_the_last_hour() -> None:
    trail = Trail(2)
    for t in range(0, 2 * TRAIL_SPAN_S):
        trail.add(0, t, float(t % 1000))
    got = trail.since(0, 2 * TRAIL_SPAN_S - 1 - TRAIL_SPAN_S)
    assert len(got) == TRAIL_SPAN_S // TRAIL_STEP_S
    assert [p[0] for p in got] == list(range(TRAIL_SPAN_S, 2 * TRAIL_SPAN_S, TRAIL_STEP_S))
    assert trail.since(1, 0) == []
    trail.add(0, 5, 1.0)  # the feed went back in time: the diagram starts again
    assert trail.since(0, 0) == [[5, 1.0]]


def test_the_board_gives_each_bus_its_headways_lateness_and_bunching_flag() -> None:
    route = _route()
    service = AdvisoryService([route], epoch_s=EPOCH, feed_clock=True)
    tt, sc = route.model.timetable, route.scenario
    t = 1500
    on_time = {h: tt.desired_position(h, t) for h in range(4)}
    placed = {**on_time, 1: on_time[0] - 40.0}  # bus 1 runs 40 m behind bus 0: bunched
    with TestClient(create_app(service), base_url=BASE) as client:
        reports = [report(route, h, t, p) for h, p in placed.items()]
        assert client.post("/v1/vehicle-positions", content=encode_feed(reports, EPOCH + t),
                           headers=PB).json()["accepted"] == 4
        assert client.get("/v1/routes").json() == [{"route": "bellaire-4bus", "buses": 4, "tracked": 4,
                                                    "stale": 0}]
        b = client.get("/v1/routes/bellaire-4bus/board").json()
        assert client.get("/v1/routes/nosuch/board").status_code == 404
    assert b["scheduled_headway_s"] == sc.headway and b["bunching_share"] == BUNCHING_SHARE
    buses = {v["bus"]: v for v in b["vehicles"]}
    loop, pace = route.model.loop_m, sc.round_trip_s / route.model.loop_m
    at = {h: buses[h]["state"]["loop_position_m"] for h in buses}
    for h, v in buses.items():
        ahead = min((at[g] - at[h]) % loop for g in at if g != h)
        behind = min((at[h] - at[g]) % loop for g in at if g != h)
        assert v["headway_ahead_s"] == pytest.approx(ahead * pace, abs=0.1)
        assert v["headway_behind_s"] == pytest.approx(behind * pace, abs=0.1)
        assert v["bunched"] == (min(ahead, behind) * pace < BUNCHING_SHARE * sc.headway)
        assert v["late_s"] == v["state"]["schedule_deviation_s"]
        lat, lon = route.estimator.shape.point_at(at[h])
        assert (v["lat"], v["lon"]) == (round(lat, 6), round(lon, 6))
    assert buses[0]["bunched"] and buses[1]["bunched"] and not buses[3]["bunched"]
    assert buses[1]["headway_ahead_s"] == pytest.approx(40.0 * pace, abs=1.0)
    assert buses[1]["late_s"] < -60 <= buses[0]["late_s"]  # bus 1 is far ahead of its own schedule: early
    # the shape as the feed has it (thinned), and the stops placed on it
    shape = route.estimator.shape
    assert b["shape"]["lat"][0] == round(float(shape.lat[0]), 6) and len(b["shape"]["lat"]) <= 600
    stop2 = b["stops"][2]
    assert (stop2["lat"], stop2["lon"]) == tuple(round(x, 6) for x in shape.point_at(stop2["position_m"]))


def test_a_stale_bus_is_not_in_service_and_has_no_headway() -> None:
    route = _route()
    service = AdvisoryService([route], epoch_s=EPOCH, feed_clock=True, stale_s=30.0)
    tt = route.model.timetable
    service.ingest(EPOCH + 1400, [report(route, 3, 1400, tt.desired_position(3, 1400))], 0.0)
    t = 1500
    service.ingest(EPOCH + t, [report(route, h, t, tt.desired_position(h, t)) for h in range(3)], 0.0)
    from safestop.serve.board import board

    b = board(service, 0)
    buses = {v["bus"]: v for v in b["vehicles"]}
    assert buses[3]["stale"] and buses[3]["headway_ahead_s"] is None and not buses[3]["bunched"]
    assert sum(buses[h]["headway_ahead_s"] for h in range(3)) == pytest.approx(route.scenario.round_trip_s, abs=0.5)


def test_the_time_space_history_is_the_last_hour_of_reports() -> None:
    route = _route()
    service = AdvisoryService([route], epoch_s=EPOCH, feed_clock=True)
    tt = route.model.timetable
    for t in range(1200, 1200 + 4000, 5):
        if t >= 3600 + 1200:
            break
        service.ingest(EPOCH + t, [report(route, h, t, tt.desired_position(h, t)) for h in range(4)], 0.0)
    from safestop.serve.board import board

    b = board(service, 0)
    assert b["history"]["from_t_s"] == b["t_s"] - TRAIL_SPAN_S
    for h in b["history"]["buses"]:
        ts = [p[0] for p in h["points"]]
        assert ts == sorted(ts) and ts[0] >= b["history"]["from_t_s"] and ts[-1] <= b["t_s"]
        assert all(b2 - a >= TRAIL_STEP_S for a, b2 in zip(ts, ts[1:], strict=False))
        assert len(ts) >= TRAIL_SPAN_S // TRAIL_STEP_S - 2
        assert all(0 <= p[1] < route.model.loop_m for p in h["points"])


def test_the_board_is_one_route_chosen_from_the_list() -> None:
    a, b = _route("route-a"), _route("route-b")
    service = AdvisoryService([a, b], epoch_s=EPOCH, feed_clock=True)
    t = 1500
    with TestClient(create_app(service), base_url=BASE) as client:
        rep = [report(b, h, t, b.model.timetable.desired_position(h, t)) for h in range(2)]
        client.post("/v1/vehicle-positions", content=encode_feed(rep, EPOCH + t), headers=PB)
        listed = client.get("/v1/routes").json()
        assert [(r["route"], r["tracked"]) for r in listed] == [("route-a", 0), ("route-b", 2)]
        assert client.get("/v1/routes/route-a/board").json()["vehicles"] == []
        got = client.get("/v1/routes/route-b/board").json()
        assert {v["vehicle_id"] for v in got["vehicles"]} == {"route-b-v0", "route-b-v1"}
        assert {v["route"] for v in got["vehicles"]} == {"route-b"}
