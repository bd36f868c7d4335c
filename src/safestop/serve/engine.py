"""The advisory service without HTTP: reports in, estimates, the controller's advice out, metrics.

One :class:`Route` per scenario (a route's trips, buses, shape, estimator and controller); the
:class:`AdvisoryService` finds a report's route by its trip (or by the vehicle's last trip),
folds it into the estimate, and computes that bus's advice at the report's second with the same
look-ahead controller the simulator runs. A tick (every second of the service's clock) recomputes
the advice of buses not reported since, from their dead-reckoned state, and marks buses stale.
A rejected report changes nothing: the last good advice stays, its age growing, and is marked
stale once the bus's last report is older than ``stale_s``.
"""

from __future__ import annotations

import logging
import math
import time
from collections import Counter, OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from prometheus_client import CollectorRegistry, Gauge, Histogram
from prometheus_client import Counter as PromCounter

from safestop.model.plant import PlantModel
from safestop.model.scenario import Scenario
from safestop.policies.base import Policy
from safestop.serve.adapter import (
    DWELL,
    GARAGE,
    MOVE,
    bus_state,
    decide_bus,
    make_controller,
    plant_state,
    record_history,
)
from safestop.serve.board import Trail
from safestop.serve.estimate import Rejected, RouteEstimator, Track
from safestop.serve.feed import (
    DEFAULT_MAX_VEHICLES,
    FeedDecodeError,
    VehicleReport,
    check_timestamp,
    decode_feed,
)
from safestop.serve.geometry import RouteShape
from safestop.sim.realtime_gc import DecisionGC

__all__ = ["REJECT_REASONS", "AdvisoryService", "IngestResult", "Route", "trip_ids_of"]

REJECT_REASONS = ("malformed", "too_large", "unauthorized", "no_vehicle_id", "unknown_vehicle", "unknown_trip",
                  "future_timestamp", "out_of_order", "duplicate", "too_old", "off_route", "no_position",
                  "bad_count", "bad_timestamp", "timestamp_not_seconds", "bad_position", "bad_speed",
                  "bad_odometer", "bad_id", "too_many_vehicles", "duplicate_in_message", "too_many_ids",
                  "slow_body", "bad_host", "cross_site", "bad_content_type", "shed")
"""Every reason a report (or a whole body) is skipped; each is a label of the rejected-reports counter."""

EDGE_REASONS = frozenset({"bad_timestamp", "timestamp_not_seconds", "future_timestamp", "too_old", "bad_position",
                          "bad_speed", "bad_odometer", "bad_id", "no_vehicle_id"})
"""Reasons that are the report's own fault, whatever the service knows: a body of nothing else is a 422."""

MAX_PENDING_IDS = 10_000
"""Most on-board counts kept for vehicles not (yet) reported; more are refused as ``too_many_ids``."""

MAX_COUNT = 100_000
"""The largest passenger count taken (waiting at a stop, or on board)."""

MAX_UNKNOWN_SHOWN = 50
"""How many unknown vehicle and trip ids the service keeps to show (the most recent)."""

UNKNOWN_LOG_EVERY_S = 60.0
"""Unknown ids are logged at most once a minute (with how many were seen since)."""

log = logging.getLogger("safestop.serve")


def _whole(x: object) -> int:
    """A count or an index: an int, or a float holding a whole number (JSON's 3.0); nothing else."""
    if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x) or x != int(x):
        raise ValueError("not a whole number")
    return int(x)


def _id(x: object) -> str:
    if not isinstance(x, str | int) or isinstance(x, bool) or not str(x) or len(str(x)) > 200:
        raise ValueError("not an id")
    return str(x)


def trip_ids_of(scenario: Scenario) -> list[str]:
    """GTFS trip ids of the scenario's trips: an imported trip's label, else ``<scenario>-<n>``."""
    from safestop.model.timetable import build_timetable

    labels = [t.label for t in (scenario.timetable.trips or [])]
    n_trips = build_timetable(scenario).n_trips
    return [labels[n] if n < len(labels) and labels[n] else f"{scenario.name}-{n}" for n in range(n_trips)]


