"""Real routes (issue 11): demand you can believe, import warnings, and feeds that used to break the import.

The feeds are built here: a ring of stops (:func:`ring_feed`), with zero dwell as most GTFS feeds
have, written as small zips into ``tmp_path``.
"""

from __future__ import annotations

import copy
import math
import zipfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from safestop.cli.gtfs import FLAGS
from safestop.cli.main import main
from safestop.control import LookaheadProblem, brute_force, solve
from safestop.errors import ConfigError, FieldError, ScenarioError, worded
from safestop.gtfs.demand import (
    DEFAULT_PEAK_LOAD_SHARE,
    default_rate_per_h,
    load_profile,
    read_demand_csv,
    shares_from_counts,
)
from safestop.gtfs.importer import GtfsError, import_route, list_routes, load_feed
from safestop.gtfs.scenario import Assumptions
from safestop.model.distributions import binomial_pmf
from safestop.model.plant import PlantModel, advance, initial_state
from safestop.model.randomness import ExogenousProcess
from safestop.model.scenario import AlightingConfig, DemandConfig, Scenario
from safestop.policies import make_policy
from safestop.sim.service_measures import holding_table
from safestop.sim.simulator import BuiltinPlant, simulate
from test_gtfs import GOOGLE, NIGHT, square_feed, write_feed

DATA = Path(__file__).parent / "data"
EXAMPLE_CSV = DATA / "demand" / "ring-apc.csv"
DATE = "2024-03-04"


def clock(t: int) -> str:
    return f"{t // 3600:02d}:{t % 3600 // 60:02d}:{t % 60:02d}"


def ring_feed(n_stops: int = 12, radius_m: float = 600.0, headway_s: int = 600, first_s: int = 6 * 3600,
              trips: int = 18, runs_s: Sequence[int] | None = None, dwell_s: int = 0,
              frequencies: bool = False) -> dict[str, list[list[object]]]:
    """A loop of ``n_stops`` stops on a circle (S0 the depot), one trip every ``headway_s`` from ``first_s``.

    Every stop has one time (``dwell_s = 0``, as most feeds), ``runs_s[k]`` after the previous one.
    With ``frequencies`` the trips are one template trip T0 and a frequencies.txt row.
    """
    lat0, lon0 = 45.0, 7.0
    stops: list[list[object]] = [["stop_id", "stop_name", "stop_lat", "stop_lon"]]
    for k in range(n_stops):
        a = 2 * math.pi * k / n_stops
        stops.append([f"S{k}", f"Stop {k}", lat0 + radius_m * math.sin(a) / 111_195.08,
                      lon0 + radius_m * (1 - math.cos(a)) / (111_195.08 * math.cos(math.radians(lat0)))])
    runs = list(runs_s or [120] * n_stops)
    st: list[list[object]] = [["trip_id", "arrival_time", "departure_time", "stop_id", "stop_sequence"]]
    tl: list[list[object]] = [["route_id", "service_id", "trip_id"]]
    for n in range(1 if frequencies else trips):
        t = first_s + n * headway_s
        tl.append(["R", "WK", f"T{n}"])
        for k in range(n_stops + 1):
            d = t + (dwell_s if 0 < k < n_stops else 0)
            st.append([f"T{n}", clock(t), clock(d), f"S{k % n_stops}", 10 * (k + 1)])
            if k < n_stops:
                t = d + runs[k]
    feed: dict[str, list[list[object]]] = {
        "agency.txt": [["agency_id", "agency_name", "agency_url", "agency_timezone"],
                       ["T", "Ring Transit", "https://example.org", "Europe/Rome"]],
        "routes.txt": [["route_id", "route_short_name", "route_long_name", "route_type"], ["R", "1", "Ring", 3]],
        "calendar.txt": [["service_id", "monday", "tuesday", "wednesday", "thursday", "friday", "saturday",
                          "sunday", "start_date", "end_date"], ["WK", 1, 1, 1, 1, 1, 0, 0, "20240101", "20241231"]],
        "trips.txt": tl,
        "stops.txt": stops,
        "stop_times.txt": st,
    }
    if frequencies:
        feed["frequencies.txt"] = [["trip_id", "start_time", "end_time", "headway_secs"],
                                   ["T0", clock(first_s), clock(first_s + trips * headway_s), headway_s]]
    return feed


