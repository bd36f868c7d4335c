"""``safestop rl benchmark``: reference agents on every task's held-out seeds, scored on the paper's J.

For a speed task the reference agents are: ``random`` (a uniform action every second, drawn from a
generator seeded by the run's seed), every constant action (``constant-0`` slow down, ``constant-1``
keep, ``constant-2`` speed up; refused actions projected, as an agent without a mask gets them),
the timetable follower ``baseline``, and the reference DPs: the look-ahead DP at 5 s (``dp-5s``,
the paper's controller, solved exactly), at 60 s (``dp-60s``, the passenger process aggregated
past ``controller.exact_limit_s``, docs/controller.md) and for the rest of the round trip
(``dp-trip``, the paper's upper-level horizon, aggregated likewise). The two bounded ones decide
the headline flag; ``dp-trip`` counts as one more DP when it ran (it is the costliest agent, about
a minute a run on ``bellaire``; ``agents`` can leave it out). Every agent
drives the task's environment (one bus among timetable followers, or every bus), so every row is
the same problem on the same passengers (common random numbers). For the holding task: ``random``
and constant holds (``no-control`` among them: it is the hold of 0 s) and the holding rules.

A task is a **headline** task when the best constant agent's mean J is at least 5% (of the
reference's magnitude: J can be negative in headway mode, where a bus ahead of its timetable has a
negative position term) above the best DP's, or on the holding task the best holding rule's:
there a policy must react to the state to score well. ``bellaire`` is a sanity task and never a
headline.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from safestop.envs.agents import PolicyAgent
from safestop.envs.tasks import Task, get_task, task_names
from safestop.errors import FieldError
from safestop.experiments.runner import ProgressHook, run_pool
from safestop.stats import mean_ci

__all__ = ["HEADLINE_MARGIN", "Score", "benchmark", "reference_agents", "required_agents", "run_task_agent",
           "write_scores"]

HEADLINE_MARGIN = 0.05  # the best constant agent at least 5% worse than the best DP
SCORE_COLUMNS = ["task", "agent", "runs", "j_mean", "j_ci_low", "j_ci_high", "headline"]

AgentFactory = Callable[[int], Any]  # seed -> a fresh agent for one run


@dataclass(frozen=True)
class Score:
    """One agent's scores on one task: J per held-out seed, and its mean with a 95% interval."""

    task: str
    agent: str
    kind: str  # random, constant, rule or dp
    seeds: tuple[int, ...]
    j: tuple[float, ...]

    @property
    def ci(self) -> tuple[float, float, float]:
        return mean_ci(self.j)


class _Constant:
    def __init__(self, action: Any) -> None:
        self.action = action

    def __call__(self, observation: Any, info: Any) -> Any:
        return self.action


class _Random:
    def __init__(self, seed: int, draw: Callable[[np.random.Generator], Any]) -> None:
        self.rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(0x52,)))
        self.draw = draw

    def __call__(self, observation: Any, info: Any) -> Any:
        return self.draw(self.rng)


CONSTANT_HOLDS_S = (0.0, 30.0, 60.0, 120.0)
HOLDING_RULES = ("forward-headway", "two-way", "self-coordinating", "schedule-holding")
REFERENCE_DP_HORIZONS_S = (5, 60)  # the bounded DPs, which every headline flag needs; dp-trip is one more DP


def _random_hold(rng: np.random.Generator) -> np.ndarray:
    return np.array([rng.uniform(0.0, 120.0)], np.float32)


def _random_speed(rng: np.random.Generator) -> int:
    return int(rng.integers(3))


def reference_agents(task: Task) -> dict[str, tuple[str, AgentFactory]]:
    """The task's reference agents: label -> (kind, factory of a fresh agent for the run on a seed)."""
    agents: dict[str, tuple[str, AgentFactory]]
    if task.kind == "holding":
        agents = {"random": ("random", partial(_Random, draw=_random_hold))}
        for hold in CONSTANT_HOLDS_S:
            agents[f"hold-{hold:g}s"] = ("constant", partial(_constant, np.array([hold], np.float32)))
        agents["no-control"] = ("constant", partial(_rule, "no-control"))  # the rule that always holds 0 s
        for rule in HOLDING_RULES:
            agents[rule] = ("rule", partial(_rule, rule))
        return agents
    agents = {"random": ("random", partial(_Random, draw=_random_speed))}
    for action in range(3):
        agents[f"constant-{action}"] = ("constant", partial(_constant, action))
    agents["baseline"] = ("rule", partial(_policy, "baseline", {}))
    dp = "lookahead-headway" if task.operating_mode == "headway" else "lookahead"
    for horizon in REFERENCE_DP_HORIZONS_S:
        agents[f"dp-{horizon}s"] = ("dp", partial(_policy, dp, {"horizon_s": horizon}))
    agents["dp-trip"] = ("dp", partial(_policy, dp, {"horizon_s": "trip"}))
    return agents


