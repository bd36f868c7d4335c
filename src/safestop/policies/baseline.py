"""The paper's baseline: a bus that follows the timetable as closely as the rules allow."""

from __future__ import annotations

from safestop.model.plant import DWELL, PlantState
from safestop.policies.base import Policy

__all__ = ["TimetablePolicy"]


class TimetablePolicy(Policy):
    """Track pd(k): each second pick the feasible level whose next position is nearest pd(k+1).

    Ties go to the lower level. A dwelling bus leaves when the rules let it and the timetable's
    departure has come (in schedule mode the rules decide alone).
    """

    name = "baseline"

    def decide(self, state: PlantState) -> list[int]:
        model = self.model
        t = state.t_s
        out: list[int] = []
        for bus in state.buses:
            options = model.feasible_levels(state, bus)
            if len(options) == 1:
                out.append(options[0])
                continue
            if bus.mode == DWELL:
                sched = model.schedule_of(bus)
                out.append(1 if sched is not None and t >= sched[1] else 0)
                continue
            target = model.desired_position(bus.index, t + 1)
            pos, step = bus.position_m, model.lam * bus.traffic_mps
            # options are ascending, so keeping the first of equal distances gives ties to the lower level
            best = options[0]
            best_dist = abs(pos + best * step - target)
            for i in options[1:]:
                dist = abs(pos + i * step - target)
                if dist < best_dist:
                    best, best_dist = i, dist
            out.append(best)
        return out
