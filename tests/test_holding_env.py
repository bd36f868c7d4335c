"""The holding environment (safestop/BusHolding-v0 and its PettingZoo version): the checkers, the
holding rules as agents against ``simulate`` and ``compare``, the headway-variance reward, bad holds."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pandas as pd
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test

from safestop.envs.holding import FEATURES, BusHoldingEnv, BusHoldingParallelEnv, HoldingRuleAgent
from safestop.errors import ConfigError, FieldError
from safestop.model.builtin import corridor_data, corridor_scenario
from safestop.model.scenario import Scenario
from safestop.plants.builtin import BuiltinPlant
from safestop.policies import make_policy
from safestop.sim.results import TABLES
from safestop.sim.service_measures import headway_table
from safestop.sim.simulator import simulate

pytestmark = pytest.mark.usefixtures("quiet_space_bounds")  # the checkers' intended warnings (conftest)


def small_corridor():
    return corridor_scenario(stops=6, hours=1.0)


def run_rule_agent(agent: HoldingRuleAgent, sc: Scenario, *, seed: int, duration_s: int) -> BusHoldingEnv:
    """One episode of the rule agent in the env on the scenario as the rule runs it; the env, at its end."""
    env = BusHoldingEnv(agent.policy.adapt_scenario(sc), duration_s=duration_s, plant_info=True)
    obs, info = env.reset(seed=seed)
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(agent(obs, info))
        done = terminated or truncated
    return env


# --- the holding environment -----------------------------------------------------------------------
def test_the_holding_env_passes_gymnasiums_checker_and_pettingzoos_parallel_api_test():
    check_env(BusHoldingEnv(small_corridor(), duration_s=1500), skip_render_check=True)
    parallel_api_test(BusHoldingParallelEnv(small_corridor(), duration_s=1500), num_cycles=400)


def test_a_run_too_short_for_any_decision_is_one_step_that_only_ends_it():
    env = BusHoldingEnv(small_corridor(), duration_s=60)
    obs, info = env.reset(seed=0)
    assert "bus" not in info and not obs.any()  # no bus was ready at a control stop within the run
    _, reward, terminated, truncated, _ = env.step(np.array([30.0], np.float32))
    assert truncated and not terminated
    assert reward == pytest.approx(-env.result().summary["totals"]["cost_J"])  # the rewards still add up to -J


@pytest.mark.parametrize("vector", ["sync", "async"])
def test_a_vector_of_holding_envs_runs_through_episode_ends(vector):
    # the last step's info has no "bus" (no decision is left): Gymnasium's vectors stack every info
    # key into an array typed by its first value, and a None after ints broke them at the first end
    from gymnasium.vector import AsyncVectorEnv, SyncVectorEnv

    single = BusHoldingEnv(small_corridor(), duration_s=400)
    single.reset(seed=0)
    steps, done, info = 0, False, {}
    while not done:
        _, _, terminated, truncated, info = single.step(np.array([0.0], np.float32))
        done, steps = terminated or truncated, steps + 1
    assert "bus" not in info and info["t_s"] == 400

    def build() -> BusHoldingEnv:
        return BusHoldingEnv(small_corridor(), duration_s=400)

    vec = (SyncVectorEnv if vector == "sync" else AsyncVectorEnv)([build, build])
    try:
        vec.reset(seed=0)
        ends = np.zeros(2, int)
        buses_seen = False
        for _ in range(2 * steps + 2):
            _, _, terminated, truncated, infos = vec.step(np.zeros((2, 1), np.float32))
            ends += terminated | truncated
            buses_seen |= bool(infos.get("_bus", np.zeros(2, bool)).any())
        assert ends[0] == 2 and ends[1] >= 1 and buses_seen
    finally:
        vec.close()


@pytest.mark.parametrize(("rule", "params"), [
    ("no-control", {}),
    ("forward-headway", {}),
    ("forward-headway", {"measure_at": "ready", "gain": 0.8}),
    ("two-way", {}),
    ("self-coordinating", {}),
    ("schedule-holding", {}),
    ("schedule-holding", {"measure_at": "arrival"}),
])
def test_a_holding_rule_as_an_agent_gives_the_tables_of_simulate(rule, params):
    # the scenario as the rule runs it on every command (its virtual bus holds as its buses: issue 23)
    sc = make_policy(rule, **params).adapt_scenario(small_corridor())
    env = BusHoldingEnv(sc, duration_s=2400, plant_info=True)
    agent = HoldingRuleAgent(rule, **params)
    obs, info = env.reset(seed=3)
    done, total = False, 0.0
    while not done:
        obs, reward, terminated, truncated, info = env.step(agent(obs, info))
        total += reward
        done = terminated or truncated
    result = env.result(agent.describe())
    policy = make_policy(rule, **params)
    reference = simulate(policy, BuiltinPlant(policy.adapt_scenario(sc)), seed=3, duration_s=2400,
                         record_timing=False)
    for name in TABLES:
        pd.testing.assert_frame_equal(result.tables[name], reference.tables[name], check_exact=True)
    assert total == pytest.approx(-float(reference.summary["totals"]["cost_J"]), rel=1e-9)


def test_holding_rules_as_agents_give_compares_tables_exactly():
    """The rules' runs through the env, on compare's seeds, are compare's runs: summary, waits and headways."""
    from safestop.experiments.compare.run import compare, parse_policies

    sc = small_corridor()
    specs = parse_policies("no-control,forward-headway:measure_at=ready,two-way")
    result = compare(sc, specs, runs=2, first_seed=5, duration_s=1800, workers=1, timing=False)
    for spec in specs:
        for record in result.runs(spec.label):
            agent = HoldingRuleAgent(spec.name, **dict(spec.params))
            env = run_rule_agent(agent, sc, seed=record.seed, duration_s=1800)
            mine = env.result(agent.describe())
            assert mine.summary == record.summary, (spec.label, record.seed)
            pd.testing.assert_frame_equal(headway_table(mine.tables["departures"]), record.headways, check_exact=True)


