"""A real agency's out-and-back route: its recorded feed played at its own time, and the page on its own shape.

The route is Cairns' 141 "City - Woree via Bayview Heights" from the shipped TransLink feed,
imported with ``safestop gtfs import tests/data/gtfs/cairns-translink-2014.zip --route 141-423
--start 07:00 --end 09:00`` (one cycle a trip: outbound, the 5-minute layover at Anderson Rd C285,
inbound); ``tests/data/serve/cairns-141/`` holds that import and, beside it, the shape its stops were
placed on (the outbound trip's ``shapes.txt`` shape, then the inbound one's). The slow test checks
that both are what the feed gives today. There are no recorded GTFS-realtime files of the agency,
so the recording is made here (``serve_support.record_out_and_back_feed``): a folder of protobuf
``FeedMessage``s, one every 1 to 3 s with their own timestamps (2014-05-26 local time, the
import's service day), the buses of a simulation of the scenario on the shape's lat/lon with 5 m
of GPS noise, each report carrying the static feed's trip_id of the direction the bus runs.
"""

from __future__ import annotations

import datetime as dt
import json
import re
import subprocess
import tempfile
from pathlib import Path

import pytest

from safestop.cli.main import main
from safestop.cli.serve import build_routes
from safestop.model.builtin import load_scenario
from safestop.serve.app import create_app, running_server
from safestop.serve.engine import AdvisoryService
from safestop.serve.geometry import load_shape
from safestop.serve.playback import play
from serve_support import record_out_and_back_feed
from test_report_browser import chromium_or_skip

DATA = Path(__file__).parent / "data"
ROUTE_DIR = DATA / "serve" / "cairns-141"
SCENARIO = ROUTE_DIR / "cairns-translink-2014-141.toml"
SHAPE = ROUTE_DIR / "cairns-translink-2014-141.csv"
CAIRNS = DATA / "gtfs" / "cairns-translink-2014.zip"
EPOCH_ISO = "2014-05-26T07:10:00+10:00"  # the import's scenario time 0: 07:10 in Cairns on its service day
EPOCH = dt.datetime.fromisoformat(EPOCH_ISO).timestamp()
FAR = 21  # Anderson Rd C285 (Coconut Village): the far terminal, a 300 s layover
# bus 0 runs its first cycle's outbound trip into the far terminal (due 2400 s), lays over and leaves
# inbound (due 2700 s) while bus 1 (out at 1800 s) runs outbound: both directions in 12 minutes
WINDOW = (2200, 2920)
ARTIFACTS = Path(__file__).resolve().parent.parent / "test-artifacts"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    sc = load_scenario(str(SCENARIO))
    shape = load_shape(str(SHAPE), sc.route.loop_length_m)
    folder = tmp_path_factory.mktemp("recorded") / "vehicle-positions"
    record_out_and_back_feed(sc, shape, folder, epoch_s=EPOCH, start_s=WINDOW[0], end_s=WINDOW[1], seed=3,
                             route_id="141-423")
    return folder


def _trip_parts() -> list[tuple[str, str]]:
    sc = load_scenario(str(SCENARIO))
    return [tuple(t.label.split("+")) for t in sc.timetable.trips or []]  # type: ignore[misc]


