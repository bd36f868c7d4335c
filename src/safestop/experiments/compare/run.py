"""``safestop compare``: several policies on the same seeds, a table with confidence intervals, a report.

Every policy runs on seeds ``first_seed .. first_seed + runs - 1``: common random numbers, so a
seed's passengers, alighting draws and traffic factors are the same whatever the policy does.
Each policy runs in the operating mode it needs (the holding strategies in headway mode, the
timetable follower in schedule mode; see :meth:`safestop.policies.base.Policy.adapt_scenario`).

Policies are written ``name[:key=value[:key=value...]]`` and separated by commas, for instance
``baseline,forward-headway:gain=0.5:slack_s=30``; each is read and checked by the policy registry
(:func:`safestop.policies.parse_policy`), as every command reads a policy.
"""

from __future__ import annotations

import os
import re
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from importlib.metadata import version
from pathlib import Path
from typing import Any, get_args

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from safestop.errors import ConfigError, FieldError
from safestop.experiments.resume import ResumeStore, partial_folder, run_key, run_missing, save_run
from safestop.experiments.runner import RunOutput, RunSpec, adapt_scenario, run, run_pool, validate_all
from safestop.io import atomic_dir, check_out, dumps_json
from safestop.model.limits import MAX_DURATION_S
from safestop.model.scenario import Scenario, StartupConfig
from safestop.policies import Policy, has_param, make_policy, parse_policy
from safestop.reporting.report import Report
from safestop.sim.service_measures import headway_table
from safestop.stats import mean_ci, paired_reduction_ci

__all__ = ["METRICS", "CompareResult", "PolicySpec", "compare", "describe_startup", "parse_policies", "with_startup"]

MAX_RUNS = 1000  # runs (seeds) per policy, the same bound as `reproduce --runs`
ARRIVALS: tuple[str, ...] = get_args(StartupConfig.model_fields["arrivals"].annotation)  # `--arrivals` choices


@dataclass(frozen=True)
class PolicySpec:
    """One policy of a comparison: its label as written, its name and its parameters."""

    label: str
    name: str
    params: dict[str, Any] = field(default_factory=dict)

    def make(self) -> Policy:
        """Build a fresh policy."""
        return make_policy(self.name, **self.params)

    @property
    def slug(self) -> str:
        """The label as a folder name."""
        return re.sub(r"[^A-Za-z0-9.=_-]+", "_", self.label.replace(":", "_"))


def parse_policies(text: str) -> list[PolicySpec]:
    """Parse ``--policies``; every mistake is a one-line :class:`FieldError` of field ``policies``."""
    specs: list[PolicySpec] = []
    for raw in text.split(","):
        label = raw.strip()
        if not label:
            raise FieldError("policies", f": empty policy in {text!r} (separate policies with single commas)")
        try:
            name, params = parse_policy(label)
        except FieldError as exc:
            raise exc.at("policies") from None
        if any(s.label == label for s in specs):
            raise FieldError("policies", f": {label!r} is listed twice")
        specs.append(PolicySpec(label, name, params))
    slugs = [s.slug for s in specs]
    if len(set(slugs)) != len(slugs):
        raise FieldError("policies", ": two policies would share a run folder name; make their labels differ")
    return specs


def _run_spec(scenario: Scenario, spec: PolicySpec, seed: int, duration_s: int | None, timing: bool,
              figures: bool = False, backend: str = "builtin", traffic: str | None = None) -> RunSpec:
    """The run spec of one policy on one seed."""
    return RunSpec.of(scenario, spec.name, spec.params, seed=seed, duration_s=duration_s, backend=backend,
                      traffic=traffic, record_timing=timing, figures=figures)


def _check(specs: list[PolicySpec], scenario: Scenario, seeds: list[int], duration_s: int | None, timing: bool,
           backend: str, traffic: str | None) -> dict[str, str]:
    """Validate every run before any starts; return each policy's operating mode."""
    for spec in specs:
        try:
            validate_all([_run_spec(scenario, spec, seed, duration_s, timing, False, backend, traffic)
                          for seed in seeds])
        except FieldError as exc:
            if exc.field == "policy":  # the registry's or the policy's own sentence, about --policies
                raise exc.at("policies") from None
            raise
    return {s.label: adapt_scenario(scenario, s.make()).operations.mode for s in specs}


