"""Expanding a sweep into its runs: every parameter resolved, every point validated, every run keyed.

The design is the union of the sweep's blocks (no block: the base point alone); every point runs
every policy on every seed. A run's key hashes its resolved scenario, policy, seed and duration
(:func:`~safestop.experiments.sweep.spec.run_key`), so a point that two blocks share, or a policy parameter
that does not apply to a policy, is one run.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from pydantic import ValidationError

from safestop.errors import ConfigError, ScenarioError
from safestop.experiments.sweep.spec import MAX_RUNS, POLICY_PREFIX, SweepFile, run_key
from safestop.model.builtin import load_scenario
from safestop.model.rules import MAX_HORIZON_S
from safestop.model.scenario import Scenario, format_validation_error

if TYPE_CHECKING:
    from safestop.experiments.runner import RunSpec

__all__ = ["PlannedRun", "RunTask", "SweepPlan", "plan_sweep"]


@dataclass(frozen=True)
class RunTask:
    """Everything a worker needs for one run (no file system, no store)."""

    key: str
    scenario: dict[str, Any] = field(repr=False)
    policy: str
    params: dict[str, Any]
    seed: int
    duration_s: int
    record_timing: bool
    backend: str = "builtin"
    traffic: str | None = None

    def spec(self, scenario: Scenario) -> RunSpec:
        """The run spec of this task (``scenario`` is :attr:`scenario` validated)."""
        from safestop.experiments.runner import RunSpec

        return RunSpec.of(scenario, self.policy, self.params, seed=self.seed, duration_s=self.duration_s,
                          backend=self.backend, traffic=self.traffic, record_timing=self.record_timing)

    @classmethod
    def of(cls, run: PlannedRun, duration_s: int | None = None) -> RunTask:
        """The task alone of a planned run (optionally shortened, for calibration)."""
        return RunTask(run.key, run.scenario, run.policy, run.params, run.seed,
                   run.duration_s if duration_s is None else duration_s, run.record_timing, run.backend,
                   run.traffic)


@dataclass(frozen=True, kw_only=True)
class PlannedRun(RunTask):
    """One run of a sweep: its task, and where it comes from in the design."""

    block: str
    point: dict[str, Any]

    def slot(self) -> dict[str, Any]:
        """Return the run's entry in the stored plan (everything but the scenario)."""
        return {"key": self.key, "block": self.block, "policy": self.policy, "params": self.params,
                "seed": self.seed, "duration_s": self.duration_s, "point": self.point}


@dataclass(frozen=True)
class SweepPlan:
    """A sweep expanded into runs.

    ``slots`` holds every (block, point, policy, seed) of the design, so a run shared by two
    blocks appears twice; ``runs`` holds each distinct run once.
    """

    sweep: SweepFile
    source: str
    text: str
    base: Scenario
    swept: list[str]
    random_params: list[str]
    n_points: int
    slots: list[PlannedRun]

    @property
    def runs(self) -> list[PlannedRun]:
        """Distinct runs, in design order."""
        seen: dict[str, PlannedRun] = {}
        for run in self.slots:
            seen.setdefault(run.key, run)
        return list(seen.values())

    def varied_in(self, block: str) -> list[str]:
        """Parameters that take more than one value within ``block``."""
        out = []
        for name in self.swept:
            values = {json.dumps(r.point.get(name), sort_keys=True) for r in self.slots if r.block == block}
            if len(values) > 1:
                out.append(name)
        return out

    @property
    def sweep_hash(self) -> str:
        """A hash of the validated sweep (not its text: comments and layout do not change it).

        A result folder belongs to one sweep: ``sweep run`` refuses a folder of another hash.
        """
        text = json.dumps(self.sweep.model_dump(mode="json", by_alias=True), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode("utf-8")).hexdigest()[:24]

    def metadata(self) -> dict[str, Any]:
        """Return what the result store keeps of the plan."""
        return {"name": self.sweep.name, "description": self.sweep.description, "swept": self.swept,
                "random_params": self.random_params, "base_scenario": self.base.name,
                "slots": [r.slot() for r in self.slots]}


# --- parameters by dotted name ------------------------------------------------------------------

