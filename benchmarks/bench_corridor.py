"""The EXACT testbed's corridor (``corridor-35`` as shipped): headway cv per stop, waits and holds.

Runs the built-in ``corridor-35`` exactly as every command runs it (``scenario_for``: the policy's
mode, and with the warm start a virtual bus that holds as the policy's buses) under

- ``no-control``;
- ``forward-headway`` measured between ready seconds (the testbed's ``rtd`` base), slack 30 s, at
  gains 0.4 and 0.8;
- the same at gain 0.4 with the testbed's two other readings, each alone and both together:
  ``only_between_buses`` (hold only a bus with a bus ahead and one behind on the route) and
  ``board_during_hold=false`` (a held bus boards nobody new);
- ``schedule-holding`` (Xuan, Argote and Daganzo's simple control, the testbed's example: f = 0.2,
  slack 10 s) in its ready form and its arrival form;

for several seeds, and prints two tables (docs/strategies.md, "The corridor"): per policy the
departure-headway cv at stops 4, 10, 20 and 35, the largest from stop 10 on, the riders' mean
wait, the mean hold a visit (the holds the rule decided at the measured trips' visits) and the
share of visits held; then the departure-headway cv at every stop. Mean ± 95% half-width over
the runs. The testbed's figures beside them were measured by running the testbed itself (its
homogeneous corridor, 3 h, the buses dispatched from 3000 s to 9000 s; see docs/strategies.md).

Run: ``python benchmarks/bench_corridor.py [--runs 12] [--workers 2] [--policies all|check|no-control]``.
``--policies check`` runs only no-control and forward-headway at gains 0.4 and 0.8 (the checks of
issue 23), ``--policies no-control`` only no-control; ``--stops N --hours H`` runs a shorter
corridor (``--hours 4`` keeps the measure window: a seed's first N - 1 stops are then those of
``corridor-35`` on that seed, second for second, so ``--stops 8 --hours 4 --policies no-control
--runs 200`` measures stops 1-7 of ``corridor-35`` on 200 seeds in a fraction of the time);
``--save FILE.csv`` keeps every finished run's row there and runs only the ones missing (on a busy
machine the full set takes an hour).
"""

from __future__ import annotations

import argparse
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

import numpy as np
import pandas as pd

from safestop.model.builtin import builtin_scenario, corridor_scenario
from safestop.model.plant import PlantModel
from safestop.plants.builtin import BuiltinPlant
from safestop.policies import make_policy
from safestop.policies.holding import HoldingPolicy, scenario_for
from safestop.sim.measure_window import measured_trips
from safestop.sim.simulator import simulate
from safestop.stats import mean_ci

STOPS_SHOWN = (4, 10, 20, 35)
FH = {"slack_s": 30, "measure_at": "ready"}
POLICIES: list[tuple[str, str, dict[str, Any]]] = [
    ("no-control", "no-control", {}),
    ("forward-headway gain 0.4", "forward-headway", {"gain": 0.4, **FH}),
    ("forward-headway gain 0.8", "forward-headway", {"gain": 0.8, **FH}),
    ("fh 0.4, only between buses", "forward-headway", {"gain": 0.4, **FH, "only_between_buses": True}),
    ("fh 0.4, boards nobody new", "forward-headway", {"gain": 0.4, **FH, "board_during_hold": False}),
    ("fh 0.4, both (the testbed)", "forward-headway",
     {"gain": 0.4, **FH, "only_between_buses": True, "board_during_hold": False}),
    ("schedule-holding, ready", "schedule-holding", {"gain": 0.2, "slack_s": 10, "measure_at": "ready"}),
    ("schedule-holding, arrival", "schedule-holding", {"gain": 0.2, "slack_s": 10, "measure_at": "arrival"}),
]
CHECK = ("no-control", "forward-headway gain 0.4", "forward-headway gain 0.8")


