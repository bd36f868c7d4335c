"""A sweep's results: one tidy table of every run, aggregates with 95% intervals, plots, a report.

``runs`` has one row per distinct run: its key, policy, seed, the value of every swept parameter
in that run, its status and its measures (flattened from the run's summary). ``aggregates`` has
one row per parameter point, policy and measure: the number of seeds, the mean and the 95%
t-interval of the mean (:func:`safestop.stats.mean_ci`). The figure of a parameter uses the
blocks of the design in which it varies: in a one-at-a-time block that is the sensitivity around
the base point; where other parameters vary in the same block, the means are over them as well.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from safestop.errors import ConfigError
from safestop.experiments.sweep.spec import POLICY_PREFIX
from safestop.experiments.sweep.store import ResultStore
from safestop.io import atomic_dir, check_out
from safestop.stats import mean_ci, paired_reduction_ci

__all__ = [
    "HEADLINE_MEASURES",
    "REFERENCE_POLICY",
    "aggregate",
    "measure_columns",
    "paired_reductions",
    "run_measures",
    "runs_table",
    "write_report",
]

# (column, label) of the sweep's own measures drawn against every swept parameter
_OWN_HEADLINE: tuple[tuple[str, str], ...] = (
    ("passenger_seconds", "passenger-seconds waited"),
    ("never_picked_up", "riders never picked up by the end of the run"),
    ("mean_wait_incl_unserved_s", "mean wait incl. riders never picked up (to the end of the run, s)"),
    ("left_behind", "riders left behind by a departing bus (each once)"),
    ("mean_wait_s", "mean wait per boarding (s)"),
    ("max_wait_s", "longest wait (s)"),
    ("left_behind_departures", "left behind, counted at every departure"),
    ("cost_J", "cost J (sum)"),
    ("share_in_speed_range", "moving time inside ud (share)"),
    ("speed_changes", "speed changes"),
    ("arrival_deviation_mean_s", "arrival deviation, mean (s)"),
    ("departures_before_schedule", "departures before schedule"),
    ("decision_mean_ms", "decision time, mean (ms)"),
    ("decision_max_ms", "decision time, max (ms)"),
)
_OWN_TABLE = ("passenger_seconds", "never_picked_up", "mean_wait_incl_unserved_s", "left_behind", "mean_wait_s",
              "share_in_speed_range", "decision_mean_ms")


def _extra() -> list[tuple[str, str]]:
    """(column, label) of every measure registered beyond safestop's own (the sweep's columns are its own)."""
    from safestop.sim.measure_registry import extra_measures

    return [(m.key, m.label) for m in extra_measures()]


class _Headline:
    """The measures drawn against every swept parameter, as (column, label).

    The sweep's own, then every measure registered beyond safestop's
    (:mod:`safestop.sim.measure_registry`), read each time.
    """

    def __iter__(self) -> Iterator[tuple[str, str]]:
        return iter([*_OWN_HEADLINE, *_extra()])

    def __len__(self) -> int:
        return len(_OWN_HEADLINE) + len(_extra())


HEADLINE_MEASURES = _Headline()


def _table_measures() -> list[str]:
    """The columns of the aggregates table: the sweep's own, then the registered ones."""
    return [*_OWN_TABLE, *(key for key, _ in _extra())]
_STATUS = ("done", "failed", "damaged", "missing")
REFERENCE_POLICY = "baseline"
_REDUCTION = "passenger_seconds cut vs baseline (%)"


def _weighted(pairs: list[tuple[float | None, float]]) -> float:
    kept = [(v, w) for v, w in pairs if v is not None and w > 0]
    weight = sum(w for _, w in kept)
    return float(sum(v * w for v, w in kept) / weight) if weight else math.nan


