"""The service's edge: every number and timestamp checked, every cap, each a 4xx and a counted reason.

Each case asserts the status, the reason counted by the service (and on ``/metrics``), and that
``/healthz`` answers within a second afterwards.
"""

from __future__ import annotations

import asyncio
import json
import math
import re
import socket
import time
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient
from google.transit import gtfs_realtime_pb2 as rt

from safestop.model.builtin import builtin_scenario
from safestop.model.plant import DWELL
from safestop.serve.app import FeedSource, ServeOptions, create_app, running_server
from safestop.serve.engine import MAX_PENDING_IDS, AdvisoryService, IngestResult, Route
from safestop.serve.feed import VehicleReport, encode_feed
from serve_support import BASE, EPOCH, PB, bellaire_4bus_route, fresh_service


@pytest.fixture(scope="module")
def route() -> Route:
    return bellaire_4bus_route()




def _good(service: AdvisoryService, t_s: int, bus: int = 0, vehicle: str | None = None) -> VehicleReport:
    r = service.routes[0]
    lat, lon = r.estimator.shape.point_at(300.0 + 5 * (t_s - 100))
    trip = r.estimator.trip_ids[r.model.timetable.trip_of(bus, 0)]
    return VehicleReport(vehicle or f"v{bus}", trip, None, EPOCH + t_s, lat, lon, None, 5.0)


def _message(service: AdvisoryService, t_s: int, **fields: float) -> bytes:
    """One vehicle's message with ``fields`` written raw into the protobuf (NaN, infinities, anything)."""
    msg = rt.FeedMessage()
    msg.ParseFromString(encode_feed([_good(service, t_s)], EPOCH + t_s))
    vp = msg.entity[0].vehicle
    for name, value in fields.items():
        if name == "timestamp":
            vp.timestamp = int(value)
        elif name == "header_timestamp":
            msg.header.timestamp = int(value)
        else:
            setattr(vp.position, name, value)
    return msg.SerializeToString()


def _healthy(client: TestClient | httpx.Client) -> dict[str, object]:
    started = time.monotonic()
    resp = client.get("/healthz")
    assert resp.status_code == 200 and time.monotonic() - started < 1.0
    return resp.json()  # type: ignore[no-any-return]


def _counted(client: TestClient | httpx.Client, reason: str) -> float:
    for line in client.get("/metrics").text.splitlines():
        if line.startswith(f'safestop_reports_rejected_total{{reason="{reason}"}}'):
            return float(line.rsplit(" ", 1)[1])
    return 0.0


NAN, INF = math.nan, math.inf


@pytest.mark.parametrize(("fields", "reason"), [
    ({"latitude": NAN}, "bad_position"), ({"longitude": INF}, "bad_position"), ({"latitude": 91.0}, "bad_position"),
    ({"longitude": -INF}, "bad_position"),
    ({"odometer": NAN}, "bad_odometer"), ({"odometer": INF}, "bad_odometer"), ({"odometer": -1e30}, "bad_odometer"),
    ({"odometer": 50_000.0}, "bad_odometer"),  # finite, but a dozen loops off the trip it reports: not clamped
    ({"speed": NAN}, "bad_speed"), ({"speed": INF}, "bad_speed"), ({"speed": 1e6}, "bad_speed"),
    ({"speed": -3.0}, "bad_speed"),
    ({"timestamp": 1.8e12}, "timestamp_not_seconds"),  # milliseconds
    ({"header_timestamp": 1.8e12}, "timestamp_not_seconds"),
    ({"header_timestamp": EPOCH + 365 * 86400}, "future_timestamp"),  # a year ahead of the feed's clock
])
def test_a_number_out_of_bounds_is_a_422_with_its_reason(route: Route, fields: dict[str, float],
                                                         reason: str) -> None:
    service = fresh_service(route)
    with TestClient(create_app(service), base_url=BASE) as client:
        client.post("/v1/vehicle-positions", content=encode_feed([_good(service, 99)], EPOCH + 99), headers=PB)
        resp = client.post("/v1/vehicle-positions", content=_message(service, 100, **fields), headers=PB)
        assert resp.status_code == 422, resp.text
        assert service.rejected[reason] == 1 and _counted(client, reason) == 1.0
        assert client.get("/v1/advice/v0").json()["state"]["report_t_s"] == 99  # the last good advice stays
        assert _healthy(client)["rejected"] == {reason: 1}


