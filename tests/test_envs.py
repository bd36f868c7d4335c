"""The RL environments: the Gymnasium and PettingZoo API checks, determinism, the adapters against
``simulate``, the reward against J recomputed from the tables, bad and refused actions, SUMO and GTFS."""

from __future__ import annotations

import tomllib
from pathlib import Path

import gymnasium
import numpy as np
import pandas as pd
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test

from safestop.envs import BusSpeedEnv, InvalidActionError, PolicyAgent, make_flat, run_episode
from safestop.envs.parallel import BusSpeedParallelEnv
from safestop.errors import ConfigError, InfeasibleActionError
from safestop.model.builtin import BUILTIN_SCENARIOS, builtin_scenario
from safestop.model.plant import PlantModel
from safestop.model.scenario import Scenario
from safestop.plants.builtin import BuiltinPlant
from safestop.policies import make_policy
from safestop.sim.results import TABLES
from safestop.sim.simulator import simulate

ROOT = Path(__file__).resolve().parents[1]
CAIRNS = ROOT / "tests" / "data" / "gtfs" / "cairns-translink-2014.zip"


pytestmark = pytest.mark.usefixtures("quiet_space_bounds")  # the checkers' intended warnings (conftest)


def masked_random(seed: int):
    """An agent that picks uniformly among the actions the mask allows."""
    rng = np.random.default_rng(seed)

    def agent(obs, info):
        return int(rng.choice(np.flatnonzero(info["action_mask"])))

    return agent


def assert_same_tables(a, b) -> None:
    for name in TABLES:
        pd.testing.assert_frame_equal(a.tables[name], b.tables[name], check_exact=True)


def j_from_tables(scenario: Scenario, result) -> float:
    """SPEC's J summed over the run, recomputed from the trajectory and stops tables alone."""
    traj, stops = result.tables["trajectory"], result.tables["stops"]
    cost = scenario.cost
    ud_max = scenario.speed.max_level - scenario.speed.level_step
    u = traj["speed_ratio"].to_numpy()
    at_depot = traj["stop"].eq(0).fillna(False).to_numpy(bool)
    speed = np.where(at_depot, 0.0, cost.a3 * ((u - 1.0) ** 2 + (u - ud_max) ** 2))
    position = cost.a2 * (traj["desired_position_m"] - traj["position_m"]).to_numpy()
    return float(cost.a1 * stops["waiting"].sum() + position.sum() + speed.sum())


# --- the API checkers -------------------------------------------------------------------------------
def checked_duration_s(name: str) -> int:
    """200 s past the scenario's first dispatch, so the checked run has a bus moving and dwelling.

    The whole service span would be too slow for a test on ``corridor-35`` (4 h, 48 buses).
    """
    starts = [s for s in PlantModel(builtin_scenario(name)).service_start if s is not None]
    return min(starts) + 200


@pytest.mark.parametrize("name", list(BUILTIN_SCENARIOS))
def test_gymnasium_env_checker_passes_on_every_builtin_scenario(name):
    check_env(BusSpeedEnv(name, duration_s=120), skip_render_check=True)
    check_env(make_flat(scenario=name, duration_s=120, bus=builtin_scenario(name).timetable.buses - 1),
              skip_render_check=True)


@pytest.mark.parametrize("name", list(BUILTIN_SCENARIOS))
@pytest.mark.parametrize("shared", [False, True])
def test_pettingzoo_parallel_api_test_passes_on_every_builtin_scenario(name, shared):
    duration = checked_duration_s(name)
    parallel_api_test(BusSpeedParallelEnv(name, duration_s=duration, shared_reward=shared), num_cycles=duration + 50)


def test_registered_with_gymnasium_and_declared_as_an_entry_point():
    env = gymnasium.make("safestop/BusSpeed-v0", scenario="bellaire", duration_s=30)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs) and isinstance(env.unwrapped, BusSpeedEnv)
    flat = gymnasium.make("safestop.envs:safestop/BusSpeedFlat-v0", scenario="bellaire-4bus", duration_s=30)
    assert isinstance(flat.observation_space, gymnasium.spaces.Box)
    assert flat.reset(seed=0)[0].shape == flat.observation_space.shape
    entry = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["entry-points"]["gymnasium.envs"]
    assert entry == {"safestop": "safestop.envs:register_envs"}


