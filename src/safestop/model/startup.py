"""Start-up of a run: from when passengers arrive at each stop, and the measurement window.

With ``startup.arrivals = "after_virtual_bus"`` a *virtual bus* runs the timetable one scheduled
headway ahead of the first trip, and a stop's passengers start arriving once it has left: the
batches at ``t <= first scheduled departure from the stop - headway`` are empty. The first real bus
then finds about one headway's worth of riders, as every later bus does, instead of the queue that
built up since ``t = 0`` (researchers' "warm start"; the EXACT testbed starts its stops the same
way). The arrival draws are untouched: batch ``n`` of a stop is still the ``n``-th draw of its
seeded stream, so the passenger process of a seed is the same whatever a policy does, and the
start only decides from which batch on the draws count.

``warmup_s`` and ``measure_until_s`` bound what the measures count (see
:func:`safestop.sim.measure_window.window_tables`).
"""

from __future__ import annotations

from safestop.model.distributions import CountDistribution
from safestop.model.scenario import Scenario
from safestop.model.timetable import Timetable

__all__ = ["NO_ARRIVALS", "BatchDistributions", "arrival_start_s", "virtual_bus_s"]

NO_ARRIVALS = CountDistribution.point(0)


def virtual_bus_s(scenario: Scenario, timetable: Timetable) -> tuple[list[float], list[float]] | None:
    """The virtual bus's (arrival, ready) second at every stop, or None without a virtual-bus start.

    It runs the timetable one scheduled headway ahead of the first trip and holds ``virtual_hold_s``
    at every street stop (or every one of ``virtual_hold_stops``) before the one it reaches: at stop
    ``m`` it arrives at ``min_n arrival_s[n, m] - H + hold * (holding stops before m)`` and is ready
    to leave at ``min_n departure_s[n, m] - H`` plus the same. The holding strategies take it as the
    bus ahead of the first trip (the EXACT testbed's bus 0), so their first bus at a stop measures its
    forward headway from it.
    """
    if scenario.startup.arrivals == "from_start" or timetable.n_trips == 0:
        return None
    headway, hold = scenario.headway, scenario.startup.virtual_hold_s
    stops = scenario.startup.virtual_hold_stops
    arrivals = timetable.arrival_s.min(axis=0)
    readies = timetable.departure_s.min(axis=0)
    arr: list[float] = []
    ready: list[float] = []
    for m in range(len(readies)):
        upstream = max(m - 1, 0) if stops is None else sum(1 for s in set(stops) if s < m)
        # the order of arrival_start_s's formula before virtual_hold_stops, so its seconds round alike
        arr.append(float(arrivals[m]) - headway + hold * upstream)
        ready.append(float(readies[m]) - headway + hold * upstream)
    return arr, ready


def arrival_start_s(scenario: Scenario, timetable: Timetable) -> list[int] | None:
    """The last second at each stop without arrivals (batches at ``t <= start`` are empty); None: from 0 s.

    The virtual bus (:func:`virtual_bus_s`) is ready to leave stop ``m`` one scheduled headway
    before the first trip is scheduled to leave it, and ``virtual_hold_s`` later for every street
    stop it held at before ``m``: ``min_n departure_s[n, m] - H + virtual_hold_s * (m - 1)`` for a
    street stop ``m`` (every street stop holding), ``min_n departure_s[n, 0] - H`` at the depot
    (rounded to the second). With no trip, None.
    """
    virtual = virtual_bus_s(scenario, timetable)
    if virtual is None:
        return None
    return [int(round(ready)) for ready in virtual[1]]


class BatchDistributions:
    """The distribution of every arrival batch: the scenario's demand, and none before a stop's start.

    The plant's random draws (:class:`safestop.model.randomness.ExogenousProcess`) and the
    controller's expectations (:meth:`safestop.model.plant.PlantModel.batch_distribution`) both read
    this one object, so they cannot disagree. Distributions are cached by the demand's batch key.
    """

    def __init__(self, scenario: Scenario, timetable: Timetable) -> None:
        self._demand = scenario.demand
        self.start_s = arrival_start_s(scenario, timetable)
        """Each stop's first second of arrivals (None: every stop from 0 s)."""
        self._cache: dict[float, CountDistribution] = {}

    def at(self, stop: int, t_s: int) -> CountDistribution:
        """Distribution of the arrival batch at ``stop`` at the batch time ``t_s``."""
        if self.start_s is not None and t_s <= self.start_s[stop]:
            return NO_ARRIVALS
        key = self._demand.batch_key(t_s, stop)
        dist = self._cache.get(key)
        if dist is None:
            dist = self._demand.distribution_of_key(key)
            self._cache[key] = dist
        return dist
