"""Wrappers for learning agents: a fixed observation scaling and the action mask in the observation.

- :class:`ScaleObservation`: every entry of the flat observation (``safestop/BusSpeedFlat-v0``)
  divided by a scale the scenario fixes (the loop length for positions, the round trip for times,
  the capacity for riders, the top traffic factor for the traffic): the numbers are of order one
  whatever the route, and, unlike a running normalisation (Stable-Baselines3's ``VecNormalize``,
  Gymnasium's ``NormalizeObservation``), the same in training and evaluation with nothing to save.
- :class:`MaskObservation`: the action mask (``info["action_mask"]``) appended to the flat
  observation, for agents that learn which actions the rules allow; ``action_masks()`` is passed
  through for sb3-contrib's ``MaskablePPO``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from safestop.envs.bus_env import BusSpeedEnv, FastFlattenObservation

__all__ = ["MaskObservation", "ScaleObservation", "observation_scales"]


def observation_scales(env: BusSpeedEnv) -> dict[str, float]:
    """The scale of each ``Box`` entry of the ``Dict`` observation (the ``Discrete`` ones are one-hot)."""
    model = env.model
    loop = float(model.loop_m)
    trip = float(env.config.scenario.round_trip_s)
    span = float(env.config.duration_s)
    return {
        "loop_position_m": loop, "distance_to_zone_m": loop, "lag_m": loop, "schedule_s": trip, "dwell_s": trip,
        "to_alight": float(model.capacity), "onboard": float(model.capacity),
        "traffic_mps": float(model.scenario.max_traffic_mps), "queues": float(model.capacity), "time_s": span,
    }


class ScaleObservation(gym.ObservationWrapper[np.ndarray, Any, np.ndarray]):
    """The flat observation of a :class:`~safestop.envs.BusSpeedEnv`, each entry over its fixed scale."""

    def __init__(self, env: gym.Env[Any, Any]) -> None:
        flat = env if isinstance(env, FastFlattenObservation) else FastFlattenObservation(env)
        super().__init__(flat)
        inner = flat.unwrapped
        assert isinstance(inner, BusSpeedEnv)
        scales = observation_scales(inner)
        assert flat.observation_space.shape is not None
        divisor = np.ones(flat.observation_space.shape, np.float64)
        for key, offset, size, start in flat._layout:
            if start is None:
                divisor[offset:offset + size] = scales[key]
        self._divisor = divisor
        box = flat.observation_space
        assert isinstance(box, spaces.Box)
        self.observation_space = spaces.Box(box.low / divisor, box.high / divisor, box.shape, box.dtype)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        scaled: np.ndarray = (observation / self._divisor).astype(self.observation_space.dtype, copy=False)
        return scaled

    def action_masks(self) -> np.ndarray:
        return self.env.unwrapped.action_masks()  # type: ignore[attr-defined, no-any-return]  # a BusSpeedEnv inside


class MaskObservation(gym.Wrapper[np.ndarray, Any, np.ndarray, Any]):
    """A flat observation with the three-action mask appended (1 where the rules allow the action)."""

    def __init__(self, env: gym.Env[Any, Any]) -> None:
        if isinstance(env.observation_space, spaces.Dict):
            env = FastFlattenObservation(env)
        super().__init__(env)
        box = env.observation_space
        assert isinstance(box, spaces.Box) and len(box.shape) == 1
        self.observation_space = spaces.Box(np.concatenate([box.low, np.zeros(3)]),
                                            np.concatenate([box.high, np.ones(3)]), (box.shape[0] + 3,), box.dtype)

    def _with_mask(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        return np.concatenate([obs, info["action_mask"].astype(obs.dtype)])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[
            np.ndarray, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        return self._with_mask(obs, info), info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._with_mask(obs, info), float(reward), terminated, truncated, info

    def action_masks(self) -> np.ndarray:
        return self.env.unwrapped.action_masks()  # type: ignore[attr-defined, no-any-return]  # a BusSpeedEnv inside
