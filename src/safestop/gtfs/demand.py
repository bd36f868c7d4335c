"""Demand for an imported route: the load it puts on the buses, the default, and ridership counts.

:func:`load_profile` follows the distribution of the riders on board of one bus round the loop:
it leaves the depot with the riders who gathered there since the previous bus, and at each stop
the alighting draw (capped by the riders on board) gets off and the riders who gathered since the
previous bus get on (capped by the capacity). :func:`default_rate_per_h` solves for the arrival
rate whose expected peak load is a stated share of the capacity (docs/gtfs.md, "Demand").
:func:`read_demand_csv` reads per-stop hourly boardings and alighting shares (or counts) in the
form automatic passenger counts (APC) come in.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.stats import poisson

from safestop.errors import FieldError
from safestop.io import read_input_file
from safestop.model.distributions import CountDistribution
from safestop.model.scenario import MAX_RATE_PER_H

__all__ = [
    "DEFAULT_PEAK_LOAD_SHARE",
    "FULL_PROBABILITY",
    "DemandTable",
    "LoadProfile",
    "default_rate_per_h",
    "load_profile",
    "read_demand_csv",
    "shares_from_counts",
]

DEFAULT_PEAK_LOAD_SHARE = 0.6
"""The default demand loads the bus at its busiest stop to this share of its capacity, on average."""
FULL_PROBABILITY = 0.05
"""A bus that leaves its busiest stop full more often than this is said to fill (an import warning)."""

AlightingAt = Callable[[int, int], CountDistribution]
"""The alighting draw at a stop for the riders on board: ``AlightingConfig.distribution_at``."""


@dataclass(frozen=True)
class LoadProfile:
    """Riders on board as a bus leaves each stop: their mean, and the chance it leaves full."""

    mean: np.ndarray
    full_probability: np.ndarray
    capacity: int
    left_behind: np.ndarray | None = None
    """Mean riders the bus leaves behind at each stop (it was full): the queue the next bus finds on top."""

    @property
    def peak_stop(self) -> int:
        """The stop the bus leaves with most riders on average."""
        return int(np.argmax(self.mean))

    @property
    def peak_mean(self) -> float:
        """Mean riders on board leaving the busiest stop."""
        return float(self.mean[self.peak_stop])

    @property
    def peak_full_probability(self) -> float:
        """Chance the bus leaves its busiest stop full (the largest over the stops)."""
        return float(self.full_probability.max())


def _board(state: np.ndarray, mean: float, capacity: int) -> np.ndarray:
    """The load's pmf after a Poisson(mean) queue boards, capped at the capacity (the rest stay behind)."""
    if mean <= 0:
        return state
    out = np.convolve(state, poisson.pmf(np.arange(capacity + 1), mean))[:capacity + 1]
    out[capacity] += 1.0 - out.sum()
    return out


def _alighting_matrix(stop: int, alighting_at: AlightingAt, capacity: int) -> np.ndarray:
    """``T[n, n']``: from n on board, the chance of n' after the alighting draw (capped by n) gets off."""
    size = capacity + 1
    out = np.zeros((size, size))
    for n in range(size):
        dist = alighting_at(stop, n)
        for value, p in zip(dist.values.tolist(), dist.probs.tolist(), strict=True):
            out[n, n - min(value, n)] += p
    return out


def load_profile(boardings: Sequence[float], alighting_at: AlightingAt, capacity: int,
                 cache: dict[int, np.ndarray] | None = None) -> LoadProfile:
    """The load of one bus leaving each stop, riders gathering at stop m being Poisson(``boardings[m]``).

    ``boardings[m]`` is the mean number waiting at stop m when the bus comes: the arrival rate times
    the time since the previous bus. Stop 0 is the depot, where everyone alights before the trip.
    The bus is taken to find every queue as its predecessor left it, empty (no one left behind).
    ``cache`` keeps the alighting matrices between calls with the same ``alighting_at``.
    """
    size = capacity + 1
    cache = {} if cache is None else cache
    state = np.eye(1, size)[0]
    loads = np.arange(size)
    means, full, left = [], [], []
    for m, b in enumerate(boardings):
        if m:
            if m not in cache:
                cache[m] = _alighting_matrix(m, alighting_at, capacity)
            state = state @ cache[m]
        before = float(state @ loads)
        state = _board(state, float(b), capacity)
        means.append(float(state @ loads))
        full.append(float(state[capacity]))
        left.append(max(float(b) - (means[-1] - before), 0.0))
    return LoadProfile(np.array(means), np.array(full), capacity, np.array(left))


