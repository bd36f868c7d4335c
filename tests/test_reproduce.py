"""``safestop reproduce``: a smoke version of the paper's experiment, its numbers recomputed from the runs' files.

The report's tables are checked against numbers computed here, independently, from the per-run
Parquet files; a second reproduction on the same seeds (with one worker instead of two) must give
the same tables and the same run files, decision times aside.
"""

from __future__ import annotations

import gc
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from safestop import BuiltinPlant, builtin_scenario, make_policy, simulate
from safestop.cli.main import main
from safestop.errors import ConfigError
from safestop.experiments.reproduce.run import (
    FAST_VARIANT,
    LONG_VARIANT,
    PAPER_VARIANT,
    CpuTimedPolicy,
    ReproduceConfig,
    fast_boarding_rate,
    parse_horizons,
    plan_tasks,
    reproduce,
)
from safestop.model.plant import PlantState
from safestop.policies import TimetablePolicy

RUNS, HORIZONS, DURATION = 2, (4, 5), 600
# claims: it quotes decision times, which change from run to run
TIMING_TABLES = {"decision_times.csv", "decision_cpu.csv", "retimed.csv", "claims.csv"}
TIMING_COLUMNS = {"wall_s", "cpu_s"}
CSV_TABLES = {"claims", "decision_times", "decision_cpu", "retimed", "waiting", "reduction_by_horizon", "queues",
              "service", "dwell", "duration", "sensitivity", "setup", "runs"}
FIGURES = {"decision_times", "reduction", "position", "position_full", "waiting", "queues", "reduction_duration"}


def _config(workers: int, run_figures: str) -> ReproduceConfig:
    return ReproduceConfig(runs=RUNS, horizons=HORIZONS, duration_s=DURATION, workers=workers,
                           run_figures=run_figures)