def _fails(args: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as exc:
        main(args)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    return err


# --- item 3: the default demand ---------------------------------------------------------------
def test_the_default_demand_gives_the_stated_peak_load_by_derivation_and_by_simulation(tmp_path: Path) -> None:
    imp = import_route(write_feed(tmp_path / "ring.zip", ring_feed()), "R", date=DATE)
    sc = imp.scenario
    assert sc.demand.kind == "poisson"
    per_headway = sc.demand.rate_per_h * sc.headway / 3600
    # The closed form of docs/gtfs.md: M b - (M - 1) mean(A) = 0.6 C, while loads stay above A's largest value.
    mean_a = AlightingConfig().distribution().mean
    closed = (DEFAULT_PEAK_LOAD_SHARE * 100 + (sc.n_stops - 1) * mean_a) / sc.n_stops
    assert per_headway == pytest.approx(closed, rel=0.01)
    assert any("expected load leaving the busiest stop (stop 11) 60 of 100" in n for n in imp.notes)
    assert "demand Poisson" in imp.summary_lines()[4]
    # Simulated: the baseline keeps this timetable, so each bus finds one headway's riders at every stop.
    # Trip 0 is left out: its stops have gathered riders since time 0, not since a previous bus.
    model = PlantModel(sc)
    loads = []
    for seed in range(3):
        result = simulate(make_policy("baseline"), BuiltinPlant(sc), seed=seed, record_timing=False)
        assert result.summary["totals"]["left_behind"] == 0
        visits = holding_table(model, result.tables).merge(
            result.tables["departures"][["bus", "stop", "arrival_s", "trip"]], on=["bus", "stop", "arrival_s"])
        loads.append(visits[visits["trip"] > 0])
    by_stop = pd.concat(loads).groupby("stop")["load"].mean()
    assert int(by_stop.idxmax()) == sc.n_stops - 1
    assert by_stop.max() == pytest.approx(60, abs=6)


@pytest.mark.parametrize("n_stops", [4, 16, 40, 76])
def test_the_default_rate_meets_its_target_and_the_closed_form(n_stops: int) -> None:
    alighting = AlightingConfig()
    rate, profile = default_rate_per_h(n_stops, 600.0, alighting.distribution_at, 100)
    assert profile.peak_mean == pytest.approx(60, abs=1e-6)
    assert profile.peak_stop == n_stops - 1
    closed = (60 + (n_stops - 1) * alighting.distribution().mean) / n_stops
    assert rate * 600 / 3600 == pytest.approx(closed, rel=0.01)


def test_load_profile_against_a_monte_carlo_of_the_same_process() -> None:
    alighting = AlightingConfig(share=[1.0, 0.1, 0.3, 0.5, 0.2])
    boardings = [8.0, 5.0, 3.0, 6.0, 9.0]
    profile = load_profile(boardings, alighting.distribution_at, 20)
    rng = np.random.default_rng(0)
    n = 40_000
    load = np.zeros(n, dtype=int)
    means, full = [], []
    for m, b in enumerate(boardings):
        if m:
            load -= rng.binomial(load, alighting.share[m])
        load = np.minimum(load + rng.poisson(b, n), 20)
        means.append(load.mean())
        full.append((load == 20).mean())
    assert profile.mean == pytest.approx(means, abs=0.05)
    assert profile.full_probability == pytest.approx(full, abs=0.01)


def test_an_evening_gap_fills_the_buses_and_the_import_warns(tmp_path: Path, capsys) -> None:
    feed = ring_feed(trips=6)
    # A seventh trip two hours after the sixth: its bus meets 12 headways of riders.
    last = 6 * 3600 + 5 * 600 + 7200
    extra = ring_feed(trips=1, first_s=last)["stop_times.txt"][1:]
    feed["stop_times.txt"] += [["T9", *row[1:]] for row in extra]
    feed["trips.txt"].append(["R", "WK", "T9"])
    out = tmp_path / "ring.toml"
    main(["gtfs", "import", str(write_feed(tmp_path / "gap.zip", feed)), "--route", "R", "--date", DATE,
          "--out", str(out)])
    err = capsys.readouterr().err
    assert "warning: the default demand fills the buses: 1 of 6 trips" in err
    assert "the 08:50:00 trip, 7200 s after the previous one" in err
    assert "# warning: the default demand fills the buses" in out.read_text()


# --- item 3: ridership counts ---------------------------------------------------------------
def test_the_example_counts_become_hourly_rates_and_shares(tmp_path: Path) -> None:
    table = read_demand_csv(EXAMPLE_CSV)
    imp = import_route(write_feed(tmp_path / "ring.zip", ring_feed()), "R", date=DATE, demand=EXAMPLE_CSV)
    sc = imp.scenario
    assert sc.demand.kind == "hourly" and imp.demand_source == "ring-apc.csv"
    assert sc.demand.hourly_start_s == table.first_hour * 3600 - 6 * 3600
    assert sc.demand.hourly_rates_per_h is not None
    assert sc.demand.hourly_rates_per_h[3] == table.rates_per_h["S3"]
    assert sc.demand.hourly_rate_per_h(3600 + 5, 3) == table.rates_per_h["S3"][1]
    assert sc.demand.hourly_rate_per_h(-1, 3) == 0.0  # before the counts: nobody
    shares = sc.alighting.share
    assert shares is not None and shares[0] == 1.0
    ons = [sum(table.rates_per_h[f"S{m}"]) for m in range(12)]
    offs = [table.alightings[f"S{m}"] for m in range(12)] if table.alightings else []
    onboard = ons[0]
    for m in range(1, 12):
        assert shares[m] == pytest.approx(offs[m] / onboard, abs=1e-6)
        onboard += ons[m] - offs[m]
    text = imp.to_toml()
    assert "demand: ring-apc.csv, boardings by stop and hour" in text
    assert 'kind = "hourly"' in text and "# assumed" not in text.split("[demand]")[1].split("[boarding]")[0]
    assert Scenario.from_toml(text) == sc


def test_hourly_demand_draws_on_the_per_stop_streams_at_the_counted_rates(tmp_path: Path) -> None:
    imp = import_route(write_feed(tmp_path / "ring.zip", ring_feed()), "R", date=DATE, demand=EXAMPLE_CSV)
    sc = imp.scenario
    base = simulate(make_policy("baseline"), BuiltinPlant(sc), seed=4, duration_s=10800, record_timing=False)
    look = simulate(make_policy("lookahead", horizon_s=3), BuiltinPlant(sc), seed=4, duration_s=10800,
                    record_timing=False)
    # Common random numbers: the same riders arrive whatever the policy does.
    cols = ["stop", "arrival_s"]
    assert base.tables["passengers"][cols].equals(look.tables["passengers"][cols])
    pax = base.tables["passengers"]
    for m in (1, 5, 11):
        for hour in range(3):
            t0 = sc.demand.hourly_start_s + 3600 * hour
            n = int(((pax["stop"] == m) & (pax["arrival_s"] >= max(t0, 1)) & (pax["arrival_s"] < t0 + 3600)).sum())
            rate = sc.demand.hourly_rate_per_h(max(t0, 0), m)
            assert abs(n - rate) <= 5 * math.sqrt(rate) + 3, (m, hour, n, rate)
    # The plant's draws and the controller's expectation read one distribution.
    model = PlantModel(sc)
    exo = ExogenousProcess(sc, 0)
    for m, t in ((2, 60), (7, 3600), (11, 7200)):
        assert model.batch_distribution(m, t).mean == pytest.approx(sc.demand.hourly_rate_per_h(t, m) / 60)
        assert model.batch_distribution(m, t).probs.tolist() == exo.batch_distribution(m, t).probs.tolist()


def test_alighting_shares_are_binomial_draws_of_the_riders_on_board(tmp_path: Path) -> None:
    imp = import_route(write_feed(tmp_path / "ring.zip", ring_feed()), "R", date=DATE, demand=EXAMPLE_CSV)
    sc = imp.scenario
    assert sc.alighting.share is not None
    model = PlantModel(sc)
    dist = model.alighting_distribution(4, 30)
    expected = binomial_pmf(30, sc.alighting.share[4])
    assert dist.values.tolist() == expected.values.tolist() and dist.mean == pytest.approx(30 * sc.alighting.share[4])
    result = simulate(make_policy("baseline"), BuiltinPlant(sc), seed=1, duration_s=10800, record_timing=False)
    deps = result.tables["departures"]
    traj = result.tables["trajectory"]
    street = deps[deps["stop"] > 0]
    onboard = traj.set_index(["bus", "t_s"])["onboard"]
    arriving = np.array([onboard.get((b, t), 0) for b, t in zip(street["bus"], street["arrival_s"], strict=True)])
    share = np.array([sc.alighting.share[m] for m in street["stop"]])
    # Alighted riders against what the shares expect, over every visit: within a few standard deviations.
    assert street["alighted"].sum() == pytest.approx((share * arriving).sum(),
                                                     abs=4 * math.sqrt((share * (1 - share) * arriving).sum()) + 5)


def test_the_controller_with_shares_and_hourly_demand_equals_the_brute_force_oracle() -> None:
    rng = np.random.default_rng(11)
    data = {
        "name": "oracle-hourly",
        "route": {"loop_length_m": 120.0, "zone_half_width_m": 2.0,
                  "stops": [{"name": "s0", "position_m": 0.0, "dwell_s": 3}, {"name": "s1", "position_m": 60.0,
                                                                                "dwell_s": 2}]},
        "speed": {"level_step": 0.5, "max_level": 1.5},
        "traffic": {"factor_mps": 4.0},
        "timetable": {"nominal_speed_mps": 4.0, "buses": 1, "service_span_s": 600},
        "demand": {"kind": "hourly", "period_s": 5, "hourly_start_s": -100,
                   "hourly_rates_per_h": [[400.0, 200.0], [900.0, 300.0]]},
        "alighting": {"share": [1.0, 0.4]},
        "boarding": {"capacity": 6},
        "operations": {"extra_dwell_s": 1},
    }
    sc = Scenario.from_dict(data)
    model = PlantModel(sc)
    exo = ExogenousProcess(sc, 3)
    state = initial_state(model, exo)
    checked = 0
    for t in range(400):
        if t % 7 == 3:
            oracle = brute_force(model, state, 3)
            plan = solve(LookaheadProblem(model, state, 0, 3))
            assert plan.expected_cost == pytest.approx(oracle.expected_cost, rel=1e-9, abs=1e-9)
            assert plan.first_level in oracle.optimal_first_levels
            checked += 1
        options = model.feasible_levels(state, state.buses[0])
        advance(model, state, [int(rng.choice(options))], exo)
    assert checked > 50


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("stop,hour,boardings\nS1,7,3\n", "no column stop_id"),
        ("stop_id,hour,boardings,colour\nS1,7,3,red\n", "unknown column 'colour'"),
        ("stop_id,hour,boardings\nS1,seven,3\n", "row 2: `hour` must be a whole clock hour 0 to 47, got 'seven'"),
        ("stop_id,hour,boardings\nS1,7,3\nS1,7,4\n", "row 3: stop 'S1' hour 7 is given twice"),
        ("stop_id,hour,boardings\nS1,7,-3\n", "row 2: `boardings` must be a number >= 0, got '-3'"),
        ("stop_id,hour,boardings\nS1,7,\n", "row 2: `boardings` must be a number >= 0, got ''"),
        ("stop_id,hour,boardings,alighting_share\nS1,7,3,1.5\n", "row 2: `alighting_share` must be a share from 0"),
        ("stop_id,hour,boardings,alighting_share\nS1,7,3,0.5\nS1,8,3,0.4\n", "must be the same in every hour"),
        ("stop_id,hour,boardings\nS1,7,3,9\n", "row 2: more fields than the header's 3"),
        ("stop_id,hour,boardings\n", "no rows"),
        ("stop_id,hour,boardings\nZ9,7,3\n", "stop_id 'Z9' is not a stop of the imported pattern"),
        ("stop_id,hour,boardings,alightings\nS0,7,1,0\nS1,7,1,5\n", "`alightings` at Stop 1 (S1) (5) exceed"),
    ],
)
def test_bad_ridership_files_are_one_line_naming_the_row_and_column(text: str, message: str, capsys,
                                                                     tmp_path: Path) -> None:
    csv_path = tmp_path / "counts.csv"
    csv_path.write_text(text)
    feed = write_feed(tmp_path / "ring.zip", ring_feed())
    out = tmp_path / "x.toml"
    err = _fails(["gtfs", "import", str(feed), "--route", "R", "--date", DATE, "--demand", str(csv_path),
                  "--out", str(out)], capsys)
    assert message in err and "counts.csv" in err
    assert not out.exists()


