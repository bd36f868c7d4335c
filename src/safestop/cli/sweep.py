"""Parameter sweeps: many runs of one experiment, on every core or on a Dask cluster, resumable.

The pieces, each in its own module:

* :mod:`safestop.experiments.sweep.spec` - the sweep file;
* :mod:`safestop.experiments.sweep.plan` - its expansion into keyed runs;
* :mod:`safestop.experiments.sweep.store` - the result store, one atomically written folder per run;
* :mod:`safestop.experiments.sweep.execute` - running the runs on ``dask.distributed`` (or its synchronous scheduler);
* :mod:`safestop.experiments.sweep.report` - the tidy table, aggregates with 95% intervals, plots and the report.

This module re-exports them and defines the ``safestop sweep`` commands (``list``, ``validate``,
``plan``, ``run``, ``report``). Heavy imports (Dask, pandas, matplotlib) wait until a command
needs them, so the command line starts fast.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.console import Console

from safestop.errors import ConfigError
from safestop.experiments.sweep.plan import SweepPlan, plan_sweep
from safestop.experiments.sweep.spec import BUILTIN_SWEEPS, SweepFile, builtin_sweep_text, load_sweep

if TYPE_CHECKING:
    from rich.progress import Progress, TaskID

    from safestop.experiments.sweep.execute import SweepCounts
    from safestop.experiments.sweep.plan import PlannedRun

__all__ = [
    "BUILTIN_SWEEPS",
    "SweepFile",
    "SweepPlan",
    "builtin_sweep_text",
    "load_plan",
    "load_sweep",
    "plan_sweep",
    "sweep_app",
]

sweep_app = typer.Typer(no_args_is_help=True, rich_markup_mode=None,
                        help="Parameter sweeps: validate, plan, run (on Dask) and report.")
_out = Console(highlight=False, soft_wrap=True)
_err = Console(stderr=True, highlight=False, soft_wrap=True)

# A sweep with more simulated seconds than this to run is timed briefly, so that it says its
# estimate before it starts: at the paper-sensitivity sweep's measured pace (about 0.2 ms of wall
# time per simulated second on 2 workers) this is a minute or more; smaller sweeps just start.
_ESTIMATE_ABOVE_S = 300_000

_SweepArg = Annotated[str, typer.Argument(help=f"sweep TOML file, or a built-in: {', '.join(BUILTIN_SWEEPS)}")]


def load_plan(name_or_path: str | Path) -> SweepPlan:
    """Read, validate and expand a sweep file (or a built-in sweep by name)."""
    sweep, source, text, folder = load_sweep(name_or_path)
    return plan_sweep(sweep, source, text, folder)


def _duration(seconds: float) -> str:
    seconds = max(0.0, seconds)
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"


def _describe(plan: SweepPlan) -> str:
    """The sweep's size as a product that is right: design points x policies x seeds = slots."""
    sweep = plan.sweep
    runs = plan.runs
    n_policies, n_seeds = len(sweep.policies), len(sweep.seeds)
    points = len(plan.slots) // (n_policies * n_seeds)  # every block's points, a shared point once per block
    shared = f" ({plan.n_points} distinct)" if plan.n_points != points else ""
    return (f"sweep {sweep.name!r} on {plan.base.name}: {points} parameter point(s){shared} x "
            f"{n_policies} polic{'ies' if n_policies > 1 else 'y'} x {n_seeds} seed(s) = "
            f"{len(plan.slots)} runs, {len(runs)} distinct, {runs[0].duration_s if runs else 0} s each")


@sweep_app.command("list")
def sweep_list() -> None:
    """List the built-in sweeps."""
    from safestop.console import print_table

    rows = []
    for name in BUILTIN_SWEEPS:
        plan = load_plan(name)
        first = plan.sweep.description.splitlines()[0] if plan.sweep.description else ""
        rows.append((name, first, _describe(plan).split(": ", 1)[1]))
    print_table(("sweep", "description", "size"), rows)


@sweep_app.command("show")
def sweep_show(sweep: _SweepArg) -> None:
    """Print a sweep file (redirect a built-in one to a file to edit it)."""
    _sweep, _source, text, _folder = load_sweep(sweep)
    sys.stdout.write(text)