# --- determinism and seeds ------------------------------------------------------------------------------
def _drive(env, seed: int, actions_seed: int):
    obs, info = env.reset(seed=seed)
    agent = masked_random(actions_seed)
    observations, rewards = [obs], []
    done = False
    while not done:
        obs, reward, terminated, truncated, info = env.step(agent(obs, info))
        observations.append(obs)
        rewards.append(reward)
        done = terminated or truncated
    return observations, rewards, env.result()


def test_same_seed_and_actions_give_identical_observations_rewards_and_tables():
    runs = [_drive(BusSpeedEnv("bellaire-peak", bus=1, duration_s=900), 4, 9) for _ in range(2)]
    (obs_a, rew_a, res_a), (obs_b, rew_b, res_b) = runs
    assert rew_a == rew_b and len(obs_a) == 901
    for a, b in zip(obs_a, obs_b, strict=True):
        assert a.keys() == b.keys()
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])
    assert_same_tables(res_a, res_b)
    obs_c, rew_c, res_c = _drive(BusSpeedEnv("bellaire-peak", bus=1, duration_s=900), 5, 9)
    assert rew_c != rew_a
    assert not res_c.tables["passengers"].equals(res_a.tables["passengers"])


def test_a_seed_roots_a_stream_of_independent_episode_seeds_and_bad_seeds_are_refused():
    from safestop.envs.bus_env import episode_seed

    env = BusSpeedEnv("bellaire", duration_s=10)
    assert env.reset(seed=5)[1]["seed"] == 5  # the passengers of simulate --seed 5
    following = [env.reset()[1]["seed"] for _ in range(3)]
    assert following == [episode_seed(5, k) for k in (1, 2, 3)]
    assert 6 not in following and len(set(following)) == 3  # not s + 1: that is the next env's first episode
    assert env.reset(seed=5)[1]["seed"] == 5 and env.reset()[1]["seed"] == following[0]  # a seed restarts its stream
    for bad in (-1, 1.5, "3", True):
        with pytest.raises(ConfigError, match="seed must be a non-negative integer"):
            env.reset(seed=bad)  # type: ignore[arg-type]


def test_no_two_episodes_of_a_4_env_vector_share_a_passenger_stream():
    from gymnasium.vector import SyncVectorEnv

    vec = SyncVectorEnv([lambda: BusSpeedEnv("bellaire", duration_s=30) for _ in range(4)])
    episodes: set[tuple[int, int, float]] = set()

    def note() -> None:
        for i, env in enumerate(vec.envs):
            ep = env.unwrapped._episode
            # the episode's passenger stream, by its first draw: the uniform of stop 1's first arrival batch
            episodes.add((i, ep.seed, ep.plant._exo._arrival[1][0]))

    vec.reset(seed=0)  # Gymnasium seeds env i with 0 + i
    note()
    for _ in range(5 * 31):  # five episodes of 30 s each (the step after the last resets the env)
        vec.step(np.ones(4, np.int64))
        note()
    vec.close()
    assert {i for i, _, _ in episodes} == {0, 1, 2, 3} and len(episodes) >= 4 * 5
    assert len({seed for _, seed, _ in episodes}) == len(episodes)
    assert len({draw for _, _, draw in episodes}) == len(episodes)


def test_the_episode_is_truncated_at_the_duration_and_terminated_when_the_bus_has_no_trip_left():
    env = BusSpeedEnv("bellaire", duration_s=50)
    env.reset(seed=0)
    for t in range(50):
        _, _, terminated, truncated, _ = env.step(1 if t < 30 else 2)
        assert not terminated and truncated == (t == 49)
    with pytest.raises(gymnasium.error.ResetNeeded):
        env.step(1)
    # one trip only, and a run long enough to finish it: terminated when the bus parks at the depot
    data = builtin_scenario("bellaire").model_dump()
    data["timetable"]["service_span_s"] = 500
    short = Scenario.from_dict(data)
    env = BusSpeedEnv(short, duration_s=2000, plant_info=True)
    result = run_episode(env, PolicyAgent("baseline"), seed=1)
    assert result.duration_s == 585 + 1  # arrives back at 585 s, parked from the next second
    assert result.tables["departures"]["departure_s"].isna().sum() == 1


