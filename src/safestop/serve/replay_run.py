"""One replay: start the service on 127.0.0.1, run the simulator through it, compare with ``simulate``."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import httpx
import pandas as pd

from safestop.model.builtin import load_scenario
from safestop.plants.builtin import BuiltinPlant
from safestop.policies import make_policy
from safestop.serve.app import ServeOptions, create_app, running_server
from safestop.serve.engine import AdvisoryService, Route
from safestop.serve.replay import REPLAY_EPOCH_S, FeedNoise, RemotePolicy, estimate_errors
from safestop.sim.results import RunResult, write_run
from safestop.sim.simulator import simulate

__all__ = ["TABLES", "compare_tables", "run_replay"]

TABLES = ("trajectory", "passengers", "stops", "departures")


def compare_tables(a: RunResult, b: RunResult) -> list[str]:
    """Names of the tables that differ (decision times left out: they are the clock's, not the model's)."""
    differ = []
    for name in TABLES:
        ta, tb = a.tables[name], b.tables[name]
        if "decision_ms" in ta:
            ta, tb = ta.drop(columns="decision_ms"), tb.drop(columns="decision_ms")
        if not ta.equals(tb):
            differ.append(name)
    return differ


def run_replay(scenario: str, seed: int, duration: int | None, policy: str, horizon: int | str | None,
               noise: FeedNoise, out: Path | None, record_to: Path | None = None) -> dict[str, Any]:
    """Replay ``scenario`` through the service; write the run folder and ``replay.md`` to ``out`` if given.

    With ``record_to`` the service records every feed it accepts there (``vehicle-positions.ndjson``).
    """
    params: dict[str, Any] = {} if horizon is None else {"horizon_s": horizon}
    local = make_policy(policy, **params)
    sc = local.adapt_scenario(load_scenario(scenario))
    route = Route.build(sc, None, policy, horizon)
    service = AdvisoryService([route], epoch_s=REPLAY_EPOCH_S, feed_clock=True, stale_s=45.0)
    app = create_app(service, ServeOptions(data_dir=record_to, record=record_to is not None))
    with running_server(app) as url, httpx.Client(base_url=url, timeout=30.0) as client:
        remote = RemotePolicy(client, route.name, route.estimator.shape, noise, seed, make_policy(policy, **params))
        replayed = simulate(remote, BuiltinPlant(sc), seed=seed, duration_s=duration, record_timing=True)
        rejected = dict(service.rejected)
    direct = simulate(local, BuiltinPlant(sc), seed=seed, duration_s=duration, record_timing=False)
    baseline = simulate(make_policy("baseline"), BuiltinPlant(sc), seed=seed, duration_s=duration,
                        record_timing=False)
    differ = compare_tables(replayed, direct)
    waited = {name: r.summary["totals"]["passenger_seconds"] for name, r in
              (("replay", replayed), ("simulate", direct), ("baseline", baseline))}
    errors = estimate_errors(remote.log)
    round_trip = replayed.tables["trajectory"].groupby("t_s")["decision_ms"].first()
    headline = {
        "scenario": sc.name, "seed": seed, "lockstep": noise.lockstep, "tables_identical_to_simulate": not differ,
        "differing_tables": differ, "passenger_seconds": waited,
        "waiting_cost_pct": 100.0 * (waited["replay"] - waited["simulate"]) / waited["simulate"]
        if waited["simulate"] else 0.0,
        "advice_followed": remote.log.followed, "decisions_without_advice": remote.log.no_advice,
        "advice_not_applicable": remote.log.off_advice, "reports_rejected": rejected,
        "round_trip_ms_p99": float(round_trip.quantile(0.99)),
    }
    summary = {"headline": headline, "estimate_errors": errors}
    if out is not None:
        write_run(replayed, None, out, figures=False)
        errors.to_csv(out / "estimate_errors.csv.tmp", index=False)
        os.replace(out / "estimate_errors.csv.tmp", out / "estimate_errors.csv")
        (out / "replay.md.tmp").write_text(_report(headline, errors, noise, local.name), encoding="utf-8")
        os.replace(out / "replay.md.tmp", out / "replay.md")
    return summary


def _report(h: dict[str, Any], errors: pd.DataFrame, noise: FeedNoise, policy: str) -> str:
    ps = h["passenger_seconds"]
    lines = [f"# Replay of {h['scenario']} (seed {h['seed']}) through safestop serve", ""]
    if noise.lockstep:
        lines.append("Lockstep (exact reports every second, with counts): the tables are "
                     + (f"**identical** to `safestop simulate` of the policy `{policy}` for the seed."
                        if not h["differing_tables"] else
                        f"**not** identical to `simulate`: {', '.join(h['differing_tables'])} differ."))
    else:
        lines.append(f"Feed: GPS noise {noise.gps_noise_m:g} m, a report every {noise.interval_s[0]}-"
                     f"{noise.interval_s[1]} s, {100 * noise.drop:g}% dropped"
                     f"{', with passenger counts' if noise.counts else ', queues from the demand'}.")
    base = ps["baseline"]
    lines += ["", "| run | passenger-seconds waited | against the controller in simulate | against the baseline |",
              "| --- | ---: | ---: | ---: |"]
    for name in ("replay", "simulate", "baseline"):
        lines.append(f"| {name} | {ps[name]:.0f} | {100 * (ps[name] - ps['simulate']) / ps['simulate']:+.1f}% | "
                     f"{100 * (ps[name] - base) / base:+.1f}% |")
    lines += ["", f"Advice followed {h['advice_followed']} times; {h['decisions_without_advice']} choices had no "
              f"advice; {h['advice_not_applicable']} advices were older than the second or not feasible. "
              f"Reports rejected: {json.dumps(h['reports_rejected'])}. Round trip (post, read advice) p99 "
              f"{h['round_trip_ms_p99']:.1f} ms.", "", "## Estimate errors", "",
              _markdown(errors), ""]
    return "\n".join(lines)


def _markdown(df: pd.DataFrame) -> str:
    """A pipe table of ``df`` (numbers to 3 significant digits)."""
    def cell(v: object) -> str:
        return f"{v:.3g}" if isinstance(v, float) else str(v)

    rows = ["| " + " | ".join(df.columns) + " |", "|" + " --- |" * len(df.columns)]
    rows += ["| " + " | ".join(cell(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(rows)