def _scenario_parts(name: str, base: dict[str, Any], where: str) -> list[str | int]:
    """Find a scenario parameter in the scenario's dump; unknown names are errors."""
    parts: list[str | int] = []
    node: Any = base
    for i, raw in enumerate(name.split(".")):
        so_far = ".".join(name.split(".")[:i])
        if isinstance(node, dict):
            if raw not in node:
                known = ", ".join(node)
                scope = f"`{so_far}` has" if so_far else "sections are"
                raise ConfigError(f"{where}: unknown parameter `{name}` ({scope} {known})")
            parts.append(raw)
            node = node[raw]
        elif isinstance(node, list):
            if not raw.isdigit() or int(raw) >= len(node):
                raise ConfigError(f"{where}: unknown parameter `{name}`: `{so_far}` is a list of {len(node)}, "
                                  f"index with 0..{len(node) - 1}")
            parts.append(int(raw))
            node = node[int(raw)]
        else:
            raise ConfigError(f"{where}: unknown parameter `{name}`: `{so_far}` is a single value"
                              + (" not set in the base scenario; sweep it whole" if node is None else ""))
    return parts


def _set_path(data: dict[str, Any], parts: list[str | int], value: Any) -> None:
    node: Any = data
    for part in parts[:-1]:
        node = node[part]
    node[parts[-1]] = copy.deepcopy(value)


def _get_path(data: dict[str, Any], parts: list[str | int]) -> Any:
    node: Any = data
    for part in parts:
        node = node[part]
    return node


class _Resolver:
    """Turns parameter assignments into validated scenarios and policy parameters."""

    def __init__(self, sweep: SweepFile, base: Scenario, source: str) -> None:
        from safestop.errors import FieldError
        from safestop.policies import policy_class

        self.sweep, self.source = sweep, source
        self.base_dump = base.model_dump(mode="json")
        self.policies = {p.name: p for p in sweep.policies}
        for i, spec in enumerate(sweep.policies):
            try:
                policy_class(spec.name)
            except FieldError as exc:
                raise ConfigError(f"{source}: `policies[{i}].name` {exc.reason.removeprefix(': ')}",
                                  path=f"policies[{i}].name") from None
        self.paths: dict[str, list[str | int]] = {}
        self._checked_policies: set[str] = set()
        self._scenarios: dict[str, Scenario] = {}

    def check_name(self, name: str, where: str) -> None:
        """Raise if ``name`` addresses no parameter."""
        where = f"{self.source}: {where}"
        if name.startswith(POLICY_PREFIX):
            rest = name[len(POLICY_PREFIX):].split(".")
            if len(rest) != 2 or not all(rest):
                raise ConfigError(f"{where}: unknown parameter `{name}`: policy parameters are "
                                  "`policy.<policy>.<parameter>`")
            if rest[0] not in self.policies:
                raise ConfigError(f"{where}: unknown parameter `{name}`: {rest[0]!r} is not one of the sweep's "
                                  f"policies ({', '.join(self.policies)})")
            return
        if name not in self.paths:
            self.paths[name] = _scenario_parts(name, self.base_dump, where)

    def scenario(self, assignment: dict[str, Any], where: str) -> Scenario:
        """Return the base scenario with ``assignment`` applied, validated."""
        data = copy.deepcopy(self.base_dump)
        for name, value in assignment.items():
            if not name.startswith(POLICY_PREFIX):
                _set_path(data, self.paths[name], value)
        text = json.dumps(data, sort_keys=True)
        cached = self._scenarios.get(text)
        if cached is not None:
            return cached
        shown = ", ".join(f"{k} = {v!r}" for k, v in assignment.items() if not k.startswith(POLICY_PREFIX))
        try:
            # strict, as a scenario file: the values come from the sweep's TOML
            scenario = Scenario.model_validate(data, strict=True)
        except ValidationError as exc:
            raise ConfigError(f"{self.source}: {where} ({shown}): {format_validation_error(exc)}") from None
        self._scenarios[text] = scenario
        return scenario

    def policy_params(self, policy: str, assignment: dict[str, Any], where: str) -> dict[str, Any]:
        """Return the policy's fixed parameters with the point's ``policy.<policy>.*`` values applied."""
        from safestop.errors import FieldError
        from safestop.policies import check_policy

        params = dict(self.policies[policy].params)
        prefix = f"{POLICY_PREFIX}{policy}."
        for name, value in assignment.items():
            if name.startswith(prefix):
                params[name[len(prefix):]] = value
        signature = json.dumps(params, sort_keys=True, default=repr)
        if signature not in self._checked_policies:
            try:
                check_policy(policy, params)
            except FieldError as exc:  # the registry's sentence, where in the file it is
                raise ConfigError(f"{self.source}: {where}: {exc.reason}", path=exc.path) from None
            self._checked_policies.add(signature)
        return params