def run_measures(summary: dict[str, Any]) -> dict[str, float]:
    """Flatten one run's summary into named numbers (totals, per stop, per bus, decisions)."""
    tot, stops, buses, dec = summary["totals"], summary["stops"], summary["buses"], summary["decisions"]
    maxima = [s["wait_s"]["max"] for s in stops if s["wait_s"]["max"] is not None]
    row: dict[str, float] = {
        "passenger_seconds": float(tot["passenger_seconds"]),
        "mean_wait_s": _weighted([(s["wait_s"]["mean"], s["boarded"]) for s in stops]),
        "max_wait_s": float(max(maxima)) if maxima else math.nan,
        "arrived": float(tot["arrived"]),
        "boarded": float(tot["boarded"]),
        "waiting_at_end": float(tot["waiting_at_end"]),
        # Summaries written before these measures existed: the never-served riders are those waiting at the end,
        # and left behind was counted at every departure.
        "never_picked_up": float(tot.get("never_picked_up", tot["waiting_at_end"])),
        "mean_wait_incl_unserved_s": math.nan if tot.get("mean_wait_incl_unserved_s") is None
        else float(tot["mean_wait_incl_unserved_s"]),
        "left_behind": float(tot["left_behind"]),
        "left_behind_departures": float(tot.get("left_behind_departures", tot["left_behind"])),
        "cost_J": float(tot["cost_J"]),
        "departures_before_schedule": float(sum(b["departures_before_schedule"] for b in buses)),
        "arrival_deviation_mean_s": _weighted([(b["arrival_deviation_s"]["mean"], b["stop_visits"]) for b in buses]),
        "departure_deviation_mean_s": _weighted([(b["departure_deviation_s"]["mean"], b["departures"]) for b in buses]),
        "share_in_speed_range": _weighted([(b["moving_share_in_speed_range"], b["moving_s"]) for b in buses]),
        "speed_changes": float(sum(b["speed_changes"] for b in buses)),
        "decision_mean_ms": math.nan if dec["mean_ms"] is None else float(dec["mean_ms"]),
        "decision_p99_ms": math.nan if dec["p99_ms"] is None else float(dec["p99_ms"]),
        "decision_max_ms": math.nan if dec["max_ms"] is None else float(dec["max_ms"]),
    }
    for s in stops:
        m = s["stop"]
        row[f"stop{m}_passenger_seconds"] = float(s["passenger_seconds"])
        row[f"stop{m}_mean_wait_s"] = math.nan if s["wait_s"]["mean"] is None else float(s["wait_s"]["mean"])
        row[f"stop{m}_left_behind"] = float(s["left_behind"])
        row[f"stop{m}_never_picked_up"] = float(s.get("never_picked_up", s["waiting_at_end"]))
    from safestop.sim.measure_registry import extra_measures, measure_values

    row.update(measure_values(summary, extra_measures()))  # the registered measures beyond safestop's own
    return row


def _column(values: list[Any]) -> pd.Series:
    """Type a parameter's values as one column: numbers stay numbers, anything else JSON text."""
    present = [v for v in values if v is not None]
    if present and all(isinstance(v, int) and not isinstance(v, bool) for v in present):
        return pd.Series(values, dtype="Int64")
    if present and all(isinstance(v, int | float) and not isinstance(v, bool) for v in present):
        return pd.Series([math.nan if v is None else float(v) for v in values], dtype="float64")
    if all(isinstance(v, str) for v in present):
        return pd.Series(values, dtype="string")
    return pd.Series([None if v is None else json.dumps(v) for v in values], dtype="string")


def runs_table(store: ResultStore) -> tuple[pd.DataFrame, pd.DataFrame, dict[str, Any]]:
    """Build the tidy table of every distinct run; also return the design's slots (block, key) and the plan."""
    plan = store.plan()
    slots = plan["slots"]
    done, damaged = store.check()  # only runs whose files pass their checksums are read
    failed = store.failed_keys()
    first: dict[str, dict[str, Any]] = {}
    for slot in slots:
        first.setdefault(slot["key"], slot)
    swept: list[str] = plan["swept"]
    rows: list[dict[str, Any]] = []
    for key, slot in first.items():
        status = "done" if key in done else "damaged" if key in damaged else "failed" if key in failed else "missing"
        row: dict[str, Any] = {"key": key, "policy": slot["policy"], "policy_params": json.dumps(slot["params"],
                               sort_keys=True), "seed": slot["seed"], "duration_s": slot["duration_s"],
                               "status": status, "error": None}
        if status == "done":
            row.update(run_measures(store.summary(key)))
        elif status == "failed":
            row["error"] = store.failure(key).get("error", "")
        elif status == "damaged":
            row["error"] = f"stored run failed its checksums: {damaged[key]}"
        rows.append(row)
    table = pd.DataFrame(rows)
    for i, name in enumerate(swept):
        table.insert(2 + i, name, _column([first[k]["point"].get(name) for k in first]))
    table["status"] = pd.Categorical(table["status"], categories=list(_STATUS))
    table["error"] = table["error"].astype("string")
    design = pd.DataFrame({"block": [s["block"] for s in slots], "key": [s["key"] for s in slots]})
    return table, design, plan


