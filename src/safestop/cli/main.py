"""The ``safestop`` command line.

Every user error (a bad file, value, key or flag) is one line on standard error and exit
status 2, with nothing written.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from safestop.cli.gtfs import gtfs_app
from safestop.cli.rl import rl_app
from safestop.cli.serve import replay_command, serve_command
from safestop.cli.sweep import sweep_app
from safestop.console import echo, print_table
from safestop.errors import ConfigError, FieldError, SafestopError
from safestop.model.builtin import load_scenario
from safestop.model.limits import MAX_DURATION_S
from safestop.model.rules import MAX_HORIZON_S

try:  # Typer 0.2x ships its own copy of Click; older releases use Click itself.
    import typer._click.core as click
    from typer._click import exceptions as _cx
except ImportError:  # pragma: no cover
    import click  # type: ignore[no-redef]  # the same module, under Click's own name
    from click import exceptions as _cx  # type: ignore[no-redef]  # likewise

if TYPE_CHECKING:
    from rich.progress import Progress

    from safestop.model.scenario import Scenario

__all__ = ["app", "main"]

MIN_RUNS, MAX_RUNS = 2, 1000  # runs a policy in compare and reproduce: a 95% interval needs two
FIGURES = ("first", "all", "none")

# rich_markup_mode=None: Click's plain help, which wraps and never cuts a default or a word
SETTINGS = {"help_option_names": ["-h", "--help"]}
app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False, rich_markup_mode=None,
                  context_settings=SETTINGS,
                  help="Bus rapid transit speed control for the safety of passengers waiting at stops.")
scenario_app = typer.Typer(no_args_is_help=True, rich_markup_mode=None, help="Show, export and validate scenarios.")
app.add_typer(scenario_app, name="scenario")
app.add_typer(gtfs_app, name="gtfs")
app.add_typer(sweep_app, name="sweep")
app.command("serve")(serve_command)
app.command("replay")(replay_command)
app.add_typer(rl_app, name="rl")


@scenario_app.command("list")
def scenario_list() -> None:
    """List the built-in scenarios."""
    from safestop.model.builtin import BUILTIN_SCENARIOS, builtin_scenario

    rows = []
    for name in BUILTIN_SCENARIOS:
        sc = builtin_scenario(name)
        rows.append((name, str(sc.timetable.buses), str(sc.n_stops), str(sc.round_trip_s), sc.description))
    print_table(("name", "buses", "stops", "round trip (s)", "description"), rows)


@scenario_app.command("show")
def scenario_show(scenario: Annotated[str, typer.Argument(help="built-in name or TOML file")]) -> None:
    """Summarise a scenario: route, timetable, demand."""
    from safestop.model.timetable import build_timetable

    sc = load_scenario(scenario)
    tt = build_timetable(sc)
    echo(f"{sc.name}: {sc.description}")
    echo(
        f"loop {sc.route.loop_length_m:g} m, zone +-{sc.route.zone_half_width_m:g} m, levels 0..{sc.speed.max_level:g} "
        f"step {sc.speed.level_step:g}, traffic factor {sc.traffic.factor_mps:g} m/s ({sc.traffic.distribution})"
    )
    echo(
        f"{sc.timetable.buses} bus(es), headway {sc.headway:g} s, round trip {sc.round_trip_s} s, "
        f"{tt.n_trips} trips in {sc.timetable.service_span_s} s; capacity {sc.boarding.capacity}, "
        f"boarding {_boarding(sc)}, mode {sc.operations.mode}"
    )
    rows = [(str(m), stop.name, f"{stop.position_m:g}", str(stop.dwell_s), str(tt.arrival_s[0, m]),
             str(tt.departure_s[0, m])) for m, stop in enumerate(sc.route.stops)]
    print_table(("stop", "name", "position (m)", "dwell (s)", "first arrival (s)", "first departure (s)"), rows)
    mean = sc.demand.batch_distribution(1.0).mean
    echo(f"demand: {sc.demand.kind}, mean {mean:.2f} passengers every {sc.demand.period_s} s a stop, "
               f"scale {sc.demand.scale:g}; weights a1={sc.cost.a1:g} a2={sc.cost.a2:g} a3={sc.cost.a3:g}")
    od = sc.alighting.od
    if od is not None:
        # each origin's destinations in percent, in trip order (the depot, the end of the trip, last)
        echo("alighting: origin-destination table, a rider's destination drawn as it boards")
        order = [*range(1, sc.n_stops), 0]
        print_table(("from \\ to", *(str(j) for j in order)),
                    [(str(i), *(f"{100 * row[j] / sum(row):.0f}%" for j in order)) for i, row in enumerate(od)])


def _boarding(sc: Any) -> str:
    """The boarding door in a few words: its rate, or the riders' boarding times."""
    bt = sc.boarding.board_time_s
    if bt is None:
        return f"{sc.boarding.board_rate_pps:g}/s"
    mean = sc.boarding.board_time_distribution().mean
    return f"{min(bt.values)}-{max(bt.values)} s a rider (mean {mean:.3g} s)"