def _grid_values(where: str, name: str, values: list[Any] | dict[str, Any], resolver: _Resolver) -> list[Any]:
    """Return a grid entry's values, ``times`` factors multiplied out against the base scenario."""
    if isinstance(values, list):
        return values
    if name.startswith(POLICY_PREFIX):
        raise ConfigError(f"{resolver.source}: `{where}`: `times` applies to scenario parameters only")
    base = _get_path(resolver.base_dump, resolver.paths[name])
    if isinstance(base, bool) or not isinstance(base, int | float):
        raise ConfigError(f"{resolver.source}: `{where}`: `times` needs a numeric base value, got {base!r}")
    # 12 significant digits: 0.1 * 3 is 0.3 in tables and keys, not 0.30000000000000004; an integer
    # setting times a factor that gives a whole number stays an integer (`timetable.buses` x 2)
    out: list[Any] = []
    for f in values["times"]:
        value = float(f"{base * f:.12g}")
        out.append(int(value) if isinstance(base, int) and value.is_integer() else value)
    return out


def _blocks(sweep: SweepFile, resolver: _Resolver) -> list[tuple[str, list[dict[str, Any]]]]:
    """Every block's points as assignments (name -> value); the base point if there is none."""
    blocks: list[tuple[str, list[dict[str, Any]]]] = []
    for i, grid in enumerate(sweep.grid):
        names = list(grid)
        lists = [_grid_values(f"grid[{i}].{n}", n, v, resolver) for n, v in grid.items()]
        points = [dict(zip(names, combo, strict=True)) for combo in itertools.product(*lists)]
        blocks.append((f"grid[{i}]", points))
    for i, block in enumerate(sweep.random):
        rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(block.seed)))
        points = [{name: dist.draw(rng) for name, dist in block.params.items()} for _ in range(block.samples)]
        blocks.append((f"random[{i}]", points))
    return blocks or [("base", [{}])]


def plan_sweep(sweep: SweepFile, source: str = "sweep", text: str = "", folder: Path | None = None) -> SweepPlan:
    """Expand a sweep into its runs, validating every point's scenario and policy parameters."""
    scenario_ref = sweep.scenario
    if folder is not None and not _is_builtin_scenario(scenario_ref):
        scenario_ref = str(folder / scenario_ref)
    if not _is_builtin_scenario(scenario_ref) and not Path(scenario_ref).is_file():
        from safestop.model.builtin import BUILTIN_SCENARIOS

        raise ConfigError(f"{source}: `scenario` {sweep.scenario!r} is neither a built-in scenario "
                          f"({', '.join(BUILTIN_SCENARIOS)}) nor a file beside the sweep")
    try:
        base = load_scenario(scenario_ref)
    except ScenarioError as exc:
        raise ConfigError(f"{source}: `scenario`: {exc}") from None
    resolver = _Resolver(sweep, base, source)
    for name in sweep.overrides:
        resolver.check_name(name, "`set`")
    named = [(f"grid[{i}]", list(g)) for i, g in enumerate(sweep.grid)]
    named += [(f"random[{i}]", list(b.params)) for i, b in enumerate(sweep.random)]
    swept: list[str] = []
    for label, names in named:
        for name in names:
            resolver.check_name(name, f"`{label}`")
            if name not in swept:
                swept.append(name)
    blocks = _blocks(sweep, resolver)
    random_params = [n for b in sweep.random for n in b.params if n not in {k for g in sweep.grid for k in g}]
    total = sum(len(points) for _, points in blocks) * len(sweep.policies) * len(sweep.seeds)
    if total > MAX_RUNS:
        raise ConfigError(f"{source}: the design has {total} runs, more than the limit {MAX_RUNS}")
    slots: list[PlannedRun] = []
    distinct: set[str] = set()
    checked: set[int] = set()
    checked_runs: set[tuple[int, str, str]] = set()
    for label, points in blocks:
        for j, point in enumerate(points):
            assignment = {**sweep.overrides, **point}
            where = f"`{label}` point {j}"
            scenario = resolver.scenario(assignment, where)
            dump = scenario.model_dump(mode="json")
            _check_runnable(scenario, sweep, source, where, checked)
            policy_params = {p.name: resolver.policy_params(p.name, assignment, where) for p in sweep.policies}
            distinct.add(json.dumps([dump, policy_params], sort_keys=True))
            duration = sweep.duration_s if sweep.duration_s is not None else scenario.timetable.service_span_s
            for spec in sweep.policies:
                params = policy_params[spec.name]
                _check_run(scenario, spec.name, params, sweep, duration, f"{source}: {where}", checked_runs)
                values = _point_values(swept, resolver, dump, spec.name, params)
                for seed in sweep.seeds:
                    key = run_key(dump, spec.name, params, seed, duration, sweep.record_timing, sweep.backend,
                                  sweep.traffic)
                    slots.append(PlannedRun(key=key, block=label, point=values, policy=spec.name, params=params,
                                            seed=seed, duration_s=duration, record_timing=sweep.record_timing,
                                            scenario=dump, backend=sweep.backend, traffic=sweep.traffic))
    return SweepPlan(sweep, source, text, base, swept, random_params, len(distinct), slots)


