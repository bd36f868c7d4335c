"""The scenario: route, buses, timetable, passengers and cost weights, validated on construction.

A scenario is a pydantic model, read from and written to TOML. Unknown keys are errors. The
paper's scenario is built in as ``bellaire``; see :mod:`safestop.model.builtin` for the others.
"""

from __future__ import annotations

import math
import tomllib
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from safestop.errors import PathValueError, ScenarioError
from safestop.model import rules
from safestop.model.distributions import CountDistribution, poisson_pmf
from safestop.model.rules import EPS, MAX_HORIZON_S

__all__ = [
    "AlightingConfig",
    "BoardTimeConfig",
    "BoardingConfig",
    "ControllerConfig",
    "CostWeights",
    "DemandConfig",
    "OperationsConfig",
    "RouteConfig",
    "Scenario",
    "SpeedConfig",
    "StartupConfig",
    "StopConfig",
    "TimetableConfig",
    "TrafficConfig",
    "TripConfig",
    "error_location",
    "format_validation_error",
    "validation_error_path",
]


# Bounds of every number a scenario holds (docs/model.md, "Limits"). They keep a file from asking
# for a run that cannot end or cannot fit in memory; the memory a run needs is checked apart
# (safestop.model.limits), from the duration, the stops and the buses together.
MAX_TIME_S = 7 * 86_400  # a week: the longest span, start, duration and time of day
MAX_LENGTH_M = 1_000_000.0  # 1000 km of loop
MAX_STOPS = 500
MAX_TRIPS = 100_000
MAX_SPEED_MPS = 100.0
MAX_COUNT = 10_000  # passengers in one draw, bus capacity
MAX_LIST = 10_000  # entries of a distribution, profile, or trip start list
MAX_FACTOR = 100.0  # demand multipliers
MAX_RATE = 1_000.0  # door rates, passengers a second
MAX_BOARD_S = 3600  # seconds of one boarding (boarding.board_time_s)
MAX_WEIGHT = 1e6  # cost weights
MAX_NAME = 200  # characters of a name or label
MAX_TEXT = 10_000  # characters of a description
MAX_RATE_PER_H = 100_000.0  # passengers an hour at a stop (demand.rate_per_h, hourly_rates_per_h)

_Time = Annotated[int, Field(ge=0, le=MAX_TIME_S)]
_Rate = Annotated[float, Field(le=MAX_RATE_PER_H)]  # passengers an hour at a stop (demand.rate_per_h's bound)
_Name = Annotated[str, Field(min_length=1, max_length=MAX_NAME)]


class _Model(BaseModel):
    # allow_inf_nan: inf, -inf and nan are no quantity a scenario can hold (TOML writes them as inf, nan)
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True, allow_inf_nan=False)


class StopConfig(_Model):
    """One stop of the loop; the first stop is the depot at 0 m."""

    name: _Name
    position_m: float = Field(ge=0.0, le=MAX_LENGTH_M, description="distance from the depot along the loop")
    dwell_s: int = Field(ge=0, le=MAX_TIME_S, description="scheduled dwell (the layover at the depot)")


class RouteConfig(_Model):
    """The loop and its stops."""

    loop_length_m: float = Field(gt=0.0, le=MAX_LENGTH_M)
    zone_half_width_m: float = Field(gt=0.0, le=1000.0, description="delta: a stop's zone is +-delta")
    stops: list[StopConfig] = Field(min_length=2, max_length=MAX_STOPS)
    segment_speeds_mps: list[Annotated[float, Field(gt=0.0, le=MAX_SPEED_MPS)]] | None = Field(
        default=None,
        max_length=MAX_STOPS,
        description="c_s: speed at level 1 on each segment (stop m to m+1, the last back to the depot); "
                    "default: traffic.factor_mps on every segment",
    )

    @model_validator(mode="after")
    def _check_stops(self) -> RouteConfig:
        speeds = self.segment_speeds_mps
        if speeds is not None:
            if len(speeds) != len(self.stops):
                raise PathValueError("route.segment_speeds_mps",
                                     f"must have {len(self.stops)} entries (one per segment, "
                                 f"the last back to the depot), got {len(speeds)}")
            for i, c in enumerate(speeds):
                if not (math.isfinite(c) and c > 0.0):
                    raise PathValueError(f"route.segment_speeds_mps[{i}]", f"must be a finite speed above 0, got {c:g}")
        if self.stops[0].position_m != 0.0:
            raise PathValueError("route.stops[0].position_m",
                                 f"must be 0 (the depot), got {self.stops[0].position_m:g}")
        for i, stop in enumerate(self.stops):
            if stop.position_m >= self.loop_length_m:
                raise PathValueError(
                    f"route.stops[{i}].position_m", f"must be below the loop length {self.loop_length_m:g}, "
                    f"got {stop.position_m:g}"
                )
        positions = [s.position_m for s in self.stops] + [self.loop_length_m]
        for i in range(1, len(positions)):
            gap = positions[i] - positions[i - 1]
            if gap <= 2.0 * self.zone_half_width_m:
                raise PathValueError(
                    f"route.stops[{i % len(self.stops)}]", f"must lie more than two zone half-widths "
                    f"({2 * self.zone_half_width_m:g} m) after the previous stop, got a gap of {gap:g} m"
                )
        return self


class SpeedConfig(_Model):
    """Speed levels u in {0, lam, 2 lam, ..., U}; the bus moves u * c metres a second."""

    level_step: float = Field(gt=0.0, le=100.0, description="lam")
    max_level: float = Field(gt=0.0, le=1000.0, description="U")

    @model_validator(mode="after")
    def _check_grid(self) -> SpeedConfig:
        n = self.max_level / self.level_step
        if n > 100:
            raise PathValueError("speed.max_level", f"must be at most 100 steps of speed.level_step, got {n:g} steps")
        if abs(n - round(n)) > 1e-9 or round(n) < 2:
            raise PathValueError(
                "speed.max_level", f"must be a multiple of speed.level_step, at least two steps, "
                f"got {self.max_level:g} and {self.level_step:g}"
            )
        return self

    @property
    def n_levels(self) -> int:
        """Number of moving levels (level indices 1..n_levels)."""
        return round(self.max_level / self.level_step)


