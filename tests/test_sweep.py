"""Sweeps: sweep files, expansion into keyed runs, the result store, Dask execution, kill and resume, the report."""

from __future__ import annotations

import json
import os
import random
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import psutil
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from safestop.cli.main import main
from safestop.cli.sweep import load_plan
from safestop.errors import ConfigError
from safestop.experiments.sweep.execute import RunTask, execute_run, run_sweep
from safestop.experiments.sweep.plan import plan_sweep
from safestop.experiments.sweep.report import paired_reductions, runs_table, write_report
from safestop.experiments.sweep.spec import SweepFile, run_key
from safestop.experiments.sweep.store import ResultStore
from safestop.policies import POLICIES, PolicyParams, TimetablePolicy, param, register_policy
from safestop.stats import mean_ci

SMALL = """
name = "small"
description = "A tiny sweep for the tests."
scenario = "bellaire"
duration_s = {duration}
record_timing = false
policies = ["baseline"]
seeds = {{ start = 0, count = {seeds} }}

[set]
"traffic.distribution" = "lognormal"

[[grid]]
"cost.a1" = {{ times = [0.5, 2.0] }}
"demand.scale" = [0.5, 1.0]

[[grid]]
"traffic.cv" = [0.0, 0.2]

[[random]]
samples = 2
seed = 7
params = {{ "traffic.cv" = {{ uniform = [0.05, 0.3] }}, "demand.scale" = {{ loguniform = [0.5, 2.0] }} }}
"""


def write_sweep(folder: Path, text: str, name: str = "sweep.toml") -> Path:
    path = folder / name
    path.write_text(text, encoding="utf-8")
    return path


def small_sweep(folder: Path, duration: int = 300, seeds: int = 2) -> Path:
    return write_sweep(folder, SMALL.format(duration=duration, seeds=seeds))


def run_files(out: Path) -> dict[str, dict[str, bytes]]:
    """Every finished run's files (run.json left out: it records where and how long a run ran)."""
    runs = {}
    for folder in sorted((out / "runs").iterdir()):
        runs[folder.name] = {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.name != "run.json"}
    return runs


def cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    try:
        main(argv)
        code = 0
    except SystemExit as exc:
        code = int(exc.code or 0)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


# --- sweep files and their expansion -------------------------------------------------------------

def test_small_sweep_expands_into_keyed_runs(tmp_path: Path) -> None:
    plan = load_plan(small_sweep(tmp_path))
    # grid[0]: 4 points, grid[1]: 2, random[0]: 2 -> 8 points x 1 policy x 2 seeds
    assert len(plan.slots) == 16
    assert plan.swept == ["cost.a1", "demand.scale", "traffic.cv"]
    assert plan.random_params == []  # every random parameter is also on a grid
    keys = [r.key for r in plan.runs]
    assert len(keys) == len(set(keys))
    assert len(plan.runs) == 16  # grid[0] never has the base a1, so no point is shared
    first = plan.slots[0]
    base_a1 = plan.base.cost.a1
    assert first.point == {"cost.a1": 0.5 * base_a1, "demand.scale": 0.5, "traffic.cv": plan.base.traffic.cv}
    assert first.scenario["cost"]["a1"] == 0.5 * base_a1
    assert first.scenario["traffic"]["distribution"] == "lognormal"
    assert plan.varied_in("grid[0]") == ["cost.a1", "demand.scale"]
    assert plan.varied_in("grid[1]") == ["traffic.cv"]


def test_a_point_shared_by_two_blocks_is_one_run(tmp_path: Path) -> None:
    text = """
name = "oat"
policies = ["baseline"]
seeds = [3, 1]
duration_s = 60
[[grid]]
"cost.a1" = { times = [0.5, 1] }
[[grid]]
"demand.scale" = [1, 2]
"""
    plan = load_plan(write_sweep(tmp_path, text))
    assert plan.base.demand.scale == 1
    assert len(plan.slots) == 8
    assert len(plan.runs) == 6  # a1 times 1 and scale 1 are both the base point
    assert plan.n_points == 3
    assert [r.seed for r in plan.slots[:2]] == [3, 1]


