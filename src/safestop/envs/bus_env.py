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

from typing import Any, Literal, Unpack

import gymnasium as gym
import numpy as np
from gymnasium.error import ResetNeeded
from gymnasium.wrappers import FlattenObservation

from safestop.envs._bridge import PlantView
from safestop.envs.episode import Episode, EpisodeConfig, EpisodeSettings
from safestop.envs.observation import (
    VALUE_SLICES,
    action_mask,
    action_space,
    check_action,
    observation_space,
    observe,
)
from safestop.envs.render import check_render_mode
from safestop.errors import FieldError
from safestop.model.randomness import check_seed
from safestop.model.scenario import Scenario
from safestop.plants.builtin import Plant
from safestop.sim.results import RunResult

__all__ = ["BusSpeedEnv", "EpisodeSeeds", "FastFlattenObservation", "episode_seed", "make_flat"]

RewardKind = Literal["total", "bus"]
StepInfo = Literal["full", "mask", "none"]


def episode_seed(root: int, episode: int) -> int:
    """The run seed of the ``episode``-th episode (from 0) after ``reset(seed=root)``.

    Episode 0 runs ``root`` itself, so ``reset(seed=s)`` gives the passengers of ``simulate --seed s``.
    Episode ``k > 0`` runs a 63-bit seed drawn from child ``k`` of ``SeedSequence(root)``, an
    independent stream: not ``root + k``, which is the first episode of the env a Gymnasium vector
    env seeds with ``root + k``. So no two envs of a vector seeded ``s, s + 1, ...`` ever run the
    same passengers.
    """
    if episode == 0:
        return root
    words = np.random.SeedSequence(root, spawn_key=(episode,)).generate_state(2, np.uint32)
    return (int(words[1]) << 31) | (int(words[0]) >> 1)


class EpisodeSeeds:
    """The seeds of an env's episodes: ``reset(seed=s)`` starts a stream, ``reset()`` takes its next seed."""

    def __init__(self) -> None:
        self.root: int | None = None
        self.episode = 0

    def next(self, env: gym.Env[Any, Any] | Any, seed: int | None) -> int:
        """The run seed of the episode a ``reset(seed=seed)`` starts.

        With a seed, episode 0 of a new stream; without, the stream's next episode (the very first
        ``reset()`` without a seed roots the stream on a seed drawn from the env's ``np_random``).
        """
        if seed is not None:
            self.root, self.episode = check_seed(seed), 0
        elif self.root is None:
            self.root, self.episode = int(env.np_random.integers(0, 2**31 - 1)), 0
        else:
            self.episode += 1
        return episode_seed(self.root, self.episode)


class BusSpeedEnv(gym.Env[dict[str, Any], np.int64]):
    """One bus of a safestop scenario as a Gymnasium environment (see the module docstring)."""

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        scenario: Scenario | str = "bellaire",
        *,
        bus: int = 0,
        reward: RewardKind = "total",
        plant_info: bool = False,
        render_mode: str | None = None,
        step_info: StepInfo = "full",
        **settings: Unpack[EpisodeSettings],
    ) -> None:
        self.render_mode = check_render_mode(render_mode)
        self.config = EpisodeConfig(scenario, **settings)
        # The plant view is for agents that decide on the whole state (the DP, the holding rules,
        # PolicyAgent); off by default, so that a vector env's workers send back small infos.
        self.plant_info = bool(plant_info)
        if step_info not in ("full", "mask", "none"):
            raise FieldError("step_info", f"must be 'full', 'mask' or 'none', got {step_info!r}")
        # "mask": a step's info is the action mask alone; "none": an empty one (the mask stays one
        # action_masks() call away). A vector env pickles every info through its pipes and merges
        # every key of every env every step in the main process, which costs more than the step itself.
        self.step_info = step_info
        if reward not in ("total", "bus"):
            raise FieldError("reward", f"must be 'total' or 'bus', got {reward!r}")
        n_buses = self.config.scenario.timetable.buses
        if isinstance(bus, bool) or not isinstance(bus, int) or not 0 <= bus < n_buses:
            raise FieldError("bus", f"must be a bus index from 0 to {n_buses - 1}, got {bus!r}")
        self.bus = bus
        self.reward_kind = reward
        self._plant = self.config.make_plant()
        self.model = self._plant.model
        self.observation_space = observation_space(self.model, self.config.duration_s)
        self.action_space = action_space()
        self._episode: Episode | None = None
        self._seeds = EpisodeSeeds()
        self._finished = False

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        """Start a run on ``seed`` (see :func:`next_seed`); ``options`` are accepted and unused."""
        if seed is not None:
            check_seed(seed)  # safestop's one-line error before Gymnasium's own check
        super().reset(seed=seed)
        run_seed = self._seeds.next(self, seed)
        self._episode = Episode(self.config, self._plant, self.config.make_background(), (self.bus,), run_seed)
        self.model = self._episode.model
        self._finished = False
        state = self._episode.state
        info = {"t_s": 0, "seed": run_seed, "bus": self.bus, "action_mask": action_mask(self.model, state, self.bus)}
        if self.plant_info:
            info["plant"] = PlantView(self.model, state)
        return observe(self.model, state, self.bus), info

    def step(self, action: object) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        """Apply the speed change ``action`` for one second (see :mod:`safestop.envs.observation`)."""
        ep = self._episode
        if ep is None or self._finished:
            raise ResetNeeded("call reset() before step()" if ep is None else "the episode is over: call reset()")
        h = self.bus
        act = check_action(action)
        levels, applied, projected = ep.levels({h: act})
        full = self.step_info == "full"
        # the terms of J only where the info reports them or the reward is the bus's own terms
        queue, position, speed = ep.cost_terms(levels) if full or self.reward_kind == "bus" else (0.0, [], [])
        cost = ep.advance(levels)
        reward = -cost if self.reward_kind == "total" else -(queue + position[h] + speed[h])
        terminated = ep.done(h)
        truncated = not terminated and ep.over
        self._finished = terminated or truncated
        state = ep.state
        if not full:
            lean = {"action_mask": action_mask(self.model, state, h)} if self.step_info == "mask" else {}
            return observe(self.model, state, h), float(reward), terminated, truncated, lean
        info = {
            "t_s": ep.t_s,
            "bus": h,
            "action_mask": action_mask(self.model, state, h),
            "action_applied": applied[h],
            "action_projected": projected[h],
            "level": levels[h],
            "cost": {"queue": queue, "position": sum(position), "speed": sum(speed), "total": cost,
                     "bus_position": position[h], "bus_speed": speed[h]},
        }
        if self.plant_info:
            info["plant"] = PlantView(self.model, state)
        return observe(self.model, state, h), float(reward), terminated, truncated, info

    @property
    def plant(self) -> Plant:
        """The plant the episodes run on (SUMO's writes its own files with ``export``)."""
        return self._plant

    def action_masks(self) -> np.ndarray:
        """The current action mask as booleans (the method sb3-contrib's MaskablePPO calls)."""
        if self._episode is None:
            raise ResetNeeded("call reset() before action_masks()")
        if self._finished:
            raise ResetNeeded("the episode is over, no action is left to mask: call reset()")
        return action_mask(self.model, self._episode.state, self.bus).astype(bool)

    def result(self, policy: dict[str, Any] | None = None) -> RunResult:
        """The episode's tables and summary, as ``simulate`` would give them (``policy``: its description)."""
        if self._episode is None:
            raise ResetNeeded("call reset() and run an episode before result()")
        return self._episode.result(policy)

    def render(self) -> np.ndarray | None:
        """``rgb_array``: the time-space diagram of the episode so far (every bus's loop position by second)."""
        if self.render_mode is None:
            return None
        if self._episode is None:
            raise ResetNeeded("call reset() before render()")
        from safestop.envs.render import time_space_rgb

        return time_space_rgb(self._episode, self.bus)

    def close(self) -> None:
        self._plant.close()
        super().close()


