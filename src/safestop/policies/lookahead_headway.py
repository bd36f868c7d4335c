"""The look-ahead controller in headway mode: the desired position comes from the bus ahead.

In schedule mode the paper's controller tracks the timetable's desired position ``pd(k)`` and may
not leave a stop before ``pd`` does (the scheduled departure). Here ``pd`` of bus ``h`` is the
position its predecessor in the timetable (the bus that runs the trip before) had one target
headway earlier, ``pd_h(k) = P_ahead(k - H)`` (plus a loop for bus 0, whose predecessor is a trip
behind in its own count). The same hard rule then reads: a bus does not leave a stop before its
desired position leaves it, that is before ``H`` after the bus ahead left; the plant's headway
mode still forces it out after scheduled dwell + ``max_hold_s``. Where the bus ahead has no
history yet (the start of service) the timetable's ``pd`` stands in.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from safestop.control.dp import Plan
from safestop.model.plant import DWELL, GARAGE, PlantModel, PlantState
from safestop.policies.base import OperatingMode
from safestop.policies.lookahead import LookaheadPolicy
from safestop.policies.params import PolicyParams, param

__all__ = ["HeadwayLookaheadPolicy"]


class HeadwayLookaheadPolicy(LookaheadPolicy):
    """Look-ahead DP with the desired position (and the departure hold) taken from the bus ahead."""

    name = "lookahead-headway"

    @dataclass(frozen=True)
    class Params(LookaheadPolicy.Params):
        """The parameters this policy declares (its help is in `safestop policies`)."""

        target_headway_s: float | None = param(None, "the headway behind the bus ahead aimed at (default: the "
                                               "scenario's)", low=0.0, low_open=True, unit="s")

    params: Params

    def __init__(self, params: PolicyParams | None = None, /, **values: Any) -> None:
        super().__init__(params, **values)
        self._target = self.params.target_headway_s
        self._history: list[dict[int, float]] = []
        self.headway_s = 0

    @property
    def operating_mode(self) -> OperatingMode:
        """Headway mode: the policy releases buses from street stops itself."""
        return "headway"

    def reset(self, model: PlantModel) -> None:
        super().reset(model)  # refuses schedule mode
        self.headway_s = max(1, round(self._target if self._target is not None else model.scenario.headway))
        self._history = [{} for _ in range(model.n_buses)]

    def leader(self, bus: int) -> int:
        """Return the bus that runs the trip before ``bus``'s: its predecessor in the timetable."""
        return (bus - 1) % self.model.n_buses

    def desired_position(self, bus: int, t_s: int) -> float:
        """``P_ahead(t - H)`` (a loop further for bus 0), or the timetable's pd without that history."""
        ahead = self.leader(bus)
        seen = self._history[ahead].get(t_s - self.headway_s) if self._history else None
        if seen is None:
            return self.model.desired_position(bus, t_s)
        return seen + (self.model.loop_m if bus == 0 else 0.0)

    def desired_track(self, bus: int, t0_s: int, n_s: int) -> list[float]:
        """The track the problem of ``bus`` follows: :meth:`desired_position` from the bus ahead."""
        return [self.desired_position(bus, k) for k in range(t0_s, t0_s + n_s + 1)]

    def observe(self, state: PlantState) -> None:
        """Record where every bus in service is at ``state.t_s`` (the history desired positions read)."""
        for bus in state.buses:
            if bus.mode != GARAGE:
                self._history[bus.index][state.t_s] = bus.position_m

    def decide(self, state: PlantState) -> list[int]:
        self.observe(state)
        return super().decide(state)

    def decide_bus(self, state: PlantState, bus: int) -> tuple[int, Plan | None]:
        """As the schedule-mode controller, but a bus stays at a stop its desired position has not left.

        Call :meth:`observe` with the state first (:meth:`decide` does).
        """
        level, plan = super().decide_bus(state, bus)
        model, b = self.model, state.buses[bus]
        if b.mode == DWELL and b.stop != 0 and level == 1:
            zone_end = model.zone_start(b) + 2.0 * model.delta
            if self.desired_position(bus, state.t_s + 1) < zone_end and 0 in model.feasible_levels(state, b):
                level = 0  # the desired position has not left this stop yet
        return level, plan

    def describe(self) -> dict[str, object]:
        return {**super().describe(), "name": self.name, "operating_mode": self.operating_mode,
                "target_headway_s": self._target if self._target is not None else self.headway_s}
