"""The live page in headless Chromium: it renders the loop and buses, updates, and shows a stale bus as stale.

The service runs on 127.0.0.1 with the feed's clock; while Chromium loads the page (every other
network request sent to a closed port), a thread posts a new report every 20 ms, so the page's
polls see the time move. The page records, on its body, how often it rendered, the first and last
scenario second it showed and how many buses it drew stale.
"""

from __future__ import annotations

import re
import subprocess
import tempfile
import threading
from pathlib import Path

import httpx

from safestop.model.builtin import builtin_scenario
from safestop.serve.app import create_app, running_server
from safestop.serve.engine import AdvisoryService, Route
from safestop.serve.feed import VehicleReport, encode_feed
from safestop.serve.replay import REPLAY_EPOCH_S
from test_report_browser import chromium_or_skip

ARTIFACTS = Path(__file__).resolve().parent.parent / "test-artifacts"


def _run(browser: str, profile: Path, *args: str) -> subprocess.CompletedProcess[str]:
    """Chromium with every request but those to the service (127.0.0.1) sent to a closed port."""
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             "--proxy-server=http://127.0.0.1:9", "--proxy-bypass-list=127.0.0.1", f"--user-data-dir={profile}"]
    return subprocess.run([browser, *flags, *args], capture_output=True, text=True, timeout=120, check=False)


def test_live_page_renders_updates_and_marks_a_stale_bus() -> None:
    browser = chromium_or_skip()
    route = Route.build(builtin_scenario("bellaire-4bus"), None, "lookahead", 5)
    service = AdvisoryService([route], epoch_s=REPLAY_EPOCH_S, feed_clock=True, stale_s=30.0)
    trip = route.estimator.trip_ids
    tt = route.model.timetable

    def report(vehicle: str, bus: int, t_s: int, loop_m: float) -> VehicleReport:
        lat, lon = route.estimator.shape.point_at(loop_m)
        return VehicleReport(vehicle, trip[tt.trip_of(bus, 0)], None, REPLAY_EPOCH_S + t_s, lat, lon, None, 5.0)

    stop = threading.Event()
    with running_server(create_app(service)) as url, httpx.Client(base_url=url, timeout=5) as client:
        first = [report("live-bus", 0, 200, 300.0), report("silent-bus", 1, 160, 100.0)]
        assert client.post("/v1/vehicle-positions", content=encode_feed(first, REPLAY_EPOCH_S + 200)).json()[
            "accepted"] == 2

        def keep_reporting() -> None:
            t = 200
            while not stop.wait(0.02) and t < 400:
                t += 1
                client.post("/v1/vehicle-positions", content=encode_feed(
                    [report("live-bus", 0, t, 300.0 + 5.0 * (t - 200))], REPLAY_EPOCH_S + t))

        feeder = threading.Thread(target=keep_reporting, daemon=True)
        feeder.start()
        try:
            with tempfile.TemporaryDirectory(prefix="chromium-profile-") as profile:
                dom = _run(browser, Path(profile), "--virtual-time-budget=4000", "--dump-dom",
                           f"{url}/?interval_ms=200")
            ARTIFACTS.mkdir(exist_ok=True)
            shot = ARTIFACTS / "serve-live-page.png"
            shot.unlink(missing_ok=True)
            with tempfile.TemporaryDirectory(prefix="chromium-profile-") as profile:
                _run(browser, Path(profile), f"--screenshot={shot}", "--window-size=1100,700",
                     "--virtual-time-budget=2000", f"{url}/")
        finally:
            stop.set()
            feeder.join(timeout=5)
    body = re.search(r"<body([^>]*)>", dom.stdout)
    assert body, f"no page; chromium said: {dom.stderr[-2000:]}"
    attrs = dict(re.findall(r'data-([a-z-]+)="([^"]*)"', body.group(1)))
    assert int(attrs["updates"]) >= 2, attrs
    assert int(attrs["last-t"]) > int(attrs["first-t"]) >= 200, attrs  # the page followed the feed
    assert attrs["stale"] == "1", attrs
    assert re.search(r'<circle[^>]*class="bus stale"[^>]*data-vehicle="silent-bus"', dom.stdout)
    assert re.search(r'<circle[^>]*class="bus[^"]*"[^>]*data-vehicle="live-bus"', dom.stdout)
    assert not re.search(r'class="bus stale"[^>]*data-vehicle="live-bus"', dom.stdout)
    assert re.search(r'<tr class="stale" data-vehicle="silent-bus">', dom.stdout)
    assert dom.stdout.count('class="stop"') == 4  # the loop's four stops
    assert shot.is_file() and shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


MARKUP = "<img src=x onerror=\"document.body.dataset.ran='img'\">"
SCRIPTED_TRIP = "<script>document.body.dataset.ran='script'</script>"


def test_markup_in_a_vehicle_id_is_shown_as_text_and_nothing_runs() -> None:
    browser = chromium_or_skip()
    route = Route.build(builtin_scenario("bellaire-4bus"), None, "lookahead", 5)
    service = AdvisoryService([route], epoch_s=REPLAY_EPOCH_S, feed_clock=True)
    trip = route.estimator.trip_ids[route.model.timetable.trip_of(0, 0)]
    lat, lon = route.estimator.shape.point_at(300.0)
    reports = [VehicleReport(MARKUP, trip, None, REPLAY_EPOCH_S + 200, lat, lon, None, 5.0),
               VehicleReport("stranger" + MARKUP, SCRIPTED_TRIP, None, REPLAY_EPOCH_S + 200, lat, lon, None, 5.0)]
    with running_server(create_app(service)) as url, httpx.Client(base_url=url, timeout=5) as client:
        got = client.post("/v1/vehicle-positions", content=encode_feed(reports, REPLAY_EPOCH_S + 200)).json()
        assert got["accepted"] == 1 and got["rejected"] == {"unknown_trip": 1}
        with tempfile.TemporaryDirectory(prefix="chromium-profile-") as profile:
            dom = _run(browser, Path(profile), "--virtual-time-budget=3000", "--dump-dom", f"{url}/")
    assert re.search(r'<body[^>]*data-updates="[1-9]', dom.stdout), dom.stderr[-2000:]  # the page rendered
    assert "data-ran" not in dom.stdout  # neither the image's handler nor the script ran
    assert "<img" not in dom.stdout and "<script>document" not in dom.stdout  # no element was made of them
    assert "&lt;img src=x onerror=" in dom.stdout  # the id is shown, as text, in the table
    assert "&lt;script&gt;document.body.dataset.ran" in dom.stdout  # and the unknown trip's id too