@sweep_app.command("validate")
def sweep_validate(sweep: _SweepArg) -> None:
    """Check a sweep file and every point of its design; exit 0 if valid, 2 with the reason if not."""
    plan = load_plan(sweep)
    _out.print(f"ok: {plan.source}: {_describe(plan)}")


@sweep_app.command("plan")
def sweep_plan(
    sweep: _SweepArg,
    workers: Annotated[int | None, typer.Option(min=1, help="worker processes (default: one per core)")] = None,
    out: Annotated[Path | None, typer.Option(help="a result folder: count only the runs it lacks")] = None,
    calibration_s: Annotated[int | None, typer.Option(
        min=1, help="cut timed calibration runs to this many simulated seconds (default: whole, if quick)")] = None,
    calibrate: Annotated[bool, typer.Option(help="time a few short runs per policy to estimate the duration")] = True,
) -> None:
    """Show how many runs a sweep has, its blocks, and an estimate of its time."""
    from safestop.experiments.sweep.execute import calibrate as timed
    from safestop.experiments.sweep.execute import default_workers, estimate_seconds
    from safestop.experiments.sweep.store import ResultStore

    plan = load_plan(sweep)
    _out.print(_describe(plan))
    for block in dict.fromkeys(r.block for r in plan.slots):
        points = len({tuple(sorted((k, repr(v)) for k, v in r.point.items())) for r in plan.slots if r.block == block})
        varied = plan.varied_in(block)
        _out.print(f"  {block}: {points} point(s), varies {', '.join(varied) or 'nothing'}")
    runs = plan.runs
    if out is not None:
        store = ResultStore(out)
        done, failed = store.done_keys(), store.failed_keys()
        runs = [r for r in runs if r.key not in done]
        _out.print(f"{out}: {len(plan.runs) - len(runs)} of them done, "
                   f"{sum(1 for r in runs if r.key in failed)} failed, {len(runs)} to run")
    if not calibrate or not runs:
        return
    n = workers if workers is not None else default_workers()
    start = time.perf_counter()
    rates = timed(plan, seconds=calibration_s)
    took = time.perf_counter() - start
    for policy, rate in rates.items():
        _out.print(f"  calibration: {policy} takes {rate * 1e3:.3f} ms of wall time per simulated second")
    total = estimate_seconds(runs, rates, 1)
    _out.print(f"estimate: {_duration(total)} of compute; about {_duration(total / n)} on {n} worker(s), "
               f"plus a few seconds to start the cluster (calibration took {took:.1f} s)")


class _Progress:
    """A progress bar (runs done, failed, time left) on a terminal; a line every 30 s otherwise."""

    def __init__(self, name: str, plan: SweepPlan) -> None:
        self.name = name
        self._plan = plan
        self.bar: Progress | None = None
        self.task: TaskID | None = None
        self.started = time.perf_counter()
        self.last_line = self.started

    def plan(self, counts: SweepCounts, todo: list[PlannedRun], workers: int | None, scheduler: str | None) -> None:
        """Say the sweep's size at once, before any cluster starts, and its estimate if it is long."""
        before = f", {counts.present} already done" if counts.present else ""
        skipped = (f", {counts.skipped_failed} failed before (skipped; --retry-failed runs them again)"
                   if counts.skipped_failed else "")
        _err.print(f"sweep {self.name}: {counts.total} runs{before}{skipped}; {counts.to_run} to run",
                   highlight=False, soft_wrap=True)
        if counts.damaged:
            shown = "; ".join(f"{key}: {why}" for key, why in list(counts.damaged.items())[:3])
            more = f"; and {len(counts.damaged) - 3} more" if len(counts.damaged) > 3 else ""
            _err.print(f"  {len(counts.damaged)} stored run(s) failed their checksums and run again ({shown}{more})",
                       highlight=False, soft_wrap=True)
        simulated = sum(r.duration_s for r in todo)
        if simulated >= _ESTIMATE_ABOVE_S:
            from safestop.experiments.sweep.execute import calibrate, default_workers, estimate_seconds

            _err.print(f"  {simulated} simulated seconds to run; timing a short run per policy for an estimate ...",
                       highlight=False, soft_wrap=True)
            rates = calibrate(self._plan, budget_s=1.0, per_policy=1)
            if scheduler is not None and scheduler != "synchronous":  # a cluster's size is known once connected
                where = f"{_duration(estimate_seconds(todo, rates, 1))} of compute, shared by the cluster's workers"
            else:
                n = 1 if scheduler == "synchronous" else workers if workers is not None else default_workers()
                where = f"{_duration(estimate_seconds(todo, rates, n))} on {n} worker(s)"
            _err.print(f"  estimate: about {where}", highlight=False, soft_wrap=True)

    def start(self, counts: SweepCounts) -> None:
        if counts.backend:
            _err.print(f"  started on {counts.backend}", highlight=False, soft_wrap=True)
        self.started = self.last_line = time.perf_counter()
        if counts.to_run and _err.is_terminal:
            from rich.markup import escape
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

            bar = Progress(
                TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                TextColumn("[green]done {task.fields[done]}"), TextColumn("[red]failed {task.fields[failed]}"),
                TimeElapsedColumn(), TextColumn("left"), TimeRemainingColumn(), console=_err,
            )
            bar.start()
            self.task = bar.add_task(escape(self.name), total=counts.to_run, done=0, failed=0)  # text, not markup
            self.bar = bar

    def update(self, counts: SweepCounts) -> None:
        if self.bar is not None and self.task is not None:
            self.bar.update(self.task, completed=counts.finished, done=counts.done, failed=counts.failed)
            return
        now = time.perf_counter()
        if now - self.last_line >= 30 or counts.finished == counts.to_run:
            self.last_line = now
            left = (now - self.started) / counts.finished * (counts.to_run - counts.finished)
            _err.print(f"  {counts.finished}/{counts.to_run}: done {counts.done}, failed {counts.failed}, "
                       f"about {_duration(left)} left")

    def stop(self) -> None:
        if self.bar is not None:
            self.bar.stop()
            self.bar = None


