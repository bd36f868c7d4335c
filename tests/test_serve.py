"""The advisory service: decoding, estimation, advice, and every bad input and fault it must survive."""

from __future__ import annotations

import asyncio
import math
import os
import re
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from safestop.cli.main import main
from safestop.model.builtin import builtin_scenario
from safestop.model.scenario import Scenario
from safestop.serve.app import FeedSource, ServeOptions, _poll_once, create_app, running_server
from safestop.serve.engine import EDGE_REASONS, AdvisoryService, Route
from safestop.serve.feed import FeedDecodeError, VehicleReport, decode_feed, encode_feed
from safestop.serve.geometry import BELLAIRE_CENTRE, RouteShape
from serve_support import BASE, EPOCH, PB, bellaire_4bus_route, fresh_service


@pytest.fixture(scope="module")
def route() -> Route:
    return bellaire_4bus_route()




def _report(service: AdvisoryService, bus: int, t_s: int, loop_m: float, *, trip: int | None = 0,
            off_m: float = 0.0, speed: float = 5.0, vehicle: str | None = None) -> VehicleReport:
    r = service.routes[0]
    lat, lon = _outward(loop_m, off_m, r.model.loop_m)
    trip_id = r.estimator.trip_ids[r.model.timetable.trip_of(bus, trip)] if trip is not None else None
    return VehicleReport(vehicle or f"v{bus}", trip_id, None, EPOCH + t_s, lat, lon, None, speed)


def _outward(loop_m: float, off_m: float, length_m: float) -> tuple[float, float]:
    """A point ``off_m`` outside the synthetic circle, radially from the point ``loop_m`` along it."""
    lat, lon = RouteShape.circle(length_m).point_at(loop_m)
    scale = 1.0 + off_m / (length_m / (2 * math.pi))
    lat0, lon0 = BELLAIRE_CENTRE
    return lat0 + (lat - lat0) * scale, lon0 + (lon - lon0) * scale


def _post(client: TestClient, reports: list[VehicleReport], t_s: int, **kw: object) -> httpx.Response:
    return client.post("/v1/vehicle-positions", content=encode_feed(reports, EPOCH + t_s), headers=PB, **kw)


def test_decode_round_trip_protobuf_and_json() -> None:
    rep = VehicleReport("bus-1", "trip-1", "r", 1000.0, 29.7, -95.4, 12.5, 5.0, 3, None, "STOPPED_AT")
    for as_json, ctype in ((False, "application/x-protobuf"), (True, "application/json")):
        ts, reports, skipped = decode_feed(encode_feed([rep], 1000, as_json=as_json), ctype)
        assert ts == 1000.0 and not skipped
        (got,) = reports
        assert (got.vehicle_id, got.trip_id, got.status, got.stop_sequence, got.odometer_m) == (
            "bus-1", "trip-1", "STOPPED_AT", 3, 12.5)
        assert got.latitude == pytest.approx(29.7, abs=1e-5)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=400))
def test_fuzz_the_decoder_never_raises_anything_but_a_decode_error(body: bytes) -> None:
    for ctype in ("application/x-protobuf", "application/json"):
        try:
            ts, reports, skipped = decode_feed(body, ctype)
        except FeedDecodeError:
            continue
        assert all(n > 0 for n in skipped.values()) and all(r.vehicle_id for r in reports)


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_fuzz_the_decoder_on_mutated_valid_feeds(data: st.DataObject) -> None:
    good = bytearray(encode_feed([VehicleReport("b", "t", None, 5.0, 1.0, 2.0, 3.0, 4.0, 2, None, "IN_TRANSIT_TO")], 5))
    for _ in range(data.draw(st.integers(1, 6))):
        i = data.draw(st.integers(0, len(good) - 1))
        good[i] = data.draw(st.integers(0, 255))
    try:
        decode_feed(bytes(good))
    except FeedDecodeError:
        pass


def test_shape_projection_round_trips_and_measures_the_offset() -> None:
    shape = RouteShape.circle(2400.0)
    for s in (0.0, 10.0, 599.0, 1200.0, 2399.0):
        lat, lon = shape.point_at(s)
        along, off = shape.project(lat, lon)
        assert min(abs(along - s), 2400 - abs(along - s)) < 0.5 and off < 0.5
    lat, lon = _outward(600.0, 150.0, 2400.0)
    _, off = shape.project(lat, lon)
    assert 145 < off < 155


