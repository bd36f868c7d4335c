"""Issue 11's guarantee: on a real loop ``lookahead`` does no worse than the timetable-following baseline.

Its passenger-seconds are not worse beyond the 95% interval of the paired (by seed) difference,
and it leaves no more riders never picked up beyond it (:mod:`guarantee`). Feeds with zero dwell
and an even pace the controller can keep inside ``ud`` hold; so do feeds that run fast first and
put the slack last, with the model rules of issue 11 items 1 and 2 (a late bus serving its doors,
per-segment speeds, both present: the test checks they are). The table for
every loop of the shipped feeds is ``PYTHONPATH=src:tests python tests/guarantee.py`` (docs/gtfs.md).
"""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from guarantee import check, rules_present
from safestop.gtfs.importer import import_route
from safestop.model.builtin import builtin_scenario
from test_gtfs import ATB
from test_gtfs_real_routes import ring_feed, write_feed

DATE = "2024-03-04"


def _import(tmp_path: Path, name: str, **ring: object):
    return import_route(write_feed(tmp_path / f"{name}.zip", ring_feed(**ring)), "R", date=DATE)  # type: ignore[arg-type]


@pytest.mark.slow
def test_atb_600_holds_over_its_morning(tmp_path: Path) -> None:
    v = check(import_route(ATB, "600", date="2019-01-07").scenario, seeds=3)
    assert v.holds, v


@pytest.mark.slow
def test_atb_2950_holds_over_its_day_and_serves_its_last_stop(tmp_path: Path) -> None:
    """Two trips, 8.6 h apart; the last stop has the stop before it's scheduled time (0 s to run 913 m).

    lookahead reached that stop in the second d + extra_dwell on the last trip, which the late-bus
    rule counted as on time, so it was forced out on arrival and left the stop's riders there for
    the day (12.0 never picked up against the baseline's 8.3 on seeds 0-2). That second is late now.
    """
    sc = import_route(ATB, "2950", pattern="1").scenario
    v = check(sc, seeds=3)
    assert v.holds, v
    assert v.lookahead_never[0] <= v.baseline_never[0], v