# --- the adapters against simulate ---------------------------------------------------------------------
@pytest.mark.parametrize(("name", "policy", "params"), [
    ("bellaire", "lookahead", {"horizon_s": 5}),
    ("bellaire", "baseline", {}),
    ("bellaire-peak", "baseline", {}),
    ("bellaire-peak", "lookahead", {"horizon_s": 3}),  # the agent solves its own bus's problem only
])
def test_the_env_driven_by_a_policy_adapter_gives_the_tables_of_simulate(name, policy, params):
    sc = builtin_scenario(name)
    background = make_policy(policy, **params)  # the other buses of bellaire-peak run the same policy
    env = BusSpeedEnv(sc, bus=sc.timetable.buses - 1, duration_s=900, background=background, plant_info=True)
    agent = PolicyAgent(policy, **params)
    result = run_episode(env, agent, seed=3)
    reference = simulate(make_policy(policy, **params), BuiltinPlant(sc), seed=3, duration_s=900, record_timing=False)
    assert_same_tables(result, reference)
    np.testing.assert_array_equal(result.cost, reference.cost)
    assert result.summary["policy"] == reference.summary["policy"]


@pytest.mark.parametrize(("policy", "params"), [("lookahead", {"horizon_s": 5}), ("forward-headway", {})])
def test_the_parallel_env_driven_by_a_policy_adapter_gives_the_tables_of_simulate(policy, params):
    sc = make_policy(policy, **params).adapt_scenario(builtin_scenario("bellaire-4bus"))
    env = BusSpeedParallelEnv(sc, duration_s=900, plant_info=True)
    agent = PolicyAgent(policy, **params)
    obs, infos = env.reset(seed=2)
    while env.agents:
        obs, _, _, _, infos = env.step(agent.act_all(obs, infos))
    reference = simulate(make_policy(policy, **params), BuiltinPlant(sc), seed=2, duration_s=900, record_timing=False)
    assert_same_tables(env.result(agent.describe()), reference)


# --- the reward is -J ----------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["bellaire", "bellaire-peak"])
def test_the_sum_of_rewards_is_minus_j_recomputed_from_the_tables(name):
    env = BusSpeedEnv(name, duration_s=1200)
    obs, info = env.reset(seed=8)
    agent = masked_random(1)
    total = 0.0
    done = False
    while not done:
        obs, reward, terminated, truncated, info = env.step(agent(obs, info))
        cost = info["cost"]
        assert cost["queue"] + cost["position"] + cost["speed"] == pytest.approx(cost["total"], rel=1e-12, abs=1e-9)
        assert reward == -cost["total"]
        total += reward
        done = terminated or truncated
    result = env.result()
    assert total == pytest.approx(-j_from_tables(env.config.scenario, result), rel=1e-9)
    assert total == pytest.approx(-float(result.cost.sum()), rel=1e-12)


def test_per_bus_and_shared_rewards_of_the_parallel_env():
    for shared in (False, True):
        env = BusSpeedParallelEnv("bellaire-4bus", duration_s=600, shared_reward=shared)
        obs, infos = env.reset(seed=1)
        rng = np.random.default_rng(0)
        fleet = 0.0
        while env.agents:
            actions = {a: int(rng.choice(np.flatnonzero(infos[a]["action_mask"]))) for a in env.agents}
            obs, rewards, _, _, infos = env.step(actions)
            some = next(iter(infos.values()))["cost"]
            fleet -= some["total"]
            for a, r in rewards.items():
                c = infos[a]["cost"]
                assert r == (-c["total"] if shared else -(c["queue"] + c["bus_position"] + c["bus_speed"]))
        assert fleet == pytest.approx(-j_from_tables(env.config.scenario, env.result()), rel=1e-9)


# --- bad and refused actions -----------------------------------------------------------------------------
@pytest.mark.parametrize(("action", "message"), [
    (3, "must be 0 .slow down by lam., 1 .keep the level. or 2 .speed up by lam., got 3"),
    (-1, "got -1"),
    (1.0, "must be an integer 0, 1 or 2"),
    ("1", "must be an integer 0, 1 or 2"),
    (True, "must be an integer 0, 1 or 2"),
    (np.array([1]), r"got an array of shape \(1,\)"),
    (np.array([[0, 1]]), r"got an array of shape \(1, 2\)"),
])
def test_bad_actions_raise_a_clear_error(action, message):
    env = BusSpeedEnv("bellaire", duration_s=20)
    env.reset(seed=0)
    with pytest.raises(InvalidActionError, match=message):
        env.step(action)
    env.step(np.int64(1))
    env.step(np.array(1))  # a 0-d integer array, as Stable-Baselines3's predict gives it