_TWICE = RouteShape.from_points(  # out on one side of a street and back on the other: the same street twice
    [29.70 + 0.02 * i / 49 for i in range(50)] + [29.72 - 0.02 * i / 49 for i in range(50)],
    [-95.45] * 50 + [-95.4502] * 50, 4500.0)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(0, 4499), st.floats(-3e-4, 3e-4), st.floats(-3e-4, 3e-4), st.floats(0, 4499)),
                min_size=1, max_size=30), st.booleans())
def test_a_message_projected_at_once_is_each_report_projected_alone(
        points: list[tuple[float, float, float, float]], twice: bool) -> None:
    """The batch projection a message's reports share gives every report the very bits it would get alone."""
    shape = _TWICE if twice else RouteShape.circle(4500.0)
    fixes = [(shape.point_at(s)[0] + dlat, shape.point_at(s)[1] + dlon, near) for s, dlat, dlon, near in points]
    batch = shape.project_many(*(np.array(c) for c in zip(*fixes, strict=True)))
    assert batch == [shape.project(lat, lon, near_m=near) for lat, lon, near in fixes]


def test_advice_for_a_reported_bus_comes_from_the_controller(route: Route) -> None:
    service = fresh_service(route)
    with TestClient(create_app(service), base_url=BASE) as client:
        resp = _post(client, [_report(service, 0, 60, 200.0)], 60)
        assert resp.status_code == 200 and resp.json()["accepted"] == 1
        adv = client.get("/v1/advice/v0").json()
        assert adv["action"] == "drive" and adv["level"] in (1, 2, 3, 4)
        assert adv["speed_mps"] == pytest.approx(adv["level"] * 0.5 * 5.0)
        assert adv["state"]["position_m"] == pytest.approx(200.0, abs=2.0)
        assert adv["next_stop"] == 1 and adv["expected_arrival_s"] > 60 and not adv["stale"]
        assert client.get("/v1/advice/nobody").status_code == 404
        snap = client.get("/v1/advice").json()
        assert [s["expected_waiting"] for s in snap["routes"][0]["stops"]][0] >= 1  # demand since t = 0
        metrics = client.get("/metrics").text
        for name in ("safestop_decision_seconds_bucket", "safestop_feed_age_seconds", "safestop_buses_tracked",
                     "safestop_reports_rejected_total", "safestop_report_to_advice_seconds_bucket"):
            assert name in metrics
        assert client.get("/healthz").json()["buses_tracked"] == 1
        assert client.get("/openapi.json").json()["paths"]["/v1/advice"]
        # the API page and every file it loads come from the service itself, none from a CDN
        page = client.get("/docs")
        assert page.status_code == 200 and "/openapi.json" in client.get("/docs/init.js").text
        scripts = re.findall(r'(?:src|href)="([^"]+)"', page.text)
        assert scripts and all(u.startswith("/docs/") for u in scripts), scripts
        for url in scripts:
            assert client.get(url).status_code == 200, url


def test_every_bad_report_is_skipped_with_a_counted_reason_and_the_last_advice_kept(route: Route) -> None:
    service = fresh_service(route, stale_s=30.0)
    with TestClient(create_app(service, ServeOptions(max_body_bytes=5000)), base_url=BASE) as client:
        assert _post(client, [_report(service, 0, 100, 300.0)], 100).json()["accepted"] == 1
        good = client.get("/v1/advice/v0").json()
        cases = {
            "unknown_trip": [VehicleReport("v9", "no-such-trip", None, EPOCH + 101, 29.7, -95.45, None, 5.0)],
            "unknown_vehicle": [_report(service, 1, 101, 300.0, trip=None, vehicle="stranger")],
            "future_timestamp": [_report(service, 0, 200, 310.0)],
            "out_of_order": [_report(service, 0, 90, 310.0)],
            "duplicate": [_report(service, 0, 100, 300.0)],
            "off_route": [_report(service, 0, 101, 305.0, off_m=150.0)],
            "too_old": [VehicleReport("v0", None, None, EPOCH - 10, 29.7, -95.45)],
            "no_position": [VehicleReport("v0", None, None, EPOCH + 101)],
        }
        for reason, reports in cases.items():
            resp = _post(client, reports, 101)
            status = 422 if reason in EDGE_REASONS else 200  # nothing accepted, refused for its own values
            assert resp.status_code == status and resp.json()["rejected"] == {reason: 1}, reason
            kept = client.get("/v1/advice/v0").json()["state"]  # the advice still comes from the last good report
            assert (kept["report_t_s"], kept["report_timestamp"]) == (100, good["state"]["report_timestamp"]), reason
        assert client.post("/v1/vehicle-positions", content=b"\x0a\xff\xff\xff", headers=PB).status_code == 400
        assert client.post("/v1/vehicle-positions", content=b"{not json", headers={
            "Content-Type": "application/json"}).status_code == 400
        assert client.post("/v1/vehicle-positions", content=b"\x00" * 6000, headers=PB).status_code == 413
        assert client.post("/v1/stop-counts", json={"stops": [{"stop": 99, "waiting": 1}]}).status_code == 400
        # time moves on (a later feed with nothing usable): the advice stays, marked stale
        _post(client, [], 160)
        late = client.get("/v1/advice/v0").json()
        assert late["stale"] and late["report_age_s"] == pytest.approx(60.0) and late["state"]["report_t_s"] == 100
        rejected = client.get("/healthz").json()["rejected"]
        assert rejected == {**{r: 1 for r in cases}, "malformed": 2, "too_large": 1, "bad_count": 1}
        assert client.get("/healthz").status_code == 200  # still serving
        metrics = client.get("/metrics").text
        assert 'safestop_reports_rejected_total{reason="off_route"} 1.0' in metrics