@scenario_app.command("export")
def scenario_export(scenario: Annotated[str, typer.Argument(help="built-in name or TOML file")]) -> None:
    """Print a complete, commented TOML file of a scenario (redirect it to a file to edit)."""
    sys.stdout.write(load_scenario(scenario).to_toml())


@scenario_app.command("validate")
def scenario_validate(path: Annotated[str, typer.Argument(help="TOML file")]) -> None:
    """Check a scenario file; exit 0 if valid, 2 with the reason if not."""
    sc = load_scenario(path)
    echo(f"ok: {path} is a valid scenario ({sc.name}, {sc.n_stops} stops, {sc.timetable.buses} buses)")


# --- options every command that runs a policy spells the same ---------------------------------
Scenario_ = Annotated[str, typer.Option("--scenario", help="built-in name or TOML file")]
Seed = Annotated[int, typer.Option("--seed", min=0, help="first seed; runs use seed .. seed + runs - 1")]
Runs = Annotated[int, typer.Option("--runs", help=f"runs (seeds) per policy, {MIN_RUNS} to {MAX_RUNS} "
                                                  "(a 95% confidence interval needs two)")]
Duration = Annotated[int | None, typer.Option("--duration", min=1, max=MAX_DURATION_S,
                                              help="simulated seconds a run (default: the service span)")]
Horizon = Annotated[str | None, typer.Option("--horizon", help="look-ahead horizon of the look-ahead policies: "
                                                               f"seconds (1-{MAX_HORIZON_S}) or 'trip' "
                                                               "(default: the scenario's)")]
Workers = Annotated[int | None, typer.Option("--workers", min=1, help="worker processes (default: one per core)")]
Figures = Annotated[str, typer.Option("--figures", help="run folders with position.png and waiting.png: first "
                                                        "(the first seed's), all or none")]
Out = Annotated[Path, typer.Option("--out", help="output folder: new or empty, or an earlier output of this "
                                                 "command with --overwrite")]
Overwrite = Annotated[bool, typer.Option("--overwrite", help="replace an earlier output of this command in --out")]
Timing = Annotated[bool, typer.Option(help="record decision wall times (off: zeros, byte-identical output)")]
AllowIdle = Annotated[bool, typer.Option("--allow-idle", help="run a --duration past the last trip's end "
                                                              "(buses stand parked); refused otherwise")]
Backend = Annotated[str, typer.Option("--backend", help="plant: builtin or sumo (Eclipse SUMO co-simulation)")]
Traffic = Annotated[str | None, typer.Option("--traffic", help="sumo: background traffic none|light|medium|heavy|FILE")]
Warmup = Annotated[int | None, typer.Option("--warmup", min=0, max=MAX_DURATION_S,
                                            help="seconds the measures leave out (default: the scenario's "
                                                 "startup.warmup_s)")]