@pytest.mark.parametrize("field", ["latitude", "speed", "odometer"])
def test_json_nan_and_infinity_are_refused_too(route: Route, field: str) -> None:
    service = fresh_service(route)
    body = json.loads(encode_feed([_good(service, 100)], EPOCH + 100, as_json=True))
    body["entity"][0]["vehicle"]["position"][field] = "NaN"
    with TestClient(create_app(service), base_url=BASE) as client:
        resp = client.post("/v1/vehicle-positions", content=json.dumps(body), headers={
            "Content-Type": "application/json"})
        reason = {"latitude": "bad_position", "speed": "bad_speed", "odometer": "bad_odometer"}[field]
        assert resp.status_code == 422 and resp.json()["rejected"] == {reason: 1}
        assert _counted(client, reason) == 1.0
        _healthy(client)


def test_good_reports_beside_a_bad_one_get_their_advice(route: Route) -> None:
    service = fresh_service(route)
    msg = rt.FeedMessage()
    msg.ParseFromString(encode_feed([_good(service, 100, 0), _good(service, 100, 1)], EPOCH + 100))
    msg.entity[1].vehicle.position.latitude = NAN
    with TestClient(create_app(service), base_url=BASE) as client:
        resp = client.post("/v1/vehicle-positions", content=msg.SerializeToString(), headers=PB)
        got = resp.json()
        assert resp.status_code == 200 and got["accepted"] == 1 and got["rejected"] == {"bad_position": 1}
        assert [a["vehicle_id"] for a in got["advice"]] == ["v0"]
        _healthy(client)


def test_a_bus_repeated_in_a_message_is_decided_once(route: Route) -> None:
    service = fresh_service(route)
    copies = [_good(service, 100)] * 300 + [_good(service, 101)]  # the newest copy is the one taken
    with TestClient(create_app(service), base_url=BASE) as client:
        resp = client.post("/v1/vehicle-positions", content=encode_feed(copies, EPOCH + 101), headers=PB)
        got = resp.json()
        assert resp.status_code == 200 and got["accepted"] == 1 and got["rejected"] == {"duplicate_in_message": 300}
        assert len(got["advice"]) == 1 and got["advice"][0]["state"]["report_t_s"] == 101
        assert service.m_decision._sum is not None  # noqa: SLF001 - the histogram exists
        decisions = [m for m in service.registry.collect() if m.name == "safestop_decision_seconds"][0]
        assert [s.value for s in decisions.samples if s.name.endswith("_count")] == [1.0]
        assert _counted(client, "duplicate_in_message") == 300.0
        _healthy(client)


def test_a_message_of_more_vehicles_than_the_limit_is_refused_whole(route: Route) -> None:
    service = fresh_service(route, max_vehicles=20)
    reports = [_good(service, 100, 0, vehicle=f"x{i}") for i in range(21)]
    with TestClient(create_app(service), base_url=BASE) as client:
        resp = client.post("/v1/vehicle-positions", content=encode_feed(reports, EPOCH + 100), headers=PB)
        assert resp.status_code == 413 and "limit of 20" in resp.json()["detail"]
        assert service.accepted == 0 and _counted(client, "too_many_vehicles") == 1.0
        _healthy(client)


def test_a_message_of_10000_vehicles_on_known_trips_is_refused_at_once(route: Route) -> None:
    """The issue's 624 KB message: refused whole before any report is folded, and the service answers."""
    service = fresh_service(route)
    reports = [_good(service, 100, i % 4, vehicle=f"fleet-{i}") for i in range(10_000)]
    body = encode_feed(reports, EPOCH + 100)
    assert len(body) > 500_000
    with TestClient(create_app(service), base_url=BASE) as client:
        started = time.monotonic()
        resp = client.post("/v1/vehicle-positions", content=body, headers=PB)
        assert resp.status_code == 413 and "10000 vehicles" in resp.json()["detail"]
        assert time.monotonic() - started < 5.0
        assert service.accepted == 0 and _counted(client, "too_many_vehicles") == 1.0
        assert _healthy(client)["rejected"] == {"too_many_vehicles": 1}


