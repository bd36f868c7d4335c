"""Running a sweep's runs on Dask and keeping every result.

A run is a plain function of its task (:func:`execute_run`): it simulates on a worker and returns
the run's files as bytes, or its error. The client, and only the client, writes them into the
:class:`~safestop.experiments.sweep.store.ResultStore`, so a remote cluster needs no shared file system and
the store has a single writer. Three places to run:

* a ``LocalCluster`` of worker processes, one thread each, as many as the machine has cores;
* an existing cluster by its scheduler's address (``tcp://HOST:PORT``), unchanged;
* Dask's synchronous scheduler in this process (``"synchronous"``), for debugging and tests.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import signal
import socket
import tempfile
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from importlib.metadata import version
from itertools import islice
from pathlib import Path
from typing import Any, Protocol

from safestop.errors import ConfigError
from safestop.experiments.sweep.plan import PlannedRun, RunTask, SweepPlan
from safestop.experiments.sweep.store import ResultStore

__all__ = [
    "RunOutcome",
    "RunTask",
    "SweepCounts",
    "calibrate",
    "default_workers",
    "estimate_seconds",
    "execute_run",
    "open_backend",
    "run_sweep",
]

SYNCHRONOUS = "synchronous"
# A sweep's runs are alike and queued on the scheduler, so work stealing buys nothing; the 20 ms
# event-loop tick and the 0.5 s system monitor cost CPU in every process of a small machine.
# Worker processes inherit this configuration from the cluster that spawns them.
_LOCAL_CLUSTER_CONFIG = {
    "distributed.scheduler.work-stealing": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "2s",
}
_ADDRESS = re.compile(r"^(tcp|tls|inproc|ucx|ws|wss)://\S+$")


@dataclass
class RunOutcome:
    """What came back from a worker."""

    key: str
    ok: bool
    files: dict[str, bytes] = field(default_factory=dict, repr=False)
    error: str = ""
    traceback: str = ""
    elapsed_s: float = 0.0
    worker: str = ""


def execute_run(task: RunTask) -> RunOutcome:
    """Simulate one run and return its files (the format of ``safestop simulate``), or its error.

    Any exception the run raises is caught and returned, so one bad point never stops a sweep.
    """
    from safestop.experiments.runner import run
    from safestop.model.scenario import Scenario

    start = time.perf_counter()
    worker = f"{socket.gethostname()}:{os.getpid()}"
    try:
        output = run(task.spec(Scenario.model_validate(task.scenario)))
        with tempfile.TemporaryDirectory(prefix="safestop-run-") as tmp:
            folder = Path(tmp)
            output.write_into(folder)
            files = {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}
    except Exception as exc:  # noqa: BLE001 - a run's failure is data: recorded, never fatal
        return RunOutcome(task.key, False, error=f"{type(exc).__name__}: {exc}", traceback=traceback.format_exc(),
                          elapsed_s=time.perf_counter() - start, worker=worker)
    return RunOutcome(task.key, True, files, elapsed_s=time.perf_counter() - start, worker=worker)


def default_workers() -> int:
    """Count the cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


# --- backends -----------------------------------------------------------------------------------

class Backend(Protocol):
    """Runs tasks and hands every outcome to ``handle`` as it arrives, in any order."""

    workers: int
    label: str

    def run(self, tasks: Sequence[RunTask], handle: Callable[[RunOutcome], None]) -> None:
        """Run every task."""


class SynchronousBackend:
    """Dask's synchronous scheduler: one run after another in this process."""

    workers = 1
    label = "Dask synchronous scheduler (this process)"

    def run(self, tasks: Sequence[RunTask], handle: Callable[[RunOutcome], None]) -> None:
        from dask.base import compute
        from dask.delayed import delayed

        for task in tasks:
            (outcome,) = compute(delayed(execute_run, pure=False)(task), scheduler=SYNCHRONOUS)
            handle(outcome)


class DistributedBackend:
    """A ``dask.distributed`` client; a bounded window of runs is in flight at any time."""

    def __init__(self, client: Any, label: str) -> None:
        self.client = client
        self.workers = max(1, sum(client.nthreads().values()))
        self.label = label

    def run(self, tasks: Sequence[RunTask], handle: Callable[[RunOutcome], None]) -> None:
        from distributed import as_completed

        # Enough queued work to keep every worker busy, without holding the whole sweep in the
        # scheduler's memory (a sweep may have many thousands of runs).
        window = max(16, 4 * self.workers)
        pending = iter(tasks)
        in_flight: dict[str, RunTask] = {}
        # Results are gathered inside Dask's event loop as runs finish, not one round trip each.
        done = as_completed(loop=self.client.loop, with_results=True, raise_errors=False)

        def submit(task: RunTask) -> None:
            future = self.client.submit(execute_run, task, key=f"safestop-run-{task.key}", pure=False, retries=0)
            in_flight[future.key] = task
            done.add(future)

        for task in islice(pending, window):
            submit(task)
        for future, result in done:
            task = in_flight.pop(future.key)
            if isinstance(result, RunOutcome):
                outcome = result
            else:  # e.g. KilledWorker: the run's process died, or the task could not run at all
                error = result if isinstance(result, BaseException) else RuntimeError(repr(result))
                outcome = RunOutcome(task.key, False, error=f"{type(error).__name__}: {error}",
                                     traceback="".join(traceback.format_exception(error)))
            future.release()
            handle(outcome)
            following = next(pending, None)
            if following is not None:
                submit(following)


