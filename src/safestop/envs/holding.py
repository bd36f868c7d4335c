"""``safestop/BusHolding-v0``: at each stop departure, how long to hold the bus (headway mode).

The decision the holding literature's agents make (the EXACT testbed's DDPG agents, TransitGym):
a bus first ready to leave a street stop (its riders off, nobody waiting, or full) is held ``D``
seconds, then leaves at the first second ``t >= r + D`` at which it is ready again (riders who came
during the hold board), and in any case when the plant's hold cap forces it. Between stops every
bus cruises at one level (``cruise_level``, default 1: "drive with the traffic"); the depot
dispatches by the timetable. These are the mechanics of the holding rules of
:mod:`safestop.policies.holding`, so a rule run as an agent (:class:`HoldingRuleAgent`) gives the
tables of ``simulate``/``compare`` with that rule.

One step is one decision of one bus (the Gymnasium env: one policy shared by every bus, as the
testbed's agents are) or every decision of one second (the PettingZoo env, one agent per bus).
Observation (``Box`` of :data:`FEATURES`, float32) about the deciding bus; action ``Box(0, cap, (1,))``,
the hold in seconds. Reward: minus J over the seconds since the previous decision (``reward="cost"``,
so an episode's rewards add up to minus the run's J), or minus the variance of the forward headways
the buses last left their stops with (``reward="headway_variance"``, the testbed's reward).
"""

from __future__ import annotations

from typing import Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from safestop.envs._bridge import PlantView, bus_done
from safestop.envs.bus_env import EpisodeSeeds
from safestop.envs.episode import Episode, EpisodeConfig
from safestop.envs.render import check_render_mode
from safestop.errors import ConfigError, FieldError
from safestop.model.plant import DWELL, BusState, PlantModel, PlantState
from safestop.model.scenario import Scenario
from safestop.policies import Policy, make_policy
from safestop.policies.holding import (
    HoldingPolicy,
    NoControlPolicy,
    ScheduleHoldingPolicy,
    is_ready,
    predicted_arrival_s,
)
from safestop.sim.results import RunResult

__all__ = ["FEATURES", "BusHoldingEnv", "BusHoldingParallelEnv", "HoldingRuleAgent"]

FEATURES = ("stop", "forward_headway_s", "forward_ready_gap_s", "backward_headway_s", "lateness_s",
            "onboard", "queue", "target_headway_s", "time_s")
RewardKind = Literal["cost", "headway_variance"]