class TrafficConfig(_Model):
    """Traffic factor c (m/s at level 1): fixed, or drawn per bus at the start of each trip.

    ``link_time_cv`` adds noise per link: as a bus departs onto a segment its speed there is divided
    by a draw ``g`` of a normal distribution of mean 1 and cv ``link_time_cv`` (``g`` at least 0.2,
    the speed within ``[min_mps, max_mps]``), so the run takes about ``g`` times its time (the EXACT
    testbed draws each link's run time from ``N(T, cv T)``, at least 10 s of a 50 s link).
    """

    factor_mps: float = Field(gt=0.0, le=MAX_SPEED_MPS)
    distribution: Literal["fixed", "lognormal", "uniform"] = "fixed"
    cv: float = Field(default=0.0, ge=0.0, le=10.0, description="coefficient of variation (lognormal, uniform)")
    min_mps: float = Field(default=0.5, gt=0.0, le=MAX_SPEED_MPS, description="draws are clipped to [min_mps, max_mps]")
    max_mps: float | None = Field(default=None, gt=0.0, le=MAX_SPEED_MPS,
                                  description="default: the largest c whose lam step fits a zone")
    link_time_cv: float = Field(
        default=0.0, ge=0.0, le=0.8,
        description="per-link noise: each run over a segment takes its time times a normal draw of mean 1 "
                    "and this cv (at least 0.2), drawn as the bus departs onto it; 0: none")

    @model_validator(mode="after")
    def _check_bounds(self) -> TrafficConfig:
        # The zone check uses max_mps as the largest factor; one below factor_mps would let a fixed
        # factor (never clipped) step over a zone unchecked.
        if self.max_mps is not None and self.max_mps < self.factor_mps:
            raise PathValueError(
                "traffic.max_mps", f"must be at least traffic.factor_mps {self.factor_mps:g}, got {self.max_mps:g}"
            )
        return self


class TripConfig(_Model):
    """One explicit trip: scheduled arrival and departure at every stop (stop 0 the depot), and its return.

    Its times are checked by the timetable that holds it, so that a message can name the trip.
    """

    arrival_s: list[_Time] = Field(min_length=2, max_length=MAX_STOPS, description="scheduled arrival at each stop")
    departure_s: list[_Time] = Field(min_length=2, max_length=MAX_STOPS,
                                     description="scheduled departure from each stop")
    end_s: int = Field(ge=0, le=2 * MAX_TIME_S, description="scheduled return to the depot (the end of the trip)")
    bus: int | None = Field(default=None, ge=0, le=1000,
                            description="the bus that runs it (default: trip index mod buses)")
    label: str = Field(default="", max_length=MAX_NAME, description="where the trip came from, e.g. a GTFS trip_id")


class TimetableConfig(_Model):
    """Frequency-based timetable: run times from the nominal speed, dwell per stop; or explicit trips."""

    nominal_speed_mps: float = Field(gt=0.0, le=MAX_SPEED_MPS)
    run_times_s: list[Annotated[int, Field(le=MAX_TIME_S)]] | None = Field(
        default=None, max_length=MAX_STOPS,
        description="per segment run time (stop m to m+1, the last back to the depot)"
    )
    buses: int = Field(default=1, ge=1, le=200)
    headway_s: float | None = Field(default=None, ge=1.0, le=MAX_TIME_S, description="default: round trip / buses")
    start_s: int = Field(default=0, ge=0, le=MAX_TIME_S)
    service_span_s: int = Field(default=3600, gt=0, le=MAX_TIME_S, description="trips start within this span")
    trip_starts_s: list[_Time] | None = Field(
        default=None, max_length=MAX_TRIPS,
        description="explicit trip start times (override headway); trip i runs on bus i mod buses"
    )
    trips: list[TripConfig] | None = Field(
        default=None, min_length=1, max_length=MAX_TRIPS,
        description="explicit trips, each with its own times (override everything above but buses)"
    )

    @model_validator(mode="after")
    def _check_trip_times(self) -> TimetableConfig:
        for n, trip in enumerate(self.trips or []):
            where = f"timetable.trips[{n}]"
            if len(trip.arrival_s) != len(trip.departure_s):
                raise PathValueError(
                    f"{where}.arrival_s", f"and `.departure_s` must have the same length, got "
                    f"{len(trip.arrival_s)} and {len(trip.departure_s)}"
                )
            if trip.arrival_s[0] < 0:
                raise PathValueError(f"{where}.arrival_s[0]", f"must be at least 0, got {trip.arrival_s[0]}")
            times = [t for pair in zip(trip.arrival_s, trip.departure_s, strict=True) for t in pair] + [trip.end_s]
            names = [f"{k}[{m}]" for m in range(len(trip.arrival_s)) for k in ("arrival_s", "departure_s")]
            names.append("end_s")
            for i in range(1, len(times)):
                if times[i] < times[i - 1]:
                    raise PathValueError(
                        f"{where}.{names[i]}", f"must not be before `{names[i - 1]}` ({times[i - 1]} s), got {times[i]}"
                    )
        return self


