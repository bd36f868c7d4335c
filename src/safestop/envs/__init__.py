"""Reinforcement-learning environments on safestop's plants (needs the ``rl`` extra: gymnasium, pettingzoo).

- ``safestop/BusSpeed-v0`` (:class:`BusSpeedEnv`): one bus, a ``Dict`` observation;
  ``safestop/BusSpeedFlat-v0``: the same with the observation flattened into a ``Box``;
- :class:`BusSpeedParallelEnv` (:mod:`safestop.envs.parallel`): a PettingZoo ``ParallelEnv``, one agent per bus;
- ``safestop/BusHolding-v0`` (:class:`~safestop.envs.holding.BusHoldingEnv`): the hold at each stop
  departure, and its PettingZoo version :class:`~safestop.envs.holding.BusHoldingParallelEnv`;
- :class:`PolicyAgent`: any safestop policy (the timetable follower, the holding strategies, the
  look-ahead DP) as an agent of these environments.

Importing this module registers the environments with Gymnasium. The package also declares them
under the ``gymnasium.envs`` entry-point group, which Gymnasium releases before 1.0 load by
themselves; Gymnasium 1.x no longer loads plugins, so there ``import safestop.envs`` first or write
``gymnasium.make("safestop.envs:safestop/BusSpeed-v0", ...)``. See docs/rl.md.
"""

from __future__ import annotations

from safestop.envs.agents import PolicyAgent, run_episode
from safestop.envs.bus_env import BusSpeedEnv, make_flat
from safestop.envs.observation import InvalidActionError

__all__ = ["ENV_IDS", "BusSpeedEnv", "InvalidActionError", "PolicyAgent", "make_flat", "register_envs", "run_episode"]

ENV_IDS = ("safestop/BusSpeed-v0", "safestop/BusSpeedFlat-v0", "safestop/BusHolding-v0")


def register_envs() -> None:
    """Register ``safestop/BusSpeed-v0``, ``safestop/BusSpeedFlat-v0`` and ``safestop/BusHolding-v0`` (idempotent)."""
    from gymnasium.envs.registration import register, registry

    entries = {"safestop/BusSpeed-v0": "safestop.envs.bus_env:BusSpeedEnv",
               "safestop/BusSpeedFlat-v0": "safestop.envs.bus_env:make_flat",
               "safestop/BusHolding-v0": "safestop.envs.holding:BusHoldingEnv"}
    for env_id, entry in entries.items():
        if env_id not in registry:
            register(id=env_id, entry_point=entry)


register_envs()
