"""Issue 16: every command hardened and consistent. A test per fault, each with the exact input, the
exit status, the single line, and a snapshot showing nothing outside the output folder changed."""

from __future__ import annotations

import hashlib
import json
import os
import re
import stat
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import tomli_w

from cli_support import run_cli
from safestop.cli.main import command
from safestop.io import MARKER, check_out, read_input_file
from safestop.model.builtin import _bellaire

SMALL_SWEEP = """\
name = "tiny"
scenario = "bellaire"
duration_s = 30
record_timing = false
policies = ["baseline"]
seeds = [0]
"""


# --- helpers -----------------------------------------------------------------------------------
def snapshot(folder: Path, leave_out: Path | None = None) -> dict[str, tuple[int, str]]:
    """Every entry under ``folder`` (but ``leave_out``): its mode and a hash of its content."""
    found: dict[str, tuple[int, str]] = {}
    for path in sorted(folder.rglob("*")):
        if leave_out is not None and (path == leave_out or leave_out in path.parents):
            continue
        mode = path.lstat().st_mode
        digest = hashlib.sha256(path.read_bytes()).hexdigest() if stat.S_ISREG(mode) else ""
        found[str(path.relative_to(folder))] = (mode, digest)
    return found


def refused(capsys: pytest.CaptureFixture[str], line: str, *argv: str) -> None:
    """``argv`` exits 2 with exactly ``line`` on stderr, nothing on stdout."""
    code, out, err = run_cli(capsys, *argv)
    assert (code, err) == (2, f"safestop: {line}\n"), (code, err)
    assert out == ""


def scenario_file(folder: Path, filename: str = "sc.toml", **edits: Any) -> Path:
    """The bellaire scenario as TOML with ``section__key=value`` edits (``route__stops__1__dwell_s``)."""
    data = _bellaire()
    for dotted, value in edits.items():
        *path, key = dotted.split("__")
        node: Any = data
        for part in path:
            node = node[int(part)] if part.isdigit() else node.setdefault(part, {})
        node[key] = value
    path = folder / filename
    path.write_text(tomli_w.dumps(data), encoding="utf-8")
    return path


# --- fault 1: --out never deletes what it did not write -----------------------------------------
FOLDER_COMMANDS = {
    "simulate": ["simulate", "--duration", "30", "--figures", "none"],
    "compare": ["compare", "--runs", "2", "--duration", "30", "--policies", "baseline"],
    "reproduce": ["reproduce", "--runs", "2", "--horizons", "5", "--duration", "30", "--no-sensitivity"],
    "sweep run": ["sweep", "run", "SWEEP", "--scheduler", "synchronous"],
}


@pytest.mark.parametrize("name", sorted(FOLDER_COMMANDS))
def test_a_folder_of_user_files_is_refused_and_untouched(tmp_path, capsys, name):
    (tmp_path / "sweep.toml").write_text(SMALL_SWEEP, encoding="utf-8")
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("years of work", encoding="utf-8")
    before = snapshot(tmp_path)
    argv = [str(tmp_path / "sweep.toml") if a == "SWEEP" else a for a in FOLDER_COMMANDS[name]]
    refused(capsys, f"--out {mine} is not empty and holds files safestop did not write; choose a new or empty folder",
            *argv, "--out", str(mine))
    refused(capsys, f"--out {mine} is not empty and holds files safestop did not write; choose a new or empty folder",
            *argv, "--out", str(mine), "--overwrite")
    assert snapshot(tmp_path) == before


def test_sweep_report_refuses_a_folder_of_user_files(tmp_path, capsys):
    (tmp_path / "sweep.toml").write_text(SMALL_SWEEP, encoding="utf-8")
    store = tmp_path / "store"
    assert run_cli(capsys, "sweep", "run", str(tmp_path / "sweep.toml"), "--out", str(store), "--scheduler",
               "synchronous")[0] == 0
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.md").write_text("mine", encoding="utf-8")
    before = snapshot(tmp_path)
    refused(capsys, f"--out {mine} is not empty and holds files safestop did not write; choose a new or empty folder",
            "sweep", "report", str(store), "--out", str(mine))
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize(("out", "shown"), [(".", "."), ("..", ".."), ("", ".")])
def test_out_dot_dotdot_and_empty_are_one_line(tmp_path, capsys, monkeypatch, out, shown):
    work = tmp_path / "work"
    work.mkdir()
    (work / "data.csv").write_text("1,2\n", encoding="utf-8")
    monkeypatch.chdir(work)
    before = snapshot(tmp_path)
    for argv in (FOLDER_COMMANDS["simulate"], FOLDER_COMMANDS["compare"]):
        refused(capsys, f"--out must name a new folder, not {shown!r}", *argv, "--out", out)
    assert snapshot(tmp_path) == before


