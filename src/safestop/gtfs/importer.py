"""Build a scenario from one loop route of a GTFS feed.

:func:`import_route` takes a route, a service date and one of the route's loop stop patterns, and
returns a :class:`GtfsImport`: the :class:`~safestop.model.scenario.Scenario` (every trip of that date
with its own times, the stop positions along the loop, the buses) and where each number came
from. :meth:`GtfsImport.to_toml` writes it as an editable file in which every value GTFS does not
give is marked ``assumed``. :func:`list_routes` summarises a feed's routes for ``safestop gtfs
routes``. The field-by-field mapping is in ``docs/gtfs.md``.
"""

from __future__ import annotations

import heapq
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from safestop.errors import FieldError, Remark, worded
from safestop.gtfs.control import control_points
from safestop.gtfs.cycles import (
    DirectionPair,
    RouteKind,
    build_cycles,
    cycle_pattern,
    direction_pairs,
    route_kind,
)
from safestop.gtfs.demand import DemandTable, read_demand_csv
from safestop.gtfs.feed import (
    DEFAULT_LOOP_DISTANCE_M,
    Feed,
    GtfsError,
    Pattern,
    TripTimes,
    format_clock,
    load_feed,
    parse_date,
)
from safestop.gtfs.geometry import DIST_UNITS_M, StopDistances, stop_distances
from safestop.gtfs.scenario import (
    Assumptions,
    SpreadRun,
    TripSchedule,
    assumed_notes,
    iso_date,
    mark_assumed,
    scenario_data,
    spread_zero_runs,
)
from safestop.model.scenario import Scenario

__all__ = [
    "Assumptions",
    "GtfsError",
    "GtfsImport",
    "PairSummary",
    "RouteKind",
    "RouteSummary",
    "import_route",
    "list_pairs",
    "list_routes",
    "load_feed",
    "parse_clock",
    "route_kinds",
]