def test_parallel_env_refuses_missing_and_unknown_agents():
    env = BusSpeedParallelEnv("bellaire-4bus", duration_s=20)
    env.reset(seed=0)
    with pytest.raises(InvalidActionError, match="no action for live agent"):
        env.step({})
    with pytest.raises(InvalidActionError, match="no such agent"):
        env.step({**{a: 1 for a in env.agents}, "bus_9": 1})
    with pytest.raises(InvalidActionError, match="action of bus_0 must be"):
        env.step({a: 7 for a in env.agents})


def test_refused_actions_are_masked_raise_on_request_and_are_projected_by_default():
    env = BusSpeedEnv("bellaire", duration_s=700, infeasible_action="raise")
    obs, info = env.reset(seed=2)
    np.testing.assert_array_equal(info["action_mask"], [0, 1, 0])  # dwelling at the depot before 30 s
    with pytest.raises(InfeasibleActionError, match=r"action 2 asks for level 1, which the rules forbid; "
                                                    r"allowed actions \[1\]"):
        env.step(2)
    agent = masked_random(3)
    refused = 0
    seen_zone = False
    done = False
    while not done:
        mask = info["action_mask"]
        for bad in np.flatnonzero(mask == 0):
            with pytest.raises(InfeasibleActionError):
                env.step(int(bad))
            refused += 1
        if obs["mode"] == 2 and obs["distance_to_zone_m"][0] <= 0:
            seen_zone = True  # inside a zone the only action left is the stop
            np.testing.assert_array_equal(mask, [1, 0, 0])
        obs, _, terminated, truncated, info = env.step(agent(obs, info))
        done = terminated or truncated
    assert refused > 500 and seen_zone
    # the refused attempts changed nothing: the same run without them gives the same tables
    _, _, clean = _drive(BusSpeedEnv("bellaire", duration_s=700), 2, 3)
    assert_same_tables(env.result(), clean)
    projecting = BusSpeedEnv("bellaire", duration_s=40)
    projecting.reset(seed=2)
    _, _, _, _, info = projecting.step(0)
    assert info["action_projected"] and info["action_applied"] == 1 and info["level"] == 0


# --- other plants and scenarios ------------------------------------------------------------------------------
def test_the_env_runs_on_sumo_and_gives_the_tables_of_simulate_on_sumo():
    from safestop.plants.backends import make_plant

    sc = builtin_scenario("bellaire")
    env = BusSpeedEnv(sc, backend="sumo", traffic="light", duration_s=200, plant_info=True)
    result = run_episode(env, PolicyAgent("baseline"), seed=4)
    env.close()
    assert result.backend == "sumo"
    plant = make_plant("sumo", sc, traffic="light")
    reference = simulate(make_policy("baseline"), plant, seed=4, duration_s=200, record_timing=False)
    assert_same_tables(result, reference)


@pytest.fixture(scope="module")
def gtfs_scenario() -> Scenario:
    from safestop.gtfs.importer import import_route

    return import_route(CAIRNS, "112", date="2014-05-26", start="07:00", end="09:00").scenario


def test_the_env_takes_a_gtfs_import(gtfs_scenario):
    check_env(BusSpeedEnv(gtfs_scenario, duration_s=120), skip_render_check=True)
    env = BusSpeedEnv(gtfs_scenario, duration_s=1500)
    _, rewards, result = _drive(env, 0, 0)
    assert sum(rewards) == pytest.approx(-j_from_tables(gtfs_scenario, result), rel=1e-9)
    parallel_api_test(BusSpeedParallelEnv(gtfs_scenario, duration_s=100), num_cycles=120)