def test_an_earlier_output_is_replaced_only_with_overwrite(tmp_path, capsys):
    out = tmp_path / "run"
    argv = [*FOLDER_COMMANDS["simulate"], "--out", str(out)]
    assert run_cli(capsys, *argv)[0] == 0
    assert json.loads((out / MARKER).read_text())["command"] == "simulate"
    before = snapshot(tmp_path)
    refused(capsys, f"--out {out} holds an earlier output of `safestop simulate`; add --overwrite to replace it", *argv)
    assert snapshot(tmp_path) == before
    # another command does not take it either
    refused(capsys, f"--out {out} is not empty and holds the output of `safestop simulate`; choose a new or empty "
                    "folder", *FOLDER_COMMANDS["compare"], "--out", str(out), "--overwrite")
    assert run_cli(capsys, *argv, "--seed", "1", "--overwrite")[0] == 0
    assert json.loads((out / "summary.json").read_text())["seed"] == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no temporary, no old copy left


def test_a_read_only_folder_is_neither_replaced_nor_changed(tmp_path, capsys):
    out = tmp_path / "run"
    argv = [*FOLDER_COMMANDS["simulate"], "--out", str(out)]
    assert run_cli(capsys, *argv)[0] == 0
    out.chmod(0o555)
    try:
        before = snapshot(tmp_path)
        refused(capsys, f"--out {out} is read-only; choose another folder", *argv, "--overwrite")
        assert snapshot(tmp_path) == before
        assert stat.S_IMODE(out.stat().st_mode) == 0o555
    finally:
        out.chmod(0o755)


def test_a_sweep_store_belongs_to_one_sweep(tmp_path, capsys):
    first = tmp_path / "first.toml"
    first.write_text(SMALL_SWEEP, encoding="utf-8")
    other = tmp_path / "other.toml"
    other.write_text(SMALL_SWEEP.replace('name = "tiny"', 'name = "other"').replace("[0]", "[1]"), encoding="utf-8")
    store = tmp_path / "store"
    sync = ["--scheduler", "synchronous"]
    assert run_cli(capsys, "sweep", "run", str(first), "--out", str(store), *sync)[0] == 0
    before = snapshot(tmp_path)
    refused(capsys, f"--out {store} holds another sweep (tiny); choose another folder, or add --overwrite to "
                    "replace it", "sweep", "run", str(other), "--out", str(store), *sync)
    assert snapshot(tmp_path) == before
    # the same sweep resumes (nothing left to run), a comment does not make it another sweep
    first.write_text("# the same sweep\n" + SMALL_SWEEP, encoding="utf-8")
    code, out, _ = run_cli(capsys, "sweep", "run", str(first), "--out", str(store), *sync)
    assert code == 0 and "1 of 1 runs done (0 now" in out
    code, out, _ = run_cli(capsys, "sweep", "run", str(other), "--out", str(store), *sync, "--overwrite")
    assert code == 0 and "1 of 1 runs done (1 now" in out
    assert json.loads((store / MARKER).read_text())["name"] == "other"


def test_a_dead_writers_temporaries_are_removed_a_live_ones_kept(tmp_path, capsys):
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    dead, live = child.pid, os.getpid()
    (tmp_path / f".run.{dead}.abc.tmp").mkdir()
    (tmp_path / f".run.{dead}.abc.tmp" / "trajectory.parquet").write_bytes(b"half")
    (tmp_path / f".run.old-{dead}").mkdir()
    (tmp_path / f".run.{live}.def.tmp").mkdir()
    (tmp_path / ".notes.txt").write_text("not a temporary", encoding="utf-8")
    assert run_cli(capsys, *FOLDER_COMMANDS["simulate"], "--out", str(tmp_path / "run"))[0] == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([".notes.txt", f".run.{live}.def.tmp", "run"])