@dataclass(frozen=True)
class GtfsImport:
    """An imported scenario and where its numbers came from.

    ``stop_ids[m]`` is scenario stop m's GTFS stop_id (stop 0 the trip's first stop, the
    depot); ``trip_ids[n]`` is scenario trip n's trip_id. Scenario time 0 is ``clock_origin_s``
    seconds after midnight of the service day.
    """

    scenario: Scenario
    feed_name: str
    route_id: str
    route_label: str
    date: str
    pattern: int
    n_patterns: int
    stop_ids: tuple[str, ...]
    trip_ids: tuple[str, ...]
    clock_origin_s: int
    distances: StopDistances
    skipped_stops: tuple[str, ...]
    buses_from: str
    assumptions: Assumptions
    notes: tuple[str, ...] = field(default=())
    warnings: tuple[str, ...] = field(default=())
    """Where the scenario will not behave as the timetable says (docs/gtfs.md, "Warnings")."""
    demand_source: str = ""
    """The ridership file the demand came from, or empty for the default demand."""
    kind: str = "loop"
    """``loop`` or ``out-and-back`` (one cycle of an outbound and an inbound trip, docs/gtfs.md)."""

    @property
    def iso_date(self) -> str:
        """The service date as YYYY-MM-DD."""
        return f"{self.date[:4]}-{self.date[4:6]}-{self.date[6:]}"

    def summary_lines(self, names: Mapping[str, str] | None = None) -> list[str]:
        """Say what was imported and how, for the console (also the file's header comment).

        A note that speaks of a setting (a :class:`~safestop.errors.Remark`) names it as ``names``
        calls it: the command line passes its flags.
        """
        sc = self.scenario
        trips = sc.timetable.trips or []
        first = format_clock(self.clock_origin_s + trips[0].arrival_s[0])
        last = format_clock(self.clock_origin_s + max(t.end_s for t in trips))
        headway = f"headway {sc.timetable.headway_s:g} s" if sc.timetable.headway_s else "one trip"
        running_s = sc.route.loop_length_m / sc.timetable.nominal_speed_mps
        speeds = sc.route.segment_speeds_mps
        top = (f"{sc.speed.max_level * sc.traffic.factor_mps:.1f} m/s" if speeds is None else
               f"{sc.speed.max_level:g} times each segment's speed, up to {sc.speed.max_level * max(speeds):.1f} m/s")
        lines = [
            f"route {self.route_label} (route_id {self.route_id}) on {self.iso_date}, "
            + (f"loop pattern {self.pattern} of {self.n_patterns}" if self.kind == "loop" else
               f"out and back, pattern pair {self.pattern} of {self.n_patterns} (one cycle: outbound, far-terminal "
               "layover, inbound)"),
            f"{sc.n_stops} stops, loop {sc.route.loop_length_m:.0f} m; stop positions from {self.distances.detail}",
            f"{len(trips)} trips {first} to {last}, {headway}, {sc.timetable.buses} bus(es) ({self.buses_from})",
            f"nominal speed {sc.timetable.nominal_speed_mps:g} m/s ({sc.route.loop_length_m:.0f} m in "
            f"{running_s:.0f} s, a trip's median scheduled running time); scenario time 0 is "
            f"{format_clock(self.clock_origin_s)}",
            f"assumed (edit the file): zone +-{sc.route.zone_half_width_m:g} m, levels 0..{sc.speed.max_level:g} step "
            f"{sc.speed.level_step:g} (top speed {top}), "
            f"traffic factor {sc.traffic.factor_mps:g} m/s fixed, "
            + (f"demand Poisson {sc.demand.rate_per_h:g}/h a stop, " if not self.demand_source else "")
            + f"capacity {sc.boarding.capacity}, extra dwell {sc.operations.extra_dwell_s} s",
        ]
        if self.skipped_stops:
            lines.append(f"skipped (no pickup, no drop-off): {', '.join(self.skipped_stops)}")
        lines += [worded(note, names) for note in self.notes]
        return lines

    def warning_lines(self, names: Mapping[str, str] | None = None) -> list[str]:
        """The import's warnings, each setting they speak of named as ``names`` calls it."""
        return [worded(line, names) for line in self.warnings]

    def to_toml(self, names: Mapping[str, str] | None = None) -> str:
        """Write the scenario as a commented TOML file; values GTFS does not give are marked assumed.

        ``names`` words the settings the header's notes speak of (:meth:`summary_lines`).
        """
        head = [
            "# safestop scenario imported from a GTFS feed with `safestop gtfs import`.",
            f"# feed: {self.feed_name}",
            *(f"# {line}" for line in self.summary_lines(names)),
            *(f"# warning: {line}" for line in self.warning_lines(names)),
            "# Trip times are seconds after scenario time 0; each trip's label is its GTFS trip_id.",
            '# Values marked "assumed" are not in GTFS: they are safestop\'s defaults (docs/gtfs.md).',
            "",
        ]
        body = mark_assumed(self.scenario.to_toml(), assumed_notes(self.assumptions, bool(self.demand_source),
                                                                  self.scenario.alighting.share is not None))
        text = "\n".join(head) + body
        if Scenario.from_toml(text, source="imported scenario") != self.scenario:
            raise RuntimeError("the imported scenario does not read back from its TOML unchanged")
        return text


@dataclass(frozen=True)
class RouteSummary:
    """One row of ``safestop gtfs routes``: a loop pattern of a route, or a route that is not a loop."""

    route_id: str
    label: str
    pattern: int
    stops: int
    length_m: float
    method: str
    round_trip_s: float
    trips: int
    headways: str
    reason: str = ""

    @property
    def is_loop(self) -> bool:
        """Whether this row is a loop pattern."""
        return not self.reason


@dataclass(frozen=True)
class PairSummary:
    """One row of ``safestop gtfs routes`` for an out-and-back route: a pair of direction patterns."""

    route_id: str
    label: str
    pair: int
    terminals: str
    outbound: tuple[int, int]
    """(stops, trips) of the outbound pattern (from the home terminal, the depot)."""
    inbound: tuple[int, int]
    stops: int
    """Stops of the cycle (the scenario's)."""
    length_m: float
    method: str
    running_s: float
    """Median outbound trip time plus median inbound trip time: the cycle without its layovers."""