def required_agents(task: Task) -> list[str]:
    """The agents the headline flag needs: every constant, and the bounded DPs (or every holding rule)."""
    bar = _reference_kind(task)
    return [label for label, (kind, _) in reference_agents(task).items()
            if kind == "constant" or (kind == bar and label != "dp-trip")]


def _constant(action: Any, seed: int) -> _Constant:
    return _Constant(action)


def _rule(rule: str, seed: int) -> Any:
    from safestop.envs.holding import HoldingRuleAgent

    return HoldingRuleAgent(rule)


def _policy(name: str, params: dict[str, Any], seed: int) -> PolicyAgent:
    return PolicyAgent(name, **params)


def make_task_env(task: Task, duration_s: int | None = None, plant_info: bool = True) -> Any:
    """The task's environment (``duration_s`` overrides the task's horizon, for quick checks)."""
    duration = task.duration_s if duration_s is None else duration_s
    sc = task.scenario()
    if task.kind == "speed":
        from safestop.envs.bus_env import BusSpeedEnv

        return BusSpeedEnv(sc, bus=task.bus, duration_s=duration, plant_info=plant_info,
                           operating_mode=task.operating_mode)
    if task.kind == "fleet":
        from safestop.envs.parallel import BusSpeedParallelEnv

        return BusSpeedParallelEnv(sc, duration_s=duration, plant_info=plant_info, operating_mode=task.operating_mode)
    from safestop.envs.holding import BusHoldingEnv

    return BusHoldingEnv(sc, duration_s=duration, plant_info=plant_info)


def run_task_agent(env: Any, agent: Any, seed: int) -> float:
    """Run ``agent`` for one episode of ``env`` on ``seed``; return the run's J (minus the sum of rewards on -J)."""
    from safestop.envs.parallel import BusSpeedParallelEnv

    if isinstance(env, BusSpeedParallelEnv):
        obs, infos = env.reset(seed=seed)
        while env.agents:
            if isinstance(agent, PolicyAgent):
                actions = agent.act_all(obs, infos)
            else:
                actions = {a: agent(obs[a], infos[a]) for a in env.agents}
            obs, _, _, _, infos = env.step(actions)
        return float(env.result().summary["totals"]["cost_J"])
    obs, info = env.reset(seed=seed)
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(agent(obs, info))
        done = terminated or truncated
    return float(env.unwrapped.result().summary["totals"]["cost_J"])


def headline(scores: Sequence[Score], task: Task) -> bool:
    """Whether the best constant agent is at least :data:`HEADLINE_MARGIN` worse than the best DP (or rule).

    On the holding task, where no DP drives the holding decision, the best holding rule stands in.
    """
    if task.sanity or not decidable(scores, task):
        return False
    constant = min(s.ci[0] for s in scores if s.kind == "constant")
    reference = min(s.ci[0] for s in scores if s.kind == _reference_kind(task))
    return constant - reference >= HEADLINE_MARGIN * abs(reference) and constant > reference


def _reference_kind(task: Task) -> str:
    return "rule" if task.kind == "holding" else "dp"


def paired_gap(scores: Sequence[Score], task: Task) -> tuple[tuple[str, str], tuple[float, float, float]] | None:
    """The best constant's and the best reference's labels, and the mean of (J_c - J_ref) / |J_ref| over the seeds.

    Paired by seed (common random numbers), with its 95% interval; None if either kind is missing, fewer
    than two seeds ran, or a reference J is 0.
    """
    constants = [s for s in scores if s.kind == "constant"]
    refs = [s for s in scores if s.kind == _reference_kind(task)]
    if not constants or not refs:
        return None
    c = min(constants, key=lambda s: s.ci[0])
    r = min(refs, key=lambda s: s.ci[0])
    if len(c.j) < 2 or c.seeds != r.seeds or 0.0 in r.j:
        return None
    return (c.agent, r.agent), mean_ci([(jc - jr) / abs(jr) for jc, jr in zip(c.j, r.j, strict=True)])


