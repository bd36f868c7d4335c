"""Issue 20, item 4: every bad input is one line and exit 2, and nothing of the user's is lost.

A test per input, each with the exact input, the exit status, the line, and a snapshot of the
folder before and after (nothing written, nothing of the user's deleted).
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pandas as pd
import pytest

from cli_support import run_cli
from safestop.cli.main import main
from safestop.io import MARKER, NAME_SPARE
from safestop.model.builtin import load_scenario
from test_cli_hardening import SMALL_SWEEP, refused, scenario_file, snapshot
from test_gtfs_real_routes import DATE, ring_feed, write_feed

SIMULATE = ["simulate", "--duration", "120", "--figures", "none"]
COMPARE = ["compare", "--scenario", "bellaire", "--runs", "2", "--duration", "30", "--policies", "baseline",
           "--workers", "1"]
REPRODUCE = ["reproduce", "--runs", "2", "--horizons", "5", "--duration", "30", "--no-sensitivity", "--no-timing",
             "--workers", "1", "--figures", "none"]
SRC = Path(__file__).resolve().parents[1] / "src"


def python(*code_or_args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    """``python ARGS`` in a fresh interpreter that imports this source tree."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run([sys.executable, *code_or_args], capture_output=True, text=True, env=env, timeout=timeout)


@contextmanager
def at_most(seconds: int) -> Iterator[None]:
    """Fail (instead of hanging for ever) if the block takes longer than ``seconds``."""
    def expired(*_: object) -> None:
        raise TimeoutError(f"still running after {seconds} s: the command blocks")

    previous = signal.signal(signal.SIGALRM, expired)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


# --- an earlier output holding a file the command did not write ---------------------------------
@pytest.mark.parametrize("argv", [SIMULATE, COMPARE], ids=["simulate", "compare"])
def test_an_earlier_output_holding_a_users_file_is_refused_with_or_without_overwrite(tmp_path, capsys, argv):
    out = tmp_path / "out"
    assert run_cli(capsys, *argv, "--out", str(out))[0] == 0
    (out / "notes.txt").write_text("notes\n", encoding="utf-8")
    (out / "mine").mkdir()
    before = snapshot(tmp_path)
    command = argv[0]
    line = (f"--out {out} holds an earlier output of `safestop {command}` and 2 file(s) safestop did not write "
            "(mine/; notes.txt); move them out or choose another folder, nothing in it was touched")
    refused(capsys, line, *argv, "--out", str(out), "--overwrite")
    refused(capsys, line, *argv, "--out", str(out))
    assert snapshot(tmp_path) == before
    # moved out, the earlier output is replaced as before
    (out / "notes.txt").unlink()
    (out / "mine").rmdir()
    assert run_cli(capsys, *argv, "--out", str(out), "--overwrite")[0] == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_a_sweep_store_holding_a_users_file_is_not_replaced_by_another_sweep(tmp_path, capsys):
    first, other = tmp_path / "first.toml", tmp_path / "other.toml"
    first.write_text(SMALL_SWEEP, encoding="utf-8")
    other.write_text(SMALL_SWEEP.replace('name = "tiny"', 'name = "other"').replace("[0]", "[1]"), encoding="utf-8")
    store = tmp_path / "store"
    sync = ["--scheduler", "synchronous"]
    assert run_cli(capsys, "sweep", "run", str(first), "--out", str(store), *sync)[0] == 0
    (store / "notes.txt").write_text("mine", encoding="utf-8")
    before = snapshot(tmp_path)
    refused(capsys, f"--out {store} holds another sweep (tiny) and 1 file(s) safestop did not write (notes.txt); "
                    "move them out or choose another folder, nothing in it was touched",
            "sweep", "run", str(other), "--out", str(store), *sync, "--overwrite")
    assert snapshot(tmp_path) == before