class _Holding:
    """The second-by-second run under holds: decisions due, releases, and the headway bookkeeping."""

    def __init__(self, config: EpisodeConfig, plant: Any, seed: int, cruise_level: float) -> None:
        model: PlantModel = plant.model
        steps = cruise_level / model.lam
        if abs(steps - round(steps)) > 1e-9 or not 1 <= round(steps) <= model.n_levels:
            top = model.n_levels * model.lam
            raise FieldError("cruise_level", f"must be a speed level from {model.lam:g} to {top:g} in steps of "
                                             f"{model.lam:g}, got {cruise_level}")
        # every bus is driven by the no-control rule, whose release at a control stop waits for the hold
        self.ep = Episode(config, plant, _HeldRelease(self, cruise_level), (), seed)
        self.model = self.ep.model
        self.cruise_level = cruise_level
        self.control = set(range(1, model.n_stops))
        self._seen: dict[int, tuple[int, int, int]] = {}
        # per stop, the last event there (its second and bus); per bus, its leader's at its stop
        self._last_arrival: dict[int, tuple[int, int]] = {}
        self.prev_arrival: dict[int, tuple[int, int] | None] = {}
        # per stop, the last bus to arrive there as it arrived; per bus, its leader's at its stop
        self._last_arrived: dict[int, BusState] = {}
        self.leader_arrived: dict[int, BusState | None] = {}
        self._last_ready: dict[int, tuple[int, int]] = {}
        self.prev_ready: dict[int, tuple[int, int] | None] = {}
        self._visit: dict[int, tuple[int, int, int]] = {}
        self.release_at: dict[int, float] = {}
        self.left_headway: dict[int, float] = {}  # the forward headway each bus last left a stop with
        self.pending: list[int] = []
        self.cost_since = 0.0

    @property
    def state(self) -> PlantState:
        return self.ep.state

    def due(self) -> list[int]:
        """Register the second's arrivals (in arrival order) and return the buses to decide a hold for."""
        state, model = self.state, self.model
        dwelling = sorted((b for b in state.buses if b.mode == DWELL), key=lambda b: (b.arrival_s, b.index))
        for bus in dwelling:
            visit = (bus.ordinal, bus.stop, bus.arrival_s)
            if self._seen.get(bus.index) != visit:
                self._seen[bus.index] = visit
                self.prev_arrival[bus.index] = self._last_arrival.get(bus.stop)
                self._last_arrival[bus.stop] = (bus.arrival_s, bus.index)
                self.leader_arrived[bus.index] = self._last_arrived.get(bus.stop)
                self._last_arrived[bus.stop] = bus.copy()
        due = []
        for bus in dwelling:
            visit = (bus.ordinal, bus.stop, bus.arrival_s)
            if bus.stop not in self.control or self._visit.get(bus.index) == visit or not is_ready(model, state, bus):
                continue
            self._visit[bus.index] = visit
            self.prev_ready[bus.index] = self._last_ready.get(bus.stop)
            self._last_ready[bus.stop] = (state.t_s, bus.index)
            due.append(bus.index)
        return due

    def hold(self, index: int, hold_s: float) -> None:
        self.release_at[index] = self.state.t_s + hold_s
        forward = self.forward(index, "arrival")
        self.left_headway[index] = self.target() if forward is None else forward

    def forward(self, index: int, measure_at: str) -> float | None:
        """The forward headway of a deciding bus: between arrivals, or between first ready seconds."""
        previous = self.leader(index, measure_at)
        return None if previous is None else float(self.event(index, measure_at) - previous[0])

    def event(self, index: int, measure_at: str) -> int:
        """The deciding bus's event at its stop: its arrival second, or now (its first ready second)."""
        return self.state.buses[index].arrival_s if measure_at == "arrival" else self.state.t_s

    def leader(self, index: int, measure_at: str) -> tuple[int, int] | None:
        """(second, bus) of the event before the deciding bus's at its stop; None for the first bus there."""
        return (self.prev_arrival if measure_at == "arrival" else self.prev_ready).get(index)

    def target(self) -> float:
        return float(self.model.scenario.headway)

    def advance(self) -> float:
        """One second with the holds given: cruise between stops, release the ready buses whose hold is over."""
        levels, _, _ = self.ep.levels({})
        cost = self.ep.advance(levels)
        self.cost_since += cost
        return cost

    def run_to_decisions(self) -> None:
        """Advance until some bus is due a decision (``pending``) or the run is over."""
        while not self.ep.over:
            self.pending = self.due()
            if self.pending:
                return
            self.advance()
        self.pending = []

    def observe(self, index: int) -> np.ndarray:
        """The features of bus ``index`` (:data:`FEATURES`)."""
        state, model = self.state, self.model
        bus = state.buses[index]
        target = self.target()
        forward = self.forward(index, "arrival")
        ready_gap = self.forward(index, "ready")
        backward = target
        best = None
        for other in state.buses:
            if other.index == index or (other.mode == DWELL and other.stop == bus.stop
                                        and (other.arrival_s, other.index) < (bus.arrival_s, bus.index)):
                continue
            eta = predicted_arrival_s(model, state, other, bus.stop, self.cruise_level)
            if eta is not None and (best is None or eta < best):
                best = eta
        if best is not None and bus.mode == DWELL:
            backward = best - bus.arrival_s
        sched = model.schedule_of(bus) if bus.mode == DWELL else None
        lateness = 0.0 if sched is None else float(bus.arrival_s - sched[0])
        return np.array([bus.stop, target if forward is None else forward, target if ready_gap is None else ready_gap,
                         backward, lateness, bus.onboard, state.queues[bus.stop], target, state.t_s], np.float32)

    def headway_variance(self) -> float:
        values = list(self.left_headway.values())
        return float(np.var(values)) if len(values) > 1 else 0.0


class _HeldRelease(NoControlPolicy):
    """No control, except that a ready bus leaves a control stop only once its hold is over."""

    def __init__(self, run: _Holding, cruise_level: float) -> None:
        super().__init__(cruise_level=cruise_level)
        self._run = run

    def _release(self, state: PlantState, bus: BusState) -> bool:
        run = self._run
        return super()._release(state, bus) and (
            bus.stop not in run.control or state.t_s >= run.release_at[bus.index] - 1e-9)


def _check_hold(action: object, cap: float, who: str = "action") -> float:
    value = np.asarray(action, dtype=float).reshape(-1) if not isinstance(action, str) else None
    if value is None or value.shape != (1,) or not np.isfinite(value[0]) or value[0] < 0:
        raise ConfigError(f"{who} must be one hold in seconds, 0 or more (Box(0, {cap:g}, (1,))), got {action!r}")
    return min(float(value[0]), cap)


