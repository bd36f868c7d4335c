"""Decision times of ``safestop reproduce``: CPU time beside wall time, and the slowest decisions timed again.

The simulator records the wall time of each decision, which on a shared machine includes the
moments the process waits for a core. :class:`CpuTimedPolicy` records the deciding thread's CPU
time over the same call and the garbage collection inside it; :func:`retime_slowest` replays the
runs that held the slowest decisions, one at a time after the pool has finished, and times the
same seconds again, which tells a decision that is slow from one that was merely unlucky.
"""

from __future__ import annotations

import gc
import time
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from safestop.model.plant import PlantModel, PlantState
from safestop.policies.base import Policy
from safestop.policies.wrapped import WrappedPolicy

if TYPE_CHECKING:
    from safestop.experiments.reproduce.tables import RunDigest
    from safestop.experiments.reproduce.tasks import RunTask
    from safestop.model.scenario import Scenario

__all__ = ["WARM_UP_S", "CpuTimedPolicy", "retime_slowest", "warm_up"]

WARM_UP_S = 60


class CpuTimedPolicy(WrappedPolicy):
    """A policy that also records the CPU time of each decision, and the garbage collection inside it.

    The simulator records each decision's wall time, which includes any moment the process waits
    for a core while other processes run; the CPU time of the deciding thread does not, so the two
    together tell the controller's own cost from the machine's load. Python's garbage collector may
    run a collection in the middle of a decision; ``gc_ms`` keeps how long collections took inside
    each one. Call :meth:`close` after the run to stop watching the collector.
    """

    def __init__(self, inner: Policy) -> None:
        super().__init__(inner)
        self.cpu_ms: list[float] = []
        self.gc_ms: list[float] = []
        self._deciding = False
        self._gc_start = 0
        self._gc_ns = 0

    def reset(self, model: PlantModel) -> None:
        super().reset(model)
        self.cpu_ms, self.gc_ms = [], []
        if self._on_gc not in gc.callbacks:
            gc.callbacks.append(self._on_gc)

    def _on_gc(self, phase: str, info: dict[str, int]) -> None:
        if not self._deciding:
            return
        if phase == "start":
            self._gc_start = time.thread_time_ns()
        else:
            self._gc_ns += time.thread_time_ns() - self._gc_start

    def decide(self, state: PlantState) -> list[int]:
        self._gc_ns = 0
        self._deciding = True
        start = time.thread_time_ns()
        try:
            levels = self.inner.decide(state)
        finally:
            self._deciding = False
        self.cpu_ms.append((time.thread_time_ns() - start) / 1e6)
        self.gc_ms.append(self._gc_ns / 1e6)
        return levels

    def close(self) -> None:
        """Stop watching the garbage collector."""
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)


def warm_up(scenario: Scenario, horizon_s: int, record_timing: bool) -> None:
    """Run the controller briefly, untimed, so one-off import and compile costs miss the timed decisions."""
    if not record_timing:
        return
    from safestop.experiments.runner import RunSpec, run

    run(RunSpec.of(scenario, "lookahead", {"horizon_s": horizon_s}, seed=0, duration_s=WARM_UP_S,
                   record_timing=False))


def retime_slowest(tasks: list[RunTask], digests: list[RunDigest], per_kind: int = 3) -> pd.DataFrame:
    """Replay the runs holding the slowest decisions (by wall and by CPU time) and time those seconds again.

    Only the paper's controller runs are searched. A run is replayed up to the second in question
    (the first T seconds of a run are a run of T seconds), with the same seed, in this process.
    """
    from safestop.experiments.reproduce.tables import PAPER_VARIANT
    from safestop.experiments.runner import run

    found: dict[tuple[str, int], tuple[str, RunTask, RunDigest, int]] = {}
    horizon = next((t.horizon_s for t in tasks if t.horizon_s is not None), None)
    if horizon is not None:
        warm_up(tasks[0].scenario, horizon, True)
    for kind, field in (("slowest wall time", "decision_ms"), ("slowest CPU time", "decision_cpu_ms")):
        best = []
        for task, d in zip(tasks, digests, strict=True):
            if task.variant == PAPER_VARIANT and task.horizon_s is not None and d.seconds.size:
                i = int(np.argmax(getattr(d, field)))
                best.append((float(getattr(d, field)[i]), task, d, i))
        for _, task, d, i in sorted(best, key=lambda b: -b[0])[:per_kind]:
            found.setdefault((task.folder, int(d.seconds[i])), (kind, task, d, i))
    rows = []
    for (folder, t_s), (kind, task, d, i) in sorted(found.items()):
        spec = task.spec(duration_s=t_s + 1)
        timed = CpuTimedPolicy(spec.make_policy())
        try:
            result = run(spec, policy=timed).result
        finally:
            timed.close()
        traj = result.tables["trajectory"]
        rows.append({"run": folder, "t_s": t_s, "found_as": kind, "wall_ms": float(d.decision_ms[i]),
                     "cpu_ms": float(d.decision_cpu_ms[i]), "gc_ms": float(d.decision_gc_ms[i]),
                     "again_wall_ms": float(traj.loc[traj["t_s"] == t_s, "decision_ms"].iloc[0]),
                     "again_cpu_ms": float(timed.cpu_ms[t_s])})
    return pd.DataFrame(rows, columns=["run", "t_s", "found_as", "wall_ms", "cpu_ms", "gc_ms", "again_wall_ms",
                                       "again_cpu_ms"])