def test_5000_vehicles_on_the_trips_of_4_buses_are_decided_once_per_bus(route: Route) -> None:
    """Under the cap, many vehicles claiming the same blocks cost one decision per bus, not per report."""
    service = fresh_service(route)
    reports = [_good(service, 100, i % 4, vehicle=f"fleet-{i}") for i in range(5000)]
    with TestClient(create_app(service), base_url=BASE) as client:
        resp = client.post("/v1/vehicle-positions", content=encode_feed(reports, EPOCH + 100), headers=PB)
        assert resp.status_code == 200, resp.text
        got = resp.json()
        assert got["accepted"] + sum(got["rejected"].values()) == 5000
        assert len(got["advice"]) == len({a["bus"] for a in got["advice"]}) <= 4
        decisions = [m for m in service.registry.collect() if m.name == "safestop_decision_seconds"][0]
        assert [s.value for s in decisions.samples if s.name.endswith("_count")][0] <= 4
        _healthy(client)


@pytest.mark.parametrize(("timestamp", "reason"), [
    ("Infinity", "bad_timestamp"), ("NaN", "bad_timestamp"), ('"soon"', "bad_timestamp"),
    (str(EPOCH + 100 + 365 * 86400), "future_timestamp"), (str((EPOCH + 100) * 1000), "timestamp_not_seconds"),
    (str(EPOCH - 3600), "too_old"),
])
def test_stop_counts_check_their_timestamp(route: Route, timestamp: str, reason: str) -> None:
    service = fresh_service(route)
    with TestClient(create_app(service), base_url=BASE) as client:
        client.post("/v1/vehicle-positions", content=encode_feed([_good(service, 100)], EPOCH + 100), headers=PB)
        body = '{"timestamp": ' + timestamp + ', "stops": [{"stop": 1, "waiting": 3}]}'
        resp = client.post("/v1/stop-counts", content=body, headers={"Content-Type": "application/json"})
        assert resp.status_code == 422 and reason in resp.json()["detail"]
        assert _counted(client, reason) == 1.0
        assert all(q["expected_waiting"] >= 0 for q in client.get("/v1/advice").json()["routes"][0]["stops"])
        _healthy(client)


@pytest.mark.parametrize("waiting", ["1e9", "2.5", "-1", "true", '"3"'])
def test_stop_counts_are_whole_numbers_in_range(route: Route, waiting: str) -> None:
    service = fresh_service(route)
    with TestClient(create_app(service), base_url=BASE) as client:
        body = '{"timestamp": ' + str(EPOCH) + ', "stops": [{"stop": 1, "waiting": ' + waiting + '}]}'
        resp = client.post("/v1/stop-counts", content=body, headers={"Content-Type": "application/json"})
        assert resp.status_code == 400 and _counted(client, "bad_count") == 1.0
        _healthy(client)


def test_onboard_counts_of_unknown_vehicles_are_kept_up_to_a_limit(route: Route) -> None:
    service = fresh_service(route)
    with TestClient(create_app(service), base_url=BASE) as client:
        sent, accepted = 0, 0
        while sent < MAX_PENDING_IDS + 2000:
            vehicles = [{"vehicle_id": f"ghost-{sent + i}", "onboard": 1} for i in range(4000)]
            resp = client.post("/v1/stop-counts", json={"timestamp": EPOCH, "vehicles": vehicles})
            sent += len(vehicles)
            accepted += resp.json()["accepted"] if resp.status_code == 200 else 0
        assert accepted == MAX_PENDING_IDS
        assert sum(len(r.estimator.pending_onboard) for r in service.routes) == MAX_PENDING_IDS
        assert _counted(client, "too_many_ids") == sent - MAX_PENDING_IDS
        _healthy(client)


def test_counts_for_200000_unknown_vehicle_ids_are_not_stored_without_limit(route: Route) -> None:
    """The issue's 200,000 ids, 5,000 a post: the first MAX_PENDING_IDS kept, every other one counted."""
    service = fresh_service(route)
    with TestClient(create_app(service), base_url=BASE) as client:
        statuses = []
        for start in range(0, 200_000, 5000):
            vehicles = [{"vehicle_id": f"g{start + i}", "onboard": 1} for i in range(5000)]
            resp = client.post("/v1/stop-counts", json={"timestamp": EPOCH, "vehicles": vehicles})
            statuses.append(resp.status_code)
        assert statuses[:2] == [200, 200] and set(statuses[2:]) == {422}
        assert "too_many_ids" in resp.json()["detail"]
        assert sum(len(r.estimator.pending_onboard) for r in service.routes) == MAX_PENDING_IDS
        assert _counted(client, "too_many_ids") == 200_000 - MAX_PENDING_IDS
        _healthy(client)


