"""``safestop rl``: the reinforcement-learning commands (the environments need the ``rl`` extra).

This module imports nothing of Gymnasium until a command runs, so the command line works without
the extra installed and starts as fast as before.
"""

from __future__ import annotations

import os
import shlex
from pathlib import Path
from typing import Annotated

import typer

__all__ = ["rl_app"]

rl_app = typer.Typer(no_args_is_help=True, help="Reinforcement-learning environments: evaluate agents against the DP.")


@rl_app.command("evaluate")
def evaluate_command(
    agent: Annotated[str, typer.Option(help="module:function (called as f(obs, info) -> action), a saved "
                                       "Stable-Baselines3 model .zip, or policy:NAME[:key=value...]")],
    scenario: Annotated[str, typer.Option(help="built-in name or TOML file (GTFS imports included)")] = "bellaire",
    algo: Annotated[str, typer.Option(help="algorithm of a saved model: ppo, dqn or a2c")] = "ppo",
    label: Annotated[str | None, typer.Option(help="the agent's name in the tables (default: from --agent)")] = None,
    baselines: Annotated[str, typer.Option(help="reference policies, as compare's --policies; the first is "
                                           "the reference of the reductions")] = "baseline,lookahead",
    runs: Annotated[int, typer.Option(help="paired seeds per policy, 2 to 1000 (a 95% confidence interval "
                                      "needs two)")] = 10,
    seed: Annotated[int, typer.Option(min=0, help="first seed; runs use seed .. seed + runs - 1")] = 0,
    duration: Annotated[int | None, typer.Option(min=1, help="simulated seconds (default: service span)")] = None,
    bus: Annotated[int, typer.Option(min=0, help="the bus the agent drives")] = 0,
    background: Annotated[str, typer.Option(help="policy of the other buses")] = "baseline",
    out: Annotated[Path, typer.Option(help="output folder: new or empty, or an earlier output of this command "
                                      "with --overwrite")] = Path("out/rl-evaluate"),
    overwrite: Annotated[bool, typer.Option("--overwrite",
                                            help="replace an earlier output of this command in --out")] = False,
    timing: Annotated[bool, typer.Option(help="record decision wall times (off: byte-identical output)")] = True,
    figures: Annotated[str, typer.Option("--figures", help="run folders with position.png and waiting.png: first "
                                         "(the first seed's), all or none")] = "none",
    backend: Annotated[str, typer.Option(help="plant: builtin or sumo")] = "builtin",
    traffic: Annotated[str | None, typer.Option(help="sumo: background traffic none|light|medium|heavy|FILE")] = None,
) -> None:
    """Run an agent and reference policies on the same seeds; write compare's report and tables."""
    from rich.console import Console

    from safestop.errors import ConfigError, FieldError
    from safestop.experiments.compare.run import _ProgressBar

    try:
        from safestop.envs.evaluate import evaluate
    except ImportError as exc:
        raise ConfigError(f"safestop rl needs the rl extra (pip install safestop[rl]): {exc}") from None
    _check_policies(agent, background, baselines)
    words = ["safestop", "rl", "evaluate", "--agent", agent, "--scenario", scenario, "--baselines", baselines,
             "--runs", str(runs), "--seed", str(seed), "--out", str(out)]
    for flag, value, default in (("--algo", algo, "ppo"), ("--label", label, None), ("--duration", duration, None),
                                 ("--bus", bus, 0), ("--background", background, "baseline"),
                                 ("--backend", backend, "builtin"), ("--traffic", traffic, None)):
        if value != default:
            words += [flag, str(value)]
    if not timing:
        words.append("--no-timing")
    if figures != "none":
        words += ["--figures", figures]
    command = " ".join(shlex.quote(w) for w in words)
    bar = _ProgressBar(f"agent and {baselines or 'no baselines'} x {runs} runs")
    try:
        result = evaluate(scenario, agent, label=label, algo=algo, baselines=baselines, runs=runs, first_seed=seed,
                          duration_s=duration, backend=backend, traffic=traffic, bus=bus, background=background,
                          timing=timing, out=out, figures=figures, overwrite=overwrite, command=command,
                          progress=bar)
    except FieldError as exc:  # the references are checked by compare's recipe, which calls them `policies`
        raise exc.at("baselines") if exc.field == "policies" else exc from None
    finally:
        bar.close()
    from safestop.envs.evaluate import mean_cost_j

    console = Console()
    stats = result.statistics().set_index(["metric", "policy"])
    for spec in result.specs:
        mean = stats.loc[("passenger_seconds", spec.label), "mean"]
        cost = mean_cost_j(result, spec.label)
        console.print(f"{spec.label:24s} passenger-seconds waited {mean:,.0f}, cost J {cost:,.0f} (means of {runs})")
    console.print(f"wrote {out}: report.html, report.md, tables/, figures/, runs/")


