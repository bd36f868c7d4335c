"""GTFS import: real feeds (Cairns 112, AtB 600, the Google sample), small hand-made feeds, the CLI.

The checks on the real feeds recompute what they compare against straight from the feed's files
(``zipfile`` and ``csv``, no gtfs-kit and nothing of safestop), so that a mistake in the importer
cannot hide in its own reading of the feed.
"""

from __future__ import annotations

import csv
import datetime as dt
import io
import math
import sys
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safestop.cli.main import main
from safestop.errors import ConfigError, ScenarioError
from safestop.gtfs.geometry import great_circle_m, project_onto_shape, stop_distances
from safestop.gtfs.importer import Assumptions, GtfsError, GtfsImport, import_route, list_routes, load_feed
from safestop.model.builtin import _bellaire, load_scenario
from safestop.model.plant import PlantModel
from safestop.model.scenario import Scenario, TripConfig
from safestop.model.timetable import build_timetable
from safestop.policies import make_policy
from safestop.policies.holding import ForwardHeadwayPolicy, TwoWayPolicy, scenario_for
from safestop.sim.simulator import BuiltinPlant, simulate

FEEDS = Path(__file__).parent / "data" / "gtfs"
CAIRNS = FEEDS / "cairns-translink-2014.zip"
ATB = FEEDS / "atb-region-nord.zip"
GOOGLE = FEEDS / "google-sample-feed-1.zip"


# --- reading the feeds independently ---------------------------------------------------------
def read_table(feed: Path, name: str) -> list[dict[str, str]]:
    """Rows of one file of a feed zip, as dicts of stripped strings."""
    with zipfile.ZipFile(feed) as zf:
        data = zf.read(name)
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = data.decode("cp1252")
    return [{k.strip(): (v or "").strip() for k, v in row.items()} for row in csv.DictReader(io.StringIO(text))]


def clock(text: str) -> int:
    h, m, s = (int(x) for x in text.split(":"))
    return h * 3600 + m * 60 + s


def services_on(feed: Path, day: dt.date) -> set[str]:
    """Service ids running on ``day`` per calendar.txt and calendar_dates.txt."""
    ymd = day.strftime("%Y%m%d")
    weekday = ("monday", "tuesday", "wednesday", "thursday", "friday", "saturday", "sunday")[day.weekday()]
    active: set[str] = set()
    with zipfile.ZipFile(feed) as zf:
        names = set(zf.namelist())
    if "calendar.txt" in names:
        for row in read_table(feed, "calendar.txt"):
            if row["start_date"] <= ymd <= row["end_date"] and row[weekday] == "1":
                active.add(row["service_id"])
    if "calendar_dates.txt" in names:
        for row in read_table(feed, "calendar_dates.txt"):
            if row["date"] == ymd:
                (active.add if row["exception_type"] == "1" else active.discard)(row["service_id"])
    return active


def trip_rows(feed: Path) -> dict[str, list[dict[str, str]]]:
    """stop_times.txt grouped by trip, each sorted by stop_sequence."""
    out: dict[str, list[dict[str, str]]] = {}
    for row in read_table(feed, "stop_times.txt"):
        out.setdefault(row["trip_id"], []).append(row)
    for rows in out.values():
        rows.sort(key=lambda r: int(r["stop_sequence"]))
    return out


def served_rows(rows: list[dict[str, str]]) -> list[dict[str, str]]:
    """The trip's scenario stops: the first, then every stop with service, before the last."""
    keep = [rows[0]]
    for r in rows[1:-1]:
        if not (r.get("pickup_type") == "1" and r.get("drop_off_type") == "1"):
            keep.append(r)
    return keep