def measure_columns(table: pd.DataFrame, swept: list[str]) -> list[str]:
    """Return the measure columns of a runs table, in order."""
    fixed = {"key", "policy", "policy_params", "seed", "duration_s", "status", "error", *swept}
    return [c for c in table.columns if c not in fixed]


def aggregate(table: pd.DataFrame, swept: list[str], by: list[str] | None = None,
              measures: list[str] | None = None) -> pd.DataFrame:
    """Mean and 95% interval over seeds of every measure, per policy and parameter point."""
    done = table[table["status"] == "done"]
    keys = ["policy", "policy_params", *swept] if by is None else by
    measures = measures if measures is not None else measure_columns(table, swept)
    out: list[dict[str, Any]] = []
    if done.empty:
        return pd.DataFrame(columns=[*keys, "measure", "n", "mean", "ci_low", "ci_high"])
    for group, frame in done.groupby(keys, dropna=False, sort=True, observed=True):
        values = group if isinstance(group, tuple) else (group,)
        point = dict(zip(keys, values, strict=True))
        for measure in measures:
            x = frame[measure].to_numpy(dtype=float)
            x = x[~np.isnan(x)]
            mean, low, high = mean_ci(x)
            out.append({**point, "measure": measure, "n": int(x.size), "mean": mean, "ci_low": low, "ci_high": high})
    result = pd.DataFrame(out)
    for name in keys:
        if name in table.columns and name in result.columns:
            result[name] = result[name].astype(table[name].dtype)
    return result


def _param_frame(table: pd.DataFrame, design: pd.DataFrame, name: str) -> pd.DataFrame:
    """Select the runs of the blocks in which ``name`` varies (a run shared by blocks counted once)."""
    blocks = []
    for block, keys in design.groupby("block", sort=False)["key"]:
        values = table.set_index("key").loc[list(dict.fromkeys(keys)), name]
        if values.dropna().nunique() > 1:
            blocks.append(block)
    keys = design.loc[design["block"].isin(blocks), "key"].drop_duplicates()
    return table[table["key"].isin(keys)]


def _figure(name: str, agg: pd.DataFrame, references: pd.DataFrame, scatter: bool) -> Any:
    import matplotlib.pyplot as plt

    n = len(HEADLINE_MEASURES)
    cols = 4
    rows = math.ceil(n / cols)
    # A fixed layout: constrained layout costs more than drawing these small multiples.
    fig, axes = plt.subplots(rows, cols, figsize=(15, 3.0 * rows), squeeze=False)
    fig.subplots_adjust(left=0.05, right=0.99, bottom=0.07, top=0.88, wspace=0.25, hspace=0.55)
    policies = list(dict.fromkeys([*agg["policy"].tolist(), *references["policy"].tolist()]))
    colours = {p: f"C{i}" for i, p in enumerate(policies)}
    numeric = pd.api.types.is_numeric_dtype(agg[name])
    categories = [] if numeric else sorted(agg[name].dropna().astype(str).unique())
    for ax, (measure, label) in zip(axes.flat, HEADLINE_MEASURES, strict=False):
        for policy, frame in agg[agg["measure"] == measure].groupby("policy", sort=False):
            frame = frame.sort_values(name)
            x = frame[name].to_numpy(dtype=float) if numeric else np.array(
                [categories.index(str(v)) for v in frame[name]], dtype=float)
            y = frame["mean"].to_numpy(dtype=float)
            err = np.vstack([y - frame["ci_low"].to_numpy(float), frame["ci_high"].to_numpy(float) - y])
            ax.errorbar(x, y, yerr=err, fmt="o" if scatter else "o-", ms=3.5, lw=1.2, capsize=2.5,
                        color=colours[policy], label=str(policy))
        for _, ref in references[references["measure"] == measure].iterrows():
            ax.axhline(ref["mean"], color=colours[ref["policy"]], ls="--", lw=1.0, label=f"{ref['policy']} (all)")
            ax.axhspan(ref["ci_low"], ref["ci_high"], color=colours[ref["policy"]], alpha=0.12, lw=0)
        if not numeric:
            ax.set_xticks(range(len(categories)), categories, rotation=20)
        ax.set_title(label, fontsize=9)
        ax.set_xlabel(name, fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="upper right", fontsize=8, ncols=len(handles))
    fig.suptitle(f"Every measure against {name} (mean and 95% interval over seeds)", fontsize=11, x=0.05,
                 ha="left")
    return fig


