"""``safestop gtfs``: list a GTFS feed's loop routes and import one as a scenario file."""

from __future__ import annotations

from contextlib import AbstractContextManager
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from safestop.cli.flags import worded_with
from safestop.console import print_table
from safestop.errors import ConfigError, worded

__all__ = ["gtfs_app"]

gtfs_app = typer.Typer(no_args_is_help=True, rich_markup_mode=None,
                       help="Build scenarios from real routes published as GTFS feeds.")

_out = Console(highlight=False)
_err = Console(stderr=True, highlight=False)
# the first line of every file `gtfs import` writes (GtfsImport.to_toml): how it recognises its own
IMPORT_FIRST_LINE = "# safestop scenario imported from a GTFS feed"

FeedArg = Annotated[Path, typer.Argument(help="GTFS feed: a .zip (or a folder of .txt files)")]
LoopDistance = Annotated[
    float, typer.Option(min=0.0, help="a trip is a loop if it ends within this many metres of its first stop")
]


@gtfs_app.command("routes")
def routes(
    feed: FeedArg,
    all_routes: Annotated[bool, typer.Option("--all", help="also list the routes that are not loops, and why")] = False,
    loop_distance: LoopDistance = 50.0,
) -> None:
    """List the feed's loop routes: stops, length, round trip and headway by day, one row per stop pattern."""
    from safestop.gtfs.importer import list_pairs, list_routes, load_feed, route_kinds

    fd = load_feed(feed)
    rows = list_routes(fd, include_all=all_routes, loop_distance_m=loop_distance)
    kinds = route_kinds(fd, loop_distance)
    pairs = list_pairs(fd, loop_distance)
    loops = [r for r in rows if r.is_loop]
    others = [r for r in rows if not r.is_loop]
    n_routes = len(fd.routes)
    for note in fd.notes:
        _out.print(f"note: {note}", markup=False, highlight=False, soft_wrap=True)
    if loops:
        week = fd.first_week()
        print_table(("route", "name", "pattern", "stops", "length (km)", "distances", "round trip (min)", "trips",
                     "headway by day"),
                    [(r.route_id, r.label, str(r.pattern), str(r.stops), f"{r.length_m / 1000:.1f}", r.method,
                      f"{r.round_trip_s / 60:.0f}", str(r.trips), r.headways) for r in loops],
                    title=f"Loop routes of {feed.name} ({fd.date_range()})",
                    caption=f"headway: median gap between trip starts, each day of the week of "
                            f"{_iso(week[0]) if week else '-'}")
    else:
        hint = "" if all_routes else "; --all says why"
        message = (f"{feed.name}: no loop routes among its {n_routes} routes (no trip ends within "
                   f"{loop_distance:g} m of where it starts{hint})")
        _out.print(message, markup=False, highlight=False, soft_wrap=True)
    if others:
        print_table(("route", "name", "why not a loop"), [(r.route_id, r.label, r.reason) for r in others],
                    title="Routes that are not loops")
    if pairs:
        print_table(("route", "name", "pair", "terminals", "outbound stops/trips", "inbound stops/trips", "stops",
                     "length (km)", "distances", "running (min)"),
                    [(p.route_id, p.label, str(p.pair), p.terminals, f"{p.outbound[0]}/{p.outbound[1]}",
                      f"{p.inbound[0]}/{p.inbound[1]}", str(p.stops), f"{p.length_m / 1000:.1f}", p.method,
                      f"{p.running_s / 60:.0f}") for p in pairs],
                    title=f"Out-and-back routes of {feed.name}: one cycle each (outbound, far-terminal layover, "
                          "inbound)",
                    caption="trips over the whole feed; running: outbound plus inbound median trip time, "
                            "without layovers")
    counts = {k: sum(r.kind == k for r in kinds) for k in ("loop", "out-and-back", "one-way", "irregular")}
    _out.print(f"{len(kinds)} routes: " + ", ".join(f"{n} {k}" for k, n in counts.items()),
               markup=False, highlight=False, soft_wrap=True)
    if all_routes:
        print_table(("route", "name", "kind", "patterns by direction (stops, trips)", "why not a cycle"),
                    [(r.route_id, r.label, r.kind, r.patterns_text(), r.reason) for r in kinds],
                    title="Every route by kind")
    first = loops[0].route_id if loops else pairs[0].route_id if pairs else None
    if first is not None:
        _out.print(f"import one with: safestop gtfs import {feed} --route {first} --out FILE.toml",
                   markup=False, highlight=False)


