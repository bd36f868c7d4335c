"""RL tasks and their scores: every task builds, the reference agents run, the headline flag of every
headline task, and ``safestop rl benchmark``'s files and bad flags."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from safestop.envs.benchmark import benchmark, reference_agents, required_agents, run_task_agent
from safestop.envs.tasks import TASKS, get_task
from safestop.errors import FieldError

pytestmark = pytest.mark.usefixtures("quiet_space_bounds")  # the checkers' intended warnings (conftest)


# --- tasks and scores ------------------------------------------------------------------------------------
def test_every_task_builds_with_disjoint_training_and_held_out_seeds():
    assert {"bellaire", "bellaire-peak", "bellaire-4bus", "cairns-112", "corridor-35-holding"} <= set(TASKS)
    assert {n for n, t in TASKS.items() if t.headline} == {"bellaire-peak-headway", "cairns-112-headway",
                                                           "corridor-35-holding"}
    for task in TASKS.values():
        sc = task.scenario()
        assert sc.timetable.service_span_s >= 1 and task.duration_s >= 1
        assert not set(task.train_seeds) & set(task.eval_seeds) and len(task.eval_seeds) >= 3
    assert TASKS["bellaire"].sanity and not TASKS["bellaire-peak"].sanity
    with pytest.raises(FieldError, match="`tasks`: unknown task 'nosuch'"):
        get_task("nosuch")


def test_reference_agents_run_every_task_env_briefly():
    for name, task in TASKS.items():
        refs = reference_agents(task)
        kinds = {kind for kind, _ in refs.values()}
        assert {"random", "constant", "rule"} <= kinds and (task.kind == "holding" or "dp" in kinds)
        from safestop.envs.benchmark import make_task_env

        env = make_task_env(task, duration_s=400 if task.kind != "holding" else 1200)
        for label in ("random", next(iter(k for k, (kind, _) in refs.items() if kind == "constant"))):
            j = run_task_agent(env, refs[label][1](7), 7)
            assert np.isfinite(j) and j > 0, (name, label)
        if task.kind == "holding":  # no-control is counted a constant: it is the hold of 0 s, run for run
            assert run_task_agent(env, refs["no-control"][1](7), 7) == run_task_agent(env, refs["hold-0s"][1](7), 7)


def test_rl_benchmark_writes_scores_and_a_report_and_refuses_bad_flags(tmp_path, capsys):
    from safestop.cli.main import main

    out = tmp_path / "bench"
    main(["rl", "benchmark", "--tasks", "bellaire", "--runs", "2", "--agents", "constant-1,constant-2,baseline",
          "--out", str(out)])
    capsys.readouterr()  # the progress lines
    scores = pd.read_csv(out / "scores.csv")
    assert list(scores.columns) == ["task", "agent", "runs", "j_mean", "j_ci_low", "j_ci_high", "headline"]
    assert list(scores["agent"]) == ["constant-1", "constant-2", "baseline"] and (scores["runs"] == 2).all()
    assert not scores["headline"].any()  # bellaire is a sanity task
    assert (scores["j_ci_low"] <= scores["j_mean"]).all() and (scores["j_mean"] <= scores["j_ci_high"]).all()
    runs = pd.read_csv(out / "runs.csv")
    assert sorted(set(runs["seed"])) == list(TASKS["bellaire"].eval_seeds)[:2]
    assert "## bellaire (sanity task)" in (out / "report.md").read_text()
    assert "<table>" in (out / "report.html").read_text()
    for argv, flag in ((["--tasks", "nosuch"], "--tasks"), (["--runs", "1"], "--runs"),
                       (["--runs", "11", "--tasks", "bellaire"], "--runs"),
                       (["--tasks", "bellaire", "--agents", "nosuch"], "--agents"),
                       (["--tasks", "bellaire,corridor-35-holding", "--agents", "dp-5s,nosuch"], "--agents"),
                       (["--tasks", "bellaire", "--workers", "0"], "--workers")):
        with pytest.raises(SystemExit) as exc:
            main(["rl", "benchmark", *argv, "--out", str(tmp_path / "bad")])
        assert exc.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and flag in err[0], err
        assert not (tmp_path / "bad").exists()


def _headline_margin(name, runs=3):
    """The best constant's and the best reference's (DP or holding rule) mean J on the first ``runs`` held-out seeds."""
    task = TASKS[name]
    bar_kind = "rule" if task.kind == "holding" else "dp"
    (scores, flag), = benchmark([name], runs=runs, agents=required_agents(task), workers=2).values()
    best_constant = min(s.ci[0] for s in scores if s.kind == "constant")
    best_bar = min(s.ci[0] for s in scores if s.kind == bar_kind)
    return best_constant, best_bar, flag, {s.agent: s.ci[0] for s in scores}


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n, t in TASKS.items() if t.headline])
def test_the_headline_flag_holds_for_every_headline_task_on_3_seeds(name):
    """Every constant against the bounded DPs (dp-5s, dp-60s) or every holding rule, on the first 3 held-out seeds.

    The flag needs no more (a whole-trip DP that ran can only lower the best DP's J, widening the margin).

    Over the whole horizon only: in headway mode "always speed up" runs ahead of the timetable (a negative
    position term) and beats the DPs over the first 15 to 20 minutes; its cost comes later, when its bus
    has caught the one ahead and the stops behind it fill (docs/rl.md). So the default suite's fast case
    is the rule itself on given scores (below), not a shortened run.
    """
    assert not TASKS[name].sanity
    best_constant, best_bar, flag, means = _headline_margin(name)
    assert best_constant - best_bar >= 0.05 * abs(best_bar) and flag, means


def test_the_headline_rule_best_constant_at_least_5_percent_above_the_best_dp():
    from safestop.envs.benchmark import Score, headline

    def scores(task, drop=(), **means):
        """Every reference agent of the task at J 1000, but those given, with a spread of one either side."""
        return [Score(task.name, a, kind, (1, 2), (means.get(a.replace("-", "_"), 1000.0) - 1.0,
                                                   means.get(a.replace("-", "_"), 1000.0) + 1.0))
                for a, (kind, _) in reference_agents(task).items() if a not in drop]

    peak, holding, sanity = TASKS["bellaire-peak"], TASKS["corridor-35-holding"], TASKS["bellaire"]
    assert headline(scores(peak, constant_2=105.0, dp_5s=120.0, dp_60s=100.0), peak)
    assert not headline(scores(peak, constant_2=104.9, dp_5s=120.0, dp_60s=100.0), peak)  # the best DP counts
    assert not headline(scores(peak, drop=("dp-60s",), constant_2=110.0, dp_5s=100.0), peak)  # a bounded DP not run
    # the whole-trip DP counts as a DP where it ran: here it is the best, and the constant is not 5% above it
    assert not headline(scores(peak, constant_2=105.0, dp_60s=120.0, dp_trip=101.0), peak)
    assert headline(scores(peak, constant_2=105.0, dp_60s=120.0, dp_trip=100.0), peak)
    # and the flag does not need it (left out with --agents, the costliest agent)
    assert headline(scores(peak, drop=("dp-trip",), constant_2=105.0, dp_60s=100.0), peak)
    assert not headline(scores(sanity, constant_2=200.0, dp_5s=100.0, dp_60s=100.0), sanity)  # never a headline
    # a negative J (buses ahead of the timetable in headway mode): 5% of the DP's magnitude
    assert headline(scores(peak, constant_2=-95.0, dp_5s=-100.0), peak)
    assert not headline(scores(peak, constant_2=-96.0, dp_5s=-100.0), peak)
    assert not headline(scores(peak, constant_2=-110.0, dp_5s=-100.0), peak)  # the constant is the better
    assert headline(scores(holding, two_way=100.0, hold_0s=110.0), holding)  # the best rule stands in for a DP
    assert not headline(scores(holding, two_way=100.0, hold_30s=104.0), holding)
    # no-control is the constant hold of 0 s: a rule no better than it is no headline
    assert reference_agents(holding)["no-control"][0] == "constant"
    assert not headline(scores(holding, two_way=100.0, no_control=100.0), holding)


def test_the_report_gives_the_best_constants_gap_to_the_best_dp_paired_by_seed():
    from safestop.envs.benchmark import Score, _report_md, paired_gap

    peak = TASKS["bellaire-peak"]
    found = [Score(peak.name, "constant-1", "constant", (1, 2, 3), (500.0, 500.0, 500.0)),
             Score(peak.name, "constant-2", "constant", (1, 2, 3), (110.0, 120.0, 130.0)),
             Score(peak.name, "dp-5s", "dp", (1, 2, 3), (100.0, 100.0, 200.0)),
             Score(peak.name, "dp-60s", "dp", (1, 2, 3), (100.0, 100.0, 100.0))]
    (labels, (mean, low, high)) = paired_gap(found, peak)
    assert labels == ("constant-2", "dp-60s") and mean == pytest.approx(0.2) and low < 0.2 < high
    assert "constant-2 against the best DP dp-60s, paired by seed" in _report_md({peak.name: (found, True)}, "")
    assert paired_gap(found[:2], peak) is None  # no DP ran


def test_the_environments_and_the_benchmark_never_import_torch_or_stable_baselines3():
    import subprocess
    import sys

    code = ("import sys, safestop.envs, safestop.envs.benchmark, safestop.envs.holding, safestop.envs.wrappers, "
            "safestop.envs.render, safestop.envs.agents, safestop.cli.rl; "
            "print(','.join(m for m in ('torch', 'stable_baselines3', 'sb3_contrib') if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == ""


def test_the_whole_trip_dp_is_a_reference_dp_the_flag_does_not_need():
    peak, holding = TASKS["bellaire-peak"], TASKS["corridor-35-holding"]
    refs = reference_agents(peak)
    assert {label: kind for label, (kind, _) in refs.items() if kind == "dp"} == {
        "dp-5s": "dp", "dp-60s": "dp", "dp-trip": "dp"}
    assert set(required_agents(peak)) == {"constant-0", "constant-1", "constant-2", "dp-5s", "dp-60s"}
    assert set(required_agents(holding)) == {"hold-0s", "hold-30s", "hold-60s", "hold-120s", "no-control",
                                             "forward-headway", "two-way", "self-coordinating", "schedule-holding"}
    (scores, _), = benchmark(["bellaire"], runs=2, agents=["dp-trip", "constant-2"], duration_s=40).values()
    assert [(s.agent, s.kind) for s in scores] == [("constant-2", "constant"), ("dp-trip", "dp")]
    assert all(np.isfinite(s.j).all() for s in scores)


def test_the_scores_are_the_same_on_any_number_of_workers():
    """Every run resets its env on its seed, so how the runs are shared out does not change a score."""
    chosen = ["random", "constant-2", "dp-5s", "dp-trip", "two-way", "hold-30s"]
    one = benchmark(["bellaire", "corridor-35-holding"], runs=2, agents=chosen, duration_s=600, workers=1)
    two = benchmark(["bellaire", "corridor-35-holding"], runs=2, agents=chosen, duration_s=600, workers=2)
    assert one == two
    assert [s.agent for s in one["bellaire"][0]] == ["random", "constant-2", "dp-5s", "dp-trip"]
    assert [s.agent for s in one["corridor-35-holding"][0]] == ["random", "hold-30s", "two-way"]
    with pytest.raises(FieldError, match="`workers` must be a whole number of processes, 1 or more, got 0"):
        benchmark(["bellaire"], runs=2, workers=0)