# --- the measures of the table ---------------------------------------------------------------
class _Metrics:
    """Compare's measures as (key, label, getter), read from the measure registry each time.

    A measure registered at run time (:func:`safestop.sim.measure_registry.register_measure`) is a
    row of the next comparison's table and report.
    """

    def _rows(self) -> list[tuple[str, str, Callable[[dict[str, Any]], float | None]]]:
        from safestop.sim.measure_registry import MEASURES

        return [(m.key, m.label, m.value) for m in MEASURES.values() if m.compare]

    def __iter__(self) -> Iterator[tuple[str, str, Callable[[dict[str, Any]], float | None]]]:
        return iter(self._rows())

    def __len__(self) -> int:
        return len(self._rows())


METRICS = _Metrics()


# --- running ---------------------------------------------------------------------------------
@dataclass
class RunRecord:
    """What the report needs of one run (the run's full folder is on disk)."""

    label: str
    seed: int
    summary: dict[str, Any]
    waits_s: np.ndarray
    headways: pd.DataFrame
    trajectory: pd.DataFrame | None


_Task = tuple[RunSpec, str, str | None, bool]
"""One run of a comparison: its spec, its policy's label, the resume store it is kept in (None:
not kept), and whether the record keeps its trajectory (the first seed's, for the time-space figure)."""


def _task_key(task: _Task) -> str:
    """The resume store's key of a comparison's run (:func:`safestop.experiments.resume.run_key`)."""
    spec, label, _, detail = task
    return run_key({"command": "compare", "spec": spec.key(), "label": label, "detail": detail})


def _run_one(task: _Task) -> RunRecord:
    """Run one policy on one seed (in a worker process); kept in the resume store if there is one."""
    spec, label, store_root, detail = task
    output = run(spec)
    record = _record(output, label, detail)
    if store_root is not None:
        folder = partial_folder(Path(store_root), _task_key(task))
        output.write_into(folder)
        save_run(Path(store_root), _task_key(task), record, folder)
    return record


def run_one_into(spec: RunSpec, label: str, folder: Path | None, detail: bool) -> RunRecord:
    """Run one policy on one seed in this process; write its folder at ``folder`` (if given), return the record."""
    output = run(spec)
    if folder is not None:
        output.write_into(folder)
    return _record(output, label, detail)


def _record(output: RunOutput, label: str, detail: bool) -> RunRecord:
    """What the report needs of a finished run."""
    spec = output.spec
    result = output.result
    pax = result.tables["passengers"]
    end = result.duration_s
    pax = pax[pax["arrival_s"] < end]  # the batch at t = duration arrives after the run
    waits = (pax["board_s"].fillna(end).astype("int64") - pax["arrival_s"]).to_numpy(float)
    traj = result.tables["trajectory"][["t_s", "bus", "loop_position_m"]].copy() if detail else None
    return RunRecord(label, spec.seed, result.summary, waits, headway_table(result.tables["departures"]), traj)


