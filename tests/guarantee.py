"""The guarantee of issue 11: on a real loop the controller does no worse than the timetable.

For one scenario, :func:`check` runs the timetable-following ``baseline`` and ``lookahead`` (5 s
horizon) over the whole service day on paired seeds (common random numbers) and says whether
``lookahead``'s passenger-seconds are worse than the baseline's beyond the 95% interval of the
paired difference, and whether it leaves more riders never picked up beyond it.

Run as a script for the table of every loop pattern of the shipped feeds (docs/gtfs.md, "The
guarantee today"; several minutes), or of every out-and-back route (``--kind out-and-back``, one
cycle a bus, the route's default import; about two minutes a route)::

    PYTHONPATH=src:tests python tests/guarantee.py [--seeds 3] [--kind loop|out-and-back|all] [--feed cairns]
        [--route 2940] [--late-from 0]

``--late-from S`` runs every import with ``operations.late_from_s = S`` (docs/model.md), the rule the
imports do not use under SPEC.md.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from safestop.gtfs.importer import import_route, list_routes, load_feed, route_kinds
from safestop.model.scenario import Scenario
from safestop.policies import make_policy
from safestop.sim.simulator import BuiltinPlant, simulate
from safestop.stats import mean_ci

FEEDS = Path(__file__).parent / "data" / "gtfs"


def rules_present(scenario: Scenario) -> dict[str, bool]:
    """Which of issue 11's model rules this checkout's scenario has (they are merged from other branches)."""
    return {
        "late_dwell": "max_late_dwell_s" in type(scenario.operations).model_fields,
        "segment_speeds": "segment_speeds_mps" in type(scenario.route).model_fields,
    }


@dataclass(frozen=True)
class Verdict:
    """Baseline against lookahead on one scenario, paired by seed."""

    name: str
    seeds: int
    duration_s: int
    baseline_pax_s: tuple[float, float, float]
    lookahead_pax_s: tuple[float, float, float]
    difference_pct: tuple[float, float, float]
    """lookahead less baseline passenger-seconds, in % of the baseline's, paired by seed (positive: worse)."""
    baseline_never: tuple[float, float, float]
    lookahead_never: tuple[float, float, float]
    never_difference: tuple[float, float, float]
    """lookahead less baseline riders never picked up, paired by seed."""

    @property
    def passenger_seconds_hold(self) -> bool:
        """lookahead is not worse beyond the interval: the paired difference's interval reaches 0 or below."""
        return self.difference_pct[1] <= 0.0 or not np.isfinite(self.difference_pct[1])

    @property
    def never_served_hold(self) -> bool:
        """lookahead leaves no more riders never picked up beyond the interval."""
        return self.never_difference[1] <= 0.0 or not np.isfinite(self.never_difference[1])

    @property
    def holds(self) -> bool:
        """Both halves of the guarantee."""
        return self.passenger_seconds_hold and self.never_served_hold


def check(scenario: Scenario, seeds: int = 3, duration_s: int | None = None, name: str = "") -> Verdict:
    """Run both policies on seeds 0 .. seeds-1 over ``duration_s`` (default: the whole service)."""
    base, look = [], []
    for seed in range(seeds):
        for out, policy in ((base, make_policy("baseline")), (look, make_policy("lookahead", horizon_s=5))):
            result = simulate(policy, BuiltinPlant(scenario), seed=seed, duration_s=duration_s, record_timing=False)
            totals = result.summary["totals"]
            out.append((totals["passenger_seconds"], totals["never_picked_up"]))
    b, lk = np.array(base, dtype=float), np.array(look, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        diff_pct = np.where(b[:, 0] > 0, 100.0 * (lk[:, 0] - b[:, 0]) / b[:, 0], 0.0)
    return Verdict(
        name=name or scenario.name, seeds=seeds, duration_s=duration_s or scenario.timetable.service_span_s,
        baseline_pax_s=mean_ci(b[:, 0]), lookahead_pax_s=mean_ci(lk[:, 0]), difference_pct=mean_ci(diff_pct),
        baseline_never=mean_ci(b[:, 1]), lookahead_never=mean_ci(lk[:, 1]),
        never_difference=mean_ci(lk[:, 1] - b[:, 1]),
    )


def shipped_loops() -> list[tuple[str, str, int]]:
    """(feed file, route_id, pattern) of every loop pattern of the feeds in tests/data/gtfs."""
    out = []
    for path in sorted(FEEDS.glob("*.zip")):
        fd = load_feed(path)
        out += [(path.name, r.route_id, r.pattern) for r in list_routes(fd)]
    return out


def shipped_out_and_back(feed_filter: str = "") -> list[tuple[str, str, str]]:
    """(feed file, route_id, "") of every out-and-back route of the feeds in tests/data/gtfs (default imports)."""
    out = []
    for path in sorted(FEEDS.glob("*.zip")):
        if feed_filter and feed_filter not in path.name:
            continue
        fd = load_feed(path)
        out += [(path.name, k.route_id, "") for k in route_kinds(fd) if k.kind == "out-and-back"]
    return out


def _ci(t: tuple[float, float, float], digits: int = 0) -> str:
    m, lo, hi = t
    return f"{m:,.{digits}f} [{lo:,.{digits}f}, {hi:,.{digits}f}]"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--kind", choices=("loop", "out-and-back", "all"), default="loop",
                        help="loop patterns (docs/gtfs.md's first table), out-and-back routes (the second), or both")
    parser.add_argument("--feed", default="", help="only the feeds whose file name contains this")
    parser.add_argument("--route", default="", help="only this route_id (e.g. 2940, 110-423)")
    parser.add_argument("--late-from", type=int, default=None,
                        help="run each import with operations.late_from_s set to this (docs/model.md; default: "
                             "as imported, SPEC.md's rule)")
    args = parser.parse_args(argv)
    cases: list[tuple[str, str, int | str]] = []
    if args.kind in ("loop", "all"):
        cases += [c for c in shipped_loops() if args.feed in c[0]]
    if args.kind in ("out-and-back", "all"):
        cases += list(shipped_out_and_back(args.feed))
    if args.route:
        cases = [c for c in cases if c[1] == args.route]
    print("| feed | route, pattern | trips | service (h) | baseline pax-s | lookahead pax-s | lookahead vs baseline "
          "(%) | never picked up, baseline | lookahead | holds |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for feed, route, pattern in cases:
        name = f"{route} p{pattern}" if pattern != "" else f"{route} (out and back)"
        try:
            imp = import_route(FEEDS / feed, route, pattern=None if pattern == "" else str(pattern))
        except Exception as exc:  # the import refuses some patterns; the table says why
            print(f"| {feed} | {name} | | | import refused: {exc} | | | | | |")
            sys.stdout.flush()
            continue
        sc = imp.scenario
        if args.late_from is not None:
            sc = Scenario.from_dict({**sc.model_dump(), "operations": {**sc.operations.model_dump(),
                                                                       "late_from_s": args.late_from}})
        v = check(sc, args.seeds, name=name)
        verdict = "yes" if v.holds else ("no: pax-s" if not v.passenger_seconds_hold else "no: never served")
        print(f"| {feed} | {name} | {len(sc.timetable.trips or [])} | {v.duration_s / 3600:.1f} | "
              f"{_ci(v.baseline_pax_s)} | {_ci(v.lookahead_pax_s)} | {_ci(v.difference_pct, 1)} | "
              f"{_ci(v.baseline_never, 1)} | {_ci(v.lookahead_never, 1)} | {verdict} |")
        sys.stdout.flush()


if __name__ == "__main__":
    main()