def crowded_corridor():
    """A 6-stop corridor at 20 riders a minute: buses bunch at once, and three or four are ready in one second."""
    data = corridor_data(stops=6, hours=1.0)
    data["demand"]["rate_per_h"] = 1200.0
    return Scenario.from_dict(data, source="crowded corridor")


def test_tied_buses_in_the_env_follow_the_rules_same_second_rule():
    """Three or four buses ready (or arrived) in one second: the rule agent holds them as compare's rule does.

    Each measures from the bus before it moved by that bus's extra hold (issue 23), not a forward
    headway of 0 for every bus after the first (the env's agent before); and ``only_between_buses``
    skips the buses the policy skips.
    """
    from safestop.experiments.compare.run import compare, parse_policies

    sc = crowded_corridor()
    specs = parse_policies("forward-headway:gain=0.8:slack_s=30:measure_at=ready,"
                           "forward-headway:gain=0.8:slack_s=30,"
                           "forward-headway:gain=0.4:slack_s=30:measure_at=ready:only_between_buses=true")
    result = compare(sc, specs, runs=2, first_seed=0, duration_s=1800, workers=1, timing=False)
    for spec in specs:
        largest_group = 0
        for record in result.runs(spec.label):
            agent = HoldingRuleAgent(spec.name, **dict(spec.params))
            env = run_rule_agent(agent, sc, seed=record.seed, duration_s=1800)
            assert env.result(agent.describe()).summary == record.summary, (spec.label, record.seed)
            ties = Counter((stop, t) for _, stop, t, _ in agent.policy.holds)
            largest_group = max(largest_group, *ties.values())
        if "only_between_buses" not in spec.params:  # the case is exercised: three or more in one second
            assert largest_group >= 3, spec.label


def test_the_parallel_holding_env_with_a_rule_per_bus_gives_the_same_tables():
    sc = small_corridor()
    single = BusHoldingEnv(sc, duration_s=1800, plant_info=True)
    agent = HoldingRuleAgent("forward-headway")
    obs, info = single.reset(seed=1)
    done = False
    while not done:
        obs, _, terminated, truncated, info = single.step(agent(obs, info))
        done = terminated or truncated
    par = BusHoldingParallelEnv(sc, duration_s=1800, plant_info=True)
    rule = HoldingRuleAgent("forward-headway")  # one rule serves every bus
    obs, infos = par.reset(seed=1)
    while par.agents:
        assert par.state().shape == (len(par.possible_agents), len(FEATURES))
        actions = {a: rule(obs[a], inf) if inf["deciding"] else np.zeros(1, np.float32) for a, inf in infos.items()}
        obs, _, _, _, infos = par.step(actions)
    for name in TABLES:
        pd.testing.assert_frame_equal(par.result().tables[name], single.result().tables[name], check_exact=True)


def test_the_headway_variance_reward_and_bad_holds():
    env = BusHoldingEnv(small_corridor(), duration_s=1500, reward="headway_variance")
    env.reset(seed=0)
    rewards = [env.step(np.array([30.0], np.float32))[1] for _ in range(5)]
    assert all(r <= 0 for r in rewards)
    for bad in (np.array([-1.0]), np.array([np.nan]), "3", np.array([1.0, 2.0])):
        with pytest.raises(ConfigError, match="must be one hold in seconds"):
            env.step(bad)
    with pytest.raises(FieldError, match="`reward` must be 'cost' or 'headway_variance'"):
        BusHoldingEnv(small_corridor(), reward="mine")  # type: ignore[arg-type]


def test_render_and_a_bad_render_mode_in_the_holding_and_parallel_envs():
    from safestop.envs.parallel import BusSpeedParallelEnv

    env = BusHoldingEnv(small_corridor(), duration_s=900, render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(3):
        env.step(np.array([10.0], np.float32))
    assert env.render().dtype == np.uint8
    par = BusSpeedParallelEnv("bellaire-4bus", duration_s=30, render_mode="rgb_array")
    par.reset(seed=0)
    assert par.render().shape[2] == 3
    for make in (BusHoldingEnv, BusHoldingParallelEnv, BusSpeedParallelEnv):
        with pytest.raises(ConfigError, match="`render_mode` must be None or 'rgb_array'"):
            make(render_mode="human")
