"""A whole network: every route of a feed that can become a scenario, and why the others cannot.

:func:`import_network` imports each loop and out-and-back route of a feed with the defaults of
:func:`~safestop.gtfs.importer.import_route` (its busiest day, its main pattern or pattern pair) and
returns one :class:`NetworkRow` a route: its kind, stops, buses, headway, loop length, warnings, or
why it was left out. ``safestop gtfs import FEED --all --out DIR`` writes a scenario file a route
and :func:`routes_csv`'s table (docs/gtfs.md, "A whole network").
"""

from __future__ import annotations

import csv
import io
import re
from collections.abc import Mapping
from dataclasses import dataclass

from safestop.errors import SafestopError, worded
from safestop.gtfs.feed import DEFAULT_LOOP_DISTANCE_M, Feed
from safestop.gtfs.importer import Assumptions, GtfsImport, import_route, route_kinds

__all__ = ["NetworkRow", "import_network", "routes_csv", "scenario_file_name"]

COLUMNS = ("route_id", "name", "kind", "file", "stops", "trips", "buses", "headway_s", "loop_length_m",
           "warnings", "left_out")


@dataclass(frozen=True)
class NetworkRow:
    """One route of the network: what it became, or why it was left out."""

    route_id: str
    name: str
    kind: str
    file: str = ""
    stops: int = 0
    trips: int = 0
    buses: int = 0
    headway_s: float | None = None
    loop_length_m: float = 0.0
    warnings: tuple[str, ...] = ()
    left_out: str = ""

    def label_short(self) -> str:
        """The route's name, cut to 40 characters for a console table."""
        return self.name if len(self.name) <= 40 else self.name[:39] + "…"

    def cells(self, names: Mapping[str, str] | None = None) -> tuple[str, ...]:
        """The row as text, in :data:`COLUMNS` order, each setting its text speaks of named as ``names`` calls it."""
        return (self.route_id, self.name, self.kind, self.file, str(self.stops or ""), str(self.trips or ""),
                str(self.buses or ""), "" if self.headway_s is None else f"{self.headway_s:g}",
                f"{self.loop_length_m:.0f}" if self.loop_length_m else "",
                " | ".join(worded(w, names) for w in self.warnings), worded(self.left_out, names))


def scenario_file_name(route_id: str) -> str:
    """A file name for a route's scenario: its route_id with anything unsafe replaced."""
    return (re.sub(r"[^A-Za-z0-9_.-]+", "_", route_id).strip("._") or "route") + ".toml"


def import_network(feed: Feed, *, loop_distance_m: float = DEFAULT_LOOP_DISTANCE_M,
                   assumptions: Assumptions | None = None) -> list[tuple[NetworkRow, GtfsImport | None]]:
    """Import every loop and out-and-back route of ``feed``; the others (and failed imports) say why."""
    out: list[tuple[NetworkRow, GtfsImport | None]] = []
    names: set[str] = set()
    for kind in route_kinds(feed, loop_distance_m):
        if kind.kind not in ("loop", "out-and-back"):
            out.append((NetworkRow(kind.route_id, kind.label, kind.kind, left_out=kind.reason), None))
            continue
        try:
            imp = import_route(feed, kind.route_id, loop_distance_m=loop_distance_m, assumptions=assumptions)
        except SafestopError as exc:
            out.append((NetworkRow(kind.route_id, kind.label, kind.kind, left_out=exc.remark()), None))
            continue
        name = scenario_file_name(kind.route_id)
        while name in names:  # two route_ids that differ only in unsafe characters
            name = name[:-5] + "_.toml"
        names.add(name)
        sc = imp.scenario
        out.append((NetworkRow(kind.route_id, kind.label, imp.kind, name, sc.n_stops, len(sc.timetable.trips or []),
                               sc.timetable.buses, sc.timetable.headway_s, sc.route.loop_length_m, imp.warnings),
                    imp))
    return out


def routes_csv(rows: list[NetworkRow], names: Mapping[str, str] | None = None) -> str:
    """The network's table as CSV (UTF-8, a header row; :data:`COLUMNS`), settings named as ``names`` calls them."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(COLUMNS)
    writer.writerows(r.cells(names) for r in rows)
    return buf.getvalue()