def haversine(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    p1, p2 = math.radians(lat1), math.radians(lat2)
    a = math.sin((p2 - p1) / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(math.radians(lon2 - lon1) / 2) ** 2
    return 2 * 6_371_008.8 * math.asin(math.sqrt(a))


def trips_of(imp: GtfsImport) -> list[TripConfig]:
    trips = imp.scenario.timetable.trips
    assert trips is not None
    return trips


# --- fixtures ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def cairns() -> GtfsImport:
    return import_route(CAIRNS, "112", date="2014-05-26")


@pytest.fixture(scope="module")
def atb() -> GtfsImport:
    return import_route(ATB, "600", date="2019-01-07")


@pytest.fixture(scope="module")
def cairns_trips() -> dict[str, list[dict[str, str]]]:
    return trip_rows(CAIRNS)


@pytest.fixture(scope="module")
def atb_trips() -> dict[str, list[dict[str, str]]]:
    return trip_rows(ATB)


def route_trips_on(feed: Path, route_id: str, day: dt.date, rows: Mapping[str, list[dict[str, str]]]) -> list[str]:
    active = services_on(feed, day)
    ids = [t["trip_id"] for t in read_table(feed, "trips.txt")
           if t["route_id"] == route_id and t["service_id"] in active]
    return sorted(ids, key=lambda t: clock(rows[t][0]["departure_time"]))


# --- real feeds: stop order, count, loop length -------------------------------------------------
def test_cairns_112_stop_order_and_count_match_the_feed(cairns: GtfsImport, cairns_trips) -> None:
    trips = route_trips_on(CAIRNS, "112-423", dt.date(2014, 5, 26), cairns_trips)
    assert len(trips) == 15
    rows = cairns_trips[trips[0]]
    assert rows[0]["stop_id"] == rows[-1]["stop_id"]  # a loop
    expected = [r["stop_id"] for r in served_rows(rows)]
    assert list(cairns.stop_ids) == expected
    assert cairns.scenario.n_stops == len(expected) == 19
    assert cairns.skipped_stops == ("Sunbus Depot - Dunne Street (750455)",)
    names = {r["stop_id"]: r["stop_name"] for r in read_table(CAIRNS, "stops.txt")}
    assert [s.name for s in cairns.scenario.route.stops] == [f"{names[s]} ({s})" for s in expected]


def test_cairns_112_loop_length_is_its_shape_and_stops_lie_on_it(cairns: GtfsImport, cairns_trips) -> None:
    trip = next(t for t in read_table(CAIRNS, "trips.txt") if t["trip_id"] == cairns.trip_ids[0])
    pts = sorted((p for p in read_table(CAIRNS, "shapes.txt") if p["shape_id"] == trip["shape_id"]),
                 key=lambda p: int(p["shape_pt_sequence"]))
    lat = [float(p["shape_pt_lat"]) for p in pts]
    lon = [float(p["shape_pt_lon"]) for p in pts]
    cum = np.concatenate(([0.0], np.cumsum([haversine(lat[i], lon[i], lat[i + 1], lon[i + 1])
                                            for i in range(len(pts) - 1)])))
    sc = cairns.scenario
    assert cairns.distances.method == "shape"
    assert sc.route.loop_length_m == pytest.approx(cum[-1], abs=30.0)  # the shape starts and ends at the depot
    assert sc.route.loop_length_m == pytest.approx(21_200, abs=50)
    stops = {s["stop_id"]: (float(s["stop_lat"]), float(s["stop_lon"])) for s in read_table(CAIRNS, "stops.txt")}
    offset = cum[0]
    positions = [s.position_m for s in sc.route.stops]
    assert positions == sorted(positions) and len(set(positions)) == len(positions)
    for stop_id, pos in zip(cairns.stop_ids, positions, strict=True):
        # The point of the shape at the stop's position is next to the stop.
        at = pos + offset
        i = min(int(np.searchsorted(cum, at, side="right")) - 1, len(pts) - 2)
        f = (at - cum[i]) / (cum[i + 1] - cum[i]) if cum[i + 1] > cum[i] else 0.0
        plat, plon = lat[i] + f * (lat[i + 1] - lat[i]), lon[i] + f * (lon[i + 1] - lon[i])
        assert haversine(plat, plon, *stops[stop_id]) < 40.0, stop_id


def test_atb_600_stops_and_great_circle_loop_length(atb: GtfsImport, atb_trips) -> None:
    trips = route_trips_on(ATB, "0600", dt.date(2019, 1, 7), atb_trips)
    patterns = {tuple(r["stop_id"] for r in atb_trips[t]) for t in trips}
    assert len(trips) == 12 and len(patterns) == 2
    rows = atb_trips[atb.trip_ids[0]]
    expected = [r["stop_id"] for r in served_rows(rows)]
    assert list(atb.stop_ids) == expected and atb.scenario.n_stops == 16
    stops = {s["stop_id"]: (float(s["stop_lat"]), float(s["stop_lon"])) for s in read_table(ATB, "stops.txt")}
    seq = [stops[r["stop_id"]] for r in rows]
    hops = [haversine(*seq[i], *seq[i + 1]) for i in range(len(seq) - 1)]
    assert atb.distances.method == "great-circle"
    assert atb.scenario.route.loop_length_m == pytest.approx(sum(hops), abs=0.1)
    assert [s.position_m for s in atb.scenario.route.stops] == pytest.approx(np.cumsum([0.0] + hops[:-1]), abs=0.1)
    assert "Sørlia (17021419)" in [s.name for s in atb.scenario.route.stops]  # read as Windows-1252
    assert any("not UTF-8" in n for n in atb.notes)


# --- real feeds: the timetable ------------------------------------------------------------------
@pytest.mark.parametrize("which", ["cairns", "atb"])
def test_scheduled_times_equal_stop_times(which: str, request) -> None:
    imp: GtfsImport = request.getfixturevalue(which)
    rows_by_trip = request.getfixturevalue(f"{which}_trips")
    feed, route_id, day = (CAIRNS, "112-423", dt.date(2014, 5, 26)) if which == "cairns" else \
        (ATB, "0600", dt.date(2019, 1, 7))
    pattern = tuple(r["stop_id"] for r in rows_by_trip[imp.trip_ids[0]])
    expected_ids = [t for t in route_trips_on(feed, route_id, day, rows_by_trip)
                    if tuple(r["stop_id"] for r in rows_by_trip[t]) == pattern]
    trips = trips_of(imp)
    assert trips is not None
    assert [t.label for t in trips] == list(imp.trip_ids) == expected_ids
    origin = clock(rows_by_trip[expected_ids[0]][0]["arrival_time"])
    assert imp.clock_origin_s == origin
    where = [s.position_m for s in imp.scenario.route.stops] + [imp.scenario.route.loop_length_m]
    spread = 0
    for trip in trips:
        rows = rows_by_trip[trip.label]
        kept = served_rows(rows)
        arr, dep = [clock(r["arrival_time"]) for r in kept], [clock(r["departure_time"]) for r in kept]
        arr.append(clock(rows[-1]["arrival_time"]))
        got_arr, got_dep = [origin + a for a in trip.arrival_s], [origin + d for d in trip.departure_s]
        assert origin + trip.end_s == arr[-1]
        # the feed's times, but where a 0 s run the route's pace cannot cover in a minute was spread
        # ("Times"): a stop sharing the time of the last stop k kept, by distance up to the next one j kept
        same = [got_arr[i] == arr[i] and got_dep[i] == dep[i] for i in range(len(kept))] + [True]
        for i in (i for i in range(len(kept)) if not same[i]):
            k = max(m for m in range(i) if same[m])
            j = min(m for m in range(i + 1, len(same)) if same[m])
            assert arr[i] == dep[k] and dep[i] == dep[k]
            assert got_arr[i] == got_dep[i] == dep[k] + round((arr[j] - dep[k]) * (where[i] - where[k])
                                                              / (where[j] - where[k]))
            spread += 1
    # Cairns 112 gives the 633 m after stop 5 0 s on some trips; AtB 0600 p1 has no such run
    assert (spread > 0) == (which == "cairns") and (spread > 0) == any("spread by distance" in w for w in imp.warnings)
    tt = build_timetable(imp.scenario)
    assert tt.arrival_s.tolist() == [t.arrival_s for t in trips]
    assert tt.departure_s.tolist() == [t.departure_s for t in trips]


def test_buses_headway_and_nominal_speed_from_the_schedule(cairns: GtfsImport, atb: GtfsImport) -> None:
    sc = cairns.scenario
    assert sc.timetable.headway_s == 3600 and sc.round_trip_s == 2160
    assert sc.timetable.buses == math.ceil(sc.round_trip_s / sc.timetable.headway_s) == 1
    assert "no block_id" in cairns.buses_from
    assert sc.timetable.nominal_speed_mps == pytest.approx(sc.route.loop_length_m / 2160, abs=0.01)
    assert sc.traffic.factor_mps == sc.timetable.nominal_speed_mps
    # AtB 600 runs its six trips back to back, 30 min each: one bus.
    assert atb.scenario.timetable.buses == 1 and atb.scenario.timetable.headway_s == 1800
    assert atb.scenario.round_trip_s == 1800


def test_written_file_marks_assumptions_and_reads_back(cairns: GtfsImport, tmp_path: Path, capsys) -> None:
    out = tmp_path / "c112.toml"
    main(["gtfs", "import", str(CAIRNS), "--route", "112", "--date", "2014-05-26", "--out", str(out)])
    console = capsys.readouterr().out
    assert "stop positions from the trip's shape, stops projected onto it" in console
    text = out.read_text(encoding="utf-8")
    assert "# 19 stops, loop 21201 m; stop positions from the trip's shape" in text
    assert load_scenario(str(out)) == cairns.scenario
    assumed = {line.split("=")[0].strip() for line in text.splitlines() if "# assumed" in line}
    assert {"zone_half_width_m", "level_step", "max_level", "factor_mps", "rate_per_h", "capacity",
            "board_rate_pps", "alight_rate_pps", "extra_dwell_s", "values", "cdf"} <= assumed
    assert "loop_length_m" not in assumed and "nominal_speed_mps" not in assumed
    assert str(FEEDS) not in text  # the feed is named, not its location


def test_routes_lists_the_loops(capsys) -> None:
    rows = list_routes(load_feed(CAIRNS))
    assert [(r.route_id, r.pattern, r.stops, r.trips) for r in rows] == [("112-423", 1, 19, 35)]
    assert rows[0].headways == "Mon-Sat 60 min, Sun 120 min"
    assert rows[0].round_trip_s == 2160 and rows[0].method == "shape"
    atb_rows = list_routes(load_feed(ATB), include_all=True)
    loops = {r.route_id for r in atb_rows if r.is_loop}
    assert {"0600", "1010", "1012"} <= loops
    others = [r for r in atb_rows if not r.is_loop]
    assert others and all(r.reason for r in others)
    main(["gtfs", "routes", str(CAIRNS)])
    out = capsys.readouterr().out
    assert "112-423" in out and "Loop routes" in out


# --- simulating the imports -----------------------------------------------------------------------
def _check_run(imp: GtfsImport, policy: str, duration_s: int, **params: object) -> dict:
    result = simulate(make_policy(policy, **params), BuiltinPlant(imp.scenario), seed=3, duration_s=duration_s)
    s = result.summary
    tot = s["totals"]
    assert tot["arrived"] == tot["boarded"] + tot["waiting_at_end"]  # nobody is lost
    for bus in s["buses"]:
        assert bus["departures_before_schedule"] == 0
    traj = result.tables["trajectory"]
    assert traj["position_m"].max() > 0  # the bus left the depot
    return s


@pytest.mark.parametrize("which", ["cairns", "atb"])
def test_baseline_runs_a_whole_trip(which: str, request) -> None:
    imp: GtfsImport = request.getfixturevalue(which)
    trip = trips_of(imp)[0]
    s = _check_run(imp, "baseline", trip.end_s + 120)
    bus = s["buses"][0]
    # The first trip served every stop once and came back to the depot, none of it early.
    assert bus["stop_visits"] >= imp.scenario.n_stops
    assert bus["departure_deviation_s"]["max"] < 120
    assert s["totals"]["boarded"] > 0 and s["totals"]["left_behind"] == 0
    assert 0.0 < bus["moving_share_in_speed_range"] <= 1.0


@pytest.mark.parametrize("which", ["cairns", "atb"])
def test_lookahead_controller_runs_on_the_imports(which: str, request) -> None:
    imp: GtfsImport = request.getfixturevalue(which)
    s = _check_run(imp, "lookahead", 400, horizon_s=5)
    assert s["decisions"]["count"] == 400


# --- feeds without a loop, bad feeds, bad flags ------------------------------------------------
def _fails(argv: Sequence[str], capsys) -> str:
    with pytest.raises(SystemExit) as exc:
        main(list(argv))
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("safestop: ") and "Traceback" not in err, err
    return err


def test_google_sample_has_no_loop(capsys, tmp_path: Path) -> None:
    main(["gtfs", "routes", str(GOOGLE)])
    out = capsys.readouterr().out
    assert "no loop routes among its 5 routes" in out
    # Its out-and-back routes become cycles (issue 22, tests/test_gtfs_out_and_back.py); the one-way shuttle
    # does not, and AB's two trips are on different blocks.
    err = _fails(["gtfs", "import", str(GOOGLE), "--route", "STBA", "--out", str(tmp_path / "x.toml")], capsys)
    assert "is not a loop: its trips have only 2 stops" in err and "(one-way)" in err and "no pattern runs back" in err
    err = _fails(["gtfs", "import", str(GOOGLE), "--route", "AB", "--out", str(tmp_path / "x.toml")], capsys)
    assert "cannot become a cycle that day: no block runs an outbound trip and then an inbound one" in err
    assert not (tmp_path / "x.toml").exists()


def _without(feed: Path, dest: Path, drop: str) -> Path:
    with zipfile.ZipFile(feed) as src, zipfile.ZipFile(dest, "w") as out:
        for name in src.namelist():
            if name != drop:
                out.writestr(name, src.read(name))
    return dest


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--route", "999"], "--route: no route '999'"),
        (["--route", "120N"], "route 120N \"City - Smithfield via Machans Beach and Holloways\" is not a loop"),
        (["--route", "112", "--date", "2015-03-02"], "--date 2015-03-02: the feed has no service that day"),
        (["--route", "112", "--date", "2014-13-01"], "--date must be a date YYYY-MM-DD"),
        (["--route", "112", "--pattern", "7"], "--pattern must be a loop pattern number 1 to 1 or a trip_id"),
        (["--route", "112", "--start", "25:61"], "--start must be a time"),
        (["--route", "112", "--start", "23:00"], "has no trips that day starting between 23:00 and any"),
        (["--route", "112", "--dist-units", "yards"], "--dist-units must be auto or one of"),
    ],
)
def test_bad_requests_on_cairns_are_one_line(args: list[str], message: str, capsys, tmp_path: Path) -> None:
    err = _fails(["gtfs", "import", str(CAIRNS), *args, "--out", str(tmp_path / "x.toml")], capsys)
    assert message in err