def check_backend_options(scheduler: str | None, workers: int | None) -> None:
    """Refuse a bad ``--scheduler`` / ``--workers`` pair (before anything is written or started)."""
    if workers is not None and (isinstance(workers, bool) or workers < 1):
        raise ConfigError(f"must be a positive number of worker processes, got {workers!r}", field="workers")
    if scheduler == SYNCHRONOUS:
        if workers not in (None, 1):
            raise ConfigError("cannot be combined with {scheduler} synchronous (it runs in this process)",
                              field="workers", mentions=("scheduler",))
        return
    if scheduler is not None:
        if workers is not None:
            raise ConfigError("cannot be combined with {scheduler}: the cluster brings its own workers",
                              field="workers", mentions=("scheduler",))
        if not _ADDRESS.match(scheduler):
            raise ConfigError(f"must be an address like tcp://HOST:PORT or 'synchronous', got {scheduler!r}",
                              field="scheduler")


@contextmanager
def open_backend(scheduler: str | None = None, workers: int | None = None) -> Iterator[Backend]:
    """Open a backend: a new ``LocalCluster`` (default), a cluster by address, or ``"synchronous"``.

    Every cluster and client it starts is shut down on leaving, whatever happens.
    """
    check_backend_options(scheduler, workers)
    if scheduler == SYNCHRONOUS:
        yield SynchronousBackend()
        return
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="15s", set_as_default=False)
        except (OSError, TimeoutError) as exc:
            raise ConfigError(f": cannot connect to {scheduler}: {exc}", field="scheduler") from None
        with client:
            _check_workers(client, scheduler)
            yield DistributedBackend(client, f"Dask cluster at {scheduler}")
        return
    import dask

    n = workers if workers is not None else default_workers()
    from safestop.experiments.runner import children_without_sigint
    from safestop.experiments.sweep.worker import PARENT_ENV

    os.environ[PARENT_ENV] = str(os.getpid())  # read by the workers' preload (they inherit the environment)
    preload = {"distributed.worker.preload": ["safestop.experiments.sweep.worker"]}
    with dask.config.set({**_LOCAL_CLUSTER_CONFIG, **preload}):
        with children_without_sigint():
            # Every worker process started here ignores Ctrl-C: the sweep alone handles it.
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                                   scheduler_port=0, silence_logs=logging.ERROR)
        with cluster, Client(cluster, set_as_default=False) as client:
            client.run(_prepare_worker)
            pids = list(client.run(os.getpid).values())
            try:
                yield DistributedBackend(client, f"LocalCluster, {n} worker process{'es' if n > 1 else ''}")
            except KeyboardInterrupt:
                # Stop the runs now; a graceful close would wait for them, and the workers' lost
                # connections would print their tracebacks while the cluster shuts down.
                for pid in pids:
                    with contextlib.suppress(OSError):
                        os.kill(pid, signal.SIGKILL)
                raise


def _prepare_worker() -> str:
    """Import what a run needs (so no run pays for it) and return this worker's safestop version."""
    from importlib.metadata import version as _version

    import safestop.policies
    import safestop.sim.simulator  # noqa: F401

    return _version("safestop")


def _check_workers(client: Any, address: str) -> None:
    """Check that the cluster has workers and that they run this safestop."""
    try:
        client.wait_for_workers(1, timeout=60)
    except TimeoutError:
        raise ConfigError(f": {address} has no workers (waited 60 s)", field="scheduler") from None
    ours = version("safestop")
    try:
        theirs = client.run(_prepare_worker)
    except Exception as exc:  # noqa: BLE001 - whatever the worker raised, the cluster is unusable
        raise ConfigError(f": the workers of {address} cannot import safestop: {exc}", field="scheduler") from None
    wrong = {w: v for w, v in theirs.items() if v != ours}
    if wrong:
        worker, theirs_v = next(iter(wrong.items()))
        raise ConfigError(f": worker {worker} runs safestop {theirs_v}, this is {ours}", field="scheduler")


# --- the sweep ----------------------------------------------------------------------------------

@dataclass
class SweepCounts:
    """Where a sweep stands."""

    total: int  # distinct runs in the plan
    present: int  # finished before this session started
    skipped_failed: int  # failed before and not retried
    to_run: int  # submitted in this session
    damaged: dict[str, str] = field(default_factory=dict)  # stored runs that failed their checksums: run again
    done: int = 0  # finished in this session
    failed: int = 0  # failed in this session
    elapsed_s: float = 0.0
    backend: str = ""

    @property
    def finished(self) -> int:
        """Runs of this session that came back, well or not."""
        return self.done + self.failed


