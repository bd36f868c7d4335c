"""Out-and-back routes as one cycle (issue 22): the cycle, the layover, blocks, short turns, interlining.

The synthetic route runs east along a 2400 m street from Home to Far and back: outbound Home, A,
Mid, Far; inbound Far, Mid (the same stop_id, served in both directions), B (across the street
from A), Home. The model's loop is Home, A, Mid, Far, Mid, B (4800 m), Far a stop whose
scheduled dwell is the layover and where every rider alights.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

from oracle import assert_equals_oracle, walk_states
from safestop.cli.main import main
from safestop.errors import FieldError
from safestop.gtfs.feed import GtfsError
from safestop.gtfs.importer import import_route, list_pairs, load_feed, route_kinds
from safestop.model.plant import DWELL, MOVE, PlantModel, initial_state
from safestop.model.randomness import ExogenousProcess
from safestop.model.scenario import Scenario
from safestop.policies import make_policy
from safestop.sim.simulator import BuiltinPlant, simulate
from test_gtfs import write_feed

DATE = "2024-03-04"
LAT0, LON0 = 45.0, 7.0
M_PER_DEG_LAT = 111_195.08
DLON_M = 1.0 / (M_PER_DEG_LAT * math.cos(math.radians(LAT0)))
# (stop_id, metres east, metres north): B is across the street from A
STOPS = [("H", 0, 0), ("A", 800, 0), ("M", 1600, 0), ("F", 2400, 0), ("B", 800, 12), ("X1", 2400, 900)]
OUT_STOPS = ["H", "A", "M", "F"]
IN_STOPS = ["F", "M", "B", "H"]


def clock(s: int) -> str:
    return f"{s // 3600:02d}:{s % 3600 // 60:02d}:{s % 60:02d}"


def out_back_feed(*, blocks: bool, cycles: int = 3, headway_s: int = 1800, layover_s: int = 540,
                  short_turn: bool = False, interline: bool = False, directions: bool = True,
                  frequencies: bool = False) -> dict[str, list[list[object]]]:
    """The out-and-back feed: ``cycles`` outbound trips from 08:00 every ``headway_s``, each with its return.

    Runs are 120 s a segment, every stop one time (zero dwell), the layover at Far ``layover_s``.
    ``short_turn`` adds a trip Home-A-Mid (no return); ``interline`` puts a trip of route X
    (Far to X1) in block b0 between the first outbound trip and its return. With ``frequencies``
    the trips are the templates out0 and in0 and a frequencies.txt row each (``cycles`` trips
    every ``headway_s``), without blocks.
    """
    stops: list[list[object]] = [["stop_id", "stop_name", "stop_lat", "stop_lon"]]
    stops += [[sid, f"Stop {sid}", LAT0 + north / M_PER_DEG_LAT, LON0 + east * DLON_M] for sid, east, north in STOPS]
    trips: list[list[object]] = [["route_id", "service_id", "trip_id", "block_id", "direction_id"]]
    st: list[list[object]] = [["trip_id", "arrival_time", "departure_time", "stop_id", "stop_sequence"]]

    def add(route: str, trip_id: str, block: str, direction: int, seq: Sequence[str], start: int) -> None:
        trips.append([route, "WK", trip_id, block if blocks else "", direction if directions else ""])
        for k, sid in enumerate(seq):
            st.append([trip_id, clock(start + 120 * k), clock(start + 120 * k), sid, k + 1])

    round_s = 2 * 360 + layover_s
    n_buses = -(-round_s // headway_s)
    for c in range(1 if frequencies else cycles):
        start = 8 * 3600 + c * headway_s
        block = f"b{c % n_buses}"
        add("R", f"out{c}", block, 0, OUT_STOPS, start)
        add("R", f"in{c}", block, 1, IN_STOPS, start + 360 + layover_s)
    if short_turn:
        add("R", "short0", "b9", 0, ["H", "A", "M"], 8 * 3600 + 600)
    if interline:
        add("X", "xtrip", "b0", 0, ["F", "X1"], 8 * 3600 + 360 + 60)
    feed = {
        "agency.txt": [["agency_id", "agency_name", "agency_url", "agency_timezone"],
                       ["T", "Test Transit", "https://example.org", "Europe/Rome"]],
        "routes.txt": [["route_id", "route_short_name", "route_long_name", "route_type"],
                       ["R", "5", "Home - Far", 3], ["X", "7", "Far - X1", 3]],
        "calendar.txt": [["service_id", "monday", "tuesday", "wednesday", "thursday", "friday", "saturday",
                          "sunday", "start_date", "end_date"], ["WK", 1, 1, 1, 1, 1, 0, 0, "20240101", "20241231"]],
        "trips.txt": trips,
        "stops.txt": stops,
        "stop_times.txt": st,
    }
    if frequencies:
        first = 8 * 3600
        feed["frequencies.txt"] = [["trip_id", "start_time", "end_time", "headway_secs"],
                                   ["out0", clock(first), clock(first + cycles * headway_s), headway_s],
                                   ["in0", clock(first + 360 + layover_s),
                                    clock(first + 360 + layover_s + cycles * headway_s), headway_s]]
    return feed


def _import(tmp_path: Path, name: str = "ob", **kw: object):
    return import_route(write_feed(tmp_path / f"{name}.zip", out_back_feed(**kw)), "R", date=DATE)  # type: ignore[arg-type]


@pytest.mark.parametrize("blocks", [True, False])
def test_the_cycle_is_outbound_layover_inbound(tmp_path: Path, blocks: bool) -> None:
    imp = _import(tmp_path, blocks=blocks)
    sc = imp.scenario
    assert imp.kind == "out-and-back"
    # A stop served in both directions (Mid) is two stops of the loop, one per direction.
    assert imp.stop_ids == ("H", "A", "M", "F", "M", "B")
    assert [s.position_m for s in sc.route.stops] == pytest.approx([0, 800, 1600, 2400, 3200, 4000], abs=2)
    assert sc.route.loop_length_m == pytest.approx(4800, abs=2)
    assert sc.alighting.terminal_stops == [3]
    trips = sc.timetable.trips or []
    assert [t.label for t in trips] == ["out0+in0", "out1+in1", "out2+in2"]
    # The far terminal's scheduled dwell is the layover: arrival with the outbound trip, departure with the inbound.
    assert trips[0].arrival_s == [0, 120, 240, 360, 1020, 1140]
    assert trips[0].departure_s == [0, 120, 240, 900, 1020, 1140]
    assert trips[0].end_s == 1260 and trips[1].arrival_s[0] == 1800
    assert sc.route.stops[3].dwell_s == 540
    # The far terminal's layover is not a zero dwell at a street stop; the others are.
    assert any("every scheduled dwell" in w for w in imp.warnings)
    assert sc.timetable.buses == 1
    how = "consecutive trips of each block_id" if blocks else "the first inbound trip leaving the far terminal"
    assert any(how in n for n in imp.notes), imp.notes
    assert "out and back, pattern pair 1 of 1" in imp.summary_lines()[0]
    assert Scenario.from_toml(imp.to_toml()) == sc


@pytest.mark.parametrize("policy", ["baseline", "lookahead"])
def test_no_bus_leaves_a_terminal_before_its_timetable(tmp_path: Path, policy: str) -> None:
    imp = _import(tmp_path, blocks=True, headway_s=900, cycles=4)
    sc = imp.scenario
    assert sc.timetable.buses == 2
    result = simulate(make_policy(policy), BuiltinPlant(sc), seed=1)
    for bus in result.summary["buses"]:
        assert bus["departures_before_schedule"] == 0
    deps = result.tables["departures"]
    trips = sc.timetable.trips or []
    for stop in (0, 3):
        at = deps[(deps["stop"] == stop) & deps["departure_s"].notna()]
        assert len(at) >= len(trips)
        for row in at.itertuples():
            assert int(row.departure_s) >= trips[int(row.trip)].departure_s[stop], (stop, row)
            assert int(row.scheduled_departure_s) == trips[int(row.trip)].departure_s[stop]
    far = deps[deps["stop"] == 3]
    assert (far["scheduled_departure_s"] - far["scheduled_arrival_s"] == 540).all()
    # Every rider on board alighted at the far terminal: none rides on past it.
    pax = result.tables["passengers"]
    rode_past = pax[(pax["stop"] < 3) & (pax["alight_stop"] > 3)]
    assert len(pax) and rode_past.empty
    assert (pax["alight_stop"] == 3).sum() > 0


def test_short_turns_and_unpaired_trips_are_reported(tmp_path: Path) -> None:
    imp = _import(tmp_path, blocks=False, short_turn=True)
    assert [t.label for t in imp.scenario.timetable.trips or []] == ["out0+in0", "out1+in1", "out2+in2"]
    assert any("1 trip(s) of the route's other stop patterns left out (e.g. short0" in n for n in imp.notes), imp.notes
    fd = load_feed(write_feed(tmp_path / "st.zip", out_back_feed(blocks=False, short_turn=True)))
    kinds = {k.route_id: k for k in route_kinds(fd)}
    assert kinds["R"].kind == "out-and-back"
    assert kinds["X"].kind == "irregular" and "no trips" in kinds["X"].reason  # X runs only with interline=True
    assert kinds["R"].patterns_text() == "dir 0: 4 stops 3 trips, 3 stops 1 trips; dir 1: 4 stops 3 trips"
    (pair,) = list_pairs(fd)
    assert (pair.route_id, pair.pair, pair.outbound, pair.inbound, pair.stops) == ("R", 1, (4, 3), (4, 3), 6)
    assert pair.length_m == pytest.approx(4800, abs=3) and pair.running_s == 720


def test_an_interlined_block_spends_its_other_route_as_layover(tmp_path: Path) -> None:
    imp = _import(tmp_path, blocks=True, interline=True)
    trips = imp.scenario.timetable.trips or []
    assert trips[0].label == "out0+in0" and trips[0].departure_s[3] == 900
    assert any("interlined" in n and "route(s) X" in n and "xtrip" in n for n in imp.notes), imp.notes
    kinds = {k.route_id: k for k in route_kinds(load_feed(tmp_path / "ob.zip"))}
    assert kinds["X"].kind == "one-way" and "no pattern runs back" in kinds["X"].reason


def test_a_one_way_route_is_refused_in_one_line(tmp_path: Path, capsys) -> None:
    feed = out_back_feed(blocks=False)
    feed["trips.txt"] = [r for r in feed["trips.txt"] if not str(r[2]).startswith("in")]
    feed["stop_times.txt"] = [r for r in feed["stop_times.txt"] if not str(r[0]).startswith("in")]
    path = write_feed(tmp_path / "oneway.zip", feed)
    with pytest.raises(GtfsError, match="is not a loop: .*one-way"):
        import_route(path, "R", date=DATE)
    with pytest.raises(SystemExit) as exc:
        main(["gtfs", "import", str(path), "--route", "R", "--out", str(tmp_path / "x.toml")])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "one-way" in err and "Traceback" not in err
    assert not (tmp_path / "x.toml").exists()


def test_a_bad_pattern_names_the_field_not_a_flag(tmp_path: Path, capsys) -> None:
    path = write_feed(tmp_path / "ob.zip", out_back_feed(blocks=True))
    with pytest.raises(FieldError) as info:
        import_route(path, "R", date=DATE, pattern="9")
    assert info.value.field == "pattern" and "--" not in info.value.reason
    assert import_route(path, "R", date=DATE, pattern="in1").pattern == 1
    with pytest.raises(SystemExit):
        main(["gtfs", "import", str(path), "--route", "R", "--pattern", "9", "--out", str(tmp_path / "x.toml")])
    assert "--pattern must be an out-and-back pattern pair number 1 to 1" in capsys.readouterr().err


def test_the_oracle_agrees_with_the_dp_at_a_far_terminal_layover(tmp_path: Path) -> None:
    """States driving to, dwelling at and leaving the far terminal (every rider alights there, a 540 s layover).

    The import with small distributions (so the oracle stays tractable) and a small capacity.
    """
    data = _import(tmp_path, blocks=True, cycles=1).scenario.model_dump()
    data["demand"] = {"period_s": 7, "values": [0, 2], "cdf": [0.6, 1.0]}
    data["alighting"] = {"values": [1, 2], "cdf": [0.5, 1.0], "terminal_stops": [3]}
    data["boarding"]["capacity"] = 6
    model = PlantModel(Scenario.from_dict(data))
    rng = np.random.default_rng(22)
    at_far = []
    for _ in range(3):
        exo = ExogenousProcess(model.scenario, int(rng.integers(0, 10**6)))
        states = walk_states(model, initial_state(model, exo), exo, rng, 1000, keep=1.0)
        at_far += [s for s in states if s.buses[0].stop == 3 and (s.buses[0].mode == DWELL or s.t_s % 13 == 0)]
    dwelling = [s for s in at_far if s.buses[0].mode == DWELL]
    # everyone on board is to alight at the far terminal
    assert dwelling and any(s.buses[0].to_alight == s.buses[0].onboard > 0 for s in dwelling)
    picks = dwelling[:: max(1, len(dwelling) // 12)] + [s for s in at_far if s.buses[0].mode == MOVE][:8]
    # the last seconds of the layover and the departure second
    picks += [s for s in dwelling if 890 <= s.t_s <= 902]
    for state in picks:
        assert_equals_oracle(model, state, 4)


def test_a_whole_network_is_imported_and_compared(tmp_path: Path, capsys) -> None:
    feed = write_feed(tmp_path / "net.zip", out_back_feed(blocks=True, interline=True))
    net = tmp_path / "net"
    main(["gtfs", "import", str(feed), "--all", "--out", str(net)])
    out = capsys.readouterr().out
    assert "1 of 2 routes imported" in out and "out-and-back" in out and "one-way" in out
    assert sorted(p.name for p in net.iterdir() if not p.name.startswith(".")) == ["R.toml", "routes.csv"]
    import pandas as pd

    routes = pd.read_csv(net / "routes.csv", dtype=str, keep_default_na=False)
    assert list(routes["route_id"]) == ["R", "X"]
    r, x = routes.iloc[0], routes.iloc[1]
    assert (r["kind"], r["file"], r["stops"], r["buses"], r["loop_length_m"]) == ("out-and-back", "R.toml", "6", "1",
                                                                                  "4800")
    assert x["kind"] == "one-way" and "no pattern runs back" in x["left_out"] and not x["file"]
    assert Scenario.from_toml((net / "R.toml").read_text()).alighting.terminal_stops == [3]
    # the same folder again: refused without --overwrite, nothing changed
    with pytest.raises(SystemExit):
        main(["gtfs", "import", str(feed), "--all", "--out", str(net)])
    capsys.readouterr()
    cmp = tmp_path / "cmp"
    main(["compare", "--scenario", str(net), "--policies", "baseline,lookahead", "--runs", "2", "--duration", "1400",
          "--workers", "1", "--out", str(cmp)])
    out = capsys.readouterr().out
    assert "every route added up" in out
    totals = pd.read_csv(cmp / "totals.csv")
    assert set(totals["policy"]) == {"baseline", "lookahead"}
    per_route = pd.read_csv(cmp / "routes.csv")
    assert set(per_route["route"]) == {"R"}
    assert (cmp / "R" / "compare.json").exists()
    base = totals[(totals["policy"] == "baseline") & (totals["metric"] == "passenger_seconds")].iloc[0]
    route = per_route[(per_route["policy"] == "baseline") & (per_route["metric"] == "passenger_seconds")].iloc[0]
    assert base["mean"] == pytest.approx(route["mean"])  # one route: the total is the route


def test_a_sweep_runs_on_every_route_of_a_network_and_adds_them_up(tmp_path: Path, capsys) -> None:
    import shutil

    import pandas as pd

    from test_gtfs_real_routes import ring_feed

    net = tmp_path / "net"
    main(["gtfs", "import", str(write_feed(tmp_path / "net.zip", out_back_feed(blocks=True))), "--all", "--out",
          str(net)])
    ring = tmp_path / "ring.toml"
    main(["gtfs", "import", str(write_feed(tmp_path / "ring.zip", ring_feed(trips=4))), "--route", "R", "--date", DATE,
          "--out", str(ring)])
    shutil.copy(ring, net / "ring.toml")
    sweep = tmp_path / "net-sweep.toml"
    sweep.write_text('name = "net"\nscenario = "net"\nduration_s = 900\nrecord_timing = false\n'
                     'policies = ["baseline", "no-control"]\nseeds = [0, 1]\n\n[[grid]]\n"demand.scale" = [0.5, 1.0]\n')
    capsys.readouterr()
    out = tmp_path / "out"
    main(["sweep", "run", str(sweep), "--out", str(out), "--scheduler", "synchronous"])
    text = capsys.readouterr().out
    assert "every route added up" in text
    assert sorted(p.name for p in out.iterdir() if not p.name.startswith(".")) == [
        "R", "network.json", "ring", "routes.csv", "totals.csv"]
    per_route = pd.read_csv(out / "routes.csv")
    totals = pd.read_csv(out / "totals.csv")
    assert set(per_route["route"]) == {"R", "ring"} and (per_route["runs"] == 2).all()
    assert len(totals) == 2 * 2 * 2 and (totals["seeds"] == 2).all()  # policies x points x measures
    for _, row in totals.iterrows():
        parts = per_route[(per_route["policy"] == row["policy"]) & (per_route["demand.scale"] == row["demand.scale"])
                          & (per_route["metric"] == row["metric"])]
        assert len(parts) == 2 and row["mean"] == pytest.approx(parts["mean"].sum())  # every seed on both routes
    # each route's store is a sweep store: it resumes (nothing to run again) and reports
    main(["sweep", "run", str(sweep), "--out", str(out), "--scheduler", "synchronous"])
    assert "8 runs, 8 already done; 0 to run" in " ".join(capsys.readouterr().err.split())
    main(["sweep", "report", str(out)])
    assert (out / "R" / "report" / "report.md").exists() and (out / "ring" / "report" / "report.md").exists()
    # the network's folder is not a route's store: a route's store is refused as the network's --out
    with pytest.raises(SystemExit) as exc:
        main(["sweep", "run", str(sweep), "--out", str(out / "R"), "--scheduler", "synchronous"])
    assert exc.value.code == 2 and "Traceback" not in capsys.readouterr().err


def test_frequencies_pair_into_cycles_by_the_timetable(tmp_path: Path) -> None:
    imp = _import(tmp_path, "freq", blocks=False, frequencies=True, headway_s=900, cycles=4)
    trips = imp.scenario.timetable.trips or []
    assert imp.kind == "out-and-back" and len(trips) == 4
    assert all("out0-freq" in t.label and "in0-freq" in t.label for t in trips)
    assert [t.arrival_s[0] for t in trips] == [0, 900, 1800, 2700]
    assert all(t.departure_s[3] - t.arrival_s[3] == 540 for t in trips)  # the layover at the far terminal
    assert imp.scenario.timetable.buses == 2
    assert any("the first inbound trip leaving the far terminal" in n for n in imp.notes), imp.notes


def test_pattern_picks_the_other_pair_a_short_turn_with_its_return(tmp_path: Path) -> None:
    feed = out_back_feed(blocks=False, short_turn=True)
    # the short turn Home-A-Mid gets its return Mid-B-Home: a second pattern pair, one cycle
    feed["trips.txt"].append(["R", "WK", "short0r", "", 1])
    start = 8 * 3600 + 600 + 240 + 300
    feed["stop_times.txt"] += [["short0r", clock(start + 120 * k), clock(start + 120 * k), sid, k + 1]
                               for k, sid in enumerate(["M", "B", "H"])]
    path = write_feed(tmp_path / "two.zip", feed)
    main_pair = import_route(path, "R", date=DATE)
    assert (main_pair.pattern, main_pair.n_patterns, len(main_pair.scenario.timetable.trips or [])) == (1, 2, 3)
    short = import_route(path, "R", date=DATE, pattern="2")
    assert short.pattern == 2 and short.stop_ids == ("H", "A", "M", "B")
    assert [t.label for t in short.scenario.timetable.trips or []] == ["short0+short0r"]
    assert short.scenario.alighting.terminal_stops == [2]
    assert import_route(path, "R", date=DATE, pattern="short0r").pattern == 2
    assert any("6 trip(s) of the route's other stop patterns left out" in n for n in short.notes), short.notes


def test_a_pair_without_a_cycle_that_day_is_one_line_and_exit_2(tmp_path: Path, capsys) -> None:
    feed = out_back_feed(blocks=False, cycles=1)
    # the return leaves the far terminal 8 h after the outbound trip arrives: a garage run, not a layover
    def later(text: object) -> str:
        h, m, sec = map(int, str(text).split(":"))
        return clock(h * 3600 + m * 60 + sec + 8 * 3600)

    feed["stop_times.txt"] = [r if r[0] != "in0" else [r[0], later(r[1]), later(r[2]), *r[3:]]
                              for r in feed["stop_times.txt"]]
    path = write_feed(tmp_path / "garage.zip", feed)
    with pytest.raises(SystemExit) as exc:
        main(["gtfs", "import", str(path), "--route", "R", "--date", DATE, "--out", str(tmp_path / "g.toml")])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot become a cycle that day" in err and "longer than a layover" in err, err
    assert "Traceback" not in err and not (tmp_path / "g.toml").exists()


def _shared_far_time(feed: dict[str, list[list[object]]]) -> dict[str, list[list[object]]]:
    """The feed with each inbound trip's second stop (Mid) given the far terminal's departure time."""
    rows = feed["stop_times.txt"]
    for k, row in enumerate(rows[1:], start=1):
        if str(row[0]).startswith("in") and row[4] == 2:
            first = rows[k - 1]
            rows[k] = [row[0], first[2], first[2], row[3], row[4]]
    return feed


def test_a_0_s_run_out_of_the_far_terminal_is_spread_over_the_stops_sharing_its_time(tmp_path: Path) -> None:
    from safestop.cli.gtfs import FLAGS
    from safestop.gtfs.scenario import Assumptions

    path = write_feed(tmp_path / "zero.zip", _shared_far_time(out_back_feed(blocks=True)))
    imp = import_route(path, "R", date=DATE)
    sc = imp.scenario
    far, mid = 3, 4  # the cycle: Home, A, Mid, Far, Mid, B
    # 800 m in 0 s, where the route's pace (800 m a 120 s run) needs 120 s, more than the 60 s of extra dwell
    spread = [w for w in imp.warning_lines(FLAGS) if w.startswith("the schedule times the 800 m after stop 3")]
    assert len(spread) == 1, imp.warnings
    assert ("(Stop F (F), the far terminal) 0 s on 3 of 3 trip(s) (e.g. out0+in0), where the route's median pace "
            "needs 120 s" in spread[0]) and spread[0].endswith("the times of stop 4 are spread by distance over the "
                                                               "240 s the feed gives to stop 5, Stop B (B)")
    for trip in sc.timetable.trips or []:
        leave, at_b = trip.departure_s[far], trip.arrival_s[mid + 1]
        # Mid is half-way from Far to B: half the 240 s the feed gives the two runs
        assert trip.arrival_s[mid] == trip.departure_s[mid] == leave + 120 and at_b == leave + 240
    assert sc.timetable.run_times_s[far] == 120 and sc.timetable.run_times_s[mid] == 120
    # within the minute a bus may be late and count as on time the run is the rounding: the feed's times stay
    lenient = import_route(path, "R", date=DATE, assumptions=Assumptions(extra_dwell_s=150))
    assert not any("are spread by distance" in w for w in lenient.warnings)
    assert all(t.arrival_s[mid] == t.departure_s[far] for t in lenient.scenario.timetable.trips or [])
    # a feed that gives the run its time is imported as before: no spreading
    plain = _import(tmp_path, "plain", blocks=True)
    assert not any("are spread by distance" in w for w in plain.warnings)


def _shared_mid_time(feed: dict[str, list[list[object]]]) -> dict[str, list[list[object]]]:
    """The feed with each outbound trip's third stop (Mid) given A's time: 800 m in 0 s inside the trip."""
    rows = feed["stop_times.txt"]
    for k, row in enumerate(rows[1:], start=1):
        if str(row[0]).startswith("out") and row[4] == 3:
            rows[k] = [row[0], rows[k - 1][2], rows[k - 1][2], row[3], row[4]]
    return feed


def test_a_0_s_run_inside_a_trip_is_spread_and_all_of_a_pattern_s_are_one_line(tmp_path: Path) -> None:
    from safestop.cli.gtfs import FLAGS
    from safestop.gtfs.scenario import Assumptions

    path = write_feed(tmp_path / "mid.zip", _shared_mid_time(out_back_feed(blocks=True)))
    imp = import_route(path, "R", date=DATE)
    a, mid, far = 1, 2, 3  # the cycle: Home, A, Mid, Far, Mid, B
    spread = [w for w in imp.warning_lines(FLAGS) if "spread by distance" in w]
    assert spread == ["the schedule times the 800 m after stop 1 (Stop A (A)) 0 s on 3 of 3 trip(s) (e.g. "
                      "out0+in0), where the route's median pace needs 120 s: every bus leaving on time would be "
                      "late there, so the times of stop 2 are spread by distance over the 240 s the feed gives to "
                      "stop 3, Stop F (F)"], imp.warnings
    for trip in imp.scenario.timetable.trips or []:
        # Mid is half-way from A to Far: half the 240 s the feed gives the two runs, the others untouched
        assert trip.arrival_s[mid] == trip.departure_s[mid] == trip.departure_s[a] + 120
        assert trip.arrival_s[far] == trip.departure_s[a] + 240 and trip.arrival_s[a] == trip.arrival_s[0] + 120
    assert imp.scenario.timetable.run_times_s[:3] == [120, 120, 120]
    # within the minute a late bus still counts as on time the 0 s run is the rounding, kept
    lenient = import_route(path, "R", date=DATE, assumptions=Assumptions(extra_dwell_s=150))
    assert not any("spread by distance" in w for w in lenient.warnings)
    assert all(t.arrival_s[mid] == t.departure_s[a] for t in lenient.scenario.timetable.trips or [])
    # a 0 s run out of the far terminal besides: one line for the pattern, naming both runs and the longest
    both = write_feed(tmp_path / "both.zip", _shared_far_time(_shared_mid_time(out_back_feed(blocks=True))))
    imp = import_route(both, "R", date=DATE)
    spread = [w for w in imp.warning_lines(FLAGS) if "spread by distance" in w]
    assert len(spread) == 1 and spread[0].startswith(
        "the schedule times 2 runs 0 s that the route's median pace needs more than the extra dwell for (after "
        "stops 1, 3 (the far terminal)): "), spread
    assert all(t.arrival_s[mid] == t.departure_s[a] + 120 and t.arrival_s[far + 1] == t.departure_s[far] + 120
               for t in imp.scenario.timetable.trips or [])
