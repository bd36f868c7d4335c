"""Every use the service makes of the plant's and the policies' internals, in one small module.

The service estimates a bus's state from a feed and asks the simulator's own controller for the
decision; these few functions are the only places that build a :class:`PlantState`, query the
rules, or reach into a policy. When the plant or policy contracts change, this is what adapts.
"""

from __future__ import annotations

from typing import Any

from safestop.control.dp import Plan
from safestop.errors import FieldError
from safestop.model.plant import DWELL, GARAGE, MOVE, BusState, PlantModel, PlantState
from safestop.model.scenario import Scenario
from safestop.policies import make_policy
from safestop.policies.base import Policy
from safestop.policies.lookahead import LookaheadPolicy
from safestop.policies.lookahead_headway import HeadwayLookaheadPolicy

__all__ = ["DWELL", "GARAGE", "MOVE", "bus_state", "decide_bus", "make_controller", "plant_state", "record_history"]


def make_controller(scenario: Scenario, policy: str,
                    horizon_s: int | str | None) -> tuple[Scenario, PlantModel, Policy]:
    """The scenario as the policy runs it, its plant model and the reset policy (the controller warmed up)."""
    params: dict[str, Any] = {} if horizon_s is None else {"horizon_s": horizon_s}
    pol = make_policy(policy, **params)
    if not isinstance(pol, LookaheadPolicy):
        raise FieldError("policy", f"must be lookahead or lookahead-headway (the service runs the look-ahead "
                          f"controller), got {policy!r}")
    sc = pol.adapt_scenario(scenario)
    model = PlantModel(sc)
    pol.reset(model)
    return sc, model, pol


def bus_state(index: int, mode: int, ordinal: int, stop: int, position_m: float, level: int, arrival_s: int,
              onboard: int, traffic_mps: float) -> BusState:
    """A plant bus with the estimated fields; what no feed tells is 0.

    That is the riders still to alight and the boarding door's state: its credit, or with boarding
    times per rider the elapsed seconds of a boarding in progress (0: the door is free) and the
    boardings started.
    """
    bus = BusState(index)
    bus.mode, bus.ordinal, bus.stop, bus.position_m = mode, ordinal, stop, position_m
    bus.level, bus.arrival_s, bus.onboard, bus.traffic_mps = level, arrival_s, onboard, traffic_mps
    return bus


def plant_state(t_s: int, buses: list[BusState], queues: list[int], model: PlantModel | None = None) -> PlantState:
    """The plant state the controller reads.

    With an origin-destination table (``model.od``) the controller reads each bus's riders by
    destination, and a live bus reports only its count on board: :func:`expected_destinations`
    splits it.
    """
    if model is not None and model.od:
        for bus in buses:
            bus.onboard_to = expected_destinations(model, bus, t_s)
            bus.to_alight = 0
    return PlantState(t_s, buses, queues)


def _destination_weights(model: PlantModel, origins: list[int], ahead: list[int], t_s: int) -> dict[int, float]:
    """``sum_i rate_i * od[i][j]`` for each stop ``j`` in ``ahead``, over ``origins`` (positive in sum).

    ``rate_i`` is the mean arrival batch at ``i`` now; without demand upstream the rows alone weigh
    the origins, and if no row reaches a stop ahead the depot takes the whole weight.
    """
    dists = model.destinations
    assert dists is not None
    batch_s = (t_s // model.period) * model.period
    rates = [model.batch_distribution(i, max(batch_s, 0)).mean for i in origins]
    if sum(rates) <= 0.0:
        rates = [1.0] * len(origins)
    weight = dict.fromkeys(ahead, 0.0)
    for i, rate in zip(origins, rates, strict=True):
        for j, p in zip(dists[i].values.tolist(), dists[i].probs.tolist(), strict=True):
            if j in weight:
                weight[j] += rate * p
    if sum(weight.values()) <= 0.0:
        return {0: 1.0}
    return weight


def expected_alighting_share(model: PlantModel, stop: int, t_s: int) -> float:
    """With an OD table: the expected share of the riders on board arriving at street ``stop`` bound for it.

    The riders boarded at the stops before ``stop`` on this trip (the depot first) and are bound for
    ``stop`` or a stop after it (the depot last); the share is :func:`expected_destinations`'s
    weight of ``stop`` among them. The service's estimate of the riders on board, without counts,
    lets this share of them off on arrival.
    """
    n = model.n_stops
    weight = _destination_weights(model, list(range(stop)), [*range(stop, n), 0], t_s)
    return weight.get(stop, 0.0) / sum(weight.values())


def expected_destinations(model: PlantModel, bus: BusState, t_s: int) -> tuple[int, ...]:
    """A live bus's riders split by destination as expected from the OD rows and the demand upstream.

    The riders on board boarded at the stops the bus has served on this trip (the depot first;
    the stop it dwells at included) and are bound for the stops it has still to reach (the depot
    last). Stop ``j``'s share is ``sum_i rate_i * od[i][j]`` over those origins ``i`` (``rate_i`` the
    mean arrival batch at ``i`` now, ``od`` each row normalised), over the same sum for every stop
    still ahead; the count is split by those shares, whole riders by largest remainder (ties to
    the nearer stop). Without demand upstream the rows alone weigh the origins; the depot takes
    every rider if no row reaches a stop ahead.
    """
    n = model.n_stops
    if bus.mode == DWELL:
        origins = list(range(bus.stop + 1))
        ahead = [*range(bus.stop + 1, n), 0] if bus.stop else [*range(1, n), 0]
    elif bus.mode == MOVE:
        origins = list(range(bus.stop)) if bus.stop else list(range(n))
        ahead = [*range(bus.stop, n), 0] if bus.stop else [0]
    else:
        return (0,) * n
    weight = _destination_weights(model, origins, ahead, t_s)
    total = sum(weight.values())
    exact = {j: bus.onboard * w / total for j, w in weight.items()}
    counts = {j: int(x) for j, x in exact.items()}
    rest = bus.onboard - sum(counts.values())
    for j in sorted(exact, key=lambda j: (-(exact[j] - counts[j]), ahead.index(j)))[:rest]:
        counts[j] += 1
    return tuple(counts.get(j, 0) for j in range(n))


def record_history(policy: Policy, state: PlantState) -> None:
    """Headway mode: the controller's desired position comes from where the bus ahead was."""
    if isinstance(policy, HeadwayLookaheadPolicy):
        policy.observe(state)


def decide_bus(policy: Policy, state: PlantState, index: int) -> tuple[int, tuple[int, ...], Plan | None]:
    """The level the controller gives bus ``index`` (as the policy's ``decide`` does), the options, the plan.

    An empty option set (an estimate from which the rules allow nothing, e.g. a noisy position
    too close to a zone for the reported speed) gives level 1, the one a bus can always brake to.
    """
    assert isinstance(policy, LookaheadPolicy)
    options = policy.model.feasible_levels(state, state.buses[index])
    if not options:
        return 1, options, None
    level, plan = policy.decide_bus(state, index)
    return level, options, plan