def list_pairs(feed: Feed, loop_distance_m: float = DEFAULT_LOOP_DISTANCE_M) -> list[PairSummary]:
    """Every out-and-back pattern pair of every route that has no loop pattern (see :mod:`safestop.gtfs.cycles`)."""
    rows: list[PairSummary] = []
    for route_id in feed.routes["route_id"].astype(str):
        pats = feed.patterns(route_id, loop_distance_m)
        if any(p.loop for p in pats):
            continue
        label = feed.route_label(route_id)
        for pq in direction_pairs(feed, pats, loop_distance_m):
            cyc = cycle_pattern(feed, pq)
            dist = _distances(feed, cyc, cyc.trips[0], "auto")
            running = sum(float(np.nanmedian([t.end_s - t.start_s for t in p.trips]))
                          for p in (pq.outbound, pq.inbound))
            o, i = pq.outbound, pq.inbound
            rows.append(PairSummary(
                route_id, label, pq.number, f"{feed.stop_name(o.stop_ids[0])} - {feed.stop_name(o.stop_ids[-1])}",
                (len(_kept_stops(o)) + 1, len(o.trips)), (len(_kept_stops(i)) + 1, len(i.trips)),
                len(_kept_stops(cyc, len(o.stop_ids) - 1)), dist.loop_length_m, dist.method, running))
    return rows


def route_kinds(feed: Feed, loop_distance_m: float = DEFAULT_LOOP_DISTANCE_M) -> list[RouteKind]:
    """Every route of the feed with its kind (loop, out-and-back, one-way, irregular) and its patterns."""
    return [route_kind(feed, r, feed.patterns(r, loop_distance_m), loop_distance_m)
            for r in feed.routes["route_id"].astype(str)]


def parse_clock(text: str | None, field: str) -> int | None:
    """``HH:MM`` or ``HH:MM:SS`` (hours past 24 allowed) as seconds after midnight (an error names ``field``)."""
    if text is None:
        return None
    m = re.fullmatch(r"\s*(\d{1,2}):([0-5]\d)(?::([0-5]\d))?\s*", text)
    if not m:
        raise FieldError(field, f"must be a time HH:MM or HH:MM:SS, got {text!r}")
    return int(m[1]) * 3600 + int(m[2]) * 60 + int(m[3] or 0)


def check_loop_distance(loop_distance_m: float) -> None:
    """Refuse a loop distance that is not a finite distance >= 0 (a :class:`FieldError` of ``loop_distance_m``)."""
    if isinstance(loop_distance_m, bool) or not (isinstance(loop_distance_m, int | float) and loop_distance_m >= 0
                                                 and math.isfinite(loop_distance_m)):
        raise FieldError("loop_distance_m", f"must be a finite distance in metres >= 0, got {loop_distance_m}")


def list_routes(feed: Feed, *, include_all: bool = False,
                loop_distance_m: float = DEFAULT_LOOP_DISTANCE_M) -> list[RouteSummary]:
    """Every loop pattern of every route (and, with ``include_all``, why the other routes are not loops)."""
    check_loop_distance(loop_distance_m)
    rows: list[RouteSummary] = []
    for route_id in feed.routes["route_id"].astype(str):
        pats = feed.patterns(route_id, loop_distance_m)
        label = feed.route_label(route_id)
        loops = [p for p in pats if p.loop]
        if not loops:
            if include_all:
                reason = pats[0].reason if pats else "it has no trips with stop times"
                rows.append(RouteSummary(route_id, label, 0, 0, 0.0, "", 0.0, 0, "", reason))
            continue
        headways = feed.headways_by_day(route_id, loop_distance_m)
        for pat in loops:
            kept = _kept_stops(pat)
            dist = _distances(feed, pat, pat.trips[0], "auto")
            durations = [t.end_s - t.start_s for t in pat.trips]
            rows.append(RouteSummary(route_id, label, pat.number, len(kept), dist.loop_length_m, dist.method,
                                     float(np.nanmedian(durations)), len(pat.trips), headways))
    return rows