@pytest.fixture(scope="module")
def smoke(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("reproduce") / "out"
    reproduce(_config(workers=2, run_figures="first"), out)
    return out


@pytest.fixture(scope="module")
def again(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The same seeds on one worker instead of two (and, to save time, without the runs' own figures)."""
    out = tmp_path_factory.mktemp("reproduce-again") / "out"
    reproduce(_config(workers=1, run_figures="none"), out)
    return out


# --- settings and user errors -------------------------------------------------------------------
def test_parse_horizons() -> None:
    assert parse_horizons("4-9") == (4, 5, 6, 7, 8, 9)
    assert parse_horizons("9,4,5") == (4, 5, 9)
    assert parse_horizons("5") == (5,)
    assert parse_horizons("4-5,9") == (4, 5, 9)
    for bad in ("9-4", "0-3", "a", "4-", "", "5,601"):
        with pytest.raises(ConfigError, match="`horizons`"):
            parse_horizons(bad)


@pytest.mark.parametrize(("changes", "flag"), [
    ({"runs": 1}, "runs"), ({"workers": 0}, "workers"), ({"duration_s": 0}, "duration_s"),
    ({"seed_base": -1}, "seed"), ({"horizons": ()}, "horizons"), ({"horizons": (0,)}, "horizons"),
    ({"run_figures": "some"}, "figures"),
])
def test_config_rejects_bad_values(changes: dict[str, object], flag: str) -> None:
    # the library names the field; the command line maps it to its flag (safestop.cli.main.FLAGS)
    with pytest.raises(ConfigError, match=f"`{flag}`") as info:
        ReproduceConfig(**changes)  # type: ignore[arg-type]
    assert info.value.field == flag


@pytest.mark.parametrize(("args", "flag"), [
    (["--horizons", "9-4"], "--horizons"), (["--runs", "1"], "--runs"), (["--workers", "0"], "--workers"),
    (["--duration", "-5"], "--duration"), (["--scenario", "nowhere"], "nowhere"),
    (["--figures", "some"], "--figures"), (["--seed", "-1"], "--seed"),
])
def test_cli_bad_input_is_one_line_and_exit_2(args: list[str], flag: str, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["reproduce", *args, "--out", str(tmp_path / "out")])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and flag in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_out_that_holds_other_files_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "keep.txt").write_text("not a reproduction")
    with pytest.raises(SystemExit) as exc:
        main(["reproduce", "--runs", "2", "--horizons", "5", "--duration", "60", "--out", str(tmp_path)])
    assert exc.value.code == 2
    assert "--out" in capsys.readouterr().err
    assert (tmp_path / "keep.txt").read_text() == "not a reproduction"


def test_out_that_is_a_file_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "report").write_text("a file")
    with pytest.raises(SystemExit) as exc:
        main(["reproduce", "--runs", "2", "--out", str(tmp_path / "report")])
    err = capsys.readouterr()
    assert exc.value.code == 2 and "--out" in err.err and "not a folder" in err.err
    assert "reproducing" not in err.out  # refused before anything is announced or run


def test_plan_pairs_every_policy_on_the_same_seeds() -> None:
    sc = builtin_scenario("bellaire")
    tasks = plan_tasks(ReproduceConfig(runs=3, horizons=(4, 9), seed_base=7), sc, 100)
    paper = [t for t in tasks if t.variant == PAPER_VARIANT]
    assert {(t.label, t.seed) for t in paper} == {(lab, s) for lab in ("baseline", "lookahead-h4", "lookahead-h9")
                                                  for s in (7, 8, 9)}
    fast = [t for t in tasks if t.variant == FAST_VARIANT]
    # the check runs at the scenario's horizon (5 s), or at the first horizon asked for when 5 s is not
    assert {t.label for t in fast} == {"baseline", "lookahead-h4"} and len(fast) == 6
    assert len({t.folder for t in tasks}) == len(tasks)
    no_check = plan_tasks(ReproduceConfig(runs=3, horizons=(4, 9), sensitivity=False), sc, 100)
    assert {t.variant for t in no_check} == {PAPER_VARIANT}
    long = [t for t in tasks if t.variant == LONG_VARIANT]
    assert {t.label for t in long} == {"baseline", "lookahead-h4"} and {t.duration_s for t in long} == {300}
    assert all(t.scenario.timetable.service_span_s >= 300 for t in long)
    assert {t.seed for t in tasks if t.figures} == {7}  # by default, the first seed's folders get figures
    for mode, drawn in (("all", len(tasks)), ("none", 0)):
        planned = plan_tasks(ReproduceConfig(runs=3, horizons=(4, 9), seed_base=7, run_figures=mode), sc, 100)
        assert sum(t.figures for t in planned) == drawn


def test_fast_boarding_rate_boards_twice_a_headway_in_the_shortest_dwell() -> None:
    sc = builtin_scenario("bellaire")
    per_headway = sc.demand.batch_distribution(1.0).mean * sc.headway / sc.demand.period_s
    assert fast_boarding_rate(sc) == pytest.approx(2 * per_headway / 20)
    quick = sc.model_copy(update={"boarding": sc.boarding.model_copy(update={"board_rate_pps": 50.0})})
    assert fast_boarding_rate(quick) is None


def test_cpu_timing_changes_nothing_but_records_every_decision() -> None:
    sc = builtin_scenario("bellaire")
    timed = CpuTimedPolicy(make_policy("lookahead", horizon_s=4))
    a = simulate(timed, BuiltinPlant(sc), seed=2, duration_s=200)
    b = simulate(make_policy("lookahead", horizon_s=4), BuiltinPlant(sc), seed=2, duration_s=200)
    assert a.policy == b.policy and timed.horizon_s == 4
    for name in ("stops", "passengers", "departures", "trajectory"):
        pd.testing.assert_frame_equal(a.tables[name].drop(columns=["decision_ms"], errors="ignore"),
                                      b.tables[name].drop(columns=["decision_ms"], errors="ignore"))
    assert len(timed.cpu_ms) == len(timed.gc_ms) == 200 and min(timed.cpu_ms) >= 0.0 and max(timed.cpu_ms) > 0.0
    timed.close()


class _CollectingBaseline(TimetablePolicy):
    """The baseline, with a full garbage collection inside its decision at t = 5 s."""

    def decide(self, state: PlantState) -> list[int]:
        if state.t_s == 5:
            gc.collect()
        return super().decide(state)


def test_cpu_timing_charges_a_collection_to_the_decision_it_interrupts() -> None:
    watching = list(gc.callbacks)
    timed = CpuTimedPolicy(_CollectingBaseline())
    simulate(timed, BuiltinPlant(builtin_scenario("bellaire")), seed=0, duration_s=10)
    timed.close()
    assert len(timed.gc_ms) == 10 and 0.0 < timed.gc_ms[5] <= timed.cpu_ms[5]
    assert gc.callbacks == watching  # closed: no longer watching the collector


def test_a_shorter_run_is_the_prefix_of_a_longer_one() -> None:
    """The duration analysis cuts one long run at T; that equals running T seconds only."""
    sc = builtin_scenario("bellaire")
    long = simulate(make_policy("lookahead", horizon_s=4), BuiltinPlant(sc),
                    seed=3, duration_s=400, record_timing=False)
    short = simulate(make_policy("lookahead", horizon_s=4), BuiltinPlant(sc),
                     seed=3, duration_s=250, record_timing=False)
    for name in ("stops", "trajectory"):
        a, b = long.tables[name], short.tables[name]
        pd.testing.assert_frame_equal(a[a["t_s"] < 250].reset_index(drop=True), b)


# --- what a reproduction writes -----------------------------------------------------------------
def _run_dirs(out: Path, variant: str, label: str) -> list[Path]:
    return sorted((out / "runs" / variant / label).glob("seed-*"))


def test_layout(smoke: Path) -> None:
    assert (smoke / "report.html").is_file() and (smoke / "report.md").is_file()
    assert {p.stem for p in (smoke / "tables").glob("*.csv")} == CSV_TABLES
    assert {p.stem for p in (smoke / "figures").glob("*.png")} == FIGURES
    manifest = json.loads((smoke / "reproduce.json").read_text())
    assert manifest["seeds"] == [0, 1] and manifest["settings"]["horizons"] == list(HORIZONS)
    labels = {PAPER_VARIANT: ["baseline", "lookahead-h4", "lookahead-h5"], FAST_VARIANT: ["baseline", "lookahead-h5"],
              LONG_VARIANT: ["baseline", "lookahead-h5"]}
    for variant, names in labels.items():
        for label in names:
            dirs = _run_dirs(smoke, variant, label)
            assert [d.name for d in dirs] == ["seed-0000", "seed-0001"]
            for d in dirs:
                files = {p.name for p in d.iterdir()}
                figures = {"position.png", "waiting.png"} if d.name == "seed-0000" else set()
                assert files == {"scenario.toml", "summary.json", "trajectory.parquet", "passengers.parquet",
                                 "stops.parquet", "departures.parquet", "decision_cpu.parquet"} | figures
    md = (smoke / "report.md").read_text()
    for fig in FIGURES:
        assert f"(figures/{fig}.png)" in md
    # the report opens with the paper's claims against ours; the timing caveats come after them
    assert md.index("The paper's claims, point by point") < md.index("What we find") < md.index("Decision time:")
    claims = pd.read_csv(smoke / "tables" / "claims.csv")
    assert list(claims.columns) == ["the paper", "what we find", "agrees?"] and len(claims) == 4
    assert "/tmp" not in md and "/work" not in md


def test_report_html_is_self_contained(smoke: Path) -> None:
    page = (smoke / "report.html").read_text()
    assert page.count("<img") == len(FIGURES) == page.count("src='data:image/png;base64,")
    assert "http://" not in page and "https://" not in page
    for name in CSV_TABLES - {"runs"}:
        assert f"data-name='{name}'" in page


# --- the numbers, recomputed from the Parquet files -----------------------------------------------
def _t_interval(x: np.ndarray) -> tuple[float, float, float]:
    m, half = x.mean(), stats.t.ppf(0.975, x.size - 1) * x.std(ddof=1) / np.sqrt(x.size)
    return m, m - half, m + half


def _areas(dirs: list[Path], until_s: int | None = None) -> np.ndarray:
    """(seed, stop) passenger-seconds, from stops.parquet."""
    out = []
    for d in dirs:
        s = pd.read_parquet(d / "stops.parquet")
        if until_s is not None:
            s = s[s["t_s"] < until_s]
        out.append(s.groupby("stop")["waiting"].sum().to_numpy(float))
    return np.array(out)


def _check_reductions(table: pd.DataFrame, base: np.ndarray, ctrl: np.ndarray) -> None:
    n = base.shape[1]
    assert list(table["name"])[-1] == "all stops" and len(table) == n + 1
    for i in range(n + 1):
        b = base.sum(axis=1) if i == n else base[:, i]
        c = ctrl.sum(axis=1) if i == n else ctrl[:, i]
        row = table.iloc[i]
        assert row["baseline_passenger_s"] == pytest.approx(b.mean(), rel=1e-12)
        assert row["controller_passenger_s"] == pytest.approx(c.mean(), rel=1e-12)
        mean, low, high = _t_interval(100 * (1 - c / b))
        assert (row["reduction_pct"], row["ci_low_pct"], row["ci_high_pct"]) == pytest.approx((mean, low, high),
                                                                                              rel=1e-9, abs=1e-9)


def test_waiting_tables_match_the_parquet_files(smoke: Path) -> None:
    base = _areas(_run_dirs(smoke, PAPER_VARIANT, "baseline"))
    waiting = pd.read_csv(smoke / "tables" / "waiting.csv")
    _check_reductions(waiting, base, _areas(_run_dirs(smoke, PAPER_VARIANT, "lookahead-h5")))
    assert list(waiting["paper_pct_depot_first"].iloc[[0, 3]]) == ["89", "21"]
    assert list(waiting["paper_pct_depot_fourth"].iloc[[1, 0]]) == ["89", "21"]
    by_h = pd.read_csv(smoke / "tables" / "reduction_by_horizon.csv")
    for h in HORIZONS:
        _check_reductions(by_h[by_h["horizon_s"] == h].reset_index(drop=True), base,
                          _areas(_run_dirs(smoke, PAPER_VARIANT, f"lookahead-h{h}")))
    duration = pd.read_csv(smoke / "tables" / "duration.csv")
    cuts = {PAPER_VARIANT: [585, DURATION], FAST_VARIANT: [585, DURATION],
            LONG_VARIANT: [585, 1170, 1755, 3 * DURATION]}
    for variant, variant_cuts in cuts.items():
        assert sorted(duration[duration["variant"] == variant]["until_s"].unique()) == variant_cuts
        for cut in variant_cuts:
            part = duration[(duration["variant"] == variant) & (duration["until_s"] == cut)].reset_index(drop=True)
            _check_reductions(part, _areas(_run_dirs(smoke, variant, "baseline"), cut),
                              _areas(_run_dirs(smoke, variant, "lookahead-h5"), cut))


def test_decision_times_match_the_parquet_files(smoke: Path) -> None:
    table = pd.read_csv(smoke / "tables" / "decision_times.csv").set_index("horizon_s")
    cpu_table = pd.read_csv(smoke / "tables" / "decision_cpu.csv").set_index("horizon_s")
    for h in HORIZONS:
        trajectories = [pd.read_parquet(d / "trajectory.parquet") for d in _run_dirs(smoke, PAPER_VARIANT,
                                                                                     f"lookahead-h{h}")]
        per_second = [t.assign(moving=t["stop"].isna()).groupby("t_s").agg(ms=("decision_ms", "first"),
                                                                           moving=("moving", "any"))
                      for t in trajectories]
        ms = np.concatenate([p["ms"].to_numpy() for p in per_second])
        moving = np.concatenate([p.loc[p["moving"], "ms"].to_numpy() for p in per_second])
        row = table.loc[h]
        assert row["decisions"] == ms.size == RUNS * DURATION
        assert (row["mean_ms"], row["p99_ms"], row["max_ms"]) == pytest.approx(
            (ms.mean(), np.percentile(ms, 99), ms.max()), rel=1e-9)
        assert (row["moving_mean_ms"], row["moving_p99_ms"]) == pytest.approx(
            (moving.mean(), np.percentile(moving, 99)), rel=1e-9)
        assert row["over_paper_bound"] == np.count_nonzero(ms >= 10.0)
        assert row["all_under_paper_bound"] == ("yes" if ms.max() < 10.0 else "no")
        cpu_files = pd.concat([pd.read_parquet(d / "decision_cpu.parquet")
                               for d in _run_dirs(smoke, PAPER_VARIANT, f"lookahead-h{h}")])
        cpu, gc_ms = cpu_files["decision_cpu_ms"].to_numpy(), cpu_files["gc_ms"].to_numpy()
        assert cpu.size == ms.size and (gc_ms <= cpu + 1e-9).all()
        row = cpu_table.loc[h]
        assert (row["cpu_mean_ms"], row["cpu_p99_ms"], row["cpu_max_ms"]) == pytest.approx(
            (cpu.mean(), np.percentile(cpu, 99), cpu.max()), rel=1e-9)
        assert row["cpu_over_paper_bound"] == np.count_nonzero(cpu >= 10.0)
        assert row["gc_in_slowest_ms"] == pytest.approx(gc_ms[np.argmax(cpu)], abs=1e-12)
        # the simulator keeps the collector out of decisions (safestop.sim.realtime_gc)
        assert row["decisions_with_gc"] == np.count_nonzero(gc_ms > 0) == 0
        assert row["cpu_max_without_gc_ms"] == pytest.approx((cpu - gc_ms).max(), rel=1e-9)
        assert ms.max() > 0.0  # timing was recorded


def test_slowest_decisions_are_timed_again(smoke: Path) -> None:
    retimed = pd.read_csv(smoke / "tables" / "retimed.csv")
    slowest_wall = slowest_cpu = 0.0
    for h in HORIZONS:
        for d in _run_dirs(smoke, PAPER_VARIANT, f"lookahead-h{h}"):
            wall = pd.read_parquet(d / "trajectory.parquet").groupby("t_s")["decision_ms"].first()
            cpu = pd.read_parquet(d / "decision_cpu.parquet").set_index("t_s")
            slowest_wall, slowest_cpu = max(slowest_wall, wall.max()), max(slowest_cpu, cpu["decision_cpu_ms"].max())
            for _, row in retimed[retimed["run"] == str(d.relative_to(smoke))].iterrows():
                assert row["wall_ms"] == pytest.approx(wall[row["t_s"]], rel=1e-12)
                assert row["cpu_ms"] == pytest.approx(cpu.loc[row["t_s"], "decision_cpu_ms"], rel=1e-12)
                assert row["gc_ms"] == pytest.approx(cpu.loc[row["t_s"], "gc_ms"], abs=1e-12)
    assert retimed["wall_ms"].max() == pytest.approx(slowest_wall, rel=1e-12)
    assert retimed["cpu_ms"].max() == pytest.approx(slowest_cpu, rel=1e-12)
    assert set(retimed["found_as"]) <= {"slowest wall time", "slowest CPU time"} and len(retimed) <= 6
    assert (retimed["again_wall_ms"] > 0).all() and (retimed["again_cpu_ms"] >= 0).all()


def _riders_left_behind(d: Path, stop: int | None = None) -> int:
    """Riders a departing bus left at their stop, each once, straight from a run's Parquet files."""
    pax = pd.read_parquet(d / "passengers.parquet")
    deps = pd.read_parquet(d / "departures.parquet").dropna(subset=["departure_s"])
    end = int(pd.read_parquet(d / "stops.parquet")["t_s"].max()) + 1
    count = 0
    for row in pax[pax["arrival_s"] < end].itertuples():
        if stop is not None and row.stop != stop:
            continue
        boarded_in = np.inf if pd.isna(row.board_s) else row.board_s - 1
        times = deps.loc[deps["stop"] == row.stop, "departure_s"].astype(float)
        count += bool(((times >= row.arrival_s) & (times < boarded_in)).any())
    return count


def _service(dirs: list[Path], stop: int) -> dict[str, float]:
    """The service table's row for one stop, from passengers, departures and trajectory Parquet files."""
    means, p95s, maxes, left, dev, arr, inside, moving = [], [], [], [], [], [], 0, 0
    riders_left = []
    for d in dirs:
        riders_left.append(_riders_left_behind(d, stop))
        pax = pd.read_parquet(d / "passengers.parquet")
        p = pax[(pax["stop"] == stop) & pax["board_s"].notna()]
        w = (p["board_s"].astype(float) - p["arrival_s"]).to_numpy()
        if w.size:
            means.append(w.mean())
            p95s.append(np.percentile(w, 95))
            maxes.append(w.max())
        deps = pd.read_parquet(d / "departures.parquet")
        v = deps[deps["stop"] == stop]
        left.append(v["left_behind"].sum())
        done = v.dropna(subset=["departure_s", "scheduled_departure_s"])
        dev += list(done["departure_s"].astype(float) - done["scheduled_departure_s"].astype(float))
        sched = v.dropna(subset=["scheduled_arrival_s"])
        arr += list(sched["arrival_s"] - sched["scheduled_arrival_s"].astype(float))
        traj = pd.read_parquet(d / "trajectory.parquet")
        mv = traj[traj["stop"].isna()]
        theta = [0.0, 600.0, 1200.0, 1800.0]
        seg = np.searchsorted(theta, mv["loop_position_m"].to_numpy(), side="right") - 1
        u = mv["speed_ratio"].to_numpy()[seg == stop]
        moving += u.size
        inside += int(np.count_nonzero((u >= 1.0) & (u <= 1.5)))
    dev_a = np.array(dev)
    return {"mean_wait_s": np.mean(means), "p95_wait_s": np.mean(p95s), "max_wait_s": np.max(maxes),
            "left_behind_departures": np.mean(left), "left_behind": np.mean(riders_left), "departures": dev_a.size,
            "departures_before_schedule": int(np.count_nonzero(dev_a < 0)),
            "departure_deviation_mean_s": dev_a.mean(), "departure_deviation_max_s": dev_a.max(),
            "arrival_deviation_mean_s": np.mean(arr), "speed_range_share": inside / moving}


def test_service_table_matches_the_parquet_files(smoke: Path) -> None:
    service = pd.read_csv(smoke / "tables" / "service.csv")
    assert list(service["policy"][:2]) == ["baseline", "lookahead-h5"]
    for label in ("baseline", "lookahead-h5"):
        dirs = _run_dirs(smoke, PAPER_VARIANT, label)
        for stop in (0, 1, 2):  # stop 3 is first reached after 600 s by the baseline
            row = service[(service["policy"] == label) & (service["stop"] == stop)].iloc[0]
            for key, value in _service(dirs, stop).items():
                assert row[key] == pytest.approx(value, rel=1e-9), (label, stop, key)
    assert service["departures_before_schedule"].sum() == 0


def test_dwell_and_queue_tables_match_the_parquet_files(smoke: Path) -> None:
    dwell = pd.read_csv(smoke / "tables" / "dwell.csv")
    queues = pd.read_csv(smoke / "tables" / "queues.csv")
    for label, key in (("baseline", "baseline"), ("lookahead-h5", "controller")):
        dirs = _run_dirs(smoke, PAPER_VARIANT, label)
        deps = pd.concat([pd.read_parquet(d / "departures.parquet") for d in dirs]).dropna(subset=["departure_s"])
        waits = np.stack([pd.read_parquet(d / "stops.parquet").pivot(index="t_s", columns="stop", values="waiting")
                          .to_numpy(float) for d in dirs])
        for stop in (0, 1):
            v = deps[deps["stop"] == stop]
            row = dwell.iloc[stop]
            assert row[f"{key}_dwell_s"] == pytest.approx((v["departure_s"].astype(float) - v["arrival_s"]).mean())
            assert row[f"{key}_boarded_per_visit"] == pytest.approx(v["boarded"].mean())
            q = queues[(queues["policy"] == label) & (queues["stop"] == stop)].iloc[0]
            assert q["first_round_trip"] == pytest.approx(waits[:, :585, stop].mean())
            assert q["last_round_trip"] == pytest.approx(waits[:, -585:, stop].mean())
    assert list(dwell["boardings_in_scheduled_dwell"]) == [15.0, 10.0, 15.0, 12.5]
    sens = pd.read_csv(smoke / "tables" / "sensitivity.csv")
    assert list(sens.groupby("variant", sort=False)["duration_s"].first()) == [DURATION, DURATION, 3 * DURATION]
    fast = sens[sens["variant"] == FAST_VARIANT]
    left = [_riders_left_behind(d) for d in _run_dirs(smoke, FAST_VARIANT, "baseline")]
    assert fast[fast["name"] == "all stops"]["baseline_left_behind"].iloc[0] == pytest.approx(np.mean(left))
    assert fast["board_rate_pps"].iloc[0] == pytest.approx(fast_boarding_rate(builtin_scenario("bellaire")))


# --- reproducibility ------------------------------------------------------------------------------
def test_same_seeds_give_identical_tables_and_runs(smoke: Path, again: Path) -> None:
    for csv in sorted((smoke / "tables").glob("*.csv")):
        if csv.name in TIMING_TABLES:
            continue
        a, b = pd.read_csv(csv), pd.read_csv(again / "tables" / csv.name)
        keep = [c for c in a.columns if c not in TIMING_COLUMNS]
        pd.testing.assert_frame_equal(a[keep], b[keep], check_exact=True, obj=csv.name)
    runs = sorted(p.relative_to(smoke) for p in (smoke / "runs").glob("*/*/seed-*"))
    assert runs == sorted(p.relative_to(again) for p in (again / "runs").glob("*/*/seed-*"))
    for run in runs:
        for name in ("passengers", "stops", "departures", "trajectory"):
            a = pd.read_parquet(smoke / run / f"{name}.parquet").drop(columns=["decision_ms"], errors="ignore")
            b = pd.read_parquet(again / run / f"{name}.parquet").drop(columns=["decision_ms"], errors="ignore")
            pd.testing.assert_frame_equal(a, b, check_exact=True, obj=f"{run}/{name}")
    for fig in FIGURES - {"decision_times"}:
        assert (smoke / "figures" / f"{fig}.png").read_bytes() == (again / "figures" / f"{fig}.png").read_bytes(), fig


def test_other_seeds_give_other_numbers(smoke: Path, tmp_path: Path) -> None:
    out = tmp_path / "other"
    reproduce(ReproduceConfig(runs=2, horizons=(5,), duration_s=300, workers=1, seed_base=10,
                              record_timing=False, run_figures="none", sensitivity=False), out)
    a = _areas(_run_dirs(smoke, PAPER_VARIANT, "baseline"), 300)
    b = pd.read_csv(out / "tables" / "waiting.csv")["baseline_passenger_s"].to_numpy()[:-1]
    assert not np.allclose(a.mean(axis=0), b)
    assert not (out / "tables" / "decision_times.csv").exists()  # no timing, no decision-time table
    assert "Decision times were not recorded (the runs were made with timing off)" in (out / "report.md").read_text()
