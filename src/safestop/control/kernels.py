"""Compiled inner loops of the controller (Numba).

``sweep_interval`` is the backward pass of the program for a moving bus over a grid of
(second, lattice position, level): positions lie on the lattice ``P0 + r * lam * c`` because
every level moves a whole number of lattice steps a second. A node inside the zone must stop;
its value is the expected value of dwelling from that second on, computed outside and passed in
``arrival``.

The rules are :mod:`safestop.model.rules`' own functions compiled with Numba (``_braking_ok`` is
``njit(rules.braking_ok)``, and so on), so a kernel applies exactly the rule the plant applies. The
constants of a problem travel in two parameter structs, :class:`Lattice` (the moving bus's grid and
the weights of its cost) and :class:`DwellParams` (one stop's doors, timetable and cost terms):
``typing.NamedTuple`` classes, which are frozen, typed and passed to compiled code as Numba tuples.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple, cast

import numpy as np
from numba import njit

from safestop.model import rules

__all__ = ["DwellParams", "Lattice", "fluid_arrivals", "fluid_dwell", "segment_sweep", "sweep_interval", "warm_up"]

_EPS = rules.EPS
# The rules compiled; the casts give mypy their signatures at the real (float) types compiled here.
_braking_ok = cast(Callable[[int, float, float], bool], njit(cache=True)(rules.braking_ok))
_alight_step = cast(Callable[[float, float, float], tuple[float, float]], njit(cache=True)(rules.alight_step))
_board_step = cast(Callable[[float, float, float, float, bool], tuple[float, float]],
                   njit(cache=True)(rules.board_step))
_doors_done = cast(Callable[[float, float, float, float], bool], njit(cache=True)(rules.doors_done))
_departure_option = cast(Callable[[int, int, int, int, float, bool, bool, int, int, int, int], int],
                         njit(cache=True)(rules.departure_option))
_STAY = rules.STAY


class Lattice(NamedTuple):
    """A moving bus's grid: lattice ``r`` is ``r * step_m`` past the grid's base.

    ``dist0_m`` is from the base to the zone of the stop ahead, ``r_max`` the lattice point where
    the bus enters it; ``pd_rel[j]`` is pd at second ``j`` minus the base; ``speed_cost[i]`` the
    speed term of J for level ``i`` (weighted by ``a3``), ``a2`` the position weight.
    """

    dist0_m: float
    step_m: float
    n_levels: int
    r_max: int
    pd_rel: np.ndarray
    a2: float
    a3: float
    speed_cost: np.ndarray


class DwellParams(NamedTuple):
    """One stop as the fluid dwell sees it: doors, riders on arrival, timetable and cost terms.

    Times are seconds from the problem's start, so a late bus's scheduled times are negative;
    ``can_board`` says the bus has a trip there (it boards and departs; without one it stays).
    ``timetable_rule`` is :func:`safestop.model.rules.departure_option`'s. ``board_rate`` is the
    boarding door's rate; with boarding times per rider the mean rate ``1 / E[s]`` (certainty
    equivalence: the fluid door, docs/controller.md).
    """

    board_rate: float
    alight_rate: float
    capacity: float
    can_board: bool
    onboard: float
    to_alight: float
    sched_arrival_s: int
    sched_departure_s: int
    timetable_rule: bool
    extra_dwell_s: int
    max_hold_s: int
    max_late_dwell_s: int
    late_from_s: int
    a1: float
    a2: float
    dwell_speed_cost: float
    arrival_speed_cost: float


@njit(cache=True)
def _best_levels(cur: np.ndarray, nxt: np.ndarray, r: int, n_levels: int, dist: float, step: float, base: float,
                 a3: float, speed_cost: np.ndarray) -> None:
    """The Bellman step of a moving bus at lattice point ``r``: for each previous level, the best next one.

    ``cur[r, prev]`` becomes the least, over the levels ``prev - 1 .. prev + 1`` the rules allow
    (1 to ``n_levels``, and braking still possible over ``dist``), of the second's cost ``base`` plus
    the speed term plus the value ``nxt`` one second on. Both sweeps share it.
    """
    for prev in range(1, n_levels + 1):
        best = np.inf
        for i in range(prev - 1, prev + 2):
            if i < 1 or i > n_levels or not _braking_ok(i, dist, step):
                continue
            v = base + a3 * speed_cost[i] + nxt[r + i, i]
            if v < best:
                best = v
        cur[r, prev] = best


@njit(cache=True)
def sweep_interval(j_lo: int, j_hi: int, v_hi: np.ndarray, grid: Lattice, arrival: np.ndarray) -> np.ndarray:
    """Sweep the moving bus's values back from second ``j_hi`` (``v_hi[r, level]``) to ``j_lo``.

    ``grid.pd_rel[j]`` is pd minus the bus's position at second 0; ``arrival[j]`` is the value of
    being in the zone at second j (that second's cost included). Lattice ``r`` is reachable at
    second ``j`` only for ``r <= j * n_levels``; other cells are left as they are.
    """
    n_levels, r_max, step, dist0 = grid.n_levels, grid.r_max, grid.step_m, grid.dist0_m
    pd_rel, a2, a3, speed_cost = grid.pd_rel, grid.a2, grid.a3, grid.speed_cost
    width = v_hi.shape[0]
    nxt = v_hi.copy()
    cur = v_hi.copy()
    for j in range(j_hi - 1, j_lo - 1, -1):
        top = min(r_max, j * n_levels, width - n_levels - 2)
        # every level moves at least one lattice step a second: from lattice 0 at second 0 the
        # bus is at lattice j or beyond at second j (or already in the zone, at r_max)
        for r in range(min(j, r_max), top + 1):
            dist = dist0 - r * step
            if dist <= _EPS:
                v = arrival[j]
                for i in range(n_levels + 2):
                    cur[r, i] = v
                continue
            base = a2 * (pd_rel[j] - r * step)
            _best_levels(cur, nxt, r, n_levels, dist, step, base, a3, speed_cost)
        nxt, cur = cur, nxt
    return nxt


@njit(cache=True)
def segment_sweep(
    n_sec: int, grid: Lattice, arrival: np.ndarray, terminal_weight: float, j_min: int, fixed_start: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """The same backward pass for a segment that starts at lattice 0, returning two tables.

    ``first[i]`` is the value at second 1 of lattice ``i`` at level ``i`` (what a bus at lattice
    0 reaches by choosing level ``i`` at second 0); ``depart[j]`` the value at second ``j`` of
    lattice 1 at level 1 (a bus that left the segment's start, its stop, at second ``j - 1``).
    The bus cannot be on the segment before second ``j_min``: the sweep stops there (``first``
    is only filled when ``j_min`` is 1) and lattice ``r`` is reachable from ``j_min + r / n`` on;
    ``fixed_start`` says the bus is at lattice 0 at second 0 (the segment the bus is on now).
    """
    n_levels, r_max, step, dist0 = grid.n_levels, grid.r_max, grid.step_m, grid.dist0_m
    pd_rel, a2, a3, speed_cost = grid.pd_rel, grid.a2, grid.a3, grid.speed_cost
    width = r_max + n_levels + 2
    nxt = np.empty((width, n_levels + 2))
    cur = np.empty((width, n_levels + 2))
    for r in range(width):
        term = terminal_weight * (pd_rel[n_sec] - r * step)
        for i in range(n_levels + 2):
            nxt[r, i] = term
    depart = np.full(n_sec + 1, np.inf)
    depart[n_sec] = nxt[1, 1]
    first = np.full(n_levels + 1, np.inf)
    for j in range(n_sec - 1, max(j_min, 1) - 1, -1):
        top = min(r_max, max((j - j_min + 1) * n_levels, 1))
        # a segment entered at lattice 0 at second 0 is at lattice j or beyond at second j
        low = min(j, r_max) if fixed_start else 0
        for r in range(low, top + 1):
            dist = dist0 - r * step
            base = a2 * (pd_rel[j] - r * step)
            if dist <= _EPS:
                v = arrival[j]
                for i in range(n_levels + 2):
                    cur[r, i] = v
                continue
            _best_levels(cur, nxt, r, n_levels, dist, step, base, a3, speed_cost)
        depart[j] = cur[1, 1]
        nxt, cur = cur, nxt
        if j == 1:
            for i in range(1, n_levels + 1):
                first[i] = nxt[i, i]
    if n_sec == 1:
        for i in range(1, n_levels + 1):
            first[i] = nxt[i, i]
    depart[0] = np.inf
    return first, depart


@njit(cache=True)
def fluid_dwell(
    n_sec: int, j_arr: int, pd_rel: np.ndarray, queue0: float, arrivals_mean: np.ndarray, p: DwellParams,
) -> tuple[float, int]:
    """Certainty-equivalent dwell from second ``j_arr``: (cost until it departs, departure second).

    Queue and riders are real numbers, arrivals their expected values (``arrivals_mean[j]`` is
    the expected batch at second ``j``, 0 between batches), boarding and alighting follow the door
    rules; the departure rule is the plant's, taking "the policy may release it" (headway mode) as
    "it leaves". The departure second is ``n_sec`` if the bus is still dwelling at the end.
    ``pd_rel[j]`` is pd minus the stop position. Savings count ``a1`` times the seconds left.
    """
    q = queue0
    onboard = p.onboard
    to_alight = p.to_alight
    bc = 0.0
    ac = 0.0
    cost = 0.0
    j = j_arr
    while j < n_sec:
        if j > j_arr:
            # the departure rule, evaluated at the start of second j (after that second's arrivals)
            if p.can_board:  # a trip to run from here (scheduled times may be past: a late bus)
                done = _doors_done(to_alight, q, onboard, p.capacity)
                option = _departure_option(j, j_arr, p.sched_arrival_s, p.sched_departure_s, to_alight, done,
                                           p.timetable_rule, p.extra_dwell_s, p.max_hold_s, p.max_late_dwell_s,
                                           p.late_from_s)
                if option != _STAY:
                    return cost, j
            cost += p.a2 * pd_rel[j] + p.dwell_speed_cost
        else:
            cost += p.a2 * pd_rel[j] + p.arrival_speed_cost
        n, ac = _alight_step(to_alight, ac, p.alight_rate)
        if n > 0:
            to_alight -= n
            onboard -= n
        n, bc = _board_step(q, p.capacity - onboard, bc, p.board_rate, p.can_board)
        if n > 0:
            onboard += n
            q -= n
            cost -= p.a1 * n * (n_sec - 1 - j)
        j += 1
        if j < n_sec:
            q += arrivals_mean[j]
    return cost, n_sec


@njit(cache=True)
def fluid_arrivals(
    n_sec: int, j_first: int, j_last: int, pd_rel: np.ndarray, queue_values: np.ndarray, queue_probs: np.ndarray,
    arrivals_mean: np.ndarray, p: DwellParams, leave_cost: float, terminal_weight: float, depart_next: np.ndarray,
    out: np.ndarray,
) -> None:
    """Fill ``out[j]``, the value of arriving at the stop at second ``j``, for ``j_first <= j <= j_last``.

    The fluid dwell from each arrival second, then leaving (``leave_cost`` plus the next segment's
    ``depart_next``) or, still dwelling at the end, the terminal cost; in expectation over the queue
    the bus finds on arrival: ``queue_values[j, k]`` with probability ``queue_probs[j, k]`` (zero
    pads the rows). The arrival queue is not replaced by its mean because the departure rule is not
    smooth in it: whether a late bus is still boarding when the next batch arrives (and takes it
    along, instead of leaving it for the next trip, past the horizon) turns on the last rider, and
    the mean queue made that certain where the plant's queue makes it a chance (docs/controller.md).
    """
    for j in range(j_first, min(j_last + 1, n_sec)):
        value = 0.0
        for k in range(queue_values.shape[1]):
            prob = queue_probs[j, k]
            if prob <= 0.0:
                continue
            cost, j_dep = fluid_dwell(n_sec, j, pd_rel, queue_values[j, k], arrivals_mean, p)
            if j_dep >= n_sec:
                value += prob * (cost + terminal_weight * pd_rel[n_sec])
            else:
                value += prob * (cost + p.a2 * pd_rel[j_dep] + leave_cost + depart_next[j_dep + 1])
        out[j] = value


_warm = False


def warm_up() -> None:
    """Compile (or load from Numba's cache) every kernel now, outside any timed decision."""
    global _warm
    if _warm:
        return
    sc = np.array([3.25, 1.25, 0.25, 0.25, 1.25])
    pd = np.zeros(4)
    arrival = np.zeros(3)
    grid = Lattice(5.0, 2.5, 4, 2, pd, 0.1, 1.0, sc)
    sweep_interval(1, 3, np.zeros((8, 6)), grid, arrival)
    segment_sweep(3, grid, arrival, 0.0, 1, True)
    dwell = DwellParams(0.5, 0.5, 10.0, True, 0.0, 0.0, 1, 2, True, 0, 0, 60, 0, 1.0, 0.1, 1.0, 1.0)
    fluid_arrivals(3, 1, 2, pd, np.ones((4, 1)), np.ones((4, 1)), np.zeros(4), dwell, 0.25, 0.0, np.zeros(4),
                   np.zeros(3))
    _warm = True