@pytest.mark.slow
@settings(max_examples=2, deadline=None, derandomize=True, database=None,
          phases=[Phase.generate],  # a failing run is minutes of simulation: report it, do not shrink it
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(n_stops=st.integers(8, 20), headway_s=st.sampled_from([600, 900]), run_s=st.integers(90, 150),
       frequencies=st.booleans())
def test_even_zero_dwell_timetables_hold(tmp_path: Path, n_stops: int, headway_s: int, run_s: int,
                                         frequencies: bool) -> None:
    trips = max(3, 3600 // headway_s)
    imp = _import(tmp_path, f"even-{n_stops}-{headway_s}-{run_s}", n_stops=n_stops, headway_s=headway_s,
                  runs_s=[run_s] * n_stops, trips=trips, frequencies=frequencies)
    assert not any("top of ud" in w for w in imp.warnings)
    v = check(imp.scenario, seeds=3)
    assert v.holds, v


def test_both_rules_the_guarantee_needs_are_in_the_model() -> None:
    assert rules_present(builtin_scenario("bellaire")) == {"late_dwell": True, "segment_speeds": True}


@pytest.mark.slow
@settings(max_examples=1, deadline=None, derandomize=True, database=None,
          phases=[Phase.generate],  # a failing run is minutes of simulation: report it, do not shrink it
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(n_stops=st.integers(12, 30), fast_share=st.sampled_from([0.6, 0.75]), buses=st.integers(2, 4))
def test_fast_first_slack_last_timetables_hold(tmp_path: Path, n_stops: int, fast_share: float, buses: int) -> None:
    fast = round(n_stops * fast_share)
    # Fast segments at 3.75 times the pace of the slow ones: one speed for the loop put them above the top of ud.
    runs = [40] * fast + [150] * (n_stops - fast)
    round_trip = sum(runs)
    headway_s = -(-round_trip // buses)
    imp = _import(tmp_path, f"uneven-{n_stops}-{buses}", n_stops=n_stops, runs_s=runs, headway_s=headway_s,
                  trips=max(3, 3600 // headway_s))
    # Level 1 on each segment is its scheduled pace: the fast part is inside ud, no warning about it.
    assert not any("top of ud" in w for w in imp.warnings)
    assert any("every scheduled dwell" in w for w in imp.warnings)
    assert imp.scenario.route.segment_speeds_mps is not None
    v = check(imp.scenario, seeds=3)
    assert v.holds, v


# --- out-and-back routes (issue 22): one cycle a bus, the far terminal's layover a scheduled dwell -----------
def _out_back(tmp_path: Path, name: str, **kw: object):
    from test_gtfs_out_and_back import out_back_feed

    return import_route(write_feed(tmp_path / f"{name}.zip", out_back_feed(**kw)), "R", date=DATE)  # type: ignore[arg-type]


def test_a_small_out_and_back_route_holds(tmp_path: Path) -> None:
    """Two buses on blocks, zero dwell at the street stops, a 9 min layover at the far terminal."""
    imp = _out_back(tmp_path, "small", blocks=True, headway_s=900, cycles=3)
    assert imp.kind == "out-and-back" and imp.scenario.timetable.buses == 2
    v = check(imp.scenario, seeds=3)
    assert v.holds, v


@pytest.mark.slow
@settings(max_examples=3, deadline=None, derandomize=True, database=None,
          phases=[Phase.generate],  # a failing run is minutes of simulation: report it, do not shrink it
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(blocks=st.booleans(), headway_s=st.sampled_from([600, 900, 1800]), layover_s=st.sampled_from([120, 300, 900]),
       interline=st.booleans(), frequencies=st.booleans())
def test_out_and_back_timetables_hold(tmp_path: Path, blocks: bool, headway_s: int, layover_s: int,
                                      interline: bool, frequencies: bool) -> None:
    """Two directions, a far-terminal layover, blocks (or none, or an interlined one) or frequencies.txt."""
    blocks = blocks and not frequencies
    imp = _out_back(tmp_path, f"ob-{blocks}-{headway_s}-{layover_s}-{interline}-{frequencies}", blocks=blocks,
                    headway_s=headway_s, layover_s=layover_s, cycles=max(3, 7200 // headway_s),
                    interline=interline and blocks, frequencies=frequencies)
    v = check(imp.scenario, seeds=3)
    assert v.holds, v


@pytest.mark.slow
@pytest.mark.parametrize("route", ["122", "130"])
def test_cairns_out_and_back_routes_hold_over_their_day(route: str) -> None:
    from test_gtfs import CAIRNS

    imp = import_route(CAIRNS, route)
    assert imp.kind == "out-and-back"
    v = check(imp.scenario, seeds=3)
    assert v.holds, v


@pytest.mark.slow
def test_atb_2940s_0_s_runs_are_spread_and_it_holds() -> None:
    # The feed gives Kvisteroe, 1,018 m after the far terminal Hofles, Hofles' departure time, and
    # inside the trips 0 s to runs of up to 1,507 m: the import spreads them (docs/gtfs.md, "Times").
    # Spread out of the far terminal only, lookahead waited 0.5 % [0.3, 0.6] more passenger-seconds
    # (2.9 % [1.4, 4.4] with none spread): level 1.5 where a late baseline drives at 2.
    imp = import_route(ATB, "2940")
    spread = [w for w in imp.warnings if "spread by distance" in w]
    assert len(spread) == 1 and spread[0].startswith("the schedule times 7 runs 0 s"), spread
    trip = (imp.scenario.timetable.trips or [])[0]
    assert trip.departure_s[17] < trip.arrival_s[18] < trip.arrival_s[19]
    assert trip.departure_s[24] < trip.arrival_s[25] < trip.arrival_s[26] < trip.arrival_s[27]
    v = check(imp.scenario, seeds=3)
    assert v.holds, v