def test_a_body_trickled_in_is_cut_off(route: Route) -> None:
    service = fresh_service(route)
    with running_server(create_app(service, ServeOptions(body_timeout_s=1.0))) as url:
        host, port = url.removeprefix("http://").split(":")
        started = time.monotonic()
        with socket.create_connection((host, int(port)), timeout=5) as sock:
            sock.sendall(b"POST /v1/vehicle-positions HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                         b"Content-Type: application/x-protobuf\r\nContent-Length: 100\r\n\r\n")
            answer = b""
            for _ in range(40):  # one byte every 0.1 s: 4 s if the service waited for the whole body
                try:
                    sock.sendall(b"\x0a")
                except OSError:
                    break
                sock.settimeout(0.1)
                try:
                    answer += sock.recv(4096)
                except TimeoutError:
                    continue
                if answer:
                    break
        assert answer.startswith(b"HTTP/1.1 408"), answer[:200]
        assert time.monotonic() - started < 2.5
        with httpx.Client(base_url=url) as client:
            assert _counted(client, "slow_body") == 1.0
            _healthy(client)


def test_the_poll_loop_reads_a_good_file_after_a_bad_one(route: Route, tmp_path: Path) -> None:
    service = fresh_service(route)
    feed = tmp_path / "positions.pb"
    feed.write_bytes(_message(service, 100, latitude=NAN))
    opts = ServeOptions(feed=FeedSource(str(feed), poll_s=0.1))
    with TestClient(create_app(service, opts), base_url=BASE) as client:
        deadline = time.monotonic() + 10
        while service.rejected["bad_position"] == 0:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        feed.write_bytes(b"\x0a\xff\xff\xff")  # not even a message
        while service.rejected["malformed"] == 0:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        feed.write_bytes(encode_feed([_good(service, 101)], EPOCH + 101))
        while service.accepted == 0:
            assert time.monotonic() < deadline, service.rejected
            time.sleep(0.05)
        assert client.get("/v1/advice/v0").json()["state"]["report_t_s"] == 101
        assert _healthy(client)["status"] == "ok"


def test_the_poll_loop_survives_what_the_service_does_not_expect(route: Route, tmp_path: Path) -> None:
    """A poll that raises something unforeseen is counted, and polling goes on."""
    service = fresh_service(route)
    feed = tmp_path / "positions.pb"
    feed.write_bytes(encode_feed([_good(service, 100)], EPOCH + 100))
    calls = {"n": 0}
    real = service.ingest_body

    def flaky(*args: object, **kw: object) -> object:
        calls["n"] += 1
        if calls["n"] == 1:
            raise RuntimeError("a fault nobody foresaw")
        return real(*args, **kw)  # type: ignore[arg-type]

    service.ingest_body = flaky  # type: ignore[method-assign]
    with TestClient(create_app(service, ServeOptions(feed=FeedSource(str(feed), poll_s=0.1))), base_url=BASE):
        deadline = time.monotonic() + 10
        while service.accepted == 0:
            assert time.monotonic() < deadline
            time.sleep(0.05)
    assert service.fetch_errors["poll_error"] == 1


def test_unknown_vehicles_and_trips_are_shown_and_logged_at_most_once_a_minute(
        route: Route, caplog: pytest.LogCaptureFixture) -> None:
    service = fresh_service(route)
    strangers = [VehicleReport(f"stranger-{i}", "no-such-trip", None, EPOCH + 100, 29.7, -95.45) for i in range(3)]
    lost = [VehicleReport("lost-7", None, None, EPOCH + 100, 29.7, -95.45)]
    with caplog.at_level("WARNING", logger="safestop.serve"), TestClient(create_app(service), base_url=BASE) as c:
        for t in (100, 101):
            c.post("/v1/vehicle-positions", content=encode_feed(strangers + lost, EPOCH + t), headers=PB)
        unknown = c.get("/v1/advice").json()["unknown"]
        assert unknown["trips"] == [{"id": "no-such-trip", "reports": 6, "last_seen": EPOCH + 101}]
        assert unknown["vehicles"] == [{"id": "lost-7", "reports": 2, "last_seen": EPOCH + 101}]
        assert _healthy(c)["unknown"] == unknown
    notes = [r for r in caplog.records if "unknown" in r.getMessage()]
    assert len(notes) == 1 and "no-such-trip" in notes[0].getMessage()


def test_reading_a_feed_while_a_poll_waits_is_not_blocked(route: Route) -> None:
    """A slow client's body does not hold up another client's report (the loop is not blocked)."""
    service = fresh_service(route)

    async def both(url: str) -> float:
        reader, writer = await asyncio.open_connection(*url.removeprefix("http://").split(":"))
        writer.write(b"POST /v1/vehicle-positions HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: 100\r\n\r\n")
        await writer.drain()
        async with httpx.AsyncClient(base_url=url) as client:
            started = time.monotonic()
            resp = await client.post("/v1/vehicle-positions", headers=PB,
                                     content=encode_feed([_good(service, 100)], EPOCH + 100))
            assert resp.status_code == 200 and resp.json()["accepted"] == 1
            took = time.monotonic() - started
        writer.close()
        return took

    with running_server(create_app(service, ServeOptions(body_timeout_s=5.0))) as url:
        assert asyncio.run(both(url)) < 1.0


BLANK_TOKEN = "--token (or SAFESTOP_TOKEN) must not be blank nor start or end with a space"


@pytest.mark.parametrize(("args", "flag"), [
    (["--host", "0.0.0.0", "--token", " "], f"safestop: {BLANK_TOKEN}"),  # the exact inputs, exact lines
    (["--data", "FILE"], "safestop: --data must be a folder, and FILE is a file"),
    (["--vehicle-positions", "nosuch.pb"], "safestop: --vehicle-positions: no such file nosuch.pb"),
    (["--token", ""], "--token"),
    (["--vehicle-positions", "ftp://agency.example/vp.pb"], "--vehicle-positions"),
    (["--host", "192.0.2.1"], "--token"), (["--shape", "nosuch.csv"], "--shape"),
])
def test_serve_refuses_unsafe_or_missing_inputs_in_one_line(args: list[str], flag: str, tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str],
                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    from safestop.cli.main import main

    monkeypatch.delenv("SAFESTOP_TOKEN", raising=False)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "FILE").write_text("mine\n")
    with pytest.raises(SystemExit) as exc:
        main(["serve", "--port", "0", *args])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and (err[0] == flag if flag.startswith("safestop: ") else flag in err[0]), err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["FILE"] and (tmp_path / "FILE").read_text() == "mine\n"


