"""The paper's controller: each second, solve the look-ahead dynamic program, apply its first level."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

from safestop.control.dp import LookaheadProblem, Plan, solve
from safestop.control.kernels import warm_up
from safestop.control.trip import solve_long, trip_horizon_s
from safestop.model.plant import PlantModel, PlantState
from safestop.model.rules import MAX_HORIZON_S
from safestop.policies.base import Policy
from safestop.policies.params import PolicyParams, param

__all__ = ["LookaheadPolicy"]


class LookaheadPolicy(Policy):
    """Rolling-horizon stochastic DP over the next ``horizon_s`` seconds (schedule or headway mode).

    ``horizon_s`` is a number of seconds (1 to :data:`~safestop.model.rules.MAX_HORIZON_S`) or
    ``"trip"``: the rest of the bus's round trip, as the paper's upper-level observer computes it
    (docs/controller.md). Defaults come from the scenario's ``controller`` section. Only decisions
    with a choice are solved: a dwelling bus in schedule mode, or a bus that must stop, has one
    feasible level. Each problem tracks :meth:`desired_track` (the timetable's pd here).
    """

    name = "lookahead"

    @dataclass(frozen=True)
    class Params(PolicyParams):
        """The parameters this policy declares (its help is in `safestop policies`)."""

        horizon_s: int | Literal["trip"] | None = param(
            None, "look-ahead in seconds, or 'trip': the rest of the round trip (default: the scenario's "
            "controller.horizon_s)", low=1, high=MAX_HORIZON_S, unit="s")
        terminal_cost: Literal["zero", "schedule"] | None = param(
            None, "cost of the state at the horizon's end (default: the scenario's controller.terminal_cost)")

    params: Params

    def __init__(self, params: PolicyParams | None = None, /, **values: Any) -> None:
        super().__init__(params, **values)
        self._horizon = self.params.horizon_s
        self._terminal = self.params.terminal_cost
        self.last_plans: list[Plan | None] = []

    @property
    def horizon_s(self) -> int:
        """The look-ahead in seconds.

        The given horizon; if none was given, the scenario's once reset; for ``"trip"`` (and before
        reset) its bound, :data:`~safestop.model.rules.MAX_HORIZON_S`.
        """
        horizon = self._horizon
        if horizon is None and self._model is not None:
            horizon = self._model.scenario.controller.horizon_s
        return MAX_HORIZON_S if horizon is None or horizon == "trip" else int(horizon)

    def reset(self, model: PlantModel) -> None:
        super().reset(model)
        cfg = model.scenario.controller
        self.horizon: int | Literal["trip"] = self._horizon if self._horizon is not None else cfg.horizon_s
        self.terminal: Literal["zero", "schedule"] = self._terminal or cfg.terminal_cost
        self.exact_limit = cfg.exact_limit_s
        warm_up()

    def decide(self, state: PlantState) -> list[int]:
        out: list[int] = []
        self.last_plans = []
        for bus in state.buses:
            level, plan = self.decide_bus(state, bus.index)
            out.append(level)
            self.last_plans.append(plan)
        return out

    def decide_bus(self, state: PlantState, bus: int) -> tuple[int, Plan | None]:
        """The level :meth:`decide` gives ``bus`` and the plan it came from (None: one feasible level).

        The advisory service (``safestop serve``) decides one bus at a time through this.
        """
        options = self.model.feasible_levels(state, state.buses[bus])
        if len(options) == 1:
            return options[0], None
        plan = self.plan(state, bus)
        return plan.first_level, plan

    def desired_track(self, bus: int, t0_s: int, n_s: int) -> list[float]:
        """The desired position the problem of ``bus`` tracks at seconds ``t0_s .. t0_s + n_s``."""
        return self.model.desired_track(bus, t0_s, n_s)

    def plan(self, state: PlantState, bus: int) -> Plan:
        """Solve this second's problem for ``bus``."""
        model = self.model
        horizon = trip_horizon_s(model, state, bus) if self.horizon == "trip" else int(self.horizon)
        track = self.desired_track(bus, state.t_s, horizon)
        if self.horizon == "trip" or horizon > self.exact_limit:
            return solve_long(model, state, bus, horizon, terminal=self.terminal, desired_m=track)
        return solve(LookaheadProblem(model, state, bus, horizon, terminal=self.terminal, desired_m=track))

    def describe(self) -> dict[str, object]:
        return {"name": self.name, "horizon_s": self.horizon, "terminal_cost": self.terminal}
