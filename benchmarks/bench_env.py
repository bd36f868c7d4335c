"""Environment speed: steps a second of ``safestop/BusSpeed-v0`` with a random agent, against the bare plant.

(a) env steps per wall second with a random agent (``action_space.sample()``; refused actions are
    projected, the default) on the built-in plant, one bus (``bellaire``) [target: at least 20,000],
    for the raw env, the env from ``gymnasium.make`` (with Gymnasium's checker and order wrappers)
    and the flattened-``Box`` env; and the PettingZoo env on ``bellaire-4bus`` (one step moves 4 buses);
(b) the overhead over the bare plant loop: the same seconds with ``BuiltinPlant.step`` alone, each
    level drawn at random among the feasible ones (no observation, no recording, no reward), as the
    ratio of wall time per step.

(c) vector envs: one env against Gymnasium's ``SyncVectorEnv`` and ``AsyncVectorEnv`` (default
    options: shared memory, copies, next-step autoreset) of ``--vector-envs`` envs (default 2, one
    worker process each for the async one), in env-steps a second (a vector step of n envs is n
    env-steps), the same random agent on each env, on each of ``--vector-scenarios``: the ``Dict``
    env with the full step info, the flat env with ``step_info="mask"`` and with ``"none"``, and an
    env whose step does nothing (the vector's own cost per step, its floor, beside bare multiprocessing
    pipes to as many echo processes; ``--only-floor`` runs these alone). The floor rows also print
    two caps on any async vector here: the CPU Gymnasium's main process spends per vector step of
    do-nothing envs (it serves every env in turn, so env-steps a second cannot exceed n over it), and
    how much faster n processes of plain Python arithmetic run than one (what the machine's cores
    give; no vector of processes gets more). ``--vector-tasks`` adds the
    environments of named RL tasks (``safestop.envs.tasks``): a speed task's flat env with
    ``step_info="mask"`` (what the example trains on) and ``"none"``, and the holding task's
    ``BusHoldingEnv`` (one step per hold decision, so a step covers many simulated seconds; random
    holds of 0-120 s, the benchmark's random agent). Every repeat runs every case once (round
    robin), so the rows compared share the machine's load. ``--lockstep`` adds, per task env, the
    best a lock-step vector can give over one env, from the per-step CPU times of one episode per
    env (a vector step lasts as long as its slowest env's step).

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
from safestop.envs.holding import BusHoldingEnv
from safestop.envs.parallel import BusSpeedParallelEnv
from safestop.envs.tasks import get_task
from safestop.model.builtin import builtin_scenario
from safestop.plants.builtin import BuiltinPlant


def env_steps_per_s(env, episodes: int, draw=None) -> tuple[float, float]:
    """Steps a second of ``episodes`` whole episodes; actions ``draw(rng, None)``, else ``action_space.sample()``."""
    env.action_space.seed(0)
    rng = np.random.default_rng(0)
    steps = 0
    start, cpu = time.perf_counter(), time.process_time()
    for episode in range(episodes):
        env.reset(seed=episode)
        done = False
        while not done:
            action = env.action_space.sample() if draw is None else draw(rng, None)
            _, _, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
            steps += 1
    return steps / (time.perf_counter() - start), steps / (time.process_time() - cpu)


def random_hold(rng: np.random.Generator, n: int | None) -> np.ndarray:
    """A hold of 0-120 s (the benchmark's random holding agent), for one env (``n`` None) or ``n`` of a vector."""
    if n is None:
        return np.array([rng.uniform(0.0, 120.0)], np.float32)
    return rng.uniform(0.0, 120.0, (n, 1)).astype(np.float32)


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


class NullEnv(gymnasium.Env):
    """An env whose step does nothing: a vector of them measures the vector's own cost per step (the floor)."""

    def __init__(self, size: int) -> None:
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (size,), np.float32)
        self.action_space = gymnasium.spaces.Discrete(3)
        self._obs = np.zeros(size, np.float32)
        self._t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._t = 0
        return self._obs.copy(), {}

    def step(self, action):
        self._t += 1
        return self._obs.copy(), 0.0, False, self._t >= 3600, {}


def _echo(pipe) -> None:
    """A worker that sends back whatever it receives, until ``None``."""
    while (message := pipe.recv()) is not None:
        pipe.send(message)


