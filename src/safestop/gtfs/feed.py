"""Read a GTFS feed with gtfs-kit and find its loop routes, their stop patterns and trips.

gtfs-kit does the parsing (and expands ``frequencies.txt`` into trips); this module checks that the
feed has what a scenario needs and turns one route into :class:`Pattern` objects: the distinct
stop sequences of its trips, each with the trips that follow it. A trip is a *loop* when it ends
at the stop where it started, or at a stop within ``loop_distance_m`` of it.

gtfs-kit is an optional dependency (``pip install safestop[gtfs]``), imported only when a feed is
read.
"""

from __future__ import annotations

import datetime as dt
import tempfile
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from safestop.errors import ConfigError, FieldError, ScenarioError
from safestop.gtfs.geometry import great_circle_m

__all__ = [
    "DEFAULT_LOOP_DISTANCE_M",
    "REQUIRED_FILES",
    "Feed",
    "GtfsError",
    "Pattern",
    "TripTimes",
    "format_clock",
    "load_feed",
    "parse_date",
]

REQUIRED_FILES = ("routes.txt", "trips.txt", "stop_times.txt", "stops.txt")
"""Files a feed must have (and ``calendar.txt`` or ``calendar_dates.txt``)."""

DEFAULT_LOOP_DISTANCE_M = 50.0
"""A trip whose last stop lies within this distance of its first is a loop."""

_REQUIRED_COLUMNS = {
    "routes": ("route_id",),
    "trips": ("route_id", "service_id", "trip_id"),
    "stop_times": ("trip_id", "arrival_time", "departure_time", "stop_id", "stop_sequence"),
    "stops": ("stop_id", "stop_lat", "stop_lon"),
}
_TIME = r"^\s*(\d{1,3}):([0-5]\d):([0-5]\d)\s*$"
_WEEKDAYS = ("Mon", "Tue", "Wed", "Thu", "Fri", "Sat", "Sun")

NDArrayF = NDArray[np.float64]


class GtfsError(ScenarioError):
    """A feed is missing, unreadable, or lacks what a scenario needs."""


def _gtfs_kit() -> ModuleType:
    try:
        import gtfs_kit
    except ImportError:
        raise ConfigError("reading GTFS feeds needs gtfs-kit: pip install safestop[gtfs]") from None
    module: ModuleType = gtfs_kit
    return module


def parse_date(text: str | None, field: str = "date") -> str | None:
    """``YYYY-MM-DD`` (or ``YYYYMMDD``) as GTFS's ``YYYYMMDD``; None stays None (an error names ``field``)."""
    if text is None:
        return None
    try:
        return dt.date.fromisoformat(text.strip()).strftime("%Y%m%d")
    except ValueError:
        raise FieldError(field, f"must be a date YYYY-MM-DD, got {text!r}") from None


def _iso(date: str) -> str:
    return f"{date[:4]}-{date[4:6]}-{date[6:]}"


def format_clock(seconds: int) -> str:
    """Seconds after midnight as GTFS's ``HH:MM:SS`` (hours may pass 24)."""
    return f"{seconds // 3600:02d}:{seconds % 3600 // 60:02d}:{seconds % 60:02d}"


def _seconds(values: pd.Series, what: str, trip_ids: pd.Series) -> NDArrayF:
    """GTFS times (``H:MM:SS``, hours past 24 allowed) as float seconds, NaN where blank."""
    text = values.astype("string")
    parts = text.str.extract(_TIME)
    blank = text.isna() | (text.str.strip() == "")
    bad = parts[0].isna() & ~blank
    if bad.any():
        i = int(np.flatnonzero(bad.to_numpy())[0])
        raise GtfsError(f"stop_times.txt: {what} {text.iloc[i]!r} of trip {trip_ids.iloc[i]} is not a time HH:MM:SS")
    num = parts.astype(float)
    seconds: NDArrayF = (num[0] * 3600 + num[1] * 60 + num[2]).to_numpy(dtype=float)
    return seconds


