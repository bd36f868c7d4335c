"""Where an imported route's holding strategies hold, and with what slack: its control points.

Operators hold at timepoints, not at every stop, and a timetable's slack is its recovery time. The
importer writes both into the scenario (``operations.control_stops``, ``control_slack_s``), which
the holding strategies take unless told otherwise (docs/gtfs.md, "Control points"):

- the control points are the feed's timepoints: the kept street stops whose ``stop_times.timepoint``
  is not 0 (blank means exact in GTFS), when the feed marks some stops approximate (0); otherwise
  :data:`FEW_STOPS` street stops spread evenly along the loop, and the import says so;
- the slack at each is the schedule's recovery time, the median layover between a bus's arrival at
  the end of one trip and its next trip's departure, shared among the control points and at most
  :data:`MAX_SLACK_S` (0 s when the timetable gives no layover or every bus runs one trip), so the
  holds a loop adds fit in the recovery the timetable already has.
"""

from __future__ import annotations

import numpy as np

from safestop.gtfs.feed import TripTimes
from safestop.gtfs.scenario import TripSchedule

__all__ = ["FEW_STOPS", "MAX_SLACK_S", "control_points"]

FEW_STOPS = 4
"""Control points of a route whose feed marks no timepoints: this many street stops, spread evenly."""

MAX_SLACK_S = 60.0
"""The most slack a control point takes from the recovery time: a long layover stays at the terminal."""


def control_points(first_trip: TripTimes, kept: list[int], times: list[TripSchedule],
                   trip_bus: list[int]) -> tuple[list[int], float, str]:
    """(control stops as scenario stop numbers, the slack at each in seconds, a note that says how).

    ``kept`` are the pattern's stop-time indices the scenario keeps (its stop 0 the depot),
    ``times[n]`` trip n's (arrivals, departures, end) at them and ``trip_bus[n]`` its bus.
    """
    n = len(kept)
    street = list(range(1, n))
    marks = first_trip.timepoint
    chosen: list[int] = []
    if marks is not None:
        at = np.asarray([marks[k] for k in kept], dtype=float)
        if np.any(at[1:] == 0):  # the feed tells exact from approximate times
            chosen = [m for m in street if at[m] != 0]
    if chosen:
        how = f"the feed's {len(chosen)} timepoints (stop_times.timepoint)"
    else:
        k = min(FEW_STOPS, len(street))
        chosen = sorted({street[int(j * len(street) / k)] for j in range(k)}) if k else []
        how = (f"{len(chosen)} stops spread evenly along the loop (the feed marks no timepoints: "
               "stop_times.timepoint has no 0)")
    layovers = []
    for i, (_, _, end) in enumerate(times):
        later = [j for j in range(i + 1, len(times)) if trip_bus[j] == trip_bus[i]]
        if later:
            layovers.append(max(0, int(times[later[0]][1][0]) - int(end)))
    recovery = float(np.median(layovers)) if layovers else 0.0
    slack = min(round(recovery / len(chosen), 1), MAX_SLACK_S) if chosen else 0.0
    source = (f"the median recovery time between a bus's trips, {recovery:g} s, over the {len(chosen)} control "
              f"points, at most {MAX_SLACK_S:g} s" if layovers
              else "no bus runs a second trip, so the timetable has no recovery time")
    note = (f"holding strategies hold at {how}: stops {', '.join(map(str, chosen))}, {slack:g} s of slack at each "
            f"({source}); operations.control_stops and control_slack_s, which a policy's control_stops=all or "
            "slack_s=... overrides")
    return chosen, slack, note