@sweep_app.command("run")
def sweep_run(
    sweep: _SweepArg,
    out: Annotated[Path, typer.Option(help="result folder; runs already in it are not run again")],
    overwrite: Annotated[bool, typer.Option("--overwrite", help="replace the store of another sweep in --out")] = False,
    workers: Annotated[int | None, typer.Option(min=1, help="worker processes (default: one per core)")] = None,
    scheduler: Annotated[str | None, typer.Option(
        help="run on an existing Dask cluster (tcp://HOST:PORT), or 'synchronous' in this process")] = None,
    retry_failed: Annotated[bool, typer.Option("--retry-failed", help="run failed runs again")] = False,
    scenario: Annotated[Path | None, typer.Option(
        help="run on this scenario file instead of the sweep's, or on every route of a folder written by "
             "`safestop gtfs import --all` (one store a route in --out, routes.csv and totals.csv)")] = None,
) -> None:
    """Run a sweep into a result folder; kill it at any time and run the same command to finish it.

    Exit status 0 when every run of the sweep is done, 1 if some failed (they are recorded with
    their error under failed/), 2 for a bad sweep file or option. A sweep whose scenario is a
    folder of scenarios (`gtfs import --all`) runs on every route of it.
    """
    sweep_file, source, text, folder = load_sweep(sweep)
    if scenario is not None:
        if not scenario.is_dir():
            from safestop.model.builtin import load_scenario

            load_scenario(str(scenario))  # a missing or bad file: the one line compare and simulate give
        sweep_file, folder = sweep_file.model_copy(update={"scenario": str(scenario)}), None
    target = Path(sweep_file.scenario) if folder is None else folder / sweep_file.scenario
    if target.is_dir():
        _run_network(sweep_file, source, text, target, out, overwrite, workers, scheduler, retry_failed)
        return
    plan = plan_sweep(sweep_file, source, text, folder)
    failed = _run_one(plan, out, overwrite, workers, scheduler, retry_failed)
    if failed:
        _err.print(f"{failed} run(s) failed: their errors are in {out / 'failed'}; "
                   "fix the cause and run again with --retry-failed")
        raise SystemExit(1)  # not typer.Exit: without standalone mode Click returns its code instead


