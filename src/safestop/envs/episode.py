"""One episode: a plant, the simulator's recorder and the policy that drives the buses no agent drives.

Both environments (one bus, and one agent per bus) are thin views of an :class:`Episode`: it turns
the agents' actions into one level per bus, steps the plant, records the second exactly as
``simulate`` does, and keeps the terms of J.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any, Literal, TypedDict, Unpack

from safestop.envs._bridge import Recording, bus_done, cost_terms, current_level, make_env_plant
from safestop.envs.observation import level_for
from safestop.errors import ConfigError
from safestop.model.builtin import load_scenario
from safestop.model.plant import PlantModel, PlantState
from safestop.model.randomness import check_seed
from safestop.model.scenario import Scenario
from safestop.plants.builtin import Plant
from safestop.policies import Policy, make_policy
from safestop.sim.results import RunResult

__all__ = ["Episode", "EpisodeConfig", "EpisodeSettings", "resolve_scenario"]

InfeasibleMode = Literal["project", "raise"]


def resolve_scenario(scenario: Scenario | str, operating_mode: str | None) -> Scenario:
    """A scenario from a name, a TOML file or a model, in ``operating_mode`` if one is given."""
    sc = load_scenario(scenario) if isinstance(scenario, str) else scenario
    if not isinstance(sc, Scenario):
        raise ConfigError(f"scenario must be a built-in name, a TOML file or a Scenario, got {scenario!r}")
    if operating_mode is None or sc.operations.mode == operating_mode:
        return sc
    if operating_mode not in ("schedule", "headway"):
        raise ConfigError(f"operating_mode must be 'schedule' or 'headway', got {operating_mode!r}")
    data = sc.model_dump()
    data["operations"]["mode"] = operating_mode
    return Scenario.from_dict(data, source=sc.name)


class EpisodeSettings(TypedDict, total=False):
    """The keyword settings every environment takes (declared once; defaults and checks: :class:`EpisodeConfig`).

    ``backend`` (``"builtin"``), ``traffic`` (``None``), ``duration_s`` (``None``: the scenario's
    service span), ``background`` (``"baseline"``), ``operating_mode`` (``None``: the scenario's),
    ``infeasible_action`` (``"project"``), ``record_timing`` (``False``).
    """

    backend: str
    traffic: str | None
    duration_s: int | None
    background: str | Policy
    operating_mode: str | None
    infeasible_action: InfeasibleMode
    record_timing: bool


class EpisodeConfig:
    """The settings shared by the environments, validated once."""

    def __init__(self, scenario: Scenario | str, **settings: Unpack[EpisodeSettings]) -> None:
        unknown = sorted(set(settings) - EpisodeSettings.__optional_keys__)
        if unknown:  # what Python says of a keyword the signature lacks
            raise TypeError(f"got an unexpected keyword argument {unknown[0]!r}")
        backend = settings.get("backend", "builtin")
        traffic = settings.get("traffic")
        duration_s = settings.get("duration_s")
        background = settings.get("background", "baseline")
        operating_mode = settings.get("operating_mode")
        infeasible_action = settings.get("infeasible_action", "project")
        record_timing = settings.get("record_timing", False)
        self.scenario = resolve_scenario(scenario, operating_mode)
        duration = self.scenario.timetable.service_span_s if duration_s is None else duration_s
        if isinstance(duration, bool) or not isinstance(duration, int) or duration < 1:
            raise ConfigError(f"duration_s must be a positive number of seconds, got {duration!r}")
        if infeasible_action not in ("project", "raise"):
            raise ConfigError(f"infeasible_action must be 'project' or 'raise', got {infeasible_action!r}")
        if not isinstance(background, str | Policy):
            raise ConfigError(f"background must be a policy name or a Policy, got {background!r}")
        from safestop.plants.backends import check_backend

        check_backend(backend, traffic)
        self.backend, self.traffic = backend, traffic
        self.duration_s = duration
        self.background = background
        self.make_background()  # an unknown policy name fails here, not at the first reset
        self.project = infeasible_action == "project"
        self.record_timing = bool(record_timing)

    def make_plant(self) -> Plant:
        """A fresh plant for these settings."""
        return make_env_plant(self.backend, self.scenario, self.traffic)

    def make_background(self) -> Policy:
        """The policy of the buses no agent drives."""
        bg = self.background
        return make_policy(bg) if isinstance(bg, str) else bg


class Episode:
    """A run of ``duration_s`` seconds on one seed, driven second by second from outside."""

    def __init__(self, config: EpisodeConfig, plant: Plant, background: Policy, controlled: tuple[int, ...],
                 seed: int) -> None:
        self.config = config
        self.plant = plant
        self.seed = check_seed(seed)
        self.state: PlantState = plant.reset(seed=self.seed)[0]
        self.model: PlantModel = plant.model
        self.controlled = controlled
        self._others = [h for h in range(self.model.n_buses) if h not in controlled]
        self.background = background if self._others else None
        if self.background is not None:
            self.background.reset(self.model)
        self.recording = Recording(self.model, config.duration_s, self.state)
        self.t_s = 0
        self._clock = time.perf_counter
        self._ready_at = self._clock()  # when the agent got its observation: its decision time starts

    def levels(self, actions: Mapping[int, int]) -> tuple[list[int], dict[int, int], dict[int, bool]]:
        """One level per bus: the agents' actions for their buses, the background policy's for the rest.

        Returns the levels, and per controlled bus the action applied and whether it was projected.
        Nothing changes if an action is refused.
        """
        state, model = self.state, self.model
        if self.background is not None:
            levels = list(self.background.decide(state))
        else:
            levels = [0] * model.n_buses
        applied: dict[int, int] = {}
        projected: dict[int, bool] = {}
        for h in self.controlled:
            level, moved = level_for(model, state, h, actions[h], self.config.project)
            levels[h] = level
            applied[h] = level - current_level(state.buses[h]) + 1
            projected[h] = moved
        return levels, applied, projected

    def cost_terms(self, levels: list[int]) -> tuple[float, list[float], list[float]]:
        """The terms of J that :meth:`advance` with ``levels`` will cost: queue, per-bus position, per-bus speed.

        Asked before the step, and only where a reward or an info needs the terms: an env rewarded on
        J alone with a lean step info does not compute them.
        """
        return cost_terms(self.model, self.state, levels)

    def advance(self, levels: list[int]) -> float:
        """Step the plant one second with ``levels``; return J."""
        state = self.state
        t = self.t_s
        ms = (self._clock() - self._ready_at) * 1e3 if self.config.record_timing else 0.0
        self.recording.decision(state, levels, ms)
        self.state, cost, info = self.plant.step(levels)
        self.recording.outcome(t, cost, info.events, self.state)
        self.t_s = t + 1
        self._ready_at = self._clock()
        return cost

    def done(self, bus: int) -> bool:
        """Whether ``bus`` has no trip left (its agent's episode is over)."""
        return bus_done(self.model, self.state.buses[bus])

    @property
    def over(self) -> bool:
        """Whether the run has reached its duration."""
        return self.t_s >= self.config.duration_s

    def result(self, policy: dict[str, Any] | None = None) -> RunResult:
        """The tables and summary of the seconds run so far (once the episode is over, of the episode)."""
        return self.recording.result(self.state, self.t_s, policy or {"name": "agent"}, self.seed, self.plant.name)
