"""RL tasks and their scores: every task builds, the reference agents run, the headline flag of every
headline task, and ``safestop rl benchmark``'s files and bad flags."""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
import pytest

from safestop.envs.benchmark import benchmark, reference_agents, run_task_agent
from safestop.envs.tasks import TASKS, get_task
from safestop.errors import FieldError


@pytest.fixture(autouse=True)
def _quiet_space_bounds():
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*infinity.*")
        warnings.filterwarnings("ignore", message=".*different from the unwrapped version.*")
        warnings.filterwarnings("ignore", message=".*symmetric and normalized space.*")  # a hold is in seconds
        yield


# --- tasks and scores ------------------------------------------------------------------------------------
def test_every_task_builds_with_disjoint_training_and_held_out_seeds():
    assert {"bellaire", "bellaire-peak", "bellaire-4bus", "cairns-112", "corridor-35-holding"} <= set(TASKS)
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
                       (["--tasks", "bellaire", "--agents", "nosuch"], "--agents")):
        with pytest.raises(SystemExit) as exc:
            main(["rl", "benchmark", *argv, "--out", str(tmp_path / "bad")])
        assert exc.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and flag in err[0], err
        assert not (tmp_path / "bad").exists()


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n, t in TASKS.items() if not t.sanity])
def test_the_headline_flag_holds_for_every_headline_task_on_3_seeds(name):
    (scores, flag), = benchmark([name], runs=3).values()
    assert flag, {s.agent: s.ci[0] for s in scores}


def test_the_headline_rule_best_constant_at_least_5_percent_above_the_best_dp():
    from safestop.envs.benchmark import Score, headline

    def scores(task, **means):
        kinds = {"constant-0": "constant", "constant-2": "constant", "dp-5s": "dp", "dp-trip": "dp",
                 "no-control": "rule", "two-way": "rule", "hold-0s": "constant"}
        return [Score(task, a, kinds[a], (1, 2), (m - 1.0, m + 1.0)) for a, m in means.items()]

    peak, holding, sanity = TASKS["bellaire-peak"], TASKS["corridor-35-holding"], TASKS["bellaire"]
    assert headline(scores("bellaire-peak", **{"constant-0": 200.0, "constant-2": 105.0, "dp-5s": 120.0,
                                               "dp-trip": 100.0}), peak)
    assert not headline(scores("bellaire-peak", **{"constant-0": 200.0, "constant-2": 104.9, "dp-5s": 120.0,
                                                   "dp-trip": 100.0}), peak)  # the best DP, not the 5-s one
    assert not headline(scores("bellaire", **{"constant-2": 200.0, "dp-5s": 100.0}), sanity)  # never a headline
    assert headline(scores("corridor-35-holding", **{"hold-0s": 110.0, "no-control": 110.0, "two-way": 100.0}),
                    holding)  # the best holding rule stands in for the DP