def default_rate_per_h(n_stops: int, headway_s: float, alighting_at: AlightingAt, capacity: int,
                       peak_share: float = DEFAULT_PEAK_LOAD_SHARE) -> tuple[float, LoadProfile]:
    """The arrival rate a stop (the same at every stop) whose expected peak load is ``peak_share * capacity``.

    Solved by bisection on the riders gathering at a stop per headway (the expected peak load grows
    with it); returns the rate an hour and the load profile it gives.
    """
    target = peak_share * capacity

    cache: dict[int, np.ndarray] = {}

    def peak(per_headway: float) -> float:
        return load_profile([per_headway] * n_stops, alighting_at, capacity, cache).peak_mean

    lo, hi = 0.0, float(capacity)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if peak(mid) < target else (lo, mid)
    per_headway = 0.5 * (lo + hi)
    return per_headway * 3600.0 / headway_s, load_profile([per_headway] * n_stops, alighting_at, capacity, cache)


# --- ridership counts ---------------------------------------------------------------------------
@dataclass(frozen=True)
class DemandTable:
    """Per-stop hourly boarding rates and alighting shares read from a CSV, keyed by GTFS stop_id."""

    source: str
    first_hour: int
    rates_per_h: dict[str, list[float]]
    """stop_id: riders boarding an hour, hour ``first_hour`` first."""
    alighting_share: dict[str, float] | None
    alightings: dict[str, float] | None
    """stop_id: riders counted alighting over the whole table (shares are derived from them)."""
    missing: tuple[tuple[str, int], ...] = ()
    """(stop_id, hour) of every hour between the table's first and last without a row for that stop (rate 0)."""

    @property
    def hours(self) -> int:
        """Number of hours (columns) the table covers."""
        return len(next(iter(self.rates_per_h.values())))


_COLUMNS = ("stop_id", "hour", "boardings")