Arrivals = Annotated[str | None, typer.Option("--arrivals", help="from_start or after_virtual_bus (default: the "
                                                                 "scenario's startup.arrivals)")]


def _runs(value: int) -> int:
    """``--runs``, the same bound in every command: a confidence interval needs two runs."""
    if not MIN_RUNS <= value <= MAX_RUNS:
        raise ConfigError(f"must be from {MIN_RUNS} to {MAX_RUNS} (a 95% confidence interval needs two runs), "
                          f"got {value}", field="runs")
    return value


def _figures(value: str) -> str:
    if value not in FIGURES:
        raise ConfigError(f"must be one of {', '.join(FIGURES)}, got {value!r}", field="figures")
    return value


def _check_duration(scenario: Scenario, duration: int | None, allow_idle: bool) -> None:
    """Refuse (or with --allow-idle, warn about) a duration past the last trip's end."""
    from safestop.model.limits import check_service

    try:
        idle = check_service(scenario, duration, allow_idle=allow_idle)
    except ConfigError as exc:
        raise ConfigError(f"{exc.reason}; add --allow-idle to run it anyway", field=exc.field) from None
    if idle is not None:
        echo(f"safestop: warning: --duration {idle}", err=True)


@app.command()
def simulate(
    scenario: Scenario_ = "bellaire",
    policy: Annotated[str, typer.Option(help="policy: name[:key=value...], e.g. forward-headway:gain=0.4 "
                                        "(see `safestop policies`)")] = "baseline",
    seed: Annotated[int, typer.Option(min=0, help="seed of the run's random streams")] = 0,
    duration: Duration = None,
    horizon: Horizon = None,
    out: Out = Path("out/run"),
    overwrite: Overwrite = False,
    timing: Timing = True,
    figures: Figures = "first",
    backend: Backend = "builtin",
    traffic: Annotated[str, typer.Option(help="sumo: background traffic none|light|medium|heavy|FILE")] = "none",
    allow_idle: AllowIdle = False,
) -> None:
    """Run one policy on one scenario and write the run's folder."""
    from safestop.experiments.runner import RunSpec, run, validate
    from safestop.io import check_out
    from safestop.model.limits import check_run_fits, check_window
    from safestop.policies import parse_policy

    check_out(out, "simulate", overwrite=overwrite)
    draw = _figures(figures) != "none"  # one run: it is the first and all
    name, params = parse_policy(policy)  # the registry's check, field `policy`
    sc = load_scenario(scenario)
    check_window(sc, duration)  # as compare refuses it: a warm-up past the end leaves the measures nothing
    spec = RunSpec.of(sc, name, {**params, **_policy_params(name, params, horizon)}, seed=seed, duration_s=duration,
                      backend=backend, traffic=traffic, record_timing=timing, figures=draw)
    validate(spec)  # a FieldError, worded with the flag by main() through FLAGS
    pol = spec.make_policy()
    adapted = pol.adapt_scenario(sc)  # e.g. the holding strategies run in headway mode
    _check_duration(adapted, duration, allow_idle)
    check_run_fits(adapted, spec.duration, pol.horizon_s or 0)
    with _progress(spec.duration, f"{policy} on {sc.name}") as tick:
        output = run(spec, progress=None if tick is None else lambda done, _total: tick(done))
    output.write(out, overwrite=overwrite)
    from safestop.sim.measure_registry import headline

    echo(f"wrote {out}: {headline(output.result.summary)}")