def test_a_missing_ridership_file_is_one_line(capsys, tmp_path: Path) -> None:
    feed = write_feed(tmp_path / "ring.zip", ring_feed())
    err = _fails(["gtfs", "import", str(feed), "--route", "R", "--date", DATE, "--demand",
                  str(tmp_path / "none.csv"), "--out", str(tmp_path / "x.toml")], capsys)
    assert "--demand none.csv: no such file" in err


@pytest.mark.parametrize(
    ("demand", "alighting", "message"),
    [
        ({"kind": "hourly"}, {}, r"`demand.hourly_rates_per_h` must be given"),
        ({"kind": "poisson", "hourly_rates_per_h": [[1.0]] * 4}, {}, r"needs demand.kind = \"hourly\""),
        ({"kind": "hourly", "hourly_rates_per_h": [[1.0]] * 3}, {}, r"must have 4 rows \(one per stop\), got 3"),
        ({"kind": "hourly", "hourly_rates_per_h": [[1.0, 2.0], [1.0], [1.0], [1.0]]}, {},
         r"`demand.hourly_rates_per_h\[1\]` must have 2 hours like row 0, got 1"),
        ({"kind": "hourly", "hourly_rates_per_h": [[1.0], [-1.0], [1.0], [1.0]]}, {},
         r"`demand.hourly_rates_per_h\[1\]\[0\]` must be a rate >= 0"),
        ({}, {"share": [1.0, 0.5, 0.5]}, r"`alighting.share` must have 4 entries"),
        ({}, {"share": [1.0, 0.5, 1.5, 0.5]}, r"`alighting.share\[2\]` must be a share from 0 to 1"),
    ],
)
def test_the_scenario_checks_hourly_demand_and_shares(demand: dict[str, object], alighting: dict[str, object],
                                                     message: str) -> None:
    from safestop.model.builtin import _bellaire

    data = copy.deepcopy(_bellaire())
    data["demand"] = {**data.get("demand", {}), **demand}
    data["alighting"] = {**data.get("alighting", {}), **alighting}
    with pytest.raises(ScenarioError, match=message):
        Scenario.from_dict(data)


