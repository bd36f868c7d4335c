"""Environment speed: steps a second of ``safestop/BusSpeed-v0`` with a random agent, against the bare plant.

(a) env steps per wall second with a random agent (``action_space.sample()``; refused actions are
    projected, the default) on the built-in plant, one bus (``bellaire``) [target: at least 20,000],
    for the raw env, the env from ``gymnasium.make`` (with Gymnasium's checker and order wrappers)
    and the flattened-``Box`` env; and the PettingZoo env on ``bellaire-4bus`` (one step moves 4 buses);
(b) the overhead over the bare plant loop: the same seconds with ``BuiltinPlant.step`` alone, each
    level drawn at random among the feasible ones (no observation, no recording, no reward), as the
    ratio of wall time per step.

(c) vector envs: one ``BusSpeedEnv`` against Gymnasium's ``SyncVectorEnv`` and ``AsyncVectorEnv`` of
    ``--vector-envs`` envs (default 2, one worker process each for the async one), in env-steps a
    second (a vector step of n envs is n env-steps), the same random agent on each env.

Each figure is the median of ``--repeats`` runs of ``--episodes`` whole episodes (an hour each), per
wall second and per CPU second of the process (``time.process_time``): on a shared, busy machine the
wall figure drops while the CPU figure stays close to what an idle one gives.
Run: ``python benchmarks/bench_env.py [--repeats 5] [--episodes 3]``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
import warnings

import gymnasium
import numpy as np

from safestop.envs import BusSpeedEnv, make_flat
from safestop.envs.parallel import BusSpeedParallelEnv
from safestop.model.builtin import builtin_scenario
from safestop.plants.builtin import BuiltinPlant


def env_steps_per_s(env, episodes: int) -> tuple[float, float]:
    env.action_space.seed(0)
    steps = 0
    start, cpu = time.perf_counter(), time.process_time()
    for episode in range(episodes):
        env.reset(seed=episode)
        done = False
        while not done:
            _, _, terminated, truncated, _ = env.step(env.action_space.sample())
            done = terminated or truncated
            steps += 1
    return steps / (time.perf_counter() - start), steps / (time.process_time() - cpu)


def parallel_steps_per_s(env: BusSpeedParallelEnv, episodes: int) -> tuple[float, float]:
    steps = 0
    space = env.action_space(env.possible_agents[0])
    space.seed(0)
    start, cpu = time.perf_counter(), time.process_time()
    for episode in range(episodes):
        env.reset(seed=episode)
        while env.agents:
            env.step({a: space.sample() for a in env.agents})
            steps += 1
    return steps / (time.perf_counter() - start), steps / (time.process_time() - cpu)


def vector_steps_per_s(kind: str, n_envs: int, episodes: int, flat: bool = False,
                       step_info: str = "full") -> tuple[float, float]:
    """Env-steps a second of a vector of ``n_envs`` bellaire envs (``sync`` or ``async``), ``episodes`` hours each.

    The CPU figure counts this process only: the async workers' CPU time is in other processes.
    """
    from gymnasium.vector import AsyncVectorEnv, SyncVectorEnv

    cls = AsyncVectorEnv if kind == "async" else SyncVectorEnv
    build = ((lambda: make_flat(scenario="bellaire", step_info=step_info)) if flat
             else (lambda: BusSpeedEnv("bellaire", step_info=step_info)))
    vec = cls([build for _ in range(n_envs)])
    vec.reset(seed=0)
    vec.action_space.seed(0)
    steps = episodes * 3600
    start, cpu = time.perf_counter(), time.process_time()
    for _ in range(steps):
        vec.step(vec.action_space.sample())
    wall, used = time.perf_counter() - start, time.process_time() - cpu
    vec.close()
    return steps * n_envs / wall, steps * n_envs / max(used, 1e-9)


def bare_steps_per_s(name: str, episodes: int) -> tuple[float, float]:
    sc = builtin_scenario(name)
    duration = sc.timetable.service_span_s
    plant = BuiltinPlant(sc)
    model = plant.model
    rng = np.random.default_rng(0)
    steps = 0
    start, cpu = time.perf_counter(), time.process_time()
    for episode in range(episodes):
        state, _ = plant.reset(seed=episode)
        for _ in range(duration):
            levels = []
            for bus in state.buses:
                options = model.feasible_levels(state, bus)
                levels.append(options[int(rng.integers(len(options)))])
            state, _, _ = plant.step(levels)
            steps += 1
    return steps / (time.perf_counter() - start), steps / (time.process_time() - cpu)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--vector-envs", type=int, default=2)
    parser.add_argument("--only-vector", action="store_true", help="only (c): single, sync and async side by side")
    args = parser.parse_args()
    warnings.filterwarnings("ignore", message=".*infinity.*")
    cases = {
        "BusSpeedEnv, bellaire (1 bus)": lambda: env_steps_per_s(BusSpeedEnv("bellaire"), args.episodes),
        "gymnasium.make('safestop/BusSpeed-v0'), bellaire": lambda: env_steps_per_s(
            gymnasium.make("safestop/BusSpeed-v0", scenario="bellaire"), args.episodes),
        "flattened Box (BusSpeedFlat), bellaire": lambda: env_steps_per_s(make_flat(scenario="bellaire"),
                                                                          args.episodes),
        "bare plant loop, bellaire": lambda: bare_steps_per_s("bellaire", args.episodes),
        "BusSpeedParallelEnv, bellaire-4bus (4 agents)": lambda: parallel_steps_per_s(
            BusSpeedParallelEnv("bellaire-4bus"), args.episodes),
        "bare plant loop, bellaire-4bus": lambda: bare_steps_per_s("bellaire-4bus", args.episodes),
    }
    n = args.vector_envs
    vector = {
        "single BusSpeedEnv, Dict (env-steps)": lambda: env_steps_per_s(BusSpeedEnv("bellaire"), args.episodes),
        f"SyncVectorEnv x {n}, Dict (env-steps)": lambda: vector_steps_per_s("sync", n, args.episodes),
        f"AsyncVectorEnv x {n}, Dict (env-steps)": lambda: vector_steps_per_s("async", n, args.episodes),
        "single BusSpeedFlat (env-steps)": lambda: env_steps_per_s(make_flat(scenario="bellaire"), args.episodes),
        f"SyncVectorEnv x {n}, flat (env-steps)": lambda: vector_steps_per_s("sync", n, args.episodes, True),
        f"AsyncVectorEnv x {n}, flat (env-steps)": lambda: vector_steps_per_s("async", n, args.episodes, True),
        "single BusSpeedFlat, step_info='mask' (env-steps)": lambda: env_steps_per_s(
            make_flat(scenario="bellaire", step_info="mask"), args.episodes),
        f"SyncVectorEnv x {n}, flat, mask (env-steps)": lambda: vector_steps_per_s("sync", n, args.episodes, True,
                                                                                  "mask"),
        f"AsyncVectorEnv x {n}, flat, mask (env-steps)": lambda: vector_steps_per_s("async", n, args.episodes, True,
                                                                                   "mask"),
    }
    cases = vector if args.only_vector else {**cases, **vector}
    wall: dict[str, float] = {}
    cpu: dict[str, float] = {}
    print(f"load average before: {os.getloadavg()[0]:.2f}")
    print(f"{'':52s} {'per wall s':>12s} {'per CPU s':>12s}")
    for label, run in cases.items():
        rates = [run() for _ in range(args.repeats)]
        wall[label] = statistics.median(r[0] for r in rates)
        cpu[label] = statistics.median(r[1] for r in rates)
        print(f"{label:52s} {wall[label]:>12,.0f} {cpu[label]:>12,.0f}  steps/s   (load {os.getloadavg()[0]:.2f})")
    singles = {"Dict": "single BusSpeedEnv, Dict (env-steps)", "flat": "single BusSpeedFlat (env-steps)",
               "flat, mask": "single BusSpeedFlat, step_info='mask' (env-steps)"}
    for kind, single_label in singles.items():
        single = wall[single_label]
        sync, asyn = wall[f"SyncVectorEnv x {n}, {kind} (env-steps)"], wall[f"AsyncVectorEnv x {n}, {kind} (env-steps)"]
        print(f"{kind}: env-steps per wall second over one env's: sync x {n} {sync / single:.2f}, "
              f"async x {n} {asyn / single:.2f} (target for async: at least 1)")
    for name, rate in (() if args.only_vector else (("wall", wall), ("CPU", cpu))):
        one = rate["bare plant loop, bellaire"] / rate["BusSpeedEnv, bellaire (1 bus)"]
        four = rate["bare plant loop, bellaire-4bus"] / rate["BusSpeedParallelEnv, bellaire-4bus (4 agents)"]
        print(f"overhead over the bare plant loop ({name} time per step, env / bare): {one:.2f}x one bus, "
              f"{four:.2f}x four agents")
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