@app.command()
def policies() -> None:
    """List the policies and each one's parameters: type, default, bounds and help."""
    from safestop.policies import POLICIES, policy_parameters

    rows = []
    for name, cls in POLICIES.items():
        doc = (cls.__doc__ or "").strip().splitlines()[0] if cls.__doc__ else ""
        rows.append((name, "", "", "", "", doc))
        for p in policy_parameters(name):
            default = "none" if p.default is None else str(p.default).lower() if isinstance(p.default, bool) \
                else str(p.default)
            rows.append(("", p.name, p.type, default, p.bounds, p.help))
    print_table(("policy", "parameter", "type", "default", "bounds", "description"), rows,
                title="Policies: write one as name[:key=value...] in every command")


@app.command()
def compare(
    scenario: Scenario_ = "bellaire-peak",
    policies: Annotated[str, typer.Option(help="comma-separated policies, each name[:key=value...], e.g. "
                                          "'baseline,forward-headway:gain=0.5:slack_s=30'")] = (
        "baseline,lookahead,no-control,forward-headway,two-way,self-coordinating,lookahead-headway"),
    runs: Runs = 10,
    out: Out = Path("out/compare"),
    overwrite: Overwrite = False,
    duration: Duration = None,
    workers: Workers = None,
    seed: Seed = 0,
    horizon: Horizon = None,
    timing: Timing = True,
    figures: Figures = "none",
    backend: Backend = "builtin",
    traffic: Traffic = None,
    allow_idle: AllowIdle = False,
    warmup: Warmup = None,
    arrivals: Arrivals = None,
) -> None:
    """Run several policies on the same seeds; write a report with 95% confidence intervals."""
    from safestop.io import check_out

    # the flags first: importing the experiment (numpy, pandas, matplotlib) takes seconds
    _runs(runs)
    check_out(out, "compare", overwrite=overwrite)
    draw = _figures(figures)
    look = None if horizon is None else parse_horizon(horizon)
    _check_duration(load_scenario(scenario), duration, allow_idle)
    from safestop.cli.compare import run_cli

    run_cli(scenario, policies, runs, out, duration, workers, seed, timing, draw, backend, traffic,
            horizon=look, overwrite=overwrite, warmup_s=warmup, arrivals=arrivals)


@app.command()
def reproduce(
    runs: Runs = 20,
    horizons: Annotated[str, typer.Option(help="look-ahead horizons in seconds: a range 4-9 or a list 4,5,9")] = "4-9",
    duration: Duration = None,
    workers: Workers = None,
    out: Out = Path("out/reproduce"),
    overwrite: Overwrite = False,
    scenario: Scenario_ = "bellaire",
    seed: Seed = 0,
    timing: Timing = True,
    figures: Figures = "first",
    sensitivity: Annotated[bool, typer.Option(help="add the fast-boarding and long-service check runs")] = True,
    backend: Backend = "builtin",
    traffic: Traffic = None,
    allow_idle: AllowIdle = False,
) -> None:
    """Reproduce the paper's experiment: every horizon and the baseline on common seeds, and its report."""
    from safestop.io import check_out

    # the flags first: importing the experiment (numpy, pandas, matplotlib) takes seconds
    _runs(runs)
    check_out(out, "reproduce", overwrite=overwrite)
    _figures(figures)
    from safestop.experiments.reproduce.run import ReproduceConfig, parse_horizons, plan_tasks, run_command
    from safestop.model.limits import check_run_fits

    config = ReproduceConfig(runs=runs, horizons=parse_horizons(horizons), duration_s=duration, workers=workers,
                             scenario=scenario, seed_base=seed, record_timing=timing, run_figures=_figures(figures),
                             sensitivity=sensitivity, backend=backend, traffic=traffic)
    sc = load_scenario(scenario)
    _check_duration(sc, duration, allow_idle)
    from safestop.model.limits import check_window

    check_window(sc, duration)
    span = duration if duration is not None else sc.timetable.service_span_s
    tasks = plan_tasks(config, sc, span)
    longest = max(tasks, key=lambda t: t.duration_s)
    # the runs held at once: one a worker, and never more workers than runs
    check_run_fits(longest.scenario, longest.duration_s, max(config.horizons),
                   runs_at_once=min(workers or os.cpu_count() or 1, len(tasks)))
    run_command(config, out, echo, overwrite=overwrite, command=_reproduce_command(config))


