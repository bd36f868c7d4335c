"""``safestop reproduce``: the paper's experiment (its Section IV) as one command.

The look-ahead controller runs at every horizon for every seed, and the timetable-following
baseline for every seed, all on common random numbers (a seed's passengers are the same whatever
the policy does). The runs are spread over worker processes; each worker simulates and writes the
run's own folder under ``runs/``. The parent gathers a compact digest of every run
(:mod:`safestop.experiments.reproduce.tables`) and writes the report (:mod:`safestop.experiments.reproduce.report`):
``report.html`` (one self-contained page), ``report.md``, the tables as CSV, the figures as PNG.

Besides the paper's runs, two checks rerun the baseline and the controller at the report's horizon
on the same seeds: *fast-boarding*, with a boarding rate at which every scheduled dwell is long
enough for the passengers who gather in a headway, separates what the controller gains by arriving
early from what the baseline loses by leaving passengers behind; *long-service* runs three times as
long, to see how far the reduction grows while the baseline's queues do (docs/results.md).
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from safestop.errors import ConfigError, FieldError
from safestop.experiments.reproduce.tables import (
    FAST_VARIANT,
    LONG_FACTOR,
    LONG_VARIANT,
    PAPER_VARIANT,
    RunDigest,
    digest_run,
)
from safestop.experiments.reproduce.tasks import RunTask
from safestop.experiments.reproduce.timing import WARM_UP_S, CpuTimedPolicy, retime_slowest, warm_up
from safestop.experiments.resume import ResumeStore, run_key, run_missing
from safestop.experiments.runner import ProgressHook, check_policy_params, run, run_pool, validate_all
from safestop.io import atomic_dir, check_out, dumps_json
from safestop.model.builtin import load_scenario
from safestop.model.randomness import check_seed
from safestop.model.rules import MAX_HORIZON_S
from safestop.model.scenario import Scenario

if TYPE_CHECKING:
    from rich.progress import TaskID

__all__ = [
    "CpuTimedPolicy",
    "FAST_VARIANT",
    "LONG_FACTOR",
    "LONG_VARIANT",
    "PAPER_VARIANT",
    "ReproduceConfig",
    "ReproduceOutcome",
    "RunTask",
    "fast_boarding_rate",
    "parse_horizons",
    "plan_tasks",
    "reproduce",
]

MANIFEST = "reproduce.json"
DECISION_CPU_FILE = "decision_cpu.parquet"  # in each timed run's folder: t_s, decision_cpu_ms, gc_ms
RUN_FIGURES = ("first", "all", "none")


def parse_horizons(text: str) -> tuple[int, ...]:
    """``"4-9"`` -> (4, 5, 6, 7, 8, 9); ``"4,5,9"`` -> (4, 5, 9); ``"5"`` -> (5,). Sorted, unique."""
    bad = ConfigError(
        f"must be a range like 4-9 or a list like 4,5,9 of seconds from 1 to {MAX_HORIZON_S}, got {text!r}",
        field="horizons")
    values: set[int] = set()
    for part in text.replace(" ", "").split(","):
        lo, sep, hi = part.partition("-")
        try:
            first, last = (int(lo), int(hi)) if sep else (int(lo), int(lo))
        except ValueError:
            raise bad from None
        if first > last or first < 1 or last > MAX_HORIZON_S:
            raise bad
        values.update(range(first, last + 1))
    return tuple(sorted(values))


@dataclass(frozen=True)
class ReproduceConfig:
    """What to run. Defaults are the paper's: 20 runs at each look-ahead horizon from 4 to 9 s.

    ``duration_s`` defaults to the scenario's service span (one hour for ``bellaire``);
    ``workers`` to the machine's cores. ``run_figures`` says which run folders get the run's own
    position.png and waiting.png: ``first`` (the first seed of every policy), ``all`` or ``none``;
    drawing them for every run costs more CPU time than all the simulations. ``sensitivity`` adds
    the fast-boarding and long-service checks.
    """

    runs: int = 20
    horizons: tuple[int, ...] = (4, 5, 6, 7, 8, 9)
    duration_s: int | None = None
    workers: int | None = None
    scenario: str = "bellaire"
    seed_base: int = 0
    record_timing: bool = True
    run_figures: str = "first"
    sensitivity: bool = True
    backend: str = "builtin"
    traffic: str | None = None

    def __post_init__(self) -> None:
        from safestop.plants.backends import check_backend

        check_backend(self.backend, self.traffic)
        if isinstance(self.runs, bool) or not isinstance(self.runs, int) or not 2 <= self.runs <= 1000:
            raise ConfigError(f"must be from 2 to 1000 (a confidence interval needs two paired runs), "
                              f"got {self.runs!r}", field="runs")
        if not self.horizons or any(isinstance(h, bool) or not isinstance(h, int) for h in self.horizons):
            raise ConfigError(f"must be seconds from 1 to {MAX_HORIZON_S}, got {self.horizons!r}", field="horizons")
        for h in self.horizons:  # the look-ahead policy's own check, as every command makes it
            try:
                check_policy_params("lookahead", {"horizon_s": h})
            except FieldError as exc:
                raise ConfigError(exc.reason, field="horizons") from None
        if self.duration_s is not None and (
            isinstance(self.duration_s, bool) or not isinstance(self.duration_s, int) or self.duration_s < 1
        ):
            raise ConfigError(f"must be a positive number of seconds, got {self.duration_s!r}", field="duration_s")
        if self.workers is not None and (
            isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 1
        ):
            raise ConfigError(f"must be at least 1, got {self.workers!r}", field="workers")
        if self.run_figures not in RUN_FIGURES:
            raise ConfigError(f"must be one of {', '.join(RUN_FIGURES)}, got {self.run_figures!r}", field="figures")
        try:
            check_seed(self.seed_base)
        except ConfigError:
            raise ConfigError(f"must be a non-negative integer, got {self.seed_base!r}", field="seed") from None

    @property
    def seeds(self) -> list[int]:
        """The seeds every policy runs on (common random numbers)."""
        return list(range(self.seed_base, self.seed_base + self.runs))


@dataclass
class ReproduceOutcome:
    """What a reproduction wrote and how long it took."""

    out: Path
    report_html: Path
    report_md: Path
    runs: int
    workers: int
    wall_s: float
    digests: list[RunDigest] = field(default_factory=list, repr=False)


def fast_boarding_rate(scenario: Scenario) -> float | None:
    """Return a boarding rate at which every stop's scheduled dwell boards twice a headway's mean arrivals.

    ``None`` when the scenario's own rate is already that fast, or no stop has a scheduled dwell.
    """
    demand = scenario.demand
    peak = demand.scale * max(demand.stop_scale or [1.0]) * max([f for _, f in demand.profile or []] or [1.0])
    per_headway = demand.batch_distribution(peak).mean * scenario.headway / demand.period_s
    dwells = [s.dwell_s for s in scenario.route.stops if s.dwell_s > 0]
    if not dwells:
        return None
    rate = 2.0 * per_headway / min(dwells)
    return rate if rate > scenario.boarding.mean_board_rate_pps else None


def _with_board_rate(scenario: Scenario, rate: float) -> Scenario:
    data = scenario.model_dump(mode="python")
    data["boarding"]["board_rate_pps"] = rate
    data["boarding"]["board_time_s"] = None  # boarding times per rider give way to the fast rate
    data["name"] = f"{scenario.name}-{FAST_VARIANT}"
    return Scenario.from_dict(data, source=f"{scenario.name} ({FAST_VARIANT})")


def _with_service_span(scenario: Scenario, span_s: int) -> Scenario:
    data = scenario.model_dump(mode="python")
    data["timetable"]["service_span_s"] = max(span_s, scenario.timetable.service_span_s)
    data["name"] = f"{scenario.name}-{LONG_VARIANT}"
    return Scenario.from_dict(data, source=f"{scenario.name} ({LONG_VARIANT})")


def featured_horizon(config: ReproduceConfig, scenario: Scenario) -> int:
    """Pick the horizon the report's main tables and figures show: the scenario's (5 s, the paper's final runs)."""
    wanted = scenario.controller.horizon_s
    return wanted if wanted in config.horizons else config.horizons[0]


def plan_tasks(config: ReproduceConfig, scenario: Scenario, duration_s: int) -> list[RunTask]:
    """Every run, in a fixed order: per variant, the baseline then each horizon, each over every seed."""
    variants: list[tuple[str, Scenario, tuple[int, ...], int]] = [
        (PAPER_VARIANT, scenario, config.horizons, duration_s)]
    featured = (featured_horizon(config, scenario),)
    rate = fast_boarding_rate(scenario) if config.sensitivity else None
    if rate is not None:
        variants.append((FAST_VARIANT, _with_board_rate(scenario, rate), featured, duration_s))
    if config.sensitivity:
        long_s = LONG_FACTOR * duration_s
        variants.append((LONG_VARIANT, _with_service_span(scenario, long_s), featured, long_s))
    tasks = []
    for variant, sc, horizons, seconds in variants:
        for horizon in (None, *horizons):
            for seed in config.seeds:
                tasks.append(RunTask(variant, "baseline" if horizon is None else "lookahead", horizon, seed,
                                     seconds, sc, config.record_timing,
                                     config.run_figures == "all" or (config.run_figures == "first" and
                                                                     seed == config.seed_base),
                                     config.backend, config.traffic))
    return tasks


def task_key(task: RunTask) -> str:
    """The resume store's key of a reproduction's run (:func:`safestop.experiments.resume.run_key`)."""
    return run_key({"spec": task.spec().key(), "variant": task.variant, "label": task.label, "figures": task.figures})


def _cost_estimate(task: RunTask) -> float:
    """Relative cost of a run, to start the longest first (the DP's work grows with the horizon)."""
    return task.duration_s * (0.2 if task.horizon_s is None else 1.0 + task.horizon_s)


def _run_task(job: tuple[RunTask, str]) -> RunDigest:
    """Worker: simulate one run, store its folder and digest in the resume store, return the digest."""
    from safestop.experiments.resume import partial_folder, save_run

    task, store_root = job
    spec = task.spec()
    timed = CpuTimedPolicy(spec.make_policy()) if task.record_timing else None
    try:
        output = run(spec, policy=timed)
    finally:
        if timed is not None:
            timed.close()
    folder = partial_folder(Path(store_root), task_key(task))
    output.write_into(folder)
    cpu_ms = gc_ms = None
    if timed is not None:
        cpu_ms, gc_ms = np.asarray(timed.cpu_ms, dtype=float), np.asarray(timed.gc_ms, dtype=float)
        pd.DataFrame({"t_s": np.arange(cpu_ms.size, dtype=np.int64), "decision_cpu_ms": cpu_ms,
                      "gc_ms": gc_ms}).to_parquet(folder / DECISION_CPU_FILE, index=False)
    digest = digest_run(output.result, variant=task.variant, label=task.label, horizon_s=task.horizon_s,
                        folder=task.folder, elapsed_s=output.elapsed_s, cpu_s=output.cpu_s, decision_cpu_ms=cpu_ms,
                        decision_gc_ms=gc_ms)
    save_run(Path(store_root), task_key(task), digest, folder)
    return digest


def _execute(tasks: list[RunTask], store: ResumeStore, workers: int, warm_horizon: int,
             progress: ProgressHook | None, echo: Callable[[str], None] | None = None) -> list[RunDigest]:
    """Run every task the resume store lacks on ``workers`` processes; the digests in the tasks' order.

    The costliest start first; ``echo`` and ``progress`` are told as
    :func:`~safestop.experiments.resume.run_missing` tells them.
    """

    def run_these(todo: list[int], hook: ProgressHook | None) -> list[RunDigest]:
        first = tasks[todo[0]]
        return run_pool(_run_task, [(tasks[i], str(store.root)) for i in todo], workers=workers, progress=hook,
                        initializer=warm_up, initargs=(first.scenario, warm_horizon, first.record_timing))

    return run_missing([task_key(task) for task in tasks], store, run_these, progress=progress, echo=echo,
                       first=lambda i: -_cost_estimate(tasks[i]))


LIBRARY_COMMAND = "safestop.experiments.reproduce.run.reproduce(config) with the settings below"


def reproduce(config: ReproduceConfig, out: Path | str, *, progress: ProgressHook | None = None,
              echo: Callable[[str], None] | None = None, overwrite: bool = False,
              command: str = LIBRARY_COMMAND) -> ReproduceOutcome:
    """Run the experiment and write its folder atomically: the runs, the report, its tables and figures.

    Every run is kept as it finishes (:mod:`safestop.experiments.resume`), so a reproduction that
    is killed or interrupted resumes where it stopped when run again with the same settings.
    ``echo`` is told how many runs an earlier, interrupted reproduction had finished. ``out`` must
    be new, empty, or an earlier reproduction and ``overwrite`` (:func:`safestop.io.check_out`).
    ``command`` is what the report says made it (the command line gives its own words).
    """
    from safestop.experiments.reproduce.report import write_report
    from safestop.experiments.reproduce.tables import build_tables

    out = Path(out)
    check_out(out, "reproduce", overwrite=overwrite)
    scenario = load_scenario(config.scenario)
    duration = config.duration_s if config.duration_s is not None else scenario.timetable.service_span_s
    tasks = plan_tasks(config, scenario, duration)
    validate_all([t.spec() for t in tasks])
    workers = min(config.workers or os.cpu_count() or 1, len(tasks))
    featured = featured_horizon(config, scenario)
    started = time.perf_counter()
    load_before = _load_average()
    store = ResumeStore(out)
    store.open()
    try:
        with atomic_dir(out, "reproduce", overwrite=overwrite) as tmp:
            digests = _execute(tasks, store, workers, featured, progress, echo)
            for task in tasks:
                store.link_into(task_key(task), tmp / task.folder)
            fast = next((t.scenario for t in tasks if t.variant == FAST_VARIANT), None)
            long = next((t.scenario for t in tasks if t.variant == LONG_VARIANT), None)
            tables = build_tables(digests, scenario, fast, featured, duration, long)
            load: tuple[float | None, float | None] = (load_before, _load_average())
            if config.record_timing:
                tables.retimed = retime_slowest(tasks, digests)
            else:  # no times at all: the same settings write the same bytes (the times differ run to run)
                tables.runs = tables.runs.drop(columns=["wall_s", "cpu_s"])
                load = (None, None)
            run_wall_s = time.perf_counter() - started
            write_report(tmp, tables, _manifest(config, command, scenario, fast, duration, featured, workers,
                                                run_wall_s, load, tasks))
            wall_s = time.perf_counter() - started
            manifest = _manifest(config, command, scenario, fast, duration, featured, workers, wall_s, load, tasks)
            (tmp / MANIFEST).write_text(dumps_json(manifest), encoding="utf-8")
    except BaseException:
        store.close()
        raise
    store.remove()
    return ReproduceOutcome(out, out / "report.html", out / "report.md", len(tasks), workers, wall_s, digests)


def software_versions() -> dict[str, str]:
    """Versions of Python and of the packages that produced the numbers."""
    import platform
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for name in ("safestop", "numpy", "pandas", "pyarrow", "scipy", "matplotlib", "pydantic", "numba"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not installed"
    out["platform"] = f"{platform.system()} {platform.machine()}, {os.cpu_count()} cores"
    return out


def _load_average() -> float | None:
    """Return the one-minute load average of the machine, where the system tells it."""
    try:
        return round(os.getloadavg()[0], 2)
    except (AttributeError, OSError):
        return None


def _manifest(config: ReproduceConfig, command: str, scenario: Scenario, fast: Scenario | None, duration: int,
              featured: int, workers: int, wall_s: float, load: tuple[float | None, float | None],
              tasks: list[RunTask]) -> dict[str, object]:
    settings = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(config).items()}
    return {
        "command": command,
        "settings": {**settings, "duration_s": duration, "workers": workers},
        "scenario": scenario.name,
        "featured_horizon_s": featured,
        "warm_up_s": WARM_UP_S,
        "seeds": config.seeds,
        "fast_boarding_rate_pps": None if fast is None else fast.boarding.board_rate_pps,
        "software": software_versions(),
        "wall_s": round(wall_s, 1) if config.record_timing else None,
        "load_average": {"before": load[0], "after": load[1], "cores": os.cpu_count()},
        "runs": [t.folder for t in tasks],
    }


@contextmanager
def _terminal_progress(label: str) -> Iterator[ProgressHook]:
    """Show a Rich progress bar on standard error when it is a terminal; a line every 30 s otherwise.

    The bar (and its refresh thread) starts at the hook's first call, once the workers exist.
    """
    from rich.console import Console

    console = Console(stderr=True)
    if not console.is_terminal:
        last = [0.0]

        def line(done: int, total: int) -> None:
            now = time.perf_counter()
            if not last[0] or now - last[0] >= 30 or done == total:
                last[0] = now
                console.print(f"  {label}: {done} of {total} done", highlight=False)

        yield line
        return
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                   TextColumn("left"), TimeRemainingColumn(), console=console, transient=True)
    task: list[TaskID] = []

    def hook(done: int, total: int) -> None:
        if not task:
            bar.start()
            task.append(bar.add_task(label, total=total))
        bar.update(task[0], completed=done, total=total)

    try:
        yield hook
    finally:
        if task:
            bar.stop()