def test_an_output_of_an_older_safestop_that_lists_no_files_is_not_replaced(tmp_path, capsys):
    out = tmp_path / "out"
    assert run_cli(capsys, *SIMULATE, "--out", str(out))[0] == 0
    marker = json.loads((out / MARKER).read_text(encoding="utf-8"))
    (out / MARKER).write_text(json.dumps({"command": marker["command"], "safestop": "0.0.9"}), encoding="utf-8")
    before = snapshot(tmp_path)
    refused(capsys, f"--out {out} holds an output of `safestop simulate` from an older safestop, which did not list "
                    "the files it wrote, so files of yours in it cannot be told from its own; remove it yourself or "
                    "choose another folder", *SIMULATE, "--out", str(out), "--overwrite")
    assert snapshot(tmp_path) == before


# --- numbers ----------------------------------------------------------------------------------
def test_an_od_row_whose_sum_overflows_is_one_line(tmp_path, capsys):
    path = scenario_file(tmp_path, alighting={"od": [[0, 1e308, 1e308, 1e308], [1, 0, 1, 1], [1, 0, 0, 1],
                                                     [1, 0, 0, 0]]})
    before = snapshot(tmp_path)
    line = (f"{path}: `alighting.od[0]` must have a finite sum (its entries add up past the largest number): scale "
            "the row down, only its shares matter")
    refused(capsys, line, "scenario", "validate", str(path))
    refused(capsys, line, *SIMULATE, "--scenario", str(path), "--out", str(tmp_path / "out"))
    assert snapshot(tmp_path) == before


def test_a_ridership_count_of_1e300_is_one_line(tmp_path, capsys):
    feed = write_feed(tmp_path / "ring.zip", ring_feed())
    counts = tmp_path / "d.csv"
    counts.write_text("stop_id,hour,boardings\nS1,7,1e300\n", encoding="utf-8")
    before = snapshot(tmp_path)
    refused(capsys, "--demand d.csv row 2: `boardings` must be at most 100000 riders in the hour (the bound of a "
                    "stop's rate, demand.rate_per_h), got 1e+300",
            "gtfs", "import", str(feed), "--route", "R", "--date", DATE, "--demand", str(counts),
            "--out", str(tmp_path / "x.toml"))
    assert snapshot(tmp_path) == before


def test_an_infinite_loop_distance_is_refused(tmp_path, capsys):
    feed = write_feed(tmp_path / "ring.zip", ring_feed())
    before = snapshot(tmp_path)
    line = "--loop-distance must be a finite distance in metres >= 0, got inf"
    refused(capsys, line, "gtfs", "import", str(feed), "--route", "R", "--date", DATE, "--loop-distance", "inf",
            "--out", str(tmp_path / "x.toml"))
    refused(capsys, line, "gtfs", "routes", str(feed), "--loop-distance", "inf")
    assert snapshot(tmp_path) == before


def test_a_warmup_past_the_end_of_the_run_is_refused_by_simulate_as_by_compare(tmp_path, capsys):
    path = scenario_file(tmp_path, startup__warmup_s=3000)
    before = snapshot(tmp_path)
    reason = ("the scenario's startup.warmup_s (3000 s) must be before the end of the run (120 s), or the measures "
              "cover nothing")
    refused(capsys, reason, *SIMULATE, "--scenario", str(path), "--out", str(tmp_path / "out"))
    refused(capsys, f"{reason}; shorten it with --warmup", "compare", "--scenario", str(path), "--duration", "120",
            "--runs", "2", "--policies", "baseline", "--out", str(tmp_path / "out"))
    refused(capsys, reason, "reproduce", "--scenario", str(path), "--duration", "120", "--runs", "2",
            "--out", str(tmp_path / "out"))
    assert snapshot(tmp_path) == before


# --- names and places -------------------------------------------------------------------------
def test_an_out_name_of_300_characters_is_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    feed = write_feed(tmp_path / "ring.zip", ring_feed())
    name_max = os.pathconf(tmp_path, "PC_NAME_MAX")
    before = snapshot(tmp_path)
    long = "x" * 300
    line = (f"--out: its name is 300 bytes long, more than the {name_max - NAME_SPARE} an output's name may have (the "
            f"file system allows {name_max}, and the temporary written beside it adds up to {NAME_SPARE})")
    refused(capsys, line, *SIMULATE, "--out", long)
    refused(capsys, line, *COMPARE, "--out", long)
    refused(capsys, line.replace("300 bytes", "305 bytes"), "gtfs", "import", str(feed), "--route", "R", "--date",
            DATE, "--out", f"{long}.toml")
    # a folder on the way that is too long: the file system's own words, still one line
    refused(capsys, f"--out: cannot use {long}/run: File name too long", *SIMULATE, "--out", f"{long}/run")
    assert snapshot(tmp_path) == before