@dataclass
class CompareResult:
    """Every run's record and the scenario; tables and figures on demand."""

    scenario: Scenario
    specs: list[PolicySpec]
    seeds: list[int]
    records: list[RunRecord]
    modes: dict[str, str]

    def runs(self, label: str) -> list[RunRecord]:
        """Return the records of one policy, by seed."""
        return sorted((r for r in self.records if r.label == label), key=lambda r: r.seed)

    def to_pandas(self) -> pd.DataFrame:
        """One row per run and metric: ``policy, seed, metric, value``."""
        rows = [(r.label, r.seed, key, getter(r.summary)) for r in self.records for key, _, getter in METRICS]
        frame = pd.DataFrame(rows, columns=["policy", "seed", "metric", "value"])
        return frame.sort_values(["policy", "seed"], kind="stable").reset_index(drop=True)

    def statistics(self) -> pd.DataFrame:
        """Mean and 95% confidence interval of every metric: ``policy, metric, mean, ci_low, ci_high, runs``."""
        from safestop.sim.measure_registry import MEASURES

        rows = []
        for spec in self.specs:
            runs = self.runs(spec.label)
            for key, _, getter in METRICS:
                values = [v for v in (getter(r.summary) for r in runs) if v is not None]
                m, lo, hi = _aggregate(MEASURES[key].aggregate, values)
                rows.append((spec.label, key, m, lo, hi, len(values)))
        return pd.DataFrame(rows, columns=["policy", "metric", "mean", "ci_low", "ci_high", "runs"])

    def timetable_warnings(self) -> list[str]:
        """One sentence for each policy that runs more than a scheduled headway off its timetable on average.

        A headway strategy need not keep the timetable, but one that drifts a headway or more from it
        serves other times than the published ones (and its on-time share says little); the report
        and the command say so beside its regularity.
        """
        stats = self.statistics().set_index(["metric", "policy"])
        headway = float(self.scenario.headway)
        out = []
        for spec in self.specs:
            m, _, _ = _row(stats, "lateness_mean_s", spec.label)
            if m == m and abs(m) > headway:
                way = "late" if m > 0 else "early"
                out.append(f"{spec.label} runs {abs(m):,.0f} s {way} against its timetable on average, more than "
                           f"a scheduled headway ({headway:g} s): its departures are not the published ones")
        return out

    def wait_notes(self, over: float = 0.10) -> list[str]:
        """Why a policy waits more than ``over`` above the first one: its lateness and its holds, side by side.

        For every later policy whose riders' mean wait is more than ``over`` above the first policy's, one
        sentence: the two waits, its mean lateness against the timetable and its mean hold a street-stop
        visit, and which of the two the extra wait goes with: holds that add up to most of its lateness
        make it late; holds that do not leave the lateness to the headway mode (a bus boards every rider
        who waits and falls behind the timetable) rather than to the rule.
        """
        if len(self.specs) < 2:
            return []
        stats = self.statistics().set_index(["metric", "policy"])
        first = self.specs[0].label
        ref, _, _ = _row(stats, "mean_wait_s", first)
        out = []
        for spec in self.specs[1:]:
            wait, _, _ = _row(stats, "mean_wait_s", spec.label)
            if not (ref == ref and wait == wait and ref > 0 and wait > (1 + over) * ref):
                continue
            late, _, _ = _row(stats, "lateness_mean_s", spec.label)
            per_visit = [r.summary["service"]["route"]["holding_per_visit_s"] for r in self.runs(spec.label)]
            hold = float(np.mean([v for v in per_visit if v is not None])) if any(
                v is not None for v in per_visit) else 0.0
            held_loop = hold * (self.scenario.n_stops - 1)
            cause = ("its holds add up to most of that lateness" if late == late and held_loop >= 0.5 * late
                     else "its holds add up to little of that lateness: in headway mode its buses board every "
                          "rider who waits and fall behind the timetable, which the first policy keeps")
            out.append(f"{spec.label} waits {100 * (wait / ref - 1):.0f}% more than {first} ({wait:,.0f} s against "
                       f"{ref:,.0f} s a rider); it runs {late:,.0f} s late against the timetable on average and "
                       f"holds {hold:.1f} s a street-stop visit ({held_loop:,.0f} s a loop): {cause}")
        return out

    def table(self) -> pd.DataFrame:
        """Metrics down, policies across: ``mean [low, high]``."""
        stats = self.statistics().set_index(["metric", "policy"])
        out = {"measure": [label for _, label, _ in METRICS]}
        for spec in self.specs:
            cells = []
            for key, _, _ in METRICS:
                m, lo, hi = _row(stats, key, spec.label)
                cells.append(_cell(m, lo, hi))
            out[spec.label] = cells
        return pd.DataFrame(out)

    def reductions(self) -> pd.DataFrame:
        """Reduction against the first policy, paired by seed, in percent with its 95% interval."""
        ref = self.specs[0].label
        base = {r.seed: r.summary for r in self.runs(ref)}
        rows = []
        for spec in self.specs[1:]:
            runs = [r for r in self.runs(spec.label) if r.seed in base]
            row: dict[str, object] = {"policy": spec.label}
            for key, label in (("passenger_seconds", "passenger-seconds waited"), ("mean_wait_s", "mean wait"),
                               ("awt_s", "AWT")):
                getter = dict((k, g) for k, _, g in METRICS)[key]
                b = [getter(base[r.seed]) for r in runs]
                t = [getter(r.summary) for r in runs]
                pairs = [(x, y) for x, y in zip(b, t, strict=True) if x is not None and y is not None]
                m, lo, hi = paired_reduction_ci([p[0] for p in pairs], [p[1] for p in pairs]) if pairs else (
                    float("nan"),) * 3
                row[f"{label} vs {ref} (%)"] = "" if m != m else f"{m:.1f} [{lo:.1f}, {hi:.1f}]"
            rows.append(row)
        return pd.DataFrame(rows)

    def headway_cv_by_stop(self) -> pd.DataFrame:
        """Mean headway cv at each stop, per policy, with its 95% interval."""
        names = [s.name for s in self.scenario.route.stops]
        out: dict[str, list[str]] = {"policy": [s.label for s in self.specs]}
        for m, name in enumerate(names):
            cells = []
            for spec in self.specs:
                v = [r.summary["service"]["stops"][m]["headway_cv"] for r in self.runs(spec.label)]
                v = [x for x in v if x is not None]
                mean, lo, hi = mean_ci(v) if v else (float("nan"),) * 3
                cells.append("" if mean != mean else f"{mean:.3f} [{lo:.3f}, {hi:.3f}]")
            out[f"{m} {name}"] = cells
        return pd.DataFrame(out)

    def plot(self, kind: str = "timespace") -> Figure:
        """Draw a figure: ``timespace``, ``headways``, ``waits`` or ``cv``."""
        from safestop.experiments.compare import figures as cp

        makers = {"timespace": cp.timespace_figure, "headways": cp.headway_figure, "waits": cp.wait_figure,
                  "cv": cp.cv_figure}
        if kind not in makers:
            raise ValueError(f"kind must be one of {', '.join(makers)}, got {kind!r}")
        return makers[kind](self)


