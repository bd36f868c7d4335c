"""A service that cannot keep up sheds work with a counted reason, stays answerable, and catches up.

Over HTTP on 127.0.0.1: a service whose every decision is slowed to 0.2 s (the controller on a
starved machine, made deterministic) gets, from an independent client, one report a second from
each of twelve buses on three routes (twelve requests a second, each sent whatever the answers
before it), 2.4 s of decisions a second. The test is bounded: 5 s of sending, every answer waited for at most 20 s.
"""

from __future__ import annotations

import math
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import httpx
import pytest

import safestop.serve.engine as engine
from safestop.model.builtin import builtin_scenario
from safestop.model.scenario import Scenario
from safestop.serve.app import create_app, running_server
from safestop.serve.engine import AdvisoryService, Route
from safestop.serve.feed import VehicleReport, encode_feed
from serve_support import PB

SLOW_S = 0.2
ROUTES = 3
BUSES = 4 * ROUTES
SEND_S = 5.0


def _decisions(service: AdvisoryService) -> float:
    hist = [m for m in service.registry.collect() if m.name == "safestop_decision_seconds"][0]
    return float([s.value for s in hist.samples if s.name.endswith("_count")][0])


def test_behind_the_service_sheds_reports_with_a_counted_reason_answers_health_and_catches_up(
        monkeypatch: pytest.MonkeyPatch) -> None:
    base = builtin_scenario("bellaire-4bus").model_dump()
    routes = [Route.build(Scenario.from_dict({**base, "name": f"r{i}"}), None, "lookahead", 5) for i in range(ROUTES)]
    epoch = math.floor(time.time()) - 100
    service = AdvisoryService(routes, epoch_s=epoch)
    real = engine.decide_bus

    def slow_decide_bus(*args: Any) -> Any:
        time.sleep(SLOW_S)  # the event loop's thread is busy, as with a decision on a starved core
        return real(*args)

    monkeypatch.setattr(engine, "decide_bus", slow_decide_bus)
    def message(bus: int, t_s: int) -> bytes:
        route, h = routes[bus // 4], bus % 4
        trip = route.estimator.trip_ids[route.model.timetable.trip_of(h, 0)]
        lat, lon = route.estimator.shape.point_at(300.0 + 40 * h + 5 * (t_s - 100))
        return encode_feed([VehicleReport(f"v{bus}", trip, None, epoch + t_s, lat, lon, None, 5.0)], epoch + t_s)

    answers: list[tuple[int, int, float, dict[str, Any]]] = []
    health: list[tuple[float, bool, float | None]] = []
    done = threading.Event()
    with running_server(create_app(service)) as url, httpx.Client(base_url=url, timeout=20.0) as probe:

        def post(bus: int, t_s: int) -> None:
            sent = time.monotonic()
            with httpx.Client(base_url=url, timeout=20.0) as client:
                resp = client.post("/v1/vehicle-positions", content=message(bus, t_s), headers=PB)
            answers.append((resp.status_code, t_s, time.monotonic() - sent, resp.json()))

        def watch() -> None:
            while not done.is_set():
                started = time.monotonic()
                got = probe.get("/healthz").json()
                health.append((time.monotonic() - started, bool(got["behind"]), got["behind_last_s"]))
                done.wait(0.25)

        # the machine's own slowness, measured before the load: a /healthz round trip of the idle
        # service (the suite shares a slow machine with other jobs; the bounds below allow for it)
        idle: list[float] = []
        for _ in range(5):
            started = time.monotonic()
            probe.get("/healthz")
            idle.append(time.monotonic() - started)
        slack = 10 * sorted(idle)[len(idle) // 2]
        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        start = time.monotonic()
        with ThreadPoolExecutor(max_workers=64) as pool:
            k = 0
            while time.monotonic() - start < SEND_S:
                t_s = math.floor(time.time()) - epoch
                pool.submit(post, k % BUSES, t_s)
                k += 1
                time.sleep(1.0 / BUSES)
        drained = time.monotonic() - start - SEND_S
        done.set()
        watcher.join(timeout=5)
        end = probe.get("/healthz").json()
    sent = k
    # every report answered, none refused for being late: each folded in and decided or shed
    assert len(answers) == sent and all(status == 200 for status, *_ in answers)
    assert all(a[3]["accepted"] == 1 and set(a[3]["rejected"]) <= {"shed"} for a in answers)
    shed = sum(a[3]["rejected"].get("shed", 0) for a in answers)
    advised = sum(len(a[3]["advice"]) for a in answers)
    assert shed >= 3 and advised + shed == sent  # a report gets its advice or is shed, counted
    assert end["rejected"]["shed"] >= shed and "out_of_order" not in end["rejected"]
    assert _decisions(service) <= advised + BUSES  # no decision for a shed report: less work, not more
    # /healthz said so meanwhile. Shedding catches the service up within a second or so, so `behind`
    # itself flickers (a probe between two bodies often finds it caught up again): `behind_last_s`,
    # the seconds since it was last behind, stays
    assert any(behind or last is not None for _, behind, last in health), health
    assert end["behind_last_s"] is not None and end["behind_last_s"] >= 0
    # never a spiral: without shedding the last answers would wait the whole backlog, 1.4 s more
    # each second sent (7 s by the end); shed, no answer waits much over the shed age (plus the
    # feed's whole-second timestamps and a body's decisions)
    bound = service.shed_report_age_s + 2.0 + slack
    assert max(a[2] for a in answers) < bound and drained < bound
    # and /healthz goes between two bodies, not after the queue: it waits for a body's decisions or
    # so (0.2 s here), not for the 3 s and more of the backlog; both bounds widen by ten idle round
    # trips, a few milliseconds on an idle machine
    assert max(h[0] for h in health) < 1.0 + slack, (max(h[0] for h in health), slack)


def test_while_feed_bodies_wait_their_turn_the_tick_refreshes_no_bus() -> None:
    """Their buses only look silent: refreshing them would be the work that makes falling behind worse."""
    route = Route.build(builtin_scenario("bellaire-4bus"), None, "lookahead", 5)
    clock = {"now": 1_767_225_600 + 100.5}
    service = AdvisoryService([route], epoch_s=1_767_225_600, wall_clock=lambda: clock["now"])
    trip = route.estimator.trip_ids[0]
    lat, lon = route.estimator.shape.point_at(300.0)
    service.ingest(clock["now"], [VehicleReport("v0", trip, None, 1_767_225_700, lat, lon, None, 5.0)], 0.0)
    for t, waiting, refreshed in ((103, 1, False), (104, 0, True)):
        clock["now"] = 1_767_225_600 + t + 0.5
        service.bodies_waiting = waiting
        shed = service.rejected["shed"]
        service.tick_route(0, service.start_tick() or t)
        assert (route.advice[0]["t_s"] == t) is refreshed
        assert service.rejected["shed"] - shed == (0 if refreshed else 1)


def test_a_report_overtaken_in_the_queue_is_shed_and_out_of_order_otherwise() -> None:
    """Two bodies of a route in the queue may be read the other way round; the older one is superseded."""
    route = Route.build(builtin_scenario("bellaire-4bus"), None, "lookahead", 5)
    epoch = 1_767_225_600
    clock = {"now": epoch + 105.5}
    service = AdvisoryService([route], epoch_s=epoch, wall_clock=lambda: clock["now"])
    trip = route.estimator.trip_ids[0]

    def at(t_s: int) -> list[VehicleReport]:
        lat, lon = route.estimator.shape.point_at(300.0 + 5 * (t_s - 100))
        return [VehicleReport("v0", trip, None, epoch + t_s, lat, lon, None, 5.0)]

    assert service.ingest(epoch + 105, at(105), 0.0).accepted == 1
    service.bodies_waiting = 2  # bodies queue up: the one of second 104 came in after 105's
    got = service.ingest(epoch + 104, at(104), 0.0)
    assert got.accepted == 0 and got.rejected == {"shed": 1} and got.status == 200
    service.bodies_waiting = 0  # no queue, not behind: the feed itself sent it late
    got = service.ingest(epoch + 103, at(103), 0.0)
    assert got.rejected == {"out_of_order": 1}
    assert service.rejected["shed"] == 1 and service.rejected["out_of_order"] == 1
    assert route.estimator.tracks[0].t_s == 105
