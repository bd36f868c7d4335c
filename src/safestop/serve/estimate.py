"""State estimation from vehicle reports: where each bus is, how fast, how late, and the stop queues.

A bus's progress is one integer, its *leg* ``g = ordinal * S + stop`` (``S`` stops; the depot at
the end of trip ``n`` is leg ``(n + 1) * S``), and one cumulative distance; the zone of leg ``g``
starts at ``(g // S) * L + theta[g % S] - delta``. Legs and distances never go backwards. From a
report the estimator takes, in this order of trust:

* position: ``odometer`` (distance along the route since the vehicle's first trip began), else
  latitude/longitude projected onto the route's shape (blended with the dead-reckoned prediction,
  more weight on the report the longer since the last one), else the stop sequence and status;
* at a stop: ``current_status`` with ``current_stop_sequence``, else stopped (speed under 0.5 m/s)
  inside a zone (widened by the GPS tolerance);
* speed level: ``speed`` divided by the traffic factor, else the distance covered since the last
  report, rounded to a level and limited to one the bus can still brake from;
* riders on board: automatic passenger counts posted to ``/v1/stop-counts``, else boardings
  (the expected queue at departure) less the expected alighting of the scenario's rule (the paper's
  mean draw, the stop's share, or the OD table's expected share) at every stop since the depot;
* queues: the last posted count, or 0 at the last estimated departure, whichever is later, plus
  the scenario demand's expected batches since then, less what a bus dwelling there has boarded
  since it arrived (or since the count) at the scenario's mean boarding rate.
docs/serve.md gives the errors of each on simulated feeds.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import numpy as np

from safestop.model import rules
from safestop.model.plant import PlantModel
from safestop.serve.adapter import DWELL, MOVE, expected_alighting_share
from safestop.serve.feed import VehicleReport
from safestop.serve.geometry import RouteShape

__all__ = ["GPS_TOLERANCE_M", "MAX_OFF_ROUTE_M", "Rejected", "RouteEstimator", "Track", "trip_index"]

MAX_OFF_ROUTE_M = 100.0
"""A GPS position farther than this from the route's shape is not this route's bus: skipped."""

GPS_TOLERANCE_M = 20.0
"""How far outside a stop's zone a stopped bus may appear and still count as at the stop."""

UNSEEN_DWELL_S = 10
"""Reports closer than this cannot hide a whole dwell at a stop between them."""

STOPPED_JITTER_M = 30.0
"""A stopped bus's GPS position within this of the prediction is taken as noise, not movement (3 sigma at 10 m)."""

_EPS = 1e-9