def import_route(
    feed: Feed | Path | str,
    route: str,
    *,
    date: str | None = None,
    pattern: str | int | None = None,
    start: str | None = None,
    end: str | None = None,
    dist_units: str = "auto",
    loop_distance_m: float = DEFAULT_LOOP_DISTANCE_M,
    assumptions: Assumptions | None = None,
    demand: Path | str | DemandTable | None = None,
) -> GtfsImport:
    """Import one loop route of a feed as a scenario (see the module docstring and docs/gtfs.md).

    ``date`` is YYYY-MM-DD (default: the busiest day of the feed's first week for the route);
    ``pattern`` a loop pattern number from :func:`list_routes` or a trip_id (default: the one with
    the most trips that day); ``start``/``end`` (HH:MM[:SS]) keep only trips whose first departure
    lies in ``[start, end)``. ``demand`` is a ridership CSV (:func:`~safestop.gtfs.demand.read_demand_csv`)
    whose hourly boardings by stop (and alighting shares) replace the default demand.
    """
    a = assumptions or Assumptions()
    table = demand if isinstance(demand, DemandTable) or demand is None else read_demand_csv(demand)
    if dist_units != "auto" and dist_units not in DIST_UNITS_M:
        raise FieldError("dist_units", f"must be auto or one of {', '.join(DIST_UNITS_M)}, got {dist_units!r}")
    check_loop_distance(loop_distance_m)
    t_from, t_until = parse_clock(start, "start"), parse_clock(end, "end")
    fd = feed if isinstance(feed, Feed) else load_feed(feed)
    route_id = fd.resolve_route(route)
    label = fd.route_label(route_id)
    pats = fd.patterns(route_id, loop_distance_m)
    loops = [p for p in pats if p.loop]
    pairs = [] if loops else direction_pairs(fd, pats, loop_distance_m)
    if not loops and not pairs:
        reason = pats[0].reason if pats else "it has no trips with stop times"
        kind = route_kind(fd, route_id, pats, loop_distance_m)
        raise GtfsError(f"route {label} is not a loop: {reason}; nor out and back ({kind.kind}): {kind.reason}")
    notes = list(fd.notes)
    day = parse_date(date)
    if day is None:
        day, where = _busiest_day(fd, loops or [p for pq in pairs for p in (pq.outbound, pq.inbound)])
        notes.append(Remark(f"no {{date}}: took {iso_date(day)}, the day of {where} with most trips on the route",
                            ("date",)))
    date_warnings: list[str] = []
    if not fd.valid(day):
        date_warnings.append(Remark(f"{{date}} {iso_date(day)} is outside the feed's validity window "
                                    f"({fd.window()}, feed_info.txt): the publisher does not vouch for its "
                                    "timetable that day", ("date",)))
    active = fd.services_on(day)
    if not active:
        raise GtfsError(f"{iso_date(day)}: the feed has no service that day (it covers {fd.date_range()})",
                        field="date")
    far: int | None = None
    if loops:
        pat = _choose_pattern(loops, pattern, active)
        other = [(p, t) for p in pats if p is not pat for t in p.trips if t.service_id in active]
        if other:
            p, t = other[0]
            notes.append(f"{len(other)} trip(s) of the route's other stop patterns left out that day (e.g. "
                         f"{t.trip_id}: {fd.stop_name(p.stop_ids[0])} -> {fd.stop_name(p.stop_ids[-1])}, "
                         f"{len(p.stop_ids)} stops{', a loop' if p.loop else ''})")
    else:
        chosen = _choose_pair(pairs, pattern, active)
        # The home terminal (the depot) is where the buses start their cycles: of the two ends, the one
        # from which more of the day's trips pair (ties: the pattern that starts the day first).
        cycles = max((build_cycles(fd, pq, active, pats, loop_distance_m)
                      for pq in (chosen, DirectionPair(chosen.number, chosen.inbound, chosen.outbound))),
                     key=lambda c: len(c.pattern.trips))
        pat, far = cycles.pattern, cycles.far_index
        notes += cycles.notes
        if not pat.trips:
            raise GtfsError(f"{iso_date(day)}: route {label} (out-and-back pattern pair {pat.number}) cannot "
                            f"become a cycle that day: {cycles.why}", field="date")
    trips = [t for t in pat.trips if t.service_id in active
             and (t_from is None or t.start_s >= t_from) and (t_until is None or t.start_s < t_until)]
    if not trips:
        window = "" if t_from is None and t_until is None else f" starting between {start or 'any'} and {end or 'any'}"
        what = f"loop pattern {pat.number}" if far is None else f"out-and-back pattern pair {pat.number}"
        raise GtfsError(f"{iso_date(day)}: route {label} ({what}) has no trips that day{window}", field="date")
    dist = _distances(fd, pat, trips[0], dist_units)
    kept = _kept_stops(pat, far)
    positions = dist.along_m[kept]
    _check_spacing(fd, pat, kept, positions, dist.loop_length_m, a.zone_half_width_m)
    times, interpolated = _trip_times(trips, dist.along_m, kept, pat.stop_ids)
    if interpolated:
        notes.append(f"{interpolated} blank stop times interpolated by distance between timepoints")
    terminals = [] if far is None else [kept.index(far)]
    times, spread = spread_zero_runs(times, positions.tolist(), dist.loop_length_m, a.extra_dwell_s,
                                     [t.trip_id for t in trips])
    names = [f"{fd.stop_name(pat.stop_ids[k])} ({pat.stop_ids[k]})" for k in kept]
    if spread:
        date_warnings.append(_spread_warning(spread, names, len(trips), terminals))
    origin = int(min(arr[0] for arr, _, _ in times))
    buses, trip_bus, buses_from = _assign_buses(trips, times)
    data, more_notes, warnings = scenario_data(fd, route_id, label, day, pat, kept, positions, dist, trips, times,
                                               origin, buses, trip_bus, a, table, terminals)
    notes += more_notes
    control, slack, control_note = control_points(trips[0], kept, times, trip_bus)
    operations = data["operations"]
    assert isinstance(operations, dict)
    operations.update(control_stops=control, control_slack_s=slack)
    notes.append(control_note)
    scenario = Scenario.from_dict(data, source=f"{fd.source.name} route {route}")
    kept_set = set(kept)
    skipped = tuple(f"{fd.stop_name(s)} ({s})" for k, s in enumerate(pat.stop_ids[:-1]) if k not in kept_set)
    return GtfsImport(
        scenario=scenario, feed_name=fd.source.name, route_id=route_id, route_label=label, date=day,
        pattern=pat.number, n_patterns=len(loops) or len(pairs), stop_ids=tuple(pat.stop_ids[k] for k in kept),
        trip_ids=tuple(t.trip_id for t in trips), clock_origin_s=origin, distances=dist,
        skipped_stops=skipped, buses_from=buses_from, assumptions=a, notes=tuple(notes),
        warnings=tuple(date_warnings + warnings),
        demand_source=table.source if table is not None else "",
        kind="loop" if far is None else "out-and-back",
    )