def _aggregate(how: str, values: list[float]) -> tuple[float, float, float]:
    """(value, low, high) of a measure over runs: the mean and its 95% interval, or a sum or maximum (no interval)."""
    nan = float("nan")
    if not values:
        return nan, nan, nan
    if how == "sum":
        return float(sum(values)), nan, nan
    if how == "max":
        return float(max(values)), nan, nan
    return mean_ci(values)


def _row(stats: pd.DataFrame, metric: str, policy: str) -> tuple[float, float, float]:
    """(mean, low, high) of one metric and policy from statistics() indexed by (metric, policy)."""
    m, lo, hi = (float(x) for x in stats.loc[(metric, policy), ["mean", "ci_low", "ci_high"]].to_numpy())
    return m, lo, hi


def _cell(m: float, lo: float, hi: float) -> str:
    """``mean [low, high]``; a mean of one run has no interval, and says so."""
    if m != m:
        return ""
    if lo != lo:
        return f"{_fmt(m)} (no CI: one run)"
    return f"{_fmt(m)} [{_fmt(lo)}, {_fmt(hi)}]"


def _fmt(x: float) -> str:
    if abs(x) >= 1000:
        return f"{x:,.0f}"
    if abs(x) >= 10:
        return f"{x:.1f}"
    return f"{x:.3g}" if abs(x) < 1 else f"{x:.2f}"