def test_bad_feeds_are_one_line(capsys, tmp_path: Path) -> None:
    out = str(tmp_path / "x.toml")
    assert "no such file" in _fails(["gtfs", "routes", str(tmp_path / "nope.zip")], capsys)
    missing = _without(GOOGLE, tmp_path / "missing.zip", "stop_times.txt")
    assert "missing stop_times.txt" in _fails(["gtfs", "import", str(missing), "--route", "AB", "--out", out], capsys)
    corrupt = tmp_path / "corrupt.zip"
    corrupt.write_bytes(CAIRNS.read_bytes()[:50_000])
    assert "not a readable zip archive" in _fails(["gtfs", "routes", str(corrupt)], capsys)
    garbage = tmp_path / "garbage.zip"
    garbage.write_bytes(b"this is not a zip file at all")
    assert "not a readable zip archive" in _fails(["gtfs", "routes", str(garbage)], capsys)
    # A route that runs only on weekdays, asked for a Saturday inside the feed's dates.
    err = _fails(["gtfs", "import", str(ATB), "--route", "600", "--date", "2019-01-12", "--out", out], capsys)
    assert "route 600" in err and "has no trips that day" in err
    err = _fails(["gtfs", "import", str(ATB), "--route", "600", "--zone-half-width", "80", "--out", out], capsys)
    assert "--zone-half-width" in err
    assert not Path(out).exists()