def test_summaries_of_hourly_demand_use_the_tables_mean_cell() -> None:
    d = DemandConfig(kind="hourly", period_s=60, hourly_rates_per_h=[[60.0, 120.0], [0.0, 60.0]])
    assert d.batch_distribution(1.0).mean == pytest.approx(60.0 / 60)


def test_shares_from_counts_refuse_more_alightings_than_riders() -> None:
    assert shares_from_counts([10, 5, 0], [0, 5, 10], ["a", "b", "c"], "x.csv") == [1.0, 0.5, 1.0]
    with pytest.raises(ConfigError, match="exceed the riders on board"):
        shares_from_counts([1, 0], [0, 2], ["a", "b"], "x.csv")


# --- item 5: warnings at import ---------------------------------------------------------------
def test_zero_dwell_and_a_pace_above_ud_are_warned_and_written_to_the_file(tmp_path: Path) -> None:
    # Level 1 on each segment is its scheduled pace, so ud tops out below the schedule only where a
    # segment's speed is capped: with a level step of 1 the cap is 2 * 7.5 m / 1 = 15 m/s and ud's top
    # is level 1; the first 4 segments are timed 2341 m in 120 s (19.5 m/s).
    feed = write_feed(tmp_path / "uneven.zip", ring_feed(n_stops=16, radius_m=6000, runs_s=[120] * 4 + [300] * 12,
                                                         headway_s=3600, trips=3))
    imp = import_route(feed, "R", date=DATE, assumptions=Assumptions(level_step=1.0))
    assert any(w.startswith("every scheduled dwell at the street stops is 0 s") for w in imp.warnings)
    assert any(w.startswith("the timetable needs more than the top of ud") and "on 4 of 16 segments" in w
               for w in imp.warnings)
    assert len(imp.warnings) == 2
    assert imp.to_toml().count("# warning: ") == 2