def _reproduce_command(config: Any) -> str:
    """The command that reproduces these results (the output folder left out), for the report."""
    hs = config.horizons
    span = f"{hs[0]}-{hs[-1]}" if hs == tuple(range(hs[0], hs[-1] + 1)) else ",".join(map(str, hs))
    parts = ["safestop reproduce", f"--scenario {config.scenario}", f"--runs {config.runs}", f"--horizons {span}",
             f"--seed {config.seed_base}"]
    if config.duration_s is not None:
        parts.append(f"--duration {config.duration_s}")
    if config.run_figures != "first":
        parts.append(f"--figures {config.run_figures}")
    off = (("--no-timing", config.record_timing), ("--no-sensitivity", config.sensitivity))
    parts += [flag for flag, on in off if not on]
    return " ".join(parts)


def parse_horizon(text: str) -> int | str:
    """``--horizon``: seconds from 1 to MAX_HORIZON_S, or ``trip``; a bad value is an error of field ``horizon_s``."""
    if text == "trip":
        return "trip"
    try:
        value = int(text)
    except ValueError:
        raise ConfigError(f"must be a number of seconds from 1 to {MAX_HORIZON_S} or 'trip', got {text!r}",
                          field="horizon_s") from None
    if not 1 <= value <= MAX_HORIZON_S:
        raise ConfigError(f"must be from 1 to {MAX_HORIZON_S} s or 'trip', got {value}", field="horizon_s")
    return value


def _policy_params(policy: str, params: dict[str, object], horizon: str | None) -> dict[str, object]:
    """``--horizon`` as the policy's ``horizon_s`` (checked by the registry, as every command checks it)."""
    if horizon is None:
        return {}
    value = parse_horizon(horizon)
    from safestop.policies import check_policy, has_param

    if not has_param(policy, "horizon_s"):
        raise ConfigError(f": policy {policy!r} has no look-ahead horizon (use it with lookahead)", field="horizon_s")
    if "horizon_s" in params:
        raise ConfigError(f": the policy sets horizon_s={params['horizon_s']} already", field="horizon_s")
    try:  # the policy's own bound, the one every command applies
        check_policy(policy, {"horizon_s": value})
    except FieldError as exc:
        raise ConfigError(exc.reason, field="horizon_s") from None
    return {"horizon_s": value}


class _progress:
    """A Rich progress bar on a terminal for long runs; silent otherwise."""

    def __init__(self, total: int, label: str) -> None:
        self.total, self.label = total, label
        self.bar: Progress | None = None

    def __enter__(self) -> Callable[[int], None] | None:
        if not sys.stderr.isatty() or self.total < 2000:
            return None
        from rich.console import Console
        from rich.markup import escape
        from rich.progress import Progress

        bar = self.bar = Progress(console=Console(stderr=True), transient=True)
        bar.start()
        task = bar.add_task(escape(self.label), total=self.total)  # a scenario's name is text, not markup
        return lambda done: bar.update(task, completed=done)

    def __exit__(self, *exc: object) -> None:
        if self.bar is not None:
            self.bar.stop()


# The library names a setting by its field; the command line by its flag (the same flag everywhere).
FLAGS = {
    "out": "--out", "overwrite": "--overwrite", "seed": "--seed", "runs": "--runs", "duration_s": "--duration",
    "workers": "--workers", "horizon_s": "--horizon", "horizons": "--horizons", "policy": "--policy",
    "policies": "--policies", "backend": "--backend", "traffic": "--traffic", "figures": "--figures",
    "scheduler": "--scheduler", "scenario": "--scenario", "warmup_s": "--warmup", "arrivals": "--arrivals",
    "agent": "--agent", "background": "--background", "label": "--label", "algo": "--algo",
    "baselines": "--baselines", "allow_idle": "--allow-idle", "retry_failed": "--retry-failed",
    "loop_distance_m": "--loop-distance", "bus": "--bus",  # gtfs, rl evaluate
    "tasks": "--tasks", "agents": "--agents",  # rl benchmark
}


