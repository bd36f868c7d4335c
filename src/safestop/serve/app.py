"""The HTTP face of the advisory service (FastAPI): feeds and counts in, advice, page and metrics out.

Writes (``POST``) need the token when one is configured (``Authorization: Bearer <token>``); the
command line refuses to bind anything but the loopback address without one. Every handler works
on the :class:`AdvisoryService` in the event loop's thread, so no two touch it at once; a bad body
is a 4xx and a counted reason, never an exception that stops the server. The service writes
files only under ``data_dir`` (the recording of accepted feeds and the last advice at shutdown).
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import json
import math
import os
import threading
import time
import weakref
from collections.abc import AsyncIterator, Iterator
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import httpx
import uvicorn
from fastapi import FastAPI, HTTPException, Request
from fastapi.responses import HTMLResponse, JSONResponse, Response, StreamingResponse
from fastapi.staticfiles import StaticFiles
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from safestop.serve.board import board
from safestop.serve.engine import AdvisoryService
from safestop.serve.feed import DEFAULT_MAX_BODY_BYTES, FeedDecodeError
from safestop.serve.schema import FEED_MESSAGE, Advice, Board, Health, Ingest, RouteSummary, Snapshot, request_schemas

__all__ = ["FeedSource", "ServeOptions", "create_app", "running_server"]

SWAGGER_UI = Path(str(__import__("swagger_ui").__file__)).parent / "static"
"""Swagger UI 5 (it reads OpenAPI 3.1), shipped by the swagger-ui-py package: /docs needs no CDN."""


@dataclass(frozen=True)
class FeedSource:
    """The polled feed: a URL or a file, polled every ``poll_s`` seconds."""

    location: str
    poll_s: float = 5.0
    timeout_s: float = 2.0

    @property
    def is_url(self) -> bool:
        """Whether the source is fetched over HTTP."""
        return self.location.startswith(("http://", "https://"))


@dataclass(frozen=True)
class ServeOptions:
    """How the app runs: token, body limit, feed source, data folder, whether it ticks on the wall clock."""

    token: str | None = None
    max_body_bytes: int = DEFAULT_MAX_BODY_BYTES
    feed: FeedSource | None = None
    data_dir: Path | None = None
    record: bool = False
    tick_s: float = 1.0
    body_timeout_s: float = 10.0
    hosts: tuple[str, ...] | None = None  # Host values served (None: the loopback names, any port)


LOOPBACK_NAMES = frozenset({"127.0.0.1", "localhost", "[::1]"})

CSP = ("default-src 'none'; script-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data:; "
       "connect-src 'self'; font-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'")
"""No inline script, nothing from elsewhere: markup a feed smuggles into a page cannot run."""

WRITE_TYPES = ("application/x-protobuf", "application/octet-stream", "application/protobuf", "application/json",
               "application/vnd.google.protobuf")
"""Content types a write may carry; the ones a cross-site form or ``fetch`` may send unasked (text/plain,
form encodings) are refused."""


class Guard:
    """ASGI middleware: ``Host`` must be a served name (DNS rebinding), writes must be same-site.

    Every response gets the Content-Security-Policy and ``nosniff``. A write (``POST``) from a
    browser on another site is refused (``Origin`` not this service, or ``Sec-Fetch-Site``
    cross-site), and so is a write whose type a browser sends without asking first (text/plain,
    form encodings): these are the requests another web page the operator opens can forge, with
    or without a token.
    """

    def __init__(self, app: Any, service: AdvisoryService, hosts: tuple[str, ...] | None) -> None:
        self.app, self.service = app, service
        self.hosts = frozenset(h.lower() for h in hosts) if hosts is not None else None

    def _host_ok(self, host: str) -> bool:
        host = host.lower()
        if self.hosts is not None:
            return host in self.hosts
        name = host.rsplit(":", 1)[0] if not host.endswith("]") else host
        return name in LOOPBACK_NAMES

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
        host = headers.get("host", "")
        refusal = None
        if not self._host_ok(host):
            refusal = (421, "bad_host", f"this service does not serve the host {host[:100]!r}")
        elif scope["method"] not in ("GET", "HEAD", "OPTIONS"):
            origin = headers.get("origin")
            site = headers.get("sec-fetch-site")
            ctype = headers.get("content-type", "").split(";")[0].strip().lower()
            if origin is not None and (origin == "null" or not self._host_ok(origin.split("://", 1)[-1])):
                refusal = (403, "cross_site", "a write from another site is refused")
            elif site is not None and site not in ("same-origin", "none"):
                refusal = (403, "cross_site", "a write from another site is refused")
            elif ctype and ctype not in WRITE_TYPES:
                refusal = (415, "bad_content_type", "a write must be application/x-protobuf or application/json")
        if refusal is not None:
            status, reason, text = refusal
            self.service.reject(reason)
            body = json.dumps({"detail": text}).encode()
            await send({"type": "http.response.start", "status": status, "headers": [
                (b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                *_SECURITY_HEADERS]})
            await send({"type": "http.response.body", "body": body})
            return

        async def send_secured(message: dict[str, Any]) -> None:
            if message["type"] == "http.response.start":
                message["headers"] = [*message.get("headers", []), *_SECURITY_HEADERS]
            await send(message)

        await self.app(scope, receive, send_secured)


_SECURITY_HEADERS = [(b"content-security-policy", CSP.encode()), (b"x-content-type-options", b"nosniff"),
                     (b"referrer-policy", b"no-referrer")]


def create_app(service: AdvisoryService, options: ServeOptions | None = None) -> FastAPI:
    """The FastAPI application serving ``service``."""
    opts = options or ServeOptions()

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        tasks = []
        service.collector.__enter__()  # the heap of the warmed-up controllers is frozen from here
        if not service.feed_clock:
            tasks.append(asyncio.create_task(_tick_loop(service, opts.tick_s)))
        if opts.feed is not None:
            tasks.append(asyncio.create_task(_poll_loop(service, opts)))
        try:
            yield
        finally:
            for task in tasks:
                task.cancel()
            for task in tasks:
                with contextlib.suppress(asyncio.CancelledError):
                    await task
            service.collector.__exit__(None, None, None)
            if opts.data_dir is not None:
                _write_atomic(opts.data_dir / "advice-last.json", json.dumps(service.snapshot(), indent=1).encode())

    # docs_url=None: FastAPI's own /docs page loads Swagger UI from a CDN, which a control room's
    # network may not reach, and starts it with an inline script, which the CSP forbids; the page
    # below serves Swagger UI 5 from the swagger-ui-py package and starts it from a served file.
    app = FastAPI(title="safestop advisory service", version="0.1.0", lifespan=lifespan,
                  docs_url=None, redoc_url=None,
                  description="GTFS-realtime vehicle positions in; speed and holding advice from the look-ahead "
                              "controller out. See docs/serve.md.")
    app.mount("/docs/static", StaticFiles(directory=str(SWAGGER_UI)), name="swagger-ui")

    @app.get("/docs", include_in_schema=False)
    async def api_page() -> HTMLResponse:
        return HTMLResponse(_asset("docs.html"))

    @app.get("/docs/init.js", include_in_schema=False)
    async def api_page_js() -> Response:
        return Response(_asset("docs.js"), media_type="text/javascript")

    base_openapi = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            spec = base_openapi()
            spec.setdefault("components", {}).setdefault("schemas", {}).update(request_schemas())
            app.openapi_schema = spec
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]  # FastAPI's documented way to extend the schema

    turns: weakref.WeakKeyDictionary[asyncio.AbstractEventLoop, asyncio.Lock] = weakref.WeakKeyDictionary()

    def ingest_turn() -> asyncio.Lock:
        """The lock feed bodies take turns on (one a loop: an app may be served by more than one in tests)."""
        return turns.setdefault(asyncio.get_running_loop(), asyncio.Lock())

    def check_token(request: Request) -> None:
        if opts.token is None:
            return
        given = request.headers.get("authorization", "")
        given = given[7:] if given.lower().startswith("bearer ") else request.headers.get("x-safestop-token", "")
        if not hmac.compare_digest(given.encode(), opts.token.encode()):
            service.reject("unauthorized")
            raise HTTPException(401, "a write needs the service's token: Authorization: Bearer <token>")

    async def read_body(request: Request) -> bytes:
        declared = request.headers.get("content-length")
        if declared is not None and declared.isdigit() and int(declared) > opts.max_body_bytes:
            service.reject("too_large")
            raise HTTPException(413, f"body over the limit of {opts.max_body_bytes} bytes")
        chunks, size = [], 0
        try:
            async with asyncio.timeout(opts.body_timeout_s):  # a body trickled in is not waited for
                async for chunk in request.stream():
                    size += len(chunk)
                    if size > opts.max_body_bytes:
                        service.reject("too_large")
                        raise HTTPException(413, f"body over the limit of {opts.max_body_bytes} bytes")
                    chunks.append(chunk)
        except TimeoutError:
            service.reject("slow_body")
            raise HTTPException(408, f"body not received within {opts.body_timeout_s:g} s") from None
        return b"".join(chunks)

    @app.get("/", response_class=HTMLResponse, include_in_schema=False)
    async def page() -> HTMLResponse:
        return HTMLResponse(_asset("page.html"))

    @app.get("/page.js", include_in_schema=False)
    async def page_js() -> Response:
        return Response(_asset("page.js"), media_type="text/javascript")

    @app.post("/v1/vehicle-positions", summary="GTFS-realtime FeedMessage with VehiclePositions (protobuf or JSON)",
              response_model=Ingest, openapi_extra={"requestBody": FEED_MESSAGE},
              responses={422: {"model": Ingest, "description": "every report refused for its own values"}})
    async def post_positions(request: Request) -> JSONResponse:
        arrived = time.perf_counter()
        check_token(request)
        body = await read_body(request)
        ctype = request.headers.get("content-type", "application/x-protobuf")
        # One feed body at a time, in the order they came (the lock is fair), each after a turn of the
        # event loop: its decisions hold the loop, so while bodies queue up (behind) the reads waiting
        # meanwhile (/healthz, the page) go between two bodies, not after the whole queue.
        service.bodies_waiting += 1  # while any wait, the tick refreshes no silent bus (engine.tick_route)
        waiting = True
        try:
            async with ingest_turn():
                await asyncio.sleep(0)
                service.bodies_waiting -= 1
                waiting = False
                try:
                    result = service.ingest_body(body, ctype, opts.max_body_bytes, arrived)
                except FeedDecodeError as exc:
                    raise HTTPException(exc.status, str(exc)) from None
        finally:
            if waiting:  # cancelled in the queue (the client went away)
                service.bodies_waiting -= 1
        if opts.record and opts.data_dir is not None and result.accepted:
            _record(opts.data_dir, body, ctype)
        return JSONResponse(result.to_json(), status_code=result.status)

    @app.post("/v1/stop-counts", summary="Passenger counts at stops and on board (automatic passenger counters)",
              response_model=Ingest, openapi_extra={"requestBody": {"required": True, "content": {
                  "application/json": {"schema": {"$ref": "#/components/schemas/StopCounts"}}}}})
    async def post_counts(request: Request) -> JSONResponse:
        check_token(request)
        body = await read_body(request)
        try:
            payload = json.loads(body)
        except (ValueError, UnicodeDecodeError):
            service.reject("bad_count")
            raise HTTPException(400, "stop counts must be a JSON object") from None
        result = service.post_counts(payload if isinstance(payload, dict) else {"stops": None})
        if "bad_count" in result.rejected:
            raise HTTPException(400, "stop counts need stops[].stop (an index), stops[].waiting and "
                                     "vehicles[].onboard whole numbers from 0 to 100000, vehicles[].vehicle_id, "
                                     "and a known route")
        if result.rejected and not result.accepted:
            reason = next(iter(result.rejected))
            raise HTTPException(422, f"stop counts refused: {reason} (the timestamp must be unix seconds, "
                                     f"at most {service.max_age_s:g} s old and not ahead of the service's clock)"
                                if reason != "too_many_ids" else "stop counts refused: too many vehicles not "
                                                                 "tracked yet (too_many_ids)")
        return JSONResponse(result.to_json())

    @app.get("/v1/advice", summary="Every bus's advice, the stops' expected queues and the routes",
             response_model=Snapshot)
    async def advice() -> JSONResponse:
        return JSONResponse(service.snapshot())

    @app.get("/v1/advice/stream", summary="Server-Sent Events: a snapshot whenever advice changes")
    async def stream(request: Request, max_events: int = 0, interval_s: float = 0.25) -> StreamingResponse:
        async def events() -> AsyncIterator[bytes]:
            sent, seen, last_beat = 0, -1, time.monotonic()
            while not (max_events and sent >= max_events):
                if service.version != seen:
                    seen = service.version
                    sent += 1
                    yield b"event: advice\ndata: " + json.dumps(service.snapshot()).encode() + b"\n\n"
                elif time.monotonic() - last_beat > 15:
                    last_beat = time.monotonic()
                    yield b": keep-alive\n\n"
                if await request.is_disconnected():
                    break
                await asyncio.sleep(max(0.05, interval_s))

        return StreamingResponse(events(), media_type="text/event-stream", headers={"Cache-Control": "no-store"})

    @app.get("/v1/routes", summary="The routes served, for the page's list", response_model=list[RouteSummary])
    async def routes() -> JSONResponse:
        return JSONResponse(service.route_list())

    @app.get("/v1/routes/{route}/board", summary="One route as the dispatcher's page shows it: shape, headways, "
             "lateness, bunching, the last hour's positions, advice", response_model=Board)
    async def route_board(route: str) -> JSONResponse:
        index = service.route_index(route)
        if index is None:
            raise HTTPException(404, f"no route {route[:100]!r}")
        return JSONResponse(board(service, index))

    @app.get("/v1/advice/{vehicle_id}", summary="One vehicle's advice", response_model=Advice)
    async def advice_one(vehicle_id: str) -> JSONResponse:
        found = service.advice_of(vehicle_id)
        if found is None:
            raise HTTPException(404, f"vehicle {vehicle_id!r} is not tracked")
        return JSONResponse(found)

    @app.get("/healthz", summary="Liveness and the feed's age", response_model=Health)
    async def healthz() -> JSONResponse:
        return JSONResponse(service.health())

    @app.get("/metrics", summary="Prometheus metrics")
    async def metrics() -> Response:
        if service.newest_report_s is not None:
            service.m_feed_age.set(max(0.0, service.now() - service.newest_report_s))
        return Response(generate_latest(service.registry), media_type=CONTENT_TYPE_LATEST)

    app.add_middleware(Guard, service=service, hosts=opts.hosts)
    return app


async def _tick_loop(service: AdvisoryService, tick_s: float) -> None:
    while True:
        due = (math.floor(time.time() / tick_s) + 1) * tick_s
        await asyncio.sleep(max(0.0, due - time.time()))
        try:
            t_now = service.start_tick(lag_s=time.time() - due)  # late: the loop is behind, shed
            if t_now is not None:
                for i in range(len(service.routes)):
                    service.tick_route(i, t_now)
                    await asyncio.sleep(0)  # let reports waiting meanwhile in, route by route
            service.end_tick()
        except Exception:  # noqa: BLE001 - a tick must never stop the service; the next one retries
            service.fetch_errors["tick_error"] += 1


async def _poll_loop(service: AdvisoryService, opts: ServeOptions) -> None:
    src = opts.feed
    assert src is not None
    async with httpx.AsyncClient(timeout=src.timeout_s) as client:
        while True:
            try:
                await _poll_once(service, opts, client)
            except Exception:  # noqa: BLE001 - whatever one feed holds, the next poll reads the next one
                service.fetch_errors["poll_error"] += 1
                service.m_fetch.labels("poll_error").inc()
            await asyncio.sleep(src.poll_s)


async def _poll_once(service: AdvisoryService, opts: ServeOptions, client: httpx.AsyncClient) -> None:
    src = opts.feed
    assert src is not None
    reason = None
    try:
        if src.is_url:
            resp = await client.get(src.location)
            if resp.status_code >= 400:
                reason = "http_status"
            else:
                service.ingest_body(resp.content, resp.headers.get("content-type", "application/x-protobuf"),
                                    opts.max_body_bytes)
        else:
            path = Path(src.location)
            if path.stat().st_size > opts.max_body_bytes:
                service.reject("too_large")
                return  # counted as too_large by the service
            ctype = "application/json" if path.suffix == ".json" else "application/x-protobuf"
            service.ingest_body(path.read_bytes(), ctype, opts.max_body_bytes)
    except httpx.TimeoutException:
        reason = "timeout"
    except (httpx.HTTPError, OSError):
        reason = "down"
    except FeedDecodeError:
        pass  # counted as malformed by the service
    if reason is not None:
        service.fetch_errors[reason] += 1
        service.m_fetch.labels(reason).inc()


def _asset(name: str) -> str:
    return resources.files("safestop.serve").joinpath(name).read_text(encoding="utf-8")


def _write_atomic(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _record(data_dir: Path, body: bytes, content_type: str) -> None:
    """Append an accepted feed to ``vehicle-positions.ndjson`` as its JSON mapping, one message a line."""
    from google.protobuf import json_format
    from google.transit import gtfs_realtime_pb2 as rt

    msg = rt.FeedMessage()
    if "json" in content_type:
        json_format.Parse(body.decode(), msg)
    else:
        msg.ParseFromString(body)
    data_dir.mkdir(parents=True, exist_ok=True)
    with open(data_dir / "vehicle-positions.ndjson", "a", encoding="utf-8") as f:
        f.write(json.dumps(json_format.MessageToDict(msg), separators=(",", ":")) + "\n")


@contextlib.contextmanager
def running_server(app: FastAPI, host: str = "127.0.0.1", port: int = 0, startup_s: float = 30.0) -> Iterator[str]:
    """Run ``app`` on uvicorn in a thread (an ephemeral port by default); yield its base URL; stop it."""
    config = uvicorn.Config(app, host=host, port=port, log_level="warning", lifespan="on", access_log=False)
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, name="safestop-serve", daemon=True)
    thread.start()
    deadline = time.monotonic() + startup_s
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            server.should_exit = True
            raise RuntimeError("the advisory service did not start")
        time.sleep(0.01)
    bound = server.servers[0].sockets[0].getsockname()
    try:
        yield f"http://{bound[0]}:{bound[1]}"
    finally:
        server.should_exit = True
        thread.join(timeout=10)

