"""Scenarios shipped with safestop.

``bellaire`` is the paper's scenario (SPEC.md's table): a 2400 m loop, the depot and three stops
600 m apart, c = 5 m/s, levels 0..2 in steps of 0.5, 120 s runs, dwell 30/20/30/25 s.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from safestop.errors import ScenarioError
from safestop.model.scenario import Scenario

__all__ = ["BUILTIN_SCENARIOS", "builtin_scenario", "load_scenario", "corridor_data", "corridor_scenario"]


def _bellaire() -> dict[str, object]:
    return {
        "name": "bellaire",
        "description": (
            "The paper's scenario, after the Bellaire (Houston METRO) route: one bus, four stops "
            "including the depot, 585 s round trip."
        ),
        "route": {
            "loop_length_m": 2400.0,
            "zone_half_width_m": 5.0,
            "stops": [
                {"name": "Depot", "position_m": 0.0, "dwell_s": 30},
                {"name": "Stop 1", "position_m": 600.0, "dwell_s": 20},
                {"name": "Stop 2", "position_m": 1200.0, "dwell_s": 30},
                {"name": "Stop 3", "position_m": 1800.0, "dwell_s": 25},
            ],
        },
        "speed": {"level_step": 0.5, "max_level": 2.0},
        "traffic": {"factor_mps": 5.0, "distribution": "fixed"},
        "timetable": {"nominal_speed_mps": 5.0, "buses": 1, "service_span_s": 3600},
        "demand": {"kind": "discrete", "period_s": 60, "values": [1, 2, 3, 4, 5],
                   "cdf": [0.14, 0.81, 0.97, 0.99, 1.0]},
        "alighting": {"values": [1, 2, 3, 4, 5], "cdf": [0.51, 0.77, 0.88, 0.95, 1.0]},
        "boarding": {"board_rate_pps": 0.5, "alight_rate_pps": 0.5, "capacity": 100},
    }


def _variant(base: dict[str, object], name: str, description: str, **sections: object) -> dict[str, object]:
    """The scenario data ``base`` under another ``name`` and ``description``, with ``sections`` replaced."""
    return {**base, "name": name, "description": description, **sections}


def _bellaire_4bus() -> dict[str, object]:
    return _variant(_bellaire(), "bellaire-4bus", "The paper's loop with 4 buses, headway a quarter of the round trip.",
                    timetable={"nominal_speed_mps": 5.0, "buses": 4, "service_span_s": 3600})


def _bellaire_peak() -> dict[str, object]:
    return _variant(
        _bellaire_4bus(), "bellaire-peak",
        "4 buses through a peak hour: demand doubles from 20 to 50 min, traffic factor drawn per "
        "trip from a lognormal (cv 0.25).",
        traffic={"factor_mps": 5.0, "distribution": "lognormal", "cv": 0.25, "min_mps": 2.0},
        demand={"kind": "discrete", "period_s": 60, "values": [1, 2, 3, 4, 5],
                "cdf": [0.14, 0.81, 0.97, 0.99, 1.0], "profile": [[0, 1.0], [1200, 2.0], [3000, 1.0]]},
        timetable={"nominal_speed_mps": 5.0, "buses": 4, "service_span_s": 5400})


# bellaire-od's riders: rows the boarding stop, columns the alighting stop (0 the depot, the end of the
# trip), each row a count
_OD_TABLE = ((1.0, 3.0, 4.0, 2.0), (3.0, 0.0, 4.0, 3.0), (6.0, 0.0, 0.0, 4.0), (1.0, 0.0, 0.0, 0.0))


def _bellaire_od() -> dict[str, object]:
    return _variant(_bellaire(), "bellaire-od", "The paper's loop with origin-destination alighting: a rider's "
                    "destination drawn as it boards from an illustrative table (not a survey), most riders from "
                    "the depot bound for stops 1 and 2.", alighting={"od": [list(row) for row in _OD_TABLE]})


# The testbed's boarding time N(2 s, 0.5 s) rounded to the second, the tails folded into 1 s and 3 s so
# the mean stays 2 s: P(1) = P(x < 1.5), P(2) = P(1.5 <= x < 2.5), P(3) = P(x >= 2.5) (sd 0.56 s)
TESTBED_BOARD_TIME: dict[str, list[int] | list[float]] = {"values": [1, 2, 3], "cdf": [0.1587, 0.8413, 1.0]}


def corridor_data(stops: int = 35, hours: float = 4.0, virtual_hold_s: float = 0.0,
                  noise: bool = True) -> dict[str, object]:
    """The EXACT testbed's homogeneous corridor (``corridor-35``), or a shorter one, as a mapping.

    The start terminal is the depot, the ``stops`` stops follow 1 km apart, and the last 1 km link
    runs back to the depot, which is the end terminal. Every trip runs on its own bus, which parks
    at the depot after it, as the testbed retires a bus at the end terminal: no bus is reused, so
    no late return delays a dispatch. Boarding only (nobody alights before the end terminal), 2 s a
    rider, Poisson arrivals every second at every stop but the last (whose riders only get off).
    As the testbed ships it (``noise``), each link's run time is drawn per bus from N(50 s, 5 s)
    (``traffic.link_time_cv = 0.1``) and each rider's boarding time from N(2 s, 0.5 s), rounded to
    the second (1, 2 or 3 s: :data:`TESTBED_BOARD_TIME`); without it every link takes 50 s and
    every boarding 2 s. The measures cover the trips dispatched from 3000 s to 9000 s (for runs shorter than 9000 s:
    from a quarter to five eighths of the run). See docs/strategies.md, "The corridor".
    """
    if isinstance(stops, bool) or not isinstance(stops, int) or stops < 2:
        raise ScenarioError(f"corridor: `stops` must be at least 2, got {stops!r}")
    route = [{"name": "Depot", "position_m": 0.0, "dwell_s": 0}]
    # the scheduled dwell is the expected boarding of one headway: 4/min * 300 s * 2 s = 40 s
    route += [{"name": f"Stop {m}", "position_m": 1000.0 * m, "dwell_s": 40 if m < stops else 0}
              for m in range(1, stops + 1)]
    span = int(round(hours * 3600))
    window = (3000, 9000) if span >= 9000 else (span // 4, span * 5 // 8)
    return {
        "name": "corridor-35" if (stops, span) == (35, 14400) else f"corridor-{stops}",
        "description": (
            f"The EXACT testbed's corridor: {stops} stops 1 km apart, 50 s links, a dispatch every 300 s, "
            f"Poisson 4 riders a minute at stops 1-{stops - 1}, 2 s a boarding, nobody alights, "
            f"{hours:g} h, warm start" + (", link times N(50, 5) s and boarding times N(2, 0.5) s." if noise
                                         else ", no link or boarding noise.")
        ),
        # one speed step of 20 m/s: a bus runs 1 km in 50 s and enters the zone without braking; with
        # link noise the zone is 50 m long, so a step of up to 50 m/s (a 20 s link, 6 sd short) fits it
        "route": {"loop_length_m": 1000.0 * (stops + 1), "zone_half_width_m": 25.0 if noise else 10.0,
                  "stops": route},
        "speed": {"level_step": 1.0, "max_level": 2.0},
        "traffic": {"factor_mps": 20.0, "distribution": "fixed", "link_time_cv": 0.1 if noise else 0.0},
        # a dispatch every 300 s from 300 s on (the testbed's first bus leaves one headway after 0 s)
        "timetable": {"nominal_speed_mps": 20.0, "buses": max(1, span // 300), "headway_s": 300.0,
                      "start_s": 300, "service_span_s": span},
        "demand": {"kind": "poisson", "period_s": 1, "rate_per_h": 240.0,
                   "stop_scale": [0.0] + [1.0] * (stops - 1) + [0.0]},
        "alighting": {"values": [0], "cdf": [1.0]},
        # capacity and the hold cap are bounds that never bind (a bus carries at most a few thousand,
        # a hold never lasts a day); each is the largest a scenario may hold (safestop.model.scenario)
        "boarding": {"alight_rate_pps": 0.5, "capacity": 10_000,
                     **({"board_time_s": TESTBED_BOARD_TIME} if noise else {"board_rate_pps": 0.5})},
        "operations": {"mode": "headway", "max_hold_s": 86_400},
        "startup": {"arrivals": "after_virtual_bus", "virtual_hold_s": virtual_hold_s,
                    "warmup_s": window[0], "measure_until_s": window[1]},
    }


def corridor_scenario(stops: int = 35, hours: float = 4.0, virtual_hold_s: float = 0.0,
                      noise: bool = True) -> Scenario:
    """The corridor of :func:`corridor_data` as a scenario."""
    return Scenario.from_dict(corridor_data(stops, hours, virtual_hold_s, noise), source="corridor")


def _corridor_35() -> dict[str, object]:
    return corridor_data()


BUILTIN_SCENARIOS: dict[str, Callable[[], dict[str, object]]] = {
    "bellaire": _bellaire,
    "bellaire-4bus": _bellaire_4bus,
    "bellaire-peak": _bellaire_peak,
    "bellaire-od": _bellaire_od,
    "corridor-35": _corridor_35,
}


def builtin_scenario(name: str) -> Scenario:
    """A fresh copy of the built-in scenario ``name``."""
    try:
        factory = BUILTIN_SCENARIOS[name]
    except KeyError:
        raise ScenarioError(f"unknown built-in scenario {name!r}; known: {', '.join(BUILTIN_SCENARIOS)}") from None
    return Scenario.from_dict(factory(), source=name)


def load_scenario(name_or_path: str) -> Scenario:
    """A built-in scenario by name, or a TOML file by path."""
    if name_or_path in BUILTIN_SCENARIOS:
        return builtin_scenario(name_or_path)
    path = Path(name_or_path)
    if not path.exists():
        names = ", ".join(sorted(BUILTIN_SCENARIOS))
        shown = name_or_path if len(name_or_path) <= 200 else name_or_path[:200] + "..."
        raise ScenarioError(f"scenario {shown!r} is neither a built-in ({names}) nor an existing file")
    from safestop.io import read_input_file

    return Scenario.from_toml(read_input_file(path, ScenarioError), source=str(path))