def test_fast_first_slack_last_is_not_warned_with_segment_speeds(tmp_path: Path) -> None:
    # Fast first (60 s for 314 m: 5.2 m/s), slack last: one speed for the loop put ud's top below the
    # fast part; each segment's own level-1 speed keeps its pace inside ud.
    imp = import_route(write_feed(tmp_path / "uneven.zip", ring_feed(runs_s=[60] * 10 + [600, 600], headway_s=1800,
                                                                     trips=4)), "R", date=DATE)
    assert not any("top of ud" in w for w in imp.warnings)
    assert any("every scheduled dwell" in w for w in imp.warnings)


def test_a_timetable_with_dwell_and_an_even_pace_gives_no_warning(tmp_path: Path) -> None:
    imp = import_route(write_feed(tmp_path / "even.zip", ring_feed(dwell_s=30, headway_s=900, trips=6)), "R",
                       date=DATE)
    assert imp.warnings == ()


def test_a_top_speed_above_a_bus_is_warned_without_blaming_the_data(tmp_path: Path) -> None:
    # 16 stops 2.35 km apart timed 120 s each: 19.6 m/s at level 1 (plausible), 39 m/s at the top level 2.
    imp = import_route(write_feed(tmp_path / "fast.zip", ring_feed(n_stops=16, radius_m=6000, runs_s=[120] * 16,
                                                                    headway_s=1800, trips=3)), "R", date=DATE)
    assert any(w.startswith("the top speed is above 30 m/s on 16 of 16 segments") for w in imp.warnings)
    assert not any("implausible for a bus" in w for w in imp.warnings)