# --- steps of the import -----------------------------------------------------------------------
def _busiest_day(fd: Feed, loops: list[Pattern]) -> tuple[str, str]:
    """Find the day with most loop trips of the route: in the feed's first week, else in all of it.

    Returns the day (YYYYMMDD) and where it was looked for; the earliest day wins ties.
    """
    valid = [d for d in fd.dates() if fd.valid(d)]
    inside = " inside feed_info.txt's validity window" if fd.valid_from or fd.valid_until else ""
    for days, where in ((fd.first_week(), f"the feed's first week{inside}"), (valid, f"the feed{inside}"),
                        (fd.dates(), "the feed")):
        best, best_n = "", 0
        for day in days:
            active = fd.services_on(day)
            n = sum(t.service_id in active for p in loops for t in p.trips)
            if n > best_n:
                best, best_n = day, n
        if best_n:
            return best, where
    raise GtfsError(f"the route's loop trips run on no day of the feed's calendar ({fd.date_range()})")


def _choose_pattern(loops: list[Pattern], pattern: str | int | None, active: set[str]) -> Pattern:
    if pattern is None:
        return max(loops, key=lambda p: (sum(t.service_id in active for t in p.trips), -p.number))
    text = str(pattern).strip()
    # A number up to the count of patterns is a pattern number, anything else a trip_id.
    if text.isdigit() and 1 <= int(text) <= len(loops):
        return loops[int(text) - 1]
    for p in loops:
        if any(t.trip_id == text for t in p.trips):
            return p
    # A frequencies.txt template's trip_id names the trips expanded from it.
    for p in loops:
        if any(t.template_id == text for t in p.trips):
            return p
    raise FieldError("pattern", f"must be a loop pattern number 1 to {len(loops)} or a trip_id of the route's "
                                f"loop trips, got {text!r}")


