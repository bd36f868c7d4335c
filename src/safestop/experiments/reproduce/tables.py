"""The numbers of ``safestop reproduce``: one digest per run, and the report's tables built from them.

A worker condenses each run into a :class:`RunDigest` (the run's summary as
:mod:`safestop.sim.measures` defines it, its waiting curve, its decision times and its stop visits),
so the parent never reloads the runs. Every table pairs runs by seed (common random numbers);
a reduction is ``100 (1 - controller / baseline)`` per seed, with a Student t 95% interval over
the seeds (:func:`safestop.stats.paired_reduction_ci`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from safestop.model.plant import PlantModel
from safestop.model.scenario import Scenario
from safestop.sim.measure_registry import extra_measures, measure_values
from safestop.sim.results import RunResult
from safestop.stats import paired_reduction_ci

__all__ = [
    "FAST_VARIANT",
    "LONG_FACTOR",
    "LONG_VARIANT",
    "PAPER_DECISION_MS",
    "PAPER_REDUCTION_PCT",
    "PAPER_VARIANT",
    "ReproduceTables",
    "RunDigest",
    "build_tables",
    "digest_run",
]

PAPER_VARIANT = "paper"
FAST_VARIANT = "fast-boarding"
LONG_VARIANT = "long-service"
LONG_FACTOR = 3  # the long-service check runs this many times the duration, the timetable running throughout
PAPER_DECISION_MS = 10.0
PAPER_REDUCTION_PCT = (21.0, 89.0)  # "at least 21% for the fourth stop and at most 89% for the first stop"
_EPS = 1e-9
ALL = "all stops"


@dataclass
class RunDigest:
    """What the report needs of one run, small enough to send back from a worker."""

    variant: str
    label: str
    horizon_s: int | None
    seed: int
    folder: str
    elapsed_s: float  # wall time of the simulation
    cpu_s: float  # CPU time the worker got meanwhile (below elapsed_s when other processes compete)
    stops: list[dict[str, Any]]
    buses: list[dict[str, Any]]
    waiting: np.ndarray = field(repr=False)  # (seconds, stops): passengers waiting each second
    seconds: np.ndarray = field(repr=False)  # the simulated seconds the decision arrays below refer to
    decision_ms: np.ndarray = field(repr=False)  # wall time of each second's decision
    decision_cpu_ms: np.ndarray = field(repr=False)  # CPU time of each second's decision (zeros: not timed)
    decision_gc_ms: np.ndarray = field(repr=False)  # ... of which garbage collection
    moving: np.ndarray = field(repr=False)  # each second: does a bus move (so the DP has a choice)?
    visits: pd.DataFrame = field(repr=False)  # the departures table: one row per stop visit
    run_moving_s: np.ndarray = field(repr=False)  # per stop: moving seconds on the run leaving it
    run_in_range_s: np.ndarray = field(repr=False)  # ... of which inside the speed range ud
    measures: dict[str, float] = field(default_factory=dict)  # the registered measures beyond safestop's own


def digest_run(result: RunResult, *, variant: str, label: str, horizon_s: int | None, folder: str,
               elapsed_s: float, cpu_s: float, decision_cpu_ms: np.ndarray | None = None,
               decision_gc_ms: np.ndarray | None = None) -> RunDigest:
    """Condense a run into its digest."""
    model = PlantModel(result.scenario)
    n = model.n_stops
    stops = result.tables["stops"].sort_values(["t_s", "stop"], kind="stable")
    traj = result.tables["trajectory"]
    per_second = (traj[["t_s", "decision_ms"]].assign(moving=traj["stop"].isna().to_numpy())
                  .groupby("t_s", sort=True).agg(decision_ms=("decision_ms", "first"), moving=("moving", "any")))
    moving = traj[traj["stop"].isna()]
    segment = np.searchsorted(np.asarray(model.theta), moving["loop_position_m"].to_numpy(), side="right") - 1
    u = moving["speed_ratio"].to_numpy()
    inside = (u >= model.ud_min - _EPS) & (u <= model.ud_max + _EPS)
    return RunDigest(
        variant=variant, label=label, horizon_s=horizon_s, seed=result.seed, folder=folder, elapsed_s=elapsed_s,
        cpu_s=cpu_s,
        stops=result.summary["stops"], buses=result.summary["buses"],
        waiting=stops["waiting"].to_numpy(np.int32).reshape(-1, n),
        seconds=per_second.index.to_numpy(np.int64),
        decision_ms=per_second["decision_ms"].to_numpy(float),
        decision_cpu_ms=np.zeros(len(per_second)) if decision_cpu_ms is None else decision_cpu_ms[per_second.index],
        decision_gc_ms=np.zeros(len(per_second)) if decision_gc_ms is None else decision_gc_ms[per_second.index],
        moving=per_second["moving"].to_numpy(bool),
        visits=result.tables["departures"].copy(),
        run_moving_s=np.bincount(segment, minlength=n).astype(np.int64),
        run_in_range_s=np.bincount(segment[inside], minlength=n).astype(np.int64),
        measures=measure_values(result.summary, extra_measures()),
    )


@dataclass
class ReproduceTables:
    """Every table of the report (pandas DataFrames), and the figure data that is not a table."""

    scenario: Scenario
    fast_scenario: Scenario | None
    long_scenario: Scenario | None
    long_duration_s: int | None
    featured_horizon_s: int
    duration_s: int
    seeds: list[int]
    horizons: list[int]
    decision_times: pd.DataFrame
    decision_cpu: pd.DataFrame
    waiting: pd.DataFrame
    reduction_by_horizon: pd.DataFrame
    service: pd.DataFrame
    dwell: pd.DataFrame
    duration: pd.DataFrame
    sensitivity: pd.DataFrame
    duration_curve: pd.DataFrame
    queues: pd.DataFrame
    queue_curve: pd.DataFrame
    decision_samples: dict[int, np.ndarray]
    decision_cpu_samples: dict[int, np.ndarray]
    runs: pd.DataFrame
    timing_recorded: bool
    baseline_folder: str
    featured_folder: str
    retimed: pd.DataFrame = field(default_factory=pd.DataFrame)  # the slowest decisions timed again


def _select(digests: list[RunDigest], variant: str, label: str) -> list[RunDigest]:
    return sorted((d for d in digests if d.variant == variant and d.label == label), key=lambda d: d.seed)


def _pair(base: list[RunDigest], ctrl: list[RunDigest]) -> None:
    if [d.seed for d in base] != [d.seed for d in ctrl]:
        raise ValueError("baseline and controller runs must cover the same seeds")


def _names(scenario: Scenario) -> list[str]:
    return [s.name for s in scenario.route.stops]


def _reduction_rows(base: list[RunDigest], ctrl: list[RunDigest], names: list[str],
                    until_s: int | None = None) -> list[dict[str, Any]]:
    """Per stop and for all stops: mean areas (passenger-seconds) and the paired reduction with its CI."""
    _pair(base, ctrl)
    b = np.array([d.waiting[:until_s].sum(axis=0) for d in base], dtype=float)
    c = np.array([d.waiting[:until_s].sum(axis=0) for d in ctrl], dtype=float)
    rows = []
    for m, name in [*enumerate(names), (None, ALL)]:
        bm = b.sum(axis=1) if m is None else b[:, m]
        cm = c.sum(axis=1) if m is None else c[:, m]
        mean, low, high = paired_reduction_ci(bm, cm)
        rows.append({"stop": "" if m is None else m, "name": name, "baseline_passenger_s": float(bm.mean()),
                     "controller_passenger_s": float(cm.mean()), "reduction_pct": mean, "ci_low_pct": low,
                     "ci_high_pct": high})
    return rows


def _paper_columns(frame: pd.DataFrame, n_stops: int) -> pd.DataFrame:
    """Add the paper's two figures where they belong under each reading of its stop numbering."""
    if n_stops != 4:
        return frame
    low, high = (f"{v:g}" for v in PAPER_REDUCTION_PCT)
    between = f"{low} to {high}"
    # stops counted from the depot (depot first, stop 3 fourth) or along the trip (stop 1 first, the depot fourth)
    first = [high, between, between, low, ""]
    fourth = [low, high, between, between, ""]
    out = frame.copy()
    out["paper_pct_depot_first"] = first
    out["paper_pct_depot_fourth"] = fourth
    return out