def test_an_implausible_scheduled_pace_is_warned(tmp_path: Path) -> None:
    # The same stops, the first 4 timed 60 s each: 39 m/s scheduled (their level-1 speed is capped at 30 m/s).
    imp = import_route(write_feed(tmp_path / "fast.zip", ring_feed(n_stops=16, radius_m=6000,
                                                                    runs_s=[60] * 4 + [300] * 12,
                                                                    headway_s=1800, trips=3)), "R", date=DATE)
    assert any("implausible for a bus" in w and "above 30 m/s" in w and "39.0 m/s" in w for w in imp.warnings)
    assert max(imp.scenario.route.segment_speeds_mps or []) == 30.0


# --- item 6: import robustness ----------------------------------------------------------------
def test_a_zip_with_corrupted_members_is_one_line(tmp_path: Path, capsys) -> None:
    good = write_feed(tmp_path / "good.zip", ring_feed())
    # Rewrite the members deflated, then scramble stop_times.txt's deflate stream past its local header.
    with zipfile.ZipFile(good) as zf, zipfile.ZipFile(tmp_path / "deflated.zip", "w", zipfile.ZIP_DEFLATED) as out:
        for name in zf.namelist():
            out.writestr(name, zf.read(name))
    data = bytearray((tmp_path / "deflated.zip").read_bytes())
    with zipfile.ZipFile(tmp_path / "deflated.zip") as zf:
        info = zf.getinfo("stop_times.txt")
    start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra)
    for k in range(start + 10, start + min(info.compress_size, 400), 3):
        data[k] ^= 0x5A
    bad = tmp_path / "corrupt-members.zip"
    bad.write_bytes(bytes(data))
    err = _fails(["gtfs", "routes", str(bad)], capsys)
    assert "corrupt-members.zip: not a readable zip archive" in err
    err = _fails(["gtfs", "import", str(bad), "--route", "R", "--out", str(tmp_path / "x.toml")], capsys)
    assert "not a readable zip archive" in err


@pytest.mark.parametrize("headway", ["0", "-600", "90.5", "soon"])
def test_frequencies_with_a_headway_that_is_not_positive_are_refused(headway: str, tmp_path: Path, capsys) -> None:
    feed = ring_feed(frequencies=True)
    feed["frequencies.txt"][1][3] = headway
    err = _fails(["gtfs", "routes", str(write_feed(tmp_path / "f.zip", feed))], capsys)
    assert "frequencies.txt row 2 (trip T0): headway_secs must be a whole number of seconds above 0, got" in err


def test_frequencies_ending_before_they_start_are_refused(tmp_path: Path, capsys) -> None:
    feed = ring_feed(frequencies=True)
    feed["frequencies.txt"][1][1:3] = ["09:00:00", "08:00:00"]
    err = _fails(["gtfs", "routes", str(write_feed(tmp_path / "f.zip", feed))], capsys)
    assert "end_time must be after start_time" in err