class DemandConfig(_Model):
    """Passengers arriving at every stop (the depot included) every ``period_s`` seconds.

    ``discrete``: the paper's batches (``values``, ``cdf``); ``poisson``: Poisson batches of mean
    ``rate_per_h * period_s / 3600``; ``hourly``: Poisson batches whose rate is given per stop and
    hour (``hourly_rates_per_h[stop][hour]``, hour 0 starting at scenario time ``hourly_start_s``,
    no arrivals outside the table), the form ridership counts come in. ``scale``, ``stop_scale``
    and ``profile`` multiply every kind.
    """

    kind: Literal["discrete", "poisson", "hourly"] = "discrete"
    period_s: int = Field(default=60, ge=1, le=86_400)
    values: list[Annotated[int, Field(le=MAX_COUNT)]] = Field(default_factory=lambda: [1, 2, 3, 4, 5],
                                                              max_length=MAX_LIST)
    cdf: list[float] = Field(default_factory=lambda: [0.14, 0.81, 0.97, 0.99, 1.0], max_length=MAX_LIST)
    rate_per_h: float = Field(default=120.0, ge=0.0, le=MAX_RATE_PER_H,
                              description="poisson: mean passengers an hour a stop")
    scale: float = Field(default=1.0, ge=0.0, le=MAX_FACTOR, description="multiplies the demand of every stop")
    stop_scale: list[Annotated[float, Field(le=MAX_FACTOR)]] | None = Field(
        default=None, max_length=MAX_STOPS, description="per stop multiplier")
    profile: list[tuple[_Time, Annotated[float, Field(le=MAX_FACTOR)]]] | None = Field(
        default=None, max_length=MAX_LIST,
        description="time-of-day multiplier: [start_s, factor] pairs, piecewise constant"
    )
    hourly_start_s: int = Field(default=0, ge=-MAX_TIME_S, le=MAX_TIME_S,
                                description="hourly: scenario time at which the table's hour 0 begins")
    hourly_rates_per_h: list[Annotated[list[_Rate], Field(max_length=MAX_LIST)]] | None = Field(
        default=None, max_length=MAX_STOPS,
        description="hourly: passengers an hour, one row per stop, one column per hour from hourly_start_s",
    )

    @field_validator("profile", mode="before")
    @classmethod
    def _pairs(cls, value: Any) -> Any:
        # TOML and JSON have arrays, not tuples; strict validation wants the tuple the model holds
        if isinstance(value, list):
            return [tuple(p) if isinstance(p, list) else p for p in value]
        return value

    @model_validator(mode="after")
    def _check(self) -> DemandConfig:
        _check_cdf("demand", self.values, self.cdf)
        table = self.hourly_rates_per_h
        if self.kind == "hourly" and not table:
            raise PathValueError("demand.hourly_rates_per_h",
                                 "must be given (one row per stop) when demand.kind is hourly")
        if self.kind != "hourly" and table is not None:
            raise PathValueError("demand.hourly_rates_per_h", f"needs demand.kind = \"hourly\", got {self.kind!r}")
        rows = table or []
        hours = len(rows[0]) if rows else 0
        for m, row in enumerate(rows):
            if len(row) != hours or not row:
                raise PathValueError(f"demand.hourly_rates_per_h[{m}]", f"must have {hours} hours like row 0, "
                                 f"got {len(row)}")
            for h, rate in enumerate(row):
                if not (rate >= 0 and math.isfinite(rate)):
                    raise PathValueError(f"demand.hourly_rates_per_h[{m}][{h}]", f"must be a rate >= 0, got {rate!r}")
        if self.profile is not None:
            starts = [p[0] for p in self.profile]
            if not self.profile or starts[0] != 0 or starts != sorted(starts):
                raise PathValueError("demand.profile", "must start at 0 s and be sorted by start time")
            if any(f < 0 for _, f in self.profile):
                raise PathValueError("demand.profile", "factors must be non-negative")
        for m, factor in enumerate(self.stop_scale or []):
            if factor < 0:
                raise PathValueError(f"demand.stop_scale[{m}]", f"must be non-negative, got {factor:g}")
        return self

    def multiplier(self, t_s: int, stop: int) -> float:
        """Demand multiplier at time ``t_s`` for ``stop``."""
        m = self.scale * (self.stop_scale[stop] if self.stop_scale else 1.0)
        if self.profile:
            factor = self.profile[0][1]
            for start, f in self.profile:
                if start <= t_s:
                    factor = f
            m *= factor
        return m

    def hourly_rate_per_h(self, t_s: int, stop: int) -> float:
        """hourly: the table's rate at ``stop`` in the hour holding ``t_s`` (0 outside the table)."""
        table = self.hourly_rates_per_h or []
        hour = (t_s - self.hourly_start_s) // 3600
        return float(table[stop][hour]) if table and 0 <= hour < len(table[stop]) else 0.0

    def batch_key(self, t_s: int, stop: int) -> float:
        """The one number the batch distribution at ``stop`` and ``t_s`` depends on.

        The multiplier for the paper's discrete batches, the mean batch for Poisson ones:
        :meth:`distribution_of_key` turns it into the distribution, and the plant and the
        controllers cache distributions by it.
        """
        mult = self.multiplier(t_s, stop)
        if self.kind == "discrete":
            return mult
        rate = self.rate_per_h if self.kind == "poisson" else self.hourly_rate_per_h(t_s, stop)
        return rate * self.period_s / 3600.0 * mult

    def distribution_of_key(self, key: float) -> CountDistribution:
        """The batch distribution for a :meth:`batch_key`."""
        if self.kind != "discrete":
            return poisson_pmf(key)
        base = CountDistribution.from_cdf(self.values, self.cdf)
        return base if key == 1.0 else base.repeated(key)

    def batch_distribution(self, multiplier: float) -> CountDistribution:
        """Distribution of one batch of arrivals at a stop under ``multiplier`` (for summaries).

        For ``hourly`` demand (which differs by stop and hour) the rate is the table's mean cell.
        """
        if self.kind == "discrete":
            return self.distribution_of_key(multiplier)
        if self.kind == "poisson":
            rate = self.rate_per_h
        else:
            table = self.hourly_rates_per_h or [[0.0]]
            rate = float(sum(map(sum, table)) / sum(map(len, table)))
        return poisson_pmf(rate * self.period_s / 3600.0 * multiplier)