def test_missing_gtfs_kit_is_one_line(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "gtfs_kit", None)
    with pytest.raises(ConfigError, match=r"pip install safestop\[gtfs\]"):
        load_feed(GOOGLE)


# --- hand-made feeds: times past midnight, dwell, units, blocks, frequencies ------------------
LAT0, LON0 = 45.0, 7.0
DLAT = 600.0 / 111_195.08
DLON = DLAT / math.cos(math.radians(LAT0))
CORNERS = [(LAT0, LON0), (LAT0, LON0 + DLON), (LAT0 + DLAT, LON0 + DLON), (LAT0 + DLAT, LON0)]


def write_feed(path: Path, tables: Mapping[str, Sequence[Sequence[object]]]) -> Path:
    """A zipped feed from {file name: [header, *rows]}."""
    with zipfile.ZipFile(path, "w") as zf:
        for name, rows in tables.items():
            buf = io.StringIO()
            csv.writer(buf, lineterminator="\n").writerows(rows)
            zf.writestr(name, buf.getvalue())
    return path


def square_feed(trips: Sequence[tuple[str, str, str]], times: Mapping[str, Sequence[tuple[str, str]]], *,
                sdt_km: bool = False, shape: bool = True, frequencies: Sequence[Sequence[object]] | None = None,
                last_stop: str = "A") -> dict[str, list[list[object]]]:
    """A 2400 m square loop A-B-C-D-A; ``trips`` are (trip_id, block_id, service_id)."""
    stops: list[list[object]] = [["stop_id", "stop_name", "stop_lat", "stop_lon"]]
    stops += [[sid, f"Stop {sid}", lat, lon] for sid, (lat, lon) in zip("ABCD", CORNERS, strict=True)]
    stops.append(["A2", "Stop A across the road", LAT0 + 20 / 111_195.08, LON0])
    seq = ["A", "B", "C", "D", last_stop]
    st: list[list[object]] = [
        ["trip_id", "arrival_time", "departure_time", "stop_id", "stop_sequence", "shape_dist_traveled"]]
    for trip_id, _, _ in trips:
        for k, (arr, dep) in enumerate(times[trip_id]):
            st.append([trip_id, arr, dep, seq[k], k + 1, f"{0.6 * k:.1f}" if sdt_km else ""])
    trips_table: list[list[object]] = [["route_id", "service_id", "trip_id", "block_id", "shape_id"]]
    trips_table += [["SQ", service, trip_id, block, "S1" if shape else ""] for trip_id, block, service in trips]
    feed: dict[str, list[list[object]]] = {
        "agency.txt": [["agency_id", "agency_name", "agency_url", "agency_timezone"],
                       ["T", "Test Transit", "https://example.org", "Europe/Rome"]],
        "routes.txt": [["route_id", "route_short_name", "route_long_name", "route_type"], ["SQ", "9", "Square", 3]],
        "calendar.txt": [["service_id", "monday", "tuesday", "wednesday", "thursday", "friday", "saturday",
                          "sunday", "start_date", "end_date"], ["WK", 1, 1, 1, 1, 1, 0, 0, "20240101", "20241231"]],
        "trips.txt": trips_table,
        "stops.txt": stops,
        "stop_times.txt": st,
    }
    if shape:
        pts = [*CORNERS, CORNERS[0]]
        shapes: list[list[object]] = [["shape_id", "shape_pt_lat", "shape_pt_lon", "shape_pt_sequence"]]
        feed["shapes.txt"] = shapes + [["S1", lat, lon, i + 1] for i, (lat, lon) in enumerate(pts)]
    if frequencies is not None:
        feed["frequencies.txt"] = [["trip_id", "start_time", "end_time", "headway_secs"], *map(list, frequencies)]
    return feed


