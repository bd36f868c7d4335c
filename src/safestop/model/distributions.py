"""Discrete distributions of passenger counts: the paper's finite sets with their probabilities.

A :class:`CountDistribution` is a probability mass function over non-negative integers. It is
used both to draw (by inverse transform of one uniform, so that the k-th draw of a stream is the
same whatever else the run does) and, by the look-ahead controller, to take exact expectations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

__all__ = ["CountDistribution", "binomial_pmf", "poisson_pmf"]


@dataclass(frozen=True, eq=False)
class CountDistribution:
    """A pmf over the integers ``values`` (sorted, distinct) with probabilities ``probs``."""

    values: NDArray[np.int64]
    probs: NDArray[np.float64]

    @classmethod
    def from_cdf(cls, values: list[int], cdf: list[float]) -> CountDistribution:
        """Build from the paper's form: values and cumulative probabilities ending at 1."""
        c = np.asarray(cdf, dtype=float)
        probs = np.diff(np.concatenate(([0.0], c)))
        return cls.from_pmf(values, list(probs))

    @classmethod
    def from_pmf(cls, values: list[int], probs: list[float]) -> CountDistribution:
        """Build from values and probabilities (merging equal values, dropping zero mass)."""
        acc: dict[int, float] = {}
        for v, p in zip(values, probs, strict=True):
            if p > 0.0:
                acc[int(v)] = acc.get(int(v), 0.0) + float(p)
        keys = sorted(acc)
        vals = np.array(keys, dtype=np.int64)
        ps = np.array([acc[k] for k in keys], dtype=float)
        ps = ps / ps.sum()
        return cls(vals, ps)

    @classmethod
    def point(cls, value: int) -> CountDistribution:
        """The distribution that is ``value`` with certainty."""
        return cls(np.array([value], dtype=np.int64), np.array([1.0]))

    @cached_property
    def cdf(self) -> NDArray[np.float64]:
        """Cumulative probabilities, the last forced to exactly 1."""
        c = np.cumsum(self.probs)
        c[-1] = 1.0
        return c

    @property
    def mean(self) -> float:
        """Expected value."""
        return float(np.dot(self.values, self.probs))

    def quantile(self, u: float) -> int:
        """The value whose cdf first reaches ``u`` (inverse transform sampling)."""
        return int(self.values[int(np.searchsorted(self.cdf, u, side="right"))]) if u < 1.0 else int(
            self.values[-1]
        )

    def sum_of(self, other: CountDistribution) -> CountDistribution:
        """Distribution of the sum of an independent draw from ``self`` and one from ``other``."""
        vals: dict[int, float] = {}
        for v1, p1 in zip(self.values, self.probs, strict=True):
            for v2, p2 in zip(other.values, other.probs, strict=True):
                k = int(v1 + v2)
                vals[k] = vals.get(k, 0.0) + float(p1 * p2)
        return CountDistribution.from_pmf(list(vals), list(vals.values()))

    def repeated(self, copies: float) -> CountDistribution:
        """Sum of ``floor(copies)`` draws plus one more with probability ``frac(copies)``.

        This is how a demand multiplier scales the paper's discrete batches: the mean scales by
        ``copies`` exactly and the result stays a finite discrete distribution.
        """
        whole = int(np.floor(copies))
        frac = float(copies - whole)
        base = CountDistribution.point(0)
        for _ in range(whole):
            base = base.sum_of(self)
        if frac <= 1e-12:
            return base
        extra = base.sum_of(self)
        values = list(base.values) + list(extra.values)
        probs = list(base.probs * (1.0 - frac)) + list(extra.probs * frac)
        return CountDistribution.from_pmf(values, probs)


def poisson_pmf(mean: float, tail: float = 1e-12) -> CountDistribution:
    """Poisson(mean) truncated where the remaining tail mass is below ``tail``, renormalised."""
    if mean <= 0.0:
        return CountDistribution.point(0)
    probs = [math.exp(-mean)]  # the C library's exp, whatever numpy's CPU dispatch (docs/model.md)
    total = probs[0]
    k = 0
    while 1.0 - total > tail and k < 10_000:
        k += 1
        probs.append(probs[-1] * mean / k)
        total += probs[-1]
    return CountDistribution.from_pmf(list(range(len(probs))), probs)


def binomial_pmf(n: int, p: float) -> CountDistribution:
    """Binomial(n, p): how many of ``n`` riders alight when each does with probability ``p``."""
    from scipy.stats import binom

    if n <= 0 or p <= 0.0:
        return CountDistribution.point(0)
    if p >= 1.0:
        return CountDistribution.point(int(n))
    k = np.arange(int(n) + 1)
    return CountDistribution.from_pmf(k.tolist(), binom.pmf(k, int(n), float(p)).tolist())