def _check_run(scenario: Scenario, policy: str, params: dict[str, Any], sweep: SweepFile, duration_s: int,
               where: str, checked: set[tuple[int, str, str]]) -> None:
    """Validate a point's run as every command does (once per scenario and policy), before any run starts."""
    from safestop.errors import FieldError
    from safestop.experiments.runner import RunSpec, validate

    what = (id(scenario), policy, json.dumps(params, sort_keys=True, default=repr))
    if what in checked:
        return
    try:
        validate(RunSpec.of(scenario, policy, params, seed=sweep.seeds[0], duration_s=duration_s,
                            backend=sweep.backend, traffic=sweep.traffic, record_timing=sweep.record_timing))
    except FieldError as exc:  # the sentence every command gives, where in the file it is
        raise ConfigError(f"{where}: {exc.reason if exc.field == 'policy' else exc}", path=exc.path) from None
    checked.add(what)
def _check_runnable(scenario: Scenario, sweep: SweepFile, source: str, where: str, checked: set[int]) -> None:
    """A point's runs fit in memory and end within the service (unless ``allow_idle``): refused before any run."""
    from safestop.model.limits import check_run_fits, check_service

    if id(scenario) in checked:  # the resolver caches scenarios: a point seen before is checked
        return
    checked.add(id(scenario))
    duration = sweep.duration_s if sweep.duration_s is not None else scenario.timetable.service_span_s
    try:
        check_run_fits(scenario, duration, MAX_HORIZON_S)
        check_service(scenario, sweep.duration_s, allow_idle=sweep.allow_idle)
    except ConfigError as exc:
        hint = "; set `allow_idle = true` to run it anyway" if "parked" in exc.reason else ""
        raise ConfigError(f"{source}: {where}: `duration_s` {exc.reason}{hint}" if exc.field else
                          f"{source}: {where}: {exc.reason}") from None


def _point_values(swept: list[str], resolver: _Resolver, dump: dict[str, Any], policy: str,
                  params: dict[str, Any]) -> dict[str, Any]:
    """Every swept parameter's value in one run; a policy parameter of another policy is None."""
    values: dict[str, Any] = {}
    for name in swept:
        if name.startswith(POLICY_PREFIX):
            owner, param = name[len(POLICY_PREFIX):].split(".")
            values[name] = params.get(param) if owner == policy else None
        else:
            values[name] = _get_path(dump, resolver.paths[name])
    return values


def _is_builtin_scenario(name: str) -> bool:
    from safestop.model.builtin import BUILTIN_SCENARIOS

    return name in BUILTIN_SCENARIOS