NIGHT = {
    "late": [("23:50:00", "23:50:00"), ("23:55:00", "23:55:00"), ("24:00:00", "24:01:00"), ("24:06:00", "24:06:00"),
             ("24:11:00", "24:11:00")],
    "later": [("24:50:00", "24:50:00"), ("24:55:00", "24:55:00"), ("25:00:00", "25:01:00"), ("25:06:00", "25:06:00"),
              ("25:11:00", "25:11:00")],
}


def test_times_past_midnight_and_per_stop_dwell(tmp_path: Path) -> None:
    feed = write_feed(tmp_path / "night.zip", square_feed([("late", "", "WK"), ("later", "", "WK")], NIGHT))
    imp = import_route(feed, "9", date="2024-03-04")
    trips = trips_of(imp)
    assert imp.clock_origin_s == 23 * 3600 + 50 * 60
    assert [t.arrival_s for t in trips] == [[0, 300, 600, 960], [3600, 3900, 4200, 4560]]
    assert [t.departure_s for t in trips] == [[0, 300, 660, 960], [3600, 3900, 4260, 4560]]
    assert [t.end_s for t in trips] == [1260, 4860]
    assert [s.dwell_s for s in imp.scenario.route.stops] == [0, 0, 60, 0]
    assert "trips 23:50:00 to 25:11:00" in imp.summary_lines()[2]
    assert imp.distances.method == "shape"
    assert imp.scenario.route.loop_length_m == pytest.approx(2400, abs=3)
    assert [s.position_m for s in imp.scenario.route.stops] == pytest.approx([0, 600, 1200, 1800], abs=2)
    # Nominal speed: 2400 m in 1260 s less the 60 s dwell.
    assert imp.scenario.timetable.nominal_speed_mps == pytest.approx(2400 / 1200, abs=0.01)
    result = simulate(make_policy("baseline"), BuiltinPlant(imp.scenario), seed=0, duration_s=1400)
    assert result.summary["buses"][0]["departures_before_schedule"] == 0


def test_distance_sources_and_units(tmp_path: Path) -> None:
    trips = [("late", "", "WK")]
    km = import_route(write_feed(tmp_path / "km.zip", square_feed(trips, NIGHT, sdt_km=True)), "SQ", date="2024-03-04")
    assert km.distances.method == "shape_dist_traveled" and "unit km, inferred" in km.distances.detail
    assert km.scenario.route.loop_length_m == 2400.0
    forced = import_route(write_feed(tmp_path / "m.zip", square_feed(trips, NIGHT, sdt_km=True, shape=False)), "SQ",
                          date="2024-03-04", dist_units="km")
    assert "unit km, given" in forced.distances.detail and forced.scenario.route.loop_length_m == 2400.0
    bare = import_route(write_feed(tmp_path / "gc.zip", square_feed(trips, NIGHT, shape=False)), "SQ",
                        date="2024-03-04")
    assert bare.distances.method == "great-circle" and "the trip has no shape" in bare.distances.detail
    assert bare.scenario.route.loop_length_m == pytest.approx(2400, abs=3)


def test_unit_given_wrongly_is_caught_by_the_spacing_check(tmp_path: Path) -> None:
    feed = write_feed(tmp_path / "m.zip", square_feed([("late", "", "WK")], NIGHT, sdt_km=True))
    with pytest.raises(GtfsError, match="apart along the loop"):
        import_route(feed, "SQ", date="2024-03-04", dist_units="m")  # 0.6 "m" between stops


def test_blank_times_are_interpolated(tmp_path: Path) -> None:
    times = {"late": [("08:00:00", "08:00:00"), ("", ""), ("08:10:00", "08:10:00"), ("", ""),
                      ("08:20:00", "08:20:00")]}
    imp = import_route(write_feed(tmp_path / "blank.zip", square_feed([("late", "", "WK")], times)), "SQ",
                       date="2024-03-04")
    trip = trips_of(imp)[0]
    assert trip.arrival_s == pytest.approx([0, 300, 600, 900], abs=2) and trip.end_s == 1200
    assert any("2 blank stop times interpolated" in n for n in imp.notes)


def test_buses_from_blocks_and_from_trip_times(tmp_path: Path) -> None:
    def hour(h: int) -> list[tuple[str, str]]:
        return [(f"{h:02d}:{m:02d}:00", f"{h:02d}:{m:02d}:00") for m in (0, 5, 10, 15, 20)]
    times = {"t1": hour(8), "t2": [(f"08:{m:02d}:00",) * 2 for m in (10, 15, 20, 25, 30)], "t3": hour(9)}
    blocks = import_route(write_feed(tmp_path / "b.zip", square_feed(
        [("t1", "b1", "WK"), ("t2", "b2", "WK"), ("t3", "b2", "WK")], times)), "SQ", date="2024-03-04")
    assert blocks.scenario.timetable.buses == 2 and "one per block_id" in blocks.buses_from
    assert [t.bus for t in trips_of(blocks)] == [0, 1, 1]
    greedy = import_route(write_feed(tmp_path / "g.zip", square_feed(
        [("t1", "", "WK"), ("t2", "", "WK"), ("t3", "", "WK")], times)), "SQ", date="2024-03-04")
    # t1 (08:00-08:20) and t2 (08:10-08:30) overlap; t3 at 09:00 reuses the bus free longest, bus 0.
    assert greedy.scenario.timetable.buses == 2 and "fewest buses" in greedy.buses_from
    assert [t.bus for t in trips_of(greedy)] == [0, 1, 0]