def _choose_pair(pairs: list[DirectionPair], pattern: str | int | None, active: set[str]) -> DirectionPair:
    if pattern is None:
        return max(pairs, key=lambda pq: (sum(t.service_id in active for p in (pq.outbound, pq.inbound)
                                              for t in p.trips), -pq.number))
    text = str(pattern).strip()
    if text.isdigit() and 1 <= int(text) <= len(pairs):
        return pairs[int(text) - 1]
    for pq in pairs:
        if any(text in (t.trip_id, t.template_id) for p in (pq.outbound, pq.inbound) for t in p.trips):
            return pq
    raise FieldError("pattern", f"must be an out-and-back pattern pair number 1 to {len(pairs)} or a trip_id of "
                                f"the route's paired trips, got {text!r}")


def _kept_stops(pat: Pattern, far: int | None = None) -> list[int]:
    """Index the scenario's stops: the first, then every served stop before the last (and a far terminal)."""
    return [0] + [k for k in range(1, len(pat.stop_ids) - 1) if pat.served[k] or k == far]


def _distances(fd: Feed, pat: Pattern, trip: TripTimes, dist_units: str) -> StopDistances:
    lat, lon = fd.stop_coordinates(pat.stop_ids)
    if trip.parts:
        # A cycle of an out-and-back route runs the outbound trip's shape, then the inbound one's.
        pieces = [fd.shape_points(t.shape_id) for t in trip.parts]
        shape = None if any(p is None for p in pieces) else (
            np.concatenate([p[0] for p in pieces if p]), np.concatenate([p[1] for p in pieces if p]))
    else:
        shape = fd.shape_points(trip.shape_id)
    return stop_distances(
        lat, lon, dist_traveled=trip.dist_traveled, dist_units=dist_units,
        shape_lat=shape[0] if shape else None, shape_lon=shape[1] if shape else None,
    )


def _check_spacing(fd: Feed, pat: Pattern, kept: list[int], positions: np.ndarray, loop_m: float,
                   zone_m: float) -> None:
    ends = np.append(positions, loop_m)
    for i in range(1, len(ends)):
        gap = float(ends[i] - ends[i - 1])
        if gap <= 2 * zone_m:
            a = fd.stop_name(pat.stop_ids[kept[i - 1]])
            b = fd.stop_name(pat.stop_ids[kept[i]] if i < len(kept) else pat.stop_ids[0])
            raise GtfsError(
                f"stops {a!r} and {b!r} are {gap:.0f} m apart along the loop, not more than two stop-zone "
                f"half-widths ({2 * zone_m:g} m); use a smaller {{zone_half_width_m}}", mentions=("zone_half_width_m",)
            )


def _trip_times(trips: list[TripTimes], along: np.ndarray,
                kept: list[int], stop_ids: tuple[str, ...] = ()) -> tuple[list[TripSchedule], int]:
    """(arrivals, departures, end) of each trip at the kept stops; blank times interpolated by distance."""
    out: list[TripSchedule] = []
    filled = 0
    for t in trips:
        arr, dep = t.arrival_s.astype(float), t.departure_s.astype(float)
        known = ~np.isnan(dep)
        if not (known[0] and known[-1]):
            raise GtfsError(f"stop_times.txt: trip {t.trip_id} has no time at its first or last stop")
        if not known.all():
            filled += int((~known).sum())
            dep = np.where(known, dep, np.interp(along, along[known], dep[known]))
            arr = np.where(known, arr, dep)
        seq = np.column_stack([arr, dep]).ravel()
        back = np.flatnonzero(np.diff(seq) < 0)
        if back.size:
            k = (back[0] + 1) // 2  # the stop time whose arrival (or departure) is earlier than the time before it
            seq_no = t.stop_sequence[k] if t.stop_sequence else str(k + 1)
            raise GtfsError(f"stop_times.txt: trip {t.trip_id} goes back in time at stop_sequence {seq_no} "
                            f"(stop_id {stop_ids[k]}): {format_clock(int(seq[back[0] + 1]))} after "
                            f"{format_clock(int(seq[back[0]]))}")
        a = [int(round(arr[k])) for k in kept]
        d = [int(round(dep[k])) for k in kept]
        out.append((a, d, int(round(arr[-1]))))
    return out, filled