class AlightingConfig(_Model):
    """Riders alighting at a stop: one draw on arrival, capped by the riders on board.

    By default the draw is the paper's ``A`` (``values``, ``cdf``), the same at every stop. With
    ``share`` (one entry per stop, as ridership counts give it) each rider on board alights at
    stop m with probability ``share[m]``, independently: the draw is Binomial(on board,
    ``share[m]``), never above the riders on board. Everyone alights at the depot (stop 0) whatever
    its entry says.

    With ``od`` (an origin-destination table, docs/model.md "Origin-destination alighting") a
    rider's destination is drawn when it boards, from the row of its boarding stop normalised by
    its sum, and a bus stopping at stop m lets off exactly its riders bound for m: no draw on
    arrival. ``od[i][j]`` counts (or shares) riders boarding at stop i who alight at stop j; a rider
    rides downstream on its trip only, so ``od[i][j]`` is 0 for ``0 < j <= i`` (column 0 is the
    depot, the end of the trip).

    ``terminal_stops`` are street stops where every rider on board alights, as at the depot: the far
    terminal of an out-and-back route, whose cycle is one loop (SPEC.md, "Extensions for real
    routes"; docs/model.md, "Out-and-back routes"). The draw there is Binomial(on board, 1).
    """

    values: list[Annotated[int, Field(le=MAX_COUNT)]] = Field(default_factory=lambda: [1, 2, 3, 4, 5],
                                                              max_length=MAX_LIST)
    cdf: list[float] = Field(default_factory=lambda: [0.51, 0.77, 0.88, 0.95, 1.0], max_length=MAX_LIST)
    share: list[float] | None = Field(
        default=None, max_length=MAX_STOPS,
        description="per stop: share of the riders on board who alight there (replaces values and cdf)",
    )
    od: list[Annotated[list[float], Field(max_length=MAX_STOPS)]] | None = Field(
        default=None, max_length=MAX_STOPS,
        description="origin-destination table: od[i][j] riders boarding at stop i alight at stop j "
                    "(counts or shares, each row normalised; 0 for 0 < j <= i; replaces values, cdf and share)",
    )
    terminal_stops: list[int] | None = Field(
        default=None, max_length=MAX_STOPS,
        description="street stops where every rider on board alights (the far terminal of an out-and-back route)",
    )

    @model_validator(mode="after")
    def _check(self) -> AlightingConfig:
        _check_cdf("alighting", self.values, self.cdf)
        for m, p in enumerate(self.share or []):
            if not 0.0 <= p <= 1.0:
                raise PathValueError(f"alighting.share[{m}]", f"must be a share from 0 to 1, got {p!r}")
        if self.od is not None:
            if self.share is not None:
                raise PathValueError("alighting.od", "and `alighting.share` must not both be set: the table gives "
                                 "each rider's destination, the shares a draw per stop")
            _check_od(self.od)
            if self.terminal_stops:
                raise ValueError("`alighting.od` and `alighting.terminal_stops` must not both be set: the table "
                                 "gives each rider's destination")
        return self

    def distribution(self) -> CountDistribution:
        """The paper's draw (``values``, ``cdf``); with ``share`` set, see :meth:`distribution_at`."""
        return CountDistribution.from_cdf(self.values, self.cdf)

    def distribution_at(self, stop: int, onboard: int) -> CountDistribution:
        """The alighting draw at ``stop`` of a bus arriving with ``onboard`` riders (before the cap)."""
        return rules.alighting_distribution(onboard, self.share_at(stop), self.distribution())

    def share_at(self, stop: int) -> float | None:
        """The share of riders on board alighting at ``stop``, or None without shares (the paper's draw).

        At a terminal stop (``terminal_stops``) it is 1: every rider alights.
        """
        if self.terminal_stops and stop in self.terminal_stops:
            return 1.0
        return None if self.share is None else self.share[stop]

    def destination_distribution(self, stop: int) -> CountDistribution:
        """The destination (a stop index) of a rider boarding at ``stop``: ``od``'s row, normalised."""
        if self.od is None:
            raise ValueError("the scenario has no `alighting.od` table")
        return rules.destination_distribution(self.od[stop])


class BoardTimeConfig(_Model):
    """The seconds one boarding takes, a discrete distribution drawn per rider (``values``, ``cdf``).

    Values are whole seconds, at least 1 (the model's step): the boarding door serves one rider at a
    time, so it boards at most one rider a second. ``cdf`` is cumulative, ending at 1, as the
    other distributions of a scenario have it.
    """

    values: list[Annotated[int, Field(ge=1, le=MAX_BOARD_S)]] = Field(max_length=MAX_LIST,
                                                                      description="seconds of one boarding")
    cdf: list[float] = Field(max_length=MAX_LIST, description="cumulative probabilities, ending at 1")

    @model_validator(mode="after")
    def _check(self) -> BoardTimeConfig:
        _check_cdf("boarding.board_time_s", self.values, self.cdf)
        return self

    def distribution(self) -> CountDistribution:
        """The distribution of one rider's boarding time, in seconds."""
        return CountDistribution.from_cdf(self.values, self.cdf)