def test_docs_renders_the_openapi_description_and_lists_the_operations() -> None:
    browser = chromium_or_skip()
    route = Route.build(builtin_scenario("bellaire-4bus"), None, "lookahead", 5)
    service = AdvisoryService([route], epoch_s=REPLAY_EPOCH_S, feed_clock=True)
    with running_server(create_app(service)) as url:
        with tempfile.TemporaryDirectory(prefix="chromium-profile-") as profile:
            dom = _run(browser, Path(profile), "--virtual-time-budget=8000", "--dump-dom", f"{url}/docs")
    assert "Unable to render this definition" not in dom.stdout
    listed = re.findall(r'class="opblock-summary-method">(\w+)</span>.*?data-path="([^"]+)"', dom.stdout)
    assert {("POST", "/v1/vehicle-positions"), ("POST", "/v1/stop-counts"), ("GET", "/v1/advice"),
            ("GET", "/v1/advice/{vehicle_id}"), ("GET", "/v1/advice/stream"), ("GET", "/healthz"),
            ("GET", "/metrics")} <= set(listed), (listed, dom.stderr[-2000:])


def test_dispatcher_page_shows_the_shape_headways_bunching_and_the_last_hour() -> None:
    """Two routes; the page opened on the second: its shape, its buses' headways, the bunched pair, the diagram.

    Half an hour of reports (every 10 s, on the feed's clock) on route-b, bus 1 running 40 m behind
    bus 0; the page's screenshot is kept in test-artifacts (and copied to docs/figures by hand).
    """
    from test_serve_board import _route, report

    browser = chromium_or_skip()
    a, b = _route("route-a"), _route("route-b")
    service = AdvisoryService([a, b], epoch_s=REPLAY_EPOCH_S, feed_clock=True)
    tt = b.model.timetable
    for t in range(1200, 3000, 10):
        pos = {h: tt.desired_position(h, t) for h in range(4)}
        pos[1] = pos[0] - 40.0
        service.ingest(REPLAY_EPOCH_S + t, [report(b, h, t, p) for h, p in pos.items()], 0.0)
    lat, lon = a.estimator.shape.point_at(50.0)
    marked = VehicleReport(MARKUP, a.estimator.trip_ids[0], None, REPLAY_EPOCH_S + 2990, lat, lon, None, 5.0)
    service.ingest(REPLAY_EPOCH_S + 2990, [marked], 0.0)
    ARTIFACTS.mkdir(exist_ok=True)
    shot = ARTIFACTS / "serve-dispatcher.png"
    shot.unlink(missing_ok=True)
    with running_server(create_app(service)) as url:
        with tempfile.TemporaryDirectory(prefix="chromium-profile-") as profile:
            dom = _run(browser, Path(profile), "--virtual-time-budget=3000", "--dump-dom", f"{url}/?route=route-b")
        with tempfile.TemporaryDirectory(prefix="chromium-profile-") as profile:
            _run(browser, Path(profile), f"--screenshot={shot}", "--window-size=1120,1000",
                 "--virtual-time-budget=3000", f"{url}/?route=route-b")
    out = dom.stdout
    body = re.search(r"<body([^>]*)>", out)
    assert body, f"no page; chromium said: {dom.stderr[-2000:]}"
    attrs = dict(re.findall(r'data-([a-z-]+)="([^"]*)"', body.group(1)))
    assert attrs["route"] == "route-b" and attrs["routes"] == "2" and int(attrs["updates"]) >= 1, attrs
    assert attrs["bunched"] == "2", attrs  # buses 0 and 1
    assert re.findall(r'<option value="(route-[ab])"', out) == ["route-a", "route-b"]
    # the shape drawn from its lat/lon: one point a vertex of the (thinned) shape
    points = re.search(r'<polyline points="([^"]+)" class="shape"', out)
    assert points and len(points.group(1).split()) == len(b.estimator.shape.lat)
    assert out.count('class="stop"') == 4
    for h in range(4):
        assert re.search(rf'<circle[^>]*class="bus[^"]*"[^>]*data-vehicle="route-b-v{h}"', out)
    assert len(re.findall(r'<circle[^>]*class="bus[^"]*bunched"', out)) == 2
    assert re.search(r'<tr class="bunched" data-vehicle="route-b-v1">', out)
    assert not re.search(r'<tr class="bunched" data-vehicle="route-b-v3">', out)
    assert "route-a-" not in out and "&lt;img" not in out  # only the chosen route's buses
    # the time-space diagram: a line per bus and pass of the loop over the last half hour
    lines = re.findall(r'<polyline points="[^"]+" class="trail" data-vehicle="(route-b-v\d)"', out)
    assert set(lines) == {f"route-b-v{h}" for h in range(4)} and len(lines) >= 4 * 2
    assert "under 50% of it" in out
    assert shot.is_file() and shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