def test_outputs_get_the_umask_permissions(tmp_path, capsys):
    old = os.umask(0o022)
    try:
        assert run_cli(capsys, "simulate", "--duration", "30", "--out", str(tmp_path / "run"))[0] == 0
    finally:
        os.umask(old)
    out = tmp_path / "run"
    assert stat.S_IMODE(out.stat().st_mode) == 0o755
    assert {stat.S_IMODE(p.stat().st_mode) for p in out.iterdir()} == {0o644}
    (tmp_path / "sweep.toml").write_text(SMALL_SWEEP, encoding="utf-8")
    old = os.umask(0o022)
    try:
        assert run_cli(capsys, "sweep", "run", str(tmp_path / "sweep.toml"), "--out", str(tmp_path / "store"),
                   "--scheduler", "synchronous")[0] == 0
    finally:
        os.umask(old)
    (key,) = (tmp_path / "store" / "runs").iterdir()
    assert stat.S_IMODE(key.stat().st_mode) == 0o755
    assert {stat.S_IMODE(p.stat().st_mode) for p in key.iterdir()} == {0o644}


def test_gtfs_import_refuses_a_file_it_did_not_write(tmp_path, capsys):
    feed = Path(__file__).parent / "data" / "gtfs" / "cairns-translink-2014.zip"
    target = tmp_path / "route.toml"
    target.write_text("# my own notes\n", encoding="utf-8")
    before = snapshot(tmp_path)
    refused(capsys, f"--out {target} exists and is not a file that `safestop gtfs import` wrote; choose a new file",
            "gtfs", "import", str(feed), "--route", "112", "--out", str(target), "--overwrite")
    target.write_text("# safestop scenario imported from a GTFS feed with `safestop gtfs import`.\n", encoding="utf-8")
    before = snapshot(tmp_path)
    refused(capsys, f"--out {target} holds an earlier output of `safestop gtfs import`; add --overwrite to replace it",
            "gtfs", "import", str(feed), "--route", "112", "--out", str(target))
    assert snapshot(tmp_path) == before


