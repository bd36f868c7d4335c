"""``safestop serve`` and ``safestop replay``: the command-line face of the advisory service.

Only Typer at import time: FastAPI, uvicorn and the GTFS-realtime bindings (the ``[serve]``
extra) load when a command runs, so the rest of the command line starts as fast as before.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import ipaddress
import json
import math
import socket
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from safestop.cli.flags import worded_with
from safestop.errors import ConfigError
from safestop.model.rules import MAX_HORIZON_S

__all__ = ["replay_command", "serve_command"]


SERVE_FLAGS = {
    "shape": "--shape", "policy": "--policy", "horizon_s": "--horizon", "scenario": "--scenario",
    "gps_noise_m": "--gps-noise-m", "interval_s": "--interval-s", "drop": "--drop", "clock": "--clock",
    "feed": "--replay-feed", "vehicle_positions": "--vehicle-positions", "data": "--data", "epoch": "--epoch",
}
"""The field a library error of the service names, and the flag that sets it."""


def _flags() -> contextlib.AbstractContextManager[None]:
    """A library error naming a field, worded with the flag that sets it."""
    return worded_with(SERVE_FLAGS)


def _echo(text: str) -> None:
    typer.echo(text)


def _epoch(text: str | None) -> float:
    if text is None:
        return float(math.floor(time.time()))
    try:
        return float(text)
    except ValueError:
        pass
    try:
        when = dt.datetime.fromisoformat(text)
    except ValueError:
        raise ConfigError(f"--epoch must be unix seconds or an ISO 8601 time, got {text!r}") from None
    if when.tzinfo is None:
        when = when.replace(tzinfo=dt.UTC)
    return when.timestamp()


def check_serve_flags(host: str, token: str | None, data: Path | None, vehicle_positions: str | None,
                      record: bool) -> None:
    """Refuse, before anything loads, what would serve unsafely or poll or write nowhere."""
    if token is not None and (not token.strip() or token != token.strip()):
        raise ConfigError("--token (or SAFESTOP_TOKEN) must not be blank nor start or end with a space")
    if not _is_loopback(host) and not token:
        raise ConfigError(f"--token (or SAFESTOP_TOKEN) is required to bind {host}: only a loopback address "
                          "(127.0.0.0/8, ::1, localhost) may be served without one")
    if record and data is None:
        raise ConfigError("--record needs --data, the folder to record into")
    if data is not None and data.exists() and not data.is_dir():
        raise ConfigError(f"--data must be a folder, and {data} is a file")
    if vehicle_positions is not None:
        if "://" in vehicle_positions:
            if not vehicle_positions.startswith(("http://", "https://")):
                raise ConfigError(f"--vehicle-positions must be an http(s) URL or a file, got {vehicle_positions!r}")
        elif not Path(vehicle_positions).is_file():
            raise ConfigError(f"--vehicle-positions: no such file {vehicle_positions}")


def _bind(host: str, port: int) -> socket.socket:
    """The listening socket (so that the port bound, with 0 any free one, is known before serving)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    try:
        infos = socket.getaddrinfo(host, port, family, socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise ConfigError(f"--host {host!r} is not an address to bind ({exc.strerror})") from None
    # IPPROTO_TCP named, not 0: asyncio turns Nagle's algorithm off only on sockets whose proto says
    # TCP, and with it on every answer on a kept-alive connection waited ~40 ms for a delayed ACK.
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind(infos[0][4])
    except OSError as exc:
        sock.close()
        raise ConfigError(f"--port {port} on {host}: {exc.strerror}") from None
    sock.listen(2048)
    return sock


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def served_names(host: str, port: int) -> tuple[str, ...]:
    """The ``Host`` header values the service answers: the bound name with its port, and loopback's names.

    Bound to every interface (``0.0.0.0``, ``::``), the machine's own names and addresses are taken
    too; any other ``Host`` (a rebinding attacker's domain) is refused.
    """
    names = {host}
    if _is_loopback(host):
        names |= {"127.0.0.1", "localhost", "::1", "[::1]"}
    if host in ("0.0.0.0", "::", ""):
        names |= {"127.0.0.1", "localhost", "[::1]", socket.gethostname(), socket.getfqdn()}
        with contextlib.suppress(OSError):
            names |= {str(info[4][0]) for info in socket.getaddrinfo(socket.gethostname(), None)}
    out = set()
    for n in names:
        shown = f"[{n}]" if ":" in n and not n.startswith("[") else n
        out |= {shown, f"{shown}:{port}"}
    return tuple(sorted(out))


_HORIZON_HELP = f"look-ahead horizon: seconds (1-{MAX_HORIZON_S}) or 'trip'"


def _horizon(text: str | None) -> int | str | None:
    if text is None or text == "trip":
        return text
    try:
        value = int(text)
    except ValueError:
        msg = f"--horizon must be a number of seconds from 1 to {MAX_HORIZON_S} or 'trip', got {text!r}"
        raise ConfigError(msg) from None
    if not 1 <= value <= MAX_HORIZON_S:
        raise ConfigError(f"--horizon must be from 1 to {MAX_HORIZON_S} s or 'trip', got {value}")
    return value


def scenario_files(scenarios: list[str], shapes: list[str]) -> tuple[list[str], list[str | None]]:
    """Each ``--scenario`` (a folder: every ``*.toml`` in it, by name) and its shape.

    A folder's scenario takes the shape beside it of the same stem (``NAME.geojson`` or
    ``NAME.csv``), if there is one; ``--shape`` gives the shapes of the other scenarios, in order.
    """
    names: list[str] = []
    found: list[str | None] = []
    given = list(shapes)
    for entry in scenarios:
        path = Path(entry)
        if path.is_dir():
            tomls = sorted(path.glob("*.toml"))
            if not tomls:
                raise ConfigError(f"--scenario: the folder {entry} holds no scenario .toml file")
            for toml in tomls:
                beside = [toml.with_suffix(ext) for ext in (".geojson", ".csv")]
                names.append(str(toml))
                found.append(next((str(b) for b in beside if b.is_file()), None))
        else:
            names.append(entry)
            found.append(given.pop(0) if given else None)
    if given:
        raise ConfigError(f"--shape: {len(shapes)} shapes, more than the scenarios given one by one")
    return names, found


def build_routes(scenarios: list[str], shapes: list[str], policy: str, horizon: int | str | None) -> list[Any]:
    """One route per scenario (a folder: each of its scenarios), each with its shape (see scenario_files)."""
    from safestop.model.builtin import load_scenario
    from safestop.serve.engine import Route
    from safestop.serve.geometry import load_shape

    names, found = scenario_files(scenarios, shapes)
    routes = []
    with _flags():
        for name, shape_spec in zip(names, found, strict=True):
            sc = load_scenario(name)
            label = sc.timetable.trips[0].label if sc.timetable.trips else ""
            shape = load_shape(shape_spec, sc.route.loop_length_m, label) if shape_spec is not None else None
            routes.append(Route.build(sc, shape, policy, horizon))
    if len({r.name for r in routes}) != len(routes):
        raise ConfigError("--scenario: two routes have the same name; give each scenario its own `name`")
    return routes


def serve_command(
    scenario: Annotated[list[str], typer.Option(help="built-in name, TOML file (a GTFS import too) or a folder "
                                                "of them (one route each); repeat for several")
                        ] = ["bellaire"],  # noqa: B006
    shape: Annotated[list[str], typer.Option(help="route shape per --scenario: GeoJSON, CSV lat,lon, or "
                                             "FEED.zip#SHAPE_ID (default: a circle of the loop's length)")] = [],  # noqa: B006
    vehicle_positions: Annotated[str | None, typer.Option(help="GTFS-realtime VehiclePositions URL or FILE to poll")
                                 ] = None,
    poll_s: Annotated[float, typer.Option(min=0.1, help="seconds between polls of --vehicle-positions")] = 5.0,
    policy: Annotated[str, typer.Option(help="lookahead or lookahead-headway")] = "lookahead",
    horizon: Annotated[str | None, typer.Option(help=_HORIZON_HELP)] = None,
    host: Annotated[str, typer.Option(help="address to bind; anything but a loopback address needs --token")
                    ] = "127.0.0.1",
    port: Annotated[int, typer.Option(min=0, max=65535, help="port (0: any free port)")] = 8080,
    token: Annotated[str | None, typer.Option(envvar="SAFESTOP_TOKEN", help="token every write must carry "
                                              "(Authorization: Bearer ...); or SAFESTOP_TOKEN")] = None,
    epoch: Annotated[str | None, typer.Option(help="unix seconds or ISO time of scenario second 0 "
                                              "(default: now)")] = None,
    stale_s: Annotated[float, typer.Option(min=1, help="a bus whose last report is older is shown stale")] = 45.0,
    max_body_bytes: Annotated[int, typer.Option(min=1000, help="largest POST body accepted")] = 1_000_000,
    feed_clock: Annotated[bool, typer.Option(help="the same as --clock feed")] = False,
    clock: Annotated[str | None, typer.Option(help="wall (default): the time is the machine's; feed: the newest "
                                              "feed header's (a recorded feed)")] = None,
    replay_feed: Annotated[Path | None, typer.Option(help="play a recorded feed (a file or folder of "
                                                     "FeedMessages) at its own timestamps, write the advice "
                                                     "given to DATA/advice.ndjson, and exit")] = None,
    data: Annotated[Path | None, typer.Option(help="the only folder the service writes to (nothing without it)")
                    ] = None,
    record: Annotated[bool, typer.Option(help="append every accepted feed to DATA/vehicle-positions.ndjson")] = False,
) -> None:
    """Serve speed advice from GTFS-realtime vehicle positions (see docs/serve.md)."""
    import uvicorn

    from safestop.serve.app import FeedSource, ServeOptions, create_app
    from safestop.serve.engine import AdvisoryService

    check_serve_flags(host, token, data, vehicle_positions, record)
    if clock not in (None, "wall", "feed"):
        raise ConfigError(f"--clock must be wall or feed, got {clock!r}")
    if replay_feed is not None:
        if data is None:
            raise ConfigError("--replay-feed needs --data, the folder to write the advice to")
        if clock == "wall":
            raise ConfigError("--replay-feed plays on the feed's clock: give --clock feed or leave --clock out")
        if not replay_feed.exists():
            raise ConfigError(f"--replay-feed: no such file or folder {replay_feed}")
    feed_clock = feed_clock or clock == "feed" or replay_feed is not None
    hz = _horizon(horizon)
    if replay_feed is not None and epoch is None:
        from safestop.serve.playback import first_timestamp

        with _flags():
            when = float(math.floor(first_timestamp(replay_feed, max_body_bytes)))
    else:
        when = _epoch(epoch)
    routes = build_routes(scenario, shape, policy, hz)
    if replay_feed is not None:
        _play(routes, replay_feed, data, when, stale_s, max_body_bytes)  # type: ignore[arg-type]  # data: checked above
        return
    sock = _bind(host, port)
    bound = sock.getsockname()[1]
    service = AdvisoryService(routes, epoch_s=when, stale_s=stale_s, feed_clock=feed_clock)
    feed = FeedSource(vehicle_positions, poll_s) if vehicle_positions else None
    app = create_app(service, ServeOptions(token=token, max_body_bytes=max_body_bytes, feed=feed, data_dir=data,
                                           record=record, hosts=served_names(host, bound)))
    shown = f"[{host}]" if ":" in host else host
    _echo(f"serving {', '.join(r.name for r in routes)} on http://{shown}:{bound} (API: /docs, page: /)")
    config = uvicorn.Config(app, log_level="warning", access_log=False)
    uvicorn.Server(config).run(sockets=[sock])


def _play(routes: list[Any], recording: Path, data: Path, epoch_s: float, stale_s: float, max_bytes: int) -> None:
    """``--replay-feed``: the recording through the service on the feed's clock, the advice to DATA."""
    from safestop.serve.engine import AdvisoryService
    from safestop.serve.playback import play

    service = AdvisoryService(routes, epoch_s=epoch_s, stale_s=stale_s, feed_clock=True)
    with _flags():
        summary = play(service, recording, data / "advice.ndjson", max_bytes)
    tmp = data / ".advice-last.json.tmp"
    tmp.write_text(json.dumps(service.snapshot(), indent=1), encoding="utf-8")
    tmp.replace(data / "advice-last.json")
    del summary["vehicles"]
    _echo(json.dumps(summary))


def replay_command(
    scenario: Annotated[str, typer.Option(help="built-in name or TOML file")] = "bellaire",
    seed: Annotated[int, typer.Option(min=0, help="seed of the run's random streams")] = 0,
    duration: Annotated[int | None, typer.Option(min=1, help="simulated seconds (default: service span)")] = None,
    policy: Annotated[str, typer.Option(help="lookahead or lookahead-headway")] = "lookahead",
    horizon: Annotated[str | None, typer.Option(help=_HORIZON_HELP)] = None,
    gps_noise_m: Annotated[float, typer.Option(help="GPS error, standard deviation per axis (0: lockstep)")] = 0.0,
    interval_s: Annotated[str, typer.Option(help="seconds between a bus's reports: N or LO-HI (uniform)")] = "1",
    drop: Annotated[float, typer.Option(help="share of reports dropped")] = 0.0,
    counts: Annotated[bool, typer.Option(help="also post stop and on-board counts when not in lockstep")] = False,
    out: Annotated[Path, typer.Option(help="output folder (replaced atomically)")] = Path("out/replay"),
    record: Annotated[Path | None, typer.Option(help="folder where the service records the feed it accepted")
                      ] = None,
) -> None:
    """Close the loop through the service over HTTP on 127.0.0.1; compare with `simulate` for the seed."""
    from safestop.serve.replay import FeedNoise, parse_interval
    from safestop.serve.replay_run import run_replay

    with _flags():
        noise = FeedNoise(gps_noise_m, parse_interval(interval_s), drop, counts)
        noise.check()
        summary = run_replay(scenario, seed, duration, policy, _horizon(horizon), noise, out, record)
    _echo(json.dumps(summary["headline"]))
