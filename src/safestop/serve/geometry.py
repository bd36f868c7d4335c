"""The route's shape: latitude/longitude to distance along the loop and back.

A scenario places its stops by distance along the loop only; the service needs the loop on the
map to read GPS positions. The shape comes from a file (a GeoJSON ``LineString``, a CSV of
``lat,lon`` rows, or a GTFS feed's ``shapes.txt`` given as ``FEED.zip#SHAPE_ID``, several joined,
or the shapes of the scenario's first trip), or, for a
scenario without one (the built-in ``bellaire``), a circle of the loop's length, so that the
simulated feeds of ``safestop replay`` have coordinates to carry. Distances along the shape are
scaled to the scenario's loop length, so the shape's stops land where the scenario puts them.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import numpy as np
from numpy.typing import NDArray

from safestop.errors import FieldError
from safestop.gtfs.geometry import EARTH_RADIUS_M

__all__ = ["BELLAIRE_CENTRE", "RouteShape", "load_shape"]

BELLAIRE_CENTRE = (29.7058, -95.4586)
"""Where the synthetic circle of a scenario without a shape is drawn (Bellaire, Houston)."""

Floats = NDArray[np.float64]


@dataclass(frozen=True)
class RouteShape:
    """A closed polyline; ``along_m[i]`` is the loop distance of vertex ``i`` (0 .. loop length)."""

    lat: Floats
    lon: Floats
    along_m: Floats

    @property
    def loop_m(self) -> float:
        """The loop length the shape is scaled to."""
        return float(self.along_m[-1])

    @classmethod
    def from_points(cls, lat: Floats, lon: Floats, loop_m: float) -> RouteShape:
        """A shape through the points in order, closed back to the first, scaled to ``loop_m``."""
        lat, lon = np.asarray(lat, float), np.asarray(lon, float)
        if len(lat) < 2:
            raise FieldError("shape", f"must have at least 2 points, got {len(lat)}")
        if lat[0] != lat[-1] or lon[0] != lon[-1]:
            lat, lon = np.append(lat, lat[0]), np.append(lon, lon[0])
        xy = _xy(lat, lon, float(lat[0]), float(lon[0]))
        seg = np.hypot(*np.diff(xy, axis=0).T)
        total = float(seg.sum())
        if total <= 0:
            raise FieldError("shape", "has zero length")
        along = np.concatenate(([0.0], np.cumsum(seg))) * (loop_m / total)
        return cls(lat, lon, along)

    @classmethod
    def circle(cls, loop_m: float, centre: tuple[float, float] = BELLAIRE_CENTRE, points: int = 240) -> RouteShape:
        """A circle of circumference ``loop_m`` around ``centre``, run anticlockwise from its south point."""
        r = loop_m / (2 * math.pi)
        ang = -math.pi / 2 + np.linspace(0.0, 2 * math.pi, points + 1)
        dlat = np.degrees(r * np.sin(ang) / EARTH_RADIUS_M)
        dlon = np.degrees(r * np.cos(ang) / (EARTH_RADIUS_M * math.cos(math.radians(centre[0]))))
        return cls.from_points(centre[0] + dlat, centre[1] + dlon, loop_m)

    def point_at(self, loop_position_m: float) -> tuple[float, float]:
        """Latitude and longitude at a distance along the loop (taken modulo the loop)."""
        s = loop_position_m % self.loop_m
        return float(np.interp(s, self.along_m, self.lat)), float(np.interp(s, self.along_m, self.lon))

    def project(self, lat: float, lon: float, near_m: float | None = None) -> tuple[float, float]:
        """Distance along the loop of the shape point nearest (lat, lon), and the distance to it.

        A loop may pass the same street twice; with ``near_m`` (a predicted loop position) the
        projection takes, among the segments within 30 m of the nearest, the one closest to it.
        (Every report is projected: the arithmetic is ``_xy``'s and the segments' in the same
        order, on ufuncs only, so the result is the same to the bit as the array form.)
        """
        ax, ay, dx, dy, len2, seg_along, k = self._segments()
        qx = k * math.radians(lon - float(self.lon[0]))
        qy = EARTH_RADIUS_M * math.radians(lat - float(self.lat[0]))
        rx, ry = qx - ax, qy - ay
        t = np.minimum(np.maximum((rx * dx + ry * dy) / len2, 0.0), 1.0)
        dist = np.hypot(rx - t * dx, ry - t * dy)
        best = int(dist.argmin())
        if near_m is not None:
            # another pass of the same street: a segment about as near, but far along the loop from the nearest
            close = np.flatnonzero(dist <= dist[best] + 30.0)
            if close.size > 1:
                along = self.along_m[:-1][close] + t[close] * seg_along[close]
                at_best = float(self.along_m[best] + t[best] * seg_along[best])
                far = self._gap(along, at_best) > 60.0
                if far.any():
                    idx = close[far]
                    alt = int(idx[int(dist[idx].argmin())])
                    at_alt = float(self.along_m[alt] + t[alt] * seg_along[alt])
                    if self._gap(at_alt, near_m) < self._gap(at_best, near_m):
                        best = alt
        return float((self.along_m[best] + t[best] * seg_along[best]) % self.loop_m), float(dist[best])

    def project_many(self, lat: Floats, lon: Floats, near_m: Floats) -> list[tuple[float, float]]:
        """:meth:`project` of many points at once (one array pass for a message's reports), the same to the bit."""
        ax, ay, dx, dy, len2, seg_along, k = self._segments()
        lat, lon, near_m = np.asarray(lat, float), np.asarray(lon, float), np.asarray(near_m, float)
        lon0, lat0 = float(self.lon[0]), float(self.lat[0])
        qx = np.array([k * math.radians(float(x) - lon0) for x in lon])[:, None]
        qy = np.array([EARTH_RADIUS_M * math.radians(float(y) - lat0) for y in lat])[:, None]
        rx, ry = qx - ax, qy - ay
        t = np.minimum(np.maximum((rx * dx + ry * dy) / len2, 0.0), 1.0)
        dist = np.hypot(rx - t * dx, ry - t * dy)
        rows = np.arange(len(lat))
        best = dist.argmin(axis=1)
        base = self.along_m[:-1]

        def along(r: NDArray[np.intp], c: NDArray[np.intp]) -> Floats:
            return np.asarray(base[c] + t[r, c] * seg_along[c], dtype=np.float64)

        at_best = along(rows, best)
        d_best = dist[rows, best]
        chosen = best.copy()
        cr, cc = np.nonzero(dist <= (d_best + 30.0)[:, None])  # segments about as near as the nearest
        far = self._gap(along(cr, cc), at_best[cr]) > 60.0  # ... but elsewhere along the loop
        fr, fc = cr[far], cc[far]
        for r in np.unique(fr):
            cands = fc[fr == r]
            alt = int(cands[int(dist[r, cands].argmin())])
            at_alt = float(base[alt] + t[r, alt] * seg_along[alt])
            if self._gap(at_alt, float(near_m[r])) < self._gap(float(at_best[r]), float(near_m[r])):
                chosen[r] = alt
        out_along = along(rows, chosen) % self.loop_m
        out_dist = dist[rows, chosen]
        return [(float(a), float(d)) for a, d in zip(out_along, out_dist, strict=True)]

    def _segments(self) -> tuple[Floats, Floats, Floats, Floats, Floats, Floats, float]:
        """Segment starts and vectors in metres around the first vertex, x and y apart, and ``_xy``'s east scale.

        Computed once: every report uses them.
        """
        cached = self.__dict__.get("_segments_cache")
        if cached is None:
            xy = _xy(self.lat, self.lon, float(self.lat[0]), float(self.lon[0]))
            d = xy[1:] - xy[:-1]
            a = xy[:-1]
            k = EARTH_RADIUS_M * math.cos(math.radians(float(self.lat[0])))
            cached = (np.ascontiguousarray(a[:, 0]), np.ascontiguousarray(a[:, 1]), np.ascontiguousarray(d[:, 0]),
                      np.ascontiguousarray(d[:, 1]), np.maximum((d * d).sum(axis=1), 1e-12), np.diff(self.along_m), k)
            object.__setattr__(self, "_segments_cache", cached)
        return cast("tuple[Floats, Floats, Floats, Floats, Floats, Floats, float]", cached)

    def _gap(self, a: Floats | float, b: Floats | float) -> Floats:
        """Distance along the loop between positions, either way round."""
        half = self.loop_m / 2
        return np.asarray(np.abs((np.asarray(a) - b + half) % self.loop_m - half), dtype=np.float64)


def _xy(lat: Floats, lon: Floats, lat0: float, lon0: float) -> Floats:
    """Equirectangular metres around (lat0, lon0), as gtfs_geometry does for a city-sized route."""
    x = EARTH_RADIUS_M * math.cos(math.radians(lat0)) * np.radians(np.asarray(lon) - lon0)
    y = EARTH_RADIUS_M * np.radians(np.asarray(lat) - lat0)
    return np.column_stack([x, y])


def load_shape(spec: str | None, loop_m: float, trip_label: str = "") -> RouteShape:
    """The shape named by ``spec``, or the synthetic circle.

    ``spec``: a GeoJSON or CSV file; ``FEED.zip#SHAPE_ID`` (``shapes.txt``), or several shape ids
    joined by ``+``, drawn one after the other (an out-and-back cycle: the outbound trip's shape,
    then the inbound one's); or ``FEED.zip`` alone: the shapes of the trips in ``trip_label`` (the
    scenario's first trip, as ``gtfs import`` labels it: its trip_id, ``OUTBOUND+INBOUND`` for a
    cycle), the shape ``gtfs import`` placed the stops on.
    """
    if spec is None:
        return RouteShape.circle(loop_m)
    if "#" in spec or spec.lower().endswith(".zip"):
        return _feed_shape(spec, loop_m, trip_label)
    path = Path(spec)
    if not path.is_file():
        raise FieldError("shape", f": no such file {spec}")
    text = path.read_text(encoding="utf-8")
    if path.suffix.lower() in (".json", ".geojson"):
        try:
            data = json.loads(text)
            geom = data.get("geometry", data) if isinstance(data, dict) else {}
            if geom.get("type") == "FeatureCollection":
                geom = geom["features"][0]["geometry"]
            coords = np.asarray(geom["coordinates"], float)  # GeoJSON is lon, lat
        except (ValueError, KeyError, IndexError, TypeError) as exc:
            raise FieldError("shape", f": {spec} is not a GeoJSON LineString ({exc})") from None
        return RouteShape.from_points(coords[:, 1], coords[:, 0], loop_m)
    rows = [r for r in csv.reader(text.splitlines()) if r and not r[0].strip().startswith("#")]
    try:
        latlon = np.asarray([[float(r[0]), float(r[1])] for r in rows
                             if r[0].strip() not in ("lat", "shape_pt_lat")], dtype=float)
    except (ValueError, IndexError):
        raise FieldError("shape", f": {spec} must be CSV rows of lat,lon") from None
    if latlon.ndim != 2:
        raise FieldError("shape", f": {spec} holds no lat,lon rows")
    return RouteShape.from_points(latlon[:, 0], latlon[:, 1], loop_m)


def _feed_shape(spec: str, loop_m: float, trip_label: str) -> RouteShape:
    """``FEED.zip#SHAPE_ID[+SHAPE_ID...]``, or ``FEED.zip``: the shapes of ``trip_label``'s trips, joined."""
    from safestop.gtfs.feed import load_feed

    feed_path, _, ids = spec.partition("#")
    if not Path(feed_path).is_file():
        raise FieldError("shape", f": no such feed {feed_path}")
    feed = load_feed(feed_path)
    if ids:
        shape_ids = ids.split("+")
    else:
        trips = feed.trips.set_index(feed.trips["trip_id"].astype(str))
        parts = [t for t in trip_label.split("+") if t]
        missing = [t for t in parts if t not in trips.index or "shape_id" not in trips]
        if not parts or missing:
            raise FieldError("shape", f": feed {feed_path} has no trip {(missing or [trip_label])[0]!r} (the "
                                      "scenario's first trip) to take the shape of; name it FEED.zip#SHAPE_ID")
        shape_ids = [str(trips.at[t, "shape_id"]) for t in parts]
    pieces = []
    for shape_id in shape_ids:
        pts = feed.shape_points(shape_id)
        if pts is None:
            raise FieldError("shape", f": feed {feed_path} has no shape {shape_id!r}")
        pieces.append(pts)
    lat = np.concatenate([p[0] for p in pieces])
    lon = np.concatenate([p[1] for p in pieces])
    return RouteShape.from_points(lat, lon, loop_m)