def pipe_steps_per_s(n_workers: int, steps: int = 3600) -> tuple[float, float]:
    """Round trips a second of bare ``multiprocessing`` pipes to ``n_workers`` echo processes, times n.

    What any process-per-env vector pays each step before Gymnasium's own work: send every worker a
    message, wait for every answer. Counted as ``n_workers`` "env-steps" per round, like a vector step.
    """
    import multiprocessing

    pipes, workers = [], []
    for _ in range(n_workers):
        parent, child = multiprocessing.Pipe()
        workers.append(multiprocessing.Process(target=_echo, args=(child,), daemon=True))
        workers[-1].start()
        pipes.append(parent)
    start, cpu = time.perf_counter(), time.process_time()
    for k in range(steps):
        for pipe in pipes:
            pipe.send(("step", k))
        for pipe in pipes:
            pipe.recv()
    wall, used = time.perf_counter() - start, time.process_time() - cpu
    for pipe, worker in zip(pipes, workers, strict=True):
        pipe.send(None)
        worker.join()
    return steps * n_workers / wall, steps * n_workers / max(used, 1e-9)


def _arithmetic(n: int = 3_000_000) -> int:
    """Plain Python work, no memory to speak of: what one core gives a process of the interpreter."""
    total = 0
    for i in range(n):
        total += i * i
    return total


def core_speedup(n_workers: int) -> float:
    """How much faster ``n_workers`` processes do ``n_workers`` shares of :func:`_arithmetic` than one process all.

    ``n_workers`` on a machine whose cores are all free and all whole; less where the "cores" are
    hardware threads or a hypervisor's shared vCPUs. No vector of processes can beat it.
    """
    import multiprocessing

    start = time.perf_counter()
    for _ in range(n_workers):
        _arithmetic()
    alone = time.perf_counter() - start
    workers = [multiprocessing.Process(target=_arithmetic, daemon=True) for _ in range(n_workers)]
    start = time.perf_counter()
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join()
    return alone / (time.perf_counter() - start)


def vector_builder(scenario: str, obs: str, step_info: str):
    """The env of one row: ``obs`` ``dict``, ``flat`` or ``null`` (a :class:`NullEnv` of the flat env's size)."""
    if obs == "null":
        size = int(make_flat(scenario=scenario).observation_space.shape[0])
        return lambda: NullEnv(size)
    if obs == "flat":
        return lambda: make_flat(scenario=scenario, step_info=step_info)
    return lambda: BusSpeedEnv(scenario, step_info=step_info)


def task_builder(name: str, step_info: str):
    """The env of a row of task ``name``: a speed task's flat env with ``step_info``, or the holding env."""

    def build():
        task = get_task(name)
        if task.kind == "holding":
            return BusHoldingEnv(task.scenario(), duration_s=task.duration_s)
        return make_flat(scenario=task.scenario(), bus=task.bus, duration_s=task.duration_s,
                         operating_mode=task.operating_mode, step_info=step_info)

    return build


def vector_steps_per_s(kind: str, n_envs: int, episodes: int, build, draw=None) -> tuple[float, float]:
    """Env-steps a second of ``build()`` alone (``single``) or of a vector of ``n_envs`` (``sync``, ``async``).

    A vector step of n envs is n env-steps; the vector steps until its env 0 has ended ``episodes``
    episodes (the steps the single env runs; an episode of the holding env has as many steps as
    decisions). Actions: ``draw(rng, n)``, else the space's ``sample()``. The CPU figure counts this
    process only: the async workers' CPU time is in other processes.
    """
    if kind == "single":
        return env_steps_per_s(build(), episodes, draw)
    if kind == "pipes":
        return pipe_steps_per_s(n_envs, episodes * 3600)
    from gymnasium.vector import AsyncVectorEnv, SyncVectorEnv

    if kind == "async-options":  # the async options that might matter per step: no copy, reset in the same step
        from gymnasium.vector import AutoresetMode

        vec = AsyncVectorEnv([build for _ in range(n_envs)], copy=False, autoreset_mode=AutoresetMode.SAME_STEP)
    else:
        vec = (AsyncVectorEnv if kind == "async" else SyncVectorEnv)([build for _ in range(n_envs)])
    vec.reset(seed=0)
    vec.action_space.seed(0)
    rng = np.random.default_rng(0)
    steps = ended = 0
    start, cpu = time.perf_counter(), time.process_time()
    while ended < episodes:
        _, _, terminated, truncated, _ = vec.step(vec.action_space.sample() if draw is None else draw(rng, n_envs))
        ended += bool(terminated[0] or truncated[0])
        steps += 1
    wall, used = time.perf_counter() - start, time.process_time() - cpu
    vec.close()
    return steps * n_envs / wall, steps * n_envs / max(used, 1e-9)