def test_any_loopback_address_serves_without_a_token_as_the_help_says() -> None:
    from safestop.cli.serve import check_serve_flags, served_names
    from safestop.errors import ConfigError

    for host in ("127.0.0.1", "127.0.0.2", "::1", "localhost"):
        check_serve_flags(host, None, None, None, False)
    with pytest.raises(ConfigError, match="loopback address"):
        check_serve_flags("10.0.0.1", None, None, None, False)
    assert {"127.0.0.2:8080", "127.0.0.2", "localhost:8080"} <= set(served_names("127.0.0.2", 8080))


def test_serve_on_port_0_prints_the_port_it_bound(tmp_path: Path) -> None:
    import os
    import subprocess
    import sys

    src = str(Path(__file__).resolve().parent.parent / "src")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([src, os.environ.get("PYTHONPATH", "")])}
    env.pop("SAFESTOP_TOKEN", None)
    proc = subprocess.Popen([sys.executable, "-m", "safestop.cli.main", "serve", "--scenario", "bellaire-4bus",
                             "--port", "0", "--horizon", "5"], env=env, cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        port = int(re.search(r"http://127\.0\.0\.1:(\d+) ", line).group(1))  # type: ignore[union-attr]
        assert port > 0, line
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=5) as client:
            assert _healthy(client)["status"] == "no reports yet"
            # DNS rebinding: the same socket asked for another name is refused, and counted
            assert client.get("/v1/advice", headers={"Host": "evil.example"}).status_code == 421
            assert _counted(client, "bad_host") == 1.0
    finally:
        proc.terminate()
        proc.wait(timeout=20)


@pytest.mark.parametrize(("headers", "status", "reason"), [
    ({"Origin": "https://evil.example", **PB}, 403, "cross_site"),
    ({"Origin": "null", **PB}, 403, "cross_site"),
    ({"Sec-Fetch-Site": "cross-site", **PB}, 403, "cross_site"),
    ({"Content-Type": "text/plain"}, 415, "bad_content_type"),
    ({"Content-Type": "application/x-www-form-urlencoded"}, 415, "bad_content_type"),
    ({"Content-Type": "multipart/form-data; boundary=x"}, 415, "bad_content_type"),
    ({"Host": "evil.example", **PB}, 421, "bad_host"),
])
@pytest.mark.parametrize("token", [None, "s3cret"])
def test_cross_site_writes_and_foreign_hosts_are_refused_with_or_without_a_token(
        route: Route, headers: dict[str, str], status: int, reason: str, token: str | None) -> None:
    service = fresh_service(route)
    auth = {"Authorization": f"Bearer {token}"} if token else {}
    with TestClient(create_app(service, ServeOptions(token=token)), base_url=BASE) as client:
        body = encode_feed([_good(service, 100)], EPOCH + 100)
        resp = client.post("/v1/vehicle-positions", content=body, headers={**headers, **auth})
        assert resp.status_code == status and service.accepted == 0
        assert _counted(client, reason) == 1.0
        same_site = client.post("/v1/vehicle-positions", content=body, headers={
            **PB, **auth, "Origin": "http://127.0.0.1", "Sec-Fetch-Site": "same-origin"})
        assert same_site.status_code == 200 and same_site.json()["accepted"] == 1
        _healthy(client)


