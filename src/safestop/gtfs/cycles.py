"""Out-and-back routes as one cycle: a route's two directions joined into the model's loop.

A bus on an out-and-back route runs its outbound trip, lays over at the far terminal, runs its
inbound trip and lays over at the home terminal. That round trip is the model's loop (SPEC.md,
"Extensions for real routes"): the stops of the outbound pattern, then those of the inbound
pattern, the far terminal one stop whose scheduled dwell is the layover (arrival: the outbound
trip's arrival there; departure: the inbound trip's departure), the home terminal the depot.

:func:`direction_pairs` finds the pairs of stop patterns that can form a cycle (each ends where the
other starts, within the loop distance); :func:`build_cycles` pairs the trips of one day: the
consecutive trips of a block where every trip has a ``block_id``, else each outbound trip with the
first inbound trip that leaves the far terminal after it arrives. :func:`route_kind` says what a
route is (loop, out-and-back, one-way, irregular). docs/gtfs.md has the mapping.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from safestop.gtfs.feed import Feed, Pattern, TripTimes, format_clock
from safestop.gtfs.geometry import great_circle_m

__all__ = [
    "KINDS",
    "CycleSet",
    "DirectionPair",
    "RouteKind",
    "build_cycles",
    "cycle_pattern",
    "direction_pairs",
    "route_kind",
]

KINDS = ("loop", "out-and-back", "one-way", "irregular")
TERMINAL_DISTANCE_M = 400.0
"""A pattern ends at the terminal where another starts if its last stop lies this close to that one's
first (or within the loop distance, if larger): termini have several bays (Cairns City's two are 90 m
apart)."""
MAX_LAYOVER_S = 3 * 3600
"""Without blocks, an inbound trip more than this after the outbound one's arrival is not its return."""


@dataclass(frozen=True)
class DirectionPair:
    """Two stop patterns of a route that run back to back: outbound from home, inbound back to it."""

    number: int
    outbound: Pattern
    inbound: Pattern

    @property
    def trips(self) -> int:
        """Trips of both patterns, over the whole feed."""
        return len(self.outbound.trips) + len(self.inbound.trips)


@dataclass(frozen=True)
class RouteKind:
    """What a route is, and its stop patterns by direction (for ``gtfs routes``)."""

    route_id: str
    label: str
    kind: str
    patterns: tuple[tuple[str, int, int, str], ...]
    """(direction, stops, trips, "first stop -> last stop") of each pattern, most trips first."""
    reason: str = ""
    """Why the route cannot become a cycle, if it cannot."""

    def patterns_text(self) -> str:
        """``dir 0: 12 stops 38 trips, 9 stops 4 trips; dir 1: 12 stops 38 trips``."""
        by_dir: dict[str, list[str]] = {}
        for direction, stops, trips, _ in self.patterns:
            by_dir.setdefault(direction, []).append(f"{stops} stops {trips} trips")
        return "; ".join(f"dir {d}: {', '.join(v)}" for d, v in by_dir.items())


@dataclass
class CycleSet:
    """The cycles of one day: a loop-shaped pattern whose trips are outbound + inbound trip pairs."""

    pattern: Pattern
    far_index: int
    """Index in ``pattern.stop_ids`` of the far terminal."""
    notes: list[str] = field(default_factory=list)
    how: str = ""
    why: str = ""
    """Why there is no cycle, when there is none."""


def _direction(pat: Pattern) -> str:
    ids = Counter(t.direction_id for t in pat.trips)
    return ids.most_common(1)[0][0] if ids else ""


def _near(fd: Feed, a: str, b: str, distance_m: float) -> bool:
    if a == b:
        return True
    distance_m = max(distance_m, TERMINAL_DISTANCE_M)
    lat, lon = fd.stop_coordinates([a, b])
    return float(great_circle_m(lat[:1], lon[:1], lat[1:], lon[1:])[0]) <= distance_m


def direction_pairs(fd: Feed, pats: list[Pattern], distance_m: float) -> list[DirectionPair]:
    """Pairs of non-loop patterns that run back to back, numbered from 1 (most trips first).

    Two patterns pair when each ends within ``distance_m`` (at least :data:`TERMINAL_DISTANCE_M`) of
    where the other starts (and their
    trips' ``direction_id`` differ, where the feed gives it). Each pattern is in one pair at most:
    pairs are taken greedily by trips. The outbound one starts the day first (its home terminal is
    the depot).
    """
    others = [p for p in pats if not p.loop and len(p.stop_ids) >= 2 and p.trips]
    candidates = []
    for i, p in enumerate(others):
        for q in others[i + 1:]:
            dp, dq = _direction(p), _direction(q)
            if dp and dq and dp == dq:
                continue
            if _near(fd, p.stop_ids[-1], q.stop_ids[0], distance_m) and \
                    _near(fd, q.stop_ids[-1], p.stop_ids[0], distance_m):
                candidates.append((p, q))
    candidates.sort(key=lambda pq: (-(len(pq[0].trips) + len(pq[1].trips)),
                                    min(_first(pq[0]), _first(pq[1])), pq[0].stop_ids))
    used: set[int] = set()
    pairs: list[DirectionPair] = []
    for p, q in candidates:
        if id(p) in used or id(q) in used:
            continue
        used |= {id(p), id(q)}
        out, back = (p, q) if _first(p) <= _first(q) else (q, p)
        pairs.append(DirectionPair(len(pairs) + 1, out, back))
    return pairs


