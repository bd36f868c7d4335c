"""The look-ahead controller's dynamic program: exact over the discrete passenger distributions.

One bus, from the observed state, over the next ``horizon_s`` seconds. The value of a node is
the minimum over the feasible levels of the cost of the second plus the expected value of the
next node, the expectation taken exactly over the alighting draw when the bus stops and over the
arrival batches at the stop it serves. Nodes are memoised, so every distinct state is solved once
(this is what makes it a dynamic program rather than an enumeration of control sequences).

Structure that keeps the program small (docs/controller.md gives the derivation):

* The queue costs of J are linear. ``a1 * sum_k N_k(m)`` equals the queue cost the stop would
  have with no boarding at all, an expectation that no control changes (``exogenous_cost``),
  minus ``a1`` times, for every boarding, the seconds left in the horizon after it. So the state
  needs the queue of one stop only: the stop where the bus dwells. The queue it finds on arrival
  is the observed queue plus the batches that arrive before it, drawn when it arrives.
* While the bus moves nothing is random and nothing depends on the queues, so moving nodes are
  deterministic and merge whenever two speed sequences reach the same position and level.
* Dwelling in schedule mode is decided by the rules alone; the program only takes expectations.
* With an origin-destination table (``alighting.od``) the same program's nodes also hold the riders
  on board by destination (:attr:`_Dwell.dest`, docs/controller.md): a stop lets off exactly those
  bound for it, and a boarder's destination is branched on as it boards.

The transition applies :mod:`safestop.model.rules`, the functions the plant applies, in the plant's order
within the second; the tests check it against the brute-force oracle built on the plant itself.
The desired position ``pd`` is part of the problem (:attr:`LookaheadProblem.desired_m`): the
timetable's by default, or whatever track the policy gives (the headway controller's).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal, NamedTuple

import numpy as np

from safestop.control.kernels import Lattice, sweep_interval
from safestop.model import rules
from safestop.model.plant import DWELL, GARAGE, MOVE, BusState, PlantModel, PlantState

__all__ = ["LookaheadProblem", "Plan", "entry_lattice", "solve"]

_EPS = rules.EPS
_INF = float("inf")


@dataclass(frozen=True)
class Plan:
    """The solution of one look-ahead problem.

    ``expected_cost`` is the minimum expected sum of J over the horizon (for one bus: every term
    of J; with several buses: this bus's terms and every stop's queue with the other buses'
    boardings left out). ``first_level`` is the level to apply now.
    """

    first_level: int
    expected_cost: float
    success: bool
    horizon_s: int
    nodes: int
    first_level_costs: dict[int, float] = field(default_factory=dict)


@dataclass(frozen=True)
class LookaheadProblem:
    """Bus ``bus`` of ``state`` over ``horizon_s`` seconds.

    ``certainty_equivalent`` replaces every random count by its mean (a fluid queue) and is what
    the whole-trip horizon uses; ``terminal`` is the cost-to-go at the horizon's end: ``zero`` (the
    paper) or ``schedule`` (the lag behind the timetable held for ``terminal_window_s`` more
    seconds: ``a2 * window * (pd_T - P_T)``). ``desired_m`` is the desired position the cost
    tracks at seconds ``t, t + 1, ..., t + horizon_s``; by default the timetable's ``pd``.
    """

    model: PlantModel
    state: PlantState
    bus: int
    horizon_s: int
    terminal: Literal["zero", "schedule"] = "zero"
    terminal_window_s: int = 60
    certainty_equivalent: bool = False
    desired_m: Sequence[float] = ()

    def __post_init__(self) -> None:
        if not self.desired_m:
            track = self.model.desired_track(self.bus, self.state.t_s, max(self.horizon_s, 0))
            object.__setattr__(self, "desired_m", track)
        elif len(self.desired_m) != self.horizon_s + 1:
            raise ValueError(f"desired_m must hold horizon_s + 1 = {self.horizon_s + 1} positions, "
                             f"got {len(self.desired_m)}")


def exogenous_cost(model: PlantModel, state: PlantState, horizon_s: int) -> float:
    """``a1`` times the expected queues over the horizon if nobody boarded: no control changes it."""
    t0, end = state.t_s, state.t_s + horizon_s
    total = float(sum(state.queues)) * horizon_s
    first = (t0 // model.period + 1) * model.period
    for b in range(first, end, model.period):
        # a batch at second b is in the queues of seconds b .. end - 1
        total += (end - b) * sum(model.batch_distribution(m, b).mean for m in range(model.n_stops))
    return model.a1 * total


def solve(problem: LookaheadProblem) -> Plan:
    """Solve ``problem`` exactly; return the first level, the expected cost and the work done."""
    model, state, h = problem.model, problem.state, problem.bus
    bus = state.buses[h]
    root_options = model.feasible_levels(state, bus)
    if bus.mode == GARAGE or problem.horizon_s < 1:
        return Plan(root_options[0], 0.0, True, problem.horizon_s, 0, {root_options[0]: 0.0})
    if bus.mode == MOVE and _zone_out_of_reach(model, bus, problem.horizon_s):
        return _solve_cruise(problem, root_options)
    if bus.mode == MOVE and 0 not in root_options:
        plan = _solve_approach(problem, root_options)
        if plan is not None:
            return plan
    solver = _make_solver(problem)
    costs = {lv: solver.q_root(lv) for lv in root_options}
    best = min(costs, key=lambda lv: (costs[lv], lv))
    exo = exogenous_cost(model, state, problem.horizon_s)
    total = {lv: v + exo for lv, v in costs.items()}
    return Plan(best, total[best], costs[best] < _INF, problem.horizon_s, solver.nodes, total)


def _zone_out_of_reach(model: PlantModel, bus: BusState, horizon_s: int) -> bool:
    """True if, whatever the bus does, it neither reaches nor has to brake for its next zone.

    Then braking never binds inside the horizon and nothing random happens to this bus, so the
    program reduces to levels over time (:func:`_solve_cruise`), exactly.
    """
    step = model.lam * bus.traffic_mps
    n = model.n_levels
    distance = model.zone_start(bus) - bus.position_m
    return distance - (horizon_s - 1) * n * step - _EPS > step * (n * (n + 1) / 2 - 1) + _EPS


def _solve_cruise(problem: LookaheadProblem, root_options: tuple[int, ...]) -> Plan:
    """The moving bus far from its next stop: a program over (second, level) only.

    With ``P_j = P_0 + step * sum_{l<j} i_l``, the position terms of J are
    ``sum_j a2 (pd_j - P_0) - a2 step sum_l (N - 1 - l) i_l`` (plus the terminal term), so the
    position drops out of the state and each level's cost is ``a3 s(i) - w_l i``.
    """
    model, state = problem.model, problem.state
    bus = state.buses[problem.bus]
    n_sec = problem.horizon_s
    step = model.lam * bus.traffic_mps
    window = problem.terminal_window_s if problem.terminal == "schedule" else 0
    pd = problem.desired_m
    const = model.a2 * sum(p - bus.position_m for p in pd[:n_sec]) + model.a2 * window * (pd[n_sec] - bus.position_m)
    n_levels = model.n_levels
    sc = model.speed_cost
    nxt = [0.0] * (n_levels + 2)
    first: dict[int, float] = {}
    for j in range(n_sec - 1, -1, -1):
        w = model.a2 * step * (n_sec - 1 - j + window)
        if j == 0:
            first = {i: model.a3 * sc[i] - w * i + nxt[i] for i in root_options}
            break
        cur = [_INF] * (n_levels + 2)
        for prev in range(1, n_levels + 1):
            best = _INF
            for i in (prev - 1, prev, prev + 1):
                if 1 <= i <= n_levels:
                    v = model.a3 * sc[i] - w * i + nxt[i]
                    if v < best:
                        best = v
            cur[prev] = best
        nxt = cur
    exo = exogenous_cost(model, state, n_sec)
    total = {i: v + const + exo for i, v in first.items()}
    best_level = min(total, key=lambda i: (total[i], i))
    return Plan(best_level, total[best_level], True, n_sec, n_sec * n_levels, total)


def _expectation(outcomes: list[tuple[float, np.ndarray]]) -> np.ndarray:
    """``sum(p * values)`` over the outcomes, in their order (as the builtin ``sum`` adds them)."""
    total: np.ndarray | int = 0
    for p, values in outcomes:
        total = total + p * values
    assert isinstance(total, np.ndarray), "an expectation over no outcomes"
    return total


def entry_lattice(dist0: float, step: float) -> int:
    """Lattice steps from the bus to the first lattice point inside the zone (distance <= eps)."""
    r_star = max(1, int(np.ceil((dist0 - _EPS) / step)))
    while r_star > 1 and dist0 - (r_star - 1) * step <= _EPS:
        r_star -= 1
    while dist0 - r_star * step > _EPS:
        r_star += 1
    return r_star


def _solve_approach(problem: LookaheadProblem, root_options: tuple[int, ...]) -> Plan | None:
    """A moving bus that may reach its next zone but cannot leave it again within the horizon.

    The compiled grid over (second, lattice position, level), swept back between the batch
    times of the target stop: between two batches the target's queue is known, so each sweep is
    deterministic; at a batch the value arrays of its outcomes are averaged. The zone is entered
    at one lattice point only (the entering step is one lattice step), so the dwell depends on
    the arrival second and the queue: its value comes from :meth:`_Solver.arrival_value`.
    Returns None where the bus might depart again before the end (the general program then).
    """
    model, state = problem.model, problem.state
    bus = state.buses[problem.bus]
    n_sec, t0 = problem.horizon_s, state.t_s
    end = t0 + n_sec
    target = bus.stop
    ordinal_at = bus.ordinal + (1 if target == 0 else 0)
    if not (model.schedule_mode or target == 0):
        return None
    sched = model.timetable.scheduled(bus.index, ordinal_at, target)
    if sched is not None and sched[1] < end:
        return None
    n_levels = model.n_levels
    step = model.lam * bus.traffic_mps
    dist0 = model.zone_start(bus) - bus.position_m
    r_star = entry_lattice(dist0, step)
    r_max = min(r_star, n_sec * n_levels)
    solver = _make_solver(problem, relevant=[target])
    pd_rel = np.array(solver.pd, dtype=float) - bus.position_m
    speed_cost = np.array(model.speed_cost, dtype=float)
    weight = model.a2 * problem.terminal_window_s if problem.terminal == "schedule" else 0.0
    width = r_max + n_levels + 2
    terminal = np.repeat((weight * (pd_rel[n_sec] - np.arange(width) * step))[:, None], n_levels + 2, axis=1)
    first_arrival, reach, level = n_sec, 0, bus.level
    for j in range(1, n_sec):
        level = min(n_levels, level + 1)
        reach += level
        if reach >= r_star:
            first_arrival = j
            break
    pos_in_zone = bus.position_m + r_star * step
    batches = [j for j in range(1, n_sec) if (t0 + j) % model.period == 0]
    grid = Lattice(dist0, step, n_levels, r_max, pd_rel, model.a2, model.a3, speed_cost)
    memo: dict[tuple[int, float], np.ndarray] = {}

    def values_at(j: int, queue: float) -> np.ndarray:
        """Value array at second ``j`` with the target's queue ``queue`` (after j's batch)."""
        key = (j, queue)
        if key in memo:
            return memo[key]
        cut = next((b for b in batches if b > j), n_sec)
        if cut == n_sec:
            v_hi = terminal
        else:
            v_hi = _expectation([(p, values_at(cut, queue + g)) for g, p in solver.batch(target, t0 + cut)])
        arrival = np.full(n_sec, _INF)
        for jj in range(max(j, first_arrival), cut):
            arrival[jj] = solver.arrival_value(t0 + jj, pos_in_zone, queue)
        out = sweep_interval(j, cut, v_hi, grid, arrival)
        memo[key] = out
        return out

    q0 = float(state.queues[target])
    if n_sec == 1:
        v1 = terminal
    elif 1 in batches:
        v1 = _expectation([(p, values_at(1, q0 + g)) for g, p in solver.batch(target, t0 + 1)])
    else:
        v1 = values_at(1, q0)
    exo = exogenous_cost(model, state, n_sec)
    base = model.a2 * pd_rel[0]
    total = {lv: float(base + model.a3 * speed_cost[lv] + v1[lv, lv]) + exo for lv in root_options}
    best = min(total, key=lambda lv: (total[lv], lv))
    return Plan(best, total[best], total[best] < _INF, n_sec, solver.nodes + len(memo) * width * n_levels, total)


class _Dwell(NamedTuple):
    """A dwelling node of the general program: the bus at a stop at second ``k``, what the rules read.

    The node is its own memo key (the second is in it). With an origin-destination table
    (``alighting.od``) ``dest`` holds the riders on board by destination (a count a stop, as
    :attr:`~safestop.model.plant.BusState.onboard_to`); without one it is ``()``.
    """

    k: int
    pos_m: float
    stop: int
    ordinal: int
    arrival_key_s: int
    """The arrival second as far as the departure rule tells arrivals apart (:func:`.rules.arrival_key_s`)."""
    onboard: float
    to_alight: float
    board_credit: float
    """The boarding door's credit under the rate rule (:attr:`~safestop.model.plant.BusState.board_credit`)."""
    board_elapsed_s: int
    """With boarding times per rider: the boarding door's elapsed seconds (``BusState.board_elapsed_s``)."""
    alight_credit: float
    queues: tuple[float, ...]
    """The queues of the relevant stops, in the order of :attr:`_Solver.rel`."""
    dest: tuple[int, ...] = ()