def _decision_table(digests: list[RunDigest], horizons: list[int]
                    ) -> tuple[pd.DataFrame, pd.DataFrame, dict[int, np.ndarray], dict[int, np.ndarray]]:
    """Wall-time and CPU-time tables of the decisions per horizon, and the moving seconds' samples of both."""
    rows, cpu_rows, samples, cpu_samples = [], [], {}, {}
    for h in horizons:
        runs = _select(digests, PAPER_VARIANT, f"lookahead-h{h}")
        ms = np.concatenate([d.decision_ms for d in runs])
        mv = np.concatenate([d.decision_ms[d.moving] for d in runs])
        cpu = np.concatenate([d.decision_cpu_ms for d in runs])
        gc_ms = np.concatenate([d.decision_gc_ms for d in runs])
        samples[h] = mv
        cpu_samples[h] = np.concatenate([d.decision_cpu_ms[d.moving] for d in runs])
        rows.append({"horizon_s": h, "decisions": int(ms.size), "mean_ms": float(ms.mean()),
                     "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max()),
                     "over_paper_bound": int(np.count_nonzero(ms >= PAPER_DECISION_MS)),
                     "moving_mean_ms": float(mv.mean()) if mv.size else np.nan,
                     "moving_p99_ms": float(np.percentile(mv, 99)) if mv.size else np.nan,
                     "paper": f"under {PAPER_DECISION_MS:g} ms",
                     "all_under_paper_bound": "yes" if ms.max() < PAPER_DECISION_MS else "no"})
        cpu_rows.append({"horizon_s": h, "cpu_mean_ms": float(cpu.mean()), "cpu_p99_ms": float(np.percentile(cpu, 99)),
                         "cpu_max_ms": float(cpu.max()),
                         "cpu_over_paper_bound": int(np.count_nonzero(cpu >= PAPER_DECISION_MS)),
                         "decisions_with_gc": int(np.count_nonzero(gc_ms > 0)),
                         "gc_in_slowest_ms": float(gc_ms[int(np.argmax(cpu))]),
                         "cpu_max_without_gc_ms": float((cpu - gc_ms).max())})
    return pd.DataFrame(rows), pd.DataFrame(cpu_rows), samples, cpu_samples