def _first(pat: Pattern) -> float:
    starts = [t.start_s for t in pat.trips if not np.isnan(t.start_s)]
    return min(starts) if starts else np.inf


def route_kind(fd: Feed, route_id: str, pats: list[Pattern], distance_m: float) -> RouteKind:
    """Classify a route: a loop, out and back, one-way (no return pattern) or irregular."""
    label = fd.route_label(route_id)
    rows = tuple((_direction(p) or "-", len(p.stop_ids), len(p.trips),
                  f"{fd.stop_name(p.stop_ids[0])} -> {fd.stop_name(p.stop_ids[-1])}")
                 for p in sorted(pats, key=lambda p: (_direction(p), -len(p.trips))))
    if any(p.loop for p in pats):
        return RouteKind(route_id, label, "loop", rows)
    if not pats:
        return RouteKind(route_id, label, "irregular", rows, "it has no trips with stop times")
    if direction_pairs(fd, pats, distance_m):
        return RouteKind(route_id, label, "out-and-back", rows)
    main = max(pats, key=lambda p: len(p.trips))
    directions = {_direction(p) for p in pats}
    if len(directions) == 1 or all(not _near(fd, q.stop_ids[-1], main.stop_ids[0], distance_m) for q in pats):
        reason = (f"its trips run from {fd.stop_name(main.stop_ids[0])} to "
                  f"{fd.stop_name(main.stop_ids[-1])} and no pattern runs back, so no bus cycle can be formed")
        return RouteKind(route_id, label, "one-way", rows, reason)
    return RouteKind(route_id, label, "irregular", rows,
                     "no two of its stop patterns end where the other starts, so no bus cycle can be formed")


def _join(out: TripTimes, back: TripTimes) -> TripTimes:
    """One cycle's times: the outbound trip, the layover at the far terminal, the inbound trip."""
    arr = np.concatenate([out.arrival_s, back.arrival_s[1:]])
    dep = np.concatenate([out.departure_s[:-1], back.departure_s])
    sdt = None
    if out.dist_traveled is not None and back.dist_traveled is not None:
        sdt = np.concatenate([out.dist_traveled,
                              back.dist_traveled[1:] - back.dist_traveled[0] + out.dist_traveled[-1]])
    marks = None  # the far terminal is marked as the outbound trip marks its last stop
    if out.timepoint is not None and back.timepoint is not None:
        marks = np.concatenate([out.timepoint, back.timepoint[1:]])
    return TripTimes(
        trip_id=f"{out.trip_id}+{back.trip_id}", service_id=out.service_id,
        block_id=out.block_id if out.block_id == back.block_id else None, shape_id=None,
        arrival_s=arr, departure_s=dep, dist_traveled=sdt,
        stop_sequence=(*out.stop_sequence, *back.stop_sequence[1:]), direction_id=out.direction_id,
        timepoint=marks, parts=(out, back),
    )


def cycle_pattern(fd: Feed, pair: DirectionPair, trips: list[TripTimes] | None = None) -> Pattern:
    """The cycle's stop pattern: outbound stops, the far terminal once, inbound stops back home.

    The far terminal is the inbound trip's first stop (where its riders wait).

    Without ``trips``, the cycle of the pair's first outbound and first inbound trips (for listings).
    """
    out_p, in_p = pair.outbound, pair.inbound
    stops = (*out_p.stop_ids[:-1], in_p.stop_ids[0], *in_p.stop_ids[1:])
    served = (*out_p.served[:-1], out_p.served[-1] or in_p.served[0], *in_p.served[1:])
    if trips is None:
        trips = [_join(out_p.trips[0], in_p.trips[0])]
    cycle = Pattern(out_p.route_id, stops, served, trips=trips, number=pair.number, loop=True)
    lat, lon = fd.stop_coordinates([stops[-1], stops[0]])
    cycle.closing_m = float(great_circle_m(lat[:1], lon[:1], lat[1:], lon[1:])[0])
    return cycle