def vector_cases(scenario: str, n: int, floor: bool) -> dict[str, tuple[str, object, object]]:
    """Label -> (kind, env builder, action draw): single, sync and async per observation and info (and the floor)."""
    cases = {}
    for obs, info in (("dict", "full"), ("flat", "mask"), ("flat", "none")) + ((("null", "none"),) if floor else ()):
        group = f"{scenario}, {obs}, step_info={info}" if obs != "null" else f"{scenario}, null env (floor)"
        kinds = {"single": "single env", "sync": f"SyncVectorEnv x {n}", "async": f"AsyncVectorEnv x {n}"}
        if info == "none":
            kinds["async-options"] = f"AsyncVectorEnv x {n}, copy=False, same-step autoreset"
        if obs == "null":
            kinds["pipes"] = f"bare multiprocessing pipes to {n} echo workers"
        for kind, name in kinds.items():
            cases[f"{group}: {name}"] = (kind, vector_builder(scenario, obs, info), None)
    return cases


def task_cases(name: str, n: int) -> dict[str, tuple[str, object, object]]:
    """Label -> (kind, env builder, action draw) of task ``name``'s rows: single, sync and async."""
    kinds = {"single": "single env", "sync": f"SyncVectorEnv x {n}", "async": f"AsyncVectorEnv x {n}"}
    if get_task(name).kind == "holding":
        forms = (("holding env, random holds 0-120 s", "full", random_hold),)
    else:
        forms = (("flat, step_info=mask", "mask", None), ("flat, step_info=none", "none", None))
    return {f"task {name}, {form}: {label}": (kind, task_builder(name, info), draw)
            for form, info, draw in forms for kind, label in kinds.items()}