def _check_policies(agent: str, background: str, baselines: str) -> None:
    """Check every policy the command is given by the registry, each error on the option that gave it."""
    from safestop.errors import FieldError
    from safestop.experiments.compare.run import parse_policies
    from safestop.policies import parse_policy

    given = [("background", background)]
    if agent.startswith("policy:"):
        given.insert(0, ("agent", agent.removeprefix("policy:")))
    for field, text in given:
        try:
            parse_policy(text)
        except FieldError as exc:
            raise exc.at(field) from None
    if baselines.strip():
        try:
            parse_policies(baselines)
        except FieldError as exc:
            raise exc.at("baselines") from None


@rl_app.command("benchmark")
def benchmark_command(
    out: Annotated[Path, typer.Option(help="output folder: new or empty, or an earlier output of this command "
                                      "with --overwrite")] = Path("out/rl-benchmark"),
    tasks: Annotated[str | None, typer.Option(help="tasks, comma-separated (default: every task)")] = None,
    runs: Annotated[int | None, typer.Option(help="held-out seeds per agent, 2 to the task's 10 "
                                             "(default: all)")] = None,
    agents: Annotated[str | None, typer.Option(help="reference agents, comma-separated (default: all)")] = None,
    workers: Annotated[int | None, typer.Option("--workers", min=1,
                                                help="worker processes (default: one per core)")] = None,
    overwrite: Annotated[bool, typer.Option("--overwrite",
                                            help="replace an earlier output of this command in --out")] = False,
) -> None:
    """Score the reference agents (random, constants, baseline, DPs, holding rules) on the tasks' held-out seeds."""
    from rich.console import Console

    from safestop.errors import ConfigError
    from safestop.experiments.compare.run import _ProgressBar

    try:
        from safestop.envs.benchmark import benchmark, write_scores
        from safestop.envs.tasks import get_task
    except ImportError as exc:
        raise ConfigError(f"safestop rl needs the rl extra (pip install safestop[rl]): {exc}") from None
    from safestop.io import atomic_dir

    names = [t.strip() for t in tasks.split(",") if t.strip()] if tasks else None
    chosen = [a.strip() for a in agents.split(",") if a.strip()] if agents else None
    words = ["safestop", "rl", "benchmark", "--out", str(out)]
    for flag, value in (("--tasks", tasks), ("--runs", runs), ("--agents", agents)):
        if value is not None:
            words += [flag, str(value)]
    # every flag is checked before anything runs; main() words a field's error with its flag
    for name in names or []:
        get_task(name)  # an unknown task is refused before anything runs
    if runs is not None and runs < 2:
        raise ConfigError(f"must be at least 2 (a 95% confidence interval needs two), got {runs}", field="runs")

    bar = _ProgressBar("rl benchmark")
    with atomic_dir(out, "rl benchmark", overwrite=overwrite) as tmp:
        try:  # benchmark() never starts more workers than cores
            results = benchmark(names, runs=runs, agents=chosen, workers=workers or os.cpu_count() or 1,
                                progress=bar)
        finally:
            bar.close()
        write_scores(results, tmp, command=" ".join(shlex.quote(w) for w in words))
    shown = Console()
    for name, (scores, is_headline) in results.items():
        best = min(scores, key=lambda s: s.ci[0])
        shown.print(f"{name:22s} headline {str(is_headline).lower():5s} best {best.agent} (J {best.ci[0]:,.0f})")
    shown.print(f"wrote {out}: scores.csv, runs.csv, report.md, report.html")