def build_cycles(fd: Feed, pair: DirectionPair, active: set[str], route_pats: list[Pattern],
                 distance_m: float) -> CycleSet:
    """Pair the day's outbound and inbound trips into cycles (see the module docstring)."""
    out_p, in_p = pair.outbound, pair.inbound
    outs = [t for t in out_p.trips if t.service_id in active]
    ins = [t for t in in_p.trips if t.service_id in active]
    notes: list[str] = []
    pairs: list[tuple[TripTimes, TripTimes]] = []
    interlined: list[str] = []
    if outs and ins and all(t.block_id for t in outs + ins):
        how = "consecutive trips of each block_id"
        sequences = fd.block_sequences({t.block_id for t in outs + ins if t.block_id}, active)
        ours = {t.trip_id: t for t in outs + ins}
        out_ids = {t.trip_id for t in outs}
        in_ids = {t.trip_id for t in ins}
        route_of = {t.trip_id: pair.outbound.route_id for p in route_pats for t in p.trips}
        for block, seq in sequences.items():
            for k, (_, _, _, trip_id) in enumerate(seq):
                if trip_id not in out_ids:
                    continue
                j = k + 1
                while j < len(seq) and seq[j][3] not in route_of:
                    j += 1
                if j < len(seq) and seq[j][3] in in_ids:
                    pairs.append((ours[trip_id], ours[seq[j][3]]))
                    if j > k + 1:
                        others = sorted({seq[i][2] for i in range(k + 1, j)})
                        interlined.append(f"block {block} runs {j - k - 1} trip(s) of route(s) "
                                          f"{', '.join(others)} (e.g. {seq[k + 1][3]}) between {trip_id} and "
                                          f"{seq[j][3]}")
    else:
        how = "each outbound trip with the first inbound trip leaving the far terminal after it arrives"
        free = sorted(ins, key=lambda t: (t.start_s, t.trip_id))
        taken = [False] * len(free)
        for o in sorted(outs, key=lambda t: (t.end_s, t.trip_id)):
            for n, i in enumerate(free):
                if not taken[n] and o.end_s <= i.start_s <= o.end_s + MAX_LAYOVER_S:
                    taken[n] = True
                    pairs.append((o, i))
                    break
    pairs.sort(key=lambda oi: (oi[0].start_s, oi[0].trip_id))
    paired = {t.trip_id for o, i in pairs for t in (o, i)}
    lone = [t for t in outs + ins if t.trip_id not in paired]
    if lone:
        where = ("no inbound trip follows it" if lone[0].trip_id in {t.trip_id for t in outs} else
                 "no outbound trip comes before it")
        notes.append(f"{len(lone)} trip(s) of the two patterns without a partner left out (e.g. {lone[0].trip_id} "
                     f"at {format_clock(int(lone[0].start_s))}: {where})")
    other = [t for p in route_pats if p is not out_p and p is not in_p for t in p.trips if t.service_id in active]
    if other:
        pat = next(p for p in route_pats if other[0] in p.trips)
        notes.append(f"{len(other)} trip(s) of the route's other stop patterns left out (e.g. {other[0].trip_id}: "
                     f"{fd.stop_name(pat.stop_ids[0])} -> {fd.stop_name(pat.stop_ids[-1])}, "
                     f"{len(pat.stop_ids)} stops)")
    if interlined:
        notes.append(f"{len(interlined)} interlined cycle(s), their time on the other route taken as layover at the "
                     f"far terminal: {interlined[0]}")
    cycle = cycle_pattern(fd, pair, [_join(o, i) for o, i in pairs])
    layovers = [i.start_s - o.end_s for o, i in pairs]
    if layovers:
        notes.insert(0, f"out and back: {len(pairs)} cycles from {how}; outbound {fd.stop_name(out_p.stop_ids[0])} -> "
                        f"{fd.stop_name(out_p.stop_ids[-1])} ({len(out_p.stop_ids)} stops), inbound back "
                        f"({len(in_p.stop_ids)} stops); far-terminal layover {min(layovers) / 60:.0f} to "
                        f"{max(layovers) / 60:.0f} min (median {float(np.median(layovers)) / 60:.0f})")
    why = ""
    if not pairs:
        gaps = [i.start_s - o.end_s for o in outs for i in ins if i.start_s >= o.end_s]
        why = ("its trips run in one direction only that day" if not (outs and ins) else
               "no inbound trip leaves the far terminal after an outbound one arrives" if not gaps else
               f"its inbound trips leave the far terminal {min(gaps) / 3600:.1f} h or more after an outbound one "
               f"arrives, longer than a layover ({MAX_LAYOVER_S / 3600:g} h at most; trips to and from a garage?)"
               if how.startswith("each") else "no block runs an outbound trip and then an inbound one")
    return CycleSet(cycle, len(out_p.stop_ids) - 1, notes, how, why)