def compare(
    scenario: Scenario,
    specs: Sequence[PolicySpec],
    *,
    runs: int,
    first_seed: int = 0,
    duration_s: int | None = None,
    workers: int | None = None,
    timing: bool = True,
    out: Path | None = None,
    run_figures: bool | str = False,
    command: str = "",
    progress: Callable[[int, int], None] | None = None,
    backend: str = "builtin",
    traffic: str | None = None,
    overwrite: bool = False,
    warmup_s: int | None = None,
    arrivals: str | None = None,
    echo: Callable[[str], None] | None = None,
) -> CompareResult:
    """Run every policy on the same seeds; with ``out``, write the report and every run's folder.

    ``out`` must be new, empty, or an earlier comparison and ``overwrite`` (:func:`safestop.io.check_out`).
    With one run a policy's measures have no confidence interval (NaN; the tables say so).

    ``backend`` is the plant (``builtin`` or ``sumo``, with ``traffic`` a SUMO traffic preset or file).
    ``warmup_s`` and ``arrivals`` override the scenario's ``startup`` (the warm-up the measures
    leave out, and ``from_start`` or ``after_virtual_bus``); the report says which start-up it used.

    ``run_figures`` says which run folders get position.png and waiting.png: ``first`` (the first
    seed's), ``all`` or ``none`` (``True`` is all, ``False`` none). ``workers`` processes share the
    runs (default: one per core); ``progress`` is called with (runs done, runs in all) once the runs
    are under way and after each run.

    With ``out``, every run is kept the moment it finishes, beside the output
    (:mod:`safestop.experiments.resume`), so a comparison that is killed or interrupted resumes
    where it stopped when run again with the same settings; ``echo`` is told how many runs it kept.
    """
    if isinstance(runs, bool) or not isinstance(runs, int) or not 1 <= runs <= MAX_RUNS:
        raise ConfigError(f"must be a number of runs from 1 to {MAX_RUNS}, got {runs!r}", field="runs")
    if isinstance(first_seed, bool) or not isinstance(first_seed, int) or first_seed < 0:
        raise ConfigError(f"must be a non-negative integer, got {first_seed!r}", field="seed")
    if duration_s is not None and (isinstance(duration_s, bool) or not isinstance(duration_s, int) or duration_s < 1):
        raise ConfigError(f"must be a positive number of seconds, got {duration_s!r}", field="duration_s")
    workers = (os.cpu_count() or 1) if workers is None else workers
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"must be at least 1, got {workers!r}", field="workers")
    specs = list(specs)
    if not specs:
        raise ConfigError(": give at least one policy", field="policies")
    scenario = with_startup(scenario, warmup_s=warmup_s, arrivals=arrivals)
    _check_window(scenario, duration_s, given=warmup_s is not None)
    if out is not None:
        check_out(out, "compare", overwrite=overwrite)
    from safestop.plants.backends import check_backend

    check_backend(backend, traffic)
    seeds = list(range(first_seed, first_seed + runs))
    modes = _check(specs, scenario, seeds, duration_s, timing, backend, traffic)
    if out is None:
        return _execute(scenario, specs, seeds, duration_s, workers, timing, None, run_figures, progress, modes,
                        backend, traffic)
    store = ResumeStore(out, "comparison")
    store.open()
    try:
        with atomic_dir(out, "compare", overwrite=overwrite) as tmp:
            result = _execute(scenario, specs, seeds, duration_s, workers, timing, store, run_figures, progress,
                              modes, backend, traffic, echo=echo, folder=tmp)
            write_report(result, tmp, command=command, duration_s=duration_s)
    except BaseException:
        store.close()
        raise
    store.remove()
    return result


def with_startup(scenario: Scenario, *, warmup_s: int | None = None, arrivals: str | None = None) -> Scenario:
    """``scenario`` with its start-up overridden (``None`` keeps the scenario's own).

    Errors are of field ``warmup_s`` or ``arrivals`` (the command line words them ``--warmup``, ``--arrivals``).
    """
    if warmup_s is None and arrivals is None:
        return scenario
    if warmup_s is not None and (isinstance(warmup_s, bool) or not isinstance(warmup_s, int)
                                 or not 0 <= warmup_s <= MAX_DURATION_S):
        raise ConfigError(f"must be a number of seconds from 0 to {MAX_DURATION_S}, got {warmup_s!r}",
                          field="warmup_s")
    if arrivals is not None and arrivals not in ARRIVALS:
        raise ConfigError(f"must be one of {', '.join(ARRIVALS)}, got {arrivals!r}", field="arrivals")
    data = scenario.model_dump()
    if warmup_s is not None:
        data["startup"]["warmup_s"] = warmup_s
        until = data["startup"]["measure_until_s"]
        if until is not None and until <= warmup_s:
            raise ConfigError(f"must be before the scenario's startup.measure_until_s ({until} s), got {warmup_s}",
                              field="warmup_s")
    if arrivals is not None:
        data["startup"]["arrivals"] = arrivals
    return Scenario.from_dict(data, source=scenario.name)


def _check_window(scenario: Scenario, duration_s: int | None, *, given: bool) -> None:
    """Refuse a warm-up that leaves the measures nothing: it must end before the run does."""
    warmup = scenario.startup.warmup_s
    end = scenario.timetable.service_span_s if duration_s is None else duration_s
    if warmup and warmup >= end:
        if given:
            raise ConfigError(f"must be before the end of the run ({end} s), or the measures cover nothing; "
                              f"got {warmup}", field="warmup_s")
        raise ConfigError(f"the scenario's startup.warmup_s ({warmup} s) must be before the end of the run ({end} s), "
                          "or the measures cover nothing; shorten it with {warmup_s}", mentions=("warmup_s",))


