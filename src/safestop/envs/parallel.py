"""A PettingZoo ``ParallelEnv``: one agent per bus (``bus_0``, ``bus_1``, ...), all acting every second.

Every agent has the spaces of ``safestop/BusSpeed-v0`` (:mod:`safestop.envs.observation`) and its
info (``action_mask``, the cost terms, the plant view). Reward per bus: by default ``-(a1 sum_m N(m)
+ a2 (pd^h - P^h) + d^h a3 s(u^h))``, the queue term and the bus's own terms of J, which is the
objective the look-ahead DP minimises for that bus (docs/controller.md, "Several buses"); with
``shared_reward=True`` every agent gets ``-J``, the whole fleet's stage cost. An agent is done
(``terminated``) when its bus has finished its last trip, and every agent is ``truncated`` when the
run reaches ``duration_s``; done agents leave ``agents`` as the PettingZoo API says, and an action
still given for one is ignored.
"""

from __future__ import annotations

from typing import Any, Unpack

import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from safestop.envs._bridge import PlantView
from safestop.envs.bus_env import EpisodeSeeds
from safestop.envs.episode import Episode, EpisodeConfig, EpisodeSettings
from safestop.envs.observation import (
    InvalidActionError,
    action_mask,
    action_space,
    check_action,
    observation_space,
    observe,
)
from safestop.envs.render import check_render_mode
from safestop.model.randomness import check_seed
from safestop.model.scenario import Scenario
from safestop.sim.results import RunResult

__all__ = ["BusSpeedParallelEnv", "agent_name"]


def agent_name(bus: int) -> str:
    """The agent of bus ``bus``."""
    return f"bus_{bus}"