class BoardingConfig(_Model):
    """Door rates (passengers a second, fractional rates accumulate) and capacity.

    With ``board_time_s`` each rider takes a boarding time of its own instead (docs/model.md,
    "Boarding time per rider"): it replaces ``board_rate_pps``, which must then stay at its default
    (a scenario that sets both says two things of one door; a copy of a scenario, which writes every
    field, keeps the default and reads back unchanged).
    """

    board_rate_pps: float = Field(default=0.5, gt=0.0, le=MAX_RATE,
                                  description="riders a second through the boarding door (unless board_time_s)")
    alight_rate_pps: float = Field(default=0.5, gt=0.0, le=MAX_RATE)
    capacity: int = Field(default=100, ge=1, le=MAX_COUNT)
    board_time_s: BoardTimeConfig | None = Field(
        default=None,
        description="seconds one boarding takes, drawn per rider (values, cdf); replaces board_rate_pps",
    )

    @model_validator(mode="after")
    def _check_door(self) -> BoardingConfig:
        default = BoardingConfig.model_fields["board_rate_pps"].default
        if self.board_time_s is not None and self.board_rate_pps != default:
            raise PathValueError(
                "boarding.board_rate_pps", f"must be left at its default {default:g} when boarding.board_time_s "
                f"is set (board_time_s replaces it), got {self.board_rate_pps:g}"
            )
        return self

    def board_time_distribution(self) -> CountDistribution | None:
        """The distribution of one rider's boarding time (seconds), or None under the rate rule."""
        return None if self.board_time_s is None else self.board_time_s.distribution()

    @property
    def mean_board_rate_pps(self) -> float:
        """The boarding door's mean rate: ``board_rate_pps``, or ``1 / E[s]`` with boarding times per rider.

        ``1 / E[s]`` is the long-run rate of a door that serves riders one after another (a renewal
        process); the certainty-equivalent controllers' fluid door runs at it.
        """
        dist = self.board_time_distribution()
        return self.board_rate_pps if dist is None else 1.0 / dist.mean


class OperationsConfig(_Model):
    """How buses are dispatched from stops.

    ``close_doors_when_ready`` (headway mode only): at a street stop a bus closes its door at the first
    second it is ready (riders off and nobody waiting, or full) and boards nobody more there, as the
    EXACT testbed's holder does; a held bus then leaves riders who came during the hold to the next bus.
    Off (the default) a held bus boards them.

    ``control_stops`` and ``control_slack_s`` are where the holding strategies hold and the slack they
    add there when their own ``control_stops`` is ``auto`` and ``slack_s`` is not given: an imported
    route's control points (its timepoints) and its recovery time shared among them (docs/gtfs.md).
    """

    mode: Literal["schedule", "headway"] = "schedule"
    extra_dwell_s: int = Field(default=0, ge=0, le=86_400, description="an on-time bus may wait this long for a queue")
    max_hold_s: int = Field(default=300, ge=0, le=86_400, description="headway mode: longest hold past boarding")
    max_late_dwell_s: int = Field(
        default=60, ge=0, le=86_400,
        description="a bus later than d + extra_dwell_s serves its doors up to this long (or its dwell)")
    late_from_s: int | None = Field(
        default=None, ge=0, le=86_400,
        description="a bus arriving at or after d + late_from_s is late and serves its doors (default: "
                    "extra_dwell_s, SPEC.md's rule; 0: every bus after d, so that one stopping near the end of "
                    "the extra dwell still serves its doors)")
    control_stops: list[Annotated[int, Field(ge=1, le=MAX_STOPS)]] | None = Field(
        default=None, max_length=MAX_STOPS,
        description="the street stops holding strategies hold at unless told otherwise (an imported route's "
                    "control points; default: every street stop)")
    control_slack_s: float | None = Field(
        default=None, ge=0.0, le=86_400.0,
        description="the slack holding strategies add at a control stop unless told otherwise (an imported "
                    "route's recovery time over its control points)")
    close_doors_when_ready: bool = Field(
        default=False,
        description="headway mode: a bus boards nobody more at a street stop once it is first ready there "
                    "(riders off, nobody waiting): riders who come during a hold wait for the next bus")

    @model_validator(mode="after")
    def _check_late_from(self) -> OperationsConfig:
        if self.late_from_s is not None and self.late_from_s > self.extra_dwell_s:
            raise PathValueError("operations.late_from_s",
                                 f"must be at most operations.extra_dwell_s ({self.extra_dwell_s} s), got "
                                 f"{self.late_from_s} s: a bus arriving between them would be on time and "
                                 "forced out on arrival")
        return self

    @property
    def late_from(self) -> int:
        """Seconds after ``d`` from which a bus is late (``late_from_s``, else ``extra_dwell_s``: SPEC.md)."""
        return self.extra_dwell_s if self.late_from_s is None else self.late_from_s


class StartupConfig(_Model):
    """How a run starts and which part of it the measures cover (the warm-up).

    ``arrivals = "after_virtual_bus"``: passengers arrive at a stop only after a virtual bus,
    one scheduled headway ahead of the first trip, is ready to leave it (its scheduled departure
    minus the headway, later by ``virtual_hold_s`` for every street stop before it, or for every
    one of ``virtual_hold_stops`` before it: a virtual bus that holds as a holding strategy's buses
    will); before that the stop is empty. The arrival
    draws stay the seeded per-stop streams: the start only decides from which batch on a stop's
    draws count. ``warmup_s`` and ``measure_until_s`` bound what the measures count
    (``safestop.sim.measure_window``).
    """

    arrivals: Literal["from_start", "after_virtual_bus"] = Field(
        default="from_start", description="from_start: every stop from 0 s; after_virtual_bus: once a virtual bus "
                                  "one headway ahead of the first trip has left the stop")
    virtual_hold_s: float = Field(
        default=0.0, ge=0.0, le=86_400.0,
        description="after_virtual_bus: the virtual bus also holds this long at every street stop")
    virtual_hold_stops: list[Annotated[int, Field(ge=1, le=MAX_STOPS)]] | None = Field(
        default=None, max_length=MAX_STOPS,
        description="the street stops the virtual bus holds at (default: every street stop)")
    warmup_s: int = Field(
        default=0, ge=0, le=MAX_TIME_S,
        description="measures ignore trips dispatched and passengers arriving before it")
    measure_until_s: int | None = Field(
        default=None, gt=0, le=MAX_TIME_S,
        description="measures ignore trips dispatched and passengers arriving from this second on")

    @model_validator(mode="after")
    def _check_window(self) -> StartupConfig:
        if self.measure_until_s is not None and self.measure_until_s <= self.warmup_s:
            raise PathValueError(
                "startup.measure_until_s", f"must be after startup.warmup_s ({self.warmup_s} s), "
                f"got {self.measure_until_s}"
            )
        return self

    @property
    def windowed(self) -> bool:
        """Whether the measures cover only part of the run."""
        return self.warmup_s > 0 or self.measure_until_s is not None


