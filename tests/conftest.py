"""Shared fixtures: the paper's scenario, hand-built variants of it, and scripted passenger processes.

The rule tests drive :func:`safestop.model.plant.advance` second by second with a *scripted* exogenous
process (fixed arrivals, alighting draws and traffic factors) so that every expected number can
be worked out by hand.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterator, Mapping
from typing import Any, TypeVar

import pytest

from safestop.model.builtin import _bellaire
from safestop.model.distributions import CountDistribution
from safestop.model.events import Event
from safestop.model.plant import PlantModel, PlantState, advance
from safestop.model.scenario import Scenario

E = TypeVar("E", bound=Event)


def deep_update(data: dict[str, Any], changes: Mapping[str, Any]) -> dict[str, Any]:
    """``data`` with ``changes`` merged in section by section (a ``None`` value deletes the key)."""
    out = copy.deepcopy(data)
    for key, value in changes.items():
        if value is None:
            out.pop(key, None)
        elif isinstance(value, Mapping) and isinstance(out.get(key), dict):
            out[key] = deep_update(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


class ScriptedExogenous:
    """A deterministic passenger and traffic process for hand-worked tests.

    ``arrivals[(stop, t_s)]`` passengers arrive at ``stop`` at ``t_s`` (0 if absent),
    ``alighting[(bus, visit)]`` riders want to alight at the bus's ``visit``-th stop arrival
    (``alight_default`` if absent), and the traffic factor of every trip is ``traffic_mps``
    unless ``traffic[(bus, ordinal)]`` says otherwise. With boarding times per rider, bus ``bus``'s
    ``n``-th boarding takes ``board_times[(bus, n)]`` seconds (the distribution's smallest value if
    absent); with an OD table the ``rider``-th boarder at ``stop`` alights at
    ``destinations[(stop, rider)]`` (the row's lowest stop index if absent). Every call is logged.
    """

    def __init__(
        self,
        arrivals: Mapping[tuple[int, int], int] | None = None,
        alighting: Mapping[tuple[int, int], int] | None = None,
        *,
        alight_default: int = 0,
        traffic_mps: float = 5.0,
        traffic: Mapping[tuple[int, int], float] | None = None,
        board_times: Mapping[tuple[int, int], int] | None = None,
        destinations: Mapping[tuple[int, int], int] | None = None,
    ) -> None:
        self._arrivals = dict(arrivals or {})
        self._alighting = dict(alighting or {})
        self._alight_default = alight_default
        self._traffic_mps = traffic_mps
        self._traffic = dict(traffic or {})
        self._board_times = dict(board_times or {})
        self.boarding_calls: list[tuple[int, int, int]] = []
        self.arrival_calls: list[tuple[int, int]] = []
        self.alighting_calls: list[tuple[int, int]] = []
        self.traffic_calls: list[tuple[int, int]] = []
        self._destinations = dict(destinations or {})
        self.destination_calls: list[tuple[int, int]] = []

    def arrivals(self, stop: int, t_s: int) -> int:
        self.arrival_calls.append((stop, t_s))
        return self._arrivals.get((stop, t_s), 0)

    def alighting(self, bus: int, visit: int, dist: CountDistribution | None = None) -> int:
        # scripted: the draw is the script's whatever the rule's distribution
        self.alighting_calls.append((bus, visit))
        return self._alighting.get((bus, visit), self._alight_default)

    def boarding_done(self, bus: int, n: int, elapsed_s: int, dist: CountDistribution) -> bool:
        self.boarding_calls.append((bus, n, elapsed_s))
        return elapsed_s >= self._board_times.get((bus, n), int(dist.values[0]))

    def traffic(self, bus: int, ordinal: int) -> float:
        self.traffic_calls.append((bus, ordinal))
        return self._traffic.get((bus, ordinal), self._traffic_mps)

    def destination(self, stop: int, rider: int, dist: CountDistribution) -> int:
        # scripted: ``destinations[(stop, rider)]``, else the distribution's lowest stop index
        self.destination_calls.append((stop, rider))
        return self._destinations.get((stop, rider), int(dist.values[0]))


def lowest_feasible(model: PlantModel, state: PlantState) -> list[int]:
    """For a moving bus the lowest feasible level; for a dwelling bus depart as soon as allowed."""
    out = []
    for bus in state.buses:
        options = model.feasible_levels(state, bus)
        out.append(1 if options == (0, 1) else min(options))
    return out


def highest_feasible(model: PlantModel, state: PlantState) -> list[int]:
    """Every bus takes its highest feasible level (depart as soon as allowed, drive as fast as allowed)."""
    return [max(model.feasible_levels(state, bus)) for bus in state.buses]


class Driver:
    """Advance a plant second by second, keeping every event and cost."""

    def __init__(self, model: PlantModel, state: PlantState, exo: ScriptedExogenous) -> None:
        self.model, self.state, self.exo = model, state, exo
        self.events: list[Event] = []
        self.costs: list[float] = []

    def step(self, levels: list[int]) -> list[Event]:
        """One second with ``levels``; return that second's events."""
        events: list[Event] = []
        self.costs.append(advance(self.model, self.state, levels, self.exo, events))
        self.events += events
        return events

    def run(self, seconds: int, choose: Callable[[PlantModel, PlantState], list[int]] | None = None) -> None:
        """``seconds`` seconds, each bus taking ``choose``'s levels (default: the only or lowest feasible)."""
        for _ in range(seconds):
            self.step((choose or lowest_feasible)(self.model, self.state))

    def run_until(self, condition: Callable[[PlantState], bool], limit_s: int = 5000,
                  choose: Callable[[PlantModel, PlantState], list[int]] | None = None) -> None:
        """Step until ``condition(state)`` holds (at most ``limit_s`` seconds)."""
        for _ in range(limit_s):
            if condition(self.state):
                return
            self.run(1, choose)
        raise AssertionError(f"condition not reached within {limit_s} s")

    def of_kind(self, kind: type[E]) -> list[E]:
        """The events of one kind (an event class of :mod:`safestop.model.events`), in order."""
        return [ev for ev in self.events if isinstance(ev, kind)]

    lowest = staticmethod(lowest_feasible)
    highest = staticmethod(highest_feasible)


@pytest.fixture
def bellaire_data() -> dict[str, Any]:
    """A fresh, editable copy of the paper's scenario as a plain mapping."""
    return _bellaire()


@pytest.fixture
def bellaire() -> Scenario:
    """The paper's scenario."""
    return Scenario.from_dict(_bellaire())


@pytest.fixture
def scripted() -> type[ScriptedExogenous]:
    """The scripted exogenous process (call it with the arrivals, alighting draws and traffic)."""
    return ScriptedExogenous


@pytest.fixture
def driver() -> type[Driver]:
    """The second-by-second driver: ``driver(model, state, exo)``."""
    return Driver


@pytest.fixture
def make_scenario() -> Callable[..., Scenario]:
    """Build a variant of ``bellaire``: ``make_scenario(boarding={"capacity": 3}, ...)``."""

    def build(**changes: Any) -> Scenario:
        return Scenario.from_dict(deep_update(_bellaire(), changes), source="test")

    return build


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--run-slow", action="store_true", default=False,
                     help="also run the cases marked slow (make test-all); make test leaves them out")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Leave the cases marked ``slow`` out of ``make test`` unless ``--run-slow`` (``make test-all``)."""
    if config.getoption("--run-slow"):
        return
    slow = [item for item in items if item.get_closest_marker("slow") is not None]
    if slow:
        config.hook.pytest_deselected(items=slow)
        items[:] = [item for item in items if item.get_closest_marker("slow") is None]


def pytest_configure(config: pytest.Config) -> None:
    """Compile the controller's Numba kernels once, before any test or worker process starts.

    The kernels are cached on disk (``njit(cache=True)``); on a fresh clone the cache is empty, and
    every process that starts before it is written (``make test``'s workers, the commands the tests
    start, their pools) would compile the same kernels again. One short run of the program at 5 s and
    over the whole trip writes the cache; every later process loads it.
    """
    if hasattr(config, "workerinput") or config.option.collectonly:
        return
    from safestop import BuiltinPlant, builtin_scenario, make_policy, simulate

    for horizon in (5, "trip"):
        simulate(make_policy("lookahead", horizon_s=horizon), BuiltinPlant(builtin_scenario("bellaire")),
                 seed=0, duration_s=120, record_timing=False)


@pytest.fixture
def quiet_space_bounds() -> Iterator[None]:
    """Silence the env checkers' warnings about what the spaces mean to be (docs/rl.md).

    The unbounded Box entries (lag, queues, schedule) and a hold in seconds, which is neither
    symmetric nor normalised, are intended.
    """
    import warnings

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*infinity.*")
        warnings.filterwarnings("ignore", message=".*different from the unwrapped version.*")
        warnings.filterwarnings("ignore", message=".*symmetric and normalized space.*")
        yield