@dataclass(frozen=True)
class TripTimes:
    """One trip of a pattern: its ids and its times (seconds after midnight of its service day)."""

    trip_id: str
    service_id: str
    block_id: str | None
    shape_id: str | None
    arrival_s: NDArrayF
    departure_s: NDArrayF
    dist_traveled: NDArrayF | None
    stop_sequence: tuple[str, ...] = ()
    """stop_times.txt's stop_sequence of each stop time, for messages that name a stop time."""
    template_id: str = ""
    """For a trip expanded from frequencies.txt, the trip_id of its template trip."""
    timepoint: NDArrayF | None = None
    """stop_times.txt's timepoint of each stop time (1 exact, 0 approximate, NaN blank), None without the column."""
    direction_id: str = ""
    """trips.txt's direction_id, or empty."""
    parts: tuple[TripTimes, ...] = ()
    """For a cycle of an out-and-back route, its outbound and inbound trips (safestop.gtfs.cycles)."""

    @property
    def start_s(self) -> float:
        """First departure."""
        return float(self.departure_s[0])

    @property
    def end_s(self) -> float:
        """Arrival at the last stop."""
        return float(self.arrival_s[-1])


@dataclass
class Pattern:
    """A distinct stop sequence of a route and the trips that follow it.

    ``stop_ids`` is the whole sequence of the stop times (the last one closes the loop);
    ``served`` marks the stops where passengers may board or alight (GTFS pickup and drop-off
    not both ``1``). ``number`` ranks the route's loop patterns, 1 the one with the most trips.
    """

    route_id: str
    stop_ids: tuple[str, ...]
    served: tuple[bool, ...]
    trips: list[TripTimes] = field(default_factory=list)
    number: int = 0
    loop: bool = False
    closing_m: float = 0.0
    reason: str = ""


