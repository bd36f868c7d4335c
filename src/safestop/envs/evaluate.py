"""``safestop rl evaluate``: an agent and reference policies on the same paired seeds, in ``compare``'s tables.

The reference policies (``baselines``, by default the timetable follower and the look-ahead DP) run
as ``safestop compare`` runs them; the agent runs on :class:`~safestop.envs.BusSpeedEnv` on the same
seeds, so every policy sees the same passengers (common random numbers). The report, its tables
(``summary``, ``reductions`` against the first policy, paired by seed), ``compare.json`` and every
run's folder are written as ``compare`` writes them.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path

from safestop.envs.agents import Agent, PolicyAgent, load_agent, run_episode
from safestop.envs.bus_env import BusSpeedEnv
from safestop.errors import ConfigError, FieldError, SafestopError
from safestop.experiments.compare.run import (
    MAX_RUNS,
    CompareResult,
    PolicySpec,
    RunRecord,
    _check,
    _draws,
    _run_spec,
    parse_policies,
    run_one_into,
    write_report,
)
from safestop.io import atomic_dir
from safestop.model.builtin import load_scenario
from safestop.model.scenario import Scenario
from safestop.policies import make_policy
from safestop.sim.results import RunResult
from safestop.sim.service_measures import headway_table

MIN_RUNS = 2  # a 95% confidence interval needs two runs, as compare and reproduce say

__all__ = ["agent_label", "evaluate", "mean_cost_j"]


def agent_label(spec: str) -> str:
    """A short label for an agent spec: the model file's stem, the function's name, or the policy as written."""
    if spec.startswith("policy:"):
        return spec.removeprefix("policy:")
    if spec.endswith(".zip"):
        return Path(spec).stem
    return spec.rpartition(":")[2] or spec


def mean_cost_j(result: CompareResult, label: str) -> float:
    """Mean over the runs of a policy's total cost J (minus the return an agent maximises)."""
    runs = result.runs(label)
    return sum(float(r.summary["totals"]["cost_J"]) for r in runs) / len(runs)


def _record(label: str, result: RunResult, detail: bool) -> RunRecord:
    """What the report needs of one run (as ``compare`` keeps it)."""
    pax = result.tables["passengers"]
    end = result.duration_s
    waits = (pax["board_s"].fillna(end).astype("int64") - pax["arrival_s"]).to_numpy(float)
    traj = result.tables["trajectory"][["t_s", "bus", "loop_position_m"]].copy() if detail else None
    return RunRecord(label, result.seed, result.summary, waits, headway_table(result.tables["departures"]), traj)


def evaluate(
    scenario: Scenario | str,
    agent: str | Agent,
    *,
    label: str | None = None,
    algo: str = "ppo",
    baselines: str = "baseline,lookahead",
    runs: int = 10,
    first_seed: int = 0,
    duration_s: int | None = None,
    backend: str = "builtin",
    traffic: str | None = None,
    bus: int = 0,
    background: str = "baseline",
    timing: bool = True,
    out: Path | None = None,
    figures: str = "none",
    overwrite: bool = False,
    command: str = "",
    progress: Callable[[int, int], None] | None = None,
) -> CompareResult:
    """Run ``agent`` (a spec for :func:`load_agent`, or an agent) and ``baselines`` on ``runs`` paired seeds."""
    if isinstance(runs, bool) or not isinstance(runs, int) or not MIN_RUNS <= runs <= MAX_RUNS:
        raise ConfigError(f"must be {MIN_RUNS} to {MAX_RUNS} runs (a 95% confidence interval needs two), got {runs!r}",
                          field="runs")
    if isinstance(first_seed, bool) or not isinstance(first_seed, int) or first_seed < 0:
        raise ConfigError(f"must be a non-negative integer, got {first_seed!r}", field="seed")
    if figures not in ("first", "all", "none"):
        raise ConfigError(f"must be first, all or none, got {figures!r}", field="figures")
    sc = load_scenario(scenario) if isinstance(scenario, str) else scenario
    try:
        specs = parse_policies(baselines) if baselines.strip() else []
    except SafestopError as exc:
        raise FieldError("baselines", exc.reason if exc.reason[:1] == ":" else f": {exc.reason}") from None
    if isinstance(background, str):
        try:
            make_policy(background)
        except SafestopError as exc:
            raise FieldError("background", exc.reason if exc.reason[:1] == ":" else f": {exc.reason}") from None
    seeds = list(range(first_seed, first_seed + runs))
    # the references through compare's run recipe: every run validated before any starts
    modes: dict[str, str] = _check(specs, sc, seeds, duration_s, timing, backend, traffic)
    if isinstance(agent, str):
        name = label or agent_label(agent)
        probe = BusSpeedEnv(sc, bus=bus, duration_s=duration_s, background=background)
        agent = load_agent(agent, probe.observation_space, algo=algo)
        probe.close()
    else:
        name = label or str(getattr(agent, "__name__", None) or type(agent).__name__)
    if name in modes:
        raise FieldError("label", f": the agent's label {name!r} is also a baseline's; give the agent another label")
    # A safestop policy runs on the scenario it declares (its operating mode), as compare runs it.
    agent_sc = agent.policy.adapt_scenario(sc) if isinstance(agent, PolicyAgent) else sc
    modes[name] = agent_sc.operations.mode
    env = BusSpeedEnv(agent_sc, bus=bus, backend=backend, traffic=traffic, duration_s=duration_s,
                      background=background, record_timing=timing, plant_info=True)
    slug = re.sub(r"[^A-Za-z0-9.=_-]+", "_", name.replace(":", "_"))
    total = (len(specs) + 1) * len(seeds)

    def run_all(folder: Path | None) -> CompareResult:
        records: list[RunRecord] = []
        # The references first: on SUMO only one plant may run at a time, and the env's plant restarts per episode.
        for spec in specs:
            for seed in seeds:
                where = None if folder is None else folder / "runs" / spec.slug / f"seed-{seed}"
                draw = _draws(figures, seed == seeds[0])
                records.append(run_one_into(_run_spec(sc, spec, seed, duration_s, timing, draw, backend, traffic),
                                            spec.label, where, seed == seeds[0]))
                if progress is not None:
                    progress(len(records), total)
        from safestop.plants.backends import export_into

        for seed in seeds:
            result = run_episode(env, agent, seed)
            if folder is not None:
                path = folder / "runs" / slug / f"seed-{seed}"
                path.mkdir(parents=True, exist_ok=True)
                result.write_into(path, figures=_draws(figures, seed == seeds[0]))
                export_into(env.plant, path)
            records.append(_record(name, result, seed == seeds[0]))
            if progress is not None:
                progress(len(records), total)
        env.close()
        agent_spec = PolicySpec(name, str(result.summary["policy"].get("name", name)), {})
        return CompareResult(sc, [*specs, agent_spec], seeds, records, modes)

    if out is None:
        return run_all(None)
    with atomic_dir(out, "rl evaluate", overwrite=overwrite) as tmp:
        result = run_all(tmp)
        write_report(result, tmp, command=command, duration_s=duration_s)
    return result