def run_sweep(
    plan: SweepPlan,
    out: Path | str,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    retry_failed: bool = False,
    overwrite: bool = False,
    on_plan: Callable[[SweepCounts, list[PlannedRun]], None] | None = None,
    on_start: Callable[[SweepCounts], None] | None = None,
    on_update: Callable[[SweepCounts], None] | None = None,
) -> SweepCounts:
    """Run every run of ``plan`` not yet in the store at ``out``; return the counts.

    Finished runs are skipped; failed ones too unless ``retry_failed``. A stored run whose files
    fail their checksums is removed and run again (``counts.damaged`` says which and why).
    ``on_plan(counts, runs to run)`` is called before any cluster starts, ``on_start`` once it
    has, ``on_update`` after each run. Each outcome is written
    the moment it arrives, so the sweep can be killed at any point and resumed by running it again.
    The default ``LocalCluster`` spawns worker processes, so a script that calls this must do so
    under ``if __name__ == "__main__":``.
    """
    check_backend_options(scheduler, workers)
    store = ResultStore(out)
    store.open(plan.text, plan.base.to_toml(), plan.metadata(), sweep_hash=plan.sweep_hash, overwrite=overwrite)
    try:
        done, damaged = store.check()
        for key in damaged:
            store.discard(key)
        failed = store.failed_keys()
        runs = plan.runs
        todo = [r for r in runs if r.key not in done and (retry_failed or r.key not in failed)]
        counts = SweepCounts(
            total=len(runs),
            present=sum(1 for r in runs if r.key in done),
            skipped_failed=0 if retry_failed else sum(1 for r in runs if r.key in failed and r.key not in done),
            to_run=len(todo),
            damaged={k: v for k, v in damaged.items() if k in {r.key for r in runs}},
        )
        if on_plan is not None:
            on_plan(counts, todo)
        if not todo:
            if on_start is not None:
                on_start(counts)
            return counts
        by_key = {r.key: r for r in todo}

        def handle(outcome: RunOutcome) -> None:
            run = by_key[outcome.key]
            meta = {**run.slot(), "elapsed_s": outcome.elapsed_s, "worker": outcome.worker,
                    "safestop": version("safestop")}
            meta.pop("point")
            meta.pop("block")
            try:
                if outcome.ok:
                    store.commit(run.key, outcome.files, meta)
                    counts.done += 1
                else:
                    store.record_failure(run.key, {**meta, "error": outcome.error, "traceback": outcome.traceback})
                    counts.failed += 1
            except OSError as exc:
                raise ConfigError(f"cannot write run {run.key} into {store.root}: {exc.strerror}",
                                  field="out") from None
            counts.elapsed_s = time.perf_counter() - start
            if on_update is not None:
                on_update(counts)

        with open_backend(scheduler, workers) as backend:
            counts.backend = backend.label
            start = time.perf_counter()
            if on_start is not None:
                on_start(counts)
            backend.run([RunTask.of(r) for r in todo], handle)
            counts.elapsed_s = time.perf_counter() - start  # the runs, not the cluster's start or shutdown
        return counts
    finally:
        store.close()


# --- estimates ----------------------------------------------------------------------------------

def calibrate(plan: SweepPlan, budget_s: float = 4.0, per_policy: int = 3,
              seconds: int | None = None) -> dict[str, float]:
    """Measure wall seconds per simulated second, per policy, from timed runs in this process.

    Up to ``per_policy`` runs spread over the plan are timed whole (files included, as a worker
    does), unless that would take more than about ``budget_s`` each: then they are cut to fit
    the budget (or to ``seconds``, if given) and the rate extrapolated. A first short run warms
    up any compiled code and sizes the cut.
    """
    rates: dict[str, float] = {}
    runs = plan.runs
    for policy in dict.fromkeys(r.policy for r in runs):
        mine = [r for r in runs if r.policy == policy]
        n = min(per_policy, len(mine))
        picks = [mine[i] for i in sorted({round(i * (len(mine) - 1) / max(1, n - 1)) for i in range(n)})]
        probe_s = min(60, picks[0].duration_s)
        probe = _timed(RunTask.of(picks[0], duration_s=probe_s), policy)
        per_second = []
        for run in picks:
            affordable = max(probe_s, int(budget_s * probe_s / max(probe, 1e-9)))
            duration = min(run.duration_s, affordable if seconds is None else seconds)
            per_second.append(_timed(RunTask.of(run, duration_s=duration), policy) / duration)
        rates[policy] = sum(per_second) / len(per_second)
    return rates


def _timed(task: RunTask, policy: str) -> float:
    outcome = execute_run(task)
    if not outcome.ok:
        raise ConfigError(f"calibration run of policy {policy!r} failed: {outcome.error}")
    return outcome.elapsed_s


def estimate_seconds(runs: Sequence[PlannedRun], rates: dict[str, float], workers: int) -> float:
    """Compute time of ``runs`` spread over ``workers`` (cluster start-up not included)."""
    total = sum(rates[r.policy] * r.duration_s for r in runs)
    return total / max(1, workers)