class Feed:
    """A GTFS feed read by gtfs-kit, with the questions the importer asks of it."""

    def __init__(self, source: Path, kit_feed: Any, notes: list[str], templates: set[str] | None = None,
                 valid_from: str = "", valid_until: str = "") -> None:
        self.source = source
        self.kit = kit_feed
        self.notes = notes
        self.templates = templates or set()
        """trip_ids of frequencies.txt's template trips (expanded as ``<trip_id>-freq-<n>``)."""
        self.valid_from, self.valid_until = valid_from, valid_until
        """feed_info.txt's feed_start_date and feed_end_date (YYYYMMDD), or empty."""
        self._undefined_noted: set[str] = set()
        self.routes: pd.DataFrame = kit_feed.routes
        self.trips: pd.DataFrame = kit_feed.trips
        self.stops: pd.DataFrame = kit_feed.stops.set_index("stop_id")
        self._by_route: dict[str, list[Pattern]] = {}
        self._st: tuple[dict[str, np.ndarray], dict[str, tuple[int, int]]] | None = None
        self._coords: dict[str, tuple[float, float]] | None = None

    # --- routes ------------------------------------------------------------------------------
    def route_label(self, route_id: str) -> str:
        """``112 "Yorkeys Knob - Smithfield via JCU"`` for a route id."""
        row = self.routes.set_index("route_id").loc[route_id]
        short = _text(row.get("route_short_name")) or route_id
        long_name = _text(row.get("route_long_name"))
        return f'{short} "{long_name}"' if long_name else short

    def agency_name(self) -> str:
        """Return the name of the feed's first agency, or empty."""
        agency = getattr(self.kit, "agency", None)
        if agency is None or agency.empty or "agency_name" not in agency:
            return ""
        return _text(agency["agency_name"].iloc[0])

    def resolve_route(self, route: str) -> str:
        """Find the route_id given a route_id or an unambiguous route_short_name."""
        ids = self.routes["route_id"].astype(str)
        if (ids == route).any():
            return route
        if "route_short_name" in self.routes:
            names = self.routes["route_short_name"].astype("string").str.strip()
            match = self.routes[(names == route).fillna(False).astype(bool)]
            if len(match) == 1:
                return str(match["route_id"].iloc[0])
            if len(match) > 1:
                options = ", ".join(match["route_id"].astype(str))
                raise GtfsError(f": {route!r} names {len(match)} routes ({options}); give a route_id", field="route")
        raise GtfsError(f": no route {route!r} in {self.source.name} ({len(ids)} routes; see `safestop gtfs routes "
                        "{all}`)", field="route", mentions=("all",))

    def patterns(self, route_id: str, loop_distance_m: float = DEFAULT_LOOP_DISTANCE_M) -> list[Pattern]:
        """List the route's stop patterns: loops first, ranked by number of trips, then the others."""
        key = f"{route_id}@{loop_distance_m}"
        if key not in self._by_route:
            self._by_route[key] = self._patterns(route_id, loop_distance_m)
        return self._by_route[key]

    def _patterns(self, route_id: str, loop_distance_m: float) -> list[Pattern]:
        trips = self.trips[self.trips["route_id"].astype(str) == route_id]
        cols, bounds = self._stop_times()
        groups: dict[tuple[str, ...], Pattern] = {}
        dropped: dict[str, list[str]] = {}
        for row in trips.itertuples(index=False):
            trip_id = str(row.trip_id)
            if trip_id not in bounds:
                continue  # a trip without stop times does not run
            a, b = bounds[trip_id]
            stops = tuple(cols["stop_id"][a:b])
            undefined = [x for x in stops if x not in self.stops.index]
            if undefined:
                # A trip through a stop the feed does not define cannot be placed: both `gtfs routes` and
                # `gtfs import` leave it out, and say so.
                dropped.setdefault(undefined[0], []).append(trip_id)
                continue
            served = tuple(bool(x) for x in cols["served"][a:b])
            trip = TripTimes(
                trip_id=trip_id,
                service_id=str(row.service_id),
                block_id=_text(getattr(row, "block_id", None)) or None,
                shape_id=_text(getattr(row, "shape_id", None)) or None,
                arrival_s=cols["arrival_s"][a:b],
                departure_s=cols["departure_s"][a:b],
                dist_traveled=cols["shape_dist_traveled"][a:b] if "shape_dist_traveled" in cols else None,
                stop_sequence=tuple(cols["stop_sequence"][a:b]),
                template_id=self._template_of(trip_id),
                timepoint=cols["timepoint"][a:b] if "timepoint" in cols else None,
                direction_id=_text(getattr(row, "direction_id", None)),
            )
            pat = groups.setdefault(stops, Pattern(route_id, stops, served))
            pat.trips.append(trip)
        n_dropped = sum(map(len, dropped.values()))
        if n_dropped and route_id not in self._undefined_noted:
            self._undefined_noted.add(route_id)
            stop, trips_ = next(iter(dropped.items()))
            self.notes.append(f"route {self.route_label(route_id)}: {n_dropped} trip(s) left out, their stop_times.txt "
                              f"names stop_ids that stops.txt does not define (e.g. {stop!r} in trip {trips_[0]})")
        for pat in groups.values():
            pat.trips.sort(key=lambda t: (t.start_s if not np.isnan(t.start_s) else np.inf, t.trip_id))
            self._classify(pat, loop_distance_m)
        ordered = sorted(groups.values(), key=lambda p: (not p.loop, -len(p.trips), _first_start(p), p.stop_ids))
        for i, pat in enumerate(p for p in ordered if p.loop):
            pat.number = i + 1
        return ordered

    def _classify(self, pat: Pattern, loop_distance_m: float) -> None:
        first, last = pat.stop_ids[0], pat.stop_ids[-1]
        if len(pat.stop_ids) < 3:
            pat.reason = f"its trips have only {len(pat.stop_ids)} stops"
            return
        if first == last:
            pat.loop = True
            return
        lat, lon = self.stop_coordinates([first, last])
        gap = float(great_circle_m(lat[:1], lon[:1], lat[1:], lon[1:])[0])
        if gap <= loop_distance_m:
            pat.loop, pat.closing_m = True, gap
            return
        pat.reason = (f"its trips run from {self.stop_name(first)} to {self.stop_name(last)}, "
                      f"{_distance(gap)} apart (a loop ends within {loop_distance_m:g} m of its start)")

    def _stop_times(self) -> tuple[dict[str, np.ndarray], dict[str, tuple[int, int]]]:
        """Stop times as column arrays sorted by trip and sequence, and each trip's row range."""
        if self._st is None:
            st = self.kit.stop_times.sort_values(["trip_id", "stop_sequence"], kind="stable")
            no_service = np.zeros(len(st), dtype=bool)
            if "pickup_type" in st and "drop_off_type" in st:
                pickup = pd.to_numeric(st["pickup_type"], errors="coerce").to_numpy(float, na_value=np.nan)
                drop = pd.to_numeric(st["drop_off_type"], errors="coerce").to_numpy(float, na_value=np.nan)
                no_service = (pickup == 1) & (drop == 1)
            arrival = _seconds(st["arrival_time"], "arrival_time", st["trip_id"])
            departure = _seconds(st["departure_time"], "departure_time", st["trip_id"])
            # A stop with only one of its two times has the same time for both.
            arrival = np.where(np.isnan(arrival), departure, arrival)
            departure = np.where(np.isnan(departure), arrival, departure)
            cols: dict[str, np.ndarray] = {
                "stop_id": st["stop_id"].astype(str).to_numpy(dtype=object),
                "served": ~no_service,
                "arrival_s": arrival,
                "departure_s": departure,
                "stop_sequence": st["stop_sequence"].astype(str).to_numpy(dtype=object),
            }
            if "timepoint" in st:
                cols["timepoint"] = pd.to_numeric(st["timepoint"], errors="coerce").to_numpy(float, na_value=np.nan)
            if "shape_dist_traveled" in st:
                sdt = pd.to_numeric(st["shape_dist_traveled"], errors="coerce")
                cols["shape_dist_traveled"] = sdt.to_numpy(float, na_value=np.nan)
            trip_ids = st["trip_id"].astype(str).to_numpy(dtype=object)
            change = np.flatnonzero(trip_ids[1:] != trip_ids[:-1]) + 1
            starts = np.concatenate(([0], change)) if len(trip_ids) else np.array([], dtype=int)
            ends = np.concatenate((change, [len(trip_ids)])) if len(trip_ids) else np.array([], dtype=int)
            bounds = {str(trip_ids[a]): (int(a), int(b)) for a, b in zip(starts, ends, strict=True)}
            self._st = (cols, bounds)
        return self._st

    def block_sequences(self, blocks: set[str], active: set[str]) -> dict[str, list[tuple[float, float, str, str]]]:
        """Each block's trips on the service day, every route: (start, end, route_id, trip_id) by start."""
        if "block_id" not in self.trips:
            return {}
        cols, bounds = self._stop_times()
        trips = self.trips[self.trips["block_id"].astype("string").str.strip().isin(blocks)
                           & self.trips["service_id"].astype(str).isin(active)]
        out: dict[str, list[tuple[float, float, str, str]]] = {}
        for row in trips.itertuples(index=False):
            trip_id = str(row.trip_id)
            if trip_id not in bounds:
                continue
            a, b = bounds[trip_id]
            out.setdefault(_text(row.block_id), []).append(
                (float(cols["departure_s"][a]), float(cols["arrival_s"][b - 1]), str(row.route_id), trip_id))
        for seq in out.values():
            seq.sort()
        return out

    def _template_of(self, trip_id: str) -> str:
        if not self.templates or "-freq-" not in trip_id:
            return ""
        base = trip_id.rsplit("-freq-", 1)[0]
        return base if base in self.templates else ""

    # --- stops and shapes --------------------------------------------------------------------
    def stop_coordinates(self, stop_ids: list[str] | tuple[str, ...]) -> tuple[NDArrayF, NDArrayF]:
        """Latitudes and longitudes of the stops, in order."""
        if self._coords is None:
            lat = pd.to_numeric(self.stops["stop_lat"], errors="coerce").to_numpy(float, na_value=np.nan)
            lon = pd.to_numeric(self.stops["stop_lon"], errors="coerce").to_numpy(float, na_value=np.nan)
            self._coords = dict(zip(self.stops.index.astype(str), zip(lat, lon, strict=True), strict=True))
        out = np.empty((len(stop_ids), 2))
        for k, stop in enumerate(stop_ids):
            if stop not in self._coords:
                raise GtfsError(f"stops.txt: stop {stop!r} used by stop_times.txt is not defined")
            out[k] = self._coords[stop]
            if np.isnan(out[k]).any():
                raise GtfsError(f"stops.txt: stop {stop!r} has no valid stop_lat/stop_lon")
        return out[:, 0], out[:, 1]

    def stop_name(self, stop_id: str) -> str:
        """Return the stop's name (its id if it has none)."""
        if "stop_name" in self.stops and stop_id in self.stops.index:
            return _text(self.stops.at[stop_id, "stop_name"]) or stop_id
        return stop_id

    def shape_points(self, shape_id: str | None) -> tuple[NDArrayF, NDArrayF] | None:
        """Return the shape's points in sequence, or None if the feed does not have it."""
        shapes = getattr(self.kit, "shapes", None)
        if shape_id is None or shapes is None or shapes.empty:
            return None
        pts = shapes[shapes["shape_id"].astype(str) == shape_id].sort_values("shape_pt_sequence")
        if len(pts) < 2:
            return None
        return pts["shape_pt_lat"].to_numpy(float), pts["shape_pt_lon"].to_numpy(float)

    # --- service -----------------------------------------------------------------------------
    def dates(self) -> list[str]:
        """Every date (YYYYMMDD) the feed's calendars cover."""
        return list(_gtfs_kit().get_dates(self.kit))

    def services_on(self, date: str) -> set[str]:
        """Service ids active on ``date`` (YYYYMMDD)."""
        return {str(s) for s in _gtfs_kit().get_active_services(self.kit, date)}

    def valid(self, date: str) -> bool:
        """Whether ``date`` lies in feed_info.txt's validity window (True without one)."""
        return (not self.valid_from or date >= self.valid_from) and (not self.valid_until or date <= self.valid_until)

    def window(self) -> str:
        """feed_info.txt's validity window as text."""
        return f"{_iso(self.valid_from) if self.valid_from else '...'} to " \
               f"{_iso(self.valid_until) if self.valid_until else '...'}"

    def first_week(self) -> list[str]:
        """Return the first Monday-to-Sunday week of the feed (or its first seven days).

        With a feed_info.txt validity window, the first such week inside it: a default date is a day
        the publisher says the feed is good for.
        """
        if self.valid_from or self.valid_until:
            inside = [d for d in self.dates() if self.valid(d)]
            for k, day in enumerate(inside):
                if dt.date(int(day[:4]), int(day[4:6]), int(day[6:])).weekday() == 0 and len(inside) >= k + 7:
                    return inside[k:k + 7]
            return inside[:7]
        week = list(_gtfs_kit().get_first_week(self.kit))
        return week if week else self.dates()[:7]

    def date_range(self) -> str:
        """``2014-05-26 to 2014-12-28``, or a note that the feed has no calendar."""
        dates = self.dates()
        return f"{_iso(dates[0])} to {_iso(dates[-1])}" if dates else "no dates (empty calendar)"

    def headways_by_day(self, route_id: str, loop_distance_m: float = DEFAULT_LOOP_DISTANCE_M) -> str:
        """Median headway of the route's loop trips on each day of :meth:`first_week`, e.g. ``Mon-Sat 60 min``."""
        loops = [t for p in self.patterns(route_id, loop_distance_m) if p.loop for t in p.trips]
        week = self.first_week()
        cells: list[tuple[str, str]] = []
        for date in week:
            active = self.services_on(date)
            starts = sorted(t.start_s for t in loops if t.service_id in active)
            day = _WEEKDAYS[dt.date(int(date[:4]), int(date[4:6]), int(date[6:])).weekday()]
            if not starts:
                cells.append((day, "-"))
            elif len(starts) == 1:
                cells.append((day, "1 trip"))
            else:
                cells.append((day, f"{np.median(np.diff(starts)) / 60:.0f} min"))
        merged: list[tuple[str, str, str]] = []
        for day, value in cells:
            if merged and merged[-1][2] == value:
                merged[-1] = (merged[-1][0], day, value)
            else:
                merged.append((day, day, value))
        return ", ".join(f"{a}{'' if a == b else '-' + b} {v}" for a, b, v in merged) if merged else "no dates"