class _Solver:
    """Memoised recursion over the nodes of one problem (the general program).

    A node holds the bus's state and the queues of the *relevant* stops: every stop the bus
    could reach within the horizon at its top speed. Their arrival batches are branched on when
    they happen, so a decision may depend on every queue it could observe, as the plant's
    policy does; the other stops' queues change nothing the bus can do (their cost is in
    :func:`exogenous_cost`). A moving node is :meth:`v_move`'s arguments, a dwelling node a
    :class:`_Dwell`. With an origin-destination table (``alighting.od``, :attr:`od`) both also hold
    the riders on board by destination, ``dest``; without one it is ``()`` and the rules' other
    branches run: one program for both.
    """

    def __init__(self, problem: LookaheadProblem, relevant: list[int] | None = None) -> None:
        model, state = problem.model, problem.state
        bus = state.buses[problem.bus]
        self.problem = problem
        self.model = model
        self.bus = bus
        self.t0 = state.t_s
        self.end = state.t_s + problem.horizon_s
        self.queues0 = list(state.queues)
        # c_to[m]: metres a second at level 1 on the segment ending at stop m. One speed for the
        # loop: the bus's traffic_mps throughout. Per-segment speeds: the bus's current segment at
        # its observed traffic_mps, every segment it departs onto within the horizon at c_s * f[h]
        # (the bus keeps its relative factor f; a new trip's draw is unknown and taken as the same).
        self.c_to = [bus.traffic_mps] * model.n_stops
        if model.segment_speeds is not None:
            self.c_to = [model.segment_mps(bus, (m - 1) % model.n_stops) for m in range(model.n_stops)]
            if bus.mode == MOVE:
                self.c_to[bus.stop] = bus.traffic_mps
        self.lam = model.lam
        self.n_levels = model.n_levels
        self.period = model.period
        self.pd = problem.desired_m
        self.move_memo: dict[tuple[object, ...], float] = {}
        self.dwell_memo: dict[_Dwell, float] = {}
        self._sched: dict[tuple[int, int], tuple[int, int] | None] = {}
        self._zone: dict[tuple[int, int], float] = {}
        self._batch: dict[tuple[int, int], list[tuple[float, float]]] = {}
        self._joint: dict[int, list[tuple[tuple[float, ...], float]]] = {}
        self.rel = relevant if relevant is not None else self._relevant_stops()
        self.slot = {m: i for i, m in enumerate(self.rel)}
        dist = model.scenario.alighting.distribution()
        self.alight_mean = dist.mean
        if problem.certainty_equivalent:
            self.alight = [(dist.mean, 1.0)]
        else:
            self.alight = list(zip(dist.values.tolist(), dist.probs.tolist(), strict=True))
        # The draw depends on the riders on board only at stops with a share (alighting shares, or a
        # terminal where everyone alights); elsewhere it is the paper's A.
        ali = model.scenario.alighting
        self.shared = [ali.share_at(m) is not None for m in range(model.n_stops)]
        # Boarding times per rider: the exact program branches each second of door work on whether
        # the boarding completes (the hazard of its elapsed seconds, the node's board_elapsed_s);
        # certainty-equivalent, the door is the rate rule's at the mean rate 1 / E[s].
        self.per_rider = model.board_time is not None and not problem.certainty_equivalent
        self.hazard = model.board_hazard
        self.random_board_time = model.board_time is not None and len(model.board_time.values) > 1
        # Origin-destination alighting: every node also holds the riders on board by destination
        # (observed at the root), changed by the rules as the plant changes them; () without a table.
        self.od = model.od
        self.dest0: tuple[int, ...] = bus.onboard_to if self.od else ()
        self._board_to: dict[tuple[int, int], list[tuple[tuple[int, ...], float]]] = {}
        if self.od and len(bus.onboard_to) != model.n_stops:
            raise ValueError(f"bus {bus.index}: BusState.onboard_to must hold the riders on board by "
                             f"destination ({model.n_stops} counts) with alighting.od")

    # The moving program's constants, computed as the rules compute them, once a problem needs
    # them (the shortcuts that call the program for a value or two never do).
    @cached_property
    def step_to(self) -> list[float]:
        """The lattice step (metres at level 1) on the segment ending at each stop."""
        return [self.lam * c for c in self.c_to]

    @cached_property
    def move_to(self) -> list[list[float]]:
        """``move_to[m][i]``: the metres a second at level ``i`` on the segment ending at stop ``m``."""
        return [[rules.move_m(i, self.lam, c) for i in range(self.n_levels + 1)] for c in self.c_to]

    @cached_property
    def speed_term(self) -> list[float]:
        """``a3 s(i)`` of each level ``i``: the speed term of J."""
        return [self.model.a3 * s for s in self.model.speed_cost]

    @property
    def nodes(self) -> int:
        """The distinct nodes solved so far (moving and dwelling)."""
        return len(self.move_memo) + len(self.dwell_memo)

    def alight_at(self, stop: int, onboard: float) -> list[tuple[float, float]]:
        """The alighting draw at ``stop`` with alighting shares, which depends on the riders on board.

        The rule's distribution (:func:`safestop.model.rules.alighting_distribution`, through the model's
        cache) or, certainty-equivalent, its mean; :func:`safestop.model.rules.riders_at_arrival` caps both.
        """
        if self.problem.certainty_equivalent:
            return [(rules.expected_alighting(onboard, self.model.scenario.alighting.share_at(stop), self.alight_mean),
                     1.0)]
        dist = self.model.alighting_distribution(stop, round(onboard))
        return list(zip(dist.values.tolist(), dist.probs.tolist(), strict=True))

    def _relevant_stops(self) -> list[int]:
        m, bus = self.model, self.bus
        reach = bus.position_m + self.problem.horizon_s * m.n_levels * m.lam * max(self.c_to)
        stops: list[int] = []
        stop, ordinal = bus.stop, bus.ordinal
        if bus.mode == DWELL:
            stops.append(stop)
            stop = (stop + 1) % m.n_stops
        for _ in range(m.n_stops):
            if self.zone_start(stop, ordinal) > reach:
                break
            if stop not in stops:
                stops.append(stop)
            if stop == 0:
                ordinal += 1
            stop = (stop + 1) % m.n_stops
        return stops

    # --- the model's data, cached ---------------------------------------------------------------
    def sched(self, ordinal: int, stop: int) -> tuple[int, int] | None:
        key = (ordinal, stop)
        if key not in self._sched:
            self._sched[key] = self.model.timetable.scheduled(self.bus.index, ordinal, stop)
        return self._sched[key]

    def zone_start(self, stop: int, ordinal: int) -> float:
        key = (stop, ordinal)
        start = self._zone.get(key)
        if start is None:
            m = self.model
            start = self._zone[key] = rules.zone_start_m(ordinal, stop, m.theta[stop], m.loop_m, m.delta)
        return start

    def batch(self, stop: int, t: int) -> list[tuple[float, float]]:
        """Distribution of the arrival batch at ``stop`` at time ``t`` (a batch time)."""
        key = (stop, t)
        if key not in self._batch:
            d = self.model.batch_distribution(stop, t)
            if self.problem.certainty_equivalent:
                self._batch[key] = [(d.mean, 1.0)]
            else:
                self._batch[key] = list(zip(d.values.tolist(), d.probs.tolist(), strict=True))
        return self._batch[key]

    def branch(self, k: int, queues: tuple[float, ...]) -> list[tuple[tuple[float, ...], float]]:
        """The relevant queues at second ``k`` after its arrival batch, with their probabilities."""
        if k >= self.end or k % self.period:
            return [(queues, 1.0)]
        joint = self._joint.get(k)
        if joint is None:
            joint = [((), 1.0)]
            for m in self.rel:
                joint = [((*inc, g), p * pg) for inc, p in joint for g, pg in self.batch(m, k)]
            self._joint[k] = joint
        return [(tuple(q + g for q, g in zip(queues, inc, strict=True)), p) for inc, p in joint]

    # --- values ---------------------------------------------------------------------------------
    def arrival_value(self, k: int, pos: float, queue: float) -> float:
        """Value of stopping in the zone at second ``k`` finding ``queue`` there (that second's cost in)."""
        fast = self._arrival_without_chance(k, pos, queue)
        if fast is None and self.per_rider and self.random_board_time:
            fast = self._arrival_renewal(k, pos, queue)
        if fast is not None:
            return fast
        bus = self.bus
        return self.q_move(k, pos, 1, bus.stop, bus.ordinal, bus.onboard, (queue,), self.dest0, 0)

    def _arrival_without_chance(self, k_a: int, pos: float, queue: float) -> float | None:
        """The arrival value when nothing random can matter before the horizon ends, else None.

        That is so when the bus cannot depart before the end (schedule rules, departure due after
        it), the queue cannot run out (it covers every boarding the doors allow) and the capacity
        cannot bind: then boardings follow the door rate exactly.
        """
        m, bus, end = self.model, self.bus, self.end
        stop = bus.stop
        ordinal = bus.ordinal + (1 if stop == 0 else 0)
        onboard = rules.riders_at_arrival(stop, bus.onboard, 0)[0]
        if not (m.schedule_mode or stop == 0):
            return None
        if self.per_rider and self.random_board_time:  # random boarding times: the door follows no rate
            return None
        sched = self.sched(ordinal, stop)
        if sched is not None and sched[1] < end:
            return None
        # One boarding time s for every rider is the rate rule at 1 / s, second for second
        # (rules.board_time_step), so the door rate below is exact for it too.
        boardings: list[tuple[int, int]] = []
        if sched is not None:
            # the door rate alone: a queue and a space that never run out
            credit, total = 0.0, 0.0
            for k in range(k_a, end):
                n, credit = rules.board_step(math.inf, math.inf, credit, m.board_rate, True)
                if n:
                    total += n
                    boardings.append((k, int(n)))
            if total > queue or onboard + total > m.capacity:
                return None
        value = m.a3 * m.speed_cost[0] + self.terminal(pos)
        dwell_speed = 0.0 if stop == 0 else m.a3 * m.speed_cost[0]
        for k in range(k_a, end):
            value += m.a2 * (self.pd[k - self.t0] - pos)
        value += dwell_speed * (end - 1 - k_a)
        for k, n in boardings:
            value -= m.a1 * n * (end - 1 - k)
        return value

    def _arrival_renewal(self, k_a: int, pos: float, queue: float) -> float | None:
        """The arrival value with random boarding times where only the door's own chance matters, else None.

        As :meth:`_arrival_without_chance`, but the door is a renewal process: when the bus cannot
        depart before the end and neither the queue nor the space can run out (they cover a
        boarding every shortest boarding time), the door works every second to the end, no
        control or other draw changes when boardings complete, and the queue's cost is linear in
        their number. So the value takes each second's chance that a boarding completes in it,
        from the distribution of the door's elapsed seconds (a Markov chain through the hazards),
        which is the exact expectation the general program would branch its way to.
        """
        m, bus, end = self.model, self.bus, self.end
        stop = bus.stop
        if not (m.schedule_mode or stop == 0):
            return None
        sched = self.sched(bus.ordinal + (1 if stop == 0 else 0), stop)
        if sched is None or sched[1] < end:
            return None
        assert m.board_time is not None
        most = (end - k_a) // int(m.board_time.values[0])  # boardings the door can complete at most
        if most > queue or rules.riders_at_arrival(stop, bus.onboard, 0)[0] + most > m.capacity:
            return None
        hazard = self.hazard
        elapsed = {0: 1.0}  # the door's elapsed seconds at the start of a second, and their chances
        value = m.a3 * m.speed_cost[0] + self.terminal(pos)
        dwell_speed = 0.0 if stop == 0 else m.a3 * m.speed_cost[0]
        for k in range(k_a, end):
            value += m.a2 * (self.pd[k - self.t0] - pos)
            done, later = 0.0, {}
            for e, p in elapsed.items():
                h = hazard[e + 1]
                done += p * h
                if h < 1.0:
                    later[e + 1] = p * (1.0 - h)
            later[0] = later.get(0, 0.0) + done
            elapsed = later
            value -= m.a1 * done * (end - 1 - k)
        return value + dwell_speed * (end - 1 - k_a)

    def terminal(self, position: float) -> float:
        if self.problem.terminal == "zero":
            return 0.0
        return self.model.a2 * self.problem.terminal_window_s * (self.pd[-1] - position)

    def q_root(self, level: int) -> float:
        bus = self.bus
        queues = tuple(float(self.queues0[m]) for m in self.rel)
        if bus.mode == MOVE:
            return self.q_move(self.t0, bus.position_m, bus.level, bus.stop, bus.ordinal, bus.onboard, queues,
                               self.dest0, level)
        assert bus.mode == DWELL
        board_credit, elapsed = bus.board_credit, bus.board_elapsed_s
        if self.model.board_time is not None and not self.per_rider:
            # certainty-equivalent door at the mean rate: the elapsed seconds as a share of a mean boarding
            board_credit, elapsed = min(1.0, elapsed * self.model.board_rate), 0
        node = _Dwell(self.t0, bus.position_m, bus.stop, bus.ordinal,
                      self.arrival_key(bus.arrival_s, bus.stop, bus.ordinal), bus.onboard, bus.to_alight,
                      board_credit, elapsed, bus.alight_credit, queues, self.dest0)
        return self.q_dwell(node, level)

    def v_move(self, k: int, pos: float, level: int, stop: int, ordinal: int, onboard: float,
               queues: tuple[float, ...], dest: tuple[int, ...]) -> float:
        """Value of a moving node at second ``k``: its arguments are the node (its memo key).

        With ``alighting.od`` ``dest`` is the riders on board by destination, as :attr:`_Dwell.dest`.
        """
        if k == self.end:
            return self.terminal(pos)
        key = (k, pos, level, stop, ordinal, onboard, queues, dest)
        memo = self.move_memo
        best = memo.get(key)
        if best is not None:
            return best
        distance = self.zone_start(stop, ordinal) - pos
        best = _INF
        for i in rules.moving_levels(level, self.n_levels, distance, self.step_to[stop]):
            v = self.q_move(k, pos, level, stop, ordinal, onboard, queues, dest, i)
            if v < best:
                best = v
        memo[key] = best
        return best

    def q_move(self, k: int, pos: float, level: int, stop: int, ordinal: int, onboard: float,
               queues: tuple[float, ...], dest: tuple[int, ...], i: int) -> float:
        """Value of choosing level ``i`` for a moving bus at second ``k``."""
        cost = self.model.a2 * (self.pd[k - self.t0] - pos) + self.speed_term[i]
        if i:
            nxt = pos + self.move_to[stop][i]
            if k + 1 >= self.end or (k + 1) % self.period:  # no arrival batch: the one branch of branch()
                return cost + self.v_move(k + 1, nxt, i, stop, ordinal, onboard, queues, dest)
            return cost + sum(p * self.v_move(k + 1, nxt, i, stop, ordinal, onboard, q, dest)
                              for q, p in self.branch(k + 1, queues))
        # Stopping: the bus dwells from this second on.
        if self.od:
            # exactly the riders bound for the stop alight (the depot empties the bus): no draw
            on, off, dest = rules.od_arrival(stop, onboard, dest)
            at = ordinal + (stop == 0)
            return cost + self.serve(_Dwell(k, pos, stop, at, self.arrival_key(k, stop, at), on, off, 0.0, 0,
                                            0.0, queues, dest))
        if stop == 0:
            riders, to_alight = rules.riders_at_arrival(0, onboard, 0.0)
            key = self.arrival_key(k, 0, ordinal + 1)
            return cost + self.serve(_Dwell(k, pos, 0, ordinal + 1, key, riders, to_alight, 0.0, 0, 0.0, queues,
                                            dest))
        total = 0.0
        key = self.arrival_key(k, stop, ordinal)
        for a, pa in self.alight_at(stop, onboard) if self.shared[stop] else self.alight:
            riders, to_alight = rules.riders_at_arrival(stop, onboard, a)
            total += pa * self.serve(_Dwell(k, pos, stop, ordinal, key, riders, to_alight, 0.0, 0, 0.0, queues,
                                               dest))
        return cost + total

    def arrival_key(self, arrival_s: int, stop: int, ordinal: int) -> int:
        """The arrival second a dwelling node holds (:func:`safestop.model.rules.arrival_key_s`)."""
        sched = self.sched(ordinal, stop)
        if sched is None:
            return arrival_s
        m = self.model
        return rules.arrival_key_s(arrival_s, sched[0], sched[1], m.extra_dwell, m.schedule_mode or stop == 0,
                                   m.late_from)

    def v_dwell(self, node: _Dwell) -> float:
        """Value of a dwelling node: the best of the rules' departure options."""
        if node.k == self.end:
            return self.terminal(node.pos_m)
        memo = self.dwell_memo
        best = memo.get(node)
        if best is not None:
            return best
        best = _INF
        for option in self.departure_options(node):
            v = self.q_dwell(node, option)
            if v < best:
                best = v
        memo[node] = best
        return best

    def departure_options(self, node: _Dwell) -> tuple[int, ...]:
        """The rules' departure options (:func:`safestop.model.rules.departure_option`) of ``node``."""
        stop = node.stop
        sched = self.sched(node.ordinal, stop)
        if sched is None:
            return (0,)
        m = self.model
        to_alight = node.to_alight
        done = rules.doors_done(to_alight, node.queues[self.slot[stop]], node.onboard, m.capacity)
        return rules.OPTIONS[rules.departure_option(
            node.k, node.arrival_key_s, sched[0], sched[1], to_alight, done, m.schedule_mode or stop == 0,
            m.extra_dwell, m.max_hold, m.max_late_dwell, m.late_from)]

    def q_dwell(self, node: _Dwell, option: int) -> float:
        """Value of a dwelling node's departure ``option`` (1: depart, 0: stay)."""
        m = self.model
        k, pos, stop = node.k, node.pos_m, node.stop
        cost = m.a2 * (self.pd[k - self.t0] - pos)
        if stop != 0:
            cost += m.a3 * m.speed_cost[option]
        if option == 1:
            nxt_stop = (stop + 1) % m.n_stops
            nxt = pos + self.move_to[nxt_stop][1]  # onto the next segment, at its step
            dest = node.dest
            if self.od:
                # riders a forced departure did not let off alight at the next stop
                dest = rules.od_depart(dest, int(node.to_alight), nxt_stop)
            if k + 1 >= self.end or (k + 1) % self.period:  # no arrival batch
                return cost + self.v_move(k + 1, nxt, 1, nxt_stop, node.ordinal, node.onboard, node.queues, dest)
            return cost + sum(p * self.v_move(k + 1, nxt, 1, nxt_stop, node.ordinal, node.onboard, q, dest)
                              for q, p in self.branch(k + 1, node.queues))
        return cost + self.serve(node)

    def serve(self, node: _Dwell) -> float:
        """One second of alighting and boarding, then the next second's value.

        The boarding door is the rate rule's, or with boarding times per rider a branch on whether
        the boarding in progress completes: ``node.board_elapsed_s`` is the door's elapsed seconds,
        what the controller observes (not the rider's time), and a second of door work completes the
        boarding with the hazard ``P(s = e | s >= e)`` of the elapsed seconds ``e`` after it
        (:func:`safestop.model.rules.boarding_hazard`). With ``alighting.od`` the boarders'
        destinations are branched on too (:meth:`board_outcomes`).
        """
        m = self.model
        (k, pos, stop, ordinal, arrival_s, onboard, to_alight, board_credit, elapsed_s, alight_credit, queues,
         dest) = node
        n, alight_credit = rules.alight_step(to_alight, alight_credit, m.alight_rate)
        if n:
            to_alight -= n
            onboard -= n
        slot = self.slot[stop]
        queue = queues[slot]
        scheduled = self.sched(ordinal, stop) is not None
        doors: list[tuple[float, float, float, int]]  # (chance, riders on, the door's credit, its elapsed seconds)
        if self.per_rider:
            worked = rules.board_time_step(queue, m.capacity - onboard, elapsed_s, scheduled)
            if worked:
                h = self.hazard[worked]
                doors = []
                for done, chance in ((True, h), (False, 1.0 - h)):
                    if chance > 0.0:
                        riders_on, elapsed = rules.board_time_end(worked, done)
                        doors.append((chance, riders_on, 0.0, elapsed))
            else:
                doors = [(1.0, 0, 0.0, 0)]
        else:
            on, credit = rules.board_step(queue, m.capacity - onboard, board_credit, m.board_rate, scheduled)
            doors = [(1.0, on, credit, 0)]
        total = 0.0
        for p_door, boarded, credit, elapsed in doors:
            value, riders, q_now = 0.0, onboard, queues
            if boarded:
                riders = onboard + boarded
                q_now = (*queues[:slot], queue - boarded, *queues[slot + 1:])
                value = -m.a1 * boarded * (self.end - 1 - k)
            branches = self.branch(k + 1, q_now)
            if boarded and self.od:  # the expectation also over the boarders' destinations
                after = sum(pb * sum(p * self.v_dwell(_Dwell(k + 1, pos, stop, ordinal, arrival_s, riders, to_alight,
                                                             credit, elapsed, alight_credit, q, to))
                                     for q, p in branches)
                            for to, pb in self.board_outcomes(stop, int(boarded), dest))
            else:
                after = sum(p * self.v_dwell(_Dwell(k + 1, pos, stop, ordinal, arrival_s, riders, to_alight, credit,
                                                    elapsed, alight_credit, q, dest)) for q, p in branches)
            total += p_door * (value + after)
        return total

    def board_outcomes(self, stop: int, n: int, dest: tuple[int, ...]) -> list[tuple[tuple[int, ...], float]]:
        """With ``alighting.od``: ``dest`` after ``n`` riders board at ``stop`` together, with its probability.

        Each rider's destination is a draw of the stop's row (:func:`safestop.model.rules.destination_distribution`,
        as the plant draws it), exactly also for a certainty-equivalent problem (a destination has no
        mean). Only destinations the bus may reach within the horizon (the relevant stops) are kept:
        the other stops' alighting changes nothing here, and the depot empties the bus whoever is bound
        for it, so outcomes that differ only there are merged.
        """
        key = (stop, n)
        joint = self._board_to.get(key)
        if joint is None:
            dists = self.model.destinations
            assert dists is not None
            dist = dists[stop]
            single: dict[int, float] = {}
            for j, p in zip(dist.values.tolist(), dist.probs.tolist(), strict=True):
                jj = j if j and j in self.slot else -1
                single[jj] = single.get(jj, 0.0) + p
            combos: dict[tuple[int, ...], float] = {(): 1.0}
            for _ in range(n):
                nxt: dict[tuple[int, ...], float] = {}
                for stops, p in combos.items():
                    for j, pj in single.items():
                        combo = tuple(sorted((*stops, j))) if j >= 0 else stops
                        nxt[combo] = nxt.get(combo, 0.0) + p * pj
                combos = nxt
            joint = list(combos.items())
            self._board_to[key] = joint
        return [(rules.od_board(dest, stops), p) for stops, p in joint]


def _make_solver(problem: LookaheadProblem, relevant: list[int] | None = None) -> _Solver:
    """The general program for ``problem`` (with an origin-destination table or not)."""
    return _Solver(problem, relevant)
