"""What the dispatcher's page shows of one route: its shape, each bus's headways and lateness, the last hour.

A bus's headway ahead is the distance along the route to the next bus in service ahead of it
(the loop taken round), at the scheduled pace of the route (its loop length over its scheduled
round trip, dwells included), in seconds; its headway behind is the one of the bus behind it. So
the headways of the buses in service add up to one round trip, and with every bus on time each
is the scheduled headway. A bus is flagged bunched when either headway falls under
:data:`BUNCHING_SHARE` of the scheduled headway. Only buses whose last report is not stale, and
that are out on the route (not in the garage), count as in service.

The time-space diagram is each bus's reported position along the route, one sample every
:data:`TRAIL_STEP_S` seconds of reports over the last :data:`TRAIL_SPAN_S` seconds, kept in a
fixed ring per route, so its memory does not grow with time and the board's cost is one route's.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["BUNCHING_SHARE", "MAX_SHAPE_POINTS", "TRAIL_SPAN_S", "TRAIL_STEP_S", "Trail", "headways"]

BUNCHING_SHARE = 0.5
"""A bus is bunched when its headway ahead or behind is under this share of the scheduled headway."""

TRAIL_SPAN_S = 3600
"""How far back the time-space diagram reaches (the last hour)."""

TRAIL_STEP_S = 10
"""One position a bus every this many seconds in the diagram."""

MAX_SHAPE_POINTS = 600
"""The shape is sent to the page thinned to at most this many points."""


class Trail:
    """The last hour's positions of a route's buses: a ring of ``TRAIL_SPAN_S / TRAIL_STEP_S`` samples a bus."""

    def __init__(self, n_buses: int, span_s: int = TRAIL_SPAN_S, step_s: int = TRAIL_STEP_S) -> None:
        self.span_s, self.step_s = span_s, step_s
        slots = max(1, span_s // step_s)
        self.t: NDArray[np.int64] = np.full((n_buses, slots), np.iinfo(np.int64).min, dtype=np.int64)
        self.pos: NDArray[np.float32] = np.zeros((n_buses, slots), dtype=np.float32)
        self.head = np.zeros(n_buses, dtype=np.int64)
        self.last = np.full(n_buses, np.iinfo(np.int64).min // 2, dtype=np.int64)

    def add(self, bus: int, t_s: int, loop_position_m: float) -> None:
        """Note a report, if ``step_s`` has passed since the bus's last sample (a report back in time resets it)."""
        if self.last[bus] <= t_s < self.last[bus] + self.step_s:
            return
        if t_s < self.last[bus]:
            self.t[bus, :] = np.iinfo(np.int64).min  # the feed went back in time (a replay restarted)
        k = int(self.head[bus])
        self.t[bus, k], self.pos[bus, k] = t_s, loop_position_m
        self.head[bus] = (k + 1) % self.t.shape[1]
        self.last[bus] = t_s

    def since(self, bus: int, t_from: int) -> list[list[float]]:
        """``[t_s, loop position]`` of the bus from ``t_from`` on, oldest first."""
        k = int(self.head[bus])
        t = np.roll(self.t[bus], -k)
        pos = np.roll(self.pos[bus], -k)
        keep = t >= t_from
        return [[int(a), round(float(b), 1)] for a, b in zip(t[keep], pos[keep], strict=True)]


def headways(positions: dict[int, float], loop_m: float, pace_s_per_m: float) -> dict[int, tuple[float, float]]:
    """Each bus's (headway ahead, headway behind) in seconds, from the loop positions of the buses in service.

    Positions are in ``[0, loop_m)``. With one bus in service its headways are a whole round trip;
    two buses at the same point are 0 s apart (the higher-numbered one taken as ahead).
    """
    if not positions:
        return {}
    order = sorted(positions, key=lambda h: (positions[h], -h))
    n = len(order)
    gaps = {}
    for i, h in enumerate(order):
        if i + 1 < n:
            gap = positions[order[i + 1]] - positions[h]
        else:  # the last ahead of the first, past the depot (the whole loop if they stand together)
            gap = loop_m - (positions[h] - positions[order[0]])
        gaps[h] = gap * pace_s_per_m
    out = {}
    for i, h in enumerate(order):
        behind = order[(i - 1) % n]
        out[h] = (gaps[h], gaps[behind])
    return out


def thin(lat: NDArray[np.float64], lon: NDArray[np.float64], most: int = MAX_SHAPE_POINTS) -> dict[str, list[float]]:
    """The shape's points, every k-th (the first and last kept), at most ``most``, rounded to ~0.1 m."""
    step = max(1, math.ceil(len(lat) / most))
    idx = list(range(0, len(lat), step))
    if idx[-1] != len(lat) - 1:
        idx.append(len(lat) - 1)
    return {"lat": [round(float(lat[i]), 6) for i in idx], "lon": [round(float(lon[i]), 6) for i in idx]}


def board(service: Any, index: int) -> dict[str, Any]:
    """The page's view of route ``index`` of ``service`` (an :class:`~safestop.serve.engine.AdvisoryService`)."""
    route = service.routes[index]
    now = service.now()
    t_s = service.scenario_second(now)
    sc, est, model = route.scenario, route.estimator, route.model
    loop_m = model.loop_m
    scheduled = float(sc.headway)
    pace = sc.round_trip_s / loop_m
    shape = est.shape
    vehicles = service.all_advice(index)
    in_service = {a["bus"]: a["state"]["loop_position_m"] for a in vehicles
                  if not a["stale"] and a["action"] != "none"}
    gaps = headways(in_service, loop_m, pace)
    buses = []
    for a in vehicles:
        lat, lon = shape.point_at(a["state"]["loop_position_m"])
        ahead, behind = gaps.get(a["bus"], (None, None))
        bunched = ahead is not None and behind is not None and len(gaps) > 1 and min(ahead, behind) < (
            BUNCHING_SHARE * scheduled)
        buses.append({**a, "lat": round(lat, 6), "lon": round(lon, 6),
                      "headway_ahead_s": None if ahead is None else round(ahead, 1),
                      "headway_behind_s": None if behind is None else round(behind, 1),
                      "late_s": a["state"]["schedule_deviation_s"], "bunched": bool(bunched)})
    stops = []
    for m, s in enumerate(sc.route.stops):
        lat, lon = shape.point_at(s.position_m)
        stops.append({"stop": m, "name": s.name, "position_m": s.position_m, "lat": round(lat, 6),
                      "lon": round(lon, 6), "expected_waiting": est.queue(m, t_s)})
    t_from = t_s - TRAIL_SPAN_S
    trail = route.trail
    history = [{"bus": h, "vehicle_id": est.tracks[h].vehicle_id, "points": trail.since(h, t_from)}
               for h in sorted(est.tracks)]
    return {
        "route": route.name, "now": now, "t_s": t_s, "loop_length_m": loop_m, "buses_scheduled": model.n_buses,
        "scheduled_headway_s": scheduled, "bunching_share": BUNCHING_SHARE, "stale_after_s": service.stale_s,
        "shape": thin(shape.lat, shape.lon), "stops": stops, "vehicles": buses,
        "history": {"from_t_s": t_from, "step_s": trail.step_s, "buses": history},
        "accepted": service.accepted, "rejected": dict(service.rejected), "unknown": service.unknown_ids(),
    }
