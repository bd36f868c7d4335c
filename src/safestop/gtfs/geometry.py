"""Distances along a GTFS trip: from ``shape_dist_traveled``, from the shape, or great-circle.

Everything here is plain numpy on latitudes, longitudes and distances; nothing reads a feed.
:func:`stop_distances` picks the best source a trip offers and says which one it used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "DIST_UNITS_M",
    "EARTH_RADIUS_M",
    "MAX_SHAPE_OFFSET_M",
    "StopDistances",
    "great_circle_m",
    "infer_dist_unit",
    "polyline_length_m",
    "project_onto_shape",
    "stop_distances",
]

EARTH_RADIUS_M = 6_371_008.8
"""Mean Earth radius (IUGG), the radius of the great-circle distances."""

DIST_UNITS_M = {"m": 1.0, "km": 1000.0, "mi": 1609.344, "ft": 0.3048}
"""Units GTFS producers use for ``shape_dist_traveled``, in metres."""

MAX_SHAPE_OFFSET_M = 150.0
"""A stop farther than this from its trip's shape means the shape does not fit the trip."""

Floats = NDArray[np.float64]


def great_circle_m(lat1: Floats, lon1: Floats, lat2: Floats, lon2: Floats) -> Floats:
    """Haversine distance in metres between points given in degrees (element-wise)."""
    p1, p2 = np.radians(lat1), np.radians(lat2)
    dp, dl = p2 - p1, np.radians(np.asarray(lon2) - np.asarray(lon1))
    a = np.sin(dp / 2) ** 2 + np.cos(p1) * np.cos(p2) * np.sin(dl / 2) ** 2
    return np.asarray(2 * EARTH_RADIUS_M * np.arcsin(np.sqrt(np.clip(a, 0.0, 1.0))), dtype=float)


def polyline_length_m(lat: Floats, lon: Floats) -> float:
    """Great-circle length of a polyline through the points, in order."""
    if len(lat) < 2:
        return 0.0
    return float(great_circle_m(lat[:-1], lon[:-1], lat[1:], lon[1:]).sum())


def _local_xy(lat: Floats, lon: Floats, lat0: float, lon0: float) -> NDArray[np.float64]:
    """Equirectangular metres around (lat0, lon0): within 0.1 % of great-circle over a city."""
    x = EARTH_RADIUS_M * math.cos(math.radians(lat0)) * np.radians(np.asarray(lon) - lon0)
    y = EARTH_RADIUS_M * np.radians(np.asarray(lat) - lat0)
    return np.column_stack([x, y])


def project_onto_shape(
    stop_lat: Floats, stop_lon: Floats, shape_lat: Floats, shape_lon: Floats
) -> tuple[Floats, Floats]:
    """Distance along the shape of each stop, in stop order, and each stop's distance from the shape.

    A loop's shape passes its terminal twice and may pass other stops twice (both directions of
    a street), so the nearest point is not enough: the projections must not go backwards. Among
    all non-decreasing choices of one point per stop this takes the one with the least total
    offset (a dynamic programme over the shape's segments), the usual map-matching answer.
    """
    lat0, lon0 = float(np.mean(shape_lat)), float(np.mean(shape_lon))
    pts = _local_xy(shape_lat, shape_lon, lat0, lon0)
    q = _local_xy(stop_lat, stop_lon, lat0, lon0)
    seg = pts[1:] - pts[:-1]
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    cum = np.concatenate(([0.0], np.cumsum(seg_len)))
    denom = np.where(seg_len > 0, seg_len**2, 1.0)
    # t[k, j]: where stop k falls on segment j (0..1); s: distance along; d: offset from the shape.
    rel = q[:, None, :] - pts[None, :-1, :]
    t = np.clip((rel * seg[None, :, :]).sum(axis=2) / denom[None, :], 0.0, 1.0)
    foot = pts[None, :-1, :] + t[:, :, None] * seg[None, :, :]
    d = np.hypot(*(q[:, None, :] - foot).transpose(2, 0, 1))
    s = cum[None, :-1] + t * seg_len[None, :]
    n_stops, n_seg = d.shape
    cost = d[0].copy()
    back = np.zeros((n_stops, n_seg), dtype=np.int64)
    arange = np.arange(n_seg)
    for k in range(1, n_stops):
        prev = cost
        # Best predecessor on an earlier segment (exclusive prefix minimum), or on the same
        # segment if it is not ahead of this stop's foot.
        running = np.minimum.accumulate(prev)
        running_idx = np.maximum.accumulate(np.where(prev == running, arange, 0))
        pre_val = np.concatenate(([np.inf], running[:-1]))
        pre_idx = np.concatenate(([0], running_idx[:-1]))
        same_ok = s[k - 1] <= s[k] + 1e-9
        use_same = same_ok & (prev <= pre_val)
        back[k] = np.where(use_same, np.arange(n_seg), pre_idx)
        cost = d[k] + np.where(use_same, prev, pre_val)
    j = int(np.argmin(cost))
    chosen = np.zeros(n_stops, dtype=np.int64)
    for k in range(n_stops - 1, -1, -1):
        chosen[k] = j
        j = int(back[k, j])
    rows = np.arange(n_stops)
    return s[rows, chosen], d[rows, chosen]


