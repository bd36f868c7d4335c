"""The exact solver alone: process time of ``solve`` on the same states, beside another version of it.

States are sampled along a simulated hour (every state where bus 0 has a choice, one in three,
seed 0, under the LA 5 controller) of ``bellaire`` (schedule mode), ``bellaire`` in headway mode
(a dwelling bus with a choice: the general program's dwell), ``bellaire`` with boarding times per
rider (1-4 s), ``bellaire-od`` (origin-destination alighting) and ``dense-od`` (16 stops 150 m
apart with an OD table, where boarders' destinations are branched on: ``bench_od.py``'s); each
state is then solved at the horizons given, and the median over ``--repeats`` of the totals is
printed (ms of process time, so other processes on the machine count less).

``--against FILE`` loads another version's ``control/dp.py`` (for example the old main's, from a
worktree of it) beside this one and times the two on the same states in alternation (old, new,
new, old, ... within one process, so a change of the machine's load falls on both), printing both
medians and the median of the repeats' new / old (each repeat's two runs are adjacent in time).
It first checks that the two give the same plans (first level and expected cost) on every state.

Run: ``python benchmarks/bench_solver.py [--repeats 5] [--horizons 5,9,15] [--against OLD/dp.py]``.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import statistics
import sys
import time
from pathlib import Path
from types import ModuleType

import numpy as np
from bench_od import dense

from safestop import builtin_scenario, make_policy
from safestop.control import dp
from safestop.model.plant import PlantModel, PlantState, advance, initial_state
from safestop.model.randomness import ExogenousProcess
from safestop.model.scenario import Scenario

TIMES = {"values": [1, 2, 3, 4], "cdf": [0.2, 0.6, 0.9, 1.0]}


def scenarios() -> dict[str, Scenario]:
    data = builtin_scenario("bellaire").model_dump()
    return {
        "bellaire": builtin_scenario("bellaire"),
        "headway": Scenario.from_dict(dict(data, operations={**data["operations"], "mode": "headway"})),
        "per-rider": Scenario.from_dict(dict(data, boarding={**data["boarding"], "board_time_s": TIMES})),
        "bellaire-od": builtin_scenario("bellaire-od"),
        "dense-od": dense(True),
    }


def sample_states(sc: Scenario, seed: int = 0) -> tuple[PlantModel, list[PlantState]]:
    """One in three states of an hour where bus 0 has more than one feasible level."""
    model = PlantModel(sc)
    exo = ExogenousProcess(sc, seed)
    state = initial_state(model, exo)
    policy = make_policy("lookahead", horizon_s=5)
    policy.reset(model)
    rng = np.random.default_rng(seed)
    states = []
    while state.t_s < 3600:
        if len(model.feasible_levels(state, state.buses[0])) > 1 and rng.random() < 1 / 3:
            states.append(state.copy())
        advance(model, state, policy.decide(state), exo)
    return model, states


def load_dp(path: str) -> ModuleType:
    """Another version's ``dp.py`` as a module of its own (it imports this version's rules and kernels)."""
    spec = importlib.util.spec_from_file_location("safestop.control._dp_against", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def as_read_by(module: ModuleType, model: PlantModel, states: list[PlantState]) -> list[PlantState]:
    """``states`` as ``module`` reads them: a version from before ``BusState.board_elapsed_s`` read the
    door's elapsed seconds (boarding times per rider) from ``board_credit``."""
    if model.board_time is None or "board_elapsed_s" in Path(module.__file__ or "").read_text():
        return states
    out = []
    for st in states:
        old = st.copy()
        for bus in old.buses:
            bus.board_credit = float(bus.board_elapsed_s)
        out.append(old)
    return out


def total_s(module: ModuleType, model: PlantModel, states: list[PlantState], h: int) -> float:
    start = time.process_time()
    for st in states:
        module.solve(module.LookaheadProblem(model, st, 0, h))
    return time.process_time() - start


def plans(module: ModuleType, model: PlantModel, states: list[PlantState], h: int) -> list[tuple[int, float]]:
    out = []
    for st in states:
        plan = module.solve(module.LookaheadProblem(model, st, 0, h))
        out.append((plan.first_level, plan.expected_cost))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--horizons", default="5,9,15")
    parser.add_argument("--against", help="another version's control/dp.py, timed in alternation with this one")
    args = parser.parse_args()
    horizons = [int(h) for h in args.horizons.split(",")]
    versions: dict[str, ModuleType] = {"new": dp}
    if args.against:
        versions = {"old": load_dp(args.against), "new": dp}
    print(f"load average at start: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    cols = [f"{v} ms" for v in versions] + (["new/old"] if args.against else [])
    print(f"{'scenario':>12} {'states':>7} {'LA':>3} " + " ".join(f"{c:>9}" for c in cols))
    for name, sc in scenarios().items():
        model, states = sample_states(sc)
        read = {v: as_read_by(module, model, states) for v, module in versions.items()}
        for h in horizons:
            if args.against and plans(versions["old"], model, read["old"], h) != plans(dp, model, states, h):
                raise SystemExit(f"{name} LA {h}: the two versions' plans differ")
            totals: dict[str, list[float]] = {v: [] for v in versions}
            for r in range(args.repeats):
                order = list(versions.items())
                for v, module in order if r % 2 == 0 else order[::-1]:  # old, new, new, old, ...
                    totals[v].append(total_s(module, model, read[v], h))
            med = {v: statistics.median(t) * 1e3 for v, t in totals.items()}
            row = [f"{med[v]:9.1f}" for v in versions]
            if args.against:  # the median of the repeats' ratios: each pair ran side by side in time
                ratios = [n / o for n, o in zip(totals["new"], totals["old"], strict=True)]
                row.append(f"{statistics.median(ratios):9.3f}")
            print(f"{name:>12} {len(states):>7} {h:>3} " + " ".join(row), flush=True)
    print(f"load average at end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
