"""One run recipe: a validated run spec turned into a result (and its folder), and one way to run many.

Every command that runs a policy (``simulate``, ``compare``, ``reproduce``, ``sweep run`` and the
SUMO comparison) describes each run by a :class:`RunSpec` and runs it with :func:`run`, so they
all build the policy, adapt the scenario to it, size the plant and call the simulator the same way.
:func:`validate` checks a spec without running it, and every command calls it for all its runs
before the first one starts: a setting one command refuses, every command refuses, with the same
:class:`~safestop.errors.FieldError` (its ``field`` is the setting, e.g. ``policy``, its ``path``
the parameter, ``policy.params.control_stops``; a command line maps the field to a flag). The
policy is built and checked by the registry (:mod:`safestop.policies.registry`), the one place
that knows a policy's parameters.

:func:`run_pool` runs many tasks on worker processes that die with their parent (Linux's
``PR_SET_PDEATHSIG`` and, everywhere, a thread that watches the parent's process id), ignore
Ctrl-C (the parent alone handles it, so an interrupt prints one line, not a traceback per worker)
and are killed when the parent stops waiting for them.

Two small functions are the seams to the simulator's and the policies' contracts:
:func:`adapt_scenario` (the operating mode a policy needs) and :func:`_simulate` (the call).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_EXCEPTION, Future, ProcessPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from safestop.errors import ConfigError, FieldError

if TYPE_CHECKING:
    from safestop.model.scenario import Scenario
    from safestop.plants.builtin import Plant
    from safestop.policies.base import Policy
    from safestop.sim.results import RunResult

__all__ = [
    "ProgressHook",
    "RunOutput",
    "RunSpec",
    "adapt_scenario",
    "check_policy_params",
    "children_without_sigint",
    "die_with_parent",
    "file_checksums",
    "run",
    "run_pool",
    "validate",
    "validate_all",
    "verify_checksums",
]

ProgressHook = Callable[[int, int], None]
"""The one progress hook: called with (done, total), seconds of one run or runs of many."""

_PARENT_POLL_S = 0.5  # how often a worker looks whether its parent is still alive


@dataclass(frozen=True)
class RunSpec:
    """Everything that determines one run: scenario, policy and its parameters, seed, duration, plant.

    ``params`` is a tuple of (name, value) pairs, sorted by name, so that the spec cannot change
    after it is made; build specs with :meth:`of`. Making a spec checks its own fields (seed,
    duration, plant); :func:`validate` also checks the policy on the scenario. ``duration_s``
    ``None`` means the scenario's service span. ``record_timing`` off writes zeros for decision
    times (byte-identical output); ``figures`` draws the run folder's position.png and waiting.png.
    """

    scenario: Scenario
    policy: str
    params: tuple[tuple[str, Any], ...] = ()
    seed: int = 0
    duration_s: int | None = None
    backend: str = "builtin"
    traffic: str | None = None
    record_timing: bool = True
    figures: bool = False

    def __post_init__(self) -> None:
        _check_settings(self)  # the spec's own fields; validate() also checks the policy on the scenario

    @classmethod
    def of(cls, scenario: Scenario, policy: str, params: Mapping[str, Any] | None = None, **settings: Any) -> RunSpec:
        """Make a spec from a parameter mapping (``RunSpec.of(sc, "lookahead", {"horizon_s": 5}, seed=3)``)."""
        return cls(scenario, policy, tuple(sorted((params or {}).items())), **settings)

    @property
    def policy_params(self) -> dict[str, Any]:
        """The policy's parameters as a dict."""
        return dict(self.params)

    @property
    def duration(self) -> int:
        """Simulated seconds (the scenario's service span unless ``duration_s`` says otherwise)."""
        return self.scenario.timetable.service_span_s if self.duration_s is None else self.duration_s

    def key(self) -> str:
        """A hash of everything that determines the run's files (the sweep store's run key)."""
        from safestop.experiments.sweep.spec import run_key

        key = run_key(self.scenario.model_dump(mode="json"), self.policy, self.policy_params, self.seed,
                      self.duration, self.record_timing, self.backend, self.traffic)
        return key if not self.figures else hashlib.sha256(f"{key}+figures".encode()).hexdigest()[:24]

    def make_policy(self) -> Policy:
        """A fresh policy (not yet adapted or reset); a bad name or parameter is a :class:`FieldError`."""
        from safestop.policies import make_policy

        return make_policy(self.policy, **self.policy_params)


@dataclass
class RunOutput:
    """A finished run: its result, the plant it ran on (for SUMO's own outputs) and its times."""

    spec: RunSpec
    result: RunResult
    plant: Plant
    policy: Policy
    elapsed_s: float  # wall time of the simulation
    cpu_s: float  # CPU time this process got meanwhile

    def write_into(self, folder: Path) -> None:
        """Write the run's files (tables, summary, scenario, the plant's own) into ``folder`` (created)."""
        from safestop.plants.backends import export_into

        folder.mkdir(parents=True, exist_ok=True)
        self.result.write_into(folder, figures=self.spec.figures)
        export_into(self.plant, folder)

    def write(self, out: Path | str, *, overwrite: bool = False) -> Path:
        """Write the run's folder at ``out``, atomically (``safestop simulate``; see :func:`safestop.io.check_out`)."""
        from safestop.sim.results import write_run

        return write_run(self.result, self.plant, out, figures=self.spec.figures, overwrite=overwrite)