def load_feed(path: Path | str) -> Feed:
    """Open a GTFS zip (or folder), check it, and read it with gtfs-kit.

    Files that are not UTF-8 (GTFS requires it, some feeds use Windows-1252 or Latin-1) are
    re-read in that encoding, with a note. ``frequencies.txt`` is expanded into trips.
    """
    kit = _gtfs_kit()
    src = Path(path)
    if not src.exists():
        raise GtfsError(f"{src}: no such file")
    notes: list[str] = []
    with tempfile.TemporaryDirectory(prefix="safestop-gtfs-") as tmp:
        texts = _read_members(src)
        names = set(texts)
        missing = [f for f in REQUIRED_FILES if f not in names]
        if "calendar.txt" not in names and "calendar_dates.txt" not in names:
            missing.append("calendar.txt or calendar_dates.txt")
        if missing:
            raise GtfsError(f"{src.name}: not a complete GTFS feed, missing {', '.join(missing)}")
        if "frequencies.txt" in texts:
            # Checked before gtfs-kit reads it: gtfs-kit skips rows with a headway of 0 without a word, and
            # fails on one that is not a whole number with a message that does not name the file.
            _check_frequencies(src.name, _decode(texts["frequencies.txt"])[0])
        for name, data in texts.items():
            text, encoding = _decode(data)
            if encoding != "utf-8":
                notes.append(f"{name} is not UTF-8; read as {encoding}")
            Path(tmp, name).write_text(text, encoding="utf-8")
        try:
            feed = kit.read_feed(Path(tmp), dist_units="m")
        except Exception as exc:  # gtfs-kit and pandas raise many kinds; all mean a broken file
            raise GtfsError(f"{src.name}: gtfs-kit cannot read the feed: {_one_line(exc)}") from None
    for table, columns in _REQUIRED_COLUMNS.items():
        df = getattr(feed, table, None)
        if df is None or df.empty:
            raise GtfsError(f"{src.name}: {table}.txt is empty")
        absent = [c for c in columns if c not in df.columns]
        if absent:
            raise GtfsError(f"{src.name}: {table}.txt has no column {', '.join(absent)}")
    freq = getattr(feed, "frequencies", None)
    templates: set[str] = set()
    if freq is not None and not freq.empty:
        templates = set(freq["trip_id"].astype(str))
        try:
            feed = kit.expand_frequencies(feed)
        except Exception as exc:  # a broken frequencies.txt
            raise GtfsError(f"{src.name}: frequencies.txt cannot be expanded: {_one_line(exc)}") from None
        notes.append(f"frequencies.txt: {len(freq)} rows expanded into trips")
    valid_from, valid_until = _validity(src.name, feed)
    return Feed(src, feed, notes, templates, valid_from, valid_until)


