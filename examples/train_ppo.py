"""Train a PPO agent on ``bellaire`` for a few minutes and compare it with the look-ahead DP and the baseline.

Needs the ``sb3`` extra (``pip install "safestop[sb3]"``; Stable-Baselines3 and torch, a CPU build
is enough). Run from the repository's root::

    python examples/train_bellaire.py --minutes 5 --out out/rl-bellaire

It trains on ``safestop/BusSpeedFlat-v0`` (the observation flattened into a ``Box``), with
Stable-Baselines3's ``VecNormalize`` scaling observations and rewards during training, and saves
``ppo_bellaire.zip`` and ``vecnormalize.pkl`` in ``--out``. Then it runs ``safestop rl evaluate``'s
library function on ``--runs`` seeds the agent never trained on, beside the timetable-following
baseline and the look-ahead DP, and writes compare's report into ``--out/evaluate``.

The saved agent can be evaluated again from the command line through :func:`agent` below::

    SAFESTOP_AGENT_DIR=out/rl-bellaire PYTHONPATH=examples \
        safestop rl evaluate --agent train_bellaire:agent --runs 10 --seed 1000 --out out/rl-eval
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

import safestop.envs  # noqa: F401  (registers safestop/BusSpeed-v0 and safestop/BusSpeedFlat-v0)

TRAIN_SEED = 0
EVAL_SEED = 1000  # evaluation seeds start here, far from the training episodes' seeds 0, 1, 2, ...


class NormalizedAgent:
    """The trained policy as an agent of ``BusSpeedEnv``: flatten, normalise as in training, predict."""

    def __init__(self, folder: Path) -> None:
        import gymnasium
        from stable_baselines3 import PPO
        from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

        self.model = PPO.load(folder / "ppo_bellaire.zip", device="cpu")
        dummy = DummyVecEnv([lambda: gymnasium.make("safestop/BusSpeedFlat-v0", scenario="bellaire")])
        self.norm = VecNormalize.load(str(folder / "vecnormalize.pkl"), dummy)
        self.norm.training = False
        self._dict_space = gymnasium.make("safestop/BusSpeed-v0", scenario="bellaire").observation_space

    def __call__(self, observation: dict[str, Any], info: dict[str, Any]) -> int:
        from gymnasium import spaces

        flat = spaces.flatten(self._dict_space, observation)
        action, _ = self.model.predict(self.norm.normalize_obs(flat), deterministic=True)
        return int(np.asarray(action).reshape(()))

    def describe(self) -> dict[str, object]:
        return {"name": "ppo", "algorithm": "PPO", "trained_steps": int(self.model.num_timesteps)}


_AGENT: NormalizedAgent | None = None


def agent(observation: dict[str, Any], info: dict[str, Any]) -> int:
    """The agent saved in ``$SAFESTOP_AGENT_DIR`` (default ``out/rl-bellaire``): ``--agent train_bellaire:agent``."""
    global _AGENT
    if _AGENT is None:
        _AGENT = NormalizedAgent(Path(os.environ.get("SAFESTOP_AGENT_DIR", "out/rl-bellaire")))
    return _AGENT(observation, info)


def train(minutes: float, out: Path, n_envs: int = 8) -> int:
    """Train PPO for ``minutes`` of wall time; save the model and the normalisation; return the steps trained."""
    import gymnasium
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

    def make(index: int) -> Any:
        def build() -> Any:
            env = Monitor(gymnasium.make("safestop/BusSpeedFlat-v0", scenario="bellaire"))
            # Env i runs seeds i * 10^6, i * 10^6 + 1, ... (each reset() takes the next): no two envs
            # share a passenger process, and none reaches the evaluation seeds' neighbourhood by chance.
            env.reset(seed=TRAIN_SEED + index * 1_000_000)
            return env

        return build

    # Seed Python, NumPy and torch, but not the envs: PPO(seed=...) would reseed env i with seed + i,
    # so that env i's k-th episode would replay env 0's (k + i)-th passengers.
    set_random_seed(TRAIN_SEED)
    venv = VecNormalize(DummyVecEnv([make(i) for i in range(n_envs)]), norm_obs=True, norm_reward=True, gamma=0.99)
    # Eight envs step together, so the policy's forward pass (the cost of a step) serves eight seconds.
    model = PPO("MlpPolicy", venv, n_steps=1024, batch_size=256, n_epochs=5, learning_rate=3e-4, gamma=0.99,
                device="cpu", verbose=0)
    model.learn(total_timesteps=10**9, callback=WallClock(minutes * 60.0))
    out.mkdir(parents=True, exist_ok=True)
    model.save(out / "ppo_bellaire.zip")
    venv.save(str(out / "vecnormalize.pkl"))
    return int(model.num_timesteps)


def main() -> None:
    """Train, then evaluate beside the baseline and the DP."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=5.0, help="wall-clock minutes of training")
    parser.add_argument("--runs", type=int, default=10, help="evaluation seeds")
    parser.add_argument("--out", type=Path, default=Path("out/rl-bellaire"))
    args = parser.parse_args()
    from safestop.envs.evaluate import evaluate, mean_cost_j

    start = time.monotonic()
    steps = train(args.minutes, args.out)
    print(f"trained PPO for {steps:,} steps ({steps / 3600:.1f} simulated hours) in {time.monotonic() - start:.0f} s")
    trained = NormalizedAgent(args.out)
    result = evaluate("bellaire", trained, label="ppo", baselines="baseline,lookahead:horizon_s=5", runs=args.runs,
                      first_seed=EVAL_SEED, out=args.out / "evaluate",
                      command=f"python examples/train_bellaire.py --minutes {args.minutes:g} --runs {args.runs}")
    print(result.table().to_string(index=False))
    print(result.reductions().to_string(index=False))
    for spec in result.specs:
        print(f"{spec.label:24s} cost J, mean over the runs: {mean_cost_j(result, spec.label):,.0f}")
    print(f"wrote {args.out / 'evaluate'}: report.md, tables/")


if __name__ == "__main__":
    main()
