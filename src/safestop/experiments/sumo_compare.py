"""The controller against the baseline on SUMO, at several traffic levels and seeds.

    python -m safestop.cli.sumo_compare --scenario bellaire --seeds 10 --out out/sumo-compare

writes ``runs.csv`` (one row per run) and ``comparison.md`` (the table of ``docs/sumo.md``) into
the output folder, atomically. Both policies see the same passengers for a seed (common random
numbers) and the same SUMO seed.
"""

from __future__ import annotations

import pandas as pd

from safestop.errors import FieldError
from safestop.experiments.runner import RunSpec, run, validate_all
from safestop.model.builtin import load_scenario
from safestop.model.scenario import Scenario
from safestop.policies import policy_class

__all__ = ["compare_on_sumo", "comparison_markdown"]


def _spec(scenario: Scenario, name: str, horizon_s: int, seed: int, duration_s: int | None, traffic: str) -> RunSpec:
    """The run spec of one policy on one seed and traffic level (the horizon applies to look-ahead policies)."""
    params = {"horizon_s": horizon_s} if name == "lookahead" else {}
    return RunSpec.of(scenario, name, params, seed=seed, duration_s=duration_s, backend="sumo", traffic=traffic)


def compare_on_sumo(
    scenario_name: str, traffic_levels: list[str], seeds: list[int], *, controller: str = "lookahead",
    horizon_s: int = 5, duration_s: int | None = None,
) -> pd.DataFrame:
    """One row per (traffic, policy, seed) with the run's headline measures."""
    from safestop.plants.sumo.plant import SumoPlant

    try:
        policy_class(controller)
    except FieldError as exc:
        raise exc.at("controller") from None
    sc = load_scenario(scenario_name)
    specs = [_spec(sc, name, horizon_s, seed, duration_s, traffic) for traffic in traffic_levels for seed in seeds
             for name in ("baseline", controller)]
    validate_all(specs)
    rows = []
    for spec in specs:
        traffic, seed, name = spec.traffic, spec.seed, spec.policy
        output = run(spec)
        res, plant = output.result, output.plant
        summ = res.summary
        deps = res.tables["departures"]
        done = deps[deps["departure_s"].notna() & deps["scheduled_departure_s"].notna()]
        delay = (done["departure_s"].astype("int64") - done["scheduled_departure_s"].astype("int64"))
        row = {
            "traffic": traffic, "policy": name, "seed": seed,
            "passenger_seconds": summ["totals"]["passenger_seconds"],
            "left_behind": summ["totals"]["left_behind"],
            "early_departures": sum(b["departures_before_schedule"] for b in summ["buses"]),
            "departure_delay_mean_s": float(delay.mean()) if len(delay) else float("nan"),
            "departure_delay_max_s": float(delay.max()) if len(delay) else float("nan"),
            "decision_mean_ms": summ["decisions"]["mean_ms"],
            "decision_max_ms": summ["decisions"]["max_ms"],
        }
        for stop in summ["stops"]:
            row[f"ps_stop{stop['stop']}"] = stop["passenger_seconds"]
        assert isinstance(plant, SumoPlant)  # every spec runs on the sumo backend (_spec)
        speeds = plant.speeds()
        moving = speeds[speeds["mode"] == "move"]
        row["achieved_over_commanded"] = float(
            moving["achieved_speed_mps"].sum() / max(moving["commanded_speed_mps"].sum(), 1e-9))
        rows.append(row)
    return pd.DataFrame(rows)


def comparison_markdown(runs: pd.DataFrame, controller: str) -> str:
    """Format the table of docs/sumo.md: means over seeds, cut of passenger-seconds against the baseline."""
    stop_cols = sorted(c for c in runs.columns if c.startswith("ps_stop"))
    lines = [
        "| traffic | baseline pax-s | controller pax-s | cut | cut per stop (0, 1, ...) | "
        "dep. delay mean / max s (base, ctrl) | early dep. | achieved/commanded (base, ctrl) |",
        "| --- | ---: | ---: | ---: | --- | --- | ---: | --- |",
    ]
    for traffic, grp in runs.groupby("traffic", sort=False):
        base = grp[grp["policy"] == "baseline"].set_index("seed").sort_index()
        ctrl = grp[grp["policy"] == controller].set_index("seed").sort_index()
        cut = 1.0 - ctrl["passenger_seconds"] / base["passenger_seconds"]
        per_stop = ", ".join(f"{100 * (1 - ctrl[c].sum() / base[c].sum()):.0f}%" for c in stop_cols)
        lines.append(
            f"| {traffic} | {base['passenger_seconds'].mean():.0f} ± {base['passenger_seconds'].std():.0f} "
            f"| {ctrl['passenger_seconds'].mean():.0f} ± {ctrl['passenger_seconds'].std():.0f} "
            f"| {100 * cut.mean():.0f}% (min {100 * cut.min():.0f}%, max {100 * cut.max():.0f}%) | {per_stop} "
            f"| {base['departure_delay_mean_s'].mean():.1f} / {base['departure_delay_max_s'].max():.0f}, "
            f"{ctrl['departure_delay_mean_s'].mean():.1f} / {ctrl['departure_delay_max_s'].max():.0f} "
            f"| {int(grp['early_departures'].sum())} "
            f"| {base['achieved_over_commanded'].mean():.3f}, {ctrl['achieved_over_commanded'].mean():.3f} |"
        )
    return "\n".join(lines) + "\n"
