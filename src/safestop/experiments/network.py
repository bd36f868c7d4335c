"""Compare policies on a whole network: a folder of scenarios, one a route, reported per route and in total.

``safestop gtfs import FEED --all --out DIR`` writes such a folder. :func:`compare_folder` runs
``compare`` on every scenario file of it (each into its own subfolder of the output, with its own
report), then adds up the routes seed by seed: the network's passenger-seconds and riders never
picked up under each policy, with 95% intervals, and each policy's paired difference from the
first (common random numbers hold on every route, so they hold for the sum).
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from safestop.errors import ConfigError
from safestop.stats import mean_ci

__all__ = ["network_scenarios", "network_totals", "compare_folder"]

TOTALS = ("passenger_seconds", "never_picked_up")


def network_scenarios(folder: Path) -> list[Path]:
    """The scenario files of a network folder (``*.toml``, by name); refuse a folder without any."""
    files = sorted(p for p in folder.glob("*.toml") if p.is_file())
    if not files:
        raise ConfigError(f"{folder} is a folder without scenario files (*.toml); give a scenario file, a built-in "
                          "name, or a folder of route scenarios (the GTFS import of a whole feed writes one)",
                          field="scenario")
    return files


def network_totals(per_route: dict[str, pd.DataFrame]) -> pd.DataFrame:
    """Sum each policy's runs over the routes, seed by seed, and give means with 95% intervals.

    ``per_route`` maps a route to its compare runs (``policy, seed, metric, value``). Returns
    ``policy, metric, mean, ci_low, ci_high, difference_pct, difference_ci_low, difference_ci_high``, the
    difference being the paired one from the first policy, in % of its total.
    """
    frames = [df[df["metric"].isin(TOTALS)].assign(route=route) for route, df in per_route.items()]
    runs = pd.concat(frames, ignore_index=True)
    total = runs.groupby(["policy", "metric", "seed"], sort=False)["value"].sum().reset_index()
    policies = list(dict.fromkeys(runs["policy"]))
    rows = []
    for metric in TOTALS:
        ref = total[(total["policy"] == policies[0]) & (total["metric"] == metric)].set_index("seed")["value"]
        for policy in policies:
            vals = total[(total["policy"] == policy) & (total["metric"] == metric)].set_index("seed")["value"]
            m, lo, hi = mean_ci(vals.to_numpy(float))
            paired = vals.reindex(ref.index).to_numpy(float)
            with np.errstate(divide="ignore", invalid="ignore"):
                pct = np.where(ref.to_numpy(float) > 0, 100.0 * (paired - ref.to_numpy(float)) / ref.to_numpy(float),
                               0.0)
            d, dlo, dhi = mean_ci(pct) if policy != policies[0] else (0.0, 0.0, 0.0)
            rows.append((policy, metric, m, lo, hi, d, dlo, dhi))
    return pd.DataFrame(rows, columns=["policy", "metric", "mean", "ci_low", "ci_high", "difference_pct",
                                       "difference_ci_low", "difference_ci_high"])


def compare_folder(folder: Path, out: Path, run_route: Callable[[str, Path], Any], *, key_text: str,
                   overwrite: bool = False, echo: Callable[[str], None] = print) -> pd.DataFrame:
    """Compare on every scenario of ``folder``: ``run_route(scenario_file, out / route)`` runs one route's compare.

    ``run_route`` returns the route's :class:`~safestop.experiments.compare.run.CompareResult`.
    Writes ``routes.csv`` (every route's means) and ``totals.csv`` (:func:`network_totals`) into ``out``,
    and returns the totals.
    """
    from safestop.io import atomic_write_text, claim_folder

    files = network_scenarios(folder)
    key = hashlib.sha256("\n".join([key_text, *(f.name for f in files)]).encode()).hexdigest()[:16]
    claim_folder(out, "compare", key=key, name=f"network {folder.name}", overwrite=overwrite)
    per_route: dict[str, pd.DataFrame] = {}
    means = []
    for n, path in enumerate(files):
        echo(f"route {n + 1} of {len(files)}: {path.name}")
        result = run_route(str(path), out / path.stem)
        per_route[path.stem] = result.to_pandas()
        stats = result.statistics()
        means.append(stats[stats["metric"].isin(TOTALS)].assign(route=path.stem))
    totals = network_totals(per_route)
    table = pd.concat(means, ignore_index=True)[["route", "policy", "metric", "mean", "ci_low", "ci_high", "runs"]]
    atomic_write_text(out / "routes.csv", table.to_csv(index=False))
    atomic_write_text(out / "totals.csv", totals.to_csv(index=False))
    return totals