def run_command(config: ReproduceConfig, out: Path, echo: Callable[[str], None], *,
                overwrite: bool = False, command: str = LIBRARY_COMMAND) -> ReproduceOutcome:
    """Do what ``safestop reproduce`` does: run with a progress bar, then say where the report is.

    Ctrl-C stops the workers and prints one line (exit status 130); the finished runs are kept
    and the same command resumes them.
    """
    from rich.console import Console

    from safestop.experiments.resume import resume_folder

    check_out(out, "reproduce", overwrite=overwrite)
    scenario = load_scenario(config.scenario)
    duration = config.duration_s if config.duration_s is not None else scenario.timetable.service_span_s
    tasks = plan_tasks(config, scenario, duration)
    workers = min(config.workers or os.cpu_count() or 1, len(tasks))
    longer = sorted({t.duration_s for t in tasks} - {duration})
    extra = "".join(f", the long-service check {s} s" for s in longer)
    echo(f"reproducing on {scenario.name}: {len(tasks)} runs on {workers} worker(s), {duration} s each{extra}")
    try:
        with _terminal_progress("runs") as hook:
            outcome = reproduce(config, out, progress=hook, echo=echo, overwrite=overwrite, command=command)
    except KeyboardInterrupt:
        Console(stderr=True).print(f"safestop: interrupted; the finished runs are kept in {resume_folder(out)}: "
                                   "run the same command again to resume", highlight=False, soft_wrap=True)
        raise SystemExit(130) from None
    minutes, seconds = divmod(math.ceil(outcome.wall_s), 60)
    echo(f"{outcome.runs} runs in {minutes} min {seconds:02d} s")
    echo(f"report: {outcome.report_html} (also {outcome.report_md.name}, tables/*.csv, figures/*.png, runs/)")
    return outcome


def read_manifest(out: Path | str) -> dict[str, object]:
    """Read the settings, seeds and versions an earlier reproduction recorded."""
    manifest: dict[str, object] = json.loads((Path(out) / MANIFEST).read_text(encoding="utf-8"))
    return manifest
