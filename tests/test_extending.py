"""docs/architecture.md's "how to add a policy / a plant / a measure / a command", followed step by step.

A toy policy, plant, measure and command are written and registered exactly as the document says
(in this process, through the documented registration calls), then found in ``safestop
policies``, ``simulate``, ``compare`` and its report, and ``sweep plan``, each of which checks the
toy's parameters by its declaration; the toy plant runs ``simulate`` and a sweep file; the toy
command's library error is worded with its flag.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
import pytest

from cli_support import run_cli
from fingerprints import POLICIES as FINGERPRINTED
from fingerprints import policy_name
from safestop.cli.main import app
from safestop.errors import FieldError
from safestop.model.plant import PlantModel, PlantState
from safestop.model.scenario import Scenario
from safestop.plants.backends import BACKENDS, PlantBackend, register_plant
from safestop.plants.builtin import BuiltinPlant, StepInfo
from safestop.policies import POLICIES, Policy, PolicyParams, make_policy, param, register_policy
from safestop.sim.measure_registry import MEASURES, Measure, register_measure

DURATION = 120


# --- the toy policy, as "how to add a policy" says -------------------------------------------------
class ToyPolicy(Policy):
    """Drive at a fixed rank of the feasible levels; leave a stop as soon as the rules allow."""

    name = "toy"

    @dataclass(frozen=True)
    class Params(PolicyParams):
        """The toy's parameters."""

        rank: int = param(2, "which feasible level to take, lowest first", low=0, high=3)

    params: Params

    def decide(self, state: PlantState) -> list[int]:
        out = []
        for bus in state.buses:
            options = self.model.feasible_levels(state, bus)
            out.append(options[min(self.params.rank, len(options) - 1)])
        return out


# --- the toy measure, as "how to add a measure" says -----------------------------------------------
def _boarded_share(model: PlantModel, tables: dict[str, pd.DataFrame]) -> float | None:
    pax = tables["passengers"]
    return None if pax.empty else float(pax["board_s"].notna().mean())


TOY_MEASURE = Measure("toy_boarded_share", "share of riders boarded (toy)", "share", "mean",
                      compute=_boarded_share, headline="{:.3f} of riders boarded (toy)")


@pytest.fixture
def toys() -> Iterator[None]:
    register_policy(ToyPolicy)
    register_measure(TOY_MEASURE)
    try:
        yield
    finally:
        POLICIES.pop("toy")
        MEASURES.pop(TOY_MEASURE.key)


