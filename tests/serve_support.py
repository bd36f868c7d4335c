"""What the advisory service's tests share: the replay clock, the served name, a fresh service, a recorded feed."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from safestop.model.builtin import builtin_scenario
from safestop.model.scenario import Scenario
from safestop.plants.builtin import BuiltinPlant
from safestop.policies import make_policy
from safestop.serve.engine import AdvisoryService, Route
from safestop.serve.feed import VehicleReport, encode_feed
from safestop.serve.geometry import RouteShape
from safestop.serve.replay import REPLAY_EPOCH_S
from safestop.sim.simulator import simulate

EPOCH = REPLAY_EPOCH_S
PB = {"Content-Type": "application/x-protobuf"}
BASE = "http://127.0.0.1"  # a served name: any other Host is refused


def bellaire_4bus_route() -> Route:
    """The four-bus paper loop as one served route, under the 5-s look-ahead."""
    return Route.build(builtin_scenario("bellaire-4bus"), None, "lookahead", 5)


def fresh_service(route: Route, **kw: object) -> AdvisoryService:
    """A new service on the feed's clock for a new copy of ``route`` (no state from an earlier test)."""
    fresh = Route.build(route.scenario, route.estimator.shape, "lookahead", 5)
    return AdvisoryService([fresh], epoch_s=EPOCH, feed_clock=True, **kw)  # type: ignore[arg-type]


def record_out_and_back_feed(scenario: Scenario, shape: RouteShape, folder: Path, *, epoch_s: float, start_s: int,
                             end_s: int, seed: int = 0, gps_noise_m: float = 5.0,
                             route_id: str | None = None) -> list[Path]:
    """A recorded GTFS-realtime feed of an out-and-back route: one ``FeedMessage`` file a message.

    The buses are the simulated ones (the timetable-following baseline, as an agency's buses ran
    without advice), seconds ``start_s`` to ``end_s`` of the scenario; a message every 1 to 3 s
    (seeded) with every bus in service, each with its own timestamp, GPS on the route's shape
    (the feed's lat/lon) with ``gps_noise_m`` of noise, its speed, and the static feed's trip_id
    of the direction it runs: a cycle's (``OUTBOUND+INBOUND``) outbound trip until the bus reaches
    the far terminal, the inbound one from there (the trip it serves next, as at a layover). Files
    are named by their timestamp, ``vp-<unix s>.pb``, so that a folder lists them in time order.
    """
    rng = np.random.default_rng([seed, 0xFEED])
    result = simulate(make_policy("baseline"), BuiltinPlant(scenario), seed=seed, duration_s=end_s,
                      record_timing=False)
    traj = result.tables["trajectory"]
    traj = traj[(traj["t_s"] >= start_s) & (traj["t_s"] < end_s) & traj["trip"].notna()]
    terminals = scenario.alighting.terminal_stops or []
    assert len(terminals) == 1, "an out-and-back cycle has one far terminal"
    far_m = scenario.route.stops[terminals[0]].position_m - scenario.route.zone_half_width_m
    labels = [t.label for t in scenario.timetable.trips or []]
    by_second = {int(t): rows for t, rows in traj.groupby("t_s")}
    folder.mkdir(parents=True, exist_ok=True)
    written, t = [], start_s
    while t < end_s:
        reports = []
        for row in by_second.get(t, traj.iloc[0:0]).itertuples(index=False):
            out, back = labels[int(row.trip)].split("+")
            lat, lon = shape.point_at(float(row.loop_position_m))
            dx, dy = rng.normal(0.0, gps_noise_m, 2)
            lat += math.degrees(dy / 6_371_008.8)
            lon += math.degrees(dx / (6_371_008.8 * math.cos(math.radians(lat))))
            trip = out if float(row.loop_position_m) < far_m else back
            reports.append(VehicleReport(f"TL-{101 + int(row.bus)}", trip, route_id, epoch_s + t, lat, lon, None,
                                         float(row.speed_mps)))
        if reports:
            path = folder / f"vp-{int(epoch_s) + t}.pb"
            path.write_bytes(encode_feed(reports, int(epoch_s) + t))
            written.append(path)
        t += int(rng.integers(1, 4))
    return written