def _service_rows(runs: list[RunDigest], policy: str, names: list[str]) -> list[dict[str, Any]]:
    visits = pd.concat([d.visits for d in runs], ignore_index=True)
    rows = []
    for m, name in enumerate(names):
        per = [d.stops[m] for d in runs]
        means = [s["wait_s"]["mean"] for s in per if s["wait_s"]["mean"] is not None]
        p95s = [s["wait_s"]["p95"] for s in per if s["wait_s"]["p95"] is not None]
        maxes = [s["wait_s"]["max"] for s in per if s["wait_s"]["max"] is not None]
        incl = [s["mean_wait_incl_unserved_s"] for s in per if s["mean_wait_incl_unserved_s"] is not None]
        v = visits[visits["stop"] == m]
        dep = v[v["departure_s"].notna() & v["scheduled_departure_s"].notna()]
        dev = (dep["departure_s"].astype("int64") - dep["scheduled_departure_s"].astype("int64")).to_numpy(float)
        arr = v[v["scheduled_arrival_s"].notna()]
        arr_dev = (arr["arrival_s"] - arr["scheduled_arrival_s"].astype("int64")).to_numpy(float)
        moving = sum(int(d.run_moving_s[m]) for d in runs)
        inside = sum(int(d.run_in_range_s[m]) for d in runs)
        rows.append({
            "stop": m, "name": name, "policy": policy,
            "passenger_s": float(np.mean([s["passenger_seconds"] for s in per])),
            # Beside passenger-seconds, before the timetable figures: riders never served.
            "never_picked_up": float(np.mean([s["never_picked_up"] for s in per])),
            "mean_wait_incl_unserved_s": float(np.mean(incl)) if incl else np.nan,
            "left_behind": float(np.mean([s["left_behind"] for s in per])),
            "mean_wait_s": float(np.mean(means)) if means else np.nan,
            "p95_wait_s": float(np.mean(p95s)) if p95s else np.nan,
            "max_wait_s": float(np.max(maxes)) if maxes else np.nan,
            "left_behind_departures": float(np.mean([s["left_behind_departures"] for s in per])),
            "waiting_at_end": float(np.mean([s["waiting_at_end"] for s in per])),
            "departures": int(dev.size),
            "departures_before_schedule": int(np.count_nonzero(dev < 0)),
            "departure_deviation_mean_s": float(dev.mean()) if dev.size else np.nan,
            "departure_deviation_max_s": float(dev.max()) if dev.size else np.nan,
            "arrival_deviation_mean_s": float(arr_dev.mean()) if arr_dev.size else np.nan,
            "speed_range_share": inside / moving if moving else np.nan,
        })
    return rows