def _check_frequencies(name: str, text: str) -> None:
    """Refuse frequencies.txt rows gtfs-kit would skip silently: a headway that is not a whole number above 0."""
    import io

    try:
        freq = pd.read_csv(io.StringIO(text), dtype=str, skipinitialspace=True)
    except (ValueError, pd.errors.ParserError) as exc:
        raise GtfsError(f"{name}: frequencies.txt cannot be read: {_one_line(exc)}") from None
    freq.columns = [str(c).strip() for c in freq.columns]
    if freq.empty:
        return
    for column in ("trip_id", "start_time", "end_time", "headway_secs"):
        if column not in freq:
            raise GtfsError(f"{name}: frequencies.txt has no column {column}")
    heads = pd.to_numeric(freq["headway_secs"], errors="coerce").to_numpy(float, na_value=np.nan)
    for i, h in enumerate(heads):
        if not (h > 0 and float(h).is_integer()):
            raise GtfsError(f"{name}: frequencies.txt row {i + 2} (trip {freq['trip_id'].iloc[i]}): headway_secs must "
                            f"be a whole number of seconds above 0, got {freq['headway_secs'].iloc[i]!r}")
    starts = _seconds(freq["start_time"], "start_time", freq["trip_id"])
    ends = _seconds(freq["end_time"], "end_time", freq["trip_id"])
    for i, (a, b) in enumerate(zip(starts, ends, strict=True)):
        if not a < b:
            raise GtfsError(f"{name}: frequencies.txt row {i + 2} (trip {freq['trip_id'].iloc[i]}): end_time must be "
                            f"after start_time, got {freq['start_time'].iloc[i]} to {freq['end_time'].iloc[i]}")


