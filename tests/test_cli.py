"""The command line: bad input is one line on stderr and exit 2 with nothing written; the scenario commands."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import tomli_w

from cli_support import run_cli
from safestop.model.builtin import BUILTIN_SCENARIOS, _bellaire, builtin_scenario
from safestop.model.scenario import Scenario


def assert_one_line_error(code: int, err: str, *names: str) -> None:
    assert code == 2
    assert err.endswith("\n") and err.count("\n") == 1, f"not one line: {err!r}"
    assert "Traceback" not in err and err.startswith("safestop: ")
    for name in names:
        assert name in err, f"{name!r} not named in {err!r}"


def _bad(**edit: Any) -> dict[str, Any]:
    data = _bellaire()
    for dotted, value in edit.items():
        *path, key = dotted.split("__")
        node: Any = data
        for part in path:
            node = node[int(part)] if part.isdigit() else node[part]
        if value is None:
            del node[key]
        else:
            node[key] = value
    return data


BAD_FILES = {
    "malformed TOML": ('name = "x"\n[route\nloop_length_m = 2400\n', ["not valid TOML", "line 2"]),
    "unknown key": (_bad(boarding__doors=3), ["unknown key", "boarding.doors"]),
    "wrong type": (_bad(route__loop_length_m="long"), ["route.loop_length_m", "must be a number", "'long'"]),
    "out of range": (_bad(boarding__capacity=0), ["boarding.capacity", "greater than or equal to 1", "got 0"]),
    "stop beyond the loop": (_bad(route__stops__2__position_m=2500.0),
                             ["route.stops[2].position_m", "below the loop length 2400", "got 2500"]),
    "cdf not ending at 1": (_bad(demand__cdf=[0.1, 0.2, 0.3, 0.4, 0.5]), ["demand.cdf", "must end at 1", "got 0.5"]),
    "missing section": (_bad(speed=None), ["missing key", "speed"]),
    "missing field": (_bad(route__stops__1__position_m=None), ["missing key", "route.stops[1].position_m"]),
}


def _write(tmp_path: Path, content: str | dict[str, Any]) -> Path:
    path = tmp_path / "bad.toml"
    path.write_text(content if isinstance(content, str) else tomli_w.dumps(content), encoding="utf-8")
    return path


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_a_bad_scenario_file_is_one_line_and_exit_2(tmp_path, capsys, case):
    content, names = BAD_FILES[case]
    path = _write(tmp_path, content)
    code, out, err = run_cli(capsys, "scenario", "validate", str(path))
    assert_one_line_error(code, err, str(path), *names)
    assert out == ""
    code, out, err = run_cli(capsys, "simulate", "--scenario", str(path), "--duration", "60",
                             "--out", str(tmp_path / "run"))
    assert_one_line_error(code, err, *names)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]  # no output folder, no temporary left


def test_a_missing_or_unreadable_scenario_file(tmp_path, capsys):
    code, _, err = run_cli(capsys, "scenario", "validate", str(tmp_path / "absent.toml"))
    assert_one_line_error(code, err, "absent.toml", "neither a built-in", "nor an existing file")
    (tmp_path / "folder.toml").mkdir()
    code, _, err = run_cli(capsys, "scenario", "show", str(tmp_path / "folder.toml"))
    assert_one_line_error(code, err, "folder.toml", "cannot read")


BAD_FLAGS = {
    "unknown flag": (["--colour", "red"], ["--colour"]),
    "negative seed": (["--seed", "-1"], ["--seed"]),
    "seed not a number": (["--seed", "one"], ["--seed"]),
    "duration not a number": (["--duration", "abc"], ["--duration"]),
    "zero duration": (["--duration", "0"], ["--duration"]),
    "unknown policy": (["--policy", "teleport"], ["--policy", "teleport", "baseline"]),
    "unknown scenario": (["--scenario", "atlantis"], ["scenario", "'atlantis'", "bellaire"]),
    "horizon not a number": (["--horizon", "soon"], ["--horizon", "'soon'"]),
    "horizon zero": (["--horizon", "0"], ["--horizon", "got 0"]),
    "horizon too long": (["--horizon", "601"], ["--horizon", "got 601"]),
}


@pytest.mark.parametrize("case", sorted(BAD_FLAGS))
def test_a_bad_flag_is_one_line_and_exit_2(tmp_path, capsys, case):
    flags, names = BAD_FLAGS[case]
    code, out, err = run_cli(capsys, "simulate", "--duration", "60", "--out", str(tmp_path / "run"), *flags)
    assert_one_line_error(code, err, *names)
    assert list(tmp_path.iterdir()) == []


def test_an_out_path_that_is_a_file(tmp_path, capsys):
    (tmp_path / "taken").write_text("mine", encoding="utf-8")
    code, _, err = run_cli(capsys, "simulate", "--duration", "30", "--figures", "none",
                           "--out", str(tmp_path / "taken"))
    assert_one_line_error(code, err, "--out", "not a folder")
    assert (tmp_path / "taken").read_text(encoding="utf-8") == "mine"


def test_an_unknown_command(capsys):
    code, _, err = run_cli(capsys, "teleport")
    assert_one_line_error(code, err, "teleport")


@pytest.mark.parametrize("name", sorted(BUILTIN_SCENARIOS))
def test_scenario_export_revalidates_and_round_trips(tmp_path, capsys, name):
    code, out, err = run_cli(capsys, "scenario", "export", name)
    assert code == 0 and err == ""
    assert Scenario.from_toml(out) == builtin_scenario(name)
    path = tmp_path / f"{name}.toml"
    path.write_text(out, encoding="utf-8")
    code, out, _ = run_cli(capsys, "scenario", "validate", str(path))
    assert code == 0 and " ".join(out.split()).startswith(f"ok: {path} is a valid scenario")  # Rich wraps long lines
    code, again, _ = run_cli(capsys, "scenario", "export", str(path))  # a file exports to itself
    assert code == 0 and again == path.read_text(encoding="utf-8")


def test_an_edited_export_runs(tmp_path, capsys):
    _, text, _ = run_cli(capsys, "scenario", "export", "bellaire")
    path = tmp_path / "edited.toml"
    path.write_text(text.replace("capacity = 100", "capacity = 12"), encoding="utf-8")
    code, out, _ = run_cli(capsys, "scenario", "validate", str(path))
    assert code == 0
    assert Scenario.from_toml(path.read_text(encoding="utf-8")).boarding.capacity == 12


def test_scenario_show(capsys):
    code, out, err = run_cli(capsys, "scenario", "show", "bellaire")
    assert code == 0 and err == ""
    for text in ("bellaire", "loop 2400 m", "round trip 585 s", "Depot", "Stop 3", "1800", "capacity 100"):
        assert text in out, text


def test_scenario_list(capsys):
    code, out, _ = run_cli(capsys, "scenario", "list")
    assert code == 0
    for name in BUILTIN_SCENARIOS:
        assert name in out


def test_simulate_writes_the_run_folder(tmp_path, capsys):
    code, out, err = run_cli(capsys, "simulate", "--scenario", "bellaire", "--seed", "3", "--duration", "300",
                             "--no-timing", "--out", str(tmp_path / "run"))
    assert code == 0 and err == ""
    assert f"wrote {tmp_path / 'run'}" in " ".join(out.split())
    names = {p.name for p in (tmp_path / "run").iterdir()}
    assert {"scenario.toml", "summary.json", "trajectory.parquet", "passengers.parquet", "stops.parquet",
            "departures.parquet", "position.png", "waiting.png"} <= names
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # the temporary folder was renamed into place


def test_simulate_is_byte_identical_across_invocations(tmp_path, capsys):
    for name in ("a", "b"):
        code, _, _ = run_cli(capsys, "simulate", "--scenario", "bellaire-4bus", "--seed", "9", "--duration", "400",
                             "--no-timing", "--figures", "none", "--out", str(tmp_path / name))
        assert code == 0
    for path in sorted((tmp_path / "a").iterdir()):
        assert path.read_bytes() == (tmp_path / "b" / path.name).read_bytes(), path.name