def test_a_fifo_as_demand_is_refused_at_once(tmp_path, capsys):
    feed = write_feed(tmp_path / "ring.zip", ring_feed())
    fifo = tmp_path / "counts.csv"
    os.mkfifo(fifo)
    before = snapshot(tmp_path)
    with at_most(60):
        refused(capsys, "--demand counts.csv: cannot read: it is not a regular file (a pipe, socket or device)",
                "gtfs", "import", str(feed), "--route", "R", "--date", DATE, "--demand", str(fifo),
                "--out", str(tmp_path / "x.toml"))
    assert snapshot(tmp_path) == before


# --- a full disk ------------------------------------------------------------------------------
def _mount_small_tmpfs(disk: Path) -> bool:
    """Mount a 48 KiB tmpfs on ``disk`` (root only): a real disk that fills up while a run is written."""
    try:
        mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=48k", "tmpfs", str(disk)], capture_output=True,
                                 text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return mounted.returncode == 0


def _fill_parquet_writes(monkeypatch: pytest.MonkeyPatch) -> None:
    """A disk that fills up while the tables are written, simulated in this process (no root needed).

    Every table of a run goes through ``pyarrow.parquet.write_table``. Here each process (the
    command's and each forked worker's) has 16 KiB left for tables: a table that does not fit is
    written as far as it fits and then fails as pyarrow fails on a full disk, an ``OSError`` with
    errno ENOSPC and pyarrow's own text. The first tables of a run fit, so the disk fills up in the
    middle of the run's folder, as the 48 KiB tmpfs does for real.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    real = pq.write_table
    left = [16 * 1024]

    def write_table(table: pa.Table, where: object, *args: object, **kwargs: object) -> None:
        sink = pa.BufferOutputStream()
        real(table, sink, *args, **kwargs)
        data = sink.getvalue().to_pybytes()
        fits = data[:left[0]]
        if isinstance(where, (str, os.PathLike)):
            with open(where, "wb") as fh:
                fh.write(fits)
        else:
            where.write(fits)  # type: ignore[attr-defined]
        left[0] -= len(fits)
        if len(fits) < len(data):
            raise OSError(errno.ENOSPC, "Error writing bytes to file. Detail: [errno 28] No space left on device")

    monkeypatch.setattr(pq, "write_table", write_table)


@pytest.fixture(params=["tmpfs", "in-process"])
def full_disk(request: pytest.FixtureRequest, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """The working folder on a disk that fills up: a 48 KiB tmpfs, and ENOSPC simulated in-process.

    Both run on every machine: where the tmpfs cannot be mounted (not root) its case fills the disk
    in-process too, so the check is never skipped. The folder is left before the tmpfs is unmounted
    (a working folder inside it would keep it busy).
    """
    disk = tmp_path / "disk"
    disk.mkdir()
    mounted = request.param == "tmpfs" and _mount_small_tmpfs(disk)
    if not mounted:
        _fill_parquet_writes(monkeypatch)
    cwd = Path.cwd()
    os.chdir(disk)
    try:
        yield disk
    finally:
        os.chdir(cwd)
        if mounted:
            done = subprocess.run(["umount", str(disk)], capture_output=True, text=True, timeout=30)
            assert done.returncode == 0, done.stderr


@pytest.mark.parametrize("argv", [SIMULATE, [*COMPARE[:-2], "--workers", "2"]], ids=["simulate", "compare"])
def test_a_full_disk_is_one_line_and_leaves_nothing_half_written(full_disk, capsys, argv):
    refused(capsys, "--out: cannot write out: No space left on device; free some space and run it again",
            *argv, "--out", "out")
    assert snapshot(full_disk) == {}  # no output, no temporary, no half-written resume store


# --- flags --------------------------------------------------------------------------------------
def test_bus_names_its_flag(tmp_path, capsys):
    before = snapshot(tmp_path)
    refused(capsys, "--bus must be a bus index from 0 to 0, got 5", "rl", "evaluate", "--agent", "policy:baseline",
            "--bus", "5", "--runs", "2", "--duration", "30", "--out", str(tmp_path / "out"))
    assert snapshot(tmp_path) == before


def test_compare_counts_memory_for_no_more_workers_than_runs(tmp_path, capsys, monkeypatch):
    # a machine with memory for two of these runs at once and not three
    from safestop.model import limits
    from safestop.model.rules import MAX_HORIZON_S

    one = limits.estimate_run_bytes(load_scenario("bellaire"), 30, MAX_HORIZON_S)
    monkeypatch.setattr(limits, "available_memory_bytes", lambda: int(2.5 * one))
    # 1000 workers asked, 2 runs to make: two runs at once, which fit
    out = tmp_path / "out"
    code, printed, err = run_cli(capsys, *COMPARE[:-2], "--workers", "1000", "--out", str(out))
    assert code == 0, err
    assert f"wrote {out}" in printed and len(pd.read_csv(out / "tables" / "runs.csv")) == 2
    # 3 runs: three at once, which do not (and the line counts 3, not 1000)
    before = snapshot(tmp_path)
    code, printed, err = run_cli(capsys, *COMPARE[:-2], "--runs", "3", "--workers", "1000", "--out",
                             str(tmp_path / "three"))
    assert (code, printed) == (2, "") and len(err.splitlines()) == 1, err
    assert " x 3 runs at once (30 s x " in err and "use fewer workers" in err, err
    assert snapshot(tmp_path) == before


def test_reproduce_counts_memory_for_no_more_workers_than_runs(tmp_path, capsys, monkeypatch):
    from safestop.experiments.reproduce.run import ReproduceConfig, plan_tasks
    from safestop.model import limits

    config = ReproduceConfig(runs=2, horizons=(5,), duration_s=30, workers=1000, sensitivity=False)
    tasks = plan_tasks(config, load_scenario(config.scenario), 30)
    longest = max(tasks, key=lambda t: t.duration_s)
    one = limits.estimate_run_bytes(longest.scenario, longest.duration_s, 5)
    monkeypatch.setattr(limits, "available_memory_bytes", lambda: int(1.5 * one))
    before = snapshot(tmp_path)
    code, printed, err = run_cli(capsys, *REPRODUCE[:-4], "--workers", "1000", "--figures", "none", "--out",
                             str(tmp_path / "out"))
    assert (code, printed) == (2, "") and len(err.splitlines()) == 1, err
    assert f" x {len(tasks)} runs at once (" in err and len(tasks) < 1000, err
    assert snapshot(tmp_path) == before


def test_compare_and_reproduce_check_their_flags_before_loading_anything():
    # the flag's one line, in a fresh interpreter that never imported the experiment (seconds of imports)
    for command in ("compare", "reproduce"):
        code = ("import sys\nfrom safestop.cli.main import main\ntry:\n"
                f"    main(['{command}', '--runs', '1', '--out', 'nowhere'])\n"
                "except SystemExit as exc:\n"
                "    heavy = sorted(m for m in ('pandas', 'matplotlib', 'numba', 'safestop.experiments.compare.run', "
                "'safestop.experiments.reproduce.run') if m in sys.modules)\n"
                "    print(exc.code, heavy)\n")
        done = python("-c", code)
        assert done.stdout == "2 []\n", done.stdout + done.stderr
        assert done.stderr == ("safestop: --runs must be from 2 to 1000 (a 95% confidence interval needs two runs), "
                               "got 1\n")


def test_python_m_safestop_runs_the_command_line(tmp_path):
    done = python("-m", "safestop", "scenario", "validate", str(tmp_path / "nosuch.toml"))
    assert (done.returncode, done.stdout) == (2, "")
    assert done.stderr.startswith("safestop: ") and len(done.stderr.splitlines()) == 1, done.stderr
    assert "nosuch.toml" in done.stderr and "Traceback" not in done.stderr
    assert python("-m", "safestop", "--version").stdout.startswith("safestop ")


# --- reproduce: --no-timing, resuming, damaged outputs ----------------------------------------------
@pytest.fixture(scope="module")
def reproduced(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One small reproduction without timing (the CLI, in this process)."""
    out = tmp_path_factory.mktemp("reproduced") / "out"
    try:
        main([*REPRODUCE, "--out", str(out)])
    except SystemExit as exc:
        assert not exc.code
    return out