class CostWeights(_Model):
    """Weights of the paper's cost J."""

    a1: float = Field(default=10.0, ge=0.0, le=MAX_WEIGHT, description="per waiting passenger a second")
    a2: float = Field(default=0.1, ge=0.0, le=MAX_WEIGHT, description="per metre behind the desired position a second")
    a3: float = Field(default=2.5, ge=0.0, le=MAX_WEIGHT,
                      description="per second, times the squared distances to the speed range's ends")


class ControllerConfig(_Model):
    """Settings of the look-ahead controller."""

    horizon_s: int = Field(default=5, ge=1, le=MAX_HORIZON_S, description="look-ahead horizon LA")
    terminal_cost: Literal["zero", "schedule"] = Field(default="zero", description="cost-to-go at the horizon's end")
    exact_limit_s: int = Field(
        default=20, ge=1, le=MAX_HORIZON_S,
        description="longest horizon solved exactly; longer ones aggregate the passenger process"
    )


class Scenario(_Model):
    """A complete, validated scenario."""

    name: _Name
    description: str = Field(default="", max_length=MAX_TEXT)
    route: RouteConfig
    speed: SpeedConfig
    traffic: TrafficConfig
    timetable: TimetableConfig
    demand: DemandConfig = Field(default_factory=DemandConfig)
    alighting: AlightingConfig = Field(default_factory=AlightingConfig)
    boarding: BoardingConfig = Field(default_factory=BoardingConfig)
    operations: OperationsConfig = Field(default_factory=OperationsConfig)
    startup: StartupConfig = Field(default_factory=StartupConfig)
    cost: CostWeights = Field(default_factory=CostWeights)
    controller: ControllerConfig = Field(default_factory=ControllerConfig)

    @model_validator(mode="after")
    def _check_cross(self) -> Scenario:
        n_stops = len(self.route.stops)
        for s in self.startup.virtual_hold_stops or ():
            if s >= n_stops:
                raise ValueError(f"`startup.virtual_hold_stops` must be street stops 1 to {n_stops - 1}, got {s}")
        step = self.speed.level_step * self.max_traffic_mps
        if step > 2.0 * self.route.zone_half_width_m:
            raise PathValueError(
                "traffic.max_mps", f"times `speed.level_step` ({step:g} m) must fit in a stop zone "
                f"(2 * route.zone_half_width_m = {2 * self.route.zone_half_width_m:g} m)"
            )
        if self.route.segment_speeds_mps is not None:
            # One level step must fit a zone on every segment, at the largest relative factor.
            top = self.max_traffic_mps / self.traffic.factor_mps
            for i, c in enumerate(self.route.segment_speeds_mps):
                step = self.speed.level_step * c * top
                if step > 2.0 * self.route.zone_half_width_m + EPS:  # EPS: c_s at the bound, give or take rounding
                    raise PathValueError(
                        f"route.segment_speeds_mps[{i}]", f"times `speed.level_step` and the largest relative "
                        f"traffic factor ({step:g} m) must fit in a stop zone "
                        f"(2 * route.zone_half_width_m = {2 * self.route.zone_half_width_m:g} m)"
                    )
        if self.traffic.min_mps > self.traffic.factor_mps:
            raise PathValueError("traffic.min_mps", "must not exceed traffic.factor_mps")
        tt = self.timetable
        if tt.run_times_s is not None and len(tt.run_times_s) != n_stops:
            raise PathValueError(
                "timetable.run_times_s", f"must have {n_stops} entries (one per segment), got {len(tt.run_times_s)}"
            )
        if tt.trips is None:
            # A run of 0 s (or less) is no schedule a bus can keep, and a round trip of 0 s has no headway.
            for i, run in enumerate(self.run_times):
                if run < 1 and tt.run_times_s is not None:
                    raise PathValueError(f"timetable.run_times_s[{i}]", f"must be at least 1 s, got {run}")
                if run < 1 and self.route.segment_speeds_mps is not None:
                    raise PathValueError(
                        f"route.segment_speeds_mps[{i}]", f"must give its segment a run time of at least 1 s, "
                        f"got {run} s at {self.route.segment_speeds_mps[i]:g} m/s"
                    )
                if run < 1:
                    raise PathValueError(
                        "timetable.nominal_speed_mps", f"must give every segment a run time of at least 1 s, "
                        f"got {run} s for segment {i} at {tt.nominal_speed_mps:g} m/s"
                    )
        if self.demand.hourly_rates_per_h is not None and len(self.demand.hourly_rates_per_h) != n_stops:
            raise PathValueError("demand.hourly_rates_per_h", f"must have {n_stops} rows (one per stop), "
                             f"got {len(self.demand.hourly_rates_per_h)}")
        if self.alighting.share is not None and len(self.alighting.share) != n_stops:
            raise PathValueError("alighting.share", f"must have {n_stops} entries (one per stop), "
                             f"got {len(self.alighting.share)}")
        for i, m in enumerate(self.alighting.terminal_stops or []):
            if not 1 <= m < n_stops:
                raise ValueError(f"`alighting.terminal_stops[{i}]` must be a street stop 1 to {n_stops - 1}, got {m}")
        if self.alighting.od is not None and len(self.alighting.od) != n_stops:
            raise PathValueError("alighting.od",
                                 f"must have {n_stops} rows (one per stop), got {len(self.alighting.od)}")
        if self.demand.stop_scale is not None and len(self.demand.stop_scale) != n_stops:
            raise PathValueError("demand.stop_scale", f"must have {n_stops} entries, got {len(self.demand.stop_scale)}")
        if tt.trips is not None:
            _check_trips(tt, n_stops)
        elif tt.trip_starts_s is None and tt.headway_s is not None and tt.headway_s * tt.buses < self.round_trip_s:
            raise PathValueError(
                "timetable.headway_s", f"* `timetable.buses` must be at least the round trip "
                f"{self.round_trip_s} s, got {tt.headway_s * tt.buses:g}"
            )
        if tt.trip_starts_s is not None and tt.trip_starts_s != sorted(tt.trip_starts_s):
            raise PathValueError("timetable.trip_starts_s", "must be sorted")
        if tt.trip_starts_s:
            # trip i runs on bus i mod buses: a bus never enters service before 0 s, nor starts a trip
            # before it can be back from its previous one
            starts = tt.trip_starts_s
            if starts[0] < 0:
                raise PathValueError("timetable.trip_starts_s[0]", f"must be at least 0, got {starts[0]}")
            for n in range(tt.buses, len(starts)):
                if starts[n] - starts[n - tt.buses] < self.round_trip_s:
                    raise PathValueError(
                        f"timetable.trip_starts_s[{n}]", f"must be at least the round trip {self.round_trip_s} s after "
                        f"trip {n - tt.buses} on the same bus ({starts[n - tt.buses]} s), got {starts[n]}"
                    )
        return self

    # --- derived quantities -------------------------------------------------------------------
    @property
    def n_stops(self) -> int:
        """Number of stops, the depot included."""
        return len(self.route.stops)

    @property
    def max_traffic_mps(self) -> float:
        """Largest traffic factor a draw may take."""
        if self.traffic.max_mps is not None:
            return self.traffic.max_mps
        if self.traffic.distribution == "fixed" and self.traffic.link_time_cv == 0:
            return self.traffic.factor_mps
        return 2.0 * self.route.zone_half_width_m / self.speed.level_step

    @property
    def max_level1_mps(self) -> float:
        """The largest speed at level 1 on any segment: ``max_traffic_mps``, scaled by ``c_s`` if given."""
        speeds = self.route.segment_speeds_mps
        if speeds is None:
            return self.max_traffic_mps
        return max(speeds) * (self.max_traffic_mps / self.traffic.factor_mps)

    @property
    def run_times(self) -> list[int]:
        """Scheduled run time of each segment (stop m to m+1; the last back to the depot)."""
        if self.timetable.run_times_s is not None:
            return list(self.timetable.run_times_s)
        pos = [s.position_m for s in self.route.stops] + [self.route.loop_length_m]
        speeds = self.route.segment_speeds_mps
        if speeds is not None:  # each segment at its own speed at level 1
            return [round((pos[i + 1] - pos[i]) / speeds[i]) for i in range(self.n_stops)]
        v = self.timetable.nominal_speed_mps
        return [round((pos[i + 1] - pos[i]) / v) for i in range(self.n_stops)]

    @property
    def round_trip_s(self) -> int:
        """Scheduled round trip: every dwell (the depot layover included) and every run."""
        return sum(s.dwell_s for s in self.route.stops) + sum(self.run_times)

    @property
    def headway(self) -> float:
        """Scheduled headway between consecutive trips."""
        tt = self.timetable
        return tt.headway_s if tt.headway_s is not None else self.round_trip_s / tt.buses

    # --- TOML ---------------------------------------------------------------------------------
    @classmethod
    def from_toml(cls, text: str, source: str = "scenario") -> Scenario:
        """Parse and validate a TOML document strictly; raise :class:`ScenarioError` with one line.

        TOML has real types, so a file is validated in pydantic's strict mode: ``dwell_s = "20"``
        or ``capacity = true`` is an error naming the field (an integer where a real belongs,
        ``loop_length_m = 2400``, is fine).
        """
        try:
            data = tomllib.loads(text.removeprefix("\ufeff"))
        except tomllib.TOMLDecodeError as exc:
            raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
        return cls.from_dict(data, source, strict=True)

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "scenario", *, strict: bool = False) -> Scenario:
        """Validate a plain mapping; raise :class:`ScenarioError` with one line.

        ``strict`` refuses what pydantic would convert (``"20"`` for 20, ``true`` for 1), as
        for a file; by default a mapping built in Python may use such conversions.
        """
        if not isinstance(data, dict):
            raise ScenarioError(f"{source}: a scenario must be a mapping (a TOML table), got {type(data).__name__}")
        try:
            return cls.model_validate(data, strict=strict)
        except ValidationError as exc:
            raise ScenarioError(f"{source}: {format_validation_error(exc)}", path=validation_error_path(exc)) from None

    def to_toml(self) -> str:
        """A complete, commented TOML document that :meth:`from_toml` reads back unchanged."""
        from safestop.model.scenario_toml import scenario_to_toml

        return scenario_to_toml(self)