def read_demand_csv(path: Path | str) -> DemandTable:
    """Read ``stop_id,hour,boardings[,alightings|,alighting_share]`` rows (see docs/gtfs.md).

    ``hour`` is the clock hour of the service day (7 is 07:00 to 08:00; 24 and later are after
    midnight, as in GTFS), ``boardings`` the riders counted boarding at the stop in that hour (a
    rate an hour), ``alightings`` the riders counted alighting there, or ``alighting_share`` the
    share of the riders on board who alight there (one value a stop). Every problem raises
    a :class:`~safestop.errors.FieldError` about ``demand`` naming the file, the row and the column.
    """
    src = Path(path)
    name = src.name
    if not src.exists() and not src.is_symlink():
        raise _refused(f"{name}: no such file")

    def refused(message: str) -> FieldError:  # read_input_file's one line, the file named as everywhere here
        return _refused(f"{name}{message.removeprefix(str(src))}")

    # a FIFO or a device is refused before it is opened (reading a FIFO waits for ever), as scenario files are
    text = read_input_file(src, refused)
    reader = csv.DictReader(io.StringIO(text))
    header = [c.strip() for c in reader.fieldnames or []]
    reader.fieldnames = header
    missing = [c for c in _COLUMNS if c not in header]
    if missing:
        raise _refused(f"{name}: no column {', '.join(missing)} (it has {', '.join(header) or 'no header'}; "
                          f"needs {', '.join(_COLUMNS)} and optionally alightings or alighting_share)")
    if "alightings" in header and "alighting_share" in header:
        raise _refused(f"{name}: give alightings or alighting_share, not both")
    unknown = [c for c in header if c not in (*_COLUMNS, "alightings", "alighting_share")]
    if unknown:
        raise _refused(f"{name}: unknown column {unknown[0]!r} (columns: {', '.join(_COLUMNS)}, "
                          "alightings or alighting_share)")
    cells: dict[tuple[str, int], float] = {}
    shares: dict[str, float] = {}
    offs: dict[str, float] = {}
    for row_no, row in enumerate(reader, start=2):  # row 1 is the header
        if None in row:
            raise _refused(f"{name} row {row_no}: more fields than the header's {len(header)}")
        where = f"{name} row {row_no}"
        stop = (row.get("stop_id") or "").strip()
        if not stop:
            raise _refused(f"{where}: `stop_id` is empty")
        hour_text = (row.get("hour") or "").strip()
        if not hour_text.isdigit() or int(hour_text) > 47:
            raise _refused(f"{where}: `hour` must be a whole clock hour 0 to 47, got {hour_text!r}")
        hour = int(hour_text)
        if (stop, hour) in cells:
            raise _refused(f"{where}: stop {stop!r} hour {hour} is given twice")
        cells[stop, hour] = _number(row.get("boardings"), f"{where}: `boardings`")
        if cells[stop, hour] > MAX_RATE_PER_H:
            raise _refused(f"{where}: `boardings` must be at most {MAX_RATE_PER_H:g} riders in the hour (the "
                              f"bound of a stop's rate, demand.rate_per_h), got {cells[stop, hour]:g}")
        if "alightings" in header:
            offs[stop] = offs.get(stop, 0.0) + _number(row.get("alightings"), f"{where}: `alightings`")
        if "alighting_share" in header:
            share = _number(row.get("alighting_share"), f"{where}: `alighting_share`")
            if share > 1:
                raise _refused(f"{where}: `alighting_share` must be a share from 0 to 1, got {share:g}")
            if stop in shares and shares[stop] != share:
                raise _refused(f"{where}: `alighting_share` of stop {stop!r} must be the same in every hour, "
                                  f"got {share:g} and {shares[stop]:g}")
            shares[stop] = share
    if not cells:
        raise _refused(f"{name}: no rows")
    first, last = min(h for _, h in cells), max(h for _, h in cells)
    stops = list(dict.fromkeys(s for s, _ in cells))
    rates = {s: [cells.get((s, h), 0.0) for h in range(first, last + 1)] for s in stops}
    holes = tuple((s, h) for s in stops for h in range(first, last + 1) if (s, h) not in cells)
    return DemandTable(str(src.name), first, rates, shares if "alighting_share" in header else None,
                       offs if "alightings" in header else None, holes)


def _refused(reason: str) -> FieldError:
    """A problem of the ridership file: an error about the setting ``demand`` (the command line's flag)."""
    return FieldError("demand", reason)


def _number(text: str | None, where: str) -> float:
    value = (text or "").strip()
    try:
        number = float(value)
    except ValueError:
        raise _refused(f"{where} must be a number >= 0, got {value!r}") from None
    if not (number >= 0 and math.isfinite(number)):
        raise _refused(f"{where} must be a number >= 0, got {value!r}")
    return number


def shares_from_counts(boardings: Sequence[float], alightings: Sequence[float], names: Sequence[str],
                       source: str) -> list[float]:
    """Alighting shares from whole-day counts: riders alighting at a stop over the riders on board arriving there.

    The riders on board arriving at stop m are those who boarded at stops 0..m-1 less those who
    alighted at stops 1..m-1 (everyone alights at the depot). Counts that alight more riders than
    are on board cannot be shares: a one-line error names the stop.
    """
    shares = [1.0]
    onboard = boardings[0]
    for m in range(1, len(boardings)):
        off = alightings[m]
        if off > onboard * (1 + 1e-9) + 1e-9:
            raise _refused(f"{source}: `alightings` at {names[m]} ({off:g}) exceed the riders on board "
                              f"arriving there ({onboard:g}: boardings before it less alightings)")
        shares.append(min(off / onboard, 1.0) if onboard > 0 else 0.0)
        onboard += boardings[m] - off
    return shares