class FastFlattenObservation(FlattenObservation):
    """Gymnasium's ``FlattenObservation`` of the ``Dict`` observation, computed directly.

    The same space and the same numbers as ``gymnasium.spaces.flatten`` (a test checks it), in the
    ``Dict``'s key order, the ``Discrete`` entries one-hot: but one preallocated array filled by one
    indexed copy of the array :func:`~safestop.envs.observation.observe` computes (its ``Box``
    entries are slices of it, :data:`~safestop.envs.observation.VALUE_SLICES`), instead of Gymnasium's
    generic flatten, which costs more than the env's step itself. A ``Dict`` whose entries are not
    those slices (one a wrapper rebuilt) is flattened entry by entry, to the same numbers.
    """

    def __init__(self, env: gym.Env[Any, Any]) -> None:
        super().__init__(env)
        dict_space = env.observation_space
        assert isinstance(dict_space, gym.spaces.Dict)
        self._layout: list[tuple[str, int, int, int | None]] = []  # key, offset, size, Discrete start
        offset = 0
        for key, sub in dict_space.spaces.items():
            if isinstance(sub, gym.spaces.Discrete):
                self._layout.append((key, offset, int(sub.n), int(sub.start)))
                offset += int(sub.n)
            else:
                assert sub.shape is not None
                size = int(np.prod(sub.shape))
                self._layout.append((key, offset, size, None))
                offset += size
        self._size = offset
        self._one_hot = [(key, offset - start) for key, offset, _, start in self._layout if start is not None]
        # the flat position of each value of observe()'s array, in that array's order
        where = {key: offset for key, offset, _, start in self._layout if start is None}
        sizes = {key: size for key, _, size, start in self._layout if start is None}
        self._values_size = sum(sizes.values())
        self._box_keys = [key for key, _, _ in VALUE_SLICES]
        self._targets = np.concatenate([np.arange(where[key], where[key] + sizes[key]) for key in self._box_keys])

    def observation(self, observation: dict[str, Any]) -> np.ndarray:
        out = np.zeros(self._size, self.observation_space.dtype)
        values = observation[self._box_keys[0]].base
        if (isinstance(values, np.ndarray) and values.shape == (self._values_size,)
                and all(observation[key].base is values for key in self._box_keys)):
            out[self._targets] = values
        else:
            for key, offset, size, start in self._layout:
                if start is None:
                    out[offset:offset + size] = observation[key]
        for key, at in self._one_hot:
            out[at + int(observation[key])] = 1
        return out


def make_flat(**kwargs: Any) -> FlattenObservation:
    """``BusSpeedEnv(**kwargs)`` with the observation flattened into one ``Box`` (Gymnasium's layout)."""
    return FastFlattenObservation(BusSpeedEnv(**kwargs))