@dataclass
class Route:
    """One route: scenario, plant model, controller, shape and the estimator of its buses."""

    scenario: Scenario
    model: PlantModel
    policy: Policy
    estimator: RouteEstimator
    advice: dict[int, dict[str, Any]] = field(default_factory=dict)
    trail: Trail = field(init=False)  # the last hour's reported positions (the page's time-space diagram)
    heard: dict[int, float] = field(default_factory=dict)  # bus -> the service's time its last report came in

    def __post_init__(self) -> None:
        self.trail = Trail(self.model.n_buses)

    @classmethod
    def build(cls, scenario: Scenario, shape: RouteShape | None, policy: str, horizon_s: int | str | None) -> Route:
        """A route with its controller warmed up."""
        sc, model, pol = make_controller(scenario, policy, horizon_s)
        shape = shape if shape is not None else RouteShape.circle(model.loop_m)
        return cls(sc, model, pol, RouteEstimator(model, shape, trip_ids_of(sc)))

    @property
    def name(self) -> str:
        """The route id (the scenario's name)."""
        return self.scenario.name


@dataclass
class IngestResult:
    """What became of one body of reports."""

    accepted: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    advice: list[dict[str, Any]] = field(default_factory=list)
    ticked: list[dict[str, Any]] = field(default_factory=list)  # advice the feed clock's tick gave meanwhile

    def to_json(self) -> dict[str, Any]:
        """The response body of a POST."""
        return {"accepted": self.accepted, "rejected": dict(self.rejected), "advice": self.advice}

    @property
    def status(self) -> int:
        """422 if nothing was accepted and a report was refused for its own values (see EDGE_REASONS), else 200."""
        if self.accepted == 0 and any(r in EDGE_REASONS for r in self.rejected):
            return 422
        return 200