def decidable(scores: Sequence[Score], task: Task) -> bool:
    """Whether ``scores`` hold every agent the flag needs (:func:`required_agents`)."""
    ran = {s.agent for s in scores}
    return all(label in ran for label in required_agents(task))


@dataclass(frozen=True)
class _Run:
    """One run of the benchmark: an agent of a task on a held-out seed (what a worker is handed)."""

    task: str
    agent: str
    seed: int
    duration_s: int | None


_ENVS: dict[tuple[str, int | None], Any] = {}  # per process: a task's env, made once and reset for every run


def _run_one(run: _Run) -> float:
    """The J of one run, on this process's env of the task (every run resets it on its seed)."""
    key = (run.task, run.duration_s)
    task = get_task(run.task)
    if key not in _ENVS:
        _ENVS[key] = make_task_env(task, run.duration_s)
    _, factory = reference_agents(task)[run.agent]
    return run_task_agent(_ENVS[key], factory(run.seed), run.seed)


def _close_envs() -> None:
    while _ENVS:
        _ENVS.popitem()[1].close()


_COST_RANK = {"dp-trip": 0, "dp-60s": 1, "dp-5s": 2}  # the slowest runs are handed out first


def benchmark(
    tasks: Sequence[str] | None = None,
    *,
    runs: int | None = None,
    agents: Sequence[str] | None = None,
    duration_s: int | None = None,
    workers: int = 1,
    progress: ProgressHook | None = None,
) -> dict[str, tuple[list[Score], bool]]:
    """Score the reference agents on ``tasks`` (default all) over the first ``runs`` held-out seeds.

    Returns, per task, the scores and the headline flag. ``agents`` keeps only those labels;
    ``duration_s`` shortens every run (a check of the machinery, not a score). ``workers`` processes
    (at most one per core) share the runs (:func:`~safestop.experiments.runner.run_pool`; the slowest
    first); every run resets its env on its seed, so the scores are the same for any number of
    workers. ``progress`` is called with (runs done, runs in all).
    """
    names = list(tasks) if tasks else task_names()
    chosen = [get_task(n) for n in names]
    if runs is not None and (isinstance(runs, bool) or not isinstance(runs, int) or runs < 2):
        raise FieldError("runs", f"must be at least 2 (a 95% confidence interval needs two), got {runs!r}")
    for task in chosen:  # every flag is checked before anything runs
        if runs is not None and runs > len(task.eval_seeds):
            raise FieldError("runs", f"must be at most {len(task.eval_seeds)}, the held-out seeds of task "
                                     f"{task.name!r}, got {runs}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise FieldError("workers", f"must be a whole number of processes, 1 or more, got {workers!r}")
    if agents is not None:
        known = {label: None for task in chosen for label in reference_agents(task)}
        unknown = [a for a in agents if a not in known]
        if unknown:
            raise FieldError("agents", f": unknown agent(s) {', '.join(unknown)} for task(s) "
                                       f"{', '.join(t.name for t in chosen)}; known: {', '.join(known)}")
    plan: list[tuple[Task, str, str, list[int]]] = []  # task, agent, kind, seeds: the tables' rows, in order
    for task in chosen:
        seeds = list(task.eval_seeds)[: runs if runs is not None else None]
        for label, (kind, _) in reference_agents(task).items():
            if agents is None or label in agents:
                plan.append((task, label, kind, seeds))
    jobs = [_Run(task.name, label, seed, duration_s) for task, label, _, seeds in plan for seed in seeds]
    order = sorted(range(len(jobs)), key=lambda i: (_COST_RANK.get(jobs[i].agent, len(_COST_RANK)), i))
    # never more processes than cores: each holds its envs, and past the cores they only add memory
    workers = min(workers, os.cpu_count() or 1)
    try:
        js = iter(run_pool(_run_one, jobs, workers=workers, progress=progress, order=order))
    finally:
        _close_envs()
    rows: dict[str, list[Score]] = {task.name: [] for task in chosen}
    for task, label, kind, seeds in plan:
        rows[task.name].append(Score(task.name, label, kind, tuple(seeds), tuple(next(js) for _ in seeds)))
    return {task.name: (rows[task.name], headline(rows[task.name], task)) for task in chosen}


def write_scores(results: dict[str, tuple[list[Score], bool]], folder: Path, command: str = "") -> None:
    """``scores.csv`` (one row per task and agent), ``runs.csv`` (J per seed) and ``report.md``/``report.html``."""
    folder.mkdir(parents=True, exist_ok=True)
    with (folder / "scores.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(SCORE_COLUMNS)
        for scores, flag in results.values():
            for s in scores:
                m, lo, hi = s.ci
                w.writerow([s.task, s.agent, len(s.j), repr(m), repr(lo), repr(hi), str(flag).lower()])
    with (folder / "runs.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["task", "agent", "seed", "j"])
        for scores, _ in results.values():
            for s in scores:
                for seed, j in zip(s.seeds, s.j, strict=True):
                    w.writerow([s.task, s.agent, seed, repr(j)])
    md = _report_md(results, command)
    (folder / "report.md").write_text(md)
    (folder / "report.html").write_text(_report_html(results, command))


def _report_md(results: dict[str, tuple[list[Score], bool]], command: str) -> str:
    from safestop.envs.tasks import TASKS

    lines = ["# RL benchmark: reference agents on held-out seeds", ""]
    if command:
        lines += [f"`{command}`", ""]
    lines += [f"J is the paper's cost summed over a run (lower is better; an agent's return on reward -J is minus "
              f"it); means over the held-out seeds with 95% Student-t intervals. A task is a headline task when "
              f"the best constant agent is at least {HEADLINE_MARGIN:.0%} worse than the best DP (by "
              f"{HEADLINE_MARGIN:.0%} of the DP's |J|; on the holding task: than the best holding rule). The "
              f"reference DPs are the look-ahead DP at "
              f"{' and '.join(f'{h} s (dp-{h}s)' for h in REFERENCE_DP_HORIZONS_S)}, which the flag needs, and "
              f"for the rest of the round trip (dp-trip), which counts as one more DP where it ran.", ""]
    for name, (scores, flag) in results.items():
        task = TASKS[name]
        best = min(s.ci[0] for s in scores)
        tag = "sanity task" if task.sanity else ("headline task" if flag else "not a headline task"
                                                 if decidable(scores, task) else "headline not determined: "
                                                 "not every constant and DP ran")
        lines += [f"## {name} ({tag})", "", f"{task.description}; {task.duration_s} s a run, seeds "
                  f"{scores[0].seeds[0]}-{scores[0].seeds[-1]}.", "",
                  "| agent | kind | J mean | 95% interval | vs best |", "| --- | --- | ---: | ---: | ---: |"]
        for s in scores:
            m, lo, hi = s.ci
            lines.append(f"| {s.agent} | {s.kind} | {m:,.0f} | [{lo:,.0f}, {hi:,.0f}] | {100 * (m / best - 1):+.1f}% |")
        lines.append("")
        gap = paired_gap(scores, task)
        if gap is not None:
            (c, r), (m, lo, hi) = gap
            lines += [f"Best constant {c} against the best {'holding rule' if task.kind == 'holding' else 'DP'} {r}, "
                      f"paired by seed, (J_constant - J_ref) / |J_ref|: {m:+.1%} [{lo:+.1%}, {hi:+.1%}].", ""]
    return "\n".join(lines)


def _report_html(results: dict[str, tuple[list[Score], bool]], command: str) -> str:
    import html

    parts = []
    table: list[str] = []
    for line in _report_md(results, command).splitlines():
        if line.startswith("|"):
            if not line.startswith("| ---"):
                cells = [html.escape(c.strip()) for c in line.strip("|").split("|")]
                tag = "th" if not table else "td"
                table.append("<tr>" + "".join(f"<{tag}>{c}</{tag}>" for c in cells) + "</tr>")
            continue
        if table:
            parts.append("<table>\n" + "\n".join(table) + "\n</table>")
            table = []
        if line.startswith("## "):
            parts.append(f"<h2>{html.escape(line[3:])}</h2>")
        elif line.startswith("# "):
            parts.append(f"<h1>{html.escape(line[2:])}</h1>")
        elif line:
            parts.append(f"<p>{html.escape(line)}</p>")
    if table:
        parts.append("<table>\n" + "\n".join(table) + "\n</table>")
    return ("<!doctype html><html><head><meta charset='utf-8'><title>safestop RL benchmark</title>"
            "<style>td,th{padding:2px 8px;text-align:right}td:first-child{text-align:left}</style></head><body>\n"
            + "\n".join(parts) + "\n</body></html>\n")