def test_frequencies_are_expanded(tmp_path: Path) -> None:
    times = {"f": [("06:00:00", "06:00:00"), ("06:05:00", "06:05:00"), ("06:10:00", "06:10:00"),
                   ("06:15:00", "06:15:00"), ("06:20:00", "06:20:00")]}
    feed = square_feed([("f", "", "WK")], times, frequencies=[["f", "06:00:00", "07:00:00", 600]])
    imp = import_route(write_feed(tmp_path / "freq.zip", feed), "SQ", date="2024-03-04")
    trips = trips_of(imp)
    assert [t.arrival_s[0] for t in trips] == [0, 600, 1200, 1800, 2400, 3000]
    assert imp.scenario.timetable.headway_s == 600
    assert imp.scenario.timetable.buses == math.ceil(1200 / 600)
    assert any("frequencies.txt" in n for n in imp.notes)


def test_near_loop_within_the_loop_distance(tmp_path: Path) -> None:
    feed = write_feed(tmp_path / "near.zip", square_feed([("late", "", "WK")], NIGHT, last_stop="A2", shape=False))
    imp = import_route(feed, "SQ", date="2024-03-04")
    assert imp.distances.closing_m == pytest.approx(20, abs=0.5)
    assert imp.scenario.n_stops == 4
    with pytest.raises(GtfsError, match="is not a loop: its trips run from Stop A to Stop A across the road"):
        import_route(feed, "SQ", date="2024-03-04", loop_distance_m=10)


# --- geometry ------------------------------------------------------------------------------------
def test_projection_follows_a_shape_that_passes_a_stop_twice() -> None:
    # Out along a street and back on the other side: stop 1 and stop 3 are 10 m apart, as are
    # the terminal's two visits. Nearest-point projection would put stop 3 at stop 1's place.
    shape_lat = np.array([0.0, 0.0, 0.0001, 0.0001, 0.0])
    shape_lon = np.array([0.0, 0.02, 0.02, 0.0, 0.0])
    stop_lat = np.array([0.0, 0.0, 0.00005, 0.0001, 0.0])
    stop_lon = np.array([0.0, 0.01, 0.02, 0.01, 0.0])
    along, offset = project_onto_shape(stop_lat, stop_lon, shape_lat, shape_lon)
    side = 0.02 * math.pi / 180 * 6_371_008.8
    assert along == pytest.approx([0, side / 2, side + 5.6, 1.5 * side + 11.1, 2 * side + 22.2], abs=1.0)
    assert offset.max() < 0.5


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(0.02, 0.98), min_size=2, max_size=8, unique=True))
def test_projection_recovers_positions_on_a_ring(fractions: list[float]) -> None:
    angles = np.linspace(0, 2 * math.pi, 73)
    r = 0.005
    shape_lat, shape_lon = LAT0 + r * np.sin(angles), LON0 + r * np.cos(angles) / math.cos(math.radians(LAT0))
    f = np.sort(np.array(fractions))
    stop_lat = np.interp(f * 72, np.arange(73), shape_lat)
    stop_lon = np.interp(f * 72, np.arange(73), shape_lon)
    along, _ = project_onto_shape(stop_lat, stop_lon, shape_lat, shape_lon)
    seg = great_circle_m(shape_lat[:-1], shape_lon[:-1], shape_lat[1:], shape_lon[1:])
    cum = np.concatenate(([0.0], np.cumsum(seg)))
    assert along == pytest.approx(np.interp(f * 72, np.arange(73), cum), abs=2.0)


def test_stop_distances_falls_back_when_the_shape_is_far() -> None:
    lat, lon = np.array([0.0, 0.0, 0.01]), np.array([0.0, 0.01, 0.01])
    far = stop_distances(lat, lon, shape_lat=np.array([1.0, 1.0]), shape_lon=np.array([0.0, 0.01]))
    assert far.method == "great-circle" and "from the trip's shape" in far.detail


# --- the scenario model's explicit trips ----------------------------------------------------------
def bellaire_with(trips: list[dict[str, object]], **timetable: object) -> dict[str, object]:
    data = _bellaire()
    data["timetable"] = {"nominal_speed_mps": 5.0, "buses": 1, **timetable, "trips": trips}
    return data


TRIP_A = {"arrival_s": [0, 150, 300, 450], "departure_s": [30, 170, 330, 475], "end_s": 600, "label": "a"}
TRIP_B = {"arrival_s": [700, 830, 990, 1140], "departure_s": [700, 860, 1000, 1150], "end_s": 1300}


def test_explicit_trips_make_the_timetable() -> None:
    sc = Scenario.from_dict(bellaire_with([TRIP_A, TRIP_B, {**TRIP_B, "arrival_s": [1400, 1500, 1600, 1700],
                                                                      "departure_s": [1400, 1500, 1600, 1700],
                                                                      "end_s": 1800, "bus": 1}], buses=2))
    tt = build_timetable(sc)
    assert tt.arrival_s.tolist()[:2] == [TRIP_A["arrival_s"], TRIP_B["arrival_s"]]
    assert tt.end_s.tolist() == [600, 1300, 1800]
    assert tt.trip_bus.tolist() == [0, 1, 1] and tt.bus_trips == ((0,), (1, 2))
    # pd(t): held at a stop from its arrival to its departure, linear in between.
    assert tt.desired_position(0, 160) == 600.0
    assert tt.desired_position(0, 170 + 65) == pytest.approx(600 + 600 * 65 / 130)
    assert tt.desired_position(1, 1350) == 2400.0  # between its trips, at the depot
    assert Scenario.from_toml(sc.to_toml()) == sc


def test_without_trips_the_timetable_is_unchanged() -> None:
    tt = build_timetable(Scenario.from_dict(_bellaire()))
    assert tt.arrival_s[0].tolist() == [0, 150, 290, 440] and tt.departure_s[0].tolist() == [30, 170, 320, 465]
    assert tt.end_s[0] == 585 and tt.n_trips == 7


