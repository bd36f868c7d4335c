"""Named RL tasks: a scenario, an environment, a horizon, training seeds and held-out evaluation seeds.

A task fixes everything an RL result depends on besides the agent, so that two papers' numbers on
``bellaire-peak`` are numbers on one problem. ``safestop rl benchmark`` scores reference agents on
every task's held-out seeds (:mod:`safestop.envs.benchmark`); an agent trained on ``train_seeds``
and scored on ``eval_seeds`` is scored as they are.

- ``bellaire``: the paper's loop, one bus. A **sanity** task, never a headline: under the default
  projection of refused actions "always speed up" is close to the whole-trip DP there.
- ``bellaire-peak``: one bus (bus 0) of four through a peak hour (demand doubles, traffic drawn per
  trip); the other three follow the timetable.
- ``bellaire-peak-headway``: the same in headway mode: the agent also decides when bus 0 leaves
  each street stop (from the moment its riders are off to the hold cap), so "always speed up"
  leaves every stop at once.
- ``bellaire-4bus``: every bus an agent (the PettingZoo env), the paper's loop with 4 buses. Not a
  headline task: "every bus speeds up" beats the DP there, in schedule mode and (with a negative J:
  buses ahead of the timetable) in headway mode (docs/rl.md, the figures).
- ``cairns-112``: a real route, TransLink Cairns route 112 (a 21.2 km loop of 19 stops imported
  from the shipped GTFS feed, 07:00-09:00 on 2014-05-26), one bus; ``cairns-112-headway`` the same in
  headway mode (the agent also decides when to leave each stop), the imported route's headline task.
- ``corridor-35-holding``: the EXACT testbed's corridor, its four hours, in headway mode, the
  holding environment (``safestop/BusHolding-v0``): every bus decides how long to hold at each stop
  departure. Four hours, not one: in the first hour the headways have not yet decayed and no hold
  pays on J (docs/rl.md).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from typing import Literal

from safestop.errors import FieldError
from safestop.model.builtin import builtin_scenario
from safestop.model.scenario import Scenario

__all__ = ["TASKS", "Task", "get_task", "task_names"]

TaskKind = Literal["speed", "fleet", "holding"]


def _shipped(name: str) -> Callable[[], Scenario]:
    def load() -> Scenario:
        from safestop.model.builtin import load_scenario

        with resources.as_file(resources.files("safestop.envs") / "data" / f"{name}.toml") as path:
            return load_scenario(str(path))

    return load


@dataclass(frozen=True)
class Task:
    """One benchmark task (see the module docstring)."""

    name: str
    kind: TaskKind  # speed: one bus (BusSpeedEnv); fleet: every bus (BusSpeedParallelEnv); holding
    build_scenario: Callable[[], Scenario]
    duration_s: int
    train_seeds: range
    eval_seeds: range
    description: str
    sanity: bool = False  # kept to check the machinery; never a headline task
    bus: int = 0
    operating_mode: str | None = None  # "headway": the agent also decides when to leave each stop
    headline: bool = False  # measured a headline task (docs/rl.md); tests/test_rl_benchmark.py checks it

    def scenario(self) -> Scenario:
        """The task's scenario (built on each call: a shipped file is read, a built-in one made)."""
        return self.build_scenario()


TRAIN = range(0, 1_000_000)
EVAL = range(1_000_000, 1_000_010)  # ten held-out seeds, far from every training seed

TASKS: dict[str, Task] = {
    task.name: task for task in (
        Task("bellaire", "speed", lambda: builtin_scenario("bellaire"), 3600, TRAIN, EVAL,
             "the paper's loop, one bus (a sanity task: a constant agent is near the whole-trip DP)", sanity=True),
        Task("bellaire-peak", "speed", lambda: builtin_scenario("bellaire-peak"), 5400, TRAIN, EVAL,
             "bus 0 of 4 through a peak hour (demand doubles from 20 to 50 min, lognormal traffic), "
             "the others on the timetable"),
        Task("bellaire-peak-headway", "speed", lambda: builtin_scenario("bellaire-peak"), 5400, TRAIN, EVAL,
             "bellaire-peak in headway mode: bus 0 also decides when to leave each stop (within the holding "
             "window), the others on the timetable", operating_mode="headway", headline=True),
        Task("bellaire-4bus", "fleet", lambda: builtin_scenario("bellaire-4bus"), 3600, TRAIN, EVAL,
             "every bus of the 4-bus loop an agent (PettingZoo)"),
        Task("cairns-112", "speed", _shipped("cairns-112"), 9360, TRAIN, EVAL,
             "a real route: Cairns 112, a 21.2 km loop of 19 stops from the shipped GTFS feed, one bus"),
        Task("cairns-112-headway", "speed", _shipped("cairns-112"), 9360, TRAIN, EVAL,
             "cairns-112 in headway mode: the bus also decides when to leave each stop (within the holding "
             "window)", operating_mode="headway", headline=True),
        Task("corridor-35-holding", "holding", lambda: builtin_scenario("corridor-35"), 14400, TRAIN, EVAL,
             "the EXACT testbed's corridor, 4 hours: every bus decides its hold at each stop departure",
             headline=True),
    )
}


def task_names() -> list[str]:
    """Every task's name, in the benchmark's order."""
    return list(TASKS)


def get_task(name: str) -> Task:
    """The task called ``name``; an unknown one is a :class:`FieldError` of field ``tasks``."""
    try:
        return TASKS[name]
    except KeyError:
        raise FieldError("tasks", f": unknown task {name!r}; known: {', '.join(TASKS)}") from None