def _spread_warning(spread: list[SpreadRun], names: list[str], n_trips: int, terminals: list[int]) -> str:
    """Say which 0 s runs had their times spread, and over what: one line a pattern (docs/gtfs.md, "Times")."""
    def role(k: int) -> str:
        return "the depot" if k == 0 else "the far terminal" if k in terminals else ""

    def stop(k: int) -> str:
        return f"stop {k} ({names[k]}{', ' + role(k) if role(k) else ''})"

    def one(run: SpreadRun) -> str:
        return (f"the {run.gap_m:.0f} m after {stop(run.stop)} 0 s on {len(run.trips)} of {n_trips} trip(s) (e.g. "
                f"{run.trips[0]}), where the route's median pace needs {run.needed_s:.0f} s")

    run = spread[0] if len(spread) == 1 else max(spread, key=lambda r: (r.needed_s, -r.stop))
    to = f"stop {run.until}, {names[run.until]}" if run.until < len(names) else "the trip's end"
    between = ("stop " + str(run.stop + 1) if run.until == run.stop + 2
               else f"stops {run.stop + 1} to {run.until - 1}")
    spread_how = f"the times of {between} are spread by distance over the {run.spread_s} s the feed gives to {to}"
    if len(spread) == 1:
        return (f"the schedule times {one(run)}: every bus leaving on time would be late there, so {spread_how}")
    after = ", ".join(f"{r.stop}{f' ({role(r.stop)})' if role(r.stop) else ''}" for r in spread)
    return (f"the schedule times {len(spread)} runs 0 s that the route's median pace needs more than the extra dwell "
            f"for (after stops {after}): every bus leaving on time would be late there, so the times of the stops "
            f"sharing the previous stop's time are spread by distance up to the first stop the feed times later; "
            f"the longest, {one(run)}: {spread_how}")


def _assign_buses(trips: list[TripTimes],
                  times: list[TripSchedule]) -> tuple[int, list[int], str]:
    """Give each trip a bus: one per block_id, else the fewest buses that run the trips.

    Blocks are used if every trip has one and no block overlaps itself; otherwise each trip goes
    to the bus that has been free longest, or a new bus if none is free (the fewest buses).
    """
    blocks = [t.block_id for t in trips]
    if all(blocks):
        order = sorted(set(blocks), key=lambda b: min(times[n][0][0] for n in range(len(trips)) if blocks[n] == b))
        bus_of = {b: h for h, b in enumerate(order)}
        trip_bus = [bus_of[b] for b in blocks]
        if not _overlaps(trip_bus, times):
            return len(order), trip_bus, f"one per block_id, {len(order)} blocks"
        how = "block_id overlaps itself, so from the trips' times"
    else:
        how = "no block_id, so the fewest buses that run the trips"
    free: list[tuple[int, int]] = []  # (time the bus is free, bus)
    trip_bus, n_buses = [], 0
    for arr, _, end in times:
        if free and free[0][0] <= arr[0]:
            _, bus = heapq.heappop(free)
        else:
            bus, n_buses = n_buses, n_buses + 1
        trip_bus.append(bus)
        heapq.heappush(free, (end, bus))
    return n_buses, trip_bus, how


def _overlaps(trip_bus: list[int], times: list[TripSchedule]) -> bool:
    last: dict[int, int] = {}
    for bus, (arr, _, end) in zip(trip_bus, times, strict=True):
        if bus in last and arr[0] < last[bus]:
            return True
        last[bus] = end
    return False