def _run_one(plan: SweepPlan, out: Path, overwrite: bool, workers: int | None, scheduler: str | None,
             retry_failed: bool) -> int:
    """Run one plan into its store at ``out``, with its progress; returns how many runs failed."""
    from safestop.experiments.sweep.execute import run_sweep

    progress = _Progress(plan.sweep.name, plan)
    try:
        counts = run_sweep(plan, out, scheduler=scheduler, workers=workers, retry_failed=retry_failed,
                           overwrite=overwrite,
                           on_plan=lambda counts, todo: progress.plan(counts, todo, workers, scheduler),
                           on_start=progress.start, on_update=progress.update)
    except KeyboardInterrupt:
        progress.stop()
        _err.print(f"interrupted: every finished run is kept in {out}; run the same command again to finish")
        raise SystemExit(130) from None
    finally:
        progress.stop()
    failed = counts.failed + counts.skipped_failed
    rate = f" in {_duration(counts.elapsed_s)}" if counts.to_run else ""
    _out.print(f"{out}: {counts.present + counts.done} of {counts.total} runs done ({counts.done} now{rate}), "
               f"{failed} failed")
    return failed


def _run_network(sweep_file: SweepFile, source: str, text: str, scenarios: Path, out: Path, overwrite: bool,
                 workers: int | None, scheduler: str | None, retry_failed: bool) -> None:
    """``sweep run`` on a folder of scenarios: the sweep on every route, then the routes added up."""
    from safestop.experiments.sweep.network import network_key, network_plans, write_network
    from safestop.io import claim_folder

    plans = network_plans(sweep_file, source, text, scenarios)  # every route's plan checked before any run
    claim_folder(out, "sweep run", key=network_key(plans), name=f"{sweep_file.name} on {scenarios.name}",
                 overwrite=overwrite)
    failed = 0
    for n, (route, plan) in enumerate(plans):
        _err.print(f"route {n + 1} of {len(plans)}: {route}", highlight=False, soft_wrap=True)
        failed += _run_one(plan, out / route, False, workers, scheduler, retry_failed)
    write_network(out, scenarios, plans)
    _network_totals(out, [r for r, _ in plans], scenarios.name)
    if failed:
        _err.print(f"{failed} run(s) failed: their errors are in {out}/ROUTE/failed; "
                   "fix the cause and run again with --retry-failed")
        raise SystemExit(1)


def _network_totals(out: Path, routes: list[str], name: str) -> None:
    """Write a network sweep's routes.csv and totals.csv into ``out`` and print the totals."""
    from safestop.console import print_table
    from safestop.experiments.sweep.network import network_tables
    from safestop.io import atomic_write_text

    per_route, totals = network_tables(out, routes)
    atomic_write_text(out / "routes.csv", per_route.to_csv(index=False))
    atomic_write_text(out / "totals.csv", totals.to_csv(index=False))
    swept = [c for c in totals.columns if c not in ("policy", "policy_params", "metric", "mean", "ci_low", "ci_high",
                                                    "seeds")]
    print_table(("policy", *swept, "measure", "network total", "seeds"),
                [(str(r["policy"]), *(str(r[c]) for c in swept), str(r["metric"]),
                  f"{r['mean']:,.1f} [{r['ci_low']:,.1f}, {r['ci_high']:,.1f}]", str(r["seeds"]))
                 for _, r in totals.iterrows()],
                title=f"{name}: every route added up, seed by seed")
    _out.print(f"wrote {out}: one sweep store a route, routes.csv (each route's means), totals.csv (the network's)")


@sweep_app.command("report")
def sweep_report(
    folder: Annotated[Path, typer.Argument(help="a result folder written by `safestop sweep run`")],
    out: Annotated[Path | None, typer.Option(help="report folder (default: FOLDER/report): new or empty, or an "
                                                  "earlier report with --overwrite")] = None,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="replace an earlier report in --out")] = False,
) -> None:
    """Write the sweep's report: tidy runs table, aggregates with 95% intervals, plots, HTML and Markdown."""
    from safestop.experiments.sweep.network import read_network
    from safestop.experiments.sweep.report import write_report

    routes = read_network(folder)
    if routes is not None:  # a network: each route's report in its store, and the totals again
        if out is not None:
            raise ConfigError(f"{folder} is a network sweep: its reports go into each route's folder; leave out --out")
        for route in routes:
            target = write_report(folder / route, None, overwrite=overwrite)
            _out.print(f"wrote {target}")
        _network_totals(folder, routes, folder.name)
        return
    target = write_report(folder, out, overwrite=overwrite)
    _out.print(f"wrote {target}: report.html, report.md, runs.parquet/csv, aggregates.parquet/csv")