def test_bad_settings_are_one_line_config_errors():
    with pytest.raises(ConfigError, match="`bus` must be a bus index from 0 to 3, got 4"):
        BusSpeedEnv("bellaire-4bus", bus=4)
    with pytest.raises(ConfigError, match="`reward` must be 'total' or 'bus'"):
        BusSpeedEnv("bellaire", reward="mine")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="infeasible_action must be 'project' or 'raise'"):
        BusSpeedEnv("bellaire", infeasible_action="ignore")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="`backend` must be one of builtin, sumo"):
        BusSpeedEnv("bellaire", backend="carla")
    with pytest.raises(ConfigError, match="duration_s must be a positive number of seconds"):
        BusSpeedEnv("bellaire", duration_s=0)


# --- agents and `safestop rl evaluate` -------------------------------------------------------------------
def first_allowed(obs, info):
    """A module-level agent for ``--agent test_envs:first_allowed``: keep the level when allowed."""
    mask = info["action_mask"]
    return 1 if mask[1] else int(np.flatnonzero(mask)[0])


class _FakeModel:
    """What SB3Agent needs of a Stable-Baselines3 model: its observation space and predict()."""

    def __init__(self, space):
        self.observation_space = space
        self.seen = []

    def predict(self, obs, deterministic=True):
        self.seen.append(obs)
        return np.array(1), None


def test_sb3_agent_flattens_the_dict_observation_for_a_box_model():
    from gymnasium import spaces

    from safestop.envs.agents import SB3Agent

    env = BusSpeedEnv("bellaire", duration_s=40)
    flat_space = spaces.flatten_space(env.observation_space)
    model = _FakeModel(flat_space)
    agent = SB3Agent(model, env.observation_space)
    obs, info = env.reset(seed=0)
    assert agent(obs, info) == 1
    np.testing.assert_array_equal(model.seen[0], spaces.flatten(env.observation_space, obs))
    assert flat_space.contains(model.seen[0])


def test_rl_evaluate_writes_compare_tables_and_a_policy_agent_matches_the_policy(tmp_path):
    from safestop.cli.main import main

    out = tmp_path / "eval"
    main(["rl", "evaluate", "--agent", "policy:lookahead:horizon_s=5", "--label", "dp-agent",
          "--baselines", "baseline,lookahead:horizon_s=5", "--runs", "2", "--duration", "300",
          "--out", str(out), "--no-timing"])
    for name in ("report.md", "report.html", "compare.json", "scenario.toml", "tables/summary.csv",
                 "tables/reductions.csv", "runs/dp-agent/seed-1/trajectory.parquet"):
        assert (out / name).is_file(), name
    summary = pd.read_csv(out / "tables" / "summary.csv")
    assert list(summary.columns) == ["measure", "baseline", "lookahead:horizon_s=5", "dp-agent"]
    assert summary["dp-agent"].equals(summary["lookahead:horizon_s=5"])  # the adapter is the policy itself
    for seed in (0, 1):
        for table in ("trajectory", "passengers", "departures"):
            a = pd.read_parquet(out / "runs" / "dp-agent" / f"seed-{seed}" / f"{table}.parquet")
            b = pd.read_parquet(out / "runs" / "lookahead_horizon_s=5" / f"seed-{seed}" / f"{table}.parquet")
            pd.testing.assert_frame_equal(a, b)
    assert "safestop rl evaluate --agent policy:lookahead:horizon_s=5" in (out / "report.md").read_text()


def test_rl_evaluate_runs_a_python_callable(tmp_path):
    from safestop.envs.evaluate import evaluate

    result = evaluate("bellaire-4bus", "test_envs:first_allowed", baselines="baseline", runs=2, duration_s=200,
                      bus=2, timing=False, out=tmp_path / "eval")
    assert [s.label for s in result.specs] == ["baseline", "first_allowed"]
    assert result.runs("first_allowed")[0].summary["policy"] == {"name": "first_allowed"}
    assert len(result.reductions()) == 1


@pytest.mark.parametrize(("agent", "message"), [
    ("no_such_module_xyz:agent", "--agent no_such_module_xyz:agent: No module named"),
    ("missing-model.zip", "--agent: no such model file"),
    ("justtext", "--agent must be module:function, a model .zip or policy:NAME"),
    ("policy:warp-drive", "--agent: unknown policy 'warp-drive'"),
    ("os:system", "--agent os:system: must be called as f(observation, info) -> action"),
    ("os:getcwd", "--agent os:getcwd: must be called as f(observation, info) -> action"),
])
def test_rl_evaluate_bad_agent_is_one_line_and_exit_2(tmp_path, capsys, agent, message):
    from safestop.cli.main import main

    out = tmp_path / "eval"
    with pytest.raises(SystemExit) as exc:
        main(["rl", "evaluate", "--agent", agent, "--runs", "2", "--duration", "10", "--out", str(out)])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err
    assert not out.exists()