class BusSpeedParallelEnv(ParallelEnv[str, dict[str, Any], int]):  # type: ignore[misc]  # PettingZoo has no hints
    """Every bus of a safestop scenario as an agent (see the module docstring)."""

    metadata: dict[str, Any] = {"name": "safestop_bus_speed_v0", "render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        scenario: Scenario | str = "bellaire-4bus",
        *,
        shared_reward: bool = False,
        plant_info: bool = False,
        render_mode: str | None = None,
        **settings: Unpack[EpisodeSettings],
    ) -> None:
        self.render_mode = check_render_mode(render_mode)
        self.config = EpisodeConfig(scenario, **settings)
        self.shared_reward = bool(shared_reward)
        self.plant_info = bool(plant_info)  # info["plant"] for agents that decide on the whole state
        self._plant = self.config.make_plant()
        self.model = self._plant.model
        self.possible_agents = [agent_name(h) for h in range(self.model.n_buses)]
        self._bus = {name: h for h, name in enumerate(self.possible_agents)}
        self.agents: list[str] = []
        self._obs_space = observation_space(self.model, self.config.duration_s)
        self._act_space = action_space()
        flat = spaces.flatten_space(self._obs_space)
        assert isinstance(flat, spaces.Box)
        self.state_space = spaces.Box(np.tile(flat.low, self.model.n_buses), np.tile(flat.high, self.model.n_buses),
                                      dtype=flat.dtype)
        self._episode: Episode | None = None
        self._seeds = EpisodeSeeds()
        self.np_random, _ = seeding.np_random(None)

    def observation_space(self, agent: str) -> spaces.Space[Any]:
        # One space object for every agent and call (PettingZoo's API test asks for the same object).
        return self._obs_space

    def action_space(self, agent: str) -> spaces.Space[Any]:
        return self._act_space

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[
            dict[str, Any], dict[str, dict[str, Any]]]:
        """Start a run (seeds as :class:`safestop.envs.bus_env.EpisodeSeeds`); ``options`` are accepted and unused."""
        if seed is not None:
            check_seed(seed)
            self.np_random, _ = seeding.np_random(seed)
        run_seed = self._seeds.next(self, seed)
        buses = tuple(range(self.model.n_buses))
        self._episode = Episode(self.config, self._plant, self.config.make_background(), buses, run_seed)
        self.model = self._episode.model
        self.agents = [agent_name(h) for h in buses if not self._episode.done(h)]
        state = self._episode.state
        obs = {a: observe(self.model, state, self._bus[a]) for a in self.agents}
        infos = {a: {"t_s": 0, "seed": run_seed, "bus": self._bus[a],
                     "action_mask": action_mask(self.model, state, self._bus[a])} for a in self.agents}
        if self.plant_info:
            view = PlantView(self.model, state)
            for info in infos.values():
                info["plant"] = view
        return obs, infos

    def step(self, actions: dict[str, Any]) -> tuple[
            dict[str, Any], dict[str, float], dict[str, bool], dict[str, bool], dict[str, dict[str, Any]]]:
        """Apply every live agent's speed change for one second."""
        ep = self._episode
        if ep is None or not self.agents:
            raise ResetNeeded("call reset() before step()" if ep is None else "the episode is over: call reset()")
        unknown = sorted(map(str, set(actions) - set(self.possible_agents)))
        if unknown:
            raise InvalidActionError(
                f"no such agent(s): {', '.join(unknown)}; agents are {', '.join(self.possible_agents)}")
        # Actions for agents already done are ignored (their buses keep the one level the rules leave them).
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise InvalidActionError(f"no action for live agent(s) {', '.join(missing)}")
        by_bus = {self._bus[a]: check_action(actions[a], f"action of {a}") for a in self.agents}
        # Buses whose agents are done (their last trip over) keep the one level the rules leave them.
        for h in range(self.model.n_buses):
            by_bus.setdefault(h, 1)
        levels, applied, projected = ep.levels(by_bus)
        queue, position, speed = ep.cost_terms(levels)
        cost = ep.advance(levels)
        state = ep.state
        view = PlantView(self.model, state) if self.plant_info else None
        live = list(self.agents)
        obs, rewards, terms, truncs, infos = {}, {}, {}, {}, {}
        for a in live:
            h = self._bus[a]
            obs[a] = observe(self.model, state, h)
            rewards[a] = float(-cost if self.shared_reward else -(queue + position[h] + speed[h]))
            terms[a] = ep.done(h)
            truncs[a] = not terms[a] and ep.over
            infos[a] = {"t_s": ep.t_s, "bus": h, "action_mask": action_mask(self.model, state, h),
                        "action_applied": applied[h], "action_projected": projected[h], "level": levels[h],
                        "cost": {"queue": queue, "position": sum(position), "speed": sum(speed), "total": cost,
                                 "bus_position": position[h], "bus_speed": speed[h]}}
            if view is not None:
                infos[a]["plant"] = view
        self.agents = [a for a in live if not (terms[a] or truncs[a])]
        return obs, rewards, terms, truncs, infos

    def render(self) -> np.ndarray | None:
        """``rgb_array``: the time-space diagram of the episode so far (every bus, none drawn thicker)."""
        if self.render_mode is None:
            return None
        if self._episode is None:
            raise ResetNeeded("call reset() before render()")
        from safestop.envs.render import time_space_rgb

        return time_space_rgb(self._episode)

    def state(self) -> np.ndarray:
        """The global state: every bus's observation flattened (Gymnasium's layout), one after another.

        Done buses are in it too (their mode is 3), so its shape is ``state_space``'s all episode long.
        """
        ep = self._episode
        if ep is None:
            raise ResetNeeded("call reset() before state()")
        return np.concatenate([spaces.flatten(self._obs_space, observe(self.model, ep.state, h))
                               for h in range(self.model.n_buses)]).astype(self.state_space.dtype)

    def result(self, policy: dict[str, Any] | None = None) -> RunResult:
        """The episode's tables and summary, as ``simulate`` would give them."""
        if self._episode is None:
            raise ResetNeeded("call reset() and run an episode before result()")
        return self._episode.result(policy)

    def close(self) -> None:
        self._plant.close()