def describe_startup(scenario: Scenario) -> str:
    """One sentence saying how the runs started and what the measures cover."""
    su = scenario.startup
    if su.arrivals == "after_virtual_bus":
        where = ("every street stop" if su.virtual_hold_stops is None
                 else "stops " + ", ".join(str(m) for m in su.virtual_hold_stops))
        hold = (f", holding {su.virtual_hold_s:g} s at {where}" if su.virtual_hold_s
                else "; a holding strategy's virtual bus holds its mean hold, the slack, at its control stops")
        start = (f"Passengers start arriving at each stop once a virtual bus, one scheduled headway ahead of the "
                 f"first trip{hold}, is ready to leave it (startup.arrivals = after_virtual_bus)")
    else:
        start = "Passengers arrive at every stop from 0 s (startup.arrivals = from_start)"
    if su.windowed:
        end = f" and before {su.measure_until_s} s" if su.measure_until_s is not None else ""
        window = (f"; the measures cover the trips dispatched and the passengers arriving from {su.warmup_s} s"
                  f"{end} (warm-up {su.warmup_s} s).")
    else:
        window = "; the measures cover the whole run (no warm-up)."
    return start + window


def _execute(scenario: Scenario, specs: list[PolicySpec], seeds: list[int], duration_s: int | None, workers: int,
             timing: bool, store: ResumeStore | None, figures: bool | str,
             progress: Callable[[int, int], None] | None, modes: dict[str, str], backend: str = "builtin",
             traffic: str | None = None, *, echo: Callable[[str], None] | None = None,
             folder: Path | None = None) -> CompareResult:
    """Run what the resume store lacks; with ``folder``, put every run's folder under ``folder/runs``."""
    root = None if store is None else str(store.root)
    tasks: list[_Task] = [
        (_run_spec(scenario, spec, seed, duration_s, timing, _draws(figures, seed == seeds[0]), backend, traffic),
         spec.label, root, seed == seeds[0])
        for spec in specs for seed in seeds]
    records: list[RunRecord] = run_missing(
        [_task_key(task) for task in tasks], store,
        lambda todo, hook: run_pool(_run_one, [tasks[i] for i in todo], workers=workers, progress=hook),
        progress=progress, echo=echo)
    if store is not None and folder is not None:
        runs = [(spec, seed) for spec in specs for seed in seeds]  # the tasks' order
        for task, (spec, seed) in zip(tasks, runs, strict=True):
            store.link_into(_task_key(task), folder / "runs" / spec.slug / f"seed-{seed}")
    return CompareResult(scenario, specs, seeds, records, modes)


def _draws(figures: bool | str, first: bool) -> bool:
    """Whether a run folder gets its figures: ``figures`` is first, all or none (True: all, False: none)."""
    if isinstance(figures, bool):
        return figures
    return figures == "all" or (figures == "first" and first)


