"""``safestop compare`` on the command line: the run with a progress bar, the summary table, the command's words.

The comparison itself is :func:`safestop.experiments.compare.run.compare`; this module is what
only the command line knows: its flags (the report records the command that regenerates it).
"""

from __future__ import annotations

import os
import shlex
from pathlib import Path

from safestop.experiments.compare.run import (
    CompareResult,
    _fmt,
    _ProgressBar,
    _row,
    compare,
    parse_policies,
    with_horizon,
)
from safestop.model.rules import MAX_HORIZON_S

__all__ = ["run_cli"]


def run_cli(scenario: str, policies: str, runs: int, out: Path, duration_s: int | None, workers: int | None,
            first_seed: int, timing: bool, run_figures: bool | str, backend: str = "builtin",
            traffic: str | None = None, *, horizon: int | str | None = None, overwrite: bool = False,
            warmup_s: int | None = None, arrivals: str | None = None) -> CompareResult:
    """Run ``safestop compare``: parse, run with a progress bar, write, print a summary."""
    from safestop.console import echo, print_table
    from safestop.model.builtin import load_scenario
    from safestop.model.limits import check_run_fits

    sc = load_scenario(scenario)
    specs = parse_policies(policies)
    if horizon is not None:
        specs = with_horizon(specs, horizon)
    check_run_fits(sc, duration_s if duration_s is not None else sc.timetable.service_span_s,
                   horizon if isinstance(horizon, int) else MAX_HORIZON_S,
                   runs_at_once=min(workers if workers is not None else (os.cpu_count() or 1), runs * len(specs)))
    words = ["safestop", "compare", "--scenario", scenario, "--policies", policies, "--runs", str(runs),
             "--out", str(out)]
    if duration_s is not None:
        words += ["--duration", str(duration_s)]
    if first_seed:
        words += ["--seed", str(first_seed)]
    if horizon is not None:
        words += ["--horizon", str(horizon)]
    if backend != "builtin":
        words += ["--backend", backend]
    if traffic is not None:
        words += ["--traffic", traffic]
    if warmup_s is not None:
        words += ["--warmup", str(warmup_s)]
    if arrivals is not None:
        words += ["--arrivals", arrivals]
    command = " ".join(shlex.quote(w) for w in words)
    bar = _ProgressBar(f"{len(specs)} policies x {runs} runs on {sc.name}")
    try:
        result = compare(sc, specs, runs=runs, first_seed=first_seed, duration_s=duration_s, workers=workers,
                         timing=timing, out=out, run_figures=run_figures, command=command, progress=bar,
                         backend=backend, traffic=traffic, overwrite=overwrite, warmup_s=warmup_s,
                         arrivals=arrivals, echo=echo)
    except KeyboardInterrupt:
        bar.close()
        from rich.console import Console

        from safestop.experiments.resume import resume_folder

        Console(stderr=True).print(f"safestop: interrupted; the finished runs are kept in {resume_folder(out)}: "
                                   "run the same command again to resume", highlight=False, soft_wrap=True)
        raise SystemExit(130) from None
    finally:
        bar.close()
    stats = result.statistics().set_index(["metric", "policy"])
    rows = []
    for spec in specs:
        cells = [spec.label]
        for key in ("passenger_seconds", "never_picked_up", "mean_wait_s", "headway_cv_mean", "on_time_pct"):
            m, lo, hi = _row(stats, key, spec.label)
            cells.append("" if m != m else (f"{_fmt(m)} (no CI)" if lo != lo else f"{_fmt(m)} ± {_fmt((hi - lo) / 2)}"))
        rows.append(cells)
    print_table(("policy", "passenger-seconds", "never picked up", "mean wait (s)", "headway cv", "on time (%)"), rows,
                title=f"{sc.name}: means ± 95% half-intervals over {runs} run(s)")
    echo(f"wrote {out}: report.html, report.md, tables/, figures/, runs/")
    return result
