"""SPEC.md's rules, each written once, as plain functions of plain numbers.

Every part of the code that applies a rule calls the function here: the plant
(:func:`safestop.model.plant.advance`, and so :func:`~safestop.model.plant.transition` and the SUMO plant), the
exact dynamic program (:mod:`safestop.control.dp`) and the aggregated program
(:mod:`safestop.control.trip`) call them as Python; the compiled kernels
(:mod:`safestop.control.kernels`) compile these same functions with Numba
(``numba.njit(rules.braking_ok)``), so the rule's text exists once.

The functions take numbers, not objects, for two reasons: Numba compiles them, and the plant calls
them for every bus every second, where building an argument object per call would cost more than the
rule. Counts are ``int`` in the plant and ``float`` in the controller's fluid and expected values; the
arithmetic is written so that both give the same numbers where both are whole (a queue is "empty"
below :data:`EPS`, which for whole numbers means 0).

The alighting draw's distribution (:func:`alighting_distribution`) is the one rule that returns an
object: with alighting shares it depends on the riders on board, and the exact programs enumerate it.

A bus's *level* is an integer index: speed ``u = level * lam``, ``u * c`` metres a second. With
per-segment speeds (SPEC.md, "Segment speeds") ``c`` is the segment's: ``c_s * f[h]``
(:func:`segment_mps`), fixed from the bus's departure onto the segment to its stop at the next.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TypeVar

from safestop.model.distributions import CountDistribution, binomial_pmf

__all__ = [
    "CHOOSE",
    "DEPART",
    "EPS",
    "MAX_HORIZON_S",
    "OPTIONS",
    "STAY",
    "alight_step",
    "alighting_distribution",
    "arrival_key_s",
    "board_step",
    "board_time_end",
    "board_time_step",
    "boarding_hazard",
    "braking_ok",
    "departure_option",
    "destination_distribution",
    "doors_done",
    "expected_alighting",
    "move_m",
    "moving_levels",
    "od_arrival",
    "od_board",
    "od_depart",
    "riders_at_arrival",
    "segment_mps",
    "speed_cost",
    "zone_start_m",
]

EPS = 1e-9
"""Tolerance of every comparison of positions and of real-valued (fluid) counts."""

MAX_HORIZON_S = 600
"""The longest look-ahead anything plans over, in seconds (a policy's horizon, the whole-trip horizon)."""

Count = TypeVar("Count", int, float)
"""A number of riders: whole in the plant, real in the controller's expected (fluid) values."""

STAY, DEPART, CHOOSE = 0, 1, 2
"""Departure options of a dwelling bus: it must stay, it must leave, or the policy chooses."""

OPTIONS: tuple[tuple[int, ...], ...] = ((0,), (1,), (0, 1))
"""The feasible levels of each departure option (level 1: depart now, 0: stay)."""


# --- the zone and braking ---------------------------------------------------------------------------


def zone_start_m(ordinal: int, stop: int, stop_position_m: float, loop_m: float, delta_m: float) -> float:
    """Cumulative position where the zone of ``stop`` begins on the bus's ``ordinal``-th loop.

    The zone is ``theta - delta <= P < theta + delta``; the depot (stop 0, at 0 m) is the end of a
    loop, so its zone on loop ``ordinal`` is the one around ``(ordinal + 1) * L``.
    """
    return ordinal * loop_m + (stop_position_m if stop else loop_m) - delta_m


def braking_ok(level: int, distance_m: float, step_m: float) -> bool:
    """Whether a bus choosing ``level`` now, ``distance_m`` before the zone, can still enter it at lam.

    Braking one step a second from ``level`` covers ``lam c (level + (level - 1) + ... + 2)`` metres
    before the bus moves at level 1, which must all fit before the zone (``step_m = lam * c``).
    """
    if level <= 1:
        return True
    return step_m * (level * (level + 1) / 2 - 1) < distance_m - EPS


def moving_levels(level: int, n_levels: int, distance_m: float, step_m: float) -> tuple[int, ...]:
    """The levels a moving bus at ``level``, ``distance_m`` before its next zone, may choose.

    In the zone (``distance_m <= EPS``) it stops (0). Elsewhere the level changes by at most one
    step, stays within ``[1, n_levels]`` and keeps the bus able to brake (:func:`braking_ok`).
    """
    if distance_m <= EPS:
        return (0,)
    # The braking distance grows with the level, so if the highest candidate can still brake,
    # every lower one can: one check in the usual case, far from the zone. (Conditional
    # expressions rather than min/max: the plant asks this for every moving bus every second.)
    high = level + 1 if level < n_levels else n_levels
    while high > 1 and not braking_ok(high, distance_m, step_m):
        high -= 1
    low = level - 1 if level > 1 else 1
    if high - low == 2:
        return (low, low + 1, high)
    if high - low == 1:
        return (low, high)
    return (low,) if high == low else ()


def move_m(level: int, lam: float, traffic_mps: float) -> float:
    """Metres a bus moves in one second at ``level`` (``u * c``)."""
    return level * lam * traffic_mps


def segment_mps(segment_speed_mps: float, traffic_draw_mps: float, factor_mps: float) -> float:
    """``c_s * f[h]``: a bus's metres a second at level 1 on a segment with its own speed ``c_s``.

    The relative traffic factor ``f[h]`` is the bus's draw of ``traffic.factor_mps``'s
    distribution over ``factor_mps`` itself, so a fixed factor gives ``f = 1`` exactly and ``c_s``
    unchanged. The bus departs onto the segment with this step and keeps it to the next stop, so
    braking for that stop's zone (:func:`braking_ok`) uses one step throughout.
    """
    return segment_speed_mps * (traffic_draw_mps / factor_mps)


# --- doors ------------------------------------------------------------------------------------------


def alighting_distribution(onboard: int, share: float | None, paper: CountDistribution) -> CountDistribution:
    """The distribution of the alighting draw of a bus stopping at a street stop with ``onboard`` riders.

    Without alighting shares (``share`` None) it is the paper's ``A`` (``paper``), the same at every
    stop and for any load. With the stop's share (SPEC.md's extension for real routes) each rider on
    board alights independently with probability ``share``: Binomial(``onboard``, ``share``). The
    plant draws it from the bus's per-visit uniform, the exact programs take its expectation, and
    :func:`riders_at_arrival` caps it either way.
    """
    if share is None:
        return paper
    return binomial_pmf(int(onboard), share)


def destination_distribution(row: Sequence[float]) -> CountDistribution:
    """Where a rider boarding at a stop alights, with an origin-destination table: its row normalised.

    ``row[j]`` counts (or shares) the riders from that stop who alight at stop ``j``; the values of
    the distribution are stop indices (0 is the depot, the end of the trip). The plant draws a
    rider's destination from it as the rider boards (the k-th boarder at the stop takes uniform k of
    the stop's destination stream); the exact program and the oracle branch over it at the same
    moment, since the destination is observed from then on.
    """
    total = float(sum(row))
    return CountDistribution.from_pmf(list(range(len(row))), [float(x) / total for x in row])


def od_arrival(stop: int, onboard: Count, onboard_to: tuple[int, ...]) -> tuple[Count, int, tuple[int, ...]]:
    """(riders on board, riders to alight, riders on board by destination) when a bus stops, with an OD table.

    ``onboard_to[j]`` is the bus's riders bound for stop ``j`` who are not yet at the door. At a street
    stop the riders to alight are exactly those bound for it (no draw; they leave ``onboard_to`` for
    the door, so ``onboard == sum(onboard_to) + to_alight`` throughout); the depot empties the bus, as
    :func:`riders_at_arrival` has it.
    """
    if stop == 0:
        return 0, 0, (0,) * len(onboard_to)
    k = onboard_to[stop]
    if not k:
        return onboard, 0, onboard_to
    return onboard, k, (*onboard_to[:stop], 0, *onboard_to[stop + 1:])


def od_board(onboard_to: tuple[int, ...], destinations: Sequence[int]) -> tuple[int, ...]:
    """``onboard_to`` after riders bound for ``destinations`` (one stop index a rider) board."""
    if not destinations:
        return onboard_to
    out = list(onboard_to)
    for j in destinations:
        out[j] += 1
    return tuple(out)


def od_depart(onboard_to: tuple[int, ...], to_alight: int, next_stop: int) -> tuple[int, ...]:
    """``onboard_to`` of a bus departing with ``to_alight`` riders it did not let off (a forced departure).

    They alight at the next stop instead (the depot, if that is next): the plant retargets them, so
    every rider leaves the bus at the first stop where the door is open long enough.
    """
    if not to_alight:
        return onboard_to
    return (*onboard_to[:next_stop], onboard_to[next_stop] + to_alight, *onboard_to[next_stop + 1:])


def expected_alighting(onboard: float, share: float | None, paper_mean: float) -> float:
    """The mean of :func:`alighting_distribution` (before the cap), as the aggregated program reads it.

    ``onboard`` may be real (an expected load): the share's mean ``share * onboard`` is linear in it.
    """
    return paper_mean if share is None else share * onboard


def riders_at_arrival(stop: int, onboard: Count, alighting_draw: Count) -> tuple[Count, Count]:
    """(riders on board, riders to alight) when a bus stops at ``stop`` with ``onboard`` riders.

    At a street stop the alighting draw is capped by the riders on board; the depot is the terminal:
    every rider leaves on arrival, so the layover is all the next trip's.
    """
    if stop == 0:
        return 0, 0
    return onboard, min(alighting_draw, onboard)


def alight_step(to_alight: Count, credit: float, rate: float) -> tuple[Count, float]:
    """One second of the alighting door: (riders off this second, the door's credit after it).

    The door lets ``rate`` riders a second through; fractional rates accumulate from second to
    second. Once every alighting rider is off the credit is dropped (door time is not banked).
    """
    if to_alight <= EPS:
        return 0, credit
    credit += rate
    n = min(int(credit + EPS), to_alight)
    credit -= n
    if to_alight - n <= EPS:
        credit = 0.0
    return n, credit


def board_step(queue: Count, space: Count, credit: float, rate: float, can_board: bool) -> tuple[Count, float]:
    """One second of the boarding door: (riders on this second, the door's credit after it).

    Up to ``rate`` riders a second from the queue, first come first served, never more than the free
    ``space`` (capacity minus riders on board). A bus with no trip to run boards nobody. Door time
    left when the queue or the space runs out is lost: only a fraction of a rider carries over.
    """
    if queue > EPS and space > EPS and can_board:
        credit += rate
        n = min(int(credit + EPS), queue, space)
        credit -= n
        if credit >= 1.0:
            credit -= int(credit)
        return n, credit
    return 0, 0.0


def board_time_step(queue: float, space: float, elapsed_s: int, can_board: bool) -> int:
    """One second of the boarding door when each rider takes a boarding time of its own (seconds).

    Returns the door seconds the boarding being served has had after this second, or 0 if the door
    does not work this second. The door serves one rider at a time. It works when someone waits,
    there is ``space`` and the bus has a trip to run: a boarding starts if the door is free
    (``elapsed_s`` 0, so the result is 1: the bus's next boarding, with the next draw of its
    stream), and each second it works adds one second to the boarding's elapsed time. Whether the
    boarding completes after the returned seconds is the rider's draw (the plant asks its exogenous
    process, the programs branch with :func:`boarding_hazard`); :func:`board_time_end` applies the
    answer. When the door does not work a boarding in progress is abandoned (0): the rider, still
    counted in the queue, stays at its head, and the draw is used up. The plant also abandons it
    when the bus departs. With one boarding time ``s`` for every rider this is :func:`board_step` at
    the rate ``1 / s``, second for second (docs/model.md, "Boarding time per rider").
    """
    if queue > EPS and space > EPS and can_board:
        return elapsed_s + 1
    return 0


def board_time_end(worked_s: int, done: bool) -> tuple[int, int]:
    """(riders on this second, the door's elapsed seconds after it), the rider's draw ``done`` applied.

    A boarding that completes puts its rider on the bus that second (boarded from the next) and
    frees the door; one that does not keeps the ``worked_s`` seconds :func:`board_time_step` gave.
    """
    return (1, 0) if done else (0, worked_s)


def boarding_hazard(dist: CountDistribution, elapsed_s: int) -> float:
    """``P(s = e | s >= e)``: the chance a boarding completes after ``e`` seconds, not having before.

    ``s`` is the rider's boarding time (``dist``, whole seconds >= 1), ``e = elapsed_s >= 1``. Each
    second conditions on the earlier seconds' "not done", so the product of these chances is the
    exact distribution of ``s``: the programs branch on it with the plant's own outcome.
    """
    values, probs = dist.values, dist.probs
    at = float(probs[values == elapsed_s].sum())
    if at <= 0.0:
        return 0.0
    later = float(probs[values >= elapsed_s].sum())
    return 1.0 if elapsed_s >= int(values[-1]) else min(1.0, at / later)


def doors_done(to_alight: float, queue: float, onboard: float, capacity: float) -> bool:
    """Every alighting rider is off, and nobody waits or the bus is full."""
    return to_alight <= EPS and (queue <= EPS or onboard >= capacity)


# --- departure --------------------------------------------------------------------------------------


def departure_option(
    t_s: int, arrival_s: int, sched_arrival_s: int, sched_departure_s: int, to_alight: float, done: bool,
    timetable_rule: bool, extra_dwell_s: int, max_hold_s: int, max_late_dwell_s: int, late_from_s: int,
) -> int:
    """:data:`STAY`, :data:`DEPART` or :data:`CHOOSE` for a bus dwelling at second ``t_s``.

    ``timetable_rule`` is true in schedule mode and at the depot (which dispatches by the timetable
    in every mode): the bus departs at the first second ``k >= d`` its doors are done, and in any
    case at ``max(d + extra_dwell, t_arr + (d - a))``, even with riders still to alight (they ride
    on); never before ``d``. A late bus, one that arrived at or after ``d + late_from_s``, still serves
    its doors: it leaves once they are done, at the latest ``t_arr + max(d - a, max_late_dwell_s)``
    (the extension of SPEC.md for real routes; ``max_late_dwell_s = 0`` is the paper's rule, since
    then the late bus's forced time is ``t_arr + (d - a)`` as before). ``late_from_s`` is
    ``extra_dwell_s`` under SPEC.md (``operations.late_from_s`` unset); ``operations.late_from_s = 0``
    counts every bus that arrives after ``d`` as late, so that one stopping near the end of the
    extra dwell still gets ``max(d - a, max_late_dwell_s)`` of doors, and such a bus is never forced
    out before ``d + extra_dwell`` either (it keeps what the on-time rule gave it; docs/model.md).
    Otherwise (headway mode at a
    street stop) the policy releases it once its riders are off and either its doors are done or it
    has dwelled its scheduled dwell; it must leave after scheduled dwell + ``max_hold_s``.
    ``done`` is :func:`doors_done` of the bus (an argument rather than a call, so that Numba
    compiles this function on its own).
    """
    dwell = sched_departure_s - sched_arrival_s
    if timetable_rule:
        if t_s < sched_departure_s:
            return STAY
        # Late from d + late_from_s on (d + extra_dwell under SPEC.md), that second included: a bus
        # arriving in d + extra_dwell was on time before, forced out at t_arr + (d - a), that is on
        # arrival in most GTFS feeds, boarding nobody, while one arriving a second later served its
        # doors (AtB 2950: lookahead reached its last stop in exactly that second, and left its riders
        # there for the day). An on-time bus arriving x s after d gets the rest of the extra dwell,
        # d + extra_dwell - x s (Cairns 110, docs/gtfs.md); late_from_s = 0 serves its doors instead.
        if arrival_s >= sched_departure_s + late_from_s:  # late: it still serves its doors
            # (and, late only by late_from_s, keeps at least the on-time bus's d + extra_dwell)
            forced = max(arrival_s + max(dwell, max_late_dwell_s), sched_departure_s + extra_dwell_s)
        else:
            forced = max(sched_departure_s + extra_dwell_s, arrival_s + dwell)
        return DEPART if done or t_s >= forced else STAY
    if to_alight > EPS:
        return STAY
    dwelled = t_s - arrival_s
    if dwelled >= dwell + max_hold_s:
        return DEPART
    return CHOOSE if done or dwelled >= dwell else STAY


def arrival_key_s(arrival_s: int, sched_arrival_s: int, sched_departure_s: int, extra_dwell_s: int,
                  timetable_rule: bool, late_from_s: int) -> int:
    """An arrival second that gives the same :func:`departure_option` as ``arrival_s`` at every second.

    Under the timetable rule an on-time bus that arrived at least its scheduled dwell (and at least a
    second) before ``d + extra_dwell`` is forced out at ``d + extra_dwell`` whenever it arrived, so all
    such arrivals give the same options at every second; they share the key
    ``min(d + extra_dwell - max(d - a, 1), d + late_from_s - 1)``, the latest of them (the second
    before the first late one, :func:`departure_option`). Every other arrival is its own key: a late
    one (its forced time counts from its arrival), one closer to ``d + extra_dwell`` (forced out
    ``d - a`` after it), and any in headway mode at a street stop (the release counts the seconds
    dwelled). The exact programs key their dwelling nodes by it, so the dwells that follow arrivals
    in different seconds merge where nothing else tells them apart (the arrival second enters no
    other rule and no cost).
    """
    if not timetable_rule:
        return arrival_s
    latest = min(sched_departure_s + extra_dwell_s - max(sched_departure_s - sched_arrival_s, 1),
                 sched_departure_s + late_from_s - 1)
    return latest if arrival_s <= latest else arrival_s


# --- cost -------------------------------------------------------------------------------------------


def speed_cost(level: int, lam: float, ud_min: float, ud_max: float) -> float:
    """The speed term of J for ``level`` (before the weight ``a3``): ``(u - ud_min)^2 + (u - ud_max)^2``."""
    u = level * lam
    return (u - ud_min) ** 2 + (u - ud_max) ** 2
