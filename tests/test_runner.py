"""The one run recipe: every command runs and refuses a policy on a scenario alike; a damaged sweep store is noticed.

Kill and interrupt tests of the commands that use it are in ``test_interrupts.py``.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pandas as pd
import pytest

from safestop import builtin_scenario
from safestop.cli.main import main
from safestop.errors import ConfigError, FieldError
from safestop.experiments.reproduce.run import ReproduceConfig
from safestop.experiments.runner import RunSpec, file_checksums, run, validate, verify_checksums
from safestop.experiments.sweep.store import ResultStore
from safestop.model.builtin import load_scenario
from safestop.policies import make_policy

DURATION = 60


def cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    """Exit status, stdout and stderr of ``safestop argv...`` run in this process."""
    try:
        main(argv)
        code = 0
    except SystemExit as exc:
        code = int(exc.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


def sweep_file(folder: Path, scenario: str, policy: str, params: dict[str, object], name: str = "sweep.toml") -> Path:
    """A sweep of one policy on two seeds, decision times off (byte-identical files)."""
    table = ", ".join(f"{k} = {json.dumps(v)}" for k, v in params.items())
    path = folder / name
    path.write_text(f'name = "same"\nscenario = "{scenario}"\nduration_s = {DURATION}\nrecord_timing = false\n'
                    f'policies = [{{ name = "{policy}", params = {{ {table} }} }}]\nseeds = [0, 1]\n', encoding="utf-8")
    return path


def coarse_levels(folder: Path) -> Path:
    """bellaire with speed levels of 0.4: the holding strategies' default cruise level 1.0 is not one of them."""
    text = builtin_scenario("bellaire").to_toml().replace("level_step = 0.5", "level_step = 0.4")
    path = folder / "coarse.toml"
    path.write_text(text, encoding="utf-8")
    load_scenario(str(path))  # a valid scenario in itself
    return path


def _passenger_seconds(summary_path: Path) -> float:
    return float(json.loads(summary_path.read_text(encoding="utf-8"))["totals"]["passenger_seconds"])


# --- every command accepts the same policy on the same scenario ---------------------------------
@pytest.mark.parametrize(("policy", "params", "flags"), [
    ("lookahead", {"horizon_s": 5}, ["--horizon", "5"]),
    # A holding strategy on a schedule-mode scenario: every command runs it in headway mode (a sweep
    # used to pass `sweep validate` and then fail every run at reset).
    ("forward-headway", {}, []),
])
def test_every_command_runs_a_policy_alike(tmp_path: Path, capsys: pytest.CaptureFixture[str], policy: str,
                                           params: dict[str, object], flags: list[str]) -> None:
    spec = RunSpec.of(builtin_scenario("bellaire"), policy, params, seed=0, duration_s=DURATION, record_timing=False)
    expected = run(spec).result.summary["totals"]["passenger_seconds"]

    code, _, err = cli(["simulate", "--scenario", "bellaire", "--policy", policy, *flags, "--duration",
                        str(DURATION), "--no-timing", "--figures", "none", "--out", str(tmp_path / "sim")], capsys)
    assert code == 0, err
    label = policy + "".join(f":{k}={v}" for k, v in params.items())
    code, _, err = cli(["compare", "--scenario", "bellaire", "--policies", label, "--runs", "2", "--workers", "1",
                        "--duration", str(DURATION), "--no-timing", "--out", str(tmp_path / "cmp")], capsys)
    assert code == 0, err
    sweep = sweep_file(tmp_path, "bellaire", policy, params)
    code, _, err = cli(["sweep", "run", str(sweep), "--out", str(tmp_path / "swp"), "--scheduler", "synchronous"],
                       capsys)
    assert code == 0, err
    store = ResultStore(tmp_path / "swp")
    sums = {store.run_meta(k)["seed"]: store.summary(k)["totals"]["passenger_seconds"] for k in store.done_keys()}
    found = {
        "simulate": _passenger_seconds(tmp_path / "sim" / "summary.json"),
        "compare": _passenger_seconds(next((tmp_path / "cmp" / "runs").glob("*/seed-0")) / "summary.json"),
        "sweep": sums[0],
    }
    if policy == "lookahead":  # reproduce runs the baseline and the look-ahead controller only
        code, _, err = cli(["reproduce", "--scenario", "bellaire", "--runs", "2", "--horizons", "5", "--duration",
                            str(DURATION), "--no-timing", "--no-sensitivity", "--workers", "1", "--figures",
                            "none", "--out", str(tmp_path / "rep")], capsys)
        assert code == 0, err
        found["reproduce"] = _passenger_seconds(tmp_path / "rep" / "runs" / "paper" / "lookahead-h5" / "seed-0000"
                                                / "summary.json")
    assert found == dict.fromkeys(found, expected)
    if policy == "forward-headway":
        mode = json.loads((tmp_path / "sim" / "summary.json").read_text())["policy"]["operating_mode"]
        assert mode == "headway"


