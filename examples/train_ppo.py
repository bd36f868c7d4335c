r"""Train PPO on a headline RL task for a few minutes and score it beside the constant agents and both DPs.

Needs the ``sb3`` extra (``make sb3`` installs it from requirements-sb3.txt, or ``pip install
"safestop[sb3]"``; Stable-Baselines3 and torch, a CPU build is enough; sb3-contrib for ``--algo
maskable-ppo`` is in it too).
Run from the repository's root::

    python examples/train_ppo.py --task bellaire-peak-headway --minutes 20 --runs 5 --out out/rl-ppo

It trains on the task's one-bus environment with the observation flattened and scaled
(:class:`safestop.envs.wrappers.ScaleObservation`: fixed scales from the scenario, the same in
training and evaluation, nothing to save), with Stable-Baselines3's PPO on projected actions (the
default: its sampled policy scored best in the runs docs/rl.md reports), or with ``--algo maskable-ppo``
sb3-contrib's ``MaskablePPO``, which samples only the actions the rules allow and sees the action
mask appended to its observation (:class:`~safestop.envs.wrappers.MaskObservation`). Rewards are
scaled by Stable-Baselines3's ``VecNormalize`` during training only, eight envs step together, each
on its own block of the task's training seeds. Then it scores the agent on the first ``--runs``
held-out seeds of the task, as ``safestop rl benchmark`` scores its reference agents, twice: the
policy's most likely action (``ppo``) and its actions sampled, the draws seeded by the run's seed
(``ppo-sampled``); and prints one table with random, every constant action, the baseline and the
reference DPs (at 5 s, 60 s and for the whole trip, run on every core). ``--scores`` takes the
reference rows from an earlier ``safestop rl benchmark`` output's ``scores.csv`` (the DPs are slow
to run again).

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
from safestop.envs.wrappers import MaskObservation, ScaleObservation
from safestop.stats import mean_ci


def observation_pipeline(task: Task, mask: bool, **env_kwargs: Any) -> Any:
    """The task's one-bus env as the agent sees it: flattened, scaled, and with ``mask`` the action mask appended."""
    env: Any = ScaleObservation(make_flat(scenario=task.scenario(), bus=task.bus, duration_s=task.duration_s,
                                          operating_mode=task.operating_mode, **env_kwargs))
    return MaskObservation(env) if mask else env


class ScaledAgent:
    """The trained policy as an agent of ``BusSpeedEnv``: flatten, scale (and append the mask) as in training.

    A ``MaskablePPO`` model (``--algo maskable-ppo``) predicts with the step's action mask, as it trained.
    The model is loaded in :meth:`prepare` (``rl evaluate`` calls it before any episode), so the load is
    not counted as a decision.
    """

    def __init__(self, folder: Path, task: Task, *, deterministic: bool = True) -> None:
        self.folder, self.task, self.deterministic = folder, task, deterministic
        self.model: Any = None
        self._pipeline: Any = None
        self.masked = False

    def prepare(self) -> None:
        if self.model is None:
            self.masked = (self.folder / "maskable").exists()
            if self.masked:
                from sb3_contrib import MaskablePPO

                self.model = MaskablePPO.load(self.folder / "ppo.zip", device="cpu")
            else:
                from stable_baselines3 import PPO

                self.model = PPO.load(self.folder / "ppo.zip", device="cpu")
            self._pipeline = observation_pipeline(self.task, self.masked)

    def __call__(self, observation: dict[str, Any], info: dict[str, Any]) -> int:
        self.prepare()
        if not self.deterministic and info.get("t_s") == 0:  # a sampled policy: its draws seeded by the run's seed
            import torch

            torch.manual_seed(int(info["seed"]))
        scale = self._pipeline.env if self.masked else self._pipeline
        flat = scale.observation(scale.env.observation(observation))
        if self.masked:
            mask = np.asarray(info["action_mask"])
            flat = np.concatenate([flat, mask.astype(flat.dtype)])
            action, _ = self.model.predict(flat, deterministic=self.deterministic, action_masks=mask.astype(bool))
        else:
            action, _ = self.model.predict(flat, deterministic=self.deterministic)
        return int(np.asarray(action).reshape(()))

    def describe(self) -> dict[str, object]:
        return {"name": "ppo" if self.deterministic else "ppo-sampled", "algorithm": type(self.model).__name__,
                "task": self.task.name}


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