def test_key_hashes_the_resolved_run() -> None:
    plan = plan_sweep(SweepFile.model_validate({"name": "k", "policies": ["baseline"], "seeds": [0],
                                                "grid": {"cost.a1": [1, 1.0, 2]}, "duration_s": 60}))
    one, one_float, two = plan.slots
    assert one.key == one_float.key  # 1 and 1.0 resolve to the same scenario
    assert one.key != two.key
    assert len(plan.runs) == 2
    dump = one.scenario
    assert run_key(dump, "baseline", {}, 0, 60, True) == one.key
    assert run_key(dump, "baseline", {}, 1, 60, True) != one.key
    assert run_key(dump, "baseline", {}, 0, 61, True) != one.key
    assert run_key(dump, "baseline", {}, 0, 60, False) != one.key


def test_random_samples_follow_their_seed() -> None:
    def points(seed: int) -> list[dict[str, Any]]:
        sweep = SweepFile.model_validate({
            "name": "r", "policies": ["baseline"], "seeds": [0], "duration_s": 60,
            "random": {"samples": 5, "seed": seed, "params": {
                "demand.scale": {"uniform": [0.5, 1.5]}, "timetable.buses": {"integers": [1, 3]},
                "traffic.distribution": {"choice": ["fixed", "lognormal"]}}},
        })
        return [r.point for r in plan_sweep(sweep).slots]

    assert points(1) == points(1)
    assert points(1) != points(2)
    for point in points(1):
        assert 0.5 <= point["demand.scale"] <= 1.5
        assert point["timetable.buses"] in (1, 2, 3)
        assert point["traffic.distribution"] in ("fixed", "lognormal")


def test_policy_parameters_apply_to_their_policy_only(tmp_path: Path) -> None:
    class Tunable(TimetablePolicy):
        """Test policy: the baseline with a dummy parameter."""

        name = "tunable"

        @dataclass(frozen=True)
        class Params(PolicyParams):
            gain: float = param(1.0, "a dummy gain", low=0.0, low_open=True)

    register_policy(Tunable)
    try:
        text = """
name = "p"
policies = ["baseline", { name = "tunable", params = { gain = 2.0 } }]
seeds = [0]
duration_s = 60
[grid]
"policy.tunable.gain" = [1.0, 3.0]
"""
        plan = load_plan(write_sweep(tmp_path, text))
        assert len(plan.slots) == 4
        assert len(plan.runs) == 3  # the baseline does not take the parameter: one run
        tunable = [r for r in plan.slots if r.policy == "tunable"]
        assert [r.params for r in tunable] == [{"gain": 1.0}, {"gain": 3.0}]
        assert {r.point["policy.tunable.gain"] for r in plan.slots if r.policy == "baseline"} == {None}
        bad = write_sweep(tmp_path, text.replace("[1.0, 3.0]", "[1.0, -1.0]"), "bad.toml")
        with pytest.raises(ConfigError, match=r"point 1: tunable: `gain` must be above 0, got -1$"):
            load_plan(bad)
    finally:
        del POLICIES["tunable"]


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    a1=st.lists(st.floats(0.0, 10.0, allow_nan=False), min_size=1, max_size=3, unique=True),
    dwell=st.lists(st.integers(0, 60), min_size=1, max_size=3, unique=True),
    seeds=st.lists(st.integers(0, 10_000), min_size=1, max_size=3, unique=True),
)
def test_a_grid_is_the_cross_product(a1: list[float], dwell: list[int], seeds: list[int]) -> None:
    sweep = SweepFile.model_validate({"name": "g", "policies": ["baseline"], "seeds": seeds, "duration_s": 60,
                                      "grid": {"cost.a1": a1, "route.stops.2.dwell_s": dwell}})
    plan = plan_sweep(sweep)
    assert len(plan.slots) == len(a1) * len(dwell) * len(seeds) == len(plan.runs)
    assert {(r.point["cost.a1"], r.point["route.stops.2.dwell_s"]) for r in plan.slots} == {
        (float(a), d) for a in a1 for d in dwell}
    for run in plan.slots:
        assert run.scenario["route"]["stops"][2]["dwell_s"] == run.point["route.stops.2.dwell_s"]