def test_every_answer_carries_a_policy_that_allows_no_inline_script(route: Route) -> None:
    service = fresh_service(route)
    with TestClient(create_app(service), base_url=BASE) as client:
        for path in ("/", "/page.js", "/docs", "/docs/init.js", "/v1/advice", "/healthz"):
            resp = client.get(path)
            csp = resp.headers["content-security-policy"]
            assert resp.status_code == 200 and "script-src 'self';" in csp and "unsafe-inline" not in csp.split(
                "script-src")[1].split(";")[0], path
            assert resp.headers["x-content-type-options"] == "nosniff"
        for path in ("/", "/docs"):
            assert not re.search(r"<script(?![^>]*\bsrc=)[^>]*>", client.get(path).text), path  # none inline
        assert "innerHTML" not in client.get("/page.js").text


def test_the_openapi_description_has_every_body(route: Route) -> None:
    service = fresh_service(route)
    with TestClient(create_app(service), base_url=BASE) as client:
        spec = client.get("/openapi.json").json()
    assert spec["openapi"].startswith("3.1")
    paths = spec["paths"]
    feed = paths["/v1/vehicle-positions"]["post"]
    assert set(feed["requestBody"]["content"]) == {"application/x-protobuf", "application/json"}
    assert feed["responses"]["200"]["content"]["application/json"]["schema"] == {"$ref": "#/components/schemas/Ingest"}
    counts = paths["/v1/stop-counts"]["post"]["requestBody"]["content"]["application/json"]["schema"]
    assert counts == {"$ref": "#/components/schemas/StopCounts"}
    schemas = spec["components"]["schemas"]
    assert schemas["StopCounts"]["properties"]["stops"]["items"] == {"$ref": "#/components/schemas/StopCount"}
    for path, model in (("/v1/advice", "Snapshot"), ("/v1/advice/{vehicle_id}", "Advice"), ("/healthz", "Health")):
        ok = paths[path]["get"]["responses"]["200"]["content"]["application/json"]["schema"]
        assert ok == {"$ref": f"#/components/schemas/{model}"}, path

    def refs(node: object) -> set[str]:
        if isinstance(node, dict):
            return {v for k, v in node.items() if k == "$ref"} | {r for v in node.values() for r in refs(v)}
        return {r for v in node for r in refs(v)} if isinstance(node, list) else set()

    assert {r.rsplit("/", 1)[1] for r in refs(spec)} <= set(schemas)  # every reference resolves


def test_without_counts_the_queue_drains_as_a_dwelling_bus_boards(route: Route) -> None:
    service = fresh_service(route)
    r = service.routes[0]
    est, model = r.estimator, r.model
    trip = est.trip_ids[model.timetable.trip_of(0, 0)]
    at = r.scenario.route.stops[2].position_m
    lat, lon = est.shape.point_at(at)

    def report(t_s: int, status: str) -> VehicleReport:
        return VehicleReport("v0", trip, None, EPOCH + t_s, lat, lon, None, 0.0, 3, None, status)

    with TestClient(create_app(service), base_url=BASE) as client:
        client.post("/v1/vehicle-positions", content=encode_feed([report(590, "IN_TRANSIT_TO")], EPOCH + 590),
                    headers=PB)
        client.post("/v1/vehicle-positions", content=encode_feed([report(600, "STOPPED_AT")], EPOCH + 600),
                    headers=PB)
        tr = est.tracks[0]
        assert tr.mode == DWELL and tr.leg % est.n_stops == 2  # dwelling at stop 2
        seen = []
        for t in range(600, 660, 5):
            client.post("/v1/vehicle-positions", content=encode_feed([], EPOCH + t), headers=PB)
            shown = client.get("/v1/advice").json()["routes"][0]["stops"][2]["expected_waiting"]
            undrained = est.queue(2, t, drain=False)
            boarded = math.floor((t - tr.arrival_s) * model.board_rate + 1e-9)
            assert shown == max(0, undrained - min(boarded, model.capacity - tr.onboard)), t
            seen.append((undrained, shown))
    assert seen[0][1] > 0 and seen[-1][1] < seen[-1][0]  # riders waited at the arrival, and the bus took them on
    assert seen[-1][1] == 0