def test_check_out_refuses_the_working_folder_and_its_parents(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    from safestop.errors import ConfigError

    for target in (tmp_path, tmp_path.parent, Path("sub/..")):
        with pytest.raises(ConfigError) as info:
            check_out(target, "simulate")
        assert info.value.field == "out"


# --- fault 2: numbers that are not numbers, or absurd -------------------------------------------
NUMBERS = {
    "inf": ({"route__loop_length_m": float("inf")}, "`route.loop_length_m` must be a finite number, got inf"),
    "nan in a cdf": ({"demand__cdf": [0.14, float("nan"), 0.97, 0.99, 1.0]},
                     "`demand.cdf[1]` must be a finite number, got nan"),
    "1e300": ({"route__loop_length_m": 1e300}, "`route.loop_length_m` must be less than or equal to 1e+06, got 1e+300"),
    "23 digits": ({"timetable__service_span_s": 10**22},
                  "`timetable.service_span_s` must be less than or equal to 604800, got 10000000000000000000000"),
    "demand scale 1e9": ({"demand__scale": 1e9}, "`demand.scale` must be less than or equal to 100, got 1e+09"),
}


@pytest.mark.parametrize("case", sorted(NUMBERS))
def test_numbers_are_finite_and_bounded(tmp_path, capsys, case):
    edits, message = NUMBERS[case]
    path = scenario_file(tmp_path, **edits)
    before = snapshot(tmp_path)
    refused(capsys, f"{path}: {message}", "scenario", "validate", str(path))
    refused(capsys, f"{path}: {message}", "simulate", "--scenario", str(path), "--out", str(tmp_path / "run"))
    assert snapshot(tmp_path) == before


def test_a_million_stops_are_refused(tmp_path, capsys):
    stops = [{"name": f"s{i}", "position_m": float(i * 20), "dwell_s": 1} for i in range(600)]
    path = scenario_file(tmp_path, route__stops=stops, route__loop_length_m=12_000.0)
    refused(capsys, f"{path}: `route.stops` must have at most 500 entries, got 600", "scenario", "validate", str(path))


def test_a_run_that_does_not_fit_in_memory_is_refused_before_it_starts(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("safestop.model.limits.available_memory_bytes", lambda: 512 * 2**20)
    path = scenario_file(tmp_path, timetable__service_span_s=604_800)
    before = snapshot(tmp_path)
    code, out, err = run_cli(capsys, "simulate", "--scenario", str(path), "--duration", "604800", "--out",
                         str(tmp_path / "run"))
    assert code == 2 and err.count("\n") == 1 and out == ""
    assert err.startswith("safestop: a run of bellaire would need about ")
    assert err.endswith(" of memory (604800 s x 4 stops x 1 bus(es)), more than the 512.0 MiB available; shorten "
                        "the duration, or use fewer workers\n")
    assert snapshot(tmp_path) == before


# --- fault 3: wrong types ------------------------------------------------------------------------
TYPES = {
    'dwell_s = "20"': ({"route__stops__1__dwell_s": "20"}, "`route.stops[1].dwell_s` must be an integer, got '20'"),
    'loop_length_m = "2400"': ({"route__loop_length_m": "2400"}, "`route.loop_length_m` must be a number, got '2400'"),
    'horizon_s = "5"': ({"controller__horizon_s": "5"}, "`controller.horizon_s` must be an integer, got '5'"),
    "capacity = true": ({"boarding__capacity": True}, "`boarding.capacity` must be an integer, got true"),
    "dwell_s = true": ({"route__stops__1__dwell_s": True}, "`route.stops[1].dwell_s` must be an integer, got true"),
}


@pytest.mark.parametrize("case", sorted(TYPES))
def test_a_string_or_bool_where_a_number_belongs_names_the_field(tmp_path, capsys, case):
    edits, message = TYPES[case]
    path = scenario_file(tmp_path, **edits)
    before = snapshot(tmp_path)
    refused(capsys, f"{path}: {message}", "scenario", "validate", str(path))
    assert snapshot(tmp_path) == before


def test_an_integer_where_a_real_belongs_is_fine(tmp_path, capsys):
    path = scenario_file(tmp_path, route__loop_length_m=2400)
    assert "loop_length_m = 2400\n" in path.read_text()
    code, out, _ = run_cli(capsys, "scenario", "validate", str(path))
    assert code == 0 and out.startswith("ok: ")


def test_a_sweep_duration_as_text_names_the_field(tmp_path, capsys):
    path = tmp_path / "sweep.toml"
    path.write_text(SMALL_SWEEP.replace("duration_s = 30", 'duration_s = "300"'), encoding="utf-8")
    before = snapshot(tmp_path)
    refused(capsys, f"{path}: `duration_s` must be an integer, got '300'", "sweep", "validate", str(path))
    refused(capsys, f"{path}: `duration_s` must be an integer, got '300'", "sweep", "run", str(path), "--out",
            str(tmp_path / "store"))
    assert snapshot(tmp_path) == before


def test_file_errors_carry_the_field_path(tmp_path):
    from safestop.cli.sweep import load_sweep
    from safestop.errors import ConfigError, ScenarioError
    from safestop.model.builtin import load_scenario

    with pytest.raises(ScenarioError) as info:
        load_scenario(str(scenario_file(tmp_path, route__stops__1__dwell_s="20")))
    assert info.value.path == "route.stops[1].dwell_s"
    with pytest.raises(ScenarioError) as info:
        load_scenario(str(scenario_file(tmp_path, route__stops__2__position_m=2500.0)))
    assert info.value.path == "route.stops[2].position_m"
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(SMALL_SWEEP.replace("duration_s = 30", 'duration_s = "300"'), encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_sweep(sweep)
    assert info.value.path == "duration_s"


def test_library_dicts_keep_their_conversions():
    from safestop.model.scenario import Scenario

    data = _bellaire()
    data["route"]["stops"][1]["dwell_s"] = "20"
    assert Scenario.from_dict(data).route.stops[1].dwell_s == 20


# --- fault 4: slow or hanging input -------------------------------------------------------------
def test_a_100_kb_name_is_refused_at_once(tmp_path, capsys):
    path = scenario_file(tmp_path, name="x" * 100_000)
    start = time.perf_counter()
    refused(capsys, f"{path}: `name` must be at most 200 characters, got a text of 100000 characters",
            "scenario", "validate", str(path))
    assert time.perf_counter() - start < 5


def test_a_long_description_prints_in_linear_time(tmp_path, capsys):
    # Rich's highlighter was the quadratic step: 20 000 characters took 3 s, 100 000 over a minute
    path = scenario_file(tmp_path, description="y" * 10_000)
    start = time.perf_counter()
    code, out, _ = run_cli(capsys, "scenario", "show", str(path))
    assert code == 0 and "y" * 10_000 in out
    assert time.perf_counter() - start < 5


def test_a_file_over_the_size_limit_is_refused_before_it_is_read(tmp_path, capsys):
    path = tmp_path / "big.toml"
    path.write_bytes(b"# " + b"x" * (5 * 2**20) + b"\n")
    refused(capsys, f"{path}: cannot read: 5.0 MiB is over the limit of 4 MiB for an input file",
            "scenario", "validate", str(path))
    refused(capsys, f"{path}: cannot read: 5.0 MiB is over the limit of 4 MiB for an input file",
            "sweep", "validate", str(path))


def test_a_fifo_and_a_folder_are_refused_without_blocking(tmp_path):
    fifo = tmp_path / "pipe.toml"
    os.mkfifo(fifo)
    (tmp_path / "dir.toml").mkdir()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    for target, kind in ((fifo, "not a regular file (a pipe, socket or device)"), (tmp_path / "dir.toml", "a folder")):
        for cmd in (["scenario", "validate"], ["sweep", "validate"]):
            done = subprocess.run([sys.executable, "-m", "safestop.cli.main", *cmd, str(target)], capture_output=True,
                                  text=True, timeout=60, env=env)
            assert (done.returncode, done.stderr) == (2, f"safestop: {target}: cannot read: it is {kind}\n")


def test_read_input_file_accepts_a_byte_order_mark(tmp_path):
    path = tmp_path / "a.toml"
    path.write_bytes(b"\xef\xbb\xbfname = 'x'\n")
    assert read_input_file(path) == "name = 'x'\n"


# --- fault 7: other refusals ---------------------------------------------------------------------
def test_compare_with_one_run_is_refused(tmp_path, capsys):
    before = snapshot(tmp_path)
    refused(capsys, "--runs must be from 2 to 1000 (a 95% confidence interval needs two runs), got 1",
            "compare", "--runs", "1", "--out", str(tmp_path / "cmp"))
    refused(capsys, "--runs must be from 2 to 1000 (a 95% confidence interval needs two runs), got 1",
            "reproduce", "--runs", "1", "--out", str(tmp_path / "rep"))
    assert snapshot(tmp_path) == before


def test_a_scenario_and_a_sweep_with_a_byte_order_mark_are_read(tmp_path, capsys):
    path = scenario_file(tmp_path)
    path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes())
    code, out, _ = run_cli(capsys, "scenario", "validate", str(path))
    assert code == 0 and out.startswith("ok: ")
    sweep = tmp_path / "sweep.toml"
    sweep.write_bytes(b"\xef\xbb\xbf" + SMALL_SWEEP.encode())
    code, out, _ = run_cli(capsys, "sweep", "validate", str(sweep))
    assert code == 0 and out.startswith("ok: ")


def test_a_duration_past_the_service_is_refused_without_allow_idle(tmp_path, capsys):
    out = tmp_path / "run"
    before = snapshot(tmp_path)
    line = ("--duration 9000 s runs past the end of the last trip at 4095 s: every bus stands parked for the last "
            "4905 s; add --allow-idle to run it anyway")
    refused(capsys, line, "simulate", "--duration", "9000", "--out", str(out))
    refused(capsys, line, "compare", "--runs", "2", "--policies", "baseline", "--scenario", "bellaire",
            "--duration", "9000", "--out", str(out))
    assert snapshot(tmp_path) == before
    code, _, err = run_cli(capsys, "simulate", "--duration", "9000", "--figures", "none", "--allow-idle",
                           "--out", str(out))
    assert code == 0
    assert err == ("safestop: warning: --duration 9000 s runs past the end of the last trip at 4095 s: every bus "
                   "stands parked for the last 4905 s\n")


def test_a_sweep_past_the_service_needs_allow_idle(tmp_path, capsys):
    path = tmp_path / "sweep.toml"
    path.write_text(SMALL_SWEEP.replace("duration_s = 30", "duration_s = 9000"), encoding="utf-8")
    refused(capsys, f"{path}: `base` point 0: `duration_s` 9000 s runs past the end of the last trip at 4095 s: every "
                    "bus stands parked for the last 4905 s; set `allow_idle = true` to run it anyway",
            "sweep", "validate", str(path))
    path.write_text(SMALL_SWEEP.replace("duration_s = 30", "duration_s = 9000\nallow_idle = true"), encoding="utf-8")
    assert run_cli(capsys, "sweep", "validate", str(path))[0] == 0


# --- consistency -----------------------------------------------------------------------------------
def _paths(cmd: Any, prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    out = [prefix]
    for name, sub in getattr(cmd, "commands", {}).items():
        out += _paths(sub, (*prefix, name))
    return out


def test_every_command_has_h_and_version(capsys):
    from importlib.metadata import version

    paths = _paths(command())
    assert ("simulate",) in paths and ("sweep", "run") in paths and ("gtfs", "import") in paths
    for path in paths:
        code, out, _ = run_cli(capsys, *path, "-h")
        assert code == 0 and out.startswith("Usage: safestop"), path
        assert "…" not in out, path  # plain help wraps, never cuts
        code, out, _ = run_cli(capsys, *path, "--version")
        assert (code, out) == (0, f"safestop {version('safestop')}\n"), path


def test_flags_mean_the_same_everywhere(capsys):
    helps = {name: run_cli(capsys, name, "-h")[1] for name in ("simulate", "compare", "reproduce")}
    for name, text in helps.items():
        for flag in ("--seed", "--duration", "--figures", "--out", "--overwrite", "--allow-idle"):
            assert flag in text, (name, flag)
    assert "--horizon " in helps["simulate"] and "--horizon " in helps["compare"]
    assert "--seed-base" not in helps["reproduce"] and "--run-figures" not in helps["reproduce"]
    assert "baseline,lookahead,no-control,forward-headway,two-way,self-coordinating,lookahead-headway" in \
        helps["compare"]
    refused(capsys, "No such option: --seed-base (Possible options: --seed)", "reproduce", "--seed-base", "3")


def test_messages_name_the_field_in_the_users_words(tmp_path, capsys):
    from safestop.errors import ConfigError
    from safestop.policies import make_policy

    with pytest.raises(ConfigError) as info:
        make_policy("baseline", gian=1)
    assert info.value.field == "policy" and "__init__" not in str(info.value)
    assert info.value.worded({"policy": "--policy"}) == "--policy baseline: unknown parameter 'gian'; known: none"
    path = scenario_file(tmp_path, route__stops=[{"name": "depot", "position_m": 0.0, "dwell_s": 0}])
    refused(capsys, f"{path}: `route.stops` must have at least 2 entries, got 1", "scenario", "validate", str(path))


def test_tables_are_plain_columns_when_piped(capsys):
    code, out, _ = run_cli(capsys, "sweep", "list")
    assert code == 0 and "…" not in out
    header, row = out.splitlines()[:2]
    assert header.split() == ["sweep", "description", "size"]
    assert "one at a time, against the timetable-following baseline." in row
    code, out, _ = run_cli(capsys, "scenario", "list")
    assert code == 0 and "…" not in out and "bellaire-peak" in out


def test_compare_prints_its_table_whole(tmp_path, capsys):
    code, out, _ = run_cli(capsys, "compare", "--runs", "2", "--duration", "60", "--policies", "baseline,no-control",
                       "--no-timing", "--out", str(tmp_path / "cmp"))
    assert code == 0 and "…" not in out
    assert out.splitlines()[1].split("  ")[0] == "policy"


def test_quick_cli_imports_no_heavy_module(tmp_path):
    """``safestop --help`` and ``scenario validate`` import none of numba, pandas, matplotlib, dask."""
    path = scenario_file(tmp_path)
    code = ("import sys\nfrom safestop.cli.main import main\n"
            "for argv in (['--help'], ['scenario', 'validate', sys.argv[1]]):\n"
            "    try:\n        main(argv)\n    except SystemExit as exc:\n        assert not exc.code, exc.code\n"
            "heavy = sorted(m for m in sys.modules if m.split('.')[0] in ('numba', 'pandas', 'matplotlib', 'dask'))\n"
            "print('HEAVY', heavy)\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    done = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=120,
                          env=env)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines()[-1] == "HEAVY []"
    import safestop

    assert "simulate" in safestop.__all__ and callable(safestop.simulate)


def test_a_table_on_a_narrow_terminal_wraps_instead_of_cutting(monkeypatch):
    import io

    from safestop.console import print_table

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    monkeypatch.setenv("COLUMNS", "40")
    screen = Terminal()
    print_table(("policy", "description"), [("forward-headway", "hold max(0, slack + gain (H - forward headway))"),
                                           ("[bold]x", "a name is text, not markup")], stream=screen)
    text = re.sub(r"\x1b\[[0-9;]*m", "", screen.getvalue())  # the terminal's styles aside
    assert "…" not in text and "[bold]x" in text
    assert max(len(line) for line in text.splitlines()) <= 40
    words = " ".join(line.strip("│┃┏┓┗┛━─┡┩└┘┌┐ ") for line in text.splitlines()).split()
    for word in ("forward-headway", "slack", "headway))", "markup"):
        assert any(word in w for w in words), word
