"""Every use the environments make of the plant's and the simulator's internals, in one place.

The environments drive a plant second by second from outside, where ``simulate`` drives it from
its own loop. To give the same tables they record through the simulator's own recorder, in the
same order as ``simulate`` (the decision is recorded before the step, the step's cost and events
after it). These few functions are the whole contact surface with ``safestop.model.plant`` and
``safestop.sim.simulator`` beyond the public ``Plant`` protocol, so that a change of those contracts
is adapted here and nowhere else.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from safestop.model.events import Event
from safestop.model.plant import DWELL, GARAGE, MOVE, BusState, PlantModel, PlantState
from safestop.model.scenario import Scenario
from safestop.plants.builtin import Plant
from safestop.sim.results import RunResult
from safestop.sim.simulator import _Recorder

__all__ = [
    "PlantView",
    "Recording",
    "bus_done",
    "cost_terms",
    "current_level",
    "make_env_plant",
]

class PlantView:
    """The plant's model and live state, for agents that decide on the state (the DP, the baselines).

    The state is the live object the plant steps: read it, never change it. Two views are equal when
    their states are (Gymnasium's checker compares the infos of two runs of one seed). A copy, deep
    or not, is the view itself: vectorised envs (Stable-Baselines3's ``DummyVecEnv``) deep-copy every
    info each step, and copying the model's timetable tables every second would cost more than the
    step itself.
    """

    __slots__ = ("model", "state")

    def __init__(self, model: PlantModel, state: PlantState) -> None:
        self.model = model
        self.state = state

    def __eq__(self, other: object) -> bool:
        return isinstance(other, PlantView) and self.state.key() == other.state.key()

    __hash__ = None  # type: ignore[assignment]  # equal by value and mutable: unhashable, as Python's own rule

    def __copy__(self) -> PlantView:
        return self

    def __deepcopy__(self, memo: dict[int, object]) -> PlantView:
        return self


def make_env_plant(backend: str, scenario: Scenario, traffic: str | None) -> Plant:
    """A fresh plant of ``backend`` on ``scenario`` (its model sizes its tables for any horizon and run length)."""
    from safestop.plants.backends import make_plant

    return make_plant(backend, scenario, traffic=traffic)


def current_level(bus: BusState) -> int:
    """The level the bus runs at now: its speed level index moving, 0 dwelling or in the garage."""
    return bus.level if bus.mode == MOVE else 0


def bus_done(model: PlantModel, bus: BusState) -> bool:
    """Whether the bus has no trip left: parked at the depot after its last one, or never in service."""
    if bus.mode == GARAGE:
        return model.service_start[bus.index] is None
    return bus.mode == DWELL and bus.stop == 0 and model.schedule_of(bus) is None


def cost_terms(model: PlantModel, state: PlantState, levels: Sequence[int]) -> tuple[float, list[float], list[float]]:
    """The terms of J at ``state.t_s``: the queue term, and per bus its position and speed terms.

    The same arithmetic as :meth:`PlantModel.step_cost` term by term (a test checks that the terms
    add up to it every second); the plant's total stays the reward, these only explain it.
    """
    queue = model.a1 * sum(state.queues)
    t, a2, a3, speed_cost = state.t_s, model.a2, model.a3, model.speed_cost
    position = [0.0] * len(state.buses)
    speed = [0.0] * len(state.buses)
    for bus, level in zip(state.buses, levels, strict=True):
        if bus.mode == GARAGE:
            continue
        position[bus.index] = a2 * (model.desired_position(bus.index, t) - bus.position_m)
        if not (bus.mode == DWELL and bus.stop == 0):
            speed[bus.index] = a3 * speed_cost[level]
    return queue, position, speed


class Recording:
    """The simulator's recorder, fed one second at a time as ``simulate`` feeds it."""

    def __init__(self, model: PlantModel, duration_s: int, initial: PlantState) -> None:
        self._model = model
        self._recorder = _Recorder(model, duration_s, initial)
        self._result: RunResult | None = None

    def decision(self, state: PlantState, levels: list[int], decision_ms: float) -> None:
        """Record the state at the start of the second and the levels chosen (before the step)."""
        self._recorder.record(state, levels, decision_ms)

    def outcome(self, t_s: int, cost: float, events: list[Event], state: PlantState) -> None:
        """Record the step's cost and events (after the step)."""
        self._recorder.cost[t_s] = cost
        self._recorder.events(events, state)

    def positions_so_far(self) -> tuple[list[int], list[int], list[float]]:
        """The recorded seconds, buses and positions (m, not wrapped) of the trajectory so far."""
        traj = self._recorder.traj
        return traj["t_s"], traj["bus"], traj["position_m"]

    def result(self, state: PlantState, seconds: int, policy: dict[str, Any], seed: int, backend: str) -> RunResult:
        """The run's tables and summary over its first ``seconds`` seconds (computed once)."""
        if self._result is None:
            rec = self._recorder
            rec.waiting = rec.waiting[:seconds]
            tables = rec.finish(state, seconds)
            self._result = RunResult.from_tables(self._model, policy, seed, seconds, backend, tables,
                                                 rec.cost[:seconds].copy())
        return self._result