class Rejected(Exception):  # noqa: N818 - a control-flow signal carrying the counted reason
    """A report skipped for ``reason`` (one of the counted reasons)."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


@dataclass
class Track:
    """The estimate of one bus from its last accepted report."""

    vehicle_id: str
    bus: int
    t_s: int
    timestamp_s: float
    leg: int
    position_m: float
    level: int
    arrival_s: int
    onboard: int
    onboard_t_s: int  # when ``onboard`` was last counted or estimated
    source: str
    offset_m: float = 0.0
    trip_id: str | None = None
    # Dead reckoning since the report: the second, position and level the advice given since leads to.
    anchor: tuple[int, float, int] | None = None

    @property
    def mode(self) -> int:
        """DWELL if the bus is at the stop of its leg, MOVE if heading to it."""
        return DWELL if self.level == 0 else MOVE


@dataclass
class _Queue:
    count_t_s: int = -1
    count: int = 0
    departure_t_s: int = -1


def trip_index(trip_ids: list[str]) -> dict[str, int]:
    """The scenario trip each GTFS ``trip_id`` a vehicle may report is on.

    A trip's own id, and for a cycle of an out-and-back route (``gtfs import`` labels it
    ``OUTBOUND+INBOUND``) each direction's trip_id too: an agency's vehicles report the static
    feed's trip they run, the outbound one on the way out and the inbound one on the way back. A
    whole label wins over a part of another, and the first cycle over a later one with the same part.
    """
    index = {tid: n for n, tid in enumerate(trip_ids)}
    for n, tid in enumerate(trip_ids):
        for part in tid.split("+") if "+" in tid else ():
            if part:
                index.setdefault(part, n)
    return index


@dataclass
class RouteEstimator:
    """Tracks of one route's buses and its stop queues, in scenario seconds."""

    model: PlantModel
    shape: RouteShape
    trip_ids: list[str]
    tracks: dict[int, Track] = field(default_factory=dict)
    pending_onboard: dict[str, tuple[int, int]] = field(default_factory=dict)
    # GPS fixes projected onto the shape ahead of their reports, all of a message's at once: (lat, lon,
    # predicted loop position) -> (loop position, offset); what :meth:`update` finds here it takes
    projected: dict[tuple[float, float, float], tuple[float, float]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        m = self.model
        self.n_stops = m.n_stops
        self.trip_index = trip_index(self.trip_ids)
        self.queues = [_Queue() for _ in range(m.n_stops)]
        self._cum: list[list[float]] = [[] for _ in range(m.n_stops)]
        tt = m.timetable
        self._bus_ordinal = {}
        for h, trips in enumerate(tt.bus_trips):
            for ordinal, n in enumerate(trips):
                self._bus_ordinal[n] = (h, ordinal)
        self.factor_mps = m.scenario.traffic.factor_mps
        self.mean_alight = m.scenario.alighting.distribution().mean

    # -- geometry of legs -------------------------------------------------------------------
    def zone_start(self, leg: int) -> float:
        """Cumulative position where the zone of ``leg`` begins."""
        return (leg // self.n_stops) * self.model.loop_m + self.model.theta[leg % self.n_stops] - self.model.delta

    def leg_ahead(self, position_m: float) -> int:
        """The first leg whose zone begins beyond ``position_m`` (the stop a moving bus heads to)."""
        s, loop = self.n_stops, self.model.loop_m
        n = max(0, math.floor((position_m + self.model.delta) / loop))
        for g in range(n * s, (n + 2) * s + 1):
            if self.zone_start(g) > position_m + _EPS:
                return g
        return (n + 2) * s

    def ordinal_stop(self, leg: int, mode: int) -> tuple[int, int]:
        """(ordinal, stop) of the plant's bus on ``leg``: a bus heading to the depot is still on its trip."""
        stop = leg % self.n_stops
        ordinal = leg // self.n_stops
        if mode == MOVE and stop == 0:
            ordinal -= 1
        return ordinal, stop

    def sequence_leg(self, ordinal: int, sequence: int) -> int:
        """Leg of a GTFS ``stop_sequence`` (1 the depot at the start, S + 1 the depot at the end) on a trip."""
        return ordinal * self.n_stops + max(0, min(sequence - 1, self.n_stops))

    # -- reports ----------------------------------------------------------------------------
    def resolve(self, report: VehicleReport, vehicles: dict[str, int]) -> tuple[int, int, str | None]:
        """(bus, ordinal, trip_id) of a report, from its trip or from the vehicle's last trip."""
        if report.trip_id is not None:
            n = self.trip_index.get(report.trip_id)
            if n is None:
                raise Rejected("unknown_trip")
            bus, ordinal = self._bus_ordinal[n]
            return bus, ordinal, report.trip_id
        known = vehicles.get(report.vehicle_id)
        if known is None or known not in self.tracks:
            raise Rejected("unknown_vehicle")
        tr = self.tracks[known]
        ordinal, _ = self.ordinal_stop(tr.leg, tr.mode)
        return known, ordinal, tr.trip_id

    def predict(self, track: Track, t_s: int) -> float:
        """Dead-reckoned cumulative position at ``t_s``: the reported level held, stopping at the zone."""
        if track.mode == DWELL or t_s <= track.t_s:
            return track.position_m
        t0, pos, level = track.anchor if track.anchor is not None and track.anchor[0] <= t_s else (
            track.t_s, track.position_m, track.level)
        step = level * self.model.lam * self.factor_mps
        return min(pos + (t_s - t0) * step, self.zone_start(track.leg))

    def predicted(self, bus: int, t_s: int) -> float:
        """Where a report of ``bus`` at ``t_s`` is expected: dead reckoned from its track, else its schedule."""
        prev = self.tracks.get(bus)
        return self.predict(prev, t_s) if prev is not None else self.model.desired_position(bus, t_s)

    def project_ahead(self, fixes: list[tuple[float, float, int, int]]) -> None:
        """Project the GPS fixes ``(lat, lon, bus, t_s)`` of a message in one pass (see :attr:`projected`)."""
        if not fixes:
            return
        loop = self.model.loop_m
        near = [self.predicted(bus, t_s) % loop for _, _, bus, t_s in fixes]
        lat = np.array([f[0] for f in fixes])
        lon = np.array([f[1] for f in fixes])
        for (la, lo, _, _), n, got in zip(fixes, near, self.shape.project_many(lat, lon, np.array(near)),
                                          strict=True):
            self.projected[(la, lo, n)] = got

    def advised(self, track: Track, t_s: int, position_m: float, level: int) -> None:
        """The bus was advised ``level`` at ``t_s`` from ``position_m``: dead reckoning follows the advice."""
        if track.mode == DWELL or level < 1:
            return
        step = level * self.model.lam * self.factor_mps
        track.anchor = (t_s + 1, min(position_m + step, self.zone_start(track.leg)), level)

    def update(self, report: VehicleReport, t_s: int, timestamp_s: float, bus: int, ordinal: int,
               trip_id: str | None) -> Track:
        """Fold one report into the bus's track (raises :class:`Rejected` with the reason to skip it)."""
        m, s, loop = self.model, self.n_stops, self.model.loop_m
        prev = self.tracks.get(bus)
        if prev is not None and prev.vehicle_id == report.vehicle_id:
            if timestamp_s < prev.timestamp_s:
                raise Rejected("out_of_order")
            if timestamp_s == prev.timestamp_s:
                raise Rejected("duplicate")
        if prev is not None and t_s < prev.t_s:
            raise Rejected("out_of_order")  # another vehicle reported this block later already
        lo, hi = ordinal * s, (ordinal + 1) * s  # the legs of this trip
        pred = self.predicted(bus, t_s)
        offset = 0.0
        raw = math.nan
        seq_leg = self.sequence_leg(ordinal, report.stop_sequence) if report.stop_sequence is not None else None
        if report.odometer_m is not None:
            if not self.zone_start(lo) - loop <= report.odometer_m <= self.zone_start(hi) + loop:
                raise Rejected("bad_odometer")  # a loop or more off the trip it reports: not clamped onto it
            pos, source = report.odometer_m, "odometer"
        elif report.latitude is not None and report.longitude is not None:
            got = self.projected.pop((report.latitude, report.longitude, pred % loop), None)
            x, offset = got if got is not None else self.shape.project(report.latitude, report.longitude,
                                                                        near_m=pred % loop)
            if offset > MAX_OFF_ROUTE_M:
                raise Rejected("off_route")
            base = ordinal * loop + x
            meas = min((base + j * loop for j in (-1, 0, 1)), key=lambda c: abs(c - pred))
            raw = meas
            if prev is not None:
                dt = max(1, t_s - prev.t_s)
                stopped = report.speed_mps is not None and report.speed_mps < 0.5
                if stopped and abs(meas - pred) < STOPPED_JITTER_M:
                    meas = pred  # a stopped bus has not moved: the difference is GPS noise
                else:
                    gain = dt / (dt + 2.0)  # long gaps: the report; 1 s apart: a third of it
                    meas = pred + gain * (meas - pred)
            pos, source = meas, "gps"
        elif seq_leg is not None:
            if report.status == "STOPPED_AT":
                pos = self.zone_start(seq_leg) + m.delta
            else:
                pos = min(pred, self.zone_start(seq_leg) - _EPS)
            source = "stop_sequence"
        else:
            raise Rejected("no_position")
        pos = min(max(pos, self.zone_start(lo)), self.zone_start(hi) + 2 * m.delta - _EPS)
        if prev is not None and source != "gps":
            pos = max(pos, prev.position_m)  # a bus does not go backwards (GPS estimates may be corrected back)
        # at a stop, or heading to one
        speed = report.speed_mps
        stopped = speed is not None and speed < 0.5
        if report.status == "STOPPED_AT" and seq_leg is not None:
            leg, dwelling = seq_leg, True
        elif report.status in ("IN_TRANSIT_TO", "INCOMING_AT") and seq_leg is not None:
            leg, dwelling = seq_leg, False
        else:
            leg = self.leg_ahead(pos)
            probe = raw if source == "gps" else pos  # the report itself: the estimate lags a bus that stopped
            near = self.leg_ahead(probe - m.delta * 2 - GPS_TOLERANCE_M)  # the zone the bus may be in
            near_start = self.zone_start(near)
            in_zone = near_start - GPS_TOLERANCE_M <= probe < near_start + 2 * m.delta + GPS_TOLERANCE_M
            dwelling = stopped and in_zone
            if dwelling:
                leg = near
            if prev is not None and prev.mode == MOVE and leg > prev.leg and t_s - prev.t_s < UNSEEN_DWELL_S:
                # Every stop is served: a bus reported moving towards it a moment ago cannot have dwelt
                # there and left unseen. The estimate ran ahead; the bus is at (or entering) that stop.
                leg, dwelling = prev.leg, stopped
                pos = min(pos, self.zone_start(leg) + (m.delta if stopped else 0.0))
        if prev is not None and prev.mode == DWELL and stopped and report.status is None:
            leg, dwelling = prev.leg, True  # still stopped: still at the stop, whatever the GPS says
        if prev is not None:
            if leg < prev.leg or (leg == prev.leg and prev.mode == DWELL and not dwelling):
                leg, dwelling = (prev.leg, prev.mode == DWELL) if leg < prev.leg else (leg + 1, False)
        leg = min(max(leg, lo), hi)
        zs = self.zone_start(leg)
        if not dwelling and leg - 1 >= 0:
            pos = max(pos, self.zone_start(leg - 1))  # not behind the stop it has left
        if dwelling:
            pos = min(max(pos, zs), zs + 2 * m.delta - _EPS)
            level = 0
        else:
            level = self._level(speed, prev, pos, t_s, zs - pos)
        onboard, onboard_t = self._onboard(report.vehicle_id, prev, leg, dwelling, t_s)
        arrival = t_s
        if dwelling and prev is not None:
            arrival = prev.arrival_s if prev.leg == leg and prev.mode == DWELL else (prev.t_s + t_s) // 2
        if prev is not None and prev.mode == DWELL and (leg > prev.leg or not dwelling):
            q = self.queues[prev.leg % s]
            q.departure_t_s = max(q.departure_t_s, (prev.t_s + t_s) // 2)
        track = Track(report.vehicle_id, bus, t_s, timestamp_s, leg, pos, level, arrival, onboard, onboard_t,
                      source, offset, trip_id if trip_id is not None else (prev.trip_id if prev else None))
        self.tracks[bus] = track
        return track

    def _level(self, speed: float | None, prev: Track | None, pos: float, t_s: int, room_m: float) -> int:
        m = self.model
        step = m.lam * self.factor_mps
        if speed is not None:
            level = round(speed / step)
        elif prev is not None and t_s > prev.t_s:
            level = round((pos - prev.position_m) / (t_s - prev.t_s) / step)
        else:
            level = prev.level if prev is not None else 1
        level = min(max(level, 1), m.n_levels)
        # one the bus can still brake from: the rules allow level - 1 next second only if it can
        while level > 1 and not m.braking_ok(level - 1, room_m, self.factor_mps):
            level -= 1
        return level

    def _onboard(self, vehicle_id: str, prev: Track | None, leg: int, dwelling: bool, t_s: int) -> tuple[int, int]:
        counted = self.pending_onboard.pop(vehicle_id, None)
        if counted is not None and (prev is None or counted[0] >= prev.onboard_t_s):
            return counted[1], counted[0]
        if prev is None:
            return 0, t_s
        onboard, at = prev.onboard, prev.onboard_t_s
        event_t = (prev.t_s + t_s) // 2
        if event_t <= at:
            return onboard, at  # a count newer than the change seen
        m = self.model
        if prev.mode == DWELL and (leg > prev.leg or not dwelling):  # departed: the queue boarded
            onboard = min(m.capacity, onboard + self.queue(prev.leg % self.n_stops, event_t, drain=False))
            at = event_t
        if dwelling and (prev.leg != leg or prev.mode != DWELL):  # arrived
            stop = leg % self.n_stops
            onboard = 0 if stop == 0 else max(0, onboard - round(self.expected_alighting(stop, onboard, event_t)))
            at = event_t
        return onboard, at

    def expected_alighting(self, stop: int, onboard: int, t_s: int) -> float:
        """The riders expected to alight at street ``stop`` from ``onboard``, under the scenario's alighting.

        The paper's draw: its mean; shares: the stop's share of the riders on board; an OD table: the
        expected share of them bound for the stop (:func:`safestop.serve.adapter.expected_alighting_share`).
        Never more than are on board.
        """
        m = self.model
        if m.destinations is not None:
            return onboard * expected_alighting_share(m, stop, t_s)
        return min(float(onboard), rules.expected_alighting(float(onboard), m.scenario.alighting.share_at(stop),
                                                            self.mean_alight))

    def post_count(self, stop: int, t_s: int, waiting: int) -> None:
        """A passenger count at a stop (taken at ``t_s``)."""
        q = self.queues[stop]
        if t_s >= q.count_t_s:
            q.count_t_s, q.count = t_s, waiting

    def post_onboard(self, vehicle_id: str, bus: int | None, t_s: int, onboard: int) -> None:
        """An automatic passenger count of riders on board."""
        tr = self.tracks.get(bus) if bus is not None else None
        if tr is not None and tr.vehicle_id == vehicle_id:
            if t_s >= tr.onboard_t_s:
                tr.onboard, tr.onboard_t_s = onboard, t_s
        else:
            self.pending_onboard[vehicle_id] = (t_s, onboard)

    def queue(self, stop: int, t_s: int, drain: bool = True) -> int:
        """Expected waiting passengers at ``stop`` at the start of second ``t_s`` (whole passengers).

        With ``drain``, less the riders the buses dwelling there have boarded since they arrived (or
        since the last count, if later) at the scenario's mean boarding rate, as far as they have room.
        """
        q = self.queues[stop]
        if q.count_t_s >= q.departure_t_s and q.count_t_s >= 0:
            base, since = q.count, q.count_t_s
        else:
            base, since = 0, q.departure_t_s
        if since > t_s:  # a count taken after the second asked about: it is the best known
            return base
        expected = self._expected_until(stop, t_s) - (self._expected_until(stop, since) if since >= 0 else 0.0)
        waiting = int(base + math.floor(expected + 0.5))
        if drain and waiting > 0:
            waiting = max(0, waiting - self._boarded_since(stop, t_s, since))
        return waiting

    def _boarded_since(self, stop: int, t_s: int, since: int) -> int:
        """Riders the buses dwelling at ``stop`` boarded from their arrival (or ``since``) to ``t_s``."""
        m = self.model
        boarded = 0
        for tr in self.tracks.values():
            if tr.mode != DWELL or tr.leg % self.n_stops != stop:
                continue
            start = max(tr.arrival_s, since)
            if t_s > start:
                room = max(0, m.capacity - tr.onboard)
                boarded += min(room, math.floor((t_s - start) * m.board_rate + 1e-9))
        return boarded

    def _expected_until(self, stop: int, t_s: int) -> float:
        """Expected passengers of every batch at ``stop`` from second 0 to ``t_s`` (a running sum, grown on demand)."""
        sums = self._cum[stop]
        k = t_s // self.model.period  # batches at 0, period, ..., k * period
        while len(sums) <= k:
            b = len(sums) * self.model.period
            sums.append((sums[-1] if sums else 0.0) + self.model.batch_distribution(stop, b).mean)
        return sums[k] if k >= 0 else 0.0

    def deviation_s(self, track: Track, t_s: int, position_m: float) -> float:
        """Seconds behind the timetable (negative: ahead): a moving bus against pd, a dwelling one by its arrival."""
        m = self.model
        if track.mode == DWELL:
            ordinal, stop = self.ordinal_stop(track.leg, DWELL)
            sched = m.timetable.scheduled(track.bus, ordinal, stop)
            return float(track.arrival_s - sched[0]) if sched is not None else 0.0
        horizon = int(m.timetable.end_s.max()) + 1 if m.timetable.n_trips else 1
        tau = bisect.bisect_left(range(horizon), position_m - 1e-6, key=lambda k: m.desired_position(track.bus, k))
        return float(t_s - tau)
