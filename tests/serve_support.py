"""What the advisory service's tests share: the replay clock, the served name and a fresh service."""

from __future__ import annotations

from safestop.model.builtin import builtin_scenario
from safestop.serve.engine import AdvisoryService, Route
from safestop.serve.replay import REPLAY_EPOCH_S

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