def lockstep_bound(build, draw, n_envs: int) -> tuple[float, float, float, float, np.ndarray]:
    """What a lock-step vector of ``n_envs`` could give at best: per-step CPU times of one episode per env.

    Every env of a Gymnasium vector steps once per vector step, so a vector step lasts as long as its
    slowest env's step (with free cores and no overhead at all). Runs env i on seed i in this process
    and returns (mean CPU time of a step, median, mean of the per-step maximum over the envs, the
    bound: n times the mean over the mean maximum, the async vector's best ratio over one env; and
    the simulated seconds of every step, from the step infos' ``t_s``, empty if they have none).
    """
    times, seconds = [], []
    for index in range(n_envs):
        env, rng = build(), np.random.default_rng(index)
        env.action_space.seed(index)
        _, info = env.reset(seed=index)
        clock = info.get("t_s")
        steps, done = [], False
        while not done:
            action = env.action_space.sample() if draw is None else draw(rng, None)
            cpu = time.process_time()
            _, _, terminated, truncated, info = env.step(action)
            steps.append(time.process_time() - cpu)
            done = terminated or truncated
            if clock is not None and "t_s" in info:
                seconds.append(info["t_s"] - clock)
                clock = info["t_s"]
        times.append(np.array(steps))
    n = min(len(t) for t in times)
    worst = np.max([t[:n] for t in times], axis=0)
    mean = float(np.mean([t[:n].mean() for t in times]))
    return (mean, float(np.median(np.concatenate(times))), float(worst.mean()), n_envs * mean / float(worst.mean()),
            np.array(seconds))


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
    parser.add_argument("--vector-scenarios", default="bellaire",
                        help="comma-separated scenarios of the vector rows (c), e.g. bellaire,bellaire-4bus")
    parser.add_argument("--vector-tasks", default="",
                        help="comma-separated RL tasks whose envs join the vector rows (c), e.g. "
                             "cairns-112-headway,corridor-35-holding,bellaire-peak-headway")
    parser.add_argument("--lockstep", action="store_true",
                        help="with --vector-tasks: also each task env's lock-step bound for a vector (per-step CPU "
                             "times of one episode per env, run once, outside the round robin)")
    parser.add_argument("--only-vector", action="store_true", help="only (c): single, sync and async side by side")
    parser.add_argument("--only-floor", action="store_true",
                        help="with --only-vector: only the do-nothing env's rows and the bare pipes (the floor)")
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
    vector = {}
    groups_of = {scenario: vector_cases(scenario, n, floor=i == 0)
                 for i, scenario in enumerate(s for s in args.vector_scenarios.split(",") if s)}
    for task in (t for t in args.vector_tasks.split(",") if t):
        groups_of[f"task {task}"] = task_cases(task, n)
    for group in groups_of.values():
        for label, (kind, build, draw) in group.items():
            if args.only_floor and "null env" not in label:
                continue
            vector[label] = (lambda kind=kind, build=build, draw=draw: vector_steps_per_s(
                kind, n, args.episodes, build, draw))
    cases = vector if args.only_vector else {**cases, **vector}
    runs: dict[str, list[tuple[float, float]]] = {label: [] for label in cases}
    floor = any("null env" in label for label in cases)
    speedups: list[float] = []
    print(f"load average before: {os.getloadavg()[0]:.2f}")
    # round robin: every repeat runs every case once, so single, sync and async share the load's moods
    for repeat in range(args.repeats):
        for label, run in cases.items():
            runs[label].append(run())
        if floor:
            speedups.append(core_speedup(n))
        print(f"repeat {repeat + 1} of {args.repeats} done (load {os.getloadavg()[0]:.2f})", flush=True)
    wall = {label: statistics.median(r[0] for r in rates) for label, rates in runs.items()}
    cpu = {label: statistics.median(r[1] for r in rates) for label, rates in runs.items()}
    print(f"{'':78s} {'per wall s':>12s} {'per CPU s':>12s}")
    for label in cases:
        print(f"{label:78s} {wall[label]:>12,.0f} {cpu[label]:>12,.0f}  steps/s")
    groups = sorted({label.split(": ")[0] for label in vector})
    for group in groups:
        single = wall[f"{group}: single env"]
        sync, asyn = wall[f"{group}: SyncVectorEnv x {n}"], wall[f"{group}: AsyncVectorEnv x {n}"]
        options = wall.get(f"{group}: AsyncVectorEnv x {n}, copy=False, same-step autoreset")
        if "null env" in group:
            pipes = wall[f"{group}: bare multiprocessing pipes to {n} echo workers"]
            print(f"{group}: an async vector step of {n} envs that do nothing takes {1e6 * n / asyn:.0f} us "
                  f"(the pipes' round trip and Gymnasium's bookkeeping), a sync one {1e6 * n / sync:.0f} us; "
                  f"a bare round trip to {n} echo processes {1e6 * n / pipes:.0f} us")
            # the main process steps every env in turn: its CPU per vector step bounds the vector,
            # whatever the envs do (their work is in the workers, on the other cores)
            main_cpu = n / cpu[f"{group}: AsyncVectorEnv x {n}"]
            print(f"{group}: Gymnasium's main process alone spends {1e6 * main_cpu:.0f} us of CPU a vector step "
                  f"of {n} do-nothing envs, so no AsyncVectorEnv of {n} gives more than {n / main_cpu:,.0f} "
                  "env-steps a second, whatever its envs")
            print(f"{group}: {n} processes of plain Python arithmetic run {statistics.median(speedups):.2f} times as "
                  f"fast as one doing their work in turn (median; {min(speedups):.2f} to {max(speedups):.2f} over "
                  f"the {len(speedups)} repeats): the most any vector of {n} processes can give over one env")
            continue
        print(f"{group}: over one env's env-steps per wall second: sync x {n} {sync / single:.2f}, "
              f"async x {n} {asyn / single:.2f}" + ("" if options is None else f" ({options / single:.2f} with "
              "copy=False, same-step autoreset)") + f" (target for async: at least 1); one env {1e6 / single:.0f} "
              f"us a step, an async vector step {1e6 * n / asyn:.0f} us")
    for name, rate in (() if args.only_vector else (("wall", wall), ("CPU", cpu))):
        one = rate["bare plant loop, bellaire"] / rate["BusSpeedEnv, bellaire (1 bus)"]
        four = rate["bare plant loop, bellaire-4bus"] / rate["BusSpeedParallelEnv, bellaire-4bus (4 agents)"]
        print(f"overhead over the bare plant loop ({name} time per step, env / bare): {one:.2f}x one bus, "
              f"{four:.2f}x four agents")
    for task in (t for t in args.vector_tasks.split(",") if t) if args.lockstep else ():
        for label, (kind, build, draw) in task_cases(task, n).items():
            if kind == "single":
                mean, median, worst, bound, seconds = lockstep_bound(build, draw, n)
                span = "" if not len(seconds) else (
                    f"; a step covers {seconds.mean():.1f} simulated s on average, at most {seconds.max()}, "
                    f"none in {np.mean(seconds == 0):.0%} of the steps")
                print(f"{label.split(': ')[0]}: a step's CPU time {1e3 * mean:.3f} ms on average (median "
                      f"{1e3 * median:.3f} ms){span}; the slowest of {n} envs' steps {1e3 * worst:.3f} ms on "
                      f"average: a lock-step vector of {n} gives at most {bound:.2f} times one env's steps a second")
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