def test_a_frequency_template_trip_id_picks_its_pattern(tmp_path: Path) -> None:
    feed = write_feed(tmp_path / "f.zip", ring_feed(frequencies=True, trips=6))
    imp = import_route(feed, "R", date=DATE, pattern="T0")
    assert imp.pattern == 1 and len(imp.trip_ids) == 6 and imp.trip_ids[0].startswith("T0-freq-")
    with pytest.raises(FieldError, match="`pattern` must be") as refused:
        import_route(feed, "R", date=DATE, pattern="T7")
    # the error names its field as data; the command line words it with the flag
    assert refused.value.field == "pattern" and refused.value.worded(FLAGS).startswith("--pattern must be")


def test_an_undefined_stop_id_leaves_its_trip_out_of_routes_and_import_alike(tmp_path: Path, capsys) -> None:
    feed = ring_feed(trips=4)
    rows = ring_feed(trips=1, first_s=12 * 3600)["stop_times.txt"][1:]
    rows[3][3] = "NOPE"
    feed["stop_times.txt"] += [["TX", *row[1:]] for row in rows]
    feed["trips.txt"].append(["R", "WK", "TX"])
    path = write_feed(tmp_path / "undefined.zip", feed)
    main(["gtfs", "routes", str(path)])
    out = capsys.readouterr().out
    assert "1 trip(s) left out" in out and "'NOPE' in trip TX" in out
    rows_ = list_routes(load_feed(path))
    assert [r.trips for r in rows_] == [4]
    imp = import_route(path, "R", date=DATE)
    assert "TX" not in imp.trip_ids and len(imp.trip_ids) == 4
    assert any("'NOPE' in trip TX" in n for n in imp.notes)


def test_the_default_date_lies_in_the_feed_info_window(tmp_path: Path, capsys) -> None:
    feed = ring_feed(trips=3)
    feed["feed_info.txt"] = [["feed_publisher_name", "feed_publisher_url", "feed_lang", "feed_start_date",
                              "feed_end_date"], ["Ring", "https://example.org", "en", "20240610", "20240630"]]
    path = write_feed(tmp_path / "window.zip", feed)
    imp = import_route(path, "R")
    assert imp.date == "20240610"
    assert not any("validity window" in w for w in imp.warnings)
    outside = import_route(path, "R", date="2024-03-04")
    assert any(w.startswith("`date` 2024-03-04 is outside the feed's validity window (2024-06-10 to 2024-06-30")
               for w in outside.warnings)
    assert any(w.startswith("--date 2024-03-04 is outside the feed's validity window (2024-06-10 to 2024-06-30")
               for w in outside.warning_lines(FLAGS))
    feed["feed_info.txt"][1][3] = "June"
    err = _fails(["gtfs", "routes", str(write_feed(tmp_path / "bad-window.zip", feed))], capsys)
    assert "feed_info.txt feed_start_date must be a date YYYYMMDD, got 'June'" in err


def test_time_going_backwards_names_the_stop_sequence(tmp_path: Path) -> None:
    feed = ring_feed(trips=2)
    # Trip T1's fifth stop time (stop_sequence 50, stop S4) is set before its fourth.
    rows = [r for r in feed["stop_times.txt"][1:] if r[0] == "T1"]
    rows[4][1] = rows[4][2] = "06:00:00"
    with pytest.raises(GtfsError, match=r"trip T1 goes back in time at stop_sequence 50 \(stop_id S4\): "
                                        r"06:00:00 after 06:16:00"):
        import_route(write_feed(tmp_path / "back.zip", feed), "R", date=DATE)


def test_the_square_and_google_feeds_still_import_as_before(tmp_path: Path) -> None:
    imp = import_route(write_feed(tmp_path / "night.zip", square_feed([("late", "", "WK")], NIGHT)), "SQ", date=DATE)
    assert imp.scenario.n_stops == 4
    with pytest.raises(GtfsError, match="is not a loop"):
        import_route(GOOGLE, "STBA")  # CITY, out and back, is a cycle now (issue 22)


