"""Seeded, policy-independent random streams (common random numbers).

One :class:`numpy.random.SeedSequence` per run is spawned into independent streams: one per stop
for passenger arrivals, one per bus for alighting draws, one per bus for traffic factors, one per bus
for boarding times (``boarding.board_time_s``), one per stop for the destinations of the riders who
board there (origin-destination alighting). The n-th draw of a stream is always used for the same
event (the n-th arrival batch at a stop, the n-th stop visit of a bus, the n-th trip of a bus, the
n-th boarding a bus's door starts, the n-th rider to board at a stop), so two policies on one seed
see the same passengers whatever they do.
"""

from __future__ import annotations

import math

import numpy as np

from safestop.errors import ConfigError
from safestop.model.distributions import CountDistribution
from safestop.model.scenario import Scenario
from safestop.model.startup import BatchDistributions
from safestop.model.timetable import build_timetable

__all__ = ["ExogenousProcess", "check_seed"]

_BLOCK = 256


def check_seed(seed: object) -> int:
    """Accept only non-negative ints, as Gymnasium's seeding does."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or int(seed) < 0:
        raise ConfigError(f"seed must be a non-negative integer, got {seed!r}")
    return int(seed)


class _UniformStream:
    """Uniform draws from one generator, indexed: draw n is the same whatever is asked first."""

    def __init__(self, seq: np.random.SeedSequence) -> None:
        self._rng = np.random.Generator(np.random.PCG64(seq))
        self._drawn = np.empty(0)

    def __getitem__(self, n: int) -> float:
        while n >= self._drawn.shape[0]:
            self._drawn = np.concatenate((self._drawn, self._rng.random(_BLOCK)))
        return float(self._drawn[n])


class ExogenousProcess:
    """Everything random in a run: arrival batches, alighting draws and traffic factors."""

    def __init__(self, scenario: Scenario, seed: int) -> None:
        self.seed = check_seed(seed)
        self._scenario = scenario
        root = np.random.SeedSequence(self.seed)
        # children 0-2 are the SeedSequences spawn(3) gave, so their draws are unchanged
        arrivals, alighting, traffic, destinations, boarding = root.spawn(5)
        n_buses = scenario.timetable.buses
        self._arrival = [_UniformStream(s) for s in arrivals.spawn(scenario.n_stops)]
        self._alight = [_UniformStream(s) for s in alighting.spawn(n_buses)]
        self._traffic = [_UniformStream(s) for s in traffic.spawn(n_buses)]
        # one stream per stop: the k-th rider to board at stop m (every bus) takes uniform k of it,
        # so a destination belongs to the passenger whatever the policy (common random numbers)
        self._destination = ([_UniformStream(s) for s in destinations.spawn(scenario.n_stops)]
                             if scenario.alighting.od is not None else [])
        self._board = [_UniformStream(s) for s in boarding.spawn(n_buses)]
        self._alight_dist = scenario.alighting.distribution()
        # the demand and the virtual-bus start (which empties early batches; it draws nothing)
        self._batches = BatchDistributions(scenario, build_timetable(scenario))

    def batch_distribution(self, stop: int, t_s: int) -> CountDistribution:
        """Distribution of the arrival batch at ``stop`` at time ``t_s`` (the same as ``PlantModel``'s)."""
        return self._batches.at(stop, t_s)

    def arrivals(self, stop: int, t_s: int) -> int:
        """Passengers arriving at ``stop`` at ``t_s`` (0 unless ``t_s`` is a batch time)."""
        period = self._scenario.demand.period_s
        if t_s % period:
            return 0
        return self.batch_distribution(stop, t_s).quantile(self._arrival[stop][t_s // period])

    def alighting(self, bus: int, visit: int, dist: CountDistribution | None = None) -> int:
        """The alighting draw of ``bus``'s ``visit``-th stop arrival (before the on-board cap).

        ``dist`` is the draw's distribution when it is not the scenario's one for every stop
        (alighting shares); the uniform behind the draw is the visit's whatever the distribution.
        """
        return (dist or self._alight_dist).quantile(self._alight[bus][visit])

    def destination(self, stop: int, rider: int, dist: CountDistribution) -> int:
        """The stop where the ``rider``-th boarder at ``stop`` (from 0, every bus) alights; ``dist`` its od row."""
        return dist.quantile(self._destination[stop][rider])
    def boarding_done(self, bus: int, n: int, elapsed_s: int, dist: CountDistribution) -> bool:
        """Whether ``bus``'s ``n``-th boarding is complete after ``elapsed_s`` seconds of door time.

        The rider's boarding time is ``dist``'s quantile of uniform ``n`` of the bus's boarding stream,
        drawn for the boarding whoever the rider is (as the alighting draw is the visit's).
        """
        return elapsed_s >= dist.quantile(self._board[bus][n])

    def traffic(self, bus: int, ordinal: int) -> float:
        """Traffic factor of ``bus``'s ``ordinal``-th trip."""
        cfg = self._scenario.traffic
        if cfg.distribution == "fixed":
            return cfg.factor_mps
        u = self._traffic[bus][ordinal]
        if cfg.distribution == "lognormal":
            from statistics import NormalDist

            # The C library's scalar functions, not numpy's: numpy's float64 exp and log take its own
            # AVX-512 kernels on CPUs that have them and the C library's elsewhere, and the two differ
            # in the last bit for some arguments (docs/model.md, "Floating point").
            sigma2 = math.log1p(cfg.cv**2)
            mu = math.log(cfg.factor_mps) - sigma2 / 2.0
            c = math.exp(mu + math.sqrt(sigma2) * NormalDist().inv_cdf(min(max(u, 1e-12), 1 - 1e-12)))
        else:
            half = cfg.factor_mps * cfg.cv * math.sqrt(3.0)
            c = cfg.factor_mps - half + 2.0 * half * u
        return float(np.clip(c, cfg.min_mps, self._scenario.max_traffic_mps))
