"""GTFS-realtime ``FeedMessage`` in and out: decoding (protobuf or JSON) into plain vehicle reports.

Decoding is ``gtfs-realtime-bindings`` (Google's generated protobuf classes); JSON is the protobuf
JSON mapping of the same message (``google.protobuf.json_format``), so both carry exactly the same
fields. Everything the service does with a feed starts from :class:`VehicleReport`: nothing below
this module sees protobuf.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from dataclasses import dataclass
from typing import Any

from google.protobuf import json_format
from google.protobuf.message import DecodeError
from google.transit import gtfs_realtime_pb2 as rt

from safestop.errors import SafestopError

__all__ = [
    "DEFAULT_MAX_BODY_BYTES",
    "DEFAULT_MAX_VEHICLES",
    "MAX_ID_CHARS",
    "MAX_ODOMETER_M",
    "MAX_SPEED_MPS",
    "MAX_UNIX_S",
    "STATUS_NAMES",
    "FeedDecodeError",
    "VehicleReport",
    "check_timestamp",
    "decode_feed",
    "encode_feed",
]

DEFAULT_MAX_BODY_BYTES = 1_000_000
"""A feed of a few thousand vehicles is well under 1 MB of protobuf; anything larger is refused."""

DEFAULT_MAX_VEHICLES = 5000
"""The most vehicle entities one message may hold (a whole agency's fleet fits; a flood does not)."""

MAX_UNIX_S = 1e11
"""A timestamp above this (the year 5138) is not in seconds: milliseconds (1.8e12) or microseconds."""

MAX_SPEED_MPS = 60.0
"""216 km/h: a faster reported speed is a broken sensor, not a bus."""

MAX_ODOMETER_M = 1e7
"""10,000 km: an odometer (distance along the route since the first trip) beyond this is not a bus's day."""

MAX_ID_CHARS = 200
"""The longest vehicle, trip or route id read; a longer one is refused."""

STATUS_NAMES = {rt.VehiclePosition.INCOMING_AT: "INCOMING_AT", rt.VehiclePosition.STOPPED_AT: "STOPPED_AT",
                rt.VehiclePosition.IN_TRANSIT_TO: "IN_TRANSIT_TO"}
_STATUS_CODES = {name: code for code, name in STATUS_NAMES.items()}


class FeedDecodeError(SafestopError):
    """A body refused whole, with the counted ``code`` and the HTTP ``status`` the service answers.

    ``malformed`` (400): not a GTFS-realtime ``FeedMessage``; ``too_large`` (413): over the size
    limit; ``too_many_vehicles`` (413): more vehicle entities than the limit;
    ``timestamp_not_seconds`` (422): a header timestamp in milliseconds or microseconds.
    """

    def __init__(self, reason: str, code: str = "malformed", status: int = 400) -> None:
        super().__init__(reason)
        self.code, self.status = code, status


def _finite(x: float, lo: float, hi: float) -> bool:
    return math.isfinite(x) and lo <= x <= hi


def check_timestamp(ts: float) -> str | None:
    """The counted reason a unix timestamp is refused (not finite, not seconds), or None."""
    if not math.isfinite(ts) or ts < 0:
        return "bad_timestamp"
    if ts > MAX_UNIX_S:
        return "timestamp_not_seconds"
    return None


@dataclass(frozen=True)
class VehicleReport:
    """One vehicle's position report, as a feed gives it (every field but the vehicle id optional).

    ``odometer_m`` is read as the distance travelled along the route since the start of the
    vehicle's first trip (GTFS-realtime's VehiclePosition has no ``shape_dist_traveled``; its
    ``odometer`` is the distance channel). ``stop_sequence`` is the GTFS ``stop_sequence`` of the
    stop the status refers to.
    """

    vehicle_id: str
    trip_id: str | None = None
    route_id: str | None = None
    timestamp_s: float | None = None
    latitude: float | None = None
    longitude: float | None = None
    odometer_m: float | None = None
    speed_mps: float | None = None
    stop_sequence: int | None = None
    stop_id: str | None = None
    status: str | None = None


def decode_feed(body: bytes, content_type: str = "application/x-protobuf",
                max_bytes: int = DEFAULT_MAX_BODY_BYTES, max_vehicles: int = DEFAULT_MAX_VEHICLES
                ) -> tuple[float | None, list[VehicleReport], Counter[str]]:
    """The header timestamp, the vehicle reports and the entities skipped, counted by reason.

    JSON when ``content_type`` says so, protobuf otherwise. Every number is checked here, at the
    edge: an entity with a latitude or longitude not finite or off the globe (``bad_position``), a
    speed not finite, negative or over :data:`MAX_SPEED_MPS` (``bad_speed``), an odometer not
    finite, negative or over :data:`MAX_ODOMETER_M` (``bad_odometer``), a timestamp not in seconds
    (``timestamp_not_seconds``), no vehicle id (``no_vehicle_id``) or an id over
    :data:`MAX_ID_CHARS` (``bad_id``) is skipped and counted, the others kept. Raises
    :class:`FeedDecodeError` for a body over ``max_bytes``, one that does not parse, one missing a
    required field, one of more than ``max_vehicles`` vehicles, or a header timestamp not in seconds.
    """
    if len(body) > max_bytes:
        raise FeedDecodeError(f"body of {len(body)} bytes is over the limit of {max_bytes}", "too_large", 413)
    msg = rt.FeedMessage()
    try:
        if "json" in content_type.lower():
            json_format.Parse(body.decode("utf-8"), msg)
        else:
            msg.ParseFromString(body)
    except (DecodeError, json_format.ParseError, UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise FeedDecodeError(f"not a GTFS-realtime FeedMessage: {' '.join(str(exc).split())[:200]}") from None
    if not msg.IsInitialized():
        missing = ", ".join(msg.FindInitializationErrors()[:3])
        raise FeedDecodeError(f"FeedMessage is missing required fields: {missing}")
    header_ts = float(msg.header.timestamp) if msg.header.HasField("timestamp") else None
    if header_ts is not None and (why := check_timestamp(header_ts)) is not None:
        raise FeedDecodeError(f"header timestamp {header_ts:.0f} is not unix seconds", why, 422)
    n_vehicles = sum(1 for entity in msg.entity if entity.HasField("vehicle"))
    if n_vehicles > max_vehicles:
        raise FeedDecodeError(f"{n_vehicles} vehicles in one message, over the limit of {max_vehicles}",
                              "too_many_vehicles", 413)
    reports: list[VehicleReport] = []
    skipped: Counter[str] = Counter()
    for entity in msg.entity:
        if not entity.HasField("vehicle"):
            continue  # trip updates and alerts are not this service's input
        report = _report(entity.vehicle)
        if isinstance(report, str):
            skipped[report] += 1
        else:
            reports.append(report)
    return header_ts, reports, skipped


def _report(vp: rt.VehiclePosition) -> VehicleReport | str:
    """One entity's report, or the reason it is skipped."""
    vehicle_id = vp.vehicle.id if vp.HasField("vehicle") and vp.vehicle.id else ""
    if not vehicle_id:
        return "no_vehicle_id"
    trip = vp.trip if vp.HasField("trip") else None
    if max(len(vehicle_id), len(trip.trip_id) if trip else 0, len(trip.route_id) if trip else 0) > MAX_ID_CHARS:
        return "bad_id"
    pos = vp.position if vp.HasField("position") else None
    odometer = speed = None
    if pos is not None:
        if not (_finite(pos.latitude, -90.0, 90.0) and _finite(pos.longitude, -180.0, 180.0)):
            return "bad_position"
        if pos.HasField("odometer"):
            odometer = float(pos.odometer)
            if not _finite(odometer, 0.0, MAX_ODOMETER_M):
                return "bad_odometer"
        if pos.HasField("speed"):
            speed = float(pos.speed)
            if not _finite(speed, 0.0, MAX_SPEED_MPS):
                return "bad_speed"
    timestamp = float(vp.timestamp) if vp.HasField("timestamp") else None
    if timestamp is not None and (why := check_timestamp(timestamp)) is not None:
        return why
    return VehicleReport(
        vehicle_id=vehicle_id,
        trip_id=trip.trip_id or None if trip is not None else None,
        route_id=trip.route_id or None if trip is not None else None,
        timestamp_s=timestamp,
        latitude=float(pos.latitude) if pos is not None else None,
        longitude=float(pos.longitude) if pos is not None else None,
        odometer_m=odometer,
        speed_mps=speed,
        stop_sequence=int(vp.current_stop_sequence) if vp.HasField("current_stop_sequence") else None,
        stop_id=vp.stop_id or None,
        status=STATUS_NAMES.get(vp.current_status) if vp.HasField("current_status") else None,
    )


def _put(message: Any, **values: object) -> None:
    """Set the fields of ``message`` that have a value; a field given None stays unset (and a sub-message absent)."""
    for name, value in values.items():
        if value is not None:
            setattr(message, name, value)


def encode_feed(reports: list[VehicleReport], header_timestamp_s: int, *, as_json: bool = False) -> bytes:
    """A ``FeedMessage`` (full dataset) holding ``reports``: protobuf bytes, or its JSON mapping."""
    msg = rt.FeedMessage()
    msg.header.gtfs_realtime_version = "2.0"
    msg.header.incrementality = rt.FeedHeader.FULL_DATASET
    msg.header.timestamp = int(header_timestamp_s)
    for r in reports:
        entity = msg.entity.add()
        entity.id = r.vehicle_id
        vp = entity.vehicle
        vp.vehicle.id = r.vehicle_id
        _put(vp.trip, trip_id=r.trip_id, route_id=r.route_id)
        _put(vp, timestamp=None if r.timestamp_s is None else int(r.timestamp_s),
             current_stop_sequence=r.stop_sequence, stop_id=r.stop_id,
             current_status=None if r.status is None else _STATUS_CODES[r.status])
        if r.latitude is not None and r.longitude is not None:
            _put(vp.position, latitude=r.latitude, longitude=r.longitude, odometer=r.odometer_m, speed=r.speed_mps)
    if as_json:
        return json.dumps(json_format.MessageToDict(msg), separators=(",", ":")).encode()
    return bytes(msg.SerializeToString())
