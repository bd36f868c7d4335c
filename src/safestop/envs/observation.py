"""What one bus sees and what it may do: the observation and action spaces of the environments.

Action (``Discrete(3)``): the speed change of the next second, ``0`` = ``-lam``, ``1`` = keep,
``2`` = ``+lam``. The level asked for is the bus's current level (0 while it dwells) plus
``action - 1``. So one space carries every decision the rules leave to a policy: between stops the
speed, at a stop the release (``2`` leaves at ``lam``, ``1`` stays, which is the choice headway mode
gives; in schedule mode the rules leave exactly one), and on entering a stop's zone the stop itself
(``0`` from ``lam`` to 0, the only action allowed there). ``action_mask`` marks the actions whose level
the plant accepts (:meth:`PlantModel.feasible_levels`).

Observation (a ``Dict``, every entry about the bus itself except the queues and the clock):

``mode``
    0 in the garage (not yet in service), 1 dwelling at a stop, 2 moving, 3 done (its last trip over).
``level``
    the speed level index ``i`` (the bus moves at ``i * lam`` of the traffic speed), 0 while dwelling.
``stop``
    the stop it dwells at or is heading to (0 is the depot).
``loop_position_m``
    position on the loop, ``P mod L``.
``distance_to_zone_m``
    to the start of the zone of the stop it is heading to (0 while dwelling, at most 0 inside it).
``lag_m``
    ``pd(t) - P``, metres behind the timetable (negative: ahead), the quantity of J's ``a2`` term.
``schedule_s``
    seconds from now to the scheduled arrival at and departure from ``stop`` (0, 0 with no trip left).
``dwell_s``
    seconds dwelled at the current stop (0 while moving).
``to_alight``, ``onboard``
    riders still to alight here, riders on board.
``traffic_mps``
    the traffic factor of the current trip (on SUMO: the online estimate the controller also uses).
``queues``
    passengers waiting at every stop, in stop order (SPEC: a policy observes every stop's queue).
``time_s``
    seconds since the start of the run.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from safestop.envs._bridge import bus_done, current_level
from safestop.errors import InfeasibleActionError, SafestopError
from safestop.model.plant import DWELL, GARAGE, MOVE, PlantModel, PlantState

__all__ = [
    "DECREASE",
    "INCREASE",
    "KEEP",
    "VALUE_SLICES",
    "InvalidActionError",
    "action_mask",
    "action_space",
    "check_action",
    "level_for",
    "level_to_action",
    "observation_space",
    "observe",
]

# Where each Box entry stands in the one array observe() computes (start, end; the queues: the rest)
VALUE_SLICES: tuple[tuple[str, int, int | None], ...] = (
    ("loop_position_m", 0, 1), ("distance_to_zone_m", 1, 2), ("lag_m", 2, 3), ("schedule_s", 3, 5),
    ("dwell_s", 5, 6), ("to_alight", 6, 7), ("onboard", 7, 8), ("traffic_mps", 8, 9), ("time_s", 9, 10),
    ("queues", 10, None),
)
DECREASE, KEEP, INCREASE = 0, 1, 2
MODE_DONE = 3
_F32 = np.float32


class InvalidActionError(SafestopError, ValueError):
    """An action outside the action space (not 0, 1 or 2, not an integer, or of the wrong shape)."""


def action_space() -> spaces.Discrete:
    """The speed change: 0 = ``-lam``, 1 = keep, 2 = ``+lam``."""
    return spaces.Discrete(3)


def observation_space(model: PlantModel, duration_s: int) -> spaces.Dict:
    """The observation of one bus of ``model`` in runs of ``duration_s`` seconds."""
    loop, cap = model.loop_m, float(model.capacity)
    inf = np.inf

    def box(low: float, high: float, n: int = 1) -> spaces.Box:
        return spaces.Box(low, high, (n,), _F32)

    return spaces.Dict({
        "mode": spaces.Discrete(4),
        "level": spaces.Discrete(model.n_levels + 1),
        "stop": spaces.Discrete(model.n_stops),
        "loop_position_m": box(0.0, loop),
        "distance_to_zone_m": box(-loop, loop),
        "lag_m": box(-inf, inf),
        "schedule_s": box(-inf, inf, 2),
        "dwell_s": box(0.0, inf),
        "to_alight": box(0.0, cap),
        "onboard": box(0.0, cap),
        "traffic_mps": box(0.0, model.scenario.max_traffic_mps),
        "queues": box(0.0, inf, model.n_stops),
        "time_s": box(0.0, float(duration_s)),
    })


def observe(model: PlantModel, state: PlantState, index: int) -> dict[str, Any]:
    """The observation of bus ``index`` in ``state`` (see the module docstring)."""
    bus = state.buses[index]
    t = state.t_s
    mode = bus.mode
    if mode == GARAGE:
        sched = model.timetable.scheduled(index, 0, 0)
    else:
        sched = model.schedule_of(bus)
    if bus_done(model, bus):
        mode, sched = MODE_DONE, None
    moving, dwelling = bus.mode == MOVE, bus.mode == DWELL
    arr_s, dep_s = (0.0, 0.0) if sched is None else (sched[0] - t, sched[1] - t)
    # One float32 array for every Box entry (laid out as VALUE_SLICES), handed out as slices: one allocation
    # instead of eleven (the observation is most of an env step's own cost), and the flat env copies
    # it in one go. The slices are views: copy before changing one.
    values = np.array([
        bus.position_m % model.loop_m,
        model.zone_start(bus) - bus.position_m if moving else 0.0,
        model.desired_position(index, t) - bus.position_m if bus.mode != GARAGE else 0.0,
        arr_s, dep_s,
        t - bus.arrival_s if dwelling else 0.0,
        bus.to_alight, bus.onboard, bus.traffic_mps, t, *state.queues,
    ], _F32)
    obs: dict[str, Any] = {"mode": mode, "level": bus.level if moving else 0, "stop": bus.stop}
    for key, start, end in VALUE_SLICES:
        obs[key] = values[start:end]
    return obs


def action_mask(model: PlantModel, state: PlantState, index: int) -> np.ndarray:
    """``int8`` mask of the three actions: 1 where the plant accepts the level the action asks for."""
    bus = state.buses[index]
    base = current_level(bus) - 1
    feasible = model.feasible_levels(state, bus)
    return np.array([base + a in feasible for a in (DECREASE, KEEP, INCREASE)], np.int8)


def check_action(action: object, who: str = "action") -> int:
    """The action as an int, or :class:`InvalidActionError` saying what is wrong with it."""
    if isinstance(action, np.ndarray):
        if action.shape != ():
            raise InvalidActionError(
                f"{who} must be a single integer 0, 1 or 2 (Discrete(3)), got an array of shape {action.shape}")
        action = action[()]
    if isinstance(action, bool | np.bool_) or not isinstance(action, int | np.integer):
        raise InvalidActionError(f"{who} must be an integer 0, 1 or 2 (Discrete(3)), got {action!r}")
    value = int(action)
    if not 0 <= value <= 2:
        raise InvalidActionError(
            f"{who} must be 0 (slow down by lam), 1 (keep the level) or 2 (speed up by lam), got {value}")
    return value


def level_for(model: PlantModel, state: PlantState, index: int, action: int, project: bool) -> tuple[int, bool]:
    """The level ``action`` asks of bus ``index`` and whether it was projected onto a feasible one.

    With ``project`` an action the plant would refuse becomes the feasible level nearest the one it
    asks for (the lower of two equally near); without, it raises :class:`InfeasibleActionError`.
    """
    bus = state.buses[index]
    level = current_level(bus) + action - 1
    feasible = model.feasible_levels(state, bus)
    if level in feasible:
        return level, False
    if not project:
        allowed = [a for a in (DECREASE, KEEP, INCREASE) if current_level(bus) + a - 1 in feasible]
        raise InfeasibleActionError(
            f"bus {index} at t={state.t_s} s: action {action} asks for level {level}, which the rules forbid; "
            f"allowed actions {allowed} (see info['action_mask'])")
    return min(feasible, key=lambda f: (abs(f - level), f)), True


def level_to_action(state: PlantState, index: int, level: int) -> int:
    """The action that asks for ``level`` (a level a policy chose, so one step from the current one)."""
    action = level - current_level(state.buses[index]) + 1
    if not 0 <= action <= 2:
        raise InfeasibleActionError(f"bus {index} at t={state.t_s} s: level {level} is more than one step away")
    return action