BAD_FILES = [
    ('[[grid]]\n"cost.a9" = [1.0]', r"grid\[0\]`: unknown parameter `cost.a9` \(`cost` has a1, a2, a3\)"),
    ('[[grid]]\n"costs.a1" = [1.0]', r"unknown parameter `costs.a1` \(sections are name, description, route"),
    ('[[grid]]\n"route.stops.9.dwell_s" = [1]', r"unknown parameter `route.stops.9.dwell_s`: `route.stops` is a list"),
    ('[[grid]]\n"policy.nope.x" = [1]', r"'nope' is not one of the sweep's policies \(baseline\)"),
    ('[[grid]]\n"policy.baseline.x" = [1]', r"`grid\[0\]` point 0: baseline: unknown parameter 'x'; known: none$"),
    ("[grid]", r"`grid\[0\]` is empty: it must name at least one parameter"),
    ('[[grid]]\n"cost.a1" = []', r"`grid\[0\].cost.a1` must list at least one value"),
    ('[[grid]]\n"cost.a1" = 0.5',
     r"`grid\[0\].cost.a1` must be a list of values or \{ times = \[factors\] \}, got 0.5"),
    ('[[grid]]\n"cost.a1" = ["high"]', r"\(cost.a1 = 'high'\): `cost.a1` must be a number, got 'high'"),
    ('[[grid]]\n"timetable.buses" = [1.5]', r"`timetable.buses` must be an integer, got 1.5"),
    ('[[grid]]\n"cost.a1" = [-1.0]', r"`cost.a1` must be greater than or equal to 0"),
    ('[[random]]\nsamples = 3\nparams = { "demand.scale" = { uniform = [2.0, 1.0] } }',
     r"`uniform` must be \[low, high\] with low below high"),
    ('[[random]]\nsamples = 3\nparams = { "demand.scale" = { gauss = [1.0, 2.0] } }',
     r"unknown key `random\[0\].params.demand.scale.gauss`"),
    ('[[random]]\nsamples = 0\nparams = { "demand.scale" = { uniform = [1.0, 2.0] } }',
     r"`random\[0\].samples` must be greater than or equal to 1"),
    ("colour = 'red'", r"unknown key `colour`"),
    ("[set]\n\"cost.zz\" = 1", r"`set`: unknown parameter `cost.zz`"),
]


@pytest.mark.parametrize(("extra", "message"), BAD_FILES)
def test_bad_sweep_files_get_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                 extra: str, message: str) -> None:
    head = 'name = "bad"\npolicies = ["baseline"]\nseeds = [0]\nduration_s = 60\n'
    path = write_sweep(tmp_path, head + extra + "\n")
    for command in ("validate", "plan", "run"):
        argv = ["sweep", command, str(path)] + (["--out", str(tmp_path / "out")] if command == "run" else [])
        code, out, err = cli(argv, capsys)
        assert code == 2, (command, out, err)
        assert err.count("\n") == 1 and "Traceback" not in err, err
        assert err.startswith(f"safestop: {path}: ")
        assert re.search(message, err), err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(("text", "message"), [
    ('name = "x"\npolicies = ["baseline"]\nseeds = "all"', r"`seeds` must be a list, got 'all'"),
    ('name = "x"\npolicies = ["baseline"]\nseeds = { start = 0, count = 0 }', r"`seeds`: `count` must be greater"),
    ('name = "x"\npolicies = ["baseline"]\nseeds = [1, 1]', r"`seeds` must not repeat a seed"),
    ('name = "x"\npolicies = ["autopilot"]\nseeds = [0]', r"`policies\[0\].name` unknown policy 'autopilot'"),
    ('name = "x"\npolicies = []\nseeds = [0]', r"`policies` must have at least 1 entry, got 0"),
    ('name = "x"\npolicies = ["baseline"]\nseeds = [0]\nduration_s = "long"',
     r"`duration_s` must be an integer, got 'long'"),
    ('name = "x"\npolicies = ["baseline"]\nseeds = [0]\nscenario = "atlantis"',
     r"`scenario` 'atlantis' is neither a built-in scenario \(bellaire"),
    ('name = "x"\npolicies = ["baseline"\n', r"not valid TOML"),
    ('policies = ["baseline"]\nseeds = [0]', r"missing key `name`"),
])
def test_bad_sweep_structure(tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, message: str) -> None:
    path = write_sweep(tmp_path, text + "\n")
    code, _, err = cli(["sweep", "validate", str(path)], capsys)
    assert code == 2
    assert err.count("\n") == 1 and "Traceback" not in err
    assert re.search(message, err), err