def test_behind_the_service_sheds_work_with_a_counted_reason_instead_of_spiralling(route: Route) -> None:
    clock = {"now": EPOCH + 100.5}
    fresh = [Route.build(route.scenario, route.estimator.shape, "lookahead", 5)]
    service = AdvisoryService(fresh, epoch_s=EPOCH, wall_clock=lambda: clock["now"])
    service.max_refresh_per_tick = 1
    with TestClient(create_app(service, ServeOptions(tick_s=3600.0)), base_url=BASE) as client:
        reports = [_good(service, 100, bus) for bus in range(3)]
        assert client.post("/v1/vehicle-positions", content=encode_feed(reports, EPOCH + 100),
                           headers=PB).json()["accepted"] == 3
        clock["now"] = EPOCH + 103.5
        t_now = service.start_tick(lag_s=0.0)
        assert t_now == 103
        service.tick_route(0, t_now)  # three buses due, one a tick: two shed, the oldest advice first
        assert service.rejected["shed"] == 2 and sum(a["t_s"] == 103 for a in fresh[0].advice.values()) == 1
        clock["now"] = EPOCH + 104.5
        service.start_tick(lag_s=2.0)  # the tick came 2 s late: behind
        service.tick_route(0, 104)
        assert service.rejected["shed"] == 4 and _healthy(client)["behind"] is True
        late = [_good(service, 99 + 2, 0)]  # a report 3.5 s old while behind: folded in, not decided
        got = client.post("/v1/vehicle-positions", content=encode_feed(late, EPOCH + 101), headers=PB).json()
        assert got["accepted"] == 1 and got["rejected"] == {"shed": 1} and got["advice"] == []
        assert fresh[0].estimator.tracks[0].t_s == 101
        fresh_report = [_good(service, 104, 1)]  # a fresh one is still decided
        got = client.post("/v1/vehicle-positions", content=encode_feed(fresh_report, EPOCH + 104), headers=PB).json()
        assert got["accepted"] == 1 and len(got["advice"]) == 1
        assert _counted(client, "shed") == 5.0
        service.start_tick(lag_s=0.0)
        assert _healthy(client)["behind"] is False


def test_a_folder_of_scenarios_is_one_route_each_with_the_shape_beside_it(tmp_path: Path) -> None:
    from safestop.cli.serve import build_routes
    from safestop.model.scenario import Scenario

    base = builtin_scenario("bellaire-4bus").model_dump()
    for name in ("route-b", "route-a"):
        (tmp_path / f"{name}.toml").write_text(Scenario.from_dict({**base, "name": name}).to_toml())
    pts = [(29.70, -95.46), (29.70, -95.45), (29.71, -95.45), (29.71, -95.46)]
    (tmp_path / "route-b.csv").write_text("lat,lon\n" + "".join(f"{a},{b}\n" for a, b in pts))
    (tmp_path / "notes.txt").write_text("not a scenario")
    routes = build_routes([str(tmp_path)], [], "lookahead", 5)
    assert [r.name for r in routes] == ["route-a", "route-b"]
    assert len(routes[1].estimator.shape.lat) == 5 and len(routes[0].estimator.shape.lat) > 100  # csv; circle
    service = AdvisoryService(routes, epoch_s=EPOCH, feed_clock=True)
    trip = routes[1].estimator.trip_ids[0]
    lat, lon = routes[1].estimator.shape.point_at(50.0)
    report = VehicleReport("b-1", trip, None, EPOCH + 10, lat, lon, None, 5.0)
    got = service.ingest(EPOCH + 10, [report], time.perf_counter())
    assert got.accepted == 1 and got.advice[0]["route"] == "route-b"


def test_an_empty_folder_of_scenarios_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from safestop.cli.main import main

    with pytest.raises(SystemExit) as exc:
        main(["serve", "--scenario", str(tmp_path)])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--scenario" in err[0] and "no scenario" in err[0], err


