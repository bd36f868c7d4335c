"""The brute-force reference: every feasible control and every random outcome, no structure.

It drives the plant's own :func:`safestop.model.plant.transition` through an expectimax tree: at each
second the minimum over the bus's feasible levels of the expectation, over every joint outcome of
that second's random draws (whatever the plant's rules draw in it: the alighting draw of a bus that
stops, the arrival batch at every stop, whether a boarding completes with boarding times per rider,
...), of the cost plus the value of the rest. The draws are
found by replaying the transition (:class:`_ReplayDraws`), so the oracle knows no rule of its own.
Nothing is merged or pruned, so it is slow; tests use it as the oracle for the dynamic program on
small cases (one bus, fixed traffic).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from safestop.model import rules
from safestop.model.distributions import CountDistribution
from safestop.model.plant import PlantModel, PlantState, transition

__all__ = ["BruteForceResult", "brute_force"]


@dataclass(frozen=True)
class BruteForceResult:
    """Minimum expected cost over the horizon and every first level that attains it."""

    expected_cost: float
    optimal_first_levels: tuple[int, ...]
    first_level_costs: dict[int, float]


class _Unanswered(Exception):
    """Raised by :class:`_ReplayDraws` at the first draw it has no answer for (the transition aborts)."""


Outcomes = list[tuple[Any, float]]
"""A draw's outcomes and their probabilities."""


class _ReplayDraws:
    """An exogenous process that answers the draws fixed so far and stops at the first other one.

    Each kind of draw is a key (its method's name and indices) with a list of (outcome,
    probability). The enumeration (:func:`_outcomes`) replays the transition once per combination
    of the draws it makes; a draw whose key is not yet fixed records its key and its outcomes and
    raises :class:`_Unanswered`, and the enumeration branches on it. So the tree holds exactly the
    draws the plant's rules ask for in that second, in the order they ask, however one draw
    decides whether another is made. The traffic factor is no draw here: a new trip keeps the
    bus's (the oracle is for fixed traffic).
    """

    def __init__(self, model: PlantModel, fixed: dict[tuple[object, ...], Any], traffic_mps: float) -> None:
        self.model = model
        self._fixed = fixed
        self._traffic = traffic_mps
        self.pending: tuple[tuple[object, ...], Outcomes] | None = None

    def _answer(self, key: tuple[object, ...], outcomes: Outcomes) -> Any:
        if key in self._fixed:
            return self._fixed[key]
        self.pending = (key, outcomes)
        raise _Unanswered

    def arrivals(self, stop: int, t_s: int) -> int:
        return int(self._answer(("arrivals", stop, t_s), _pairs(self.model.batch_distribution(stop, t_s))))

    def alighting(self, bus: int, visit: int, dist: CountDistribution | None = None) -> int:
        assert dist is not None, "the plant passes the alighting draw's distribution"
        return int(self._answer(("alighting", bus, visit), _pairs(dist)))

    def destination(self, stop: int, rider: int, dist: CountDistribution) -> int:
        return int(self._answer(("destination", stop, rider), _pairs(dist)))
    def boarding_done(self, bus: int, n: int, elapsed_s: int, dist: CountDistribution) -> bool:
        # Asked once a second of door work, after the earlier seconds' "not done": the chance that
        # this second completes the boarding is the hazard P(s = e | s >= e), exactly.
        h = rules.boarding_hazard(dist, elapsed_s)
        outcomes: Outcomes = [(v, pv) for v, pv in ((True, h), (False, 1.0 - h)) if pv > 0.0]
        return bool(self._answer(("boarding", bus, n, elapsed_s), outcomes))

    def traffic(self, bus: int, ordinal: int) -> float:
        return self._traffic

    def link_time_factor(self, bus: int, ordinal: int, segment: int) -> float:
        return 1.0  # the reference expects over the riders only, as the program does


def _pairs(dist: CountDistribution) -> Outcomes:
    return list(zip(dist.values.tolist(), dist.probs.tolist(), strict=True))


def _outcomes(model: PlantModel, state: PlantState, level: int) -> list[tuple[float, PlantState, float]]:
    """Every joint outcome of the second's draws: (probability, next state, cost of the second)."""
    bus = state.buses[0]
    # A new trip keeps the bus's traffic: its draw (the relative factor of per-segment speeds), or
    # with one speed for the loop its metres a second at level 1 as the state has them.
    draw = bus.traffic_draw_mps if model.segment_speeds is not None else bus.traffic_mps
    out: list[tuple[float, PlantState, float]] = []
    stack: list[tuple[dict[tuple[object, ...], Any], float]] = [({}, 1.0)]
    while stack:
        fixed, p = stack.pop()
        exo = _ReplayDraws(model, fixed, draw)
        try:
            nxt, cost = transition(model, state, [level], exo)
        except _Unanswered:
            assert exo.pending is not None
            key, outcomes = exo.pending
            # pushed in reverse, so the outcomes are expanded (and summed) in the distribution's order
            stack.extend(({**fixed, key: v}, p * pv) for v, pv in reversed(outcomes))
            continue
        out.append((p, nxt, cost))
    return out


def brute_force(model: PlantModel, state: PlantState, horizon_s: int) -> BruteForceResult:
    """Exact minimum expected cost of the next ``horizon_s`` seconds for a one-bus plant."""
    if model.n_buses != 1:
        raise ValueError("brute_force is the oracle for one-bus scenarios")

    def value(s: PlantState, depth: int) -> float:
        if depth == horizon_s:
            return 0.0
        best = float("inf")
        for level in model.feasible_levels(s, s.buses[0]):
            best = min(best, q_value(s, level, depth))
        return best

    def q_value(s: PlantState, level: int, depth: int) -> float:
        total = 0.0
        for p, nxt, cost in _outcomes(model, s, level):
            total += p * (cost + value(nxt, depth + 1))
        return total

    first = {lv: q_value(state, lv, 0) for lv in model.feasible_levels(state, state.buses[0])}
    best = min(first.values())
    tol = 1e-9 * max(1.0, abs(best))
    return BruteForceResult(best, tuple(lv for lv, v in first.items() if v - best <= tol), first)