def _check_trips(tt: TimetableConfig, n_stops: int) -> None:
    """Explicit trips: one entry per stop, sorted by start, a known bus, no bus on two trips at once."""
    trips = tt.trips or []
    if tt.trip_starts_s is not None:
        raise PathValueError("timetable.trips", "and `timetable.trip_starts_s` must not both be set")
    last_end: dict[int, tuple[int, int]] = {}
    for n, trip in enumerate(trips):
        if len(trip.arrival_s) != n_stops:
            raise PathValueError(
                f"timetable.trips[{n}].arrival_s", f"must have {n_stops} entries (one per stop), "
                f"got {len(trip.arrival_s)}"
            )
        if n and trip.arrival_s[0] < trips[n - 1].arrival_s[0]:
            raise PathValueError("timetable.trips", f"must be sorted by start, trip {n} starts before trip {n - 1}")
        bus = trip.bus if trip.bus is not None else n % tt.buses
        if bus >= tt.buses:
            raise PathValueError(f"timetable.trips[{n}].bus", f"must be below timetable.buses {tt.buses}, got {bus}")
        if bus in last_end and trip.arrival_s[0] < last_end[bus][1]:
            prev = last_end[bus][0]
            raise PathValueError(
                f"timetable.trips[{n}]", f"starts at {trip.arrival_s[0]} s, before bus {bus} ends trip {prev} "
                f"at {last_end[bus][1]} s"
            )
        last_end[bus] = (n, trip.end_s)