def _version(value: bool) -> None:
    if not value:
        return
    from importlib.metadata import PackageNotFoundError, version

    try:
        ours = version("safestop")
    except PackageNotFoundError:  # pragma: no cover - a source tree without metadata
        ours = "unknown"
    echo(f"safestop {ours}")
    raise typer.Exit(0)


@app.callback()
def _root(
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True, expose_value=False,
                                          help="Print the version and exit.")] = False,
) -> None:
    """Bus rapid transit speed control for the safety of passengers waiting at stops."""


def _no_hyphen_breaks() -> None:
    """Make Click's help wrap at spaces only.

    Click's wrapper (textwrap's default) also breaks at hyphens and inside long words, which cuts
    policy names and defaults in two ("forward-" / "headway"), and a reader copying them gets a
    wrong name.
    """
    try:
        from typer._click import _textwrap
    except ImportError:  # pragma: no cover - Click itself
        from click import _textwrap  # type: ignore[no-redef]  # the same module, under Click's own name
    if getattr(_textwrap.TextWrapper, "safestop", False):
        return

    class _Wrapper(_textwrap.TextWrapper):
        safestop = True

        def __init__(self, *args: Any, **kwargs: Any) -> None:
            kwargs.setdefault("break_on_hyphens", False)
            super().__init__(*args, **kwargs)

        def _handle_long_word(self, reversed_chunks: list[str], cur_line: list[str], cur_len: int,
                              width: int) -> None:
            # Click's version cuts a word longer than the line; put it on a line of its own, whole
            if not cur_line:
                cur_line.append(reversed_chunks.pop())

    _textwrap.TextWrapper = _Wrapper  # type: ignore[misc]  # replacing Click's class is the point


def command() -> click.Command:
    """The Click command of the app, with the app's ``--version`` on every command and group."""
    _no_hyphen_breaks()
    root = typer.main.get_command(app)
    version = next(p for p in root.params if p.name == "version")
    stack: list[click.Command] = [root]
    while stack:
        cmd = stack.pop()
        if all(p.name != "version" for p in cmd.params):
            # the same option object: its callback prints and exits before the command runs
            cmd.params.append(version)
        stack.extend(getattr(cmd, "commands", {}).values())
    return root


def main(argv: list[str] | None = None) -> None:
    """Entry point: run the app, turning every user error into one line and exit status 2."""
    try:
        # Outside standalone mode Click returns a command's exit code instead of exiting.
        code = command().main(args=argv, standalone_mode=False, prog_name="safestop")
    except typer.Exit as exc:
        raise SystemExit(exc.exit_code) from None
    except _cx.NoArgsIsHelpError:
        raise SystemExit(2) from None  # the help was printed already
    except _cx.UsageError as exc:
        print(f"safestop: {' '.join(exc.format_message().split())}", file=sys.stderr)
        raise SystemExit(2) from None
    except _cx.ClickException as exc:
        print(f"safestop: {' '.join(exc.format_message().split())}", file=sys.stderr)
        raise SystemExit(2) from None
    except (typer.Abort, KeyboardInterrupt):
        print("safestop: aborted", file=sys.stderr)
        raise SystemExit(130) from None
    except SafestopError as exc:
        print(f"safestop: {exc.worded(FLAGS)}", file=sys.stderr)
        raise SystemExit(2) from None
    if code == 130:  # Typer turns a Ctrl-C into exit code 130, silently
        print("safestop: interrupted", file=sys.stderr)
    if isinstance(code, int) and code:
        raise SystemExit(code)


if __name__ == "__main__":
    main()
