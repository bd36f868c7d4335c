"""Run the public EXACT testbed's homogeneous corridor under no control: departure-headway cv per stop.

The testbed (``Chaojing-Li/EXACT-EXperimental-Adaptive-Control-Testbed-for-Transit``) is not part of
safestop and this script does not import safestop: run it with a Python that has the testbed's
requirements (numpy, scipy, pyyaml), pointing ``--testbed`` at a checkout of the testbed. It builds
the testbed's own corridor (``Blueprint("homogeneous_one_route")``, ``Simulator``, ``DoNothing``),
sets numpy's global seed (and ``random``'s) to the episode's seed, runs one episode a seed and
measures what safestop's ``service.stops[m].headway_cv`` measures for ``corridor-35``: the
departure headways at each stop of the buses dispatched from 3000 s to 9000 s (20 buses, 19
headways), their sample sd over their mean. One JSON line a seed on stdout; with ``--summary`` the
mean ± 95% half-width over the seeds per stop at the end (stderr).

``--stops N`` shortens the corridor to N stops (the testbed's module constant ``stop_num``, which
its corridor reads when it is built): nothing at a stop depends on the stops after it (buses only
move on, riders arrive at each stop on their own, the holder holds 0 s), so the first N - 1 stops'
headways have the same distribution as on the 35-stop corridor, and an episode of 8 stops takes
seconds instead of minutes (docs/strategies.md, "The corridor").

Run: ``python benchmarks/exact_corridor.py --testbed DIR [--stops 35] [--seeds 0:5] [--summary]``.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import os
import random
import statistics
import sys
import time
import types
from pathlib import Path
from typing import Any

WINDOW = (3000, 9000)  # the measured buses' dispatch times, as corridor-35's measure window


def load_testbed(root: Path, stops: int) -> tuple[Any, Any, Any, Any, Any]:
    """The testbed's classes, with its corridor shortened to ``stops`` stops."""
    # the testbed reads its data files relative to its folder
    os.chdir(root / "busoperation")
    sys.path.insert(0, str(root / "busoperation"))
    # the RL agents' imports only: the no-control agent never calls them
    for name in ("torch", "torch_geometric", "torch_geometric.data", "torch_geometric.utils"):
        stub = types.ModuleType(name)
        stub.Data = stub.Tensor = type("Stub", (), {})
        stub.to_networkx = stub.to_undirected = lambda *a, **k: None
        sys.modules.setdefault(name, stub)
    import numpy as np
    import yaml
    from agent.do_nothing import DoNothing
    from setup import homo_one_route
    from setup.blueprint import Blueprint
    from simulator.simulator import Simulator

    homo_one_route.stop_num = stops
    homo_one_route.end_terminal = str(stops + 1)
    homo_one_route.visit_seq_stops = [str(x) for x in range(1, stops + 1)]
    homo_one_route.corridor_length = (stops + 1) * homo_one_route.spacing
    with open("config.yaml") as f:
        config = yaml.safe_load(f)
    return np, Blueprint, Simulator, DoNothing, config


def episode(testbed: tuple[Any, Any, Any, Any, Any], seed: int, stops: int, duration: int) -> dict[str, Any]:
    """One no-control episode: the departure-headway cv at stops 1 to ``stops - 1``."""
    np, blueprint_cls, simulator_cls, agent_cls, config = testbed
    np.random.seed(seed)
    random.seed(seed)
    run_config = {k: config[k] for k in ("episode_num", "hold_start_time", "hold_end_time", "has_schedule")}
    run_config.update(episode_duration=duration, metric_names=["headway_std"])
    blueprint = blueprint_cls("homogeneous_one_route")
    agent = agent_cls(config["agent_config"]["Do_Nothing"], blueprint)
    with contextlib.redirect_stdout(io.StringIO()):  # the testbed prints as it builds
        sim = simulator_cls(blueprint, agent, run_config)
    start = time.perf_counter()
    action: dict[Any, float] = {}
    for t in range(duration):
        snapshot = sim.step(t, action)
        action = agent.calculate_hold_time(snapshot)
        snapshot.record_holding_time(action)
    kept = [b for b in sim.total_buses
            if b.bus_log.dispatch_time is not None and WINDOW[0] <= b.bus_log.dispatch_time < WINDOW[1]]
    cv: dict[str, float | None] = {}
    for stop in range(1, stops):
        deps = sorted(b.bus_log.stop_departure_time[str(stop)] for b in kept
                      if str(stop) in b.bus_log.stop_departure_time)
        h = [b - a for a, b in zip(deps, deps[1:], strict=False)]
        cv[str(stop)] = statistics.stdev(h) / statistics.fmean(h) if len(h) > 2 else None
    return {"seed": seed, "stops": stops, "buses": len(kept), "secs": time.perf_counter() - start, "dep_cv": cv}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--testbed", type=Path, required=True, help="a checkout of the EXACT testbed")
    parser.add_argument("--stops", type=int, default=35)
    parser.add_argument("--seeds", default="0:5", help="first:last (exclusive)")
    parser.add_argument("--duration", type=int, default=10800, help="episode seconds (the testbed's: 10800)")
    parser.add_argument("--summary", action="store_true")
    ns = parser.parse_args()
    first, last = (int(x) for x in ns.seeds.split(":"))
    testbed = load_testbed(ns.testbed, ns.stops)
    rows = []
    for seed in range(first, last):
        row = episode(testbed, seed, ns.stops, ns.duration)
        rows.append(row)
        print(json.dumps(row), flush=True)
    if ns.summary and len(rows) > 1:
        for stop in range(1, ns.stops):
            v = [r["dep_cv"][str(stop)] for r in rows if r["dep_cv"][str(stop)] is not None]
            half = 1.96 * statistics.stdev(v) / math.sqrt(len(v))
            print(f"stop {stop}: {statistics.fmean(v):.4f} ± {half:.4f} ({len(v)} episodes)", file=sys.stderr)


if __name__ == "__main__":
    main()
