"""A sweep over a whole network: the same sweep on every route of a folder, per route and in total.

``safestop gtfs import FEED --all --out DIR`` writes a folder of scenarios, one a route. A sweep
whose ``scenario`` is such a folder (or ``sweep run --scenario DIR``) runs the sweep on each
route's scenario into its own result store, ``OUT/<route>`` (resumable, reportable with ``sweep
report OUT/<route>`` as any sweep), and adds the routes up: ``OUT/routes.csv`` has each route's
mean and 95% interval of the network measures for every parameter point and policy,
``OUT/totals.csv`` the routes summed seed by seed (common random numbers hold on every route, so
the network's total is paired across policies as each route is). A parameter point counts in the
total only for the seeds every route has done.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import pandas as pd

from safestop.experiments.network import TOTALS, network_scenarios
from safestop.experiments.sweep.plan import SweepPlan, plan_sweep
from safestop.experiments.sweep.report import runs_table
from safestop.experiments.sweep.spec import SweepFile
from safestop.experiments.sweep.store import ResultStore
from safestop.stats import mean_ci

__all__ = ["NETWORK_FILE", "network_key", "network_plans", "network_tables", "read_network", "write_network"]

NETWORK_FILE = "network.json"
"""Written into a network sweep's output folder: the routes (subfolders) and the scenario folder."""


def network_plans(sweep: SweepFile, source: str, text: str, scenarios: Path) -> list[tuple[str, SweepPlan]]:
    """The sweep's plan on every scenario file of ``scenarios`` (by name), each route its own base."""
    plans = []
    for path in network_scenarios(scenarios):
        one = sweep.model_copy(update={"scenario": path.name})  # the sweep's hash names the file, not its folder
        plans.append((path.stem, plan_sweep(one, f"{source} on {path.name}", text, path.parent)))
    return plans


def network_key(plans: list[tuple[str, SweepPlan]]) -> str:
    """A hash of the routes' sweeps: the output folder of another network or sweep is refused."""
    return hashlib.sha256("\n".join(f"{r} {p.sweep_hash}" for r, p in plans).encode()).hexdigest()[:16]


def write_network(out: Path, scenarios: Path, plans: list[tuple[str, SweepPlan]]) -> None:
    """Mark ``out`` as a network sweep's folder (after its routes' stores exist)."""
    from safestop.io import atomic_write_text

    atomic_write_text(out / NETWORK_FILE, json.dumps({"scenarios": scenarios.name, "routes": [r for r, _ in plans]},
                                                     indent=1) + "\n")


def read_network(folder: Path) -> list[str] | None:
    """The routes of a network sweep's folder, or None if ``folder`` is not one."""
    path = folder / NETWORK_FILE
    if not path.is_file():
        return None
    routes = json.loads(path.read_text(encoding="utf-8"))["routes"]
    return [str(r) for r in routes]


def network_tables(out: Path, routes: list[str]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(routes, totals): each route's means of the network measures, and the routes added up seed by seed.

    Both have a row per parameter point, policy and measure (``passenger_seconds``,
    ``never_picked_up``) with the mean over seeds and its 95% interval; ``routes`` also names the
    route, ``totals`` says over how many seeds (those done on every route).
    """
    frames: list[pd.DataFrame] = []
    swept: list[str] = []
    for route in routes:
        table, _, plan = runs_table(ResultStore(out / route))
        swept = list(dict.fromkeys([*swept, *plan["swept"]]))
        done = table[table["status"] == "done"]
        frames.append(done[["policy", "policy_params", *plan["swept"], "seed", *TOTALS]].assign(route=route))
    runs = pd.concat(frames, ignore_index=True)
    point = ["policy", "policy_params", *swept]
    for name in swept:  # a parameter is one column over the routes (JSON text where types differ)
        runs[name] = runs[name].astype("string").fillna("")
    rows: list[dict[str, Any]] = []
    for keys, frame in runs.groupby(["route", *point], sort=False, dropna=False):
        values = dict(zip(["route", *point], keys, strict=True))
        for metric in TOTALS:
            m, lo, hi = mean_ci(frame[metric].to_numpy(float))
            rows.append({**values, "metric": metric, "mean": m, "ci_low": lo, "ci_high": hi, "runs": len(frame)})
    per_route = pd.DataFrame(rows)
    counts = runs.groupby([*point, "seed"], sort=False, dropna=False)["route"].nunique()
    summed = runs.groupby([*point, "seed"], sort=False, dropna=False)[list(TOTALS)].sum()
    summed = summed[counts == len(routes)].reset_index()
    rows = []
    for keys, frame in summed.groupby(point, sort=False, dropna=False):
        values = dict(zip(point, keys if isinstance(keys, tuple) else (keys,), strict=True))
        for metric in TOTALS:
            m, lo, hi = mean_ci(frame[metric].to_numpy(float))
            rows.append({**values, "metric": metric, "mean": m, "ci_low": lo, "ci_high": hi, "seeds": len(frame)})
    totals = pd.DataFrame(rows, columns=[*point, "metric", "mean", "ci_low", "ci_high", "seeds"])
    return per_route, totals