class AdvisoryService:
    """Routes, their estimates and advice, the counters; ``clock`` gives the service's time (unix s).

    ``epoch_s`` is the unix time of scenario second 0. With ``feed_clock`` the service's time is
    the newest feed header timestamp rather than the wall clock (replays run faster than real time).
    ``refresh_s``: a bus whose advice is this many seconds old gets new advice from its
    dead-reckoned state at the next tick (default 1 s with the feed's clock, 2 s live).
    """

    def __init__(self, routes: list[Route], *, epoch_s: float, stale_s: float = 45.0, max_future_s: float = 5.0,
                 max_age_s: float = 600.0, feed_clock: bool = False, refresh_s: int | None = None,
                 wall_clock: Callable[[], float] = time.time, max_vehicles: int = DEFAULT_MAX_VEHICLES,
                 max_feed_jump_s: float = 86_400.0) -> None:
        self.routes = routes
        self.epoch_s = epoch_s
        self.stale_s, self.max_future_s, self.max_age_s = stale_s, max_future_s, max_age_s
        self.feed_clock = feed_clock
        self.max_vehicles = max_vehicles
        # load shedding (live): see start_tick
        self.shed_lag_s, self.shed_report_age_s, self.max_refresh_per_tick = 0.5, 3.0, 200
        self.behind = False
        self.behind_at_s: float | None = None  # when the service was last found behind (its clock)
        self._tick_late = False
        self.bodies_waiting = 0  # feed bodies queued for their turn (the app counts them): reports not yet heard
        # how far behind its own pace a route's pushed feed arrives: a message's lag (service time
        # minus its header's) over the least lag of the route's last minute; a backlog of requests
        # grows it, a feed that is always 30 s old does not; backlog_s is the largest over the routes
        self.backlog_window_s, self.backlog_s = 60.0, 0.0
        self._lags: dict[int, deque[tuple[float, float]]] = {}
        self._backlogs: dict[int, float] = {}
        self._lag_noted_s = -math.inf
        self._refresh_budget: int | None = None
        self.max_feed_jump_s = max_feed_jump_s
        # the most recent unknown vehicle and trip ids, with how often and when last seen
        self.unknown: dict[str, OrderedDict[str, list[float]]] = {"vehicle": OrderedDict(), "trip": OrderedDict()}
        self._unknown_logged_s = -math.inf
        self._unknown_since_log = 0
        # Advice older than this is recomputed from the dead-reckoned state at a tick. A replay asks
        # for advice every second; live, a bus reporting every second is left to its own reports
        # (its advice is at most a second old when the tick comes, mid-way between its reports).
        self.refresh_s = refresh_s if refresh_s is not None else (1 if feed_clock else 2)
        self._wall = wall_clock
        self._feed_now: float | None = None
        self.vehicles: dict[str, tuple[int, int]] = {}  # vehicle id -> (route index, bus)
        self._block_vehicle: dict[tuple[int, int], str] = {}  # (route index, bus) -> vehicle id
        self._trips: dict[str, int] = {}
        for i, r in enumerate(routes):
            for tid in r.estimator.trip_index:
                self._trips.setdefault(tid, i)
        self._route_names = {r.name: i for i, r in enumerate(routes)}
        self.last_tick_s: int | None = None
        self.version = 0  # bumped whenever advice changes (the event stream waits on it)
        self.collector = DecisionGC()
        self.registry = CollectorRegistry()
        reg = self.registry
        self.m_decision = Histogram("safestop_decision_seconds", "Wall time of one bus's controller decision",
                                    registry=reg, buckets=(0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.25))
        self.m_latency = Histogram("safestop_report_to_advice_seconds",
                                   "From a report's arrival to its advice being ready to serve", registry=reg,
                                   buckets=(0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.25, 1.0))
        self.m_feed_age = Gauge("safestop_feed_age_seconds", "Age of the newest accepted report", registry=reg)
        self.m_tracked = Gauge("safestop_buses_tracked", "Buses with an estimate", registry=reg)
        self.m_stale = Gauge("safestop_buses_stale", "Buses whose last report is older than the stale limit",
                             registry=reg)
        self.m_accepted = PromCounter("safestop_reports_accepted", "Vehicle reports folded into an estimate",
                                      registry=reg)
        self.m_rejected = PromCounter("safestop_reports_rejected", "Reports or bodies skipped, by reason",
                                      ["reason"], registry=reg)
        self.m_fetch = PromCounter("safestop_feed_fetch_errors", "Polls of the feed that failed",
                                   ["reason"], registry=reg)
        self.m_gc = PromCounter("safestop_gc_collections", "Garbage collections run between ticks", registry=reg)
        for reason in REJECT_REASONS:
            self.m_rejected.labels(reason)
        self.rejected: Counter[str] = Counter()
        self.fetch_errors: Counter[str] = Counter()
        self.accepted = 0
        self.newest_report_s: float | None = None

    # -- time ---------------------------------------------------------------------------------
    def now(self) -> float:
        """The service's time, unix seconds."""
        if self.feed_clock:
            return self._feed_now if self._feed_now is not None else self.epoch_s
        return self._wall()

    def scenario_second(self, unix_s: float) -> int:
        """Scenario second of a unix time."""
        return math.floor(unix_s - self.epoch_s + 1e-9)

    # -- input --------------------------------------------------------------------------------
    def reject(self, reason: str, n: int = 1) -> None:
        """Count ``n`` skipped reports (or bodies) for ``reason``."""
        self.rejected[reason] += n
        self.m_rejected.labels(reason).inc(n)

    def ingest_body(self, body: bytes, content_type: str, max_bytes: int, arrived_s: float | None = None
                    ) -> IngestResult:
        """Decode a FeedMessage and fold it in (raises FeedDecodeError, counted as ``malformed``)."""
        arrived = time.perf_counter() if arrived_s is None else arrived_s
        try:
            header_ts, reports, skipped = decode_feed(body, content_type, max_bytes, self.max_vehicles)
        except FeedDecodeError as exc:
            self.reject(exc.code)
            raise
        if header_ts is not None and self.feed_clock:
            now = self.now()
            if header_ts > now + self.max_feed_jump_s or header_ts < self.epoch_s - self.max_feed_jump_s:
                self.reject("future_timestamp" if header_ts > now else "too_old")
                raise FeedDecodeError(f"header timestamp {header_ts:.0f} is over {self.max_feed_jump_s:.0f} s from "
                                      f"the feed's clock ({now:.0f})",
                                      "future_timestamp" if header_ts > now else "too_old", 422)
        result = self.ingest(header_ts, reports, arrived)
        for reason, n in skipped.items():
            self.reject(reason, n)
            result.rejected[reason] += n
        return result

    def ingest(self, header_ts: float | None, reports: list[VehicleReport], arrived: float) -> IngestResult:
        """Fold reports in and compute the advice of every bus reported; ``arrived`` is a perf_counter time."""
        if self.feed_clock and header_ts is not None:
            self._feed_now = max(self._feed_now or header_ts, header_ts)
        now = self.now()
        result = IngestResult()
        latest: dict[str, VehicleReport] = {}  # a vehicle repeated in a message: its newest report only
        repeated = 0
        for rep in reports:
            seen = latest.get(rep.vehicle_id)
            if seen is not None:
                repeated += 1
                if (seen.timestamp_s or -math.inf) > (rep.timestamp_s or -math.inf):
                    continue
            latest[rep.vehicle_id] = rep
        if repeated:
            self.reject("duplicate_in_message", repeated)
            result.rejected["duplicate_in_message"] += repeated
        touched: dict[tuple[int, int], dict[int, None]] = {}  # a bus decided once per message
        projected = self._project_ahead(list(latest.values()), header_ts, now) if len(latest) > 1 else []
        for rep in latest.values():
            try:
                ri, bus, t_s = self._fold(rep, header_ts, now)
            except Rejected as exc:
                reason = exc.reason
                if reason == "out_of_order" and (self.behind or self.bodies_waiting):
                    # overtaken in the service's own queue by a newer report of the vehicle, folded in
                    # already: superseded, shed (the feed did nothing wrong)
                    reason = "shed"
                self.reject(reason)
                result.rejected[reason] += 1
                if reason in ("unknown_vehicle", "unknown_trip"):
                    self._note_unknown(rep, reason)
                continue
            result.accepted += 1
            route = self.routes[ri]
            route.trail.add(bus, t_s, route.estimator.tracks[bus].position_m % route.model.loop_m)
            route.heard[bus] = now
            touched.setdefault((ri, t_s), {})[bus] = None
        for ri in projected:
            self.routes[ri].estimator.projected.clear()
        if not self.feed_clock and header_ts is not None and touched:
            for ri in {ri for ri, _ in touched}:
                self._note_lag(ri, now, now - header_ts)
        self.accepted += result.accepted
        self.m_accepted.inc(result.accepted)
        for (ri, t_s), buses in sorted(touched.items()):
            if self.behind and now - self.epoch_s - t_s > self.shed_report_age_s:
                self.reject("shed", len(buses))  # folded in; its decision would come too late to use
                result.rejected["shed"] += len(buses)
                continue
            result.advice.extend(self._advise(self.routes[ri], t_s, list(buses), now))
        if touched:
            self.m_latency.observe(time.perf_counter() - arrived)
            self.version += 1
        if self.feed_clock:
            result.ticked = self.tick()
        self.m_tracked.set(len(self.vehicles))
        return result

    def _note_lag(self, route: int, now: float, lag: float) -> None:
        """Keep the route's backlog (see ``backlog_s``) and whether the service is behind, from a message's lag."""
        lags = self._lags.setdefault(route, deque())
        while lags and lags[-1][1] >= lag:  # a monotonic queue: the least lag of the window at its head
            lags.pop()
        lags.append((now, lag))
        while lags[0][0] < now - self.backlog_window_s:
            lags.popleft()
        self._backlogs[route] = max(0.0, lag - lags[0][1])
        self._lag_noted_s = now
        self.backlog_s = max(self._backlogs.values())
        self._update_behind(now)

    def _update_behind(self, now: float) -> None:
        """Whether the service is behind (see :meth:`start_tick`), and the service second it last was."""
        self.behind = self._tick_late or (not self.feed_clock and self.backlog_s > self.shed_report_age_s)
        if self.behind:
            self.behind_at_s = now

    def _locate(self, rep: VehicleReport, header_ts: float | None, now: float
                ) -> tuple[float, int, int, int, str | None, int]:
        """(timestamp, route index, bus, ordinal, trip id, scenario second) of a report, or Rejected."""
        ts = rep.timestamp_s if rep.timestamp_s is not None else (header_ts if header_ts is not None else now)
        if ts > now + self.max_future_s:
            raise Rejected("future_timestamp")
        if ts < now - self.max_age_s or ts < self.epoch_s:
            raise Rejected("too_old")
        ri = self._route_of(rep)
        est = self.routes[ri].estimator
        where = self.vehicles.get(rep.vehicle_id)
        known = {rep.vehicle_id: where[1]} if where is not None and where[0] == ri else {}
        bus, ordinal, trip_id = est.resolve(rep, known)
        return ts, ri, bus, ordinal, trip_id, self.scenario_second(ts)

    def _project_ahead(self, reports: list[VehicleReport], header_ts: float | None, now: float) -> list[int]:
        """Project a message's GPS fixes onto their routes' shapes in one pass a route; the routes touched.

        Only a cache: each report is still folded in order, and takes its projection from here
        when it is the one it would have computed (same fix, same predicted position).
        """
        fixes: dict[int, list[tuple[float, float, int, int]]] = {}
        for rep in reports:
            if rep.odometer_m is not None or rep.latitude is None or rep.longitude is None:
                continue
            try:
                _, ri, bus, _, _, t_s = self._locate(rep, header_ts, now)
            except Rejected:
                continue
            fixes.setdefault(ri, []).append((rep.latitude, rep.longitude, bus, t_s))
        for ri, batch in fixes.items():
            self.routes[ri].estimator.project_ahead(batch)
        return list(fixes)

    def _fold(self, rep: VehicleReport, header_ts: float | None, now: float) -> tuple[int, int, int]:
        ts, ri, bus, ordinal, trip_id, t_s = self._locate(rep, header_ts, now)
        est = self.routes[ri].estimator
        track = est.update(rep, t_s, ts, bus, ordinal, trip_id)
        before = self._block_vehicle.get((ri, bus))
        if before is not None and before != rep.vehicle_id:
            self.vehicles.pop(before, None)  # another vehicle took over this block
        self._block_vehicle[(ri, bus)] = rep.vehicle_id
        self.vehicles[rep.vehicle_id] = (ri, bus)
        self.newest_report_s = max(self.newest_report_s or ts, ts)
        del track
        return ri, bus, t_s

    def _note_unknown(self, rep: VehicleReport, reason: str) -> None:
        """Keep the id (the most recent :data:`MAX_UNKNOWN_SHOWN` of each kind) and log, at most once a minute."""
        kind, key = ("trip", rep.trip_id or "") if reason == "unknown_trip" else ("vehicle", rep.vehicle_id)
        seen = self.unknown[kind]
        now = self.now()
        entry = seen.pop(key, None) or [0, now]
        entry[0] += 1
        entry[1] = now
        seen[key] = entry
        while len(seen) > MAX_UNKNOWN_SHOWN:
            seen.popitem(last=False)
        self._unknown_since_log += 1
        wall = time.monotonic()
        if wall - self._unknown_logged_s >= UNKNOWN_LOG_EVERY_S:
            self._unknown_logged_s = wall
            log.warning("%d reports of unknown vehicles or trips since the last note; latest: %s %r (vehicle %r)",
                        self._unknown_since_log, kind, key[:80], rep.vehicle_id[:80])
            self._unknown_since_log = 0

    def unknown_ids(self) -> dict[str, list[dict[str, Any]]]:
        """The most recent unknown vehicle and trip ids, newest first, with their counts and last time seen."""
        return {f"{kind}s": [{"id": k, "reports": int(v[0]), "last_seen": v[1]} for k, v in reversed(seen.items())]
                for kind, seen in self.unknown.items()}

    def _route_of(self, rep: VehicleReport) -> int:
        if rep.trip_id is not None:
            ri = self._trips.get(rep.trip_id)
            if ri is None:
                raise Rejected("unknown_trip")
            return ri
        if rep.vehicle_id in self.vehicles:
            return self.vehicles[rep.vehicle_id][0]
        raise Rejected("unknown_vehicle")

    def post_counts(self, payload: dict[str, Any]) -> IngestResult:
        """Fold in passenger counts (stop counts and automatic passenger counts on board).

        ``{"timestamp": unix s, "route": id, "stops": [{"stop": i, "waiting": n}],
        "vehicles": [{"vehicle_id": v, "onboard": n}]}``; ``route`` may be left out with one route.
        The timestamp must be unix seconds within the window of the service's clock (as a report's);
        counts are whole numbers from 0 to :data:`MAX_COUNT`; at most ``max_vehicles`` entries each.
        On-board counts of vehicles not tracked yet are kept for their first report, up to
        :data:`MAX_PENDING_IDS` of them (``too_many_ids`` beyond).
        """
        result = IngestResult()
        now = self.now()
        reason = "bad_count"
        try:
            raw_ts = payload.get("timestamp", now)
            if isinstance(raw_ts, bool) or not isinstance(raw_ts, int | float):
                reason = "bad_timestamp"
                raise ValueError("timestamp")
            ts = float(raw_ts)
            why = check_timestamp(ts)
            ahead_s = self.max_feed_jump_s if self.feed_clock else self.max_future_s  # a feed's clock may lag
            if why is None and ts > now + ahead_s:
                why = "future_timestamp"
            if why is None and (ts < now - self.max_age_s or ts < self.epoch_s):
                why = "too_old"
            if why is not None:
                reason = why
                raise ValueError("timestamp")
            route = payload.get("route")
            ri = self._route_names[route] if route is not None else (0 if len(self.routes) == 1 else -1)
            if ri < 0:
                raise KeyError("route")
            est = self.routes[ri].estimator
            t_s = self.scenario_second(ts)
            raw_stops, raw_vehicles = payload.get("stops", []), payload.get("vehicles", [])
            if not isinstance(raw_stops, list) or not isinstance(raw_vehicles, list):
                raise TypeError("lists")
            if len(raw_stops) > 4 * est.n_stops or len(raw_vehicles) > self.max_vehicles:
                raise ValueError("too many")
            stops = [(_whole(s["stop"]), _whole(s["waiting"])) for s in raw_stops]
            vehicles = [(_id(v["vehicle_id"]), _whole(v["onboard"])) for v in raw_vehicles]
            if any(not 0 <= m < est.n_stops or not 0 <= n <= MAX_COUNT for m, n in stops) or any(
                    not 0 <= n <= MAX_COUNT for _, n in vehicles):
                raise ValueError("out of range")
        except (KeyError, ValueError, TypeError, AttributeError):
            self.reject(reason)
            result.rejected[reason] += 1
            return result
        for m, n in stops:
            est.post_count(m, t_s, n)
        for vid, n in vehicles:
            where = self.vehicles.get(vid)
            bus = where[1] if where is not None and where[0] == ri else None
            if bus is None and vid not in est.pending_onboard and self._pending() >= MAX_PENDING_IDS:
                self.reject("too_many_ids")
                result.rejected["too_many_ids"] += 1
                continue
            est.post_onboard(vid, bus, t_s, n)
            result.accepted += 1
        result.accepted += len(stops)
        return result

    def _pending(self) -> int:
        return sum(len(r.estimator.pending_onboard) for r in self.routes)

    # -- advice -------------------------------------------------------------------------------
    def _state(self, route: Route, t_s: int) -> Any:
        est, model = route.estimator, route.model
        buses = []
        for h in range(model.n_buses):
            tr = est.tracks.get(h)
            if tr is None:
                buses.append(bus_state(h, GARAGE, 0, 0, 0.0, 0, 0, 0, est.factor_mps))
                continue
            mode = tr.mode
            ordinal, stop = est.ordinal_stop(tr.leg, mode)
            pos = est.predict(tr, t_s)
            level = tr.anchor[2] if tr.anchor is not None and tr.anchor[0] <= t_s and mode == MOVE else tr.level
            if mode == MOVE and pos > tr.position_m:  # dead reckoned: the level it can still brake from
                while level > 1 and not model.braking_ok(level - 1, est.zone_start(tr.leg) - pos, est.factor_mps):
                    level -= 1
            buses.append(bus_state(h, mode, ordinal, stop, pos, level, tr.arrival_s, tr.onboard, est.factor_mps))
        return plant_state(t_s, buses, [est.queue(m, t_s) for m in range(model.n_stops)], model)

    def _advise(self, route: Route, t_s: int, buses: list[int], now: float) -> list[dict[str, Any]]:
        state = self._state(route, t_s)
        record_history(route.policy, state)
        out = []
        clock = time.perf_counter
        for h in buses:
            start = clock()
            level, options, plan = decide_bus(route.policy, state, h)
            self.m_decision.observe(clock() - start)
            if state.buses[h].mode == MOVE and len(options) > 1:
                route.estimator.advised(route.estimator.tracks[h], t_s, state.buses[h].position_m, level)
            advice = self._advice_json(route, state, h, level, options, now)
            route.advice[h] = advice
            out.append(advice)
        return out

    def _advice_json(self, route: Route, state: Any, h: int, level: int, options: tuple[int, ...],
                     now: float) -> dict[str, Any]:
        est, model = route.estimator, route.model
        tr: Track = est.tracks[h]
        bus = state.buses[h]
        t_s = state.t_s
        c = est.factor_mps
        if bus.mode == DWELL:
            action = "release" if level == 1 else "hold"
        elif bus.mode == MOVE:
            action = "stop" if options == (0,) else "drive"
        else:
            action = "none"
        speed_ratio = level * model.lam if bus.mode == MOVE or level else 0.0
        leg_next = tr.leg + 1 if (bus.mode == DWELL and level == 1) else tr.leg
        ord_next, stop_next = est.ordinal_stop(leg_next, MOVE)
        sched = model.timetable.scheduled(h, ord_next + (1 if stop_next == 0 else 0), stop_next)
        dist = max(0.0, est.zone_start(leg_next) - bus.position_m)
        eta = t_s + (math.ceil(dist / (max(level, 1) * model.lam * c)) if dist > 0 else 0)
        return {
            "vehicle_id": tr.vehicle_id, "route": route.name, "bus": h, "trip_id": tr.trip_id,
            "t_s": t_s, "computed_at": now,
            "action": action, "level": level, "speed_ratio": speed_ratio, "speed_mps": speed_ratio * c,
            "next_stop": stop_next, "next_stop_name": route.scenario.route.stops[stop_next].name,
            "expected_arrival_s": eta, "scheduled_arrival_s": sched[0] if sched else None,
            "state": {
                "report_t_s": tr.t_s, "report_timestamp": tr.timestamp_s, "source": tr.source,
                "position_m": bus.position_m, "loop_position_m": bus.position_m % model.loop_m,
                "at_stop": bus.mode == DWELL, "stop": bus.stop if bus.mode == DWELL else None,
                "speed_ratio_reported": tr.level * model.lam, "onboard": bus.onboard,
                "schedule_deviation_s": est.deviation_s(tr, t_s, bus.position_m),
                "gps_offset_m": tr.offset_m,
            },
        }

    def tick(self) -> list[dict[str, Any]]:
        """Once a second of the service's clock: advice of buses not reported lately, then collect; that advice."""
        given = []
        t_now = self.start_tick()
        if t_now is not None:
            for i in range(len(self.routes)):
                given.extend(self.tick_route(i, t_now))
        self.end_tick()
        return given

    def advance_feed_clock(self, unix_s: float, max_gap_s: int = 120) -> list[dict[str, Any]]:
        """With the feed's clock: tick every whole second up to ``unix_s`` (not included); the advice given.

        A recorded feed played back gets the advice of every second between its messages, as the
        live service would have given it; a gap over ``max_gap_s`` is jumped (its last second ticked).
        """
        assert self.feed_clock
        now = self.now()
        given: list[dict[str, Any]] = []
        first = max(math.floor(now) + 1, math.ceil(unix_s) - max_gap_s)
        for t in range(first, math.ceil(unix_s)):
            self._feed_now = float(t)
            given.extend(self.tick())
        return given

    def start_tick(self, lag_s: float = 0.0) -> int | None:
        """The second to tick, or None if this second has been ticked already.

        ``lag_s``: how late the tick started (live); over :attr:`shed_lag_s`, or with a route's
        pushed feed arriving over :attr:`shed_report_age_s` later than its own pace (``backlog_s``:
        requests queue up while the service cannot keep up, which the tick alone does not see), the
        service is behind:
        this tick refreshes nothing and reports already :attr:`shed_report_age_s` old get no
        decision until it catches up (both counted as ``shed``), so falling behind makes less work.
        """
        self._tick_late = not self.feed_clock and lag_s > self.shed_lag_s
        if self.now() - self._lag_noted_s > 2 * self.shed_report_age_s:
            self._backlogs.clear()  # no pushed message for a while: no backlog to speak of
            self.backlog_s = 0.0
        self._update_behind(self.now())
        self._refresh_budget = self.max_refresh_per_tick if not self.feed_clock else None
        t_now = self.scenario_second(self.now())
        if self.last_tick_s is not None and t_now <= self.last_tick_s:
            return None
        self.last_tick_s = t_now
        return t_now

    def tick_route(self, index: int, t_now: int) -> list[dict[str, Any]]:
        """Advice from the dead-reckoned state for the route's buses whose advice is ``refresh_s`` old.

        Live, only buses not heard from for ``refresh_s`` (a bus whose reports come in, however
        late, gets its advice from them: reports arriving late make no extra work) and whose last
        report is not stale (a stale bus keeps its last advice, shown stale), the oldest advice
        first, at most :attr:`max_refresh_per_tick` over all routes a tick and none while the
        service is behind or feed bodies wait their turn (:attr:`bodies_waiting`: their buses only
        look silent); what is left is counted as ``shed``.
        """
        route = self.routes[index]
        due = [h for h, a in route.advice.items() if a["t_s"] <= t_now - self.refresh_s]
        if not self.feed_clock:
            now = self.now()
            due = sorted((h for h in due if now - route.advice[h]["state"]["report_timestamp"] <= self.stale_s
                          and now - route.heard.get(h, -math.inf) >= self.refresh_s),
                         key=lambda h: route.advice[h]["t_s"])
            # behind, or with bodies waiting their turn (whose buses only look silent), refresh none
            budget = 0 if self.behind or self.bodies_waiting else (self._refresh_budget or 0)
            if len(due) > budget:
                self.reject("shed", len(due) - budget)
                due = due[:budget]
            self._refresh_budget = budget - len(due)
        if not due:
            return []
        given = self._advise(route, t_now, due, self.now())
        route.advice.update({a["bus"]: a for a in given})
        self.version += 1
        return given

    def end_tick(self) -> None:
        """Collect garbage (between decisions) and update the gauges."""
        now = self.now()
        before = self.collector.collections
        self.collector.between_ticks()
        self.m_gc.inc(self.collector.collections - before)
        self.m_stale.set(sum(1 for r in self.routes for a in r.advice.values()
                             if now - a["state"]["report_timestamp"] > self.stale_s))
        if self.newest_report_s is not None:
            self.m_feed_age.set(max(0.0, now - self.newest_report_s))

    def all_advice(self, route_index: int | None = None) -> list[dict[str, Any]]:
        """Every bus's latest advice (of one route), with its age and whether its last report is stale."""
        now = self.now()
        out = []
        for route in self.routes if route_index is None else [self.routes[route_index]]:
            for h in sorted(route.advice):
                a = dict(route.advice[h])
                a["age_s"] = max(0.0, now - a["computed_at"])
                a["report_age_s"] = max(0.0, now - a["state"]["report_timestamp"])
                a["stale"] = a["report_age_s"] > self.stale_s
                out.append(a)
        return out

    def advice_of(self, vehicle_id: str) -> dict[str, Any] | None:
        """The latest advice of one vehicle, or None if it is not tracked."""
        where = self.vehicles.get(vehicle_id)
        if where is None:
            return None
        return next((a for a in self.all_advice(where[0]) if a["vehicle_id"] == vehicle_id), None)

    def route_list(self) -> list[dict[str, Any]]:
        """The routes served: name, buses scheduled, buses with advice and how many of them are stale."""
        now = self.now()
        return [{"route": r.name, "buses": r.model.n_buses, "tracked": len(r.advice),
                 "stale": sum(1 for a in r.advice.values() if now - a["state"]["report_timestamp"] > self.stale_s)}
                for r in self.routes]

    def route_index(self, name: str) -> int | None:
        """The index of the route named ``name``, or None."""
        return self._route_names.get(name)

    def snapshot(self) -> dict[str, Any]:
        """Everything a display shows: the time, every bus's advice, every stop's expected queue, the routes."""
        now = self.now()
        t_s = self.scenario_second(now)
        routes = []
        for r in self.routes:
            stops = [{"stop": m, "name": s.name, "position_m": s.position_m,
                      "expected_waiting": r.estimator.queue(m, t_s)} for m, s in enumerate(r.scenario.route.stops)]
            routes.append({"route": r.name, "loop_length_m": r.model.loop_m, "buses": r.model.n_buses,
                           "stops": stops})
        return {"now": now, "t_s": t_s, "stale_after_s": self.stale_s, "vehicles": self.all_advice(),
                "routes": routes, "rejected": dict(self.rejected), "accepted": self.accepted,
                "unknown": self.unknown_ids()}

    def health(self) -> dict[str, Any]:
        """Liveness and the feed's state."""
        now = self.now()
        age = None if self.newest_report_s is None else max(0.0, now - self.newest_report_s)
        status = "ok" if age is not None and age <= self.stale_s else ("no reports yet" if age is None else "stale")
        return {"status": status, "feed_age_s": age, "buses_tracked": len(self.vehicles), "accepted": self.accepted,
                "rejected": dict(self.rejected), "feed_fetch_errors": dict(self.fetch_errors),
                "unknown": self.unknown_ids(), "behind": self.behind, "backlog_s": round(self.backlog_s, 3),
                "behind_last_s": None if self.behind_at_s is None else round(max(0.0, now - self.behind_at_s), 3)}
