"""Killed and interrupted commands: no worker outlives its parent, no temporary outlives the next run, resumed = whole.

Real subprocesses of ``python -m safestop.cli.main``, killed with SIGKILL at random (seeded) moments,
a few times each, on small runs so that the whole file takes well under a minute.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import psutil
import pytest

from safestop.experiments.compare.run import compare, parse_policies
from safestop.experiments.reproduce.run import ReproduceConfig, reproduce
from safestop.model.builtin import builtin_scenario

ORPHAN_LIMIT_S = 5.0
REPRODUCE = ["--runs", "2", "--horizons", "4", "--duration", "60", "--no-timing", "--no-sensitivity", "--workers",
             "2", "--figures", "none"]
COMPARE = ["--scenario", "bellaire", "--policies", "baseline,lookahead", "--runs", "3", "--duration", "300",
           "--no-timing", "--workers", "2", "--figures", "none"]
TIMING_COLUMNS = {"wall_s", "cpu_s"}


# The command as a terminal's foreground job runs it: Ctrl-C raises KeyboardInterrupt. A process
# started with SIGINT ignored (the suite run as a background job: a shell ignores SIGINT in its
# background jobs, and every child inherits that) rightly keeps ignoring it, so the child is given
# Python's own handler first, whatever the suite inherited.
_AS_A_FOREGROUND_JOB = ("import runpy, signal; signal.signal(signal.SIGINT, signal.default_int_handler); "
                        "runpy.run_module('safestop.cli.main', run_name='__main__', alter_sys=True)")


def _start(argv: list[str], cwd: Path) -> subprocess.Popen[bytes]:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).parents[1] / "src"),
                                                        os.environ.get("PYTHONPATH", "")])}
    return subprocess.Popen([sys.executable, "-c", _AS_A_FOREGROUND_JOB, *argv], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)


def _living(processes: list[psutil.Process]) -> list[psutil.Process]:
    alive = []
    for p in processes:
        try:
            if p.is_running() and p.status() != psutil.STATUS_ZOMBIE:
                alive.append(p)
        except psutil.NoSuchProcess:
            pass
    return alive


def _wait_for(condition, timeout_s: float = 60.0) -> bool:  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(0.01)
    return False


def _kill_and_check_orphans(proc: subprocess.Popen[bytes]) -> None:
    """SIGKILL the command (its process alone, as `kill -9 PID` does); its children must end within 5 s."""
    try:
        children = psutil.Process(proc.pid).children(recursive=True)
    except psutil.NoSuchProcess:
        children = []
    proc.kill()
    proc.communicate()
    killed = time.monotonic()
    assert _wait_for(lambda: not _living(children), ORPHAN_LIMIT_S), (
        f"{len(_living(children))} process(es) outlived their parent by {ORPHAN_LIMIT_S} s")
    if children:
        assert time.monotonic() - killed < ORPHAN_LIMIT_S


def _debris(folder: Path, name: str) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith(f".{name}."))


def test_a_killed_simulate_leaves_nothing_after_the_next_run(tmp_path: Path) -> None:
    rng = random.Random(16)
    argv = ["simulate", "--scenario", "bellaire", "--duration", "900", "--no-timing", "--out", "out"]
    left_debris = 0
    for _ in range(3):
        proc = _start(argv, tmp_path)
        # kill while the run's folder is being written (its temporary exists), or at a random moment
        _wait_for(lambda p=proc: bool(_debris(tmp_path, "out")) or p.poll() is not None, 60)
        time.sleep(rng.uniform(0.0, 0.2))
        _kill_and_check_orphans(proc)
        left_debris += bool(_debris(tmp_path, "out"))
    assert left_debris, "no kill hit the moment the output was being written"
    done = _start(argv, tmp_path)
    _, err = done.communicate(timeout=120)
    assert done.returncode == 0, err
    assert _debris(tmp_path, "out") == []
    assert (tmp_path / "out" / "summary.json").is_file()


def _tables(folder: Path) -> dict[str, pd.DataFrame]:
    out = {}
    for csv in sorted((folder / "tables").glob("*.csv")):
        frame = pd.read_csv(csv)
        out[csv.name] = frame[[c for c in frame.columns if c not in TIMING_COLUMNS]]
    return out


def test_a_killed_reproduce_resumes_to_the_tables_of_an_uninterrupted_one(tmp_path: Path) -> None:
    whole = tmp_path / "whole"
    reproduce(ReproduceConfig(runs=2, horizons=(4,), duration_s=60, record_timing=False, sensitivity=False,
                              workers=1, run_figures="none"), whole)
    rng = random.Random(13)
    argv = ["reproduce", *REPRODUCE, "--out", "out"]
    for _ in range(3):
        proc = _start(argv, tmp_path)
        started = _wait_for(lambda p=proc: bool(psutil.Process(p.pid).children()) or p.poll() is not None, 60)
        assert started
        time.sleep(rng.uniform(0.0, 1.5))
        _kill_and_check_orphans(proc)
    # a kill that came after the reproduction finished left its output: replacing it needs --overwrite
    done = _start([*argv, "--overwrite"] if (tmp_path / "out").exists() else argv, tmp_path)
    out, err = done.communicate(timeout=120)
    assert done.returncode == 0, err
    assert _debris(tmp_path, "out") == []  # neither the output's temporary nor the resume store is left
    got, expected = _tables(tmp_path / "out"), _tables(whole)
    assert list(got) == list(expected)
    for name, frame in expected.items():
        pd.testing.assert_frame_equal(got[name], frame, check_exact=True, obj=name)


def test_a_killed_compare_resumes_to_the_tables_of_an_uninterrupted_one(tmp_path: Path) -> None:
    specs = parse_policies("baseline,lookahead")
    compare(builtin_scenario("bellaire"), specs, runs=3, duration_s=300, workers=1, timing=False,
            out=tmp_path / "whole", command="the same")
    rng = random.Random(14)
    argv = ["compare", *COMPARE, "--out", "out"]
    kept = 0
    for _ in range(3):
        proc = _start(argv, tmp_path)
        started = _wait_for(lambda p=proc: bool(psutil.Process(p.pid).children()) or p.poll() is not None, 60)
        assert started
        time.sleep(rng.uniform(0.5, 2.5))
        _kill_and_check_orphans(proc)
        store = tmp_path / ".out.resume"
        kept = max(kept, sum(1 for p in store.iterdir() if not p.name.startswith(".")) if store.is_dir() else 0)
    assert kept, "no kill came after a run had finished"
    store = tmp_path / ".out.resume"
    left = sum(1 for p in store.iterdir() if not p.name.startswith(".")) if store.is_dir() else 0
    done = _start([*argv, "--overwrite"] if (tmp_path / "out").exists() else argv, tmp_path)
    out, err = done.communicate(timeout=120)
    assert done.returncode == 0, err
    assert (f"resuming: {left} of 6 runs were finished".encode() in out) == bool(left), out
    assert _debris(tmp_path, "out") == []  # neither the output's temporary nor the resume store is left
    got, expected = _tables(tmp_path / "out"), _tables(tmp_path / "whole")
    assert list(got) == list(expected)
    for name, frame in expected.items():
        pd.testing.assert_frame_equal(got[name], frame, check_exact=True, obj=name)
    for run in sorted((tmp_path / "whole" / "runs").rglob("*.parquet")):
        twin = tmp_path / "out" / run.relative_to(tmp_path / "whole")
        pd.testing.assert_frame_equal(pd.read_parquet(twin), pd.read_parquet(run), check_exact=True, obj=str(twin))


# Runs that cannot finish before the interrupt on any machine: a simulated week each (tens of
# seconds of work on the fastest machine), so the test does not race the machine's speed. The
# buses stand parked after the timetable's last trip, which the command warns about in one line.
A_WEEK = ["--duration", "604800", "--allow-idle"]
IDLE_WARNING = "safestop: warning: --duration 604800 s runs past the end of the last trip"


@pytest.mark.parametrize("command", [
    ["reproduce", "--runs", "2", "--horizons", "4", "--no-timing", "--no-sensitivity", "--workers", "2",
     "--figures", "none", *A_WEEK],
    ["compare", "--scenario", "bellaire", "--policies", "baseline,lookahead", "--runs", "4", "--workers", "2",
     *A_WEEK],
])
def test_ctrl_c_is_one_line_and_exit_130(tmp_path: Path, command: list[str]) -> None:
    proc = _start([*command, "--out", "out"], tmp_path)
    assert _wait_for(lambda: len(psutil.Process(proc.pid).children()) >= 2 or proc.poll() is not None, 60)
    workers = psutil.Process(proc.pid).children(recursive=True)
    time.sleep(0.3)
    os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C on a terminal does: the whole process group
    _, err = proc.communicate(timeout=30)
    text = err.decode()
    if command[0] == "reproduce":
        assert "  runs: 0 of 4 done" in text  # said as soon as the workers started, before any run ended
    lines = [line for line in text.splitlines() if line.strip() and not line.startswith("  runs:")]
    assert proc.returncode == 130, text
    assert len(lines) == 2 and lines[0].startswith(IDLE_WARNING), text  # said before any run started
    assert lines[1].startswith("safestop: interrupted"), text
    assert "Traceback" not in text
    assert _wait_for(lambda: not _living(workers), ORPHAN_LIMIT_S)
    assert _debris(tmp_path, "out") in ([], [".out.resume"])  # the output's temporary is gone at once