# --- ... or refuses it, before any run, with the same reason ------------------------------------
def test_every_command_refuses_a_policy_alike(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scenario = coarse_levels(tmp_path)
    with pytest.raises(FieldError) as info:
        validate(RunSpec.of(load_scenario(str(scenario)), "forward-headway", seed=0, duration_s=DURATION))
    assert info.value.field == "policy" and info.value.path == "policy.params.cruise_level"
    reason = info.value.reason
    assert reason.startswith("forward-headway: `cruise_level` must be a speed level")
    sweep = sweep_file(tmp_path, scenario.name, "forward-headway", {})
    commands = {
        "simulate": ["simulate", "--scenario", str(scenario), "--policy", "forward-headway", "--duration",
                     str(DURATION), "--out", str(tmp_path / "out-simulate")],
        "compare": ["compare", "--scenario", str(scenario), "--policies", "baseline,forward-headway", "--runs", "2",
                    "--duration", str(DURATION), "--out", str(tmp_path / "out-compare")],
        "sweep validate": ["sweep", "validate", str(sweep)],
        "sweep run": ["sweep", "run", str(sweep), "--out", str(tmp_path / "out-sweep"), "--scheduler", "synchronous"],
    }
    for command, argv in commands.items():
        code, _, err = cli(argv, capsys)
        assert code == 2, command
        assert err.count("\n") == 1 and reason in err and "Traceback" not in err, (command, err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["coarse.toml", "sweep.toml"]  # no run started


def test_every_command_refuses_a_horizon_alike(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The look-ahead policy's own bound on its horizon, whichever command sets it."""
    with pytest.raises(FieldError) as info:
        validate(RunSpec.of(builtin_scenario("bellaire"), "lookahead", {"horizon_s": 601}))
    reason = info.value.reason
    assert info.value.field == "policy" and info.value.path == "policy.params.horizon_s"
    assert reason == "lookahead: `horizon_s` must be from 1 to 600 s or 'trip', got 601"
    sweep = sweep_file(tmp_path, "bellaire", "lookahead", {"horizon_s": 601})
    for argv in (["simulate", "--policy", "lookahead:horizon_s=601", "--out", str(tmp_path / "o1")],
                 ["compare", "--policies", "lookahead:horizon_s=601", "--runs", "2", "--out", str(tmp_path / "o2")],
                 ["sweep", "validate", str(sweep)]):
        code, _, err = cli(argv, capsys)
        assert code == 2 and err.count("\n") == 1 and reason in err, (argv, err)
    # --horizon sets every look-ahead policy's horizon_s: the flag is refused in the same words
    bound = reason.removeprefix("lookahead: `horizon_s` ")
    for argv in (["simulate", "--policy", "lookahead", "--horizon", "601", "--out", str(tmp_path / "o1")],
                 ["compare", "--policies", "lookahead", "--horizon", "601", "--runs", "2",
                  "--out", str(tmp_path / "o2")]):
        code, _, err = cli(argv, capsys)
        assert code == 2 and err == f"safestop: --horizon {bound}\n", (argv, err)
    # reproduce's --horizons flag is read by its own parser first; its settings are checked by the same rule
    with pytest.raises(ConfigError) as refused:
        ReproduceConfig(horizons=(5, 601))
    assert refused.value.field == "horizons" and refused.value.reason == reason
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sweep.toml"]


def test_a_bad_parameter_is_the_same_sentence_from_every_command(tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    """The registry's sentence, each command naming the flag (or the file's place) the policy was given in."""
    with pytest.raises(FieldError) as info:
        make_policy("lookahead", terminal_cost="bogus")
    sentence = info.value.reason
    assert sentence == "lookahead: `terminal_cost` must be 'zero' or 'schedule', got 'bogus'"
    assert info.value.field == "policy" and info.value.path == "policy.params.terminal_cost"
    sweep = sweep_file(tmp_path, "bellaire", "lookahead", {"terminal_cost": "bogus"})
    bad = "lookahead:terminal_cost=bogus"
    commands = {
        "simulate": (["simulate", "--policy", bad, "--duration", str(DURATION), "--out", str(tmp_path / "o1")],
                     f"safestop: --policy {sentence}"),
        "compare": (["compare", "--scenario", "bellaire", "--policies", f"baseline,{bad}", "--runs", "2",
                     "--duration", str(DURATION), "--out", str(tmp_path / "o2")], f"safestop: --policies {sentence}"),
        "sweep plan": (["sweep", "plan", str(sweep), "--no-calibrate"], f"{sentence}"),
        "rl evaluate --agent": (["rl", "evaluate", "--agent", f"policy:{bad}", "--runs", "2", "--duration",
                                 str(DURATION), "--out", str(tmp_path / "o3")], f"safestop: --agent {sentence}"),
        "rl evaluate --background": (["rl", "evaluate", "--agent", "policy:baseline", "--background", bad,
                                      "--runs", "2", "--duration", str(DURATION), "--out", str(tmp_path / "o4")],
                                     f"safestop: --background {sentence}"),
        "rl evaluate --baselines": (["rl", "evaluate", "--agent", "policy:baseline", "--baselines", bad, "--runs", "2",
                                     "--duration", str(DURATION), "--out", str(tmp_path / "o5")],
                                    f"safestop: --baselines {sentence}"),
        "replay": (["replay", "--policy", bad, "--duration", str(DURATION), "--out", str(tmp_path / "o6")],
                   f"safestop: --policy {sentence}"),
    }
    for command, (argv, line) in commands.items():
        code, _, err = cli(argv, capsys)
        assert code == 2 and err.count("\n") == 1 and "Traceback" not in err, (command, err)
        assert err.rstrip("\n").endswith(sentence) and line in err, (command, err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sweep.toml"]  # nothing written
    # the flag of each: an unknown policy names the option it was given in
    for argv, flag in ((["rl", "evaluate", "--agent", "policy:nosuch"], "--agent"),
                       (["rl", "evaluate", "--agent", "policy:baseline", "--background", "nosuch"], "--background")):
        code, _, err = cli([*argv, "--runs", "2", "--out", str(tmp_path / "o7")], capsys)
        assert code == 2 and err.startswith(f"safestop: {flag}: unknown policy 'nosuch'; known: baseline"), err


def test_errors_name_the_field(tmp_path: Path) -> None:
    sc = builtin_scenario("bellaire")
    cases = [
        ("teleport", {}, {}, "policy", "policy", ": unknown policy 'teleport'"),
        ("baseline", {"gain": 1}, {}, "policy", "policy.params.gain", "baseline: unknown parameter 'gain'"),
        ("forward-headway", {"gain": 2}, {}, "policy", "policy.params.gain",
         "forward-headway: `gain` must be from 0 to 1"),
        ("lookahead", {"horizon_s": 601}, {}, "policy", "policy.params.horizon_s", "from 1 to 600"),
        ("baseline", {}, {"seed": -1}, "seed", "seed", "non-negative"),
        ("baseline", {}, {"duration_s": 0}, "duration_s", "duration_s", "positive"),
        ("baseline", {}, {"backend": "carla"}, "backend", "backend", "one of builtin, sumo"),
        ("baseline", {}, {"traffic": "heavy"}, "traffic", "traffic", "needs the sumo backend"),
    ]
    for policy, params, settings, field, path, words in cases:
        with pytest.raises(FieldError) as info:  # the spec's own fields at once, the policy by validate()
            validate(RunSpec.of(sc, policy, params, **settings))
        assert info.value.field == field and info.value.path == path, (field, path, str(info.value))
        assert words in info.value.reason and "--" not in info.value.reason, str(info.value)
        sep = "" if info.value.reason.startswith(":") else " "
        assert str(info.value) == f"`{field}`{sep}{info.value.reason}"


def test_checksums_find_every_change(tmp_path: Path) -> None:
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "x.bin").write_bytes(b"12345")
    (tmp_path / "y.json").write_text("{}")
    sums = file_checksums(tmp_path)
    assert set(sums) == {"a/x.bin", "y.json"} and verify_checksums(tmp_path, sums) is None
    (tmp_path / "a" / "x.bin").write_bytes(b"1234")
    assert verify_checksums(tmp_path, sums) == "a/x.bin does not match its checksum"
    (tmp_path / "a" / "x.bin").write_bytes(b"12345")
    (tmp_path / "y.json").unlink()
    assert verify_checksums(tmp_path, sums) == "y.json is missing"
    assert verify_checksums(tmp_path, {}) == "no checksums recorded"


def test_a_long_sweep_says_its_size_and_estimate_before_it_starts(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    import safestop.cli.sweep

    monkeypatch.setattr(safestop.cli.sweep, "_ESTIMATE_ABOVE_S", 2 * DURATION)  # this small sweep counts as long
    sweep = sweep_file(tmp_path, "bellaire", "baseline", {})
    code, _, err = cli(["sweep", "run", str(sweep), "--out", str(tmp_path / "out"), "--scheduler", "synchronous"],
                       capsys)
    assert code == 0, err
    lines = err.splitlines()
    assert lines[0] == "sweep same: 2 runs; 2 to run"
    assert lines[1] == f"  {2 * DURATION} simulated seconds to run; timing a short run per policy for an estimate ..."
    assert lines[2].startswith("  estimate: about ") and lines[2].endswith(" on 1 worker(s)")
    assert lines[3].startswith("  started on Dask synchronous scheduler")


# --- a damaged sweep store ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def pristine(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A finished two-run sweep store, and its sweep file."""
    folder = tmp_path_factory.mktemp("store")
    sweep = sweep_file(folder, "bellaire", "baseline", {})
    out = folder / "out"
    main_code = _run_main(["sweep", "run", str(sweep), "--out", str(out), "--scheduler", "synchronous"])
    assert main_code == 0
    return sweep, out


def _run_main(argv: list[str]) -> int:
    try:
        main(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    return 0


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


DAMAGE = {
    "truncated summary.json": (lambda run: _truncate(run / "summary.json"), "summary.json does not match"),
    "missing summary.json": (lambda run: (run / "summary.json").unlink(), "summary.json is missing"),
    "empty run folder": (lambda run: [p.unlink() for p in run.iterdir()], "the run folder is empty"),
    "truncated Parquet file": (lambda run: _truncate(run / "departures.parquet"), "departures.parquet does not match"),
    "deleted run.json": (lambda run: (run / "run.json").unlink(), "run.json is missing"),
    "edited run.json": (lambda run: (run / "run.json").write_text("{", encoding="utf-8"), "run.json is unreadable"),
}


@pytest.mark.parametrize("case", list(DAMAGE))
def test_a_damaged_run_is_never_read_and_runs_again(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                    pristine: tuple[Path, Path], case: str) -> None:
    sweep, source = pristine
    out = tmp_path / "out"
    shutil.copytree(source, out)
    store = ResultStore(out)
    key = sorted(store.done_keys())[0]
    before = (source / "runs" / key / "summary.json").read_bytes()
    damage, reason = DAMAGE[case]
    damage(out / "runs" / key)
    good, bad = store.check()
    assert key not in good and reason in bad[key], bad
    # the report reads only the sound run and says the other is damaged
    code, _, err = cli(["sweep", "report", str(out)], capsys)
    assert code == 0, err
    table = pd.read_csv(out / "report" / "runs.csv")
    assert dict(zip(table["key"], table["status"], strict=True)) == {key: "damaged", **{k: "done" for k in good}}
    assert "damaged" in (out / "report" / "report.md").read_text(encoding="utf-8")
    # the next sweep run says so and runs it again, to the same bytes
    code, _, err = cli(["sweep", "run", str(sweep), "--out", str(out), "--scheduler", "synchronous"], capsys)
    assert code == 0, err
    assert "1 stored run(s) failed their checksums and run again" in err and key in err and reason in err, err
    assert "2 runs, 1 already done; 1 to run" in err
    assert store.check() == (good | {key}, {})
    assert (out / "runs" / key / "summary.json").read_bytes() == before


def test_a_run_stored_without_checksums_is_not_trusted(tmp_path: Path, pristine: tuple[Path, Path]) -> None:
    _, source = pristine
    out = tmp_path / "out"
    shutil.copytree(source, out)
    store = ResultStore(out)
    key = sorted(store.done_keys())[0]
    meta = json.loads((out / "runs" / key / "run.json").read_text())
    del meta["files"]
    (out / "runs" / key / "run.json").write_text(json.dumps(meta))
    assert store.check()[1] == {key: "run.json records no checksums (written by an older safestop)"}