def test_no_timing_reproduce_writes_the_same_bytes_twice(reproduced, tmp_path, capsys):
    again = tmp_path / "again"
    assert run_cli(capsys, *REPRODUCE, "--out", str(again))[0] == 0
    assert snapshot(again) == snapshot(reproduced)  # every file, tables/runs.csv and reproduce.json included
    assert {"wall_s", "cpu_s"}.isdisjoint(pd.read_csv(again / "tables" / "runs.csv").columns)


def test_reproduce_resumes_only_sound_stored_runs_and_says_which_were_damaged(reproduced, tmp_path):
    from safestop.experiments.reproduce.run import ReproduceConfig, _run_task, plan_tasks, reproduce, task_key
    from safestop.experiments.resume import ResumeStore

    config = ReproduceConfig(runs=2, horizons=(5,), duration_s=30, workers=1, record_timing=False,
                             run_figures="none", sensitivity=False)
    tasks = plan_tasks(config, load_scenario(config.scenario), 30)
    out = tmp_path / "out"
    store = ResumeStore(out)
    store.open()
    for task in tasks[:2]:  # two runs finished before the reproduction was stopped
        _run_task((task, str(store.root)))
    store.close()
    damaged = store.root / task_key(tasks[1]) / "run" / "trajectory.parquet"
    damaged.write_bytes(damaged.read_bytes()[:100])
    said: list[str] = []
    command = json.loads((reproduced / "reproduce.json").read_text())["command"]  # the report says what made it
    reproduce(config, out, echo=said.append, command=command)
    assert said == [f"resuming: 1 of {len(tasks)} runs were finished by an interrupted reproduction (kept in "
                    f"{store.root}); 1 stored run(s) failed their checksums and run again"]
    assert snapshot(out) == snapshot(reproduced) and not store.root.exists()


