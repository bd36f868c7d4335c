"""`safestop compare`: policy specs, common random numbers, the table, the report, the command line."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import matplotlib.pyplot as plt
import pandas as pd
import pytest
from matplotlib.figure import Figure

from safestop.cli.main import FLAGS, main
from safestop.errors import ConfigError, InfeasibleActionError
from safestop.experiments.compare.run import METRICS, CompareResult, PolicySpec, compare, parse_policies
from safestop.experiments.runner import ProgressHook
from safestop.model.builtin import builtin_scenario
from safestop.model.plant import PlantState
from safestop.policies import POLICIES
from safestop.policies.baseline import TimetablePolicy
from safestop.stats import mean_ci

SPECS = "baseline,no-control,forward-headway:gain=0.4:slack_s=15"


# --- policy specs ----------------------------------------------------------------------------
def test_parse_policies_reads_names_parameters_and_types() -> None:
    specs = parse_policies(" baseline , forward-headway:gain=0.5:slack_s=30:control_stops=1+3,lookahead:horizon_s=5")
    assert [s.label for s in specs] == ["baseline", "forward-headway:gain=0.5:slack_s=30:control_stops=1+3",
                                        "lookahead:horizon_s=5"]
    assert specs[1] == PolicySpec(specs[1].label, "forward-headway",
                                  {"gain": 0.5, "slack_s": 30, "control_stops": "1+3"})
    assert specs[2].params == {"horizon_s": 5}
    assert specs[1].slug == "forward-headway_gain=0.5_slack_s=30_control_stops=1_3"
    assert parse_policies("lookahead:horizon_s=trip")[0].params == {"horizon_s": "trip"}


@pytest.mark.parametrize(("text", "match"), [
    ("baseline,bogus", r"^--policies: unknown policy 'bogus'; known: baseline, "),
    ("forward-headway:gian=0.5",
     r"^--policies forward-headway: unknown parameter 'gian'; known: cruise_level, control_stops, "
     r"only_between_buses, board_during_hold, gain, slack_s"),
    ("baseline:horizon_s=5", r"^--policies baseline: unknown parameter 'horizon_s'; known: none$"),
    ("two-way:gain", r"^--policies two-way: parameters are written key=value, got 'gain'$"),
    ("two-way:gain=", r"parameters are written key=value"),
    ("two-way:gain=1:gain=2", r"parameter 'gain' is given twice"),
    ("baseline,,two-way", r"^--policies: empty policy"),
    ("baseline,baseline", r"^--policies: 'baseline' is listed twice$"),
])
def test_parse_policies_errors_are_one_line(text: str, match: str) -> None:
    # the library's error names its field, `policies`; the command line words it with the flag
    with pytest.raises(ConfigError) as info:
        parse_policies(text)
    assert info.value.field == "policies" and re.search(match, info.value.worded(FLAGS))
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(("text", "match"), [
    ("forward-headway:gain=2", r"^--policies forward-headway: `gain` must be from 0 to 1, got 2$"),
    ("two-way:control_stops=0", r"^--policies two-way: `control_stops` must be street stops"),
    ("lookahead:horizon_s=900", r"^--policies lookahead: `horizon_s` must be from 1 to 600 s or 'trip', got 900$"),
])
def test_bad_values_fail_before_any_run(tmp_path: Path, text: str, match: str) -> None:
    with pytest.raises(ConfigError) as info:
        compare(builtin_scenario("bellaire-4bus"), parse_policies(text), runs=1, out=tmp_path / "never")
    assert re.search(match, info.value.worded(FLAGS))
    assert not (tmp_path / "never").exists()


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"runs": 0}, r"`runs` must be a number of runs from 1"),
    ({"runs": 1, "first_seed": -1}, r"`seed` must be a non-negative"),
    ({"runs": 1, "duration_s": 0}, r"`duration_s` must be a positive"),
    ({"runs": 1, "workers": 0}, r"`workers` must be at least 1"),
])
def test_bad_run_settings(kwargs: dict[str, int], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        compare(builtin_scenario("bellaire"), parse_policies("baseline"), **kwargs)


# --- a small comparison, written ------------------------------------------------------------
@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> tuple[CompareResult, Path]:
    out = tmp_path_factory.mktemp("compare") / "out"
    result = compare(builtin_scenario("bellaire-4bus"), parse_policies(SPECS), runs=3, first_seed=5,
                     duration_s=900, workers=1, timing=False, out=out, command="safestop compare ...")
    return result, out


def test_every_policy_runs_on_the_same_seeds(written: tuple[CompareResult, Path]) -> None:
    result, out = written
    assert result.seeds == [5, 6, 7]
    assert result.modes == {"baseline": "schedule", "no-control": "headway",
                            "forward-headway:gain=0.4:slack_s=15": "headway"}
    for seed in result.seeds:
        arrivals = []
        for spec in result.specs:
            run = out / "runs" / spec.slug / f"seed-{seed}"
            summary = json.loads((run / "summary.json").read_text())
            assert summary["seed"] == seed and summary["policy"]["name"] == spec.name
            assert "service" in summary
            pax = pd.read_parquet(run / "passengers.parquet")
            arrivals.append(pax.groupby("stop")["arrival_s"].value_counts().sort_index())
        # common random numbers: whatever the policy did, the same passengers arrived
        for other in arrivals[1:]:
            pd.testing.assert_series_equal(arrivals[0], other)
    one = pd.read_parquet(out / "runs" / "baseline" / "seed-5" / "passengers.parquet")
    two = pd.read_parquet(out / "runs" / "baseline" / "seed-6" / "passengers.parquet")
    assert not one[["stop", "arrival_s"]].equals(two[["stop", "arrival_s"]])
    assert "operations" in (out / "runs" / "no-control" / "seed-5" / "scenario.toml").read_text()
    assert 'mode = "headway"' in (out / "runs" / "no-control" / "seed-5" / "scenario.toml").read_text()


def test_the_table_holds_means_and_t_intervals(written: tuple[CompareResult, Path]) -> None:
    result, _ = written
    stats = result.statistics()
    assert set(stats["metric"]) == {key for key, _, _ in METRICS}
    values = [r.summary["totals"]["passenger_seconds"] for r in result.runs("no-control")]
    row = stats[(stats["policy"] == "no-control") & (stats["metric"] == "passenger_seconds")].iloc[0]
    assert (row["mean"], row["ci_low"], row["ci_high"]) == pytest.approx(mean_ci(values))
    assert row["runs"] == 3
    table = result.table()
    assert list(table.columns) == ["measure", "baseline", "no-control", "forward-headway:gain=0.4:slack_s=15"]
    assert table["measure"].tolist() == [label for _, label, _ in METRICS]
    before = table.loc[table["measure"] == "departures before schedule", "baseline"].item()
    assert before == "0 [0, 0]"  # the timetable follower never leaves early
    long = result.to_pandas()
    assert len(long) == 3 * 3 * len(METRICS)
    reductions = result.reductions()
    assert reductions["policy"].tolist() == ["no-control", "forward-headway:gain=0.4:slack_s=15"]


def test_a_policy_more_than_a_headway_off_its_timetable_is_warned_of(written: tuple[CompareResult, Path]) -> None:
    """The report, compare.json and the command warn when a policy runs over a headway off its timetable."""
    result, out = written
    assert result.timetable_warnings() == []  # 900 s of bellaire-4bus: nobody drifts a headway
    assert json.loads((out / "compare.json").read_text())["warnings"] == []
    assert "lateness against the timetable, mean (s)" in result.table()["measure"].tolist()
    label = "forward-headway:gain=0.4:slack_s=15"
    drifted = []
    for record in result.records:
        summary = json.loads(json.dumps(record.summary))
        if record.label == label:
            summary["service"]["route"]["lateness_mean_s"] = 1.5 * result.scenario.headway
        drifted.append(dataclasses.replace(record, summary=summary))
    warnings = dataclasses.replace(result, records=drifted).timetable_warnings()
    assert len(warnings) == 1 and warnings[0].startswith(f"{label} runs 219 s late against its timetable")


def test_a_policy_that_waits_over_10_percent_more_is_explained(written: tuple[CompareResult, Path]) -> None:
    """The report says whether a policy's extra wait goes with its holds or with the headway mode's lateness."""
    result, _ = written
    label = "forward-headway:gain=0.4:slack_s=15"

    def shifted(wait_factor: float, late_s: float, hold_s: float) -> list[str]:
        records = []
        for record in result.records:
            summary = json.loads(json.dumps(record.summary))
            if record.label == label:
                ref = [r for r in result.records if r.label == "baseline" and r.seed == record.seed][0]
                route = summary["service"]["route"]
                route["mean_wait_s"] = wait_factor * ref.summary["service"]["route"]["mean_wait_s"]
                route["lateness_mean_s"], route["holding_per_visit_s"] = late_s, hold_s
            records.append(dataclasses.replace(record, summary=summary))
        return dataclasses.replace(result, records=records).wait_notes()

    assert shifted(1.05, 500.0, 0.0) == []  # 5% more: nothing to explain
    [note] = shifted(1.2, 500.0, 0.0)
    assert note.startswith(f"{label} waits 20% more than baseline") and "headway mode" in note
    [held] = shifted(1.2, 500.0, 200.0)  # 200 s at each of 3 street stops: the holds make it late
    assert "its holds add up to most of that lateness" in held


def test_the_report_and_its_files(written: tuple[CompareResult, Path]) -> None:
    result, out = written
    for name in ("report.html", "report.md", "compare.json", "scenario.toml", "tables/summary.csv",
                 "tables/reductions.csv", "tables/headway_cv_by_stop.csv", "tables/runs.csv",
                 "figures/timespace.png", "figures/headways.png", "figures/waits.png", "figures/headway_cv.png"):
        assert (out / name).is_file(), name
    html = (out / "report.html").read_text()
    assert "data:image/png;base64," in html and "safestop compare ..." in html
    assert "forward-headway:gain=0.4:slack_s=15" in (out / "report.md").read_text()
    meta = json.loads((out / "compare.json").read_text())
    assert meta["seeds"] == [5, 6, 7] and meta["duration_s"] == 900
    assert [p["operating_mode"] for p in meta["policies"]] == ["schedule", "headway", "headway"]
    assert len(meta["statistics"]) == 3 * len(METRICS)
    assert len(pd.read_csv(out / "tables" / "runs.csv")) == 9
    assert not list(out.parent.glob(".out.*"))  # no temporary folder left behind


@pytest.mark.parametrize("kind", ["timespace", "headways", "waits", "cv"])
def test_result_plots(written: tuple[CompareResult, Path], kind: str) -> None:
    fig = written[0].plot(kind)
    assert isinstance(fig, Figure) and fig.axes
    plt.close(fig)


def test_unknown_plot_kind(written: tuple[CompareResult, Path]) -> None:
    with pytest.raises(ValueError, match="kind must be one of"):
        written[0].plot("pie")


def test_two_workers_give_the_same_numbers_as_one() -> None:
    sc = builtin_scenario("bellaire-peak")
    specs = parse_policies("baseline,two-way")
    serial = compare(sc, specs, runs=2, duration_s=400, workers=1, timing=False)
    parallel = compare(sc, specs, runs=2, duration_s=400, workers=2, timing=False)
    pd.testing.assert_frame_equal(serial.statistics(), parallel.statistics())


class _Crashes(TimetablePolicy):
    """A policy that asks for an impossible level after 50 s."""

    name = "crashes"

    def decide(self, state: PlantState) -> list[int]:
        return [9] * len(state.buses) if state.t_s > 50 else super().decide(state)


def test_a_failed_run_leaves_no_output(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(POLICIES, "crashes", _Crashes)
    out = tmp_path / "out"
    with pytest.raises(InfeasibleActionError):
        compare(builtin_scenario("bellaire"), parse_policies("baseline,crashes"), runs=1, duration_s=100,
                workers=1, out=out)
    # no output, and no temporary: only the run that finished, kept for the next attempt
    assert not out.exists() and [p.name for p in tmp_path.iterdir()] == [".out.resume"]
    assert [p.name for p in (tmp_path / ".out.resume").iterdir() if not p.name.startswith(".")] != []
    said: list[str] = []
    result = compare(builtin_scenario("bellaire"), parse_policies("baseline,no-control"), runs=1, duration_s=100,
                     workers=1, out=out, echo=said.append)
    kept = tmp_path / ".out.resume"
    assert said == [f"resuming: 1 of 2 runs were finished by an interrupted comparison (kept in {kept})"]
    assert [p.name for p in tmp_path.iterdir()] == ["out"] and len(result.records) == 2


def test_a_resume_store_held_by_another_process_is_refused_until_it_ends(tmp_path: Path) -> None:
    import subprocess
    import sys

    from safestop.experiments.resume import ResumeStore

    out = tmp_path / "out"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys; from pathlib import Path; from safestop.experiments.resume import "
         "ResumeStore; s = ResumeStore(Path(sys.argv[1]), 'comparison'); s.open(); print('held', flush=True); "
         "sys.stdin.read()", str(out)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline() == "held\n"
        with pytest.raises(ConfigError, match=f"{re.escape(str(out))} is being written by another running comparison"):
            ResumeStore(out, "comparison").open()
    finally:
        holder.communicate("", timeout=30)
    store = ResumeStore(out, "comparison")  # the holder has ended, and its lock with it
    store.open()
    store.close()


def test_run_missing_runs_only_what_the_store_lacks_in_the_order_asked(tmp_path: Path) -> None:
    from safestop.experiments.resume import ResumeStore, partial_folder, run_missing, save_run

    store = ResumeStore(tmp_path / "out", "comparison")
    store.open()
    folder = partial_folder(store.root, "b")
    folder.mkdir()
    (folder / "table.csv").write_text("1\n", encoding="utf-8")
    save_run(store.root, "b", "kept b", folder)  # one run finished by an earlier, interrupted comparison
    keys = ["a", "b", "c", "d"]
    asked: list[list[int]] = []
    counted: list[tuple[int, int]] = []
    said: list[str] = []

    def run_these(todo: list[int], hook: ProgressHook | None) -> list[str]:
        asked.append(todo)
        for n in range(1, len(todo) + 1):
            if hook is not None:  # None: no progress was asked for
                hook(n, len(todo))
        return [f"ran {keys[i]}" for i in todo]

    got = run_missing(keys, store, run_these, progress=lambda done, total: counted.append((done, total)),
                      echo=said.append, first=lambda i: -i)
    assert got == ["ran a", "kept b", "ran c", "ran d"]
    assert asked == [[3, 2, 0]] and counted == [(2, 4), (3, 4), (4, 4)]
    assert said == [f"resuming: 1 of 4 runs were finished by an interrupted comparison (kept in {store.root})"]
    # with no store every run is run, in the keys' order, and nothing is said
    asked.clear()
    said.clear()
    assert run_missing(keys, None, run_these, echo=said.append) == [f"ran {k}" for k in keys]
    assert asked == [[0, 1, 2, 3]] and said == []
    # with every run kept nothing runs, and the progress is whole at once
    counted.clear()
    assert run_missing(["b"], store, run_these, progress=lambda d, t: counted.append((d, t))) == ["kept b"]
    assert asked == [[0, 1, 2, 3]] and counted == [(1, 1)]
    store.close()


# --- the command line ----------------------------------------------------------------------------
def test_cli_compare_writes_the_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cmp"
    main(["compare", "--scenario", "bellaire", "--policies", "baseline,no-control", "--runs", "2",
          "--duration", "400", "--workers", "1", "--out", str(out), "--no-timing"])
    printed = capsys.readouterr().out
    assert f"wrote {out}" in printed and "no-control" in printed
    assert (out / "report.html").is_file()
    text = (out / "report.md").read_text()
    command = f"safestop compare --scenario bellaire --policies baseline,no-control --runs 2 --out {out} --duration 400"
    assert command in text


@pytest.mark.parametrize(("args", "message"), [
    (["--policies", "baseline,bogus"], "safestop: --policies: unknown policy 'bogus'"),
    (["--policies", "two-way:gian=1"], "safestop: --policies two-way: unknown parameter 'gian'"),
    (["--policies", "two-way:gain=-1"], "safestop: --policies two-way: `gain` must be from 0 to 1, got -1"),
    (["--scenario", "nowhere.toml"], "safestop: scenario 'nowhere.toml' is neither a built-in"),
    (["--runs", "0"], "safestop: --runs must be from 2 to 1000 (a 95% confidence interval needs two runs), got 0"),
])
def test_cli_errors_are_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str],
                                            message: str) -> None:
    out = tmp_path / "cmp"
    with pytest.raises(SystemExit) as info:
        main(["compare", "--runs", "2", "--duration", "60", "--out", str(out), *args])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith(message) and err.count("\n") == 1 and "Traceback" not in err
    assert not out.exists()