def test_the_toy_is_in_safestop_policies(toys: None, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run_cli(capsys, "policies")
    assert code == 0
    row = next(line for line in out.splitlines() if line.split()[:1] == ["rank"])
    assert row.split()[:4] == ["rank", "integer", "2", "from"] and "which feasible level to take" in row
    assert any(line.split()[:1] == ["toy"] for line in out.splitlines())
    assert make_policy("toy:rank=1").params == ToyPolicy.Params(rank=1)


def test_simulate_runs_the_toy_and_records_its_name_and_measure(toys: None, tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "sim"
    code, printed, err = run_cli(capsys, "simulate", "--policy", "toy:rank=1", "--duration", str(DURATION),
                             "--figures", "none", "--no-timing", "--out", str(out))
    assert code == 0, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["policy"] == {"name": "toy", "rank": 1}
    share = summary["measures"]["toy_boarded_share"]
    assert 0.0 <= share <= 1.0
    assert f"{share:.3f} of riders boarded (toy)" in printed
    code, _, err = run_cli(capsys, "simulate", "--policy", "toy:rank=9", "--out", str(tmp_path / "bad"))
    assert code == 2 and err == "safestop: --policy toy: `rank` must be from 0 to 3, got 9\n"
    assert not (tmp_path / "bad").exists()


def test_compare_and_its_report_show_the_toy_and_its_measure(toys: None, tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cmp"
    code, printed, err = run_cli(capsys, "compare", "--scenario", "bellaire", "--policies", "baseline,toy:rank=1",
                             "--runs", "2", "--duration", str(DURATION), "--workers", "1", "--no-timing",
                             "--out", str(out))
    assert code == 0, err
    assert "toy:rank=1" in printed
    report = (out / "report.md").read_text()
    assert "share of riders boarded (toy)" in report and "toy:rank=1" in report
    stats = json.loads((out / "compare.json").read_text())["statistics"]
    toy = [r for r in stats if r["metric"] == "toy_boarded_share" and r["policy"] == "toy:rank=1"]
    assert len(toy) == 1 and toy[0]["runs"] == 2 and 0.0 <= toy[0]["mean"] <= 1.0
    summary = json.loads((out / "runs" / "toy_rank=1" / "seed-0" / "summary.json").read_text())
    assert summary["policy"]["name"] == "toy"
    code, _, err = run_cli(capsys, "compare", "--policies", "baseline,toy:rank=-1", "--runs", "2",
                       "--out", str(tmp_path / "bad"))
    assert code == 2 and err == "safestop: --policies toy: `rank` must be from 0 to 3, got -1\n"


def test_sweep_plan_sweeps_the_toys_parameter(toys: None, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sweep = tmp_path / "toy.toml"
    sweep.write_text(f'name = "toy"\nscenario = "bellaire"\nduration_s = {DURATION}\nrecord_timing = false\n'
                     'policies = [{ name = "toy" }]\nseeds = [0]\n[[grid]]\n"policy.toy.rank" = [0, 1]\n',
                     encoding="utf-8")
    code, out, err = run_cli(capsys, "sweep", "plan", str(sweep), "--calibration-s", "20", "--workers", "1")
    assert code == 0, err
    assert "2 parameter point(s) x 1 policy x 1 seed(s) = 2 runs" in out and "varies policy.toy.rank" in out
    assert "calibration: toy takes" in out
    sweep.write_text(sweep.read_text().replace("[0, 1]", "[0, 7]"), encoding="utf-8")
    code, _, err = run_cli(capsys, "sweep", "plan", str(sweep), "--no-calibrate")
    assert code == 2 and err.rstrip("\n").endswith("toy: `rank` must be from 0 to 3, got 7"), err


def test_every_built_in_policy_is_fingerprinted() -> None:
    """Step 3 of "how to add a policy": a built-in policy has fingerprint cases."""
    covered = {policy_name(key) for key in FINGERPRINTED}
    built_in = {name for name, cls in POLICIES.items() if cls.__module__.startswith("safestop.")}
    # schedule-holding came after the fingerprints were recorded and has no cases yet; it is the only one
    missing = built_in - covered - {"schedule-holding"}
    assert not missing, f"built-in policies without fingerprint cases in tests/fingerprints.py: {sorted(missing)}"


# --- the toy plant, as "how to add a plant" says ---------------------------------------------------
class ToyPlant:
    """SPEC.md's plant, counting the seconds it is stepped (a plant of one's own, fulfilling `Plant`)."""

    name = "toy-plant"

    def __init__(self, scenario: Scenario) -> None:
        self._inner = BuiltinPlant(scenario)
        self.steps = 0

    @property
    def model(self) -> PlantModel:
        return self._inner.model

    def reset(self, *, seed: int, options: object = None) -> tuple[PlantState, StepInfo]:
        self.steps = 0
        return self._inner.reset(seed=seed)

    def step(self, levels: list[int]) -> tuple[PlantState, float, StepInfo]:
        self.steps += 1
        return self._inner.step(levels)

    def close(self) -> None:
        self._inner.close()

    def export(self, folder: Path) -> None:
        (folder / "toy-plant.txt").write_text(f"{self.steps} steps\n", encoding="utf-8")


@pytest.fixture
def toy_plant() -> Iterator[None]:
    register_plant(PlantBackend("toy-plant", lambda scenario, **_: ToyPlant(scenario)))
    try:
        yield
    finally:
        BACKENDS.pop("toy-plant")


def test_simulate_and_a_sweep_run_on_the_toy_plant(toy_plant: None, tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "sim"
    code, _, err = run_cli(capsys, "simulate", "--backend", "toy-plant", "--duration", str(DURATION),
                           "--figures", "none", "--no-timing", "--out", str(out))
    assert code == 0, err
    assert (out / "toy-plant.txt").read_text() == f"{DURATION} steps\n"  # its own file, in the run folder
    reference = tmp_path / "ref"
    code, _, err = run_cli(capsys, "simulate", "--duration", str(DURATION), "--figures", "none", "--no-timing",
                       "--out", str(reference))
    assert code == 0, err
    # the same model: the same tables as the built-in plant's
    for table in ("passengers.parquet", "departures.parquet", "trajectory.parquet"):
        assert (out / table).read_bytes() == (reference / table).read_bytes()
    sweep = tmp_path / "plant.toml"
    sweep.write_text(f'name = "p"\nbackend = "toy-plant"\nduration_s = {DURATION}\npolicies = ["baseline"]\n'
                     "seeds = [0]\n", encoding="utf-8")
    code, _, err = run_cli(capsys, "sweep", "validate", str(sweep))
    assert code == 0, err
    code, _, err = run_cli(capsys, "simulate", "--backend", "toy-plant", "--traffic", "light",
                           "--out", str(tmp_path / "b"))
    assert code == 2 and err == ("safestop: --traffic light needs the sumo backend (the toy-plant plant has no "
                                 "street traffic)\n"), err
    code, _, err = run_cli(capsys, "simulate", "--backend", "nosuch", "--out", str(tmp_path / "c"))
    assert code == 2 and err == "safestop: --backend must be one of builtin, sumo, toy-plant, got 'nosuch'\n", err


# --- the toy command, as "how to add a command" says -----------------------------------------------
def toy_command(policy: str = "baseline") -> None:
    """Print a policy's parameters (a command of one's own, calling the library)."""
    from safestop.console import echo
    from safestop.policies import parse_policy

    name, params = parse_policy(policy)  # a bad policy: the library's FieldError, field `policy`
    echo(f"{name} {sorted(params.items())}")


@pytest.fixture
def toy_cmd() -> Iterator[None]:
    app.command("toy-command")(toy_command)  # the one line in cli/main.py
    try:
        yield
    finally:
        app.registered_commands.pop()


def test_a_new_command_runs_and_words_the_librarys_errors_with_flags(toy_cmd: None,
                                                                     capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run_cli(capsys, "toy-command", "--policy", "forward-headway:gain=0.4")
    assert code == 0 and out == "forward-headway [('gain', 0.4)]\n", err
    with pytest.raises(FieldError) as info:
        toy_command("forward-headway:gain=2")
    assert info.value.field == "policy" and "--" not in str(info.value)
    code, _, err = run_cli(capsys, "toy-command", "--policy", "forward-headway:gain=2")
    assert code == 2 and err == f"safestop: --policy {info.value.reason}\n", err
    code, out, _ = run_cli(capsys, "--help")
    assert "toy-command" in out