def _check_od(od: list[list[float]]) -> None:
    """A square table of counts or shares, downstream on the trip only, every row with a destination."""
    n = len(od)
    if n < 2:
        raise PathValueError("alighting.od", f"must have one row per stop (at least 2), got {n}")
    for i, row in enumerate(od):
        if len(row) != n:
            raise PathValueError(
                f"alighting.od[{i}]", f"must have {n} entries, one a stop as the table has rows, got {len(row)}")
        for j, x in enumerate(row):
            if not (x >= 0.0 and math.isfinite(x)):
                raise PathValueError(f"alighting.od[{i}][{j}]", f"must be a count or share >= 0, got {x:g}")
            if 0 < j <= i and x > 0.0:
                downstream = f"stops {i + 1} to {n - 1} or the depot 0" if i + 1 < n else "the depot 0"
                raise PathValueError(
                    f"alighting.od[{i}][{j}]", f"must be 0: a rider boarding at stop {i} alights downstream on its "
                    f"trip ({downstream}), got {x:g}")
        if not math.isfinite(sum(row)):
            raise ValueError(
                f"`alighting.od[{i}]` must have a finite sum (its entries add up past the largest number): "
                f"scale the row down, only its shares matter")
        if sum(row) <= 0.0:
            raise PathValueError(
                f"alighting.od[{i}]", f"must have a positive sum: give the riders boarding at stop {i} a destination "
                f"(if nobody boards there, put 1 in column 0, the depot)")


def _check_cdf(section: str, values: list[int], cdf: list[float]) -> None:
    if len(values) != len(cdf) or not values:
        raise PathValueError(f"{section}.values", f"and `{section}.cdf` must have the same, non-zero length")
    if any(v < 0 for v in values):
        raise PathValueError(f"{section}.values", "must be non-negative counts")
    if any(b < a for a, b in zip(cdf, cdf[1:], strict=False)) or cdf[0] < 0:
        raise PathValueError(f"{section}.cdf", "must be non-decreasing from at least 0")
    if not math.isclose(cdf[-1], 1.0, abs_tol=1e-9):
        raise PathValueError(f"{section}.cdf", f"must end at 1, got {cdf[-1]:g}")


# pydantic's error types in the words of a scenario's reader (its own messages speak of "Input"
# and "after validation"); {x} fields come from the error's context.
_PHRASES = {
    "int_type": "must be an integer",
    "int_parsing": "must be an integer",
    "int_from_float": "must be a whole number",
    "float_type": "must be a number",
    "float_parsing": "must be a number",
    "finite_number": "must be a finite number",
    "string_type": "must be text in quotes",
    "bool_type": "must be true or false",
    "list_type": "must be a list",
    "tuple_type": "must be a list",
    "dict_type": "must be a table",
    "model_type": "must be a table",
    "model_attributes_type": "must be a table",
    "greater_than": "must be greater than {gt}",
    "greater_than_equal": "must be greater than or equal to {ge}",
    "less_than": "must be less than {lt}",
    "less_than_equal": "must be less than or equal to {le}",
    "too_short": "must have at least {min_length} entries",
    "too_long": "must have at most {max_length} entries",
    "string_too_short": "must not be empty",
    "string_too_long": "must be at most {max_length} characters",
    "literal_error": "must be {expected}",
}


def _shown(value: Any) -> str:
    """A value as the reader wrote it, shortened: TOML's true/false, long text cut."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, str) and len(value) > 40:
        return f"a text of {len(value)} characters"
    if isinstance(value, list | tuple):
        return f"{len(value)} entries" if len(value) > 5 else repr(list(value))
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def error_location(loc: tuple[int | str, ...]) -> str:
    """A pydantic error location as the dotted path of the field (``route.stops[2].dwell_s``)."""
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def validation_error_path(exc: ValidationError) -> str:
    """The dotted path of the field the first error is about (our own checks carry it as data)."""
    err = exc.errors(include_url=False)[0]
    raised = (err.get("ctx") or {}).get("error")
    if isinstance(raised, PathValueError):
        return raised.path
    return error_location(tuple(err["loc"]))


def format_validation_error(exc: ValidationError) -> str:
    """The first error of a pydantic ValidationError as one line naming the field."""
    err = exc.errors(include_url=False)[0]
    loc = error_location(tuple(err["loc"]))
    kind = err["type"]
    if kind == "extra_forbidden":
        return f"unknown key `{loc}`"
    if kind == "missing":
        return f"missing key `{loc}`"
    if kind == "value_error":
        # Our own validators already name the full field path.
        return str(err["msg"]).removeprefix("Value error, ")
    got = err.get("input")
    phrase = _PHRASES.get(kind)
    if phrase is not None:
        context = {k: (_shown(v) if k != "expected" else v) for k, v in (err.get("ctx") or {}).items()}
        try:
            msg = phrase.format(**context)
            if kind in ("too_short", "too_long") and context.get(kind[4:].replace("short", "min_length")
                                                                 .replace("long", "max_length")) == "1":
                msg = msg.replace("entries", "entry")
        except (KeyError, IndexError):
            msg = phrase.split(" {")[0]
    else:
        msg = str(err["msg"]).replace("Input should be", "must be").replace("Input", "value")
    if kind in ("too_short", "too_long") and isinstance(got, list | tuple):
        return f"`{loc}` {msg}, got {len(got)}"
    shown = "" if isinstance(got, dict) else f", got {_shown(got)}"
    return f"`{loc}` {msg}{shown}"