def test_writes_need_the_token_when_one_is_set(route: Route) -> None:
    service = fresh_service(route)
    with TestClient(create_app(service, ServeOptions(token="s3cret")), base_url=BASE) as client:
        feed = encode_feed([_report(service, 0, 100, 300.0)], EPOCH + 100)
        assert client.post("/v1/vehicle-positions", content=feed, headers=PB).status_code == 401
        assert client.post("/v1/vehicle-positions", content=feed,
                           headers={**PB, "Authorization": "Bearer wrong"}).status_code == 401
        assert client.post("/v1/stop-counts", json={"stops": []}).status_code == 401
        ok = client.post("/v1/vehicle-positions", content=feed, headers={**PB, "Authorization": "Bearer s3cret"})
        assert ok.status_code == 200 and ok.json()["accepted"] == 1
        assert client.get("/v1/advice").status_code == 200  # reads are open
        assert service.rejected["unauthorized"] == 3


def test_serve_refuses_to_bind_beyond_loopback_without_a_token(capsys: pytest.CaptureFixture[str],
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("SAFESTOP_TOKEN", raising=False)
    with pytest.raises(SystemExit) as exc:
        main(["serve", "--host", "0.0.0.0"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--token" in err[0]


def test_the_estimate_of_riders_on_board_lets_off_what_the_scenario_expects_at_a_stop() -> None:
    """Without counts, an arriving bus's riders on board drop by the expected alighting of the scenario's rule."""
    paper = Route.build(builtin_scenario("bellaire"), None, "lookahead", 5).estimator
    mean = builtin_scenario("bellaire").alighting.distribution().mean
    assert paper.expected_alighting(2, 10, 600) == pytest.approx(mean)
    assert paper.expected_alighting(2, 1, 600) == 1.0  # never more than are on board
    data = builtin_scenario("bellaire").model_dump()
    data["alighting"]["share"] = [1.0, 0.1, 0.5, 0.9]
    shares = Route.build(Scenario.from_dict(data), None, "lookahead", 5).estimator
    assert [shares.expected_alighting(m, 20, 600) for m in (1, 2, 3)] == pytest.approx([2.0, 10.0, 18.0])
    sc = builtin_scenario("bellaire-od")
    od = Route.build(sc, None, "lookahead", 5).estimator
    table = [[x / sum(row) for x in row] for row in sc.alighting.od or []]
    # stop 1: only the depot's riders are on board, so the share is the depot row's share for stop 1
    assert od.expected_alighting(1, 30, 600) == pytest.approx(30 * table[0][1])
    # stop 2: the riders of the depot and stop 1, weighed by their stops' demand, bound for 2, 3 or the depot
    rate = [od.model.batch_distribution(i, 600).mean for i in (0, 1)]
    bound = [sum(r * table[i][j] for i, r in enumerate(rate)) for j in (2, 3, 0)]
    assert od.expected_alighting(2, 30, 600) == pytest.approx(30 * bound[0] / sum(bound))


def test_stop_counts_and_onboard_counts_set_the_estimate(route: Route) -> None:
    service = fresh_service(route)
    with TestClient(create_app(service), base_url=BASE) as client:
        counts = {"timestamp": EPOCH + 100, "stops": [{"stop": 2, "waiting": 7}],
                  "vehicles": [{"vehicle_id": "v0", "onboard": 12}]}
        assert client.post("/v1/stop-counts", json=counts).status_code == 200
        _post(client, [_report(service, 0, 100, 300.0)], 100)
        snap = client.get("/v1/advice").json()
        assert snap["routes"][0]["stops"][2]["expected_waiting"] == 7
        assert snap["vehicles"][0]["state"]["onboard"] == 12
        _post(client, [_report(service, 0, 130, 380.0)], 130)  # a batch arrives at 120 s: the demand's mean
        assert client.get("/v1/advice").json()["routes"][0]["stops"][2]["expected_waiting"] == 7 + 2


def test_event_stream_sends_snapshots(route: Route) -> None:
    service = fresh_service(route)
    with TestClient(create_app(service), base_url=BASE) as client:
        _post(client, [_report(service, 0, 100, 300.0)], 100)
        with client.stream("GET", "/v1/advice/stream?max_events=1") as resp:
            assert resp.headers["content-type"].startswith("text/event-stream")
            body = b"".join(resp.iter_bytes()).decode()
        assert body.startswith("event: advice\ndata: {") and '"vehicle_id": "v0"' in body


def _slow_app() -> FastAPI:
    slow = FastAPI()

    @slow.get("/feed")
    async def feed() -> None:
        await asyncio.sleep(1.5)

    return slow


def test_a_feed_url_that_is_down_or_slow_is_counted_and_serving_goes_on(route: Route) -> None:
    service = fresh_service(route)
    with running_server(_slow_app()) as slow_url:
        async def poll_both() -> None:
            async with httpx.AsyncClient(timeout=0.3) as client:
                down = ServeOptions(feed=FeedSource("http://127.0.0.1:9/feed", 1.0, 0.3))
                await _poll_once(service, down, client)
                slow = ServeOptions(feed=FeedSource(f"{slow_url}/feed", 1.0, 0.3))
                await _poll_once(service, slow, client)

        started = time.monotonic()
        asyncio.run(poll_both())
        assert time.monotonic() - started < 1.4  # the slow feed was given up on, not waited for
    assert service.fetch_errors == {"down": 1, "timeout": 1}
    assert service.health()["feed_fetch_errors"] == {"down": 1, "timeout": 1}


def test_a_polled_file_feeds_the_service(route: Route, tmp_path: Path) -> None:
    service = fresh_service(route)
    feed = tmp_path / "positions.pb"
    feed.write_bytes(encode_feed([_report(service, 0, 100, 300.0)], EPOCH + 100))

    async def poll() -> None:
        async with httpx.AsyncClient() as client:
            await _poll_once(service, ServeOptions(feed=FeedSource(str(feed))), client)

    asyncio.run(poll())
    assert service.accepted == 1 and service.advice_of("v0") is not None


def test_nothing_is_written_outside_the_data_folder(route: Route, tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    service = fresh_service(route)
    data = tmp_path / "data"
    with TestClient(create_app(service, ServeOptions(data_dir=data, record=True)), base_url=BASE) as client:
        _post(client, [_report(service, 0, 100, 300.0)], 100)
        client.post("/v1/vehicle-positions", content=b"\xff", headers=PB)
    written = sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*") if p.is_file())
    assert written == [os.path.join("data", "advice-last.json"), os.path.join("data", "vehicle-positions.ndjson")]
    assert len((data / "vehicle-positions.ndjson").read_text().splitlines()) == 1


def test_a_recorded_feed_replays_into_advice(route: Route) -> None:
    recorded = Path(__file__).parent / "data" / "serve" / "bellaire-4bus-noisy.ndjson"
    service = fresh_service(route)
    with TestClient(create_app(service), base_url=BASE) as client:
        lines = recorded.read_text().splitlines()
        for line in lines:
            resp = client.post("/v1/vehicle-positions", content=line, headers={"Content-Type": "application/json"})
            assert resp.status_code == 200
        snap = client.get("/v1/advice").json()
    assert len(lines) >= 100 and service.accepted > 100
    assert {v["vehicle_id"] for v in snap["vehicles"]} >= {"bellaire-4bus-bus-0", "bellaire-4bus-bus-1"}


@pytest.mark.parametrize("scenario", ["bellaire", "bellaire-4bus"])
def test_lockstep_replay_over_http_gives_the_tables_of_simulate(scenario: str, tmp_path: Path) -> None:
    from safestop.serve.replay import FeedNoise
    from safestop.serve.replay_run import run_replay

    summary = run_replay(scenario, 3, 330, "lookahead", None, FeedNoise(), tmp_path / "r")
    head = summary["headline"]
    assert head["tables_identical_to_simulate"], head["differing_tables"]
    report = (tmp_path / "r" / "replay.md").read_text(encoding="utf-8")
    assert "the tables are **identical** to `safestop simulate` of the policy `lookahead` for the seed." in report
    assert head["advice_followed"] > 50 and head["decisions_without_advice"] == 0 and head["reports_rejected"] == {}
    errors = summary["estimate_errors"].set_index("estimate")
    assert (errors.loc[errors.index != "at a stop (share right)", "rms_error"] == 0).all()


def test_noisy_replay_reports_the_waiting_it_costs_and_the_estimate_errors(tmp_path: Path) -> None:
    from safestop.serve.replay import FeedNoise
    from safestop.serve.replay_run import run_replay

    summary = run_replay("bellaire", 0, 300, "lookahead", None, FeedNoise(10.0, (1, 30), 0.1), tmp_path / "r")
    head = summary["headline"]
    assert not head["lockstep"] and head["passenger_seconds"]["replay"] > 0
    errors = summary["estimate_errors"].set_index("estimate")
    assert 0 < errors.loc["position (m)", "rms_error"] < 100
    report = (tmp_path / "r" / "replay.md").read_text()
    assert "GPS noise 10 m" in report and "position (m)" in report
    assert (tmp_path / "r" / "estimate_errors.csv").is_file() and (tmp_path / "r" / "summary.json").is_file()


def test_shapes_load_from_geojson_and_csv_scaled_to_the_loop(tmp_path: Path) -> None:
    import json

    from safestop.errors import ConfigError
    from safestop.serve.geometry import load_shape

    pts = [(29.70, -95.46), (29.70, -95.45), (29.71, -95.45), (29.71, -95.46)]
    geo = tmp_path / "loop.geojson"
    geo.write_text(json.dumps({"type": "Feature", "geometry": {"type": "LineString",
                                                               "coordinates": [[lon, lat] for lat, lon in pts]}}))
    csv_file = tmp_path / "loop.csv"
    csv_file.write_text("lat,lon\n" + "".join(f"{lat},{lon}\n" for lat, lon in pts))
    for path in (geo, csv_file):
        shape = load_shape(str(path), 4000.0)
        assert shape.loop_m == pytest.approx(4000.0) and len(shape.lat) == 5  # closed back to the first point
        lat, lon = shape.point_at(1000.0)
        assert shape.project(lat, lon)[0] == pytest.approx(1000.0, abs=0.5)
    bad = tmp_path / "bad.csv"
    bad.write_text("lat,lon\nx,y\n")
    with pytest.raises(ConfigError, match="`shape`"):
        load_shape(str(bad), 4000.0)
    with pytest.raises(ConfigError, match="no such file"):
        load_shape(str(tmp_path / "missing.csv"), 4000.0)


@pytest.mark.parametrize(("args", "flag"), [(["--interval-s", "0"], "--interval-s"), (["--drop", "1.5"], "--drop"),
                                             (["--horizon", "0"], "--horizon"),
                                             (["--policy", "baseline"], "--policy")])
def test_replay_bad_flags_are_one_line_and_exit_2(args: list[str], flag: str, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["replay", "--duration", "5", "--out", str(tmp_path / "r"), *args])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and flag in err[0], err
    assert not (tmp_path / "r").exists()


def test_the_serve_command_starts_serves_and_guards_writes(tmp_path: Path) -> None:
    import socket
    import subprocess
    import sys

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {**os.environ, "SAFESTOP_TOKEN": "t0ken", "PYTHONPATH": os.pathsep.join(
        [str(Path(__file__).resolve().parent.parent / "src"), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, "-m", "safestop.cli.main", "serve", "--scenario", "bellaire", "--port",
                             str(port), "--horizon", "5", "--data", str(tmp_path / "data")], env=env, cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                if httpx.get(url + "/healthz", timeout=1).json()["status"] == "no reports yet":
                    break
            except httpx.HTTPError:
                pass
            assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read() if proc.stderr else ""
            time.sleep(0.2)
        assert httpx.post(url + "/v1/vehicle-positions", content=b"").status_code == 401
        ok = httpx.post(url + "/v1/vehicle-positions", content=encode_feed([], int(time.time())),
                        headers={"Authorization": "Bearer t0ken"})
        assert ok.status_code == 200 and ok.json()["accepted"] == 0
        assert "safestop advisory service" in httpx.get(url + "/openapi.json").text
        assert "<svg" not in httpx.get(url + "/").text and "safestop: dispatcher" in httpx.get(url + "/").text
    finally:
        proc.terminate()
        proc.wait(timeout=20)
    assert sorted(p.name for p in tmp_path.rglob("*") if p.is_file()) == ["advice-last.json"]