def test_rl_evaluate_bad_background_and_baselines_name_their_flags(tmp_path, capsys):
    from safestop.cli.main import main

    for argv, start in ((["--background", "nosuch"], "safestop: --background: unknown policy 'nosuch'"),
                        (["--baselines", "nosuch"], "safestop: --baselines: unknown policy 'nosuch'"),
                        (["--bus", "5"], "safestop: --bus must be a bus index from 0 to 0, got 5")):
        with pytest.raises(SystemExit) as exc:
            main(["rl", "evaluate", "--agent", "policy:baseline", "--runs", "2", "--duration", "10",
                  "--out", str(tmp_path / "e"), *argv])
        assert exc.value.code == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and err.startswith(start), err
        assert not (tmp_path / "e").exists()


def test_rl_evaluate_flags_follow_the_other_commands(tmp_path, capsys):
    """`--runs` has compare's bounds; `--out` refuses a folder of other files and names the flag."""
    from safestop.cli.main import main

    with pytest.raises(SystemExit) as exc:
        main(["rl", "evaluate", "--agent", "policy:baseline", "--runs", "1", "--out", str(tmp_path / "a")])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--runs" in err and "2 to 1000" in err
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    with pytest.raises(SystemExit) as exc:
        main(["rl", "evaluate", "--agent", "policy:baseline", "--baselines", "", "--runs", "2", "--duration", "10",
              "--out", str(mine)])
    assert exc.value.code == 2
    assert (mine / "notes.txt").read_text() == "keep me" and sorted(p.name for p in mine.iterdir()) == ["notes.txt"]
    assert "--out" in capsys.readouterr().err


def test_the_flat_env_gives_gymnasiums_flattening_exactly():
    from gymnasium import spaces

    for name in ("bellaire", "bellaire-4bus"):
        flat = make_flat(scenario=name, duration_s=400, bus=1 if name != "bellaire" else 0)
        inner = flat.unwrapped
        assert flat.observation_space == spaces.flatten_space(inner.observation_space)
        obs, info = flat.reset(seed=2)
        agent = masked_random(0)
        done = False
        while not done:
            expected = spaces.flatten(inner.observation_space, observe_dict(inner))
            assert obs.dtype == expected.dtype
            np.testing.assert_array_equal(obs, expected)
            # a Dict whose entries are not observe()'s slices of one array takes the entry-by-entry path
            rebuilt = {key: value.copy() if isinstance(value, np.ndarray) else value
                       for key, value in observe_dict(inner).items()}
            np.testing.assert_array_equal(flat.observation(rebuilt), expected)
            obs, _, terminated, truncated, info = flat.step(agent(obs, info))
            done = terminated or truncated


def observe_dict(env):
    from safestop.envs.observation import observe

    return observe(env.model, env._episode.state, env.bus)