def write_report(result: CompareResult, folder: Path, *, command: str = "", duration_s: int | None = None) -> None:
    """Write report.html, report.md, tables, figures, compare.json and the scenario into ``folder``."""
    from safestop.experiments.compare import figures as cp

    sc = result.scenario
    span = duration_s if duration_s is not None else sc.timetable.service_span_s
    rep = Report(f"Strategies compared on {sc.name}")
    rep.text(f"{sc.description} {sc.timetable.buses} bus(es), scheduled headway {sc.headway:g} s, "
             f"{len(result.seeds)} run(s) per policy on seeds {result.seeds[0]}-{result.seeds[-1]} "
             f"(common random numbers), {span} s simulated per run.")
    rep.text(describe_startup(sc))
    rep.table("policies", pd.DataFrame({
        "policy": [s.label for s in result.specs], "name": [s.name for s in result.specs],
        "operating mode": [result.modes[s.label] for s in result.specs],
        "parameters": [", ".join(f"{k}={v}" for k, v in result.runs(s.label)[0].summary["policy"].items()
                                 if k not in ("name", "operating_mode")) for s in result.specs]}).astype(str),
        caption="Policies and the operating mode each ran in")
    if command:
        rep.text("Regenerate with:")
        rep.code(command)
    rep.heading("Means with 95% confidence intervals")
    rep.table("summary", result.table(), caption="mean [95% confidence interval] over the runs (Student t)")
    for warning in result.timetable_warnings():
        rep.text(f"Warning: {warning}.")
    for note in result.wait_notes():
        rep.text(f"Note: {note}.")
    if len(result.specs) > 1:
        rep.table("reductions", result.reductions(),
                  caption=f"reduction against {result.specs[0].label}, paired by seed (positive: better)")
    rep.heading("Headway regularity along the route")
    rep.table("headway_cv_by_stop", result.headway_cv_by_stop(),
              caption="coefficient of variation of departure headways at each stop")
    rep.figure("headway_cv", cp.cv_figure(result), "Headway cv at each stop: bunching grows where it rises")
    rep.heading("Figures")
    rep.figure("timespace", cp.timespace_figure(result), f"Time-space diagram of every bus, seed {result.seeds[0]}")
    rep.figure("headways", cp.headway_figure(result), f"Departure headway at each stop over time, seed "
               f"{result.seeds[0]}; dashed: the target, dotted: a quarter of it (bunching)")
    rep.figure("waits", cp.wait_figure(result), "Distribution of passenger waits, every run")
    rep.heading("How the measures are defined")
    rep.text("Headways are the times between successive departures from a stop. AWT = sum h^2 / (2 sum h) is the "
             "mean wait of passengers arriving at random, SWT the same from the timetable's headways, EWT = AWT - "
             "SWT. Lateness: departure minus scheduled departure (late positive). On time: departed between "
             "1 min early and 5 min late. Holding: seconds a bus stayed after its riders were off and nobody "
             "waited. Load: riders on board leaving a stop. Waits of passengers still waiting at the end count "
             "as the wait so far. Every run's folder is under `runs/`.")
    rep.table("runs", _per_run(result), caption="every run", floatfmt="{:.3f}")
    rep.write(folder)
    (folder / "scenario.toml").write_text(sc.to_toml(), encoding="utf-8")
    stats = result.statistics()
    (folder / "compare.json").write_text(dumps_json({
        "scenario": sc.name,
        "policies": [{"label": s.label, "name": s.name, "params": s.params, "operating_mode": result.modes[s.label]}
                     for s in result.specs],
        "seeds": result.seeds,
        "duration_s": span,
        "startup": sc.startup.model_dump(),
        "command": command,
        "software": {"safestop": version("safestop"), "numpy": np.__version__, "pandas": pd.__version__,
                     "python": sys.version.split()[0]},
        "statistics": [{k: (None if isinstance(v, float) and v != v else v) for k, v in row.items()}
                       for row in stats.to_dict(orient="records")],
        "warnings": result.timetable_warnings(),
        "notes": result.wait_notes(),
    }), encoding="utf-8")


def _per_run(result: CompareResult) -> pd.DataFrame:
    wide = result.to_pandas().pivot_table(index=["policy", "seed"], columns="metric", values="value",
                                          aggfunc="first", sort=False, dropna=False)
    keys = [k for k, _, _ in METRICS if k in wide.columns]
    return wide[keys].reset_index()


class _ProgressBar:
    """A Rich progress bar on standard error, started at the first call (after the workers)."""

    def __init__(self, label: str) -> None:
        from rich.console import Console

        self.label = label
        self.console = Console(stderr=True)
        self._bar: Any = None
        self._task: Any = None

    def __call__(self, done: int, total: int) -> None:
        if self._bar is None:
            from rich.markup import escape
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self._bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                                 TimeElapsedColumn(), console=self.console, transient=True,
                                 disable=not self.console.is_terminal)
            self._bar.start()
            self._task = self._bar.add_task(escape(self.label), total=total)  # a name is text, not markup
        self._bar.update(self._task, completed=done)

    def close(self) -> None:
        """Stop the bar (if it was started and is not stopped yet)."""
        if self._bar is not None:
            self._bar.stop()
            self._bar = None


def with_horizon(specs: list[PolicySpec], horizon_s: int | str) -> list[PolicySpec]:
    """Give every look-ahead policy that does not set its own ``horizon_s`` this one (``--horizon``)."""
    out, applied = [], False
    for spec in specs:
        if "horizon_s" not in spec.params and has_param(spec.name, "horizon_s"):
            spec = PolicySpec(spec.label, spec.name, {**spec.params, "horizon_s": horizon_s})
            applied = True
        out.append(spec)
    if not applied:
        raise ConfigError(": none of the policies has a look-ahead horizon left to set (lookahead has one)",
                          field="horizon_s")
    return out