def test_bad_options_and_folders(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = small_sweep(tmp_path)
    for argv, message in [
        (["sweep", "validate", str(tmp_path / "none.toml")], "is neither a built-in"),
        (["sweep", "run", str(path), "--out", str(tmp_path / "o"), "--scheduler", "localhost:8786"],
         "--scheduler must be an address like tcp://HOST:PORT"),
        (["sweep", "run", str(path), "--out", str(tmp_path / "o"), "--scheduler", "tcp://h:1", "--workers", "2"],
         "--workers cannot be combined with --scheduler"),
        (["sweep", "run", str(path), "--out", str(tmp_path / "o"), "--workers", "0"], "--workers"),
        (["sweep", "run", str(path)], "--out"),
        (["sweep", "report", str(tmp_path)], "is not a sweep result folder"),
    ]:
        code, _, err = cli(argv, capsys)
        assert code == 2, argv
        assert err.count("\n") == 1 and message in err, err


def test_scenario_file_is_read_relative_to_the_sweep(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "exp"
    folder.mkdir()
    code, scenario_toml, _ = cli(["scenario", "export", "bellaire"], capsys)
    assert code == 0
    (folder / "mine.toml").write_text(scenario_toml.replace("capacity = 100", "capacity = 7"), encoding="utf-8")
    path = write_sweep(folder, 'name = "f"\nscenario = "mine.toml"\npolicies = ["baseline"]\nseeds = [0]\n')
    plan = load_plan(path)
    assert plan.runs[0].scenario["boarding"]["capacity"] == 7
    assert plan.runs[0].duration_s == plan.base.timetable.service_span_s


def test_sweep_run_on_one_scenario_file_given_by_the_flag(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    """``sweep run --scenario FILE``: the sweep on that file (a path from the working folder), not its own scenario."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "exp").mkdir()
    (tmp_path / "other").mkdir()
    code, scenario_toml, _ = cli(["scenario", "export", "bellaire"], capsys)
    assert code == 0
    Path("other/mine.toml").write_text(scenario_toml.replace("capacity = 100", "capacity = 7"), encoding="utf-8")
    text = ('name = "one"\nscenario = "bellaire"\nduration_s = 120\nrecord_timing = false\npolicies = ["baseline"]\n'
            'seeds = [0]\n\n[[grid]]\n"demand.scale" = [0.5, 1.0]\n')
    write_sweep(tmp_path / "exp", text)
    argv = ["sweep", "run", "exp/sweep.toml", "--scenario", "other/mine.toml", "--out", "out", "--scheduler",
            "synchronous"]
    code, stdout, _ = cli(argv, capsys)
    assert code == 0 and "2 of 2 runs done (2 now" in " ".join(stdout.split())
    # the runs are the file's: the same keys as a sweep file naming it, and its capacity in every run
    named = write_sweep(tmp_path / "other", text.replace('"bellaire"', '"mine.toml"'), name="named.toml")
    assert sorted(p.name for p in Path("out/runs").iterdir()) == sorted(r.key for r in load_plan(named).runs)
    for run in Path("out/runs").iterdir():
        assert "capacity = 7" in (run / "scenario.toml").read_text(encoding="utf-8")
    # it resumes with the same flag, and the store is not the sweep's own scenario's
    code, _, err = cli(argv, capsys)
    assert code == 0 and "2 runs, 2 already done; 0 to run" in " ".join(err.split())
    code, _, err = cli(argv[:3] + argv[5:], capsys)
    assert code == 2 and "holds another sweep" in err and "Traceback" not in err
    # a file that is not there: one line, as compare and simulate say it, and nothing written
    code, _, err = cli(argv[:4] + ["other/none.toml", "--out", "out2", "--scheduler", "synchronous"], capsys)
    assert code == 2 and err.strip().splitlines() == [
        "safestop: scenario 'other/none.toml' is neither a built-in (bellaire, bellaire-4bus, bellaire-od, "
        "bellaire-peak, corridor-35) nor an existing file"]
    assert not Path("out2").exists()


def test_builtin_paper_sensitivity_is_valid(capsys: pytest.CaptureFixture[str]) -> None:
    plan = load_plan("paper-sensitivity")
    assert plan.base.name == "bellaire"
    assert {p.name for p in plan.sweep.policies} == {"baseline", "lookahead"}
    for name in ("cost.a1", "cost.a2", "cost.a3", "controller.horizon_s", "demand.scale", "traffic.cv"):
        assert name in plan.swept
    code, out, _ = cli(["sweep", "validate", "paper-sensitivity"], capsys)
    assert code == 0 and "ok: paper-sensitivity" in out
    code, out, _ = cli(["sweep", "show", "paper-sensitivity"], capsys)
    assert code == 0 and out == plan.text


# --- running, the store, failures ----------------------------------------------------------------

def test_plan_counts_and_estimates(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = small_sweep(tmp_path, duration=120)
    code, out, _ = cli(["sweep", "plan", str(path), "--workers", "2", "--calibration-s", "60"], capsys)
    assert code == 0
    text = " ".join(out.split())
    assert "8 parameter point(s) x 1 policy x 2 seed(s) = 16 runs, 16 distinct, 120 s each" in text
    assert "grid[0]: 4 point(s), varies cost.a1, demand.scale" in text
    assert "calibration: baseline takes" in text and "on 2 worker(s)" in text


def test_synchronous_sweep_writes_every_run_once_and_resumes(tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    path = small_sweep(tmp_path, duration=120)
    out = tmp_path / "out"
    code, stdout, _ = cli(["sweep", "run", str(path), "--out", str(out), "--scheduler", "synchronous"], capsys)
    assert code == 0
    assert "16 of 16 runs done (16 now" in " ".join(stdout.split())
    plan = load_plan(path)
    assert sorted(p.name for p in (out / "runs").iterdir()) == sorted(r.key for r in plan.runs)
    assert (out / "sweep.toml").read_text(encoding="utf-8") == path.read_text(encoding="utf-8")
    one = out / "runs" / plan.runs[0].key
    assert {p.name for p in one.iterdir()} == {"run.json", "summary.json", "scenario.toml", "trajectory.parquet",
                                               "passengers.parquet", "stops.parquet", "departures.parquet"}
    summary = json.loads((one / "summary.json").read_text(encoding="utf-8"))
    assert summary["seed"] == plan.runs[0].seed and summary["duration_s"] == 120
    mtimes = {p: p.stat().st_mtime_ns for p in (out / "runs").rglob("*")}
    code, stdout, err = cli(["sweep", "run", str(path), "--out", str(out), "--scheduler", "synchronous"], capsys)
    assert code == 0
    assert "16 runs, 16 already done; 0 to run" in err
    assert mtimes == {p: p.stat().st_mtime_ns for p in (out / "runs").rglob("*")}


def test_a_failing_run_is_recorded_and_retried(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    broken = {"on": True}

    class Fragile(TimetablePolicy):
        """Test policy: the baseline, but it raises on some seeds while ``broken["on"]``."""

        name = "fragile"

        def reset(self, model: Any) -> None:
            super().reset(model)
            self._armed = broken["on"]

        def decide(self, state: Any) -> list[int]:
            if self._armed and state.t_s == 0 and sum(state.queues) % 2 == 0:
                raise RuntimeError("sensor fault")
            return super().decide(state)

    monkeypatch.setitem(POLICIES, "fragile", Fragile)
    path = write_sweep(tmp_path, 'name = "f"\npolicies = ["fragile"]\nseeds = [0, 1, 2, 3, 4, 5]\nduration_s = 60\n'
                                 'record_timing = false\n')
    out = tmp_path / "out"
    plan = load_plan(path)
    expected_failures = {r.key for r in plan.runs if not execute_run(RunTask.of(r)).ok}
    broken["on"] = True
    assert 0 < len(expected_failures) < len(plan.runs)
    code, stdout, err = cli(["sweep", "run", str(path), "--out", str(out), "--scheduler", "synchronous"], capsys)
    assert code == 1  # finished, but not every run succeeded
    store = ResultStore(out)
    assert store.failed_keys() == expected_failures
    assert store.done_keys() == {r.key for r in plan.runs} - expected_failures
    record = store.failure(next(iter(expected_failures)))
    assert record["error"] == "RuntimeError: sensor fault" and "Traceback" in record["traceback"]
    assert f"{len(expected_failures)} run(s) failed" in err
    # without --retry-failed, failed runs are skipped; with it, they run again
    code, _, err = cli(["sweep", "run", str(path), "--out", str(out), "--scheduler", "synchronous"], capsys)
    assert code == 1 and "0 to run" in err
    broken["on"] = False
    code, _, _ = cli(["sweep", "run", str(path), "--out", str(out), "--scheduler", "synchronous",
                      "--retry-failed"], capsys)
    assert code == 0
    assert store.failed_keys() == set() and not list(store.failed_dir.iterdir())
    assert store.done_keys() == {r.key for r in plan.runs}


def test_store_commits_atomically_and_locks(tmp_path: Path) -> None:
    store = ResultStore(tmp_path / "s")
    store.open("name = 'x'\n", "", {"slots": []})
    try:
        assert store.commit("k1", {"summary.json": b"{}"}, {"key": "k1"})
        assert not store.commit("k1", {"summary.json": b"{}"}, {"key": "k1"})  # present: not rewritten
        (store.runs_dir / ".k2.123.tmp").mkdir()  # what a kill in the middle of a write leaves
        assert store.done_keys() == {"k1"}
        other = ResultStore(tmp_path / "s")
        with pytest.raises(ConfigError, match="in use by another running sweep"):
            other.open("", "", {"slots": []})
    finally:
        store.close()
    store.open("name = 'x'\n", "", {"slots": []})  # a new start clears leftovers
    store.close()
    assert not (store.runs_dir / ".k2.123.tmp").exists()
    assert store.done_keys() == {"k1"}


# --- Dask: identical on every scheduler, and a real kill --------------------------------------------

def test_local_cluster_and_synchronous_scheduler_agree(tmp_path: Path) -> None:
    from distributed import LocalCluster

    plan = load_plan(small_sweep(tmp_path, duration=200, seeds=1))
    sync = run_sweep(plan, tmp_path / "sync", scheduler="synchronous")
    local = run_sweep(plan, tmp_path / "local", workers=2)
    assert sync.done == local.done == len(plan.runs) and sync.failed == local.failed == 0
    assert local.backend == "LocalCluster, 2 worker processes"
    expected = run_files(tmp_path / "sync")
    assert len(expected) == len(plan.runs)
    assert run_files(tmp_path / "local") == expected
    workers = {json.loads((p / "run.json").read_text())["worker"] for p in (tmp_path / "local" / "runs").iterdir()}
    assert len(workers) == 2 and str(os.getpid()) not in {w.split(":")[1] for w in workers}
    # the same sweep, unchanged, on a cluster that is already running, by its scheduler's address
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        remote = run_sweep(plan, tmp_path / "remote", scheduler=cluster.scheduler_address)
    assert remote.done == len(plan.runs) and remote.backend.startswith("Dask cluster at tcp://")
    assert run_files(tmp_path / "remote") == expected


def _descendants(pid: int) -> list[psutil.Process]:
    try:
        return psutil.Process(pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []


def test_a_killed_sweep_resumes_with_every_run_exactly_once(tmp_path: Path) -> None:
    chooser = random.Random(int.from_bytes(os.urandom(4), "little"))
    path = small_sweep(tmp_path, duration=3600, seeds=1)
    plan = load_plan(path)
    n = len(plan.runs)
    target = chooser.randint(1, n - 2)
    delay_s = chooser.uniform(0.0, 0.05)
    note = f"(killed after {target} of {n} runs plus {delay_s * 1e3:.0f} ms)"
    reference = tmp_path / "reference"
    run_sweep(plan, reference, scheduler="synchronous")

    out = tmp_path / "out"
    argv = [sys.executable, "-m", "safestop.cli.main", "sweep", "run", str(path), "--out", str(out), "--workers", "2"]
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    children: list[psutil.Process] = []
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            children = _descendants(proc.pid) or children
            runs = out / "runs"
            present = sum(1 for p in runs.iterdir() if not p.name.startswith(".")) if runs.is_dir() else 0
            if present >= target:
                break
            time.sleep(0.005)
        time.sleep(delay_s)
        children = _descendants(proc.pid) or children
        ended = proc.poll() is not None
        assert not ended, f"the sweep ended before it could be killed {note}: {proc.stderr and proc.stderr.read()!r}"
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(timeout=30) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if proc.stderr is not None:
            proc.stderr.close()
    # Dask's worker processes watch their parent and exit when it dies; none may be left behind.
    _gone, alive = psutil.wait_procs(children, timeout=20)
    for leftover in alive:
        leftover.kill()
    assert not alive, f"processes outlived the killed sweep: {[p.pid for p in alive]} {note}"
    partial = {p.name for p in (out / "runs").iterdir() if not p.name.startswith(".")}
    assert target <= len(partial) < n, note

    done = subprocess.run(argv, capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr
    assert f"{len(partial)} already done" in done.stderr, (done.stderr, note)
    names = [p.name for p in (out / "runs").iterdir()]
    assert sorted(names) == sorted(r.key for r in plan.runs), note  # every run exactly once, no leftovers
    assert run_files(out) == run_files(reference), note


# --- the report ----------------------------------------------------------------------------------

def test_report_tables_aggregates_and_figures(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = SMALL.format(duration=200, seeds=3).replace('["baseline"]', '["baseline", "lookahead"]')
    path = write_sweep(tmp_path, text)
    out = tmp_path / "out"
    plan = load_plan(path)
    run_sweep(plan, out, scheduler="synchronous")
    code, stdout, _ = cli(["sweep", "report", str(out)], capsys)
    assert code == 0
    report = out / "report"
    runs = pd.read_parquet(report / "runs.parquet")
    assert len(runs) == len(plan.runs) == len(pd.read_csv(report / "runs.csv"))
    assert set(runs["key"]) == {r.key for r in plan.runs}
    assert (runs["status"] == "done").all()
    for name in ("cost.a1", "demand.scale", "traffic.cv", "passenger_seconds", "mean_wait_s", "stop1_passenger_seconds",
                 "share_in_speed_range", "decision_mean_ms"):
        assert name in runs.columns
    one = plan.runs[0]
    summary = json.loads((out / "runs" / one.key / "summary.json").read_text(encoding="utf-8"))
    row = runs.set_index("key").loc[one.key]
    assert row["passenger_seconds"] == summary["totals"]["passenger_seconds"]
    assert row["cost.a1"] == one.point["cost.a1"] and row["seed"] == one.seed

    # the look-ahead against the baseline, paired on point and seed
    cut = paired_reductions(runs, plan.swept, "demand.scale")
    ahead = runs[runs["policy"] == "lookahead"].set_index(["cost.a1", "demand.scale", "traffic.cv", "seed"])
    behind = runs[runs["policy"] == "baseline"].set_index(["cost.a1", "demand.scale", "traffic.cv", "seed"])
    at_half = ahead.xs(0.5, level="demand.scale", drop_level=False).index
    manual = 100 * (1 - ahead.loc[at_half, "passenger_seconds"] / behind.loc[at_half, "passenger_seconds"])
    expected = mean_ci(manual.to_numpy())
    got = cut[(cut["policy"] == "lookahead") & (cut["demand.scale"] == 0.5)]
    assert got["pairs"].iloc[0] == len(manual) == 6  # grid[0]'s two a1 values at scale 0.5, three seeds each
    np.testing.assert_allclose(got[["mean", "ci_low", "ci_high"]].to_numpy()[0], expected)
    assert (cut["policy"] == "lookahead").all()

    agg = pd.read_parquet(report / "aggregates.parquet")
    assert set(agg.columns) >= {"policy", "cost.a1", "demand.scale", "traffic.cv", "measure", "n", "mean",
                                "ci_low", "ci_high"}
    a1 = plan.slots[0].point["cost.a1"]
    point = agg[(agg["cost.a1"] == a1) & (agg["demand.scale"] == 0.5) & (agg["traffic.cv"] == 0.0)
                & (agg["measure"] == "passenger_seconds") & (agg["policy"] == "baseline")]
    assert len(point) == 1 and point["n"].iloc[0] == 3
    values = runs[(runs["cost.a1"] == a1) & (runs["demand.scale"] == 0.5) & (runs["traffic.cv"] == 0.0)
                  & (runs["policy"] == "baseline")]
    mean, low, high = mean_ci(values["passenger_seconds"].to_numpy())
    np.testing.assert_allclose(point[["mean", "ci_low", "ci_high"]].to_numpy()[0], [mean, low, high])
    assert low < mean < high

    html = (report / "report.html").read_text(encoding="utf-8")
    md = (report / "report.md").read_text(encoding="utf-8")
    for slug in ("cost_a1", "demand_scale", "traffic_cv"):
        assert (report / "figures" / f"{slug}.png").stat().st_size > 10_000
        assert f"data-name='{slug}'" in html and f"figures/{slug}.png" in md
        section = pd.read_csv(report / "tables" / f"{slug}.csv")
        assert list(section["policy"].unique()) == ["baseline", "lookahead"]
        assert section.loc[section["policy"] == "lookahead", "passenger_seconds cut vs baseline (%)"].notna().all()
    assert f"{len(plan.runs)} distinct runs: {len(plan.runs)} done, 0 failed, 0 not run yet" in md


def test_report_of_a_partial_sweep_says_so(tmp_path: Path) -> None:
    path = write_sweep(tmp_path, 'name = "p"\npolicies = ["baseline"]\nseeds = [0, 1]\nduration_s = 60\n'
                                 '[grid]\n"demand.scale" = [0.5, 1.0, 1.5, 2.0]\n')
    plan = load_plan(path)
    out = tmp_path / "out"
    store = ResultStore(out)
    store.open(plan.text, plan.base.to_toml(), plan.metadata())
    for run in plan.runs[:5]:
        outcome = execute_run(RunTask.of(run))
        store.commit(run.key, outcome.files, {"key": run.key})
    store.close()
    table, design, _ = runs_table(store)
    assert list(table["status"].value_counts()[["done", "missing"]]) == [5, len(plan.runs) - 5]
    assert len(design) == len(plan.slots)
    md = (write_report(out) / "report.md").read_text(encoding="utf-8")
    assert f"{len(plan.runs)} distinct runs: 5 done, 0 failed, {len(plan.runs) - 5} not run yet" in md
    assert "aggregates are over the finished runs only" in md
