"""The paper's baseline: a bus that follows the timetable as closely as the rules allow."""

from __future__ import annotations

from safestop.model.plant import BusState, PlantState
from safestop.policies.base import Policy, choose_levels

__all__ = ["TimetablePolicy"]


class TimetablePolicy(Policy):
    """Track pd(k): each second pick the feasible level whose next position is nearest pd(k+1).

    Ties go to the lower level. A dwelling bus leaves when the rules let it and the timetable's
    departure has come (in schedule mode the rules decide alone).
    """

    name = "baseline"

    def decide(self, state: PlantState) -> list[int]:
        return choose_levels(self.model, state, self._track, self._departure_due)

    def _departure_due(self, state: PlantState, bus: BusState) -> bool:
        """Whether the timetable's departure from the bus's stop has come."""
        sched = self.model.schedule_of(bus)
        return sched is not None and state.t_s >= sched[1]

    def _track(self, state: PlantState, bus: BusState, options: tuple[int, ...]) -> int:
        """The level whose next position is nearest pd(t + 1), the lower of two equally near."""
        model = self.model
        target = model.desired_position(bus.index, state.t_s + 1)
        pos, step = bus.position_m, model.lam * bus.traffic_mps
        # options are ascending, so keeping the first of equal distances gives ties to the lower level
        best = options[0]
        best_dist = abs(pos + best * step - target)
        for i in options[1:]:
            dist = abs(pos + i * step - target)
            if dist < best_dist:
                best, best_dist = i, dist
        return best