def _number(value: float) -> str:
    """Readable in a table: 393,300 rather than 3.933e+05, 0.959 rather than 0.9589."""
    if abs(value) >= 1000:
        return f"{value:,.0f}"
    if abs(value) >= 10:
        return f"{value:.1f}"
    return f"{value:.3g}"


def _ci_text(row: pd.Series) -> str:
    if row["n"] == 0 or math.isnan(row["mean"]):
        return ""
    return f"{_number(row['mean'])} [{_number(row['ci_low'])}, {_number(row['ci_high'])}]"


def _wide(agg: pd.DataFrame, index: list[str]) -> pd.DataFrame:
    """One row per point, one "mean [low, high]" column per measure."""
    agg = agg[agg["measure"].isin(_table_measures())].copy()
    agg["text"] = agg.apply(_ci_text, axis=1)
    wide = agg.pivot_table(index=index, columns="measure", values="text", aggfunc="first", dropna=False)
    seeds = agg.groupby(index, dropna=False)["n"].max().rename("seeds")
    wide = wide.join(seeds).reset_index()
    return wide[[*index, "seeds", *[m for m in _table_measures() if m in wide.columns]]]


def paired_reductions(frame: pd.DataFrame, swept: list[str], name: str,
                      measure: str = "passenger_seconds") -> pd.DataFrame:
    """Reduction in % of ``measure`` against the baseline, per policy and value of ``name``.

    Each run is paired with the baseline run on the same scenario point and seed (common random
    numbers); the interval is over those pairs (:func:`safestop.stats.paired_reduction_ci`).
    """
    done = frame[frame["status"] == "done"]
    on = [p for p in swept if not p.startswith(POLICY_PREFIX)] + ["seed"]
    reference = done.loc[done["policy"] == REFERENCE_POLICY, [*on, measure]]
    others = done[done["policy"] != REFERENCE_POLICY]
    rows = []
    if not reference.empty and not others.empty:
        pairs = others.merge(reference, on=on, suffixes=("", "_reference"))
        for (policy, value), group in pairs.groupby(["policy", name], sort=True, observed=True):
            mean, low, high = paired_reduction_ci(group[f"{measure}_reference"].to_numpy(float),
                                                  group[measure].to_numpy(float))
            rows.append({"policy": policy, name: value, "pairs": len(group), "mean": mean, "ci_low": low,
                         "ci_high": high})
    return pd.DataFrame(rows, columns=["policy", name, "pairs", "mean", "ci_low", "ci_high"])


def _damaged(counts: pd.Series) -> str:
    n = int(counts.get("damaged", 0))
    return f"{n} damaged (not read: their files fail their checksums), " if n else ""


