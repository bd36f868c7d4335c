"""Agents for the environments: safestop's policies through a small adapter, saved SB3 models, callables.

An *agent* of :class:`~safestop.envs.BusSpeedEnv` is any callable ``agent(observation, info) ->
action``. :class:`PolicyAgent` makes one of any safestop :class:`~safestop.policies.Policy` (the
timetable follower, the holding strategies, the look-ahead DP): the policy decides on the plant
state the environment exposes in ``info["plant"].state`` (the DP is the paper's observer, which
knows the whole state; the ``Dict`` observation is a summary of it for learning agents), and its
level becomes the action that asks for it. The same adapter drives every bus of the PettingZoo
environment (:meth:`PolicyAgent.act_all`).
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from safestop.envs.observation import level_to_action
from safestop.errors import ConfigError, FieldError, SafestopError
from safestop.model.plant import PlantModel
from safestop.policies import Policy, make_policy
from safestop.policies.lookahead import LookaheadPolicy
from safestop.sim.results import RunResult

__all__ = ["Agent", "PolicyAgent", "SB3Agent", "load_agent", "run_episode"]

Agent = Callable[[Any, Mapping[str, Any]], Any]


class PolicyAgent:
    """A safestop policy as an agent: ``PolicyAgent("lookahead", horizon_s=5)`` or ``PolicyAgent(policy)``."""

    def __init__(self, policy: Policy | str, **params: Any) -> None:
        if isinstance(policy, str):
            policy = make_policy(policy, **params)
        elif params:
            raise ConfigError("PolicyAgent: parameters go with a policy name, not with a Policy object")
        self.policy = policy
        self._model: PlantModel | None = None

    def _start(self, info: Mapping[str, Any]) -> None:
        """At a new episode (``t_s`` 0, the reset's info) reset the policy on the episode's plant model."""
        if "plant" not in info:
            raise FieldError("plant_info", "must be True for a policy agent: a policy decides on the plant's "
                                           "state, info['plant']")
        if info["t_s"] == 0:
            self._model = info["plant"].model
            self.policy.reset(self._model)

    def __call__(self, observation: Any, info: Mapping[str, Any]) -> int:
        """The action of the environment's bus (``info["bus"]``)."""
        self._start(info)
        bus = int(info["bus"])
        state = info["plant"].state
        if isinstance(self.policy, LookaheadPolicy) and type(self.policy).decide is LookaheadPolicy.decide:
            # the DP solves each bus's problem on its own (decide() loops over them): solve this bus's only
            level, _ = self.policy.decide_bus(state, bus)
            return level_to_action(state, bus, level)
        levels = self.policy.decide(state)
        return level_to_action(state, bus, levels[bus])

    def act_all(self, observations: Mapping[str, Any], infos: Mapping[str, Mapping[str, Any]]) -> dict[str, int]:
        """The actions of every live agent (``bus_<h>``) of the PettingZoo environment, from one decision."""
        if not infos:
            return {}
        first = next(iter(infos.values()))
        self._start(first)
        state = first["plant"].state
        levels = self.policy.decide(state)
        return {name: level_to_action(state, info["bus"], levels[info["bus"]]) for name, info in infos.items()}

    def describe(self) -> dict[str, object]:
        """The policy's description (the run's summary records it)."""
        return self.policy.describe()


class SB3Agent:
    """A saved Stable-Baselines3 model as an agent; flattens the ``Dict`` observation if it was trained on a ``Box``."""

    def __init__(self, model: Any, observation_space: Any, *, deterministic: bool = True, label: str = "sb3") -> None:
        from gymnasium import spaces

        self.model = model
        self._space = observation_space
        self._flatten = isinstance(model.observation_space, spaces.Box) and isinstance(observation_space, spaces.Dict)
        self.deterministic = deterministic
        self.label = label

    def __call__(self, observation: Any, info: Mapping[str, Any]) -> int:
        from gymnasium import spaces

        obs = spaces.flatten(self._space, observation) if self._flatten else observation
        action, _ = self.model.predict(obs, deterministic=self.deterministic)
        return int(np.asarray(action).reshape(()))

    def describe(self) -> dict[str, object]:
        return {"name": self.label, "algorithm": type(self.model).__name__}


def load_agent(spec: str, observation_space: Any, *, algo: str = "ppo") -> Agent:
    """An agent from its command-line spec.

    ``module:function`` is a callable ``(obs, info) -> action`` (with a ``prepare()`` method, it is
    called here, before any episode: a model loaded there is not counted as a decision); a path
    ending in ``.zip`` is a saved Stable-Baselines3 model trained with ``algo`` (ppo, dqn or a2c);
    ``policy:NAME[:key=value...]`` is a safestop policy through :class:`PolicyAgent`.
    """
    if spec.startswith("policy:"):
        from safestop.experiments.compare.run import parse_policies

        try:
            (ps,) = parse_policies(spec.removeprefix("policy:"))
            return PolicyAgent(ps.name, **ps.params)
        except SafestopError as exc:
            raise FieldError("agent", f"{spec}: {exc.reason.lstrip(': ')}") from None
    if spec.endswith(".zip"):
        if not Path(spec).is_file():
            raise FieldError("agent", f": no such model file {spec!r}")
        try:
            import stable_baselines3 as sb3
        except ImportError:
            raise FieldError("agent", ": a saved model needs Stable-Baselines3: pip install safestop[sb3]") from None
        classes: dict[str, Any] = {"ppo": sb3.PPO, "dqn": sb3.DQN, "a2c": sb3.A2C}
        if algo.lower() not in classes:
            raise FieldError("algo", f"must be one of {', '.join(classes)}, got {algo!r}")
        model = classes[algo.lower()].load(spec, device="cpu")
        return SB3Agent(model, observation_space, label=f"{algo.lower()}:{Path(spec).stem}")
    module, sep, name = spec.partition(":")
    if not sep or not module or not name:
        raise FieldError("agent", f"must be module:function, a model .zip or policy:NAME, got {spec!r}")
    try:
        obj = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as exc:
        raise FieldError("agent", f"{spec}: {exc}") from None
    if not callable(obj):
        raise FieldError("agent", f"{spec}: {name} is not callable")
    check_agent_signature(spec, obj)
    prepare = getattr(obj, "prepare", None)
    if callable(prepare):
        prepare()  # load what the agent needs now, so that its first decision time is a decision's
    return obj  # type: ignore[no-any-return]  # a user's callable: typed only by the promise of `Agent`


def check_agent_signature(spec: str, obj: Callable[..., Any]) -> None:
    """Refuse a callable that cannot be called as ``agent(observation, info)`` (``os:system`` takes one argument)."""
    try:
        signature = inspect.signature(obj)
    except (TypeError, ValueError):  # a builtin without a signature: the first call will tell
        return
    try:
        signature.bind(None, None)
    except TypeError as exc:
        raise FieldError("agent", f"{spec}: must be called as f(observation, info) -> action, "
                                  f"but {signature} does not take those two arguments ({exc})") from None


def run_episode(env: Any, agent: Agent, seed: int, policy: dict[str, Any] | None = None) -> RunResult:
    """Run ``agent`` on ``env`` (a :class:`BusSpeedEnv`, possibly wrapped) for one episode on ``seed``."""
    obs, info = env.reset(seed=seed)
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(agent(obs, info))
        done = terminated or truncated
    describe = getattr(agent, "describe", None)
    desc = policy if policy is not None else (describe() if callable(describe) else {"name": _name(agent)})
    result: RunResult = env.unwrapped.result(desc)
    return result


def _name(agent: object) -> str:
    return str(getattr(agent, "__qualname__", None) or type(agent).__name__)