def test_reports_arriving_late_make_no_extra_decisions(route: Route) -> None:
    """Live, the tick refreshes buses gone silent, not buses whose reports come in late: no spiral."""
    clock = {"now": EPOCH + 100.5}
    fresh = [Route.build(route.scenario, route.estimator.shape, "lookahead", 5)]
    service = AdvisoryService(fresh, epoch_s=EPOCH, wall_clock=lambda: clock["now"])

    def decisions() -> float:
        hist = [m for m in service.registry.collect() if m.name == "safestop_decision_seconds"][0]
        return [s.value for s in hist.samples if s.name.endswith("_count")][0]

    service.ingest(EPOCH + 100, [_good(service, 100, 0), _good(service, 100, 1)], 0.0)
    assert decisions() == 2
    for t in range(101, 110):  # bus 0 reports every second, each report 2.5 s late; bus 1 is silent
        clock["now"] = EPOCH + t + 2.5
        service.ingest(EPOCH + t, [_good(service, t, 0)], 0.0)
        t_now = service.start_tick()
        if t_now is not None:
            service.tick_route(0, t_now)
        service.end_tick()
    refreshed_1 = decisions() - 2 - 9  # one decision per report of bus 0; the rest are bus 1's refreshes
    assert refreshed_1 == 5 and fresh[0].advice[1]["t_s"] == 111  # the silent bus: every refresh_s = 2 s
    assert fresh[0].advice[0]["t_s"] == 109  # the late one keeps the advice of its own (late) report
    assert service.rejected["shed"] == 0


def test_a_feed_arriving_behind_its_own_pace_sheds_and_a_steadily_late_one_does_not(route: Route) -> None:
    """Requests queueing up (the pushed feed's lag growing over its least lag of the last minute) is behind."""
    clock = {"now": EPOCH + 100.2}
    fresh = [Route.build(route.scenario, route.estimator.shape, "lookahead", 5)]
    service = AdvisoryService(fresh, epoch_s=EPOCH, wall_clock=lambda: clock["now"])

    def post(t: int, lag: float) -> IngestResult:
        clock["now"] = EPOCH + t + lag
        return service.ingest(EPOCH + t, [_good(service, t, 0)], 0.0)

    steady = [post(t, 30.2) for t in range(100, 110)]  # an AVL feed always 30 s old: its own pace
    assert not service.behind and all(len(r.advice) == 1 for r in steady) and service.backlog_s < 0.01
    assert service.health()["behind_last_s"] is None  # never behind yet
    got = post(110, 35.5)  # 5.3 s more than its pace: requests are queueing
    assert service.behind and service.backlog_s == pytest.approx(5.3)
    assert got.accepted == 1 and got.rejected == {"shed": 1} and got.advice == []
    assert service.health()["behind"] is True
    got = post(111, 30.3)  # caught up
    assert not service.behind and len(got.advice) == 1
    post(112, 36.0)
    assert service.behind
    clock["now"] += 10.0  # nothing pushed since: the backlog is forgotten at the next tick
    service.start_tick()
    assert not service.behind and service.backlog_s == 0.0
    # behind flickers as shedding catches the service up; the health says how long ago it last was
    assert service.health()["behind"] is False and service.health()["behind_last_s"] == pytest.approx(10.0)


def test_the_listening_socket_answers_without_nagles_delay() -> None:
    """A served connection has TCP_NODELAY: asyncio sets it only on sockets whose proto says TCP.

    With the proto left 0, every answer on a kept-alive connection waited for the client's delayed
    ACK (about 40 ms on Linux), a floor under every latency of benchmarks/bench_serve.py.
    """
    import asyncio
    import socket

    from safestop.cli.serve import _bind

    listener = _bind("127.0.0.1", 0)
    assert listener.proto == socket.IPPROTO_TCP

    async def accepted_nodelay() -> int:
        seen: asyncio.Future[int] = asyncio.get_running_loop().create_future()

        class Probe(asyncio.Protocol):
            def connection_made(self, transport: asyncio.BaseTransport) -> None:
                sock = transport.get_extra_info("socket")
                seen.set_result(sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY))

        server = await asyncio.get_running_loop().create_server(Probe, sock=listener)
        _, writer = await asyncio.open_connection(*listener.getsockname()[:2])
        try:
            return await asyncio.wait_for(seen, 5)
        finally:
            writer.close()
            server.close()
            await server.wait_closed()

    assert asyncio.run(accepted_nodelay()) != 0