@pytest.mark.parametrize(
    ("trips", "extra", "message"),
    [
        ([{**TRIP_A, "departure_s": [30, 170, 290, 475]}], {},
         r"`timetable.trips\[0\].departure_s\[2\]` must not be before `arrival_s\[2\]` \(300 s\), got 290"),
        ([{**TRIP_A, "end_s": 400}], {}, r"`timetable.trips\[0\].end_s` must not be before"),
        ([{**TRIP_A, "arrival_s": [0, 150, 300]}], {}, r"`timetable.trips\[0\].arrival_s` and `.departure_s`"),
        ([{**TRIP_A, "arrival_s": [0, 150, 300], "departure_s": [30, 170, 330]}], {},
         r"`timetable.trips\[0\].arrival_s` must have 4 entries"),
        ([TRIP_B, TRIP_A], {}, r"`timetable.trips` must be sorted by start"),
        ([TRIP_A, {**TRIP_B, "arrival_s": [500, 830, 990, 1140]}], {}, r"before bus 0 ends trip 0 at 600 s"),
        ([{**TRIP_A, "bus": 3}], {}, r"`timetable.trips\[0\].bus` must be below timetable.buses 1"),
        ([TRIP_A], {"trip_starts_s": [0]}, r"must not both be set"),
        ([{**TRIP_A, "arrival_s": [-5, 150, 300, 450]}], {},
         r"`timetable.trips\[0\].arrival_s\[0\]` must be greater than or equal to 0, got -5"),
        ([], {}, r"timetable.trips"),
    ],
)
def test_explicit_trips_are_validated(trips: list[dict[str, object]], extra: dict[str, object], message: str) -> None:
    with pytest.raises(ScenarioError, match=message):
        Scenario.from_dict(bellaire_with(trips, **extra))


def test_assumptions_reach_the_scenario(tmp_path: Path) -> None:
    feed = write_feed(tmp_path / "night.zip", square_feed([("late", "", "WK"), ("later", "", "WK")], NIGHT))
    a = Assumptions(zone_half_width_m=4.0, capacity=60, passengers_per_headway=2.0, extra_dwell_s=15)
    sc = import_route(feed, "SQ", date="2024-03-04", assumptions=a).scenario
    assert sc.route.zone_half_width_m == 4.0 and sc.boarding.capacity == 60
    assert sc.operations.extra_dwell_s == 15
    assert sc.demand.kind == "poisson" and sc.demand.rate_per_h == pytest.approx(2.0 * 3600 / 3600)


def test_default_date_and_pattern_choice(tmp_path: Path) -> None:
    afternoon = import_route(ATB, "600", pattern="06000007")  # a trip_id picks its pattern
    assert afternoon.pattern == 2 and afternoon.trip_ids[0] == "06000007" and afternoon.date == "20190107"
    assert any("first week" in n for n in afternoon.notes)
    # Trips only on a day outside the first week: the whole calendar is searched.
    feed = square_feed([("late", "", "JUNE")], NIGHT)
    feed["calendar_dates.txt"] = [["service_id", "date", "exception_type"], ["JUNE", "20240610", 1]]
    imp = import_route(write_feed(tmp_path / "june.zip", feed), "SQ")
    assert imp.date == "20240610" and any("the day of the feed with most trips" in n for n in imp.notes)


def test_speed_grid_fits_the_fastest_timed_segment(cairns: GtfsImport, atb: GtfsImport) -> None:
    for imp in (cairns, atb):
        sc = imp.scenario
        speeds = sc.route.segment_speeds_mps
        assert speeds is not None
        pos = [s.position_m for s in sc.route.stops] + [sc.route.loop_length_m]
        # the schedule's pace on each well-timed segment, in levels of that segment's speed
        timed = [(b - a) / r / c for a, b, r, c in zip(pos[:-1], pos[1:], sc.run_times, speeds, strict=True)
                 if r >= 120]
        top = sc.speed.max_level
        assert top >= 1.2 * max(timed) or top == 4.0
        assert top == 2.0 or top - sc.speed.level_step < 1.2 * max(timed)
    # AtB 600 times 2166 m in 4 min (9.0 m/s, twice its mean speed); level 1 there is that pace, so
    # the paper's grid (to 2) has room on every segment.
    assert atb.scenario.speed.max_level == 2.0 and cairns.scenario.speed.max_level == 2.0
    # Cairns 112 times three segments in 0 s (same minute at both stops): the import spreads the 633 m
    # after stop 5, which its pace needs more than a minute for ("Times"), and tells the user of the two kept.
    assert any(n.startswith("2 of 19 segments are scheduled faster than the top speed") for n in cairns.notes)


@pytest.mark.parametrize("level_step, max_level, factor_mps", [
    (0.5, 2.0, 5.0), (0.5, 2.5, 4.443), (0.5, 3.0, 9.8), (0.5, 4.0, 3.0), (0.5, 3.5, 12.0),
])
def test_the_imported_speed_weight_makes_the_top_of_ud_the_cruise_level(level_step: float, max_level: float,
                                                                          factor_mps: float) -> None:
    from safestop.gtfs.scenario import cruise_weight_a3

    a3 = cruise_weight_a3(level_step, max_level, factor_mps)
    top = max_level

    def s(u: float) -> float:
        return (u - 1.0) ** 2 + (u - (top - level_step)) ** 2

    reward = 0.1 * level_step * factor_mps * 4  # one level more at the first second of a 5 s horizon
    assert a3 * (s(top - level_step) - s(top - 2 * level_step)) < reward < a3 * (s(top) - s(top - level_step))


def test_the_controller_keeps_the_atb_600_timetable_and_leaves_nobody_behind(atb: GtfsImport) -> None:
    sc = atb.scenario
    assert sc.cost.a3 == pytest.approx(1.777)
    result = simulate(make_policy("lookahead", horizon_s=5), BuiltinPlant(sc),
                      seed=0, duration_s=7200, record_timing=False)
    assert result.summary["totals"]["left_behind"] == 0
    assert result.summary["buses"][0]["departures_before_schedule"] == 0