def test_a_damaged_finished_compare_output_is_noticed(tmp_path, capsys):
    out = tmp_path / "out"
    assert run_cli(capsys, *COMPARE, "--out", str(out))[0] == 0
    traj = out / "runs" / "baseline" / "seed-1" / "trajectory.parquet"
    traj.write_bytes(traj.read_bytes()[:-10])
    (out / "runs" / "baseline" / "seed-0" / "summary.json").unlink()
    before = snapshot(tmp_path)
    refused(capsys, f"--out {out} holds an earlier output of `safestop compare` whose files fail their checksums "
                    "(runs/baseline/seed-0: summary.json is missing; runs/baseline/seed-1: trajectory.parquet does "
                    "not match its checksum); add --overwrite to replace it", *COMPARE, "--out", str(out))
    assert snapshot(tmp_path) == before
    assert run_cli(capsys, *COMPARE, "--out", str(out), "--overwrite")[0] == 0
    assert traj.stat().st_size > 10 and (out / "runs" / "baseline" / "seed-0" / "summary.json").is_file()


def test_a_damaged_finished_reproduce_output_is_noticed(reproduced, tmp_path, capsys):
    out = tmp_path / "out"
    shutil.copytree(reproduced, out)  # a finished reproduction, as the same command wrote it
    (out / "runs" / "paper" / "lookahead-h5" / "seed-0001" / "stops.parquet").write_bytes(b"not parquet")
    before = snapshot(tmp_path)
    refused(capsys, f"--out {out} holds an earlier output of `safestop reproduce` whose files fail their checksums "
                    "(runs/paper/lookahead-h5/seed-0001: stops.parquet does not match its checksum); add --overwrite "
                    "to replace it", *REPRODUCE, "--out", str(out))
    assert snapshot(tmp_path) == before