# --- the seams to the policies' and the simulator's contracts -----------------------------------
def adapt_scenario(scenario: Scenario, policy: Policy) -> Scenario:
    """The scenario in the operating mode ``policy`` needs (:meth:`Policy.adapt_scenario`)."""
    return policy.adapt_scenario(scenario)


def _simulate(policy: Policy, plant: Plant, spec: RunSpec, progress: Callable[[int], None] | None) -> RunResult:
    """The one call of the simulator."""
    from safestop.sim.simulator import simulate

    return simulate(policy, plant, seed=spec.seed, duration_s=spec.duration, record_timing=spec.record_timing,
                    progress=progress)


# --- validation ---------------------------------------------------------------------------------
def _check_settings(spec: RunSpec) -> None:
    """The spec's own numbers and plant, which need no policy."""
    from safestop.model.randomness import check_seed

    if isinstance(spec.seed, bool) or not isinstance(spec.seed, int) or spec.seed < 0:
        raise FieldError("seed", f"must be a non-negative integer, got {spec.seed!r}")
    check_seed(spec.seed)  # the simulator's own rule, which the check above words on the field
    d = spec.duration_s
    if d is not None and (isinstance(d, bool) or not isinstance(d, int) or d < 1):
        raise FieldError("duration_s", f"must be a positive number of seconds, got {d!r}")
    from safestop.plants.backends import check_backend

    try:  # the plant's own check (the reasons every command gives)
        check_backend(spec.backend, spec.traffic)
    except FieldError:
        raise
    except ConfigError as exc:
        raise FieldError(exc.field or "traffic", exc.reason) from None


def _check_policy(spec: RunSpec) -> None:
    """Build the policy, adapt the scenario and reset the policy on it once, as a run would."""
    from safestop.model.plant import PlantModel

    policy = spec.make_policy()
    scenario = adapt_scenario(spec.scenario, policy)
    policy.reset(PlantModel(scenario))  # a policy refuses a scenario with its own FieldError


def check_policy_params(policy: str, params: Mapping[str, Any]) -> None:
    """Check a policy's name and parameters on their own (no scenario yet); raise a :class:`FieldError`.

    For settings that name a policy before a scenario is chosen (``reproduce``'s horizons); the
    reason is the one :func:`validate` gives for the same parameters.
    """
    from safestop.policies import check_policy

    check_policy(policy, params)


def validate(spec: RunSpec) -> None:
    """Check that ``spec`` can run, without running it; raise a :class:`FieldError` if not."""
    validate_all([spec])


def validate_all(specs: Sequence[RunSpec]) -> None:
    """Check every spec before any runs (a policy on a scenario is checked once, whatever the seeds)."""
    checked: set[tuple[int, str, tuple[tuple[str, str], ...]]] = set()
    for spec in specs:
        what = (id(spec.scenario), spec.policy, tuple((k, repr(v)) for k, v in spec.params))
        if what not in checked:
            _check_policy(spec)
            checked.add(what)


# --- running ------------------------------------------------------------------------------------
def run(spec: RunSpec, *, progress: ProgressHook | None = None, policy: Policy | None = None) -> RunOutput:
    """Run ``spec`` and return its output (write it with :meth:`RunOutput.write` or ``write_into``).

    ``policy``, if given, is the one to run (e.g. ``spec.make_policy()`` wrapped to time its
    decisions); the scenario is adapted to it. ``progress`` is called with (seconds done,
    seconds in all) every 100 simulated seconds.
    """
    from safestop.plants.backends import make_plant

    pol = policy if policy is not None else spec.make_policy()
    scenario = adapt_scenario(spec.scenario, pol)
    plant = make_plant(spec.backend, scenario, traffic=spec.traffic)
    total = spec.duration
    tick = None if progress is None else (lambda done: progress(done, total))
    start, cpu = time.perf_counter(), time.process_time()
    result = _simulate(pol, plant, spec, tick)  # a policy that refuses the plant's model raises its FieldError
    return RunOutput(spec, result, plant, pol, time.perf_counter() - start, time.process_time() - cpu)


# --- checksums of a stored run's files ----------------------------------------------------------
def file_checksums(folder: Path) -> dict[str, str]:
    """sha256 of every file under ``folder``, by path relative to it (sorted)."""
    sums = {}
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        sums[path.relative_to(folder).as_posix()] = hashlib.sha256(path.read_bytes()).hexdigest()
    return sums


def verify_checksums(folder: Path, sums: Mapping[str, str]) -> str | None:
    """Return why ``folder`` does not hold the files of ``sums`` (None if it does)."""
    if not sums:
        return "no checksums recorded"
    for name, digest in sums.items():
        path = folder / name
        if not path.is_file():
            return f"{name} is missing"
        if hashlib.sha256(path.read_bytes()).hexdigest() != digest:
            return f"{name} does not match its checksum"
    return None