@gtfs_app.command("import")
def import_(
    feed: FeedArg,
    out: Annotated[Path, typer.Option(help="scenario file to write (TOML): new, or an earlier import and --overwrite; "
                                           "with --all a folder")],
    route: Annotated[str | None, typer.Option(help="route_id, or a route_short_name that names one route")] = None,
    all_routes: Annotated[bool, typer.Option("--all", help="every route that can be a scenario: one file each in "
                                                           "the folder --out, and routes.csv")] = False,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="replace an earlier import in --out")] = False,
    date: Annotated[str | None, typer.Option(help="service date YYYY-MM-DD (default: busiest day of the first week)")]
    = None,
    pattern: Annotated[str | None, typer.Option(help="loop pattern number from `gtfs routes`, or a trip_id")] = None,
    start: Annotated[str | None, typer.Option(help="keep trips leaving at or after HH:MM[:SS]")] = None,
    end: Annotated[str | None, typer.Option(help="keep trips leaving before HH:MM[:SS]")] = None,
    dist_units: Annotated[str, typer.Option(help="unit of shape_dist_traveled: auto, m, km, mi or ft")] = "auto",
    loop_distance: LoopDistance = 50.0,
    zone_half_width: Annotated[float, typer.Option(help="assumed stop-zone half-width delta, metres")] = 7.5,
    demand: Annotated[Path | None, typer.Option(help="ridership CSV: stop_id,hour,boardings[,alightings|"
                                                     "alighting_share] (default: a 60% peak load)")] = None,
) -> None:
    """Write a complete scenario for one loop route of the feed on one service date."""
    from safestop.gtfs.importer import Assumptions, import_route
    from safestop.io import atomic_write_text, check_out_file

    if not zone_half_width > 0:
        raise ConfigError(f"--zone-half-width must be above 0 m, got {zone_half_width:g}")
    if all_routes:
        given = [flag for flag, value in (("--route", route), ("--date", date), ("--pattern", pattern),
                                          ("--start", start), ("--end", end), ("--demand", demand)) if value]
        if given:
            raise ConfigError(f"--all imports every route with its defaults; leave out {', '.join(given)}")
        _import_all(feed, out, overwrite, loop_distance, Assumptions(zone_half_width_m=zone_half_width))
        return
    if route is None:
        raise ConfigError("--route is required (or --all for every route)")
    check_out_file(out, "gtfs import", IMPORT_FIRST_LINE, overwrite=overwrite)
    with _flags():
        result = import_route(feed, route, date=date, pattern=pattern, start=start, end=end, dist_units=dist_units,
                              loop_distance_m=loop_distance,
                              assumptions=Assumptions(zone_half_width_m=zone_half_width), demand=demand)
    text = result.to_toml(FLAGS)
    try:
        atomic_write_text(out, text)
    except OSError as exc:
        raise ConfigError(f"cannot write {out}: {exc.strerror or exc}", field="out") from None
    _out.print(f"wrote {out}: {result.scenario.name}", markup=False, highlight=False, soft_wrap=True)
    for line in result.summary_lines(FLAGS):
        _out.print(f"  {line}", markup=False, highlight=False, soft_wrap=True)
    for line in result.warning_lines(FLAGS):
        _err.print(f"warning: {line}", markup=False, highlight=False, soft_wrap=True)
    _out.print(f"check it with: safestop scenario show {out}", markup=False, highlight=False, soft_wrap=True)


def _import_all(feed: Path, out: Path, overwrite: bool, loop_distance: float, assumptions: object) -> None:
    """``gtfs import --all``: a scenario a route in the folder ``out``, routes.csv, and the summary."""
    from safestop.gtfs.importer import Assumptions, load_feed
    from safestop.gtfs.network import import_network, routes_csv
    from safestop.io import atomic_dir, check_out

    assert isinstance(assumptions, Assumptions)
    check_out(out, "gtfs import --all", overwrite=overwrite)
    with _flags():
        fd = load_feed(feed)
        rows = import_network(fd, loop_distance_m=loop_distance, assumptions=assumptions)
    made = [(r, imp) for r, imp in rows if imp is not None]
    with atomic_dir(out, "gtfs import --all", overwrite=overwrite) as tmp:
        for row, imp in made:
            (tmp / row.file).write_text(imp.to_toml(FLAGS), encoding="utf-8")
        (tmp / "routes.csv").write_text(routes_csv([r for r, _ in rows], FLAGS), encoding="utf-8")
    print_table(("route", "name", "kind", "stops", "trips", "buses", "headway (min)", "loop (km)", "warnings",
                 "left out because"),
                [(r.route_id, r.label_short(), r.kind, str(r.stops or ""), str(r.trips or ""), str(r.buses or ""),
                  "" if not r.headway_s else f"{r.headway_s / 60:.0f}",
                  f"{r.loop_length_m / 1000:.1f}" if r.loop_length_m else "", str(len(r.warnings) or ""),
                  worded(r.left_out, FLAGS)) for r, _ in rows],
                title=f"{feed.name}: {len(made)} of {len(rows)} routes imported")
    _out.print(f"wrote {out}: {len(made)} scenario files and routes.csv (each route's kind, stops, buses, headway, "
               "loop length, warnings, or why it was left out)", markup=False, highlight=False, soft_wrap=True)
    if made:
        _out.print(f"compare them with: safestop compare --scenario {out} --policies baseline,lookahead --runs 3",
                   markup=False, highlight=False, soft_wrap=True)


# the import's fields (FieldError.field) and the flags that set them
FLAGS = {"pattern": "--pattern", "route": "--route", "date": "--date", "start": "--start", "end": "--end",
         "dist_units": "--dist-units", "loop_distance_m": "--loop-distance", "demand": "--demand",
         "zone_half_width_m": "--zone-half-width", "out": "--out", "all": "--all"}


def _flags() -> AbstractContextManager[None]:
    """Word the library's errors that name a setting with the flag that sets it."""
    return worded_with(FLAGS)


def _iso(day: str) -> str:
    return f"{day[:4]}-{day[4:6]}-{day[6:]}"
