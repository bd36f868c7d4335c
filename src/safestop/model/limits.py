"""Checks a run must pass before it starts: its arrays fit in memory, its buses are in service.

Every number of a scenario has its own bound (:mod:`safestop.model.scenario`); what a run allocates
depends on several of them at once (the duration, the stops, the buses, the trips, the demand),
so :func:`check_run_fits` estimates the run's memory from all of them and refuses a run that
would not fit, with the estimate, before any array is made. :func:`check_service` refuses a
duration that runs past the end of the last trip, when every bus stands parked, unless asked;
:func:`check_window` a warm-up that leaves the measures nothing.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

from safestop.errors import ConfigError

if TYPE_CHECKING:
    from safestop.model.scenario import Scenario

__all__ = ["MAX_DURATION_S", "available_memory_bytes", "check_run_fits", "check_service", "check_window",
           "estimate_run_bytes", "service_end_s"]

MAX_DURATION_S = 7 * 86_400  # simulated seconds a run: a week

# Bytes a run holds per unit, measured on the built-in plant's recorder and tables (rounded up):
# per stop-second the waiting counts and the stops table; per bus-second the trajectory, as Python
# lists while recording and as columns after; per second and stop of the timetable lookup the
# temporaries of one bus's desired-position table; per passenger the ledger and its table.
_PER_STOP_SECOND = 64
_PER_BUS_SECOND = 640
_PER_LOOKUP_STOP_SECOND = 32
_PER_PASSENGER = 320
_PER_TRIP_STOP = 48
_BASE = 200 * 2**20  # the interpreter, numpy, pandas and the compiled controller


def _size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if n < 1024 or unit == "PiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{n:.0f} B"
        n /= 1024
    raise AssertionError("unreachable")  # pragma: no cover


def _expected_passengers(scenario: Scenario, duration_s: int) -> float:
    demand = scenario.demand
    peak = demand.scale * max(demand.stop_scale or [1.0]) * max([f for _, f in demand.profile or []] or [1.0])
    if demand.kind == "poisson":
        per_batch = demand.rate_per_h * demand.period_s / 3600.0
    else:  # mean of the base batch from its cdf, without building the distribution
        probs = [b - a for a, b in zip([0.0, *demand.cdf], demand.cdf, strict=False)]
        per_batch = sum(v * p for v, p in zip(demand.values, probs, strict=True))
    return peak * per_batch * scenario.n_stops * (duration_s / demand.period_s + 1)


def _n_trips(scenario: Scenario) -> int:
    tt = scenario.timetable
    if tt.trips is not None:
        return len(tt.trips)
    if tt.trip_starts_s is not None:
        return len(tt.trip_starts_s)
    return int(tt.service_span_s / max(scenario.headway, 1.0)) + tt.buses


def estimate_run_bytes(scenario: Scenario, duration_s: int, horizon_s: int = 0) -> int:
    """Estimated peak memory of one run of ``duration_s`` seconds (bytes)."""
    stops, buses = scenario.n_stops, scenario.timetable.buses
    lookup = duration_s + horizon_s + 1
    return int(_BASE + duration_s * stops * _PER_STOP_SECOND + duration_s * buses * _PER_BUS_SECOND
               + lookup * stops * _PER_LOOKUP_STOP_SECOND + lookup * buses * 16
               + _expected_passengers(scenario, duration_s) * _PER_PASSENGER
               + _n_trips(scenario) * stops * _PER_TRIP_STOP)


def available_memory_bytes() -> int | None:
    """Memory this process may still take: MemAvailable on Linux, the physical memory elsewhere."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def check_run_fits(scenario: Scenario, duration_s: int, horizon_s: int = 0, *, runs_at_once: int = 1) -> int:
    """Refuse a run (``runs_at_once`` of them side by side) whose arrays would not fit in memory.

    Return the estimate of one run. The message gives the estimate and what it grows with.
    """
    if duration_s > MAX_DURATION_S:
        raise ConfigError(f"must be at most {MAX_DURATION_S} s (a week), got {duration_s}", field="duration_s")
    need = estimate_run_bytes(scenario, duration_s, horizon_s)
    have = available_memory_bytes()
    if have is not None and need * runs_at_once > have:
        at_once = f" x {runs_at_once} runs at once" if runs_at_once > 1 else ""
        raise ConfigError(
            f"a run of {scenario.name} would need about {_size(need)} of memory{at_once} ({duration_s} s x "
            f"{scenario.n_stops} stops x {scenario.timetable.buses} bus(es)), more than the {_size(have)} available; "
            "shorten the duration, or use fewer workers"
        )
    return need


def service_end_s(scenario: Scenario) -> int:
    """When the last trip of the timetable ends (after it every bus stands parked)."""
    from safestop.model.timetable import build_timetable

    return int(build_timetable(scenario).end_s.max())


def check_service(scenario: Scenario, duration_s: int | None, *, allow_idle: bool = False) -> str | None:
    """Refuse a duration past the end of the last trip unless ``allow_idle``; return a warning then.

    ``None`` when the run ends within the service. The message's field is ``duration_s``.
    """
    if duration_s is None:
        return None
    end = service_end_s(scenario)
    if duration_s <= end:
        return None
    idle = f"{duration_s} s runs past the end of the last trip at {end} s: every bus stands parked for the last " \
           f"{duration_s - end} s"
    if not allow_idle:
        raise ConfigError(idle, field="duration_s")
    return idle


def check_window(scenario: Scenario, duration_s: int | None) -> None:
    """Refuse a run that ends before the scenario's warm-up does: its measures would cover nothing.

    The same reason ``compare`` gives for the scenario's own ``startup.warmup_s``.
    """
    warmup = scenario.startup.warmup_s
    end = scenario.timetable.service_span_s if duration_s is None else duration_s
    if warmup and warmup >= end:
        raise ConfigError(f"the scenario's startup.warmup_s ({warmup} s) must be before the end of the run ({end} s), "
                          "or the measures cover nothing")