def infer_dist_unit(span: float, reference_m: float) -> str:
    """Pick the unit of ``shape_dist_traveled`` that makes ``span`` closest to ``reference_m`` metres."""
    if span <= 0 or reference_m <= 0:
        return "m"
    return min(DIST_UNITS_M, key=lambda u: abs(math.log(span * DIST_UNITS_M[u] / reference_m)))


@dataclass(frozen=True)
class StopDistances:
    """Where a trip's stops lie along it and how that was found.

    ``along_m[k]`` is stop k's distance from the first stop (``along_m[0] == 0``); the last entry
    is the trip's last stop. ``closing_m`` is the gap from the last stop back to the first (0 when
    they are the same stop). ``method`` is ``"shape_dist_traveled"``, ``"shape"`` or
    ``"great-circle"``; ``detail`` says in words what was used and why.
    """

    along_m: Floats
    closing_m: float
    method: str
    detail: str

    @property
    def loop_length_m(self) -> float:
        """Length of the loop: the trip plus the closing gap."""
        return float(self.along_m[-1] + self.closing_m)


def stop_distances(
    stop_lat: Floats,
    stop_lon: Floats,
    *,
    dist_traveled: Floats | None = None,
    shape_lat: Floats | None = None,
    shape_lon: Floats | None = None,
    dist_units: str = "auto",
) -> StopDistances:
    """Stop positions along a trip from the best source available.

    1. ``shape_dist_traveled`` of the trip's stop times, if every stop has one and they never
       decrease (in ``dist_units``; ``auto`` infers the unit by comparison with the shape's or
       the stops' great-circle length);
    2. else the trip's shape, with the stops projected onto it, if no stop lies more than
       :data:`MAX_SHAPE_OFFSET_M` from it;
    3. else great-circle distances from stop to stop.
    """
    lat, lon = np.asarray(stop_lat, float), np.asarray(stop_lon, float)
    closing = float(great_circle_m(lat[-1:], lon[-1:], lat[:1], lon[:1])[0])
    hops = great_circle_m(lat[:-1], lon[:-1], lat[1:], lon[1:])
    has_shape = shape_lat is not None and shape_lon is not None and len(shape_lat) >= 2
    why = ""
    if dist_traveled is not None:
        sdt = np.asarray(dist_traveled, float)
        if np.isnan(sdt).all():
            why = "the trip's stop times give no shape_dist_traveled"
        elif np.isnan(sdt).any():
            why = "shape_dist_traveled is missing at some stops"
        elif (np.diff(sdt) < 0).any():
            why = "shape_dist_traveled decreases along the trip"
        else:
            span = float(sdt[-1] - sdt[0])
            if dist_units == "auto":
                ref = (polyline_length_m(shape_lat, shape_lon) if shape_lat is not None and shape_lon is not None
                       and has_shape else float(hops.sum()))
                unit, how = infer_dist_unit(span, ref), "inferred"
            else:
                unit, how = dist_units, "given"
            along = (sdt - sdt[0]) * DIST_UNITS_M[unit]
            return StopDistances(along, closing, "shape_dist_traveled",
                                 f"stop_times.shape_dist_traveled (unit {unit}, {how})")
    else:
        why = "the feed has no shape_dist_traveled"
    if has_shape:
        along, offset = project_onto_shape(lat, lon, np.asarray(shape_lat, float), np.asarray(shape_lon, float))
        worst = int(np.argmax(offset))
        if offset[worst] <= MAX_SHAPE_OFFSET_M:
            return StopDistances(along - along[0], closing, "shape",
                                 f"the trip's shape, stops projected onto it ({why}; largest offset "
                                 f"{offset[worst]:.0f} m)")
        why += f"; stop {worst} lies {offset[worst]:.0f} m from the trip's shape"
    else:
        why += "; the trip has no shape"
    along = np.concatenate(([0.0], np.cumsum(hops)))
    return StopDistances(along, closing, "great-circle", f"great-circle distances from stop to stop ({why})")