# --- many runs on worker processes --------------------------------------------------------------
T = TypeVar("T")
R = TypeVar("R")
_PR_SET_PDEATHSIG = 1


def die_with_parent(parent_pid: int | None = None, *, kernel_signal: bool = True) -> None:
    """Make this (worker) process end when its parent does.

    On Linux ``prctl(PR_SET_PDEATHSIG, SIGKILL)`` has the kernel kill it the moment the parent
    (the thread that forked it) ends; ``kernel_signal=False`` leaves that out for processes started
    by a helper thread. Everywhere, a daemon thread checks every half second that the parent's
    process id is still this process's parent, and exits if not. A parent that is already gone
    ends the process at once.
    """
    parent = os.getppid() if parent_pid is None else parent_pid
    if kernel_signal and sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):  # pragma: no cover - no libc prctl: the thread below suffices
            pass
    if os.getppid() != parent:
        os._exit(1)

    def watch() -> None:
        while True:
            time.sleep(_PARENT_POLL_S)
            if os.getppid() != parent:
                os._exit(1)  # nobody is waiting for this process's results any more

    threading.Thread(target=watch, name="safestop-parent-watch", daemon=True).start()


@contextmanager
def children_without_sigint() -> Iterator[None]:
    """Start processes inside this block that never receive Ctrl-C; this process gets it on leaving.

    Ctrl-C on a terminal sends SIGINT to every process of the foreground group, so each worker
    would print its own KeyboardInterrupt traceback. Inside this block SIGINT is ignored, which a
    child keeps across fork and exec (and Python then installs no KeyboardInterrupt handler in it),
    and blocked in this thread, so that on Linux a Ctrl-C that arrives meanwhile waits, pending,
    and reaches this process's own handler when the block ends (a blocked signal is never
    discarded as ignored). Threads started inside (Dask's event loop) inherit the block.
    """
    if not hasattr(signal, "pthread_sigmask") or threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    handler = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, handler)
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def _worker_start(parent_pid: int, init: Callable[..., None] | None, args: tuple[Any, ...]) -> None:
    """Worker initializer: die with the parent, leave Ctrl-C to it, then the caller's own set-up."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent(parent_pid)
    if init is not None:
        init(*args)


def _kill_workers(pool: ProcessPoolExecutor) -> None:
    """End the pool's workers now (they ignore Ctrl-C, and a running task may take minutes)."""
    processes = dict(getattr(pool, "_processes", None) or {})  # the executor has no public handle on them
    for process in processes.values():
        if process.is_alive():
            process.kill()
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes.values():
        process.join(timeout=5)


def run_pool(fn: Callable[[T], R], tasks: Sequence[T], *, workers: int, progress: ProgressHook | None = None,
             order: Sequence[int] | None = None, initializer: Callable[..., None] | None = None,
             initargs: tuple[Any, ...] = (), on_result: Callable[[int, R], None] | None = None) -> list[R]:
    """Run ``fn`` on every task and return the results in the tasks' order.

    ``workers`` 1 runs them in this process. Otherwise worker processes (forked on Linux, which
    spares them importing everything again) run them, submitted in ``order`` (default: as given).
    ``progress`` is called with (0, n) once every worker is started and after each result;
    ``on_result(i, result)`` as each result arrives. The first error stops everything: the other
    workers are killed and the error is raised here, as is a KeyboardInterrupt.
    """
    order = list(range(len(tasks))) if order is None else list(order)
    results: dict[int, R] = {}
    if workers <= 1 or len(tasks) <= 1:
        if progress is not None:
            progress(0, len(tasks))
        if initializer is not None:
            initializer(*initargs)
        for i in order:
            results[i] = fn(tasks[i])
            if on_result is not None:
                on_result(i, results[i])
            if progress is not None:
                progress(len(results), len(tasks))
        return [results[i] for i in range(len(tasks))]
    context = get_context("fork" if sys.platform.startswith("linux") else "spawn")
    pool = ProcessPoolExecutor(max_workers=min(workers, len(tasks)), mp_context=context, initializer=_worker_start,
                               initargs=(os.getpid(), initializer, initargs))
    try:
        # Every task is submitted (so every worker forked) before the first progress call: a
        # progress bar's refresh thread then starts after the forks, never across one.
        with children_without_sigint():
            futures: dict[Future[R], int] = {pool.submit(fn, tasks[i]): i for i in order}
        if progress is not None:
            progress(0, len(tasks))
        pending = set(futures)
        while pending:
            done, pending = wait(pending, return_when=FIRST_EXCEPTION)
            for fut in done:
                i = futures[fut]
                results[i] = fut.result()  # re-raises a worker's error here
                if on_result is not None:
                    on_result(i, results[i])
            if progress is not None:
                progress(len(results), len(tasks))
    except BaseException:
        _kill_workers(pool)
        raise
    pool.shutdown(wait=True)
    return [results[i] for i in range(len(tasks))]
