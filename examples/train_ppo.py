r"""Train PPO on a headline RL task for a few minutes and score it beside the constant agents and both DPs.

Needs the ``sb3`` extra (``pip install "safestop[sb3]"``; Stable-Baselines3 and torch, a CPU build
is enough). Run from the repository's root::

    python examples/train_ppo.py --task bellaire-peak-headway --minutes 10 --runs 3 --out out/rl-ppo

It trains on the task's one-bus environment with the observation flattened and scaled
(:class:`safestop.envs.wrappers.ScaleObservation`: fixed scales from the scenario, the same in
training and evaluation, nothing to save), rewards scaled by Stable-Baselines3's ``VecNormalize``
during training only, every episode on a seed of the task's training seeds. Then it scores the
agent on the first ``--runs`` held-out seeds of the task, as ``safestop rl benchmark`` scores its
reference agents, and prints one table: PPO, random, every constant action, the baseline and the
DPs at 5 s and for the whole trip. ``--scores`` takes the reference rows from an earlier
``safestop rl benchmark`` output's ``scores.csv`` (the DP for the whole trip is slow to run again).

The saved agent is scored again with ``--evaluate-only``. On a schedule-mode task (``--task
bellaire-peak``) it also runs from the command line through :data:`agent` below::

    SAFESTOP_TASK=bellaire-peak SAFESTOP_AGENT_DIR=out/rl-ppo PYTHONPATH=examples \
        safestop rl evaluate --agent train_ppo:agent --scenario bellaire-peak --runs 10 --seed 1000000
"""

from __future__ import annotations

import argparse
import csv
import os
import time
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np

from safestop.envs.benchmark import benchmark, make_task_env, run_task_agent
from safestop.envs.bus_env import make_flat
from safestop.envs.tasks import Task, get_task
from safestop.envs.wrappers import ScaleObservation
from safestop.stats import mean_ci


class ScaledAgent:
    """The trained policy as an agent of ``BusSpeedEnv``: flatten and scale as in training, then predict.

    The model is loaded in :meth:`prepare` (``rl evaluate`` calls it before any episode), so the load is
    not counted as a decision.
    """

    def __init__(self, folder: Path, task: Task) -> None:
        self.folder, self.task = folder, task
        self.model: Any = None
        self._scale: ScaleObservation | None = None

    def prepare(self) -> None:
        from stable_baselines3 import PPO

        if self.model is None:
            self.model = PPO.load(self.folder / "ppo.zip", device="cpu")
            self._scale = ScaleObservation(make_flat(scenario=self.task.scenario(), bus=self.task.bus,
                                                     duration_s=self.task.duration_s,
                                                     operating_mode=self.task.operating_mode))

    def __call__(self, observation: dict[str, Any], info: dict[str, Any]) -> int:
        self.prepare()
        assert self._scale is not None
        flat = self._scale.observation(self._scale.env.observation(observation))  # type: ignore[attr-defined]
        action, _ = self.model.predict(flat, deterministic=True)
        return int(np.asarray(action).reshape(()))

    def describe(self) -> dict[str, object]:
        return {"name": "ppo", "algorithm": "PPO", "task": self.task.name}


agent = ScaledAgent(Path(os.environ.get("SAFESTOP_AGENT_DIR", "out/rl-ppo")),
                    get_task(os.environ.get("SAFESTOP_TASK", "bellaire-peak-headway")))
"""``--agent train_ppo:agent``: the agent saved in ``$SAFESTOP_AGENT_DIR`` for ``$SAFESTOP_TASK``."""


class TrainingSeeds(gymnasium.Wrapper):  # type: ignore[type-arg]
    """Every ``reset()`` of the wrapped env on the next seed of ``seeds`` (a block of the task's training seeds)."""

    def __init__(self, env: Any, seeds: range) -> None:
        super().__init__(env)
        self._feed = iter(seeds)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        return self.env.reset(seed=next(self._feed), options=options)