class BusHoldingEnv(gym.Env[np.ndarray, np.ndarray]):
    """Every bus's hold at each stop departure, one decision a step (see the module docstring)."""

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, scenario: Scenario | str = "corridor-35", *, duration_s: int | None = None,
                 reward: RewardKind = "cost", cruise_level: float = 1.0, plant_info: bool = False,
                 render_mode: str | None = None) -> None:
        self.render_mode = check_render_mode(render_mode)
        self.config = EpisodeConfig(scenario, duration_s=duration_s, operating_mode="headway")
        if reward not in ("cost", "headway_variance"):
            raise FieldError("reward", f"must be 'cost' or 'headway_variance', got {reward!r}")
        self.reward_kind = reward
        self.cruise_level = float(cruise_level)
        self.plant_info = bool(plant_info)
        self._plant = self.config.make_plant()
        self.model = self._plant.model
        self.cap = float(min(self.config.scenario.operations.max_hold_s, 3600))
        self.observation_space = spaces.Box(-np.inf, np.inf, (len(FEATURES),), np.float32)
        self.action_space = spaces.Box(0.0, self.cap, (1,), np.float32)
        self._run: _Holding | None = None
        self._seeds = EpisodeSeeds()
        self._done = False

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[
            np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        run_seed = self._seeds.next(self, seed)
        self._run = _Holding(self.config, self._plant, run_seed, self.cruise_level)
        self.model = self._run.model
        self._run.run_to_decisions()
        self._done = False
        return self._decision({"seed": run_seed})

    def _decision(self, info: dict[str, Any]) -> tuple[np.ndarray, dict[str, Any]]:
        run = self._run
        assert run is not None
        info["t_s"] = run.ep.t_s
        if run.pending:
            bus = run.pending[0]
            info["bus"] = bus
            if self.plant_info:
                info["plant"] = PlantView(run.model, run.state)
                info["holding"] = run
            return run.observe(bus), info
        # no decision is left (the episode's last step): no "bus" key, rather than None, because a
        # vector env stacks each info key of its envs into one array typed by the first value it met
        return np.zeros(len(FEATURES), np.float32), info

    def step(self, action: object) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        run = self._run
        if run is None or self._done:
            raise ResetNeeded("call reset() before step()" if run is None else "the episode is over: call reset()")
        hold = _check_hold(action, self.cap)
        if run.pending:
            run.hold(run.pending.pop(0), hold)
            if not run.pending:
                run.advance()
                run.run_to_decisions()
        # else the run has no decision at all (reset() ran to its end): this step only ends the episode
        if self.reward_kind == "cost":
            reward = -run.cost_since
        else:
            reward = -run.headway_variance()
        run.cost_since = 0.0
        # run_to_decisions() stops at a decision or at the run's end: the episode ends at duration_s only
        truncated, terminated = not run.pending, False
        self._done = truncated
        obs, info = self._decision({"hold_s": hold})
        return obs, float(reward), terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """``rgb_array``: the time-space diagram of the episode so far."""
        if self.render_mode is None:
            return None
        if self._run is None:
            raise ResetNeeded("call reset() before render()")
        from safestop.envs.render import time_space_rgb

        return time_space_rgb(self._run.ep)

    def result(self, policy: dict[str, Any] | None = None) -> RunResult:
        if self._run is None:
            raise ResetNeeded("call reset() and run an episode before result()")
        return self._run.ep.result(policy)

    def close(self) -> None:
        self._plant.close()
        super().close()


class BusHoldingParallelEnv(ParallelEnv[str, np.ndarray, np.ndarray]):  # type: ignore[misc]  # PettingZoo has no hints
    """One agent per bus (``bus_<h>``); a step is every hold decided in one second.

    Every bus in service is an agent and gives an action each step; only the actions of the agents
    whose ``info["deciding"]`` is true are used (a bus decides when it is first ready at a stop).
    Every agent's reward is minus J over the seconds since the previous step (or the headway
    variance), the fleet's cost.
    """

    metadata: dict[str, Any] = {"name": "safestop_bus_holding_v0", "render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, scenario: Scenario | str = "corridor-35", *, duration_s: int | None = None,
                 reward: RewardKind = "cost", cruise_level: float = 1.0, plant_info: bool = False,
                 render_mode: str | None = None) -> None:
        self._single = BusHoldingEnv(scenario, duration_s=duration_s, reward=reward, cruise_level=cruise_level,
                                     plant_info=plant_info, render_mode=render_mode)
        self.render_mode = self._single.render_mode
        self.model = self._single.model
        self.possible_agents = [f"bus_{h}" for h in range(self.model.n_buses)]
        self.agents: list[str] = []
        self.np_random, _ = seeding.np_random(None)
        self._seeds = EpisodeSeeds()

    def observation_space(self, agent: str) -> spaces.Space[Any]:
        return self._single.observation_space

    def action_space(self, agent: str) -> spaces.Space[Any]:
        return self._single.action_space

    def _live(self, run: _Holding) -> list[str]:
        return [f"bus_{h}" for h in range(run.model.n_buses) if not bus_done(run.model, run.state.buses[h])]

    def _out(self, extra: dict[str, Any]) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        run = self._single._run
        assert run is not None
        obs, infos = {}, {}
        for a in self.agents:
            h = int(a.removeprefix("bus_"))
            obs[a] = run.observe(h)
            infos[a] = {**extra, "t_s": run.ep.t_s, "bus": h, "deciding": h in run.pending}
            if self._single.plant_info:
                infos[a]["plant"] = PlantView(run.model, run.state)
                infos[a]["holding"] = run
        return obs, infos

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[
            dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        if seed is not None:
            self.np_random, _ = seeding.np_random(seed)
        run_seed = self._seeds.next(self, seed)
        self._single.reset(seed=run_seed)
        run = self._single._run
        assert run is not None
        self.agents = self._live(run)
        return self._out({"seed": run_seed})

    def step(self, actions: dict[str, Any]) -> tuple[dict[str, np.ndarray], dict[str, float], dict[str, bool],
                                                     dict[str, bool], dict[str, dict[str, Any]]]:
        single = self._single
        run = single._run
        if run is None or not self.agents:
            raise ResetNeeded("call reset() before step()" if run is None else "the episode is over: call reset()")
        for h in list(run.pending):
            name = f"bus_{h}"
            if name not in actions:
                raise FieldError("actions", f"no hold for deciding agent {name}")
            run.hold(h, _check_hold(actions[name], single.cap, f"action of {name}"))
        run.pending = []
        if not run.ep.over:
            run.advance()
            run.run_to_decisions()
        reward = -run.cost_since if single.reward_kind == "cost" else -run.headway_variance()
        run.cost_since = 0.0
        live = self.agents
        over = run.ep.over and not run.pending
        obs, infos = self._out({})
        rewards = {a: float(reward) for a in live}
        now_live = set(self._live(run))
        terms = {a: a not in now_live for a in live}
        truncs = {a: over and not terms[a] for a in live}
        self.agents = [a for a in live if not (terms[a] or truncs[a])]
        return obs, rewards, terms, truncs, infos

    def state(self) -> np.ndarray:
        """Every bus's features, one row per possible agent (the global state)."""
        run = self._single._run
        if run is None:
            raise ResetNeeded("call reset() before state()")
        return np.stack([run.observe(h) for h in range(run.model.n_buses)])

    def render(self) -> np.ndarray | None:
        return self._single.render()

    def result(self, policy: dict[str, Any] | None = None) -> RunResult:
        return self._single.result(policy)

    def close(self) -> None:
        self._single.close()


class HoldingRuleAgent:
    """A holding rule of :mod:`safestop.policies.holding` as an agent of :class:`BusHoldingEnv`.

    The hold is the rule's own decision (:meth:`~safestop.policies.holding.HoldingPolicy.decide_hold`)
    on the plant's state, from the bus's event and its leader's at the stop as the env saw them
    (``measure_at``), so the forward headway's corner cases are the rule's (the first bus at a stop,
    buses ready in the same second, ``only_between_buses``); the env's mechanics are the rule's, so
    the run gives the rule's tables. Needs ``plant_info=True``.
    """

    def __init__(self, policy: str | Policy, **params: Any) -> None:
        self.policy = make_policy(policy, **params) if isinstance(policy, str) else policy
        self._run: _Holding | None = None

    def __call__(self, observation: Any, info: dict[str, Any]) -> np.ndarray:
        if "holding" not in info:
            raise FieldError("plant_info", "must be True for a holding rule agent: a rule decides on the "
                                           "plant's state")
        run: _Holding = info["holding"]
        if run is not self._run:  # a new episode (one agent may serve every bus of the PettingZoo env)
            self._run = run
            self.policy.reset(run.model)
        if not isinstance(self.policy, HoldingPolicy):  # no control: never holds
            return np.array([0.0])
        index = int(info["bus"])
        measure_at = self.policy.measure_at
        if isinstance(self.policy, ScheduleHoldingPolicy) and measure_at == "arrival":
            self.policy.note_leader(run.state.buses[index], run.leader_arrived.get(index))
        hold = self.policy.decide_hold(run.state, run.state.buses[index], run.event(index, measure_at),
                                       run.leader(index, measure_at))
        return np.array([hold])

    def describe(self) -> dict[str, object]:
        return self.policy.describe()