def test_import_sets_segment_speeds_from_the_scheduled_running_times(cairns: GtfsImport, atb: GtfsImport,
                                                                      tmp_path: Path) -> None:
    from safestop.gtfs.scenario import POOLED_RUN_S

    for imp in (cairns, atb):
        sc = imp.scenario
        speeds = sc.route.segment_speeds_mps
        assert speeds is not None and len(speeds) == sc.n_stops
        pos = [s.position_m for s in sc.route.stops] + [sc.route.loop_length_m]
        gaps = [b - a for a, b in zip(pos[:-1], pos[1:], strict=True)]
        runs = sc.run_times  # the median over trips of each segment's scheduled running time
        for m in range(sc.n_stops):
            alone = runs[m] >= POOLED_RUN_S and (m == 0 or runs[m - 1] >= POOLED_RUN_S)
            if alone:  # a segment timed long enough: its length over its running time
                assert speeds[m] == round(gaps[m] / runs[m], 3)
        # pooled or not, the loop at level 1 takes the timetable's running time
        assert sum(g / c for g, c in zip(gaps, speeds, strict=True)) == pytest.approx(sum(max(r, 0) for r in runs),
                                                                                       rel=1e-3)
        assert any(line.startswith("segment speeds at level 1 (route.segment_speeds_mps)")
                   for line in imp.summary_lines())
    # Uneven pace by hand: 600 m in 1 min on the first two segments, in 3 min on the last two.
    uneven = {"t1": [("08:00:00", "08:00:00"), ("08:01:00", "08:01:00"), ("08:02:00", "08:02:00"),
                     ("08:05:00", "08:05:00"), ("08:08:00", "08:08:00")]}
    feed = write_feed(tmp_path / "uneven.zip", square_feed([("t1", "", "WK")], uneven))
    imp = import_route(feed, "9", date="2024-03-04")
    assert imp.scenario.route.segment_speeds_mps == pytest.approx([10.0, 10.0, 600 / 180, 600 / 180], abs=1e-3)


# --- control points (issue 23) ---------------------------------------------------------------------
def _back_to_back(layover_s: int) -> dict[str, list[tuple[str, str]]]:
    """Two trips of one bus round the square, 21 min each, the second ``layover_s`` after the first ends."""
    def clock(s: int) -> str:
        return f"{s // 3600:02d}:{s % 3600 // 60:02d}:{s % 60:02d}"

    out = {}
    for trip, start in (("a", 8 * 3600), ("b", 8 * 3600 + 1260 + layover_s)):
        offsets = [(0, 0), (300, 300), (600, 660), (960, 960), (1260, 1260)]
        out[trip] = [(clock(start + x), clock(start + y)) for x, y in offsets]
    return out


def _with_timepoints(feed: dict[str, list[list[object]]], marks: Sequence[int]) -> dict[str, list[list[object]]]:
    """The feed's stop_times with a timepoint column: ``marks`` for the stop times of each trip in order."""
    rows = feed["stop_times.txt"]
    feed["stop_times.txt"] = [[*rows[0], "timepoint"]] + [[*r, marks[(i % len(marks))]] for i, r in enumerate(rows[1:])]
    return feed


def test_an_import_holds_at_a_few_stated_stops_with_the_recovery_time_as_slack(tmp_path: Path) -> None:
    """No timepoints in the feed: the holding strategies hold at a few stops spread out, slack from the layover."""
    trips = [("a", "", "WK"), ("b", "", "WK")]
    imp = import_route(write_feed(tmp_path / "sq.zip", square_feed(trips, _back_to_back(90))), "9", date="2024-03-04")
    ops = imp.scenario.operations
    assert [t.bus for t in imp.scenario.timetable.trips or []] == [0, 0]  # one bus runs both trips
    assert ops.control_stops == [1, 2, 3]  # the square has three street stops, fewer than FEW_STOPS
    assert ops.control_slack_s == 30.0  # 90 s of recovery over 3 control points
    note = next(n for n in imp.notes if n.startswith("holding strategies hold at"))
    assert "the feed marks no timepoints" in note and "90 s" in note
    policy = ForwardHeadwayPolicy()
    policy.reset(PlantModel(scenario_for(imp.scenario, policy)))
    assert (policy.control_stops, policy.slack_s) == ((1, 2, 3), 30.0)
    told = ForwardHeadwayPolicy(control_stops="all", slack_s=5)
    told.reset(PlantModel(scenario_for(imp.scenario, told)))
    assert (told.control_stops, told.slack_s) == ((1, 2, 3), 5.0)


def test_an_import_holds_at_the_feeds_timepoints(tmp_path: Path) -> None:
    trips = [("a", "", "WK"), ("b", "", "WK")]
    feed = _with_timepoints(square_feed(trips, _back_to_back(90)), [1, 0, 1, 0, 1])  # A, C exact; B, D not
    imp = import_route(write_feed(tmp_path / "tp.zip", feed), "9", date="2024-03-04")
    assert imp.scenario.operations.control_stops == [2]  # C, the one street timepoint
    assert imp.scenario.operations.control_slack_s == 60.0  # 90 s over one point, capped at a minute
    assert any("the feed's 1 timepoints" in n for n in imp.notes)
    policy = TwoWayPolicy()
    policy.reset(PlantModel(scenario_for(imp.scenario, policy)))
    assert (policy.control_stops, policy.slack_s) == ((2,), 60.0)
    # every stop exact (no 0 anywhere): no timepoints told apart, the few stated stops instead
    all_exact = _with_timepoints(square_feed(trips, _back_to_back(0)), [1, 1, 1, 1, 1])
    imp = import_route(write_feed(tmp_path / "ex.zip", all_exact), "9", date="2024-03-04")
    assert imp.scenario.operations.control_stops == [1, 2, 3] and imp.scenario.operations.control_slack_s == 0.0