def _validity(name: str, feed: Any) -> tuple[str, str]:
    """feed_info.txt's feed_start_date and feed_end_date (YYYYMMDD, or empty when not given)."""
    info = getattr(feed, "feed_info", None)
    if info is None or info.empty:
        return "", ""
    out = []
    for column in ("feed_start_date", "feed_end_date"):
        value = _text(info[column].iloc[0]) if column in info else ""
        if value and not (len(value) == 8 and value.isdigit()):
            raise GtfsError(f"{name}: feed_info.txt {column} must be a date YYYYMMDD, got {value!r}")
        out.append(value)
    return out[0], out[1]


def _read_members(src: Path) -> dict[str, bytes]:
    """Read the ``.txt`` files of a feed zip or folder, by base name."""
    if src.is_dir():
        return {p.name: p.read_bytes() for p in sorted(src.glob("*.txt"))}
    try:
        with zipfile.ZipFile(src) as zf:
            out: dict[str, bytes] = {}
            for info in zf.infolist():
                name = Path(info.filename).name
                if name.endswith(".txt") and not info.is_dir() and name not in out:
                    out[name] = zf.read(info)
            return out
    except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, OSError, ValueError, zlib.error,
            NotImplementedError) as exc:
        # zlib.error: a member's compressed data is corrupt; NotImplementedError: an unknown compression.
        raise GtfsError(f"{src.name}: not a readable zip archive ({_one_line(exc)})") from None


def _decode(data: bytes) -> tuple[str, str]:
    try:
        return data.decode("utf-8-sig"), "utf-8"
    except UnicodeDecodeError:
        pass
    try:
        return data.decode("cp1252"), "Windows-1252"
    except UnicodeDecodeError:
        return data.decode("latin-1"), "Latin-1"


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text[:200]


def _text(value: object) -> str:
    if value is None or (isinstance(value, float) and np.isnan(value)) or value is pd.NA:
        return ""
    return str(value).strip()


def _distance(m: float) -> str:
    return f"{m / 1000:.1f} km" if m >= 1000 else f"{m:.0f} m"


def _first_start(pat: Pattern) -> float:
    starts = [t.start_s for t in pat.trips if not np.isnan(t.start_s)]
    return min(starts) if starts else np.inf