def write_report(folder: Path | str, out: Path | str | None = None, *, overwrite: bool = False) -> Path:
    """Write the sweep report of the store at ``folder`` into ``out`` (default ``folder/report``).

    An earlier report there is replaced only with ``overwrite`` (:func:`safestop.io.check_out`).
    """
    from safestop.reporting.report import Report

    store = ResultStore(folder)
    check_out(Path(out) if out is not None else store.root / "report", "sweep report", overwrite=overwrite)
    table, design, plan = runs_table(store)
    swept: list[str] = plan["swept"]
    if not (table["status"] == "done").any():
        raise ConfigError(f"{store.root}: no finished runs yet; run `safestop sweep run` first")
    measures = measure_columns(table, swept)
    agg = aggregate(table, swept, measures=measures)
    target = Path(out) if out is not None else store.root / "report"
    counts = table["status"].value_counts()
    report = Report(f"Sweep {plan['name']}")
    report.text(plan.get("description", "") or "A parameter sweep.")
    report.text(
        f"Base scenario `{plan['base_scenario']}`; {len(table)} distinct runs: {counts.get('done', 0)} done, "
        f"{counts.get('failed', 0)} failed, {_damaged(counts)}{counts.get('missing', 0)} not run yet. Policies: "
        f"{', '.join(table['policy'].unique())}; seeds per point: {table.groupby('policy')['seed'].nunique().max()}. "
        f"Swept: {', '.join(f'`{s}`' for s in swept) or 'nothing (the base point only)'}."
    )
    if counts.get("failed", 0) or counts.get("missing", 0) or counts.get("damaged", 0):
        report.note("Some runs are failed, damaged or missing: aggregates are over the finished runs only (a damaged "
                    "run's files fail their checksums, so it is not read). `safestop sweep run` into the same folder "
                    "runs damaged and missing runs again, and the failed ones too when told to retry them.")
    report.text("Every run's measures are in `runs.parquet` / `runs.csv` (one row per run); the mean and "
                "95% interval over seeds per parameter point, policy and measure in `aggregates.parquet` / "
                "`aggregates.csv`.")
    if not swept:
        report.heading("Results per policy")
        report.table("policies", _wide(agg, ["policy", "policy_params"]), "mean [95% interval] over seeds")
    varied = [name for name in swept if not _param_frame(table, design, name).empty]
    if len(varied) < len(swept):
        held = ", ".join(f"`{n}`" for n in swept if n not in varied)
        report.text(f"Set by a block but varied in none (no figure): {held}.")
    for name in varied:
        frame = _param_frame(table, design, name)
        varying = frame[frame[name].notna()]
        fixed = frame[frame[name].isna()]  # policies the (policy) parameter does not apply to
        point_agg = aggregate(varying, swept, by=["policy", name], measures=[m for m, _ in HEADLINE_MEASURES])
        reference = aggregate(fixed, swept, by=["policy"], measures=[m for m, _ in HEADLINE_MEASURES])
        report.heading(f"Against {name}")
        others = [p for p in swept if p != name and frame[p].dropna().nunique() > 1]
        if others:
            report.note(f"Other parameters vary in the same runs ({', '.join(others)}): "
                        "each point is a mean over them.")
        report.figure(_slug(name), _figure(name, point_agg, reference, scatter=name in plan["random_params"]),
                      f"every measure against `{name}`")
        wide = _wide(point_agg, ["policy", name])
        cut = paired_reductions(varying, swept, name)
        if not cut.empty:
            cut[_REDUCTION] = cut.apply(lambda r: f"{r['mean']:.1f} [{r['ci_low']:.1f}, {r['ci_high']:.1f}]", axis=1)
            wide = wide.merge(cut[["policy", name, _REDUCTION]], on=["policy", name], how="left")
        report.table(_slug(name), wide, f"mean [95% interval] over runs, by `{name}`; the reduction of "
                     "passenger-seconds against the baseline on the same point and seed, in %", floatfmt="{:.4g}")
    failed = table[table["status"] == "failed"]
    if not failed.empty:
        report.heading("Failed runs")
        report.table("failed", failed[["key", "policy", "seed", *swept, "error"]])
    report.heading("The sweep file")
    report.code(store.sweep_text())
    with atomic_dir(target, "sweep report", overwrite=overwrite) as tmp:
        report.write(tmp)
        clean = table.drop(columns=[c for c in ("error",) if table[c].isna().all()])
        clean.to_parquet(tmp / "runs.parquet", index=False)
        clean.to_csv(tmp / "runs.csv", index=False)
        agg.to_parquet(tmp / "aggregates.parquet", index=False)
        agg.to_csv(tmp / "aggregates.csv", index=False)
    return target


def _slug(name: str) -> str:
    return name.removeprefix(POLICY_PREFIX).replace(".", "_").replace("[", "_").replace("]", "")