def test_render_gives_the_time_space_diagram_so_far_and_a_bad_render_mode_is_a_field_error():
    env = gymnasium.make("safestop/BusSpeed-v0", scenario="bellaire-4bus", duration_s=300, render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    for _ in range(200):
        env.step(2)
    later = env.render()
    assert first.dtype == np.uint8 and first.ndim == 3 and first.shape[2] == 3 and later.shape == first.shape
    assert not np.array_equal(first, later)  # the buses' lines are drawn as they go
    assert BusSpeedEnv("bellaire", duration_s=10).render() is None
    with pytest.raises(ConfigError, match="`render_mode` must be None or 'rgb_array'"):
        BusSpeedEnv("bellaire", render_mode="ansi")


def test_action_masks_after_the_episode_ended_asks_for_a_reset():
    env = BusSpeedEnv("bellaire", duration_s=5)
    env.reset(seed=0)
    for _ in range(5):
        assert env.action_masks().dtype == bool
        env.step(1)
    with pytest.raises(gymnasium.error.ResetNeeded, match="the episode is over"):
        env.action_masks()


def test_the_parallel_env_state_is_every_bus_observation_flattened():
    from gymnasium import spaces

    env = BusSpeedParallelEnv("bellaire-4bus", duration_s=50)
    obs, _ = env.reset(seed=1)
    state = env.state()
    assert env.state_space.contains(state) and state.shape == env.state_space.shape
    n = spaces.flatdim(env.observation_space("bus_0"))
    np.testing.assert_array_equal(state[:n], spaces.flatten(env.observation_space("bus_0"), obs["bus_0"]))


def test_the_scaling_and_mask_wrappers():
    from safestop.envs.wrappers import MaskObservation, ScaleObservation

    scaled = ScaleObservation(make_flat(scenario="bellaire-peak", duration_s=600))
    masked = MaskObservation(ScaleObservation(BusSpeedEnv("bellaire-peak", duration_s=600)))
    check_env(masked, skip_render_check=True)
    obs, info = scaled.reset(seed=0)
    mobs, minfo = masked.reset(seed=0)
    np.testing.assert_array_equal(mobs[:-3], obs)
    np.testing.assert_array_equal(mobs[-3:], info["action_mask"])
    for _ in range(500):
        obs, *_ = scaled.step(2)
        mobs, *_, minfo = masked.step(2)
        assert np.abs(obs).max() <= 3.0  # of order one: positions over the loop, times over the trip
        np.testing.assert_array_equal(mobs[-3:], minfo["action_mask"])
    assert masked.action_masks().tolist() == [bool(m) for m in minfo["action_mask"]]


class _SlowToLoad:
    """An agent whose prepare() takes a while (a model load): it must not count as a decision."""

    def __init__(self):
        self.ready = False

    def prepare(self):
        import time

        time.sleep(0.3)
        self.ready = True

    def __call__(self, obs, info):
        assert self.ready
        return 1 if info["action_mask"][1] else int(np.flatnonzero(info["action_mask"])[0])


slow_to_load = _SlowToLoad()


def test_an_agents_prepare_runs_before_the_episodes_and_is_not_a_decision(tmp_path):
    from safestop.envs.evaluate import evaluate

    result = evaluate("bellaire", "test_envs:slow_to_load", baselines="baseline", runs=2, duration_s=60,
                      out=tmp_path / "eval")
    decisions = result.runs("slow_to_load")[0].summary["decisions"]
    assert decisions["count"] == 60 and decisions["max_ms"] < 100, decisions


@pytest.mark.parametrize("reward", ["total", "bus"])
def test_lean_step_infos_keep_only_what_they_name_and_the_same_run(reward):
    def make(step_info):
        return BusSpeedEnv("bellaire-4bus", bus=1, duration_s=200, reward=reward, step_info=step_info)

    full, mask, none = make("full"), make("mask"), make("none")
    for env in (full, mask, none):
        env.reset(seed=4)
    for k in range(200):
        obs_f, reward_f, term_f, trunc_f, info_f = full.step(k % 3)
        obs_m, reward_m, term_m, trunc_m, info_m = mask.step(k % 3)
        obs_n, reward_n, term_n, trunc_n, info_n = none.step(k % 3)
        assert list(info_m) == ["action_mask"] and np.array_equal(info_f["action_mask"], info_m["action_mask"])
        assert info_n == {}
        if not (term_n or trunc_n):  # the mask of an "none" env is one action_masks() call away
            assert np.array_equal(none.action_masks(), info_f["action_mask"].astype(bool))
        assert reward_f == reward_m == reward_n and term_f == term_m == term_n and trunc_f == trunc_m == trunc_n
        for key, value in obs_f.items():
            assert np.array_equal(value, obs_m[key]) and np.array_equal(value, obs_n[key])
    assert_same_tables(full.result(), mask.result())
    assert_same_tables(full.result(), none.result())
    with pytest.raises(ConfigError, match="`step_info` must be 'full', 'mask' or 'none'"):
        BusSpeedEnv("bellaire", step_info="some")


def test_an_unknown_setting_is_refused_as_python_refuses_an_unknown_keyword():
    from safestop.envs.parallel import BusSpeedParallelEnv

    for make in (BusSpeedEnv, BusSpeedParallelEnv):
        with pytest.raises(TypeError, match="unexpected keyword argument 'bakend'"):
            make("bellaire", bakend="builtin")
