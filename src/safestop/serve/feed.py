"""GTFS-realtime ``FeedMessage`` in and out: decoding (protobuf or JSON) into plain vehicle reports.

Decoding is ``gtfs-realtime-bindings`` (Google's generated protobuf classes); JSON is the protobuf
JSON mapping of the same message (``google.protobuf.json_format``), so both carry exactly the same
fields. Everything the service does with a feed starts from :class:`VehicleReport`: nothing below
this module sees protobuf.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

from google.protobuf import json_format
from google.protobuf.message import DecodeError
from google.transit import gtfs_realtime_pb2 as rt

from safestop.errors import SafestopError

__all__ = [
    "DEFAULT_MAX_BODY_BYTES",
    "STATUS_NAMES",
    "FeedDecodeError",
    "VehicleReport",
    "decode_feed",
    "encode_feed",
]

DEFAULT_MAX_BODY_BYTES = 1_000_000
"""A feed of a few thousand vehicles is well under 1 MB of protobuf; anything larger is refused."""

STATUS_NAMES = {rt.VehiclePosition.INCOMING_AT: "INCOMING_AT", rt.VehiclePosition.STOPPED_AT: "STOPPED_AT",
                rt.VehiclePosition.IN_TRANSIT_TO: "IN_TRANSIT_TO"}
_STATUS_CODES = {name: code for code, name in STATUS_NAMES.items()}


class FeedDecodeError(SafestopError):
    """A body that is not a GTFS-realtime ``FeedMessage`` (the service answers 400)."""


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
                max_bytes: int = DEFAULT_MAX_BODY_BYTES) -> tuple[float | None, list[VehicleReport], int]:
    """The header timestamp, the vehicle reports and the number of entities skipped (no vehicle id).

    JSON when ``content_type`` says so, protobuf otherwise. Raises :class:`FeedDecodeError` for a
    body over ``max_bytes``, one that does not parse, or one missing a required field.
    """
    if len(body) > max_bytes:
        raise FeedDecodeError(f"body of {len(body)} bytes is over the limit of {max_bytes}")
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
    reports: list[VehicleReport] = []
    skipped = 0
    for entity in msg.entity:
        if not entity.HasField("vehicle"):
            continue  # trip updates and alerts are not this service's input
        vp = entity.vehicle
        vehicle_id = vp.vehicle.id if vp.HasField("vehicle") and vp.vehicle.id else ""
        if not vehicle_id:
            skipped += 1
            continue
        trip = vp.trip if vp.HasField("trip") else None
        pos = vp.position if vp.HasField("position") else None
        reports.append(VehicleReport(
            vehicle_id=vehicle_id,
            trip_id=trip.trip_id or None if trip is not None else None,
            route_id=trip.route_id or None if trip is not None else None,
            timestamp_s=float(vp.timestamp) if vp.HasField("timestamp") else None,
            latitude=float(pos.latitude) if pos is not None else None,
            longitude=float(pos.longitude) if pos is not None else None,
            odometer_m=float(pos.odometer) if pos is not None and pos.HasField("odometer") else None,
            speed_mps=float(pos.speed) if pos is not None and pos.HasField("speed") else None,
            stop_sequence=int(vp.current_stop_sequence) if vp.HasField("current_stop_sequence") else None,
            stop_id=vp.stop_id or None,
            status=STATUS_NAMES.get(vp.current_status) if vp.HasField("current_status") else None,
        ))
    return header_ts, reports, skipped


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
        if r.trip_id is not None:
            vp.trip.trip_id = r.trip_id
        if r.route_id is not None:
            vp.trip.route_id = r.route_id
        if r.timestamp_s is not None:
            vp.timestamp = int(r.timestamp_s)
        if r.latitude is not None and r.longitude is not None:
            vp.position.latitude = r.latitude
            vp.position.longitude = r.longitude
            if r.odometer_m is not None:
                vp.position.odometer = r.odometer_m
            if r.speed_mps is not None:
                vp.position.speed = r.speed_mps
        if r.stop_sequence is not None:
            vp.current_stop_sequence = r.stop_sequence
        if r.stop_id is not None:
            vp.stop_id = r.stop_id
        if r.status is not None:
            vp.current_status = _STATUS_CODES[r.status]
    if as_json:
        return json.dumps(json_format.MessageToDict(msg), separators=(",", ":")).encode()
    data: bytes = msg.SerializeToString()
    return data