def test_a_recorded_feed_of_an_out_and_back_route_gets_advice_both_ways_and_at_the_layover(
        recorded: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    files = sorted(recorded.iterdir())
    assert 240 <= len(files) <= 720 and all(f.suffix == ".pb" for f in files)
    out = tmp_path / "out"
    main(["serve", "--scenario", str(ROUTE_DIR), "--horizon", "5", "--epoch", EPOCH_ISO,
          "--replay-feed", str(recorded), "--clock", "feed", "--data", str(out)])
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["messages"] == len(files) and summary["messages_refused"] == {}
    # every report placed on its route by the static feed's trip_id of its direction, on the shape
    assert summary["reports_rejected"] == {}, summary
    advice = [json.loads(x) for x in (out / "advice.ndjson").read_text().splitlines()]
    assert summary["advice_given"] == len(advice)
    by_bus: dict[str, list[dict]] = {}
    for a in advice:
        by_bus.setdefault(a["vehicle_id"], []).append(a)
    assert set(by_bus) == {"TL-101", "TL-102"}
    last = int(files[-1].stem.split("-")[1]) - EPOCH
    for vid, given in by_bus.items():
        seconds = [a["t_s"] for a in given]
        assert seconds == sorted(seconds) and set(range(seconds[0], int(last) + 1)) <= set(seconds), vid
        assert all(a["computed_at"] == EPOCH + a["t_s"] for a in given)  # the feed's own time
    (out0, in0), (out1, _) = _trip_parts()[:2]
    sc = load_scenario(str(SCENARIO))
    far_m = sc.route.stops[FAR].position_m
    bus0, bus1 = by_bus["TL-101"], by_bus["TL-102"]
    # bus 0: outbound into the far terminal, the layover there, then inbound
    outbound = [a for a in bus0 if a["trip_id"] == out0]
    inbound = [a for a in bus0 if a["trip_id"] == in0]
    assert outbound and inbound and outbound[-1]["t_s"] < inbound[0]["t_s"]
    assert all(a["state"]["loop_position_m"] < far_m for a in outbound)
    assert all(a["state"]["loop_position_m"] > far_m - 30 for a in inbound)
    layover = [a for a in bus0 if a["state"]["at_stop"] and a["state"]["stop"] == FAR]
    assert layover and layover[-1]["t_s"] - layover[0]["t_s"] >= 200, "held at the far terminal for its layover"
    assert {a["action"] for a in layover} <= {"hold", "release", "stop"} and "hold" in {a["action"] for a in layover}
    assert all(a["next_stop"] == FAR for a in layover)
    left = [a for a in bus0 if a["t_s"] > layover[-1]["t_s"]]
    assert left and left[-1]["next_stop"] > FAR and left[-1]["action"] in ("drive", "stop")
    assert max(a["state"]["loop_position_m"] for a in left) > far_m + 200  # on its way back
    # bus 1 meanwhile outbound on its own trip, the stops before the far terminal
    assert {a["trip_id"] for a in bus1} == {out1}
    assert all(a["next_stop"] <= FAR for a in bus1) and any(a["action"] == "drive" for a in bus1)
    both_ways = {a["t_s"] for a in left} & {a["t_s"] for a in bus1}
    assert len(both_ways) >= 60  # a minute and more with a bus each way


def _played(recorded: Path, tmp_path: Path) -> AdvisoryService:
    """The service on the feed's clock after the recording: what the page would show at its end."""
    routes = build_routes([str(ROUTE_DIR)], [], "lookahead", 5)
    service = AdvisoryService(routes, epoch_s=EPOCH, feed_clock=True)
    play(service, recorded, tmp_path / "advice.ndjson", 1_000_000)
    return service


def _page(service: AdvisoryService, *args: str) -> subprocess.CompletedProcess[str]:
    from test_serve_browser import _run

    browser = chromium_or_skip()
    with running_server(create_app(service)) as url, tempfile.TemporaryDirectory(prefix="chromium-") as profile:
        return _run(browser, Path(profile), "--virtual-time-budget=3000", *args,
                    f"{url}/?route={service.routes[0].name}")


def test_the_dispatcher_page_draws_the_route_on_its_own_shape_with_a_bus_each_way(recorded: Path,
                                                                                   tmp_path: Path) -> None:
    chromium_or_skip()
    service = _played(recorded, tmp_path)
    route = service.routes[0]
    (out0, in0), (out1, _) = _trip_parts()[:2]
    board = {a["vehicle_id"]: a for a in service.all_advice(0)}
    assert board["TL-101"]["trip_id"] == in0 and board["TL-102"]["trip_id"] == out1
    dom = _page(service, "--dump-dom")
    out = dom.stdout
    body = re.search(r"<body([^>]*)>", out)
    assert body, f"no page; chromium said: {dom.stderr[-2000:]}"
    attrs = dict(re.findall(r'data-([a-z-]+)="([^"]*)"', body.group(1)))
    assert attrs["route"] == route.name and int(attrs["updates"]) >= 1, attrs
    # the shape drawn from the feed's lat/lon, every vertex of both directions (out, then back)
    points = re.search(r'<polyline points="([^"]+)" class="shape"', out)
    shape = route.estimator.shape
    assert points and len(points.group(1).split()) == len(shape.lat)
    csv_rows = [r for r in SHAPE.read_text().splitlines() if r and r[0] in "-0123456789"]
    assert len(shape.lat) == len(csv_rows) + 1  # the two shapes' points, closed back to the first
    assert out.count('class="stop"') == len(route.scenario.route.stops)
    for vid in ("TL-101", "TL-102"):
        assert re.search(rf'<circle[^>]*class="bus[^"]*"[^>]*data-vehicle="{vid}"', out), vid
        assert re.search(rf'<tr[^>]*data-vehicle="{vid}">', out), vid
    assert in0 in out and out1 in out  # each bus's trip of its direction, as the feed gave it
    # one bus each way: on the inbound half and on the outbound half of the shape
    far_m = route.scenario.route.stops[FAR].position_m
    where = {vid: board[vid]["state"]["loop_position_m"] for vid in ("TL-101", "TL-102")}
    assert where["TL-101"] > far_m > where["TL-102"], where


@pytest.mark.slow
def test_the_dispatcher_page_screenshot_of_the_agency_route(recorded: Path, tmp_path: Path) -> None:
    """The screenshot in docs/serve.md (kept in test-artifacts, copied to docs/figures by hand)."""
    chromium_or_skip()
    service = _played(recorded, tmp_path)
    ARTIFACTS.mkdir(exist_ok=True)
    shot = ARTIFACTS / "serve-dispatcher-cairns-141.png"
    shot.unlink(missing_ok=True)
    _page(service, f"--screenshot={shot}", "--window-size=1120,1000")
    assert shot.is_file() and shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_the_shipped_route_is_the_import_of_the_agency_feed_and_its_shape(tmp_path: Path) -> None:
    """The shipped scenario is ``gtfs import``'s of the feed today, and its shape the feed's (``--shape FEED.zip``)."""
    fresh = tmp_path / "fresh.toml"
    main(["gtfs", "import", str(CAIRNS), "--route", "141-423", "--start", "07:00", "--end", "09:00",
          "--out", str(fresh)])
    assert load_scenario(str(fresh)).model_dump() == load_scenario(str(SCENARIO)).model_dump()
    sc = load_scenario(str(SCENARIO))
    first = (sc.timetable.trips or [])[0].label
    from_feed = load_shape(str(CAIRNS), sc.route.loop_length_m, first)
    shipped = load_shape(str(SHAPE), sc.route.loop_length_m)
    assert from_feed.lat.tolist() == pytest.approx(shipped.lat.tolist(), abs=1e-6)
    assert from_feed.lon.tolist() == pytest.approx(shipped.lon.tolist(), abs=1e-6)
    # the same shape named by its two shape_ids, outbound then inbound
    ids = re.findall(r"shape (\d+)", SHAPE.read_text().splitlines()[0])
    joined = load_shape(f"{CAIRNS}#{'+'.join(ids)}", sc.route.loop_length_m)
    assert joined.lat.tolist() == from_feed.lat.tolist()


def test_each_direction_trip_id_names_its_cycle_and_a_whole_label_wins() -> None:
    from safestop.serve.estimate import trip_index

    assert trip_index(["out0+in0", "loop1", "in0", "out2+in2"]) == {
        "out0+in0": 0, "out0": 0, "in0": 2, "loop1": 1, "out2+in2": 3, "out2": 3, "in2": 3}


@pytest.mark.parametrize("spec", ["google-sample-feed-1.zip", "google-sample-feed-1.zip#nosuch",
                                  "google-sample-feed-1.zip#nosuch+alsonot", "nosuch.zip#1"])
def test_a_shape_the_feed_does_not_have_is_one_line_naming_shape(spec: str, tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    # bellaire-4bus's trips have no GTFS trip_id to take a shape from, and the feed no such shape
    with pytest.raises(SystemExit) as exc:
        main(["serve", "--scenario", "bellaire-4bus", "--shape", str(DATA / "gtfs" / spec), "--replay-feed",
              str(DATA / "serve" / "bellaire-4bus-noisy.ndjson"), "--data", str(tmp_path / "out")])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--shape" in err[0], err
    assert not (tmp_path / "out").exists()
