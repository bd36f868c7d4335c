"""The service's request and response bodies as pydantic models: what ``/openapi.json`` (and ``/docs``) shows.

The handlers check bodies themselves (every refusal a counted reason, see ``engine``) and build
the answers as plain dictionaries, so these models cost nothing per request: they describe.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, Field
from pydantic.json_schema import models_json_schema

__all__ = ["Advice", "Board", "Health", "Ingest", "RouteSummary", "Snapshot", "StopCounts", "request_schemas"]


class StopCount(BaseModel):
    """Riders waiting at one stop."""

    stop: int = Field(ge=0, description="the stop's index on the route (0: the depot)")
    waiting: int = Field(ge=0, le=100_000)


class OnboardCount(BaseModel):
    """An automatic passenger count of the riders on one vehicle."""

    vehicle_id: str = Field(max_length=200)
    onboard: int = Field(ge=0, le=100_000)


class StopCounts(BaseModel):
    """``POST /v1/stop-counts``: passenger counts taken at ``timestamp`` (default: now)."""

    timestamp: float | None = Field(None, description="unix seconds, within the service clock's window")
    route: str | None = Field(None, description="the route id (may be left out with one route)")
    stops: list[StopCount] = []
    vehicles: list[OnboardCount] = []


class AdviceState(BaseModel):
    """The estimate the advice was computed from."""

    report_t_s: int
    report_timestamp: float
    source: Literal["odometer", "gps", "stop_sequence"]
    position_m: float
    loop_position_m: float
    at_stop: bool
    stop: int | None
    speed_ratio_reported: float
    onboard: int
    schedule_deviation_s: float
    gps_offset_m: float


class Advice(BaseModel):
    """One bus's advice (see docs/serve.md for each field)."""

    vehicle_id: str
    route: str
    bus: int
    trip_id: str | None
    t_s: int = Field(description="scenario second the advice is for")
    computed_at: float
    action: Literal["drive", "stop", "hold", "release", "none"]
    level: int
    speed_ratio: float
    speed_mps: float
    next_stop: int
    next_stop_name: str
    expected_arrival_s: int
    scheduled_arrival_s: int | None
    state: AdviceState
    age_s: float | None = None
    report_age_s: float | None = None
    stale: bool | None = None


class Ingest(BaseModel):
    """What became of a body of reports, and the advice computed from it."""

    accepted: int
    rejected: dict[str, int] = Field(description="reports skipped, by counted reason")
    advice: list[Advice]


class UnknownId(BaseModel):
    """A vehicle or trip id the service does not know, as last seen."""

    id: str
    reports: int
    last_seen: float


class Unknown(BaseModel):
    """The most recent unknown vehicle and trip ids, newest first."""

    vehicles: list[UnknownId]
    trips: list[UnknownId]


class StopQueue(BaseModel):
    """A stop and its expected queue."""

    stop: int
    name: str
    position_m: float
    expected_waiting: int


class RouteInfo(BaseModel):
    """A route the service advises."""

    route: str
    loop_length_m: float
    buses: int
    stops: list[StopQueue]


class Snapshot(BaseModel):
    """Every bus's advice, every stop's expected queue, the routes and the counts."""

    now: float
    t_s: int
    stale_after_s: float
    vehicles: list[Advice]
    routes: list[RouteInfo]
    rejected: dict[str, int]
    accepted: int
    unknown: Unknown


class Health(BaseModel):
    """Liveness and the feed's state."""

    status: Literal["ok", "stale", "no reports yet"]
    feed_age_s: float | None
    buses_tracked: int
    accepted: int
    rejected: dict[str, int]
    feed_fetch_errors: dict[str, int]
    unknown: Unknown
    behind: bool = Field(description="the last tick started late, or a route's pushed feed arrives over 3 s behind "
                                     "its own pace: refreshes and late reports' decisions are shed")
    backlog_s: float = Field(description="how much later than its own pace (the least lag of its last minute) the "
                                         "most delayed route's pushed feed arrives")
    behind_last_s: float | None = Field(description="seconds since the service was last behind (None: never). "
                                                    "Shedding makes it catch up within seconds, so `behind` "
                                                    "flickers under overload; this stays")


class RouteSummary(BaseModel):
    """A route in the page's list."""

    route: str
    buses: int = Field(description="buses the timetable runs")
    tracked: int = Field(description="buses with advice")
    stale: int = Field(description="of those, buses whose last report is stale")


class BoardBus(Advice):
    """A bus on the dispatcher's board: its advice, where it is, its headways and lateness."""

    lat: float
    lon: float
    headway_ahead_s: float | None = Field(description="to the bus in service ahead, at the route's scheduled pace; "
                                                      "None if this bus is not in service")
    headway_behind_s: float | None
    late_s: float = Field(description="seconds behind the timetable (negative: ahead)")
    bunched: bool = Field(description="a headway under bunching_share of the scheduled headway")


class BoardStop(StopQueue):
    """A stop on the board, placed on the shape."""

    lat: float
    lon: float


class Shape(BaseModel):
    """The route's shape, thinned."""

    lat: list[float]
    lon: list[float]


class Track(BaseModel):
    """One bus's samples of ``[scenario second, position along the route (m)]``, oldest first."""

    bus: int
    vehicle_id: str
    points: list[list[float]]


class History(BaseModel):
    """The time-space diagram's data: the last hour."""

    from_t_s: int
    step_s: int
    buses: list[Track]


class Board(BaseModel):
    """One route as the dispatcher's page shows it."""

    route: str
    now: float
    t_s: int
    loop_length_m: float
    buses_scheduled: int
    scheduled_headway_s: float
    bunching_share: float
    stale_after_s: float
    shape: Shape
    stops: list[BoardStop]
    vehicles: list[BoardBus]
    history: History
    accepted: int
    rejected: dict[str, int]
    unknown: Unknown


FEED_MESSAGE = {
    "description": "a GTFS-realtime FeedMessage with VehiclePositions",
    "content": {
        "application/x-protobuf": {"schema": {"type": "string", "format": "binary"}},
        "application/json": {"schema": {"type": "object", "description": "the FeedMessage's protobuf JSON mapping"}},
    },
    "required": True,
}
"""The request body of ``POST /v1/vehicle-positions`` (protobuf, or its JSON mapping)."""


def request_schemas() -> dict[str, Any]:
    """The request models' schemas, referring to each other as OpenAPI components."""
    _, top = models_json_schema([(StopCounts, "validation")], ref_template="#/components/schemas/{model}")
    return dict(top.get("$defs", {}))