# --- issue 22, item 5: the start-up -------------------------------------------------------------
def test_the_first_trips_are_checked_and_the_summary_says_what_they_meet(tmp_path: Path, capsys) -> None:
    """A 12-stop ring with 600 s runs (a 2 h loop) and a bus every 600 s: the first bus meets up to 2 h of riders."""
    path = write_feed(tmp_path / "long.zip", ring_feed(runs_s=[600] * 12, trips=24))
    imp = import_route(path, "R", date=DATE)
    sc = imp.scenario
    note = next(n for n in imp.notes if n.startswith("start-up:"))
    # the first trip meets every stop's riders since time 0: Poisson batches of the same rate, up to its departure
    trip0 = (sc.timetable.trips or [])[0]
    per_batch = sc.demand.rate_per_h * sc.demand.period_s / 3600
    met = sum(per_batch * (d // sc.demand.period_s) for d in trip0.departure_s)
    assert f"the first trip (06:00:00) meets {met:.0f} riders" in note, note
    assert "a trip in mid-service meets" in note and "behind" in note
    warning = next(w for w in imp.warnings if w.startswith("start-up:"))
    assert "of the first" in warning and "trips fill" in warning and "after_virtual_bus" in warning
    # and the steady-state check still says nothing: a bus every headway meets a headway's riders
    assert not any("fills the buses" in w for w in imp.warnings)
    # the simulation agrees: the baseline leaves riders behind on the first trips, and on them only
    result = simulate(make_policy("baseline"), BuiltinPlant(sc), seed=0, record_timing=False)
    deps = result.tables["departures"]
    left = deps.groupby("trip")["left_behind"].sum()
    assert left.iloc[0] > 0 and left.iloc[len(left) // 2:].sum() == 0
    assert "it leaves about" in note and "the first bus to leave no one behind is trip" in note
    # the CLI prints the note in the summary and the warning on standard error
    out = tmp_path / "long.toml"
    main(["gtfs", "import", str(path), "--route", "R", "--date", DATE, "--out", str(out)])
    captured = capsys.readouterr()
    assert "start-up: riders gather at every stop from time 0" in captured.out
    assert "warning: start-up:" in captured.err
    assert "# warning: start-up:" in out.read_text()


def test_a_short_loop_meets_few_riders_at_start_up_without_a_warning(tmp_path: Path) -> None:
    imp = import_route(write_feed(tmp_path / "ring.zip", ring_feed(runs_s=[30] * 12)), "R", date=DATE)
    note = next(n for n in imp.notes if n.startswith("start-up:"))
    assert "it leaves no one behind on average" in note, note
    assert not any(w.startswith("start-up:") for w in imp.warnings)


# --- issue 22, item 6: ridership counts with holes and counts after the service -------------------
def test_missing_hours_and_counts_after_the_service_get_a_line_each(tmp_path: Path) -> None:
    rows = ["stop_id,hour,boardings"]
    for m in range(12):
        for hour in (6, 7, 8, 9, 10):
            if (m, hour) in ((3, 7), (5, 8)):
                continue  # no row: the stop gets no riders that hour
            rows.append(f"S{m},{hour},{10 + m}")
    csv_path = tmp_path / "holes.csv"
    csv_path.write_text("\n".join(rows) + "\n")
    # 18 trips from 06:00 every 600 s, 1440 s a loop: the service ends 09:14, so 10:00-11:00 is after it
    imp = import_route(write_feed(tmp_path / "ring.zip", ring_feed()), "R", date=DATE, demand=csv_path)
    holes = [worded(n, FLAGS) for n in imp.notes if "have no row" in n]
    assert holes == ["--demand: 2 stop-hours between the table's first and last hour have no row, so no riders "
                     "arrive then (rate 0; e.g. stop S3 at 07:00)"]
    late = [n for n in imp.summary_lines(FLAGS) if "after the end of service" in n]
    assert len(late) == 1 and late[0].startswith(f"--demand: {sum(10 + m for m in range(12))} riders counted from "
                                                 "10:00 to 11:00, after the end of service (09:14:00)"), late
    rates = imp.scenario.demand.hourly_rates_per_h
    assert rates is not None and rates[3][1] == 0.0 and rates[5][2] == 0.0
    # the shipped example has neither
    clean = import_route(write_feed(tmp_path / "ring2.zip", ring_feed()), "R", date=DATE, demand=EXAMPLE_CSV)
    assert not any("have no row" in n or "after the end of service" in n for n in clean.notes)
