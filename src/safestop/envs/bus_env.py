"""``safestop/BusSpeed-v0``: one bus, one agent step a second, scored on the paper's cost J.

The agent drives one bus (``bus``, default 0); any other bus of the scenario is driven by the
``background`` policy (default the timetable follower), so a multi-bus scenario is "one controlled
bus among scheduled ones". Spaces: :mod:`safestop.envs.observation`. Reward: ``-J_k``, SPEC.md's
stage cost with the scenario's weights (``reward="total"``), or only the queue term and the bus's
own terms (``reward="bus"``, the objective the look-ahead DP minimises for that bus); the terms are
in ``info["cost"]``. An episode is one run on one seed: ``truncated`` when it reaches
``duration_s`` (the run's length, a limit outside the model), ``terminated`` when the bus has
finished its last trip (nothing is left to decide). See docs/rl.md.
"""

from __future__ import annotations

from typing import Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium.error import ResetNeeded
from gymnasium.wrappers import FlattenObservation

from safestop.envs._bridge import PlantView
from safestop.envs.episode import Episode, EpisodeConfig, InfeasibleMode
from safestop.envs.observation import action_mask, action_space, check_action, observation_space, observe
from safestop.errors import ConfigError
from safestop.model.randomness import check_seed
from safestop.model.scenario import Scenario
from safestop.plants.builtin import Plant
from safestop.policies import Policy
from safestop.sim.results import RunResult

__all__ = ["BusSpeedEnv", "make_flat"]

RewardKind = Literal["total", "bus"]


def next_seed(env: gym.Env[Any, Any] | Any, seed: int | None, previous: int | None) -> int:
    """The run seed of an episode: the one given, else the previous one plus 1, else one from ``np_random``.

    So ``reset(seed=s)`` followed by plain ``reset()`` calls runs seeds ``s, s + 1, ...``: the paired
    seeds ``compare`` uses, and common random numbers against any policy run on them.
    """
    if seed is not None:
        return check_seed(seed)
    if previous is not None:
        return previous + 1
    return int(env.np_random.integers(0, 2**31 - 1))


class BusSpeedEnv(gym.Env[dict[str, Any], np.int64]):
    """One bus of a safestop scenario as a Gymnasium environment (see the module docstring)."""

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        scenario: Scenario | str = "bellaire",
        *,
        bus: int = 0,
        backend: str = "builtin",
        traffic: str | None = None,
        duration_s: int | None = None,
        background: str | Policy = "baseline",
        operating_mode: str | None = None,
        infeasible_action: InfeasibleMode = "project",
        reward: RewardKind = "total",
        record_timing: bool = False,
    ) -> None:
        self.config = EpisodeConfig(scenario, backend=backend, traffic=traffic, duration_s=duration_s,
                                    background=background, operating_mode=operating_mode,
                                    infeasible_action=infeasible_action, record_timing=record_timing)
        if reward not in ("total", "bus"):
            raise ConfigError(f"reward must be 'total' or 'bus', got {reward!r}")
        n_buses = self.config.scenario.timetable.buses
        if isinstance(bus, bool) or not isinstance(bus, int) or not 0 <= bus < n_buses:
            raise ConfigError(f"must be a bus index from 0 to {n_buses - 1}, got {bus!r}", field="bus")
        self.bus = bus
        self.reward_kind = reward
        self._plant = self.config.make_plant()
        self.model = self._plant.model
        self.observation_space = observation_space(self.model, self.config.duration_s)
        self.action_space = action_space()
        self._episode: Episode | None = None
        self._seed: int | None = None
        self._finished = False

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        """Start a run on ``seed`` (see :func:`next_seed`); ``options`` are accepted and unused."""
        if seed is not None:
            check_seed(seed)  # safestop's one-line error before Gymnasium's own check
        super().reset(seed=seed)
        run_seed = next_seed(self, seed, self._seed)
        self._seed = run_seed
        self._episode = Episode(self.config, self._plant, self.config.make_background(), (self.bus,), run_seed)
        self.model = self._episode.model
        self._finished = False
        state = self._episode.state
        info = {"t_s": 0, "seed": run_seed, "bus": self.bus, "action_mask": action_mask(self.model, state, self.bus),
                "plant": PlantView(self.model, state)}
        return observe(self.model, state, self.bus), info

    def step(self, action: object) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        """Apply the speed change ``action`` for one second (see :mod:`safestop.envs.observation`)."""
        ep = self._episode
        if ep is None or self._finished:
            raise ResetNeeded("call reset() before step()" if ep is None else "the episode is over: call reset()")
        h = self.bus
        act = check_action(action)
        levels, applied, projected = ep.levels({h: act})
        cost, (queue, position, speed) = ep.advance(levels)
        reward = -cost if self.reward_kind == "total" else -(queue + position[h] + speed[h])
        terminated = ep.done(h)
        truncated = not terminated and ep.over
        self._finished = terminated or truncated
        state = ep.state
        info = {
            "t_s": ep.t_s,
            "bus": h,
            "action_mask": action_mask(self.model, state, h),
            "action_applied": applied[h],
            "action_projected": projected[h],
            "level": levels[h],
            "cost": {"queue": queue, "position": sum(position), "speed": sum(speed), "total": cost,
                     "bus_position": position[h], "bus_speed": speed[h]},
            "plant": PlantView(self.model, state),
        }
        return observe(self.model, state, h), float(reward), terminated, truncated, info

    @property
    def plant(self) -> Plant:
        """The plant the episodes run on (SUMO's writes its own files with ``export``)."""
        return self._plant

    def action_masks(self) -> np.ndarray:
        """The current action mask as booleans (the method sb3-contrib's MaskablePPO calls)."""
        if self._episode is None:
            raise ResetNeeded("call reset() before action_masks()")
        return action_mask(self.model, self._episode.state, self.bus).astype(bool)

    def result(self, policy: dict[str, Any] | None = None) -> RunResult:
        """The episode's tables and summary, as ``simulate`` would give them (``policy``: its description)."""
        if self._episode is None:
            raise ResetNeeded("call reset() and run an episode before result()")
        return self._episode.result(policy)

    def close(self) -> None:
        self._plant.close()
        super().close()


def make_flat(**kwargs: Any) -> FlattenObservation:
    """``BusSpeedEnv(**kwargs)`` with the observation flattened into one ``Box`` (Gymnasium's wrapper)."""
    return FlattenObservation(BusSpeedEnv(**kwargs))