def run(args: tuple[str, str, dict[str, Any], int, int, float]) -> dict[str, Any]:
    """One run: the per-stop departure-headway cvs, the mean wait and the mean decided hold of the measured trips."""
    label, name, params, seed, stops, hours = args
    policy = make_policy(name, **params)
    base = builtin_scenario("corridor-35") if (stops, hours) == (35, 4.0) else corridor_scenario(stops, hours)
    sc = scenario_for(base, policy)
    result = simulate(policy, BuiltinPlant(sc), seed=seed, record_timing=False)
    model = PlantModel(sc)
    keep = measured_trips(model)
    route = result.summary["service"]["route"]
    out: dict[str, Any] = {"policy": label, "seed": seed, "mean wait (s)": route["mean_wait_s"]}
    for stop in range(1, model.n_stops):
        out[f"cv {stop}"] = result.summary["service"]["stops"][stop]["headway_cv"]
    if isinstance(policy, HoldingPolicy):
        trip_of_bus = [model.timetable.trip_of(b, 0) for b in range(model.n_buses)]
        holds = [d for bus, _, _, d in policy.holds if trip_of_bus[bus] is not None and keep[trip_of_bus[bus]]]
        out["hold a visit (s)"] = float(np.mean(holds)) if holds else float("nan")
        out["held share"] = float(np.mean(np.asarray(holds) > 0)) if holds else float("nan")
    else:
        out["hold a visit (s)"] = 0.0
        out["held share"] = 0.0
    return out


def cell(frame: pd.DataFrame, col: str, digits: int = 3) -> str:
    m, lo, hi = mean_ci(frame[col].astype(float).tolist())
    return f"{m:.{digits}f} ± {(hi - lo) / 2:.{digits}f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=12)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--stops", type=int, default=35)
    parser.add_argument("--hours", type=float, default=4.0)
    parser.add_argument("--policies", choices=("all", "check", "no-control"), default="all")
    parser.add_argument("--save", help="CSV file: each finished run's row is appended, and runs found there are "
                                       "not run again (a long measurement survives a stop)")
    ns = parser.parse_args()
    subset = {"all": [p[0] for p in POLICIES], "check": list(CHECK), "no-control": ["no-control"]}[ns.policies]
    chosen = [p for p in POLICIES if p[0] in subset]
    tasks = [(label, name, params, seed, ns.stops, ns.hours) for label, name, params in chosen
             for seed in range(ns.runs)]
    done = pd.read_csv(ns.save) if ns.save and os.path.exists(ns.save) else pd.DataFrame()
    have = set(zip(done["policy"], done["seed"], strict=True)) if len(done) else set()
    # seed by seed, so that a stopped measurement has every policy on its first seeds
    todo = sorted((t for t in tasks if (t[0], t[3]) not in have), key=lambda t: t[3])
    print(f"load average at start: {' '.join(f'{x:.2f}' for x in os.getloadavg())}; "
          f"{len(tasks) - len(todo)} runs from {ns.save}" if ns.save else
          f"load average at start: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    start = time.perf_counter()
    found = [done]
    with ProcessPoolExecutor(max_workers=ns.workers) as pool:
        futures = [pool.submit(run, t) for t in todo]
        for future in as_completed(futures):
            row = pd.DataFrame([future.result()])
            found.append(row)
            if ns.save:
                row.to_csv(ns.save, mode="a", header=not os.path.exists(ns.save), index=False)
    rows = pd.concat([f for f in found if len(f)], ignore_index=True)
    rows = rows[[(p, s) in {(t[0], t[3]) for t in tasks} for p, s in zip(rows["policy"], rows["seed"], strict=True)]]
    print(f"corridor-{ns.stops}, {ns.hours:g} h, {ns.runs} runs per policy (seeds 0-{ns.runs - 1}), "
          f"{time.perf_counter() - start:.0f} s wall; load average at the end: "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}; mean ± 95% half-width over the runs")
    shown = [s for s in STOPS_SHOWN if s <= ns.stops]
    header = ["policy"] + [f"cv {s}" for s in shown] + ["largest cv 10+ (worst run)", "mean wait (s)",
                                                          "hold a visit (s)", "held (%)"]
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for label, _, _ in chosen:
        mine = rows[rows["policy"] == label]
        cols = [f"cv {s}" for s in range(10, ns.stops + 1)]
        worst = mine[cols].max(axis=1) if cols else pd.Series([np.nan])
        print("| " + " | ".join([label] + [cell(mine, f"cv {s}") for s in shown]
                                + [f"{worst.mean():.3f} ({worst.max():.3f})" if cols else "-",
                                   cell(mine, "mean wait (s)", 0),
                                   cell(mine, "hold a visit (s)", 1), f"{100 * mine['held share'].mean():.0f}"])
              + " |")
    print()
    print("departure-headway cv per stop (mean over the runs)")
    print("| stop | " + " | ".join(label for label, _, _ in chosen) + " |")
    print("|" + "---|" * (len(chosen) + 1))
    for stop in range(1, ns.stops + 1):
        means = [rows.loc[rows["policy"] == label, f"cv {stop}"].astype(float).mean() for label, _, _ in chosen]
        print(f"| {stop} | " + " | ".join(f"{m:.3f}" for m in means) + " |")


if __name__ == "__main__":
    main()
