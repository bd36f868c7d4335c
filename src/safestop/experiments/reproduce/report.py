"""The report of ``safestop reproduce``: the paper's tables and figures beside ours, and why they differ.

Every number quoted in the text is read from the tables of :mod:`safestop.experiments.reproduce.tables`, so
the words follow the runs when the controller changes. The figures of single runs (the paper's
Figs. 4 and 5) are drawn from the first seed's run folders, read back from their Parquet files.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from safestop.experiments.reproduce.figures import (
    decision_figure,
    duration_figure,
    load_run,
    position_figure,
    queue_figure,
    reduction_figure,
    waiting_figure,
)
from safestop.experiments.reproduce.tables import (
    ALL,
    FAST_VARIANT,
    LONG_FACTOR,
    LONG_VARIANT,
    PAPER_DECISION_MS,
    PAPER_REDUCTION_PCT,
    PAPER_VARIANT,
    ReproduceTables,
)
from safestop.reporting.report import Report

__all__ = ["write_report"]

TITLE = "Reproducing the paper: BRT speed control for passengers waiting at street stops"


class _Report(Report):
    """The shared report, with wide tables scrolling sideways instead of running off the page."""

    def to_html(self) -> str:
        page = super().to_html()
        return page.replace("<table ", "<div style='overflow-x:auto'><table ").replace("</table>", "</table></div>")


# --- text -------------------------------------------------------------------------------------------
def _ci(row: pd.Series | dict[str, Any]) -> str:
    return f"{row['reduction_pct']:.0f}% (95% CI {row['ci_low_pct']:.0f} to {row['ci_high_pct']:.0f})"


def _row(frame: pd.DataFrame, values: pd.Series, pick: Callable[..., Any]) -> pd.Series:
    """Return the first row of ``frame`` where ``values`` takes its ``pick`` (``min`` or ``max``), NaN aside."""
    arr = values.to_numpy(dtype=float)
    if np.isnan(arr).all():
        return frame.iloc[0]
    return frame.iloc[int(np.nanargmax(arr) if pick is max else np.nanargmin(arr))]


def _range_text(frame: pd.DataFrame) -> str:
    """'from x% at A to y% at B; all stops together z%' for one set of per-stop reduction rows."""
    stops = frame[frame["name"] != ALL]
    lo, hi = _row(stops, stops["reduction_pct"], min), _row(stops, stops["reduction_pct"], max)
    total = frame[frame["name"] == ALL].iloc[0]
    return f"from {_ci(lo)} at {lo['name']} to {_ci(hi)} at {hi['name']}; all stops together {_ci(total)}"


def _cpu_share(t: ReproduceTables) -> float:
    runs = t.runs[t.runs["policy"] != "baseline"]
    return float(runs["cpu_s"].sum() / runs["wall_s"].sum()) if runs["wall_s"].sum() > 0 else float("nan")


def _decision_text(t: ReproduceTables, manifest: dict[str, Any]) -> str:
    d = pd.concat([t.decision_times, t.decision_cpu.drop(columns="horizon_s")], axis=1)
    total, over = int(d["decisions"].sum()), int(d["over_paper_bound"].sum())
    cpu_over = int(d["cpu_over_paper_bound"].sum())
    worst = _row(d, d["max_ms"], max)
    cpu_worst = _row(d, d["cpu_max_ms"], max)
    bound = f"{PAPER_DECISION_MS:g} ms"
    if over == 0:
        verdict = f"every one of the {total} decisions took under {bound} of wall time, as in the paper"
    else:
        verdict = (f"{over} of the {total} decisions ({100 * over / total:.2f}%) took {bound} of wall time or more, "
                   f"the longest {worst['max_ms']:.1f} ms (at {int(worst['horizon_s'])} s)")
    cpu = (f"every decision's CPU time was under {bound} (longest {cpu_worst['cpu_max_ms']:.2f} ms, at "
           f"{int(cpu_worst['horizon_s'])} s)" if cpu_over == 0 else
           f"{cpu_over} of them took {bound} or more; the longest, {cpu_worst['cpu_max_ms']:.1f} ms at "
           f"{int(cpu_worst['horizon_s'])} s, spent {cpu_worst['gc_in_slowest_ms']:.1f} ms of it in Python's garbage "
           f"collector, and leaving collections out no decision took more than "
           f"{d['cpu_max_without_gc_ms'].max():.2f} ms")
    with_gc = int(d["decisions_with_gc"].sum()) if "decisions_with_gc" in d else 0
    cpu += (", and no decision had a garbage collection inside it (the heap is frozen after warm-up and "
            "collected between seconds)" if with_gc == 0 else
            f", and {with_gc} decisions had a garbage collection inside them")
    load = manifest.get("load_average", {})
    fastest_mean = int(_row(d, d["mean_ms"], min)["horizon_s"])
    fastest_max = int(_row(d, d["max_ms"], min)["horizon_s"])
    means = (f"{d['mean_ms'].min():.3f} to {d['mean_ms'].max():.3f} ms of wall time depending on the horizon"
             if len(d) > 1 else f"{d['mean_ms'].iloc[0]:.3f} ms of wall time")
    return (f"The mean decision took {means} (99th percentile at most {d['p99_ms'].max():.2f} ms), and {verdict}. "
            f"Wall time counts the moments a worker waits for a core: while simulating, the controller's workers got "
            f"{100 * _cpu_share(t):.0f}% of a core (the machine's load average was {load.get('before')} before and "
            f"{load.get('after')} after the runs, on {load.get('cores')} cores). Counting the deciding thread's CPU "
            f"time only, {cpu}. The shortest mean wall time was at {fastest_mean} s (paper: 4 s), the shortest "
            f"maximum at {fastest_max} s (paper: 5 s).")


def _retime_text(t: ReproduceTables) -> str:
    r = t.retimed
    if r.empty:
        return ""
    return (f"Timed again, one run at a time after the others had finished, the {len(r)} slowest decisions (up to "
            f"{r['wall_ms'].max():.1f} ms of wall time and {r['cpu_ms'].max():.1f} ms of CPU time) took at most "
            f"{r['again_wall_ms'].max():.2f} ms of wall time and {r['again_cpu_ms'].max():.2f} ms of CPU time.")


def _queue_text(t: ReproduceTables) -> str:
    q = t.queues
    label = f"lookahead-h{t.featured_horizon_s}"
    b, c = q[q["policy"] == "baseline"], q[q["policy"] == label]
    d = t.dwell
    short = int((d["boardings_in_scheduled_dwell"] < d["arrivals_per_headway"]).sum())
    left_b = t.service[t.service["policy"] == "baseline"]["left_behind"].sum()
    left_c = t.service[t.service["policy"] == label]["left_behind"].sum()
    rate = t.scenario.boarding.mean_board_rate_pps
    return (f"At {rate:g} passengers a second a scheduled dwell boards fewer passengers "
            f"than a headway brings at {short} of the {len(d)} stops, and the baseline must leave at the scheduled "
            f"departure: it leaves "
            f"{left_b:.0f} passengers behind a run (the controller {left_c:.0f}), and its mean queue over the stops "
            f"goes from {b['first_round_trip'].mean():.1f} passengers in the first round trip to "
            f"{b['last_round_trip'].mean():.1f} in the last (the controller's from {c['first_round_trip'].mean():.1f} "
            f"to {c['last_round_trip'].mean():.1f}).")


def _mechanism_text(t: ReproduceTables) -> str:
    d = t.dwell
    rate = t.scenario.boarding.mean_board_rate_pps
    short = _row(d, d["arrivals_per_headway"] - d["boardings_in_scheduled_dwell"], max)
    ctrl = t.service[t.service["policy"] == f"lookahead-h{t.featured_horizon_s}"]
    street = ctrl[ctrl["stop"] != 0]
    return (f"At {rate:g} passengers a second a dwell of D seconds boards at most {rate:g} D passengers: at "
            f"{short['name']} ({short['scheduled_dwell_s']} s) {short['boardings_in_scheduled_dwell']:.1f}, while "
            f"{short['arrivals_per_headway']:.1f} gather there in a headway on average. The baseline's visits last "
            f"the scheduled dwell and board what it allows; the controller reaches the street stops "
            f"{-street['arrival_deviation_mean_s'].mean():.0f} s early on average, holds until the scheduled "
            f"departure, boards the queue, and boards at once whoever arrives meanwhile (the dwell table). "
            + _queue_text(t))


def _duration_text(t: ReproduceTables) -> str:
    d = t.duration[t.duration["variant"] == PAPER_VARIANT]
    cuts = sorted(d["until_s"].unique())
    first, last = d[d["until_s"] == cuts[0]], d[d["until_s"] == cuts[-1]]
    if len(cuts) == 1:
        return f"Over the {cuts[0]} s simulated the reduction runs {_range_text(first)}."
    curve = t.duration_curve
    curve = curve[(curve["variant"] == PAPER_VARIANT) & (curve["name"] != ALL)]
    top = _row(curve, curve["reduction_pct"], max)
    low, high = PAPER_REDUCTION_PCT
    reach = (f"no stop reaches the paper's {high:g}% at any period up to {cuts[-1]} s (the most is "
             f"{top['reduction_pct']:.0f}%, at {top['name']} over {int(top['until_s'])} s)"
             if top["reduction_pct"] < high else
             f"{top['name']} reaches {top['reduction_pct']:.0f}% over {int(top['until_s'])} s")
    return (f"So the reduction depends on how long one measures, which the paper does not say: over the first "
            f"{cuts[0]} s (one round trip) it runs {_range_text(first)}; over the whole {cuts[-1]} s "
            f"{_range_text(last)}; {reach}.")


def _fast_text(t: ReproduceTables) -> str:
    if t.fast_scenario is None:
        return ""
    s, d = t.sensitivity, t.duration[t.duration["variant"] == FAST_VARIANT]
    fast, paper = s[s["variant"] == FAST_VARIANT], s[s["variant"] == PAPER_VARIANT]
    lb_fast = float(fast[fast["name"] == ALL]["baseline_left_behind"].iloc[0])
    lb_paper = float(paper[paper["name"] == ALL]["baseline_left_behind"].iloc[0])
    cuts = sorted(d["until_s"].unique())
    total = d[d["name"] == ALL].set_index("until_s")["reduction_pct"]
    return (f"The check separates the two effects: the same seeds with a boarding rate of "
            f"{t.fast_scenario.boarding.board_rate_pps:.2f} passengers a second, at which every scheduled dwell "
            f"boards twice what a headway brings on average. The baseline then leaves {lb_fast:.1f} passengers "
            f"behind a run (against {lb_paper:.0f} at the paper's rate) and the reduction runs {_range_text(fast)}; "
            f"for all stops {total[cuts[0]]:.0f}% over the first {cuts[0]} s and {total[cuts[-1]]:.0f}% over the "
            f"whole {cuts[-1]} s. That is what arriving early and holding is worth by itself; the rest of the "
            f"reduction at the paper's rate comes from the baseline's growing queues.")


def _no_single_period_text(t: ReproduceTables) -> str:
    """Whether one period measured gives both of the paper's figures, from the paper's and the long runs."""
    d, curve = t.duration, t.duration_curve
    first_cut = int(d[d["variant"] == PAPER_VARIANT]["until_s"].min())
    one_trip = d[(d["variant"] == PAPER_VARIANT) & (d["until_s"] == first_cut) & (d["name"] != ALL)]
    variant = LONG_VARIANT if t.long_scenario is not None else PAPER_VARIANT
    c = curve[(curve["variant"] == variant) & (curve["name"] != ALL)]
    low, high = PAPER_REDUCTION_PCT
    hit = c[c["reduction_pct"] >= high]
    if hit.empty:
        reach = f"no stop reaches {high:g}% within {int(c['until_s'].max())} s"
    else:
        when = int(hit["until_s"].min())
        at = c[c["until_s"] == when]
        reach = (f"{_row(hit, hit['until_s'], min)['name']} first reaches {high:g}% over {when} s "
                 f"({when / 3600:.1f} h), when the other stops are at {at['reduction_pct'].min():.0f}% or more")
    best = _row(one_trip, one_trip["reduction_pct"], max)
    return (f"No single period gives both of the paper's figures: over the first round trip no stop is above "
            f"{best['reduction_pct']:.0f}% ({best['name']}; the paper's smallest is {low:g}%), and {reach}.")


def _long_text(t: ReproduceTables) -> str:
    if t.long_scenario is None:
        return ""
    d = t.duration
    long = d[(d["variant"] == LONG_VARIANT) & (d["until_s"] == t.long_duration_s)]
    return (f"Run {LONG_FACTOR} times as long ({t.long_duration_s} s, same seeds, the timetable running throughout), "
            f"the reduction keeps growing: over the whole run it goes {_range_text(long)}. "
            + _no_single_period_text(t))


def _span(frame: pd.DataFrame) -> str:
    stops = frame[frame["name"] != ALL]["reduction_pct"]
    return f"{stops.min():.0f}-{stops.max():.0f}%"


def _why_summary(t: ReproduceTables) -> str:
    """The reasons in four sentences, for the top of the report."""
    q, d, label = t.queues, t.duration, f"lookahead-h{t.featured_horizon_s}"
    b, c = q[q["policy"] == "baseline"], q[q["policy"] == label]
    dw = t.dwell
    short = int((dw["boardings_in_scheduled_dwell"] < dw["arrivals_per_headway"]).sum())
    left_b = t.service[t.service["policy"] == "baseline"]["left_behind"].sum()
    paper = d[d["variant"] == PAPER_VARIANT]
    cuts = sorted(paper["until_s"].unique())
    periods = [f"{_span(paper[paper['until_s'] == cuts[0]])} over the first round trip ({cuts[0]} s)"]
    if len(cuts) > 1:
        periods.append(f"{_span(paper[paper['until_s'] == cuts[-1]])} over {cuts[-1]} s")
    if t.long_scenario is not None:
        long = d[(d["variant"] == LONG_VARIANT) & (d["until_s"] == t.long_duration_s)]
        periods.append(f"{_span(long)} over {t.long_duration_s} s")
    totals = paper[paper["name"] == ALL].set_index("until_s")["reduction_pct"]
    trend = "grows" if totals[cuts[-1]] > totals[cuts[0]] else "changes"
    rate = t.scenario.boarding.mean_board_rate_pps
    grows = "grows" if b["last_round_trip"].mean() > b["first_round_trip"].mean() else "goes"
    out = [f"at {rate:g} passengers a second a scheduled dwell boards fewer passengers than a headway brings at "
           f"{short} of the {len(dw)} stops; the baseline, which must leave at the scheduled departure, leaves "
           f"{left_b:.0f} passengers behind a run and its mean queue {grows} from "
           f"{b['first_round_trip'].mean():.1f} in the first round trip to "
           f"{b['last_round_trip'].mean():.1f} in the last (the controller's: {c['first_round_trip'].mean():.1f} to "
           f"{c['last_round_trip'].mean():.1f}).",
           f"The reduction therefore {trend} with the period measured, which the paper does not give: "
           f"{', '.join(periods)}."]
    if t.fast_scenario is not None:
        fast = t.sensitivity[t.sensitivity["variant"] == FAST_VARIANT]
        fd = d[(d["variant"] == FAST_VARIANT) & (d["name"] == ALL)].set_index("until_s")["reduction_pct"]
        out.append(f"With boarding fast enough for the baseline to keep up it is {_span(fast)} at the stops, and for "
                   f"all stops {fd[cuts[0]]:.0f}% over the first round trip against {fd[cuts[-1]]:.0f}% over "
                   f"{cuts[-1]} s: what arriving early and holding is worth by itself.")
    out.append(_no_single_period_text(t))
    return " ".join(out)


def _numbering_text(t: ReproduceTables) -> str:
    w = t.waiting[t.waiting["name"] != ALL].reset_index(drop=True)
    if len(w) != 4:
        return ""
    r, names = list(w["reduction_pct"]), list(w["name"])
    readings = (("if the depot is the first stop and Stop 3 the fourth", 0, 3),
                ("if Stop 1 is the first stop and the depot, where each trip ends, the fourth", 1, 0))
    parts = []
    for text, first, fourth in readings:
        order = "the paper's order" if r[first] > r[fourth] else "the reverse of the paper's order"
        parts.append(f"{text}, ours are {r[first]:.0f}% at the first and {r[fourth]:.0f}% at the fourth, {order}")
    top, bottom = int(np.argmax(r)), int(np.argmin(r))
    shortfall = (t.dwell["arrivals_per_headway"] - t.dwell["boardings_in_scheduled_dwell"]).to_numpy()
    fits = {0: "the first reading", 1: "the second reading"}.get(top, "neither reading")
    tied = "" if np.count_nonzero(shortfall == shortfall.max()) == 1 else " (one of the stops with the largest)"
    follows = ("is" if shortfall[top] == shortfall.max() else "is not")
    return (f"Which stop is which: the paper has four stops including the depot and does not number them. "
            f"{parts[0][0].upper()}{parts[0][1:]}; {parts[1]}. Our largest reduction is at {names[top]}, our "
            f"smallest at {names[bottom]}. The stop with the largest reduction {follows} the stop with the largest "
            f"boarding shortfall{tied} under the baseline (a headway's arrivals minus what its scheduled dwell "
            f"boards), so the paper's {PAPER_REDUCTION_PCT[1]:g}% at the first stop fits {fits} best.")


# --- the report -------------------------------------------------------------------------------------
def _claims_table(t: ReproduceTables) -> pd.DataFrame:
    """The paper's claims against ours, one row each, every number from the tables (docs/results.md's table)."""
    h = t.featured_horizon_s
    rows: list[dict[str, str]] = []
    if t.timing_recorded:
        d = t.decision_times
        total, over = int(d["decisions"].sum()), int(d["over_paper_bound"].sum())
        rows.append({
            "the paper": f"every decision under {PAPER_DECISION_MS:g} ms (horizons {t.horizons[0]} to "
                         f"{t.horizons[-1]} s)",
            "what we find": f"mean {d['mean_ms'].min():.3f} to {d['mean_ms'].max():.3f} ms of wall time; {over} of "
                            f"{total} decisions took {PAPER_DECISION_MS:g} ms or more",
            "agrees?": "yes" if over == 0 else "mostly: the slow ones are waits for a core (see Decision time)"})
    else:
        rows.append({"the paper": f"every decision under {PAPER_DECISION_MS:g} ms",
                     "what we find": "not measured (timing off)", "agrees?": "-"})
    stops = t.waiting[t.waiting["name"] != ALL]
    lo, hi = float(stops["reduction_pct"].min()), float(stops["reduction_pct"].max())
    all_stops = float(t.waiting[t.waiting["name"] == ALL]["reduction_pct"].iloc[0])
    paper_lo, paper_hi = PAPER_REDUCTION_PCT
    close = abs(lo - paper_lo) <= 5 and abs(hi - paper_hi) <= 5
    rows.append({
        "the paper": f"area under the waiting curve cut by {paper_lo:g}% to {paper_hi:g}% per stop",
        "what we find": f"at {h} s over {t.duration_s} s: {lo:.0f}% to {hi:.0f}% per stop, all stops {all_stops:.0f}%",
        "agrees?": "yes" if close else "no: see Where the results differ from the paper, and why"})
    early = int(t.service["departures_before_schedule"].sum())
    departures = int(t.service["departures"].sum())
    rows.append({"the paper": "no bus departs before its timetable",
                 "what we find": f"{early} of {departures} departures before schedule (baseline and {h} s controller)",
                 "agrees?": "yes" if early == 0 else "no"})
    if len(t.horizons) > 1:
        totals = t.reduction_by_horizon[t.reduction_by_horizon["name"] == ALL]["reduction_pct"]
        rows.append({"the paper": "5 s chosen for the final runs",
                     "what we find": f"all-stops reduction {totals.min():.1f}% to {totals.max():.1f}% from "
                                     f"{t.horizons[0]} to {t.horizons[-1]} s",
                     "agrees?": "consistent" if totals.max() - totals.min() < 5 else "the horizon matters here"})
    return pd.DataFrame(rows)


def _setup_table(t: ReproduceTables, manifest: dict[str, Any]) -> pd.DataFrame:
    sc = t.scenario
    stops = ", ".join(f"{s.name} at {s.position_m:g} m (dwell {s.dwell_s} s)" for s in sc.route.stops)
    rows = [
        ("scenario", f"{sc.name}: {sc.description}"),
        ("loop", f"{sc.route.loop_length_m:g} m; {stops}; zone +-{sc.route.zone_half_width_m:g} m"),
        ("speed levels", f"0 to {sc.speed.max_level:g} in steps of {sc.speed.level_step:g}; traffic factor "
                         f"{sc.traffic.factor_mps:g} m/s ({sc.traffic.distribution}); speed range ud = "
                         f"[1, {sc.speed.max_level - sc.speed.level_step:g}]"),
        ("timetable", f"{sc.timetable.buses} bus(es), round trip {sc.round_trip_s} s, headway {sc.headway:g} s"),
        ("arrivals G", f"every {sc.demand.period_s} s at every stop: values {sc.demand.values}, cdf {sc.demand.cdf}"),
        ("alighting A", f"values {sc.alighting.values}, cdf {sc.alighting.cdf}"),
        ("boarding", f"{sc.boarding.board_rate_pps:g} passengers/s a door, capacity {sc.boarding.capacity}"),
        ("cost weights", f"a1 = {sc.cost.a1:g}, a2 = {sc.cost.a2:g}, a3 = {sc.cost.a3:g}"),
        ("seeds", f"{t.seeds[0]} to {t.seeds[-1]} ({len(t.seeds)} runs), the same for every policy and horizon"),
        ("horizons", ", ".join(f"{h} s" for h in t.horizons) + f"; single-run tables and figures at "
                                                               f"{t.featured_horizon_s} s"),
        ("duration", f"{t.duration_s} s simulated a run"),
        ("plant", "built-in (SPEC.md's model)" if manifest["settings"].get("backend", "builtin") == "builtin"
         else f"SUMO co-simulation, background traffic {manifest['settings'].get('traffic') or 'none'}"),
    ]
    if t.long_scenario is not None:
        rows.append(("long-service check", f"{t.long_duration_s} s a run, service span "
                                           f"{t.long_scenario.timetable.service_span_s} s, baseline and "
                                           f"{t.featured_horizon_s} s controller, same seeds"))
    if t.fast_scenario is not None:
        rows.append(("fast-boarding check", f"boarding {t.fast_scenario.boarding.board_rate_pps:.4g} passengers/s, "
                                            f"baseline and {t.featured_horizon_s} s controller, same seeds"))
    rows += [(f"software: {k}", v) for k, v in manifest["software"].items()]
    return pd.DataFrame(rows, columns=["what", "value"])


def write_report(folder: Path, t: ReproduceTables, manifest: dict[str, Any]) -> None:
    """Write report.html, report.md, tables/*.csv and figures/*.png into ``folder``."""
    ctrl = load_run(folder / t.featured_folder)
    base = load_run(folder / t.baseline_folder)
    h = t.featured_horizon_s
    settings = manifest["settings"]
    r = _Report(TITLE)
    r.text(f"The paper's Section IV on its scenario `{t.scenario.name}`: the look-ahead controller at horizons "
           f"{t.horizons[0]} to {t.horizons[-1]} s and the timetable-following baseline, {len(t.seeds)} runs each "
           f"on common random numbers, {t.duration_s} s a run.")

    # what a reader came for first: the paper's claims against ours; how it ran and the caveats after it
    r.heading("The paper's claims, point by point")
    r.table("claims", _claims_table(t), "Each claim of the paper's Section IV against this run's tables.")
    took = "" if manifest["wall_s"] is None else f" in {manifest['wall_s']:.0f} s"  # None: --no-timing
    r.text(f"Made by `{manifest['command']}`{took} with {settings['workers']} worker process(es).")

    r.heading("What we find")
    if t.timing_recorded:
        text = _decision_text(t, manifest)
        r.text("Decision time: " + text[0].lower() + text[1:] + " " + _retime_text(t))
    totals = t.reduction_by_horizon[t.reduction_by_horizon["name"] == ALL]["reduction_pct"]
    spread = (f" Over the horizons {t.horizons[0]} to {t.horizons[-1]} s the all-stops reduction stays between "
              f"{totals.min():.1f}% and {totals.max():.1f}%." if len(t.horizons) > 1 else "")
    r.text(f"Waiting: at the {h} s horizon the controller cuts the area under the waiting-passengers curve "
           f"{_range_text(t.waiting)}. The paper reports {PAPER_REDUCTION_PCT[0]:g}% (fourth stop) to "
           f"{PAPER_REDUCTION_PCT[1]:g}% (first stop).{spread}")
    r.note("Why the reductions differ: " + _why_summary(t))
    early = int(t.service["departures_before_schedule"].sum())
    r.text(f"Timetable: {early} of the {int(t.service['departures'].sum())} departures of the baseline and the "
           f"{h} s controller left before their scheduled time.")

    r.heading("Decision time per horizon")
    if t.timing_recorded:
        r.table("decision_times", t.decision_times, "Wall time of the controller's decision in each simulated "
                "second, pooled over the runs: every second (the paper's measure), the decisions of 10 ms or more, "
                "and the seconds a bus moves (when the dynamic program has a choice to make).", floatfmt="{:.4f}")
        r.table("decision_cpu", t.decision_cpu, "CPU time of the deciding thread over the same calls, which leaves "
                "out the moments the process waited for a core; the garbage collection inside the slowest decision, "
                "and the slowest decision with collections left out.", floatfmt="{:.4f}")
        if not t.retimed.empty:
            r.table("retimed", t.retimed, "The slowest decisions of the paper's controller runs (the three slowest "
                    "runs by wall and by CPU time), timed again: each run replayed alone up to that second with the "
                    "same seed, after the pool had finished.", floatfmt="{:.3f}")
        r.figure("decision_times", decision_figure(t), "Decision time per horizon in the seconds a bus moves, wall "
                 "and CPU time; box: quartiles, whiskers: 1st to 99th percentile, dots: the rest; dashed: the "
                 "paper's 10 ms.")
    else:
        r.text("Decision times were not recorded (the runs were made with timing off).")

    r.heading("Waiting passengers: area under the curve per stop")
    r.table("waiting", t.waiting, f"Passenger-seconds waited a run (mean over {len(t.seeds)} seeds), baseline and "
            f"look-ahead controller at {h} s, and the reduction with its 95% CI over the paired seeds; the paper's "
            "figures under each reading of its stop numbering.", floatfmt="{:.1f}")
    r.figure("reduction", reduction_figure(t), "Reduction per stop at every horizon, mean and 95% CI; grey: the "
             "paper's range.")
    r.table("reduction_by_horizon", t.reduction_by_horizon, "Reduction per stop and horizon.", floatfmt="{:.1f}")

    r.heading("Bus position (the paper's Fig. 4)")
    until = min(t.duration_s, 2 * t.scenario.round_trip_s)
    r.figure("position", position_figure(ctrl, base, until), f"First {until} s of seed {ctrl.seed}: the controller "
             "against the baseline, which follows the timetable.")
    r.figure("position_full", position_figure(ctrl, base), f"The whole run of seed {ctrl.seed}.")

    r.heading("Waiting passengers per stop over time (the paper's Fig. 5)")
    r.figure("waiting", waiting_figure(ctrl, base), f"Seed {ctrl.seed}: passengers waiting at each stop, controller "
             "(solid) and baseline (dash-dotted); shaded: the controller's bus at the stop.")
    r.figure("queues", queue_figure(t), f"Mean over the {len(t.seeds)} seeds, minute by minute, baseline and "
             f"controller at {h} s.")
    r.table("queues", t.queues, "Mean passengers waiting at each stop in the first and the last round trip and at "
            "the end, over every seed.", floatfmt="{:.2f}")

    r.heading("Service at each stop")
    r.table("service", t.service, "Per stop and policy over the runs: passenger-seconds (mean a run); riders "
            "never picked up by the end of the run, the mean wait of every rider with theirs counted to the end of "
            "the run, and riders left behind by a departing bus, each once (mean a run); mean and "
            "95th-percentile wait of the passengers who boarded (mean of the runs' values) and the longest wait "
            "(any run), in s; passengers left behind counted at every departure and waiting at the end (mean a run); "
            "departures and departures before schedule (all runs); departure and arrival deviation from the "
            "timetable (s, negative: early); share of the moving seconds inside the speed range ud on the run "
            "leaving the stop.", floatfmt="{:.2f}")

    r.heading("Where the results differ from the paper, and why")
    r.text(_mechanism_text(t))
    r.table("dwell", t.dwell, "What a scheduled dwell can board against what a headway brings on average, and what "
            "each policy's visits did (means over every completed visit of every run).", floatfmt="{:.2f}")
    r.text(_duration_text(t))
    r.figure("reduction_duration", duration_figure(t), "Reduction per stop measured over the first T minutes of the "
             "runs, mean and 95% CI: the paper's scenario, the same run longer, and with fast boarding; dotted: the "
             "paper's 21% and 89%.")
    r.table("duration", t.duration, "Reduction per stop measured over whole round trips.", floatfmt="{:.1f}")
    if t.long_scenario is not None:
        r.text(_long_text(t))
    if t.fast_scenario is not None:
        r.text(_fast_text(t))
    if not t.sensitivity.empty:
        r.table("sensitivity", t.sensitivity, f"The paper's scenario and the checks, same seeds, controller at {h} s, "
                "whole runs.", floatfmt="{:.2f}")
    numbering = _numbering_text(t)
    if numbering:
        r.text(numbering)
    r.text("Not in the paper: the boarding rate and the capacity (SPEC.md fixes them), the cost weights a1, a2, a3 "
           f"(the scenario's) and the run length ({t.duration_s} s here, the scenario's service span). Decision "
           "times depend on the implementation and the machine: ours ran on a shared "
           f"{manifest['software']['platform']} machine, {settings['workers']} runs at once; the paper names "
           "neither.")

    r.heading("Method")
    r.text("Every policy runs on the same seeds, and a seed fixes every passenger batch, alighting draw and traffic "
           "factor whatever the policy does (common random numbers). A reduction is 100 (1 - controller / "
           "baseline) of one seed's passenger-seconds; the tables give its mean over the seeds and the Student t "
           "95% interval of that mean (`safestop.stats.paired_reduction_ci`). The area under the waiting curve is "
           "the sum over the seconds of the passengers waiting, counting those still waiting at the end. Decision "
           "times are the wall time of each second's call to the policy, as the simulator records it, and the "
           "CPU time of the thread over the same call (`decision_cpu.parquet` in each run's folder); each worker "
           "first runs the controller "
           f"for {manifest['warm_up_s']} s untimed, so that no timed decision carries the process's one-off start-up "
           "costs.")

    r.heading("Setup")
    r.table("setup", _setup_table(t, manifest), "Scenario, runs and software.")
    figs = {"all": "; position.png and waiting.png in every folder",
            "first": "; position.png and waiting.png in the first seed's folders", "none": ""}[settings["run_figures"]]
    r.text(f"Each run's own folder (as `safestop simulate` writes it: scenario.toml, summary.json, the Parquet "
           f"tables{figs}) is under `runs/<variant>/<policy>/seed-<n>/`, listed in `tables/runs.csv`; "
           f"`reproduce.json` holds the settings, the seeds and the software versions.")
    r.write(folder)
    t.runs.to_csv(folder / "tables" / "runs.csv", index=False)