def train(task: Task, minutes: float, out: Path, *, n_envs: int = 8, algo: str = "ppo",
          gamma: float = 0.995, n_steps: int = 512, ent_coef: float = 0.0, learning_rate: float = 3e-4) -> int:
    """Train for ``minutes`` of wall time on ``task``; save ``ppo.zip``; return the steps trained.

    ``algo="maskable-ppo"`` (sb3-contrib's ``MaskablePPO``) samples only the actions the rules allow, and sees
    the mask in its observation; ``"ppo"`` is Stable-Baselines3's PPO on the projected actions.
    """
    import torch
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    masked = algo == "maskable-ppo"
    if masked:
        from sb3_contrib import MaskablePPO as Algo
    else:
        from stable_baselines3 import PPO as Algo
    torch.set_num_threads(1)  # the machine is shared; one core trains as fast for a network this small
    start = time.monotonic()

    class WallClock(BaseCallback):
        """Stop at the deadline; after each rollout print the steps and the mean J of the last episodes."""

        def __init__(self, seconds: float) -> None:
            super().__init__()
            self.deadline = start + seconds

        def _on_step(self) -> bool:
            return time.monotonic() < self.deadline

        def _on_rollout_end(self) -> None:
            episodes = [-e["r"] for e in self.model.ep_info_buffer][-n_envs:]
            if episodes:
                print(f"  {time.monotonic() - start:6.0f} s {self.model.num_timesteps:9,d} steps, "
                      f"J of the last {len(episodes)} episodes {np.mean(episodes):12,.0f}", flush=True)

    share = len(task.train_seeds) // n_envs

    def make(index: int) -> Any:
        def build() -> Any:
            env = observation_pipeline(task, masked, step_info="mask")
            # env i trains on its own block of the task's training seeds: no two envs share a passenger stream
            seeds = task.train_seeds[index * share:(index + 1) * share]
            return Monitor(TrainingSeeds(env, seeds))

        return build

    set_random_seed(0)
    venv = VecNormalize(DummyVecEnv([make(i) for i in range(n_envs)]), norm_obs=False, norm_reward=True, gamma=gamma)
    model = Algo("MlpPolicy", venv, n_steps=n_steps, batch_size=256, n_epochs=5, learning_rate=learning_rate,
                 gamma=gamma, ent_coef=ent_coef, device="cpu", verbose=0, seed=0)
    model.learn(total_timesteps=10**9, callback=WallClock(minutes * 60.0))
    out.mkdir(parents=True, exist_ok=True)
    model.save(out / "ppo.zip")
    marker = out / "maskable"
    if masked:
        marker.write_text("trained with sb3-contrib's MaskablePPO on the mask-appended observation\n")
    elif marker.exists():
        marker.unlink()
    return int(model.num_timesteps)


def reference_rows(task: Task, runs: int, scores: Path | None) -> list[tuple[str, float, float, float]]:
    """(agent, mean J, ci low, ci high) of the reference agents on the first ``runs`` held-out seeds."""
    if scores is not None:
        with scores.open() as f:
            rows = [r for r in csv.DictReader(f) if r["task"] == task.name]
        if not rows or int(rows[0]["runs"]) != runs:
            raise SystemExit(f"--scores: {scores} has no rows of task {task.name} on {runs} runs")
        return [(r["agent"], float(r["j_mean"]), float(r["j_ci_low"]), float(r["j_ci_high"])) for r in rows]
    (found, _), = benchmark([task.name], runs=runs, workers=os.cpu_count() or 1).values()
    return [(s.agent, *s.ci) for s in found]


def main() -> None:
    """Train, then score on the held-out seeds beside the reference agents."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="bellaire-peak-headway", help="a one-bus task of safestop.envs.tasks")
    parser.add_argument("--minutes", type=float, default=20.0, help="wall-clock minutes of training")
    parser.add_argument("--runs", type=int, default=3, help="held-out seeds to score on")
    parser.add_argument("--scores", type=Path, default=None, help="scores.csv of an earlier safestop rl benchmark")
    parser.add_argument("--out", type=Path, default=Path("out/rl-ppo"))
    parser.add_argument("--evaluate-only", action="store_true", help="score the agent saved in --out, no training")
    parser.add_argument("--algo", choices=("ppo", "maskable-ppo"), default="ppo",
                        help="Stable-Baselines3's PPO on projected actions (default) or sb3-contrib's MaskablePPO")
    parser.add_argument("--envs", type=int, default=8, help="environments stepping together")
    parser.add_argument("--gamma", type=float, default=0.995)
    parser.add_argument("--n-steps", type=int, default=512, help="steps per env per rollout")
    parser.add_argument("--ent-coef", type=float, default=0.0)
    args = parser.parse_args()
    task = get_task(args.task)
    if task.kind != "speed":
        raise SystemExit(f"--task: {task.name} is not a one-bus speed task")
    if args.scores is not None and not args.scores.is_file():
        raise SystemExit(f"--scores: no file {args.scores}")
    if not args.evaluate_only:
        start = time.monotonic()
        steps = train(task, args.minutes, args.out, n_envs=args.envs, algo=args.algo, gamma=args.gamma,
                      n_steps=args.n_steps, ent_coef=args.ent_coef)
        print(f"trained PPO on {task.name} for {steps:,} steps ({steps / 3600:.1f} simulated hours) "
              f"in {time.monotonic() - start:.0f} s")
    env = make_task_env(task, plant_info=False)
    seeds = list(task.eval_seeds)[:args.runs]
    rows = []
    for label, deterministic in (("ppo", True), ("ppo-sampled", False)):
        trained = ScaledAgent(args.out, task, deterministic=deterministic)
        trained.prepare()
        js = [run_task_agent(env, trained, seed) for seed in seeds]
        print(f"{label} J per held-out seed: {', '.join(f'{j:,.0f}' for j in js)} "
              f"(trained {trained.model.num_timesteps:,} steps)", flush=True)
        rows.append((label, *mean_ci(js)))
    rows += reference_rows(task, args.runs, args.scores)
    best = min(r[1] for r in rows)
    print(f"{task.name}, held-out seeds {seeds[0]}-{seeds[-1]}, J (lower is better), means with 95% intervals:")
    for name, m, lo, hi in sorted(rows, key=lambda r: r[1]):
        print(f"  {name:12s} {m:14,.0f}  [{lo:,.0f}, {hi:,.0f}]  {100 * (m / best - 1):+6.1f}% vs best")


if __name__ == "__main__":
    main()