def train(task: Task, minutes: float, out: Path, n_envs: int = 4) -> int:
    """Train PPO for ``minutes`` of wall time on ``task``; save ``ppo.zip``; return the steps trained."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    torch.set_num_threads(1)  # the machine is shared; one core trains as fast for a network this small

    class WallClock(BaseCallback):
        def __init__(self, seconds: float) -> None:
            super().__init__()
            self.deadline = time.monotonic() + seconds

        def _on_step(self) -> bool:
            return time.monotonic() < self.deadline

    share = len(task.train_seeds) // n_envs

    def make(index: int) -> Any:
        def build() -> Any:
            env = ScaleObservation(make_flat(scenario=task.scenario(), bus=task.bus, duration_s=task.duration_s,
                                             operating_mode=task.operating_mode, step_info="mask"))
            # env i trains on its own block of the task's training seeds: no two envs share a passenger stream
            seeds = task.train_seeds[index * share:(index + 1) * share]
            return Monitor(TrainingSeeds(env, seeds))

        return build

    set_random_seed(0)
    venv = VecNormalize(DummyVecEnv([make(i) for i in range(n_envs)]), norm_obs=False, norm_reward=True, gamma=0.99)
    model = PPO("MlpPolicy", venv, n_steps=1024, batch_size=256, n_epochs=5, learning_rate=3e-4, gamma=0.99,
                device="cpu", verbose=0, seed=0)
    model.learn(total_timesteps=10**9, callback=WallClock(minutes * 60.0))
    out.mkdir(parents=True, exist_ok=True)
    model.save(out / "ppo.zip")
    return int(model.num_timesteps)


def reference_rows(task: Task, runs: int, scores: Path | None) -> list[tuple[str, float, float, float]]:
    """(agent, mean J, ci low, ci high) of the reference agents on the first ``runs`` held-out seeds."""
    if scores is not None:
        with scores.open() as f:
            rows = [r for r in csv.DictReader(f) if r["task"] == task.name]
        if not rows or int(rows[0]["runs"]) != runs:
            raise SystemExit(f"--scores: {scores} has no rows of task {task.name} on {runs} runs")
        return [(r["agent"], float(r["j_mean"]), float(r["j_ci_low"]), float(r["j_ci_high"])) for r in rows]
    (found, _), = benchmark([task.name], runs=runs).values()
    return [(s.agent, *s.ci) for s in found]


def main() -> None:
    """Train, then score on the held-out seeds beside the reference agents."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="bellaire-peak-headway", help="a one-bus task of safestop.envs.tasks")
    parser.add_argument("--minutes", type=float, default=8.0, help="wall-clock minutes of training")
    parser.add_argument("--runs", type=int, default=3, help="held-out seeds to score on")
    parser.add_argument("--scores", type=Path, default=None, help="scores.csv of an earlier safestop rl benchmark")
    parser.add_argument("--out", type=Path, default=Path("out/rl-ppo"))
    parser.add_argument("--evaluate-only", action="store_true", help="score the agent saved in --out, no training")
    args = parser.parse_args()
    task = get_task(args.task)
    if task.kind != "speed":
        raise SystemExit(f"--task: {task.name} is not a one-bus speed task")
    if args.scores is not None and not args.scores.is_file():
        raise SystemExit(f"--scores: no file {args.scores}")
    if not args.evaluate_only:
        start = time.monotonic()
        steps = train(task, args.minutes, args.out)
        print(f"trained PPO on {task.name} for {steps:,} steps ({steps / 3600:.1f} simulated hours) "
              f"in {time.monotonic() - start:.0f} s")
    trained = ScaledAgent(args.out, task)
    trained.prepare()
    env = make_task_env(task, plant_info=False)
    seeds = list(task.eval_seeds)[:args.runs]
    js = [run_task_agent(env, trained, seed) for seed in seeds]
    print(f"ppo J per held-out seed: {', '.join(f'{j:,.0f}' for j in js)} "
          f"(trained {trained.model.num_timesteps:,} steps)")
    rows = [("ppo", *mean_ci(js)), *reference_rows(task, args.runs, args.scores)]
    best = min(r[1] for r in rows)
    print(f"{task.name}, held-out seeds {seeds[0]}-{seeds[-1]}, J (lower is better), means with 95% intervals:")
    for name, m, lo, hi in sorted(rows, key=lambda r: r[1]):
        print(f"  {name:12s} {m:14,.0f}  [{lo:,.0f}, {hi:,.0f}]  {100 * (m / best - 1):+6.1f}% vs best")


if __name__ == "__main__":
    main()