def _dwell_table(base: list[RunDigest], ctrl: list[RunDigest], scenario: Scenario) -> pd.DataFrame:
    """Why the baseline's queues grow: what a scheduled dwell can board against what a headway brings."""
    demand = scenario.demand
    rate = scenario.boarding.mean_board_rate_pps  # the mean rate with boarding times per rider
    rows = []
    for m, stop in enumerate(scenario.route.stops):
        mult = demand.scale * (demand.stop_scale[m] if demand.stop_scale else 1.0)
        row: dict[str, Any] = {
            "stop": m, "name": stop.name, "scheduled_dwell_s": stop.dwell_s,
            "boardings_in_scheduled_dwell": stop.dwell_s * rate,
            "arrivals_per_headway": demand.batch_distribution(mult).mean * scenario.headway / demand.period_s,
        }
        for key, runs in (("baseline", base), ("controller", ctrl)):
            v = pd.concat([d.visits for d in runs], ignore_index=True)
            v = v[(v["stop"] == m) & v["departure_s"].notna()]
            row[f"{key}_dwell_s"] = float((v["departure_s"].astype("int64") - v["arrival_s"]).mean())
            row[f"{key}_boarded_per_visit"] = float(v["boarded"].mean())
            row[f"{key}_left_behind_per_visit"] = float(v["left_behind"].mean())
        rows.append(row)
    return pd.DataFrame(rows)


def _queues(base: list[RunDigest], ctrl: list[RunDigest], names: list[str], round_trip_s: int,
            label: str) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Mean passengers waiting in the first and the last round trip, and the mean queue minute by minute."""
    rows, curve = [], []
    for policy, runs in (("baseline", base), (label, ctrl)):
        w = np.stack([d.waiting for d in runs]).astype(float)  # (seed, second, stop)
        span = min(round_trip_s, w.shape[1]) or w.shape[1]
        for m, name in enumerate(names):
            rows.append({"stop": m, "name": name, "policy": policy,
                         "first_round_trip": float(w[:, :span, m].mean()),
                         "last_round_trip": float(w[:, -span:, m].mean()),
                         "at_end": float(w[:, -1, m].mean())})
        minutes = w.shape[1] // 60
        if minutes:
            per_min = w[:, : minutes * 60].reshape(w.shape[0], minutes, 60, -1).mean(axis=(0, 2))
            for k in range(minutes):
                curve += [{"policy": policy, "minute": k, "name": name, "waiting": float(per_min[k, m])}
                          for m, name in enumerate(names)]
    frame = pd.DataFrame(rows).sort_values("stop", kind="stable").reset_index(drop=True)
    return frame, pd.DataFrame(curve, columns=["policy", "minute", "name", "waiting"])


def _cutoffs(duration_s: int, round_trip_s: int) -> list[int]:
    cuts = list(range(round_trip_s, duration_s + 1, round_trip_s)) if round_trip_s > 0 else []
    return cuts + ([duration_s] if not cuts or cuts[-1] != duration_s else [])


def build_tables(digests: list[RunDigest], scenario: Scenario, fast: Scenario | None, featured: int,
                 duration_s: int, long: Scenario | None = None) -> ReproduceTables:
    """Build every table of the report from the runs' digests (the checks' runs where given)."""
    names = _names(scenario)
    horizons = sorted({d.horizon_s for d in digests if d.variant == PAPER_VARIANT and d.horizon_s is not None})
    label = f"lookahead-h{featured}"
    base, ctrl = _select(digests, PAPER_VARIANT, "baseline"), _select(digests, PAPER_VARIANT, label)
    decisions, decisions_cpu, samples, cpu_samples = _decision_table(digests, horizons)
    waiting = _paper_columns(pd.DataFrame(_reduction_rows(base, ctrl, names)), scenario.n_stops)
    by_h = []
    for h in horizons:
        for row in _reduction_rows(base, _select(digests, PAPER_VARIANT, f"lookahead-h{h}"), names):
            by_h.append({"horizon_s": h, **row})
    service = pd.DataFrame(_service_rows(base, "baseline", names) + _service_rows(ctrl, label, names))
    service = service.sort_values("stop", kind="stable").reset_index(drop=True)  # baseline, controller per stop
    variants = [(PAPER_VARIANT, scenario), (FAST_VARIANT, fast), (LONG_VARIANT, long)]
    duration_rows, curve_rows, sens_rows = [], [], []
    for variant, sc in variants:
        if sc is None:
            continue
        vb, vc = _select(digests, variant, "baseline"), _select(digests, variant, label)
        span = vb[0].waiting.shape[0]
        for cut in _cutoffs(span, scenario.round_trip_s):
            duration_rows += [{"variant": variant, "until_s": cut, **r} for r in _reduction_rows(vb, vc, names, cut)]
        step = max(1, duration_s // 120)
        for cut in range(step, span + 1, step):
            curve_rows += [{"variant": variant, "until_s": cut, **r} for r in _reduction_rows(vb, vc, names, cut)]
        left = np.array([[s["left_behind"] for s in d.stops] for d in vb], dtype=float)
        for r in _reduction_rows(vb, vc, names):
            m = r["stop"]
            lb = left.sum(axis=1).mean() if m == "" else left[:, m].mean()
            sens_rows.append({"variant": variant, "board_rate_pps": sc.boarding.board_rate_pps, "duration_s": span,
                              "stop": m, "name": r["name"], "baseline_left_behind": float(lb),
                              **{k: r[k] for k in ("baseline_passenger_s", "controller_passenger_s", "reduction_pct",
                                                   "ci_low_pct", "ci_high_pct")}})
    runs = pd.DataFrame([{"variant": d.variant, "policy": d.label, "seed": d.seed, "folder": d.folder,
                          "wall_s": d.elapsed_s, "cpu_s": d.cpu_s, **d.measures} for d in digests])
    queues, queue_curve = _queues(base, ctrl, names, scenario.round_trip_s, label)
    timing = bool(any(float(d.decision_ms.max(initial=0.0)) > 0.0 for d in digests if d.horizon_s is not None))
    return ReproduceTables(
        scenario=scenario, fast_scenario=fast, long_scenario=long,
        long_duration_s=None if long is None else _select(digests, LONG_VARIANT, "baseline")[0].waiting.shape[0],
        featured_horizon_s=featured, duration_s=duration_s,
        seeds=[d.seed for d in base], horizons=horizons, decision_times=decisions,
        decision_cpu=decisions_cpu, waiting=waiting,
        reduction_by_horizon=pd.DataFrame(by_h), service=service, dwell=_dwell_table(base, ctrl, scenario),
        duration=pd.DataFrame(duration_rows), sensitivity=pd.DataFrame(sens_rows),
        duration_curve=pd.DataFrame(curve_rows), queues=queues, queue_curve=queue_curve, decision_samples=samples,
        decision_cpu_samples=cpu_samples, runs=runs, timing_recorded=timing,
        baseline_folder=base[0].folder, featured_folder=ctrl[0].folder,
    )
