"""Sweep files: a base scenario, a design over dotted parameters, policies and seeds.

A sweep file is TOML, validated on load like a scenario (unknown keys are errors)::

    name = "horizon-and-demand"
    scenario = "bellaire"            # a built-in name, or a scenario file relative to this file
    duration_s = 3600                # default: the scenario's service span
    policies = ["baseline", { name = "lookahead", params = { horizon_s = 5 } }]
    seeds = { start = 0, count = 10 }   # or a list: [0, 1, 2]

    [set]                            # applied to every run before the design
    "traffic.distribution" = "lognormal"

    [[grid]]                         # a block: the full cross product of its lists
    "controller.horizon_s" = [4, 5, 6]
    "demand.scale" = [0.5, 1.0]
    "cost.a1" = { times = [0.5, 2] } # factors of the base scenario's value

    [[random]]                       # a block: seeded random samples
    samples = 8
    seed = 1
    params = { "traffic.cv" = { uniform = [0.0, 0.3] }, "timetable.buses" = { integers = [1, 4] } }

A parameter is a scenario field by its dotted name (``cost.a1``, ``route.stops.2.dwell_s``) or a
policy parameter as ``policy.<policy>.<parameter>``, which applies to that policy's runs only.
:mod:`safestop.experiments.sweep.plan` expands a sweep into its runs.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from safestop.errors import ConfigError, PathValueError
from safestop.io import read_input_file
from safestop.model.limits import MAX_DURATION_S
from safestop.model.scenario import format_validation_error, validation_error_path

__all__ = [
    "BUILTIN_SWEEPS",
    "POLICY_PREFIX",
    "ParamDistribution",
    "PolicySpec",
    "RandomBlock",
    "SeedRange",
    "SweepFile",
    "builtin_sweep_text",
    "load_sweep",
    "run_key",
]

POLICY_PREFIX = "policy."
MAX_RUNS = 1_000_000
BUILTIN_SWEEPS = ("paper-sensitivity",)


MAX_SEED = 2**63 - 1
MAX_INTEGER = 2**62  # bounds of an `integers` law: numpy draws 64-bit integers


class _Model(BaseModel):
    # allow_inf_nan: no setting of a sweep is infinite or not a number
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


def _check_finite(where: str, value: Any) -> None:
    """Refuse inf, nan and integers beyond 64 bits anywhere in a free-form value (a policy parameter)."""
    if isinstance(value, float) and not math.isfinite(value):
        raise PathValueError(f"{where}", f"must be a finite number, got {value}")
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > MAX_SEED:
        raise PathValueError(f"{where}", f"must be an integer of at most 19 digits, got one of {len(str(abs(value)))}")
    if isinstance(value, dict):
        for key, item in value.items():
            _check_finite(f"{where}.{key}", item)
    elif isinstance(value, list | tuple):
        for i, item in enumerate(value):
            _check_finite(f"{where}[{i}]", item)


class PolicySpec(_Model):
    """A policy by name with fixed parameters (``make_policy(name, **params)``)."""

    name: str = Field(min_length=1, max_length=100)
    params: dict[str, Any] = Field(default_factory=dict)

    @field_validator("params")
    @classmethod
    def _finite(cls, value: dict[str, Any]) -> dict[str, Any]:
        _check_finite("params", value)
        return value


class SeedRange(_Model):
    """Seeds ``start, start + 1, ..., start + count - 1``."""

    start: int = Field(0, ge=0, le=MAX_SEED - 100_000)
    count: int = Field(ge=1, le=100_000)


class ParamDistribution(_Model):
    """One parameter's sampling law: exactly one of the four keys."""

    uniform: tuple[float, float] | None = None
    loguniform: tuple[float, float] | None = None
    integers: tuple[Annotated[int, Field(ge=-MAX_INTEGER, le=MAX_INTEGER)],
                    Annotated[int, Field(ge=-MAX_INTEGER, le=MAX_INTEGER)]] | None = Field(
        None, description="inclusive bounds")
    choice: list[Any] | None = Field(None, max_length=10_000)

    @field_validator("uniform", "loguniform", "integers", mode="before")
    @classmethod
    def _pair(cls, value: Any) -> Any:
        # TOML has arrays, not tuples; strict validation wants the tuple the model holds
        return tuple(value) if isinstance(value, list) else value

    @field_validator("choice")
    @classmethod
    def _finite(cls, value: list[Any] | None) -> list[Any] | None:
        _check_finite("choice", value)
        return value

    @model_validator(mode="after")
    def _check(self) -> ParamDistribution:
        given = [k for k in ("uniform", "loguniform", "integers", "choice") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError("a random parameter must give exactly one of uniform, loguniform, integers, choice")
        kind = given[0]
        if kind == "choice":
            if not self.choice:
                raise PathValueError("choice", "must list at least one value")
            return self
        lo, hi = getattr(self, kind)
        if not (math.isfinite(lo) and math.isfinite(hi)) or (hi < lo if kind == "integers" else hi <= lo):
            raise PathValueError(f"{kind}", f"must be [low, high] with low below high, got [{lo:g}, {hi:g}]")
        if kind == "loguniform" and lo <= 0:
            raise PathValueError("loguniform", f"bounds must be positive, got [{lo:g}, {hi:g}]")
        return self

    def draw(self, rng: np.random.Generator) -> Any:
        """One value (a plain Python number or one of the choices)."""
        if self.uniform is not None:
            return float(rng.uniform(*self.uniform))
        if self.loguniform is not None:
            lo, hi = self.loguniform
            return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
        if self.integers is not None:
            return int(rng.integers(self.integers[0], self.integers[1], endpoint=True))
        assert self.choice is not None
        return copy.deepcopy(self.choice[int(rng.integers(len(self.choice)))])


class RandomBlock(_Model):
    """``samples`` points drawn from ``params`` with a generator seeded by ``seed``."""

    samples: int = Field(ge=1, le=100_000)
    seed: int = Field(0, ge=0, le=MAX_SEED)
    params: dict[str, ParamDistribution]

    @field_validator("params")
    @classmethod
    def _not_empty(cls, value: dict[str, ParamDistribution]) -> dict[str, ParamDistribution]:
        if not value:
            raise PathValueError("params", "must name at least one parameter")
        return value


class SweepFile(_Model):
    """A validated sweep file (the structure only; :func:`plan_sweep` checks every point)."""

    name: str = Field(min_length=1, max_length=200)
    description: str = Field("", max_length=10_000)
    scenario: str = Field("bellaire", min_length=1, max_length=4096,
                          description="built-in name or file relative to the sweep")
    duration_s: int | None = Field(None, ge=1, le=MAX_DURATION_S, description="default: the scenario's service span")
    allow_idle: bool = Field(False, description="allow a duration past the last trip's end (buses parked)")
    record_timing: bool = Field(True, description="record decision wall times (off: reproducible bytes)")
    backend: str = Field("builtin", min_length=1, max_length=100,
                         description="plant: builtin, sumo (SUMO co-simulation) or one registered")
    traffic: str | None = Field(None, description="sumo: background traffic none|light|medium|heavy|FILE")
    policies: list[PolicySpec] = Field(min_length=1, max_length=100)
    seeds: list[Annotated[int, Field(le=MAX_SEED)]] = Field(min_length=1, max_length=100_000)
    overrides: dict[str, Any] = Field(default_factory=dict, alias="set")
    grid: list[dict[str, Any]] = Field(default_factory=list, description="values, or { times = [factors] }")
    random: list[RandomBlock] = Field(default_factory=list)

    @field_validator("policies", mode="before")
    @classmethod
    def _policy_names(cls, value: Any) -> Any:
        if isinstance(value, list):
            return [{"name": v} if isinstance(v, str) else v for v in value]
        return value

    @field_validator("seeds", mode="before")
    @classmethod
    def _seed_range(cls, value: Any) -> Any:
        if isinstance(value, dict):
            try:
                rng = SeedRange.model_validate(value, strict=True)
            except ValidationError as exc:
                raise ValueError(f"`seeds`: {format_validation_error(exc)}") from None
            return list(range(rng.start, rng.start + rng.count))
        return value

    @field_validator("seeds")
    @classmethod
    def _check_seeds(cls, value: list[int]) -> list[int]:
        if any(s < 0 for s in value):
            raise PathValueError("seeds", f"must be non-negative integers, got {min(value)}")
        if len(set(value)) != len(value):
            raise PathValueError("seeds", "must not repeat a seed")
        return value

    @field_validator("grid", "random", mode="before")
    @classmethod
    def _one_block(cls, value: Any) -> Any:
        return [value] if isinstance(value, dict) else value

    @model_validator(mode="after")
    def _check_plant(self) -> SweepFile:
        from safestop.errors import ConfigError
        from safestop.plants.backends import check_backend

        try:
            check_backend(self.backend, self.traffic)
        except ConfigError as exc:  # an error of field `backend` or `traffic`
            raise PathValueError(exc.field or "backend", exc.reason) from None
        return self

    @model_validator(mode="after")
    def _check_blocks(self) -> SweepFile:
        for i, block in enumerate(self.grid):
            if not block:
                raise PathValueError(f"grid[{i}]", "is empty: it must name at least one parameter")
            for name, values in block.items():
                _check_grid_values(f"grid[{i}].{name}", values)
                _check_finite(f"grid[{i}].{name}", values)
        _check_finite("set", self.overrides)
        names = [p.name for p in self.policies]
        if len(set(names)) != len(names):
            raise PathValueError("policies", "must not repeat a policy (sweep its parameters instead)")
        return self


def _check_grid_values(where: str, values: Any) -> None:
    """Check a grid entry: a non-empty list of values, or ``{ times = [factors] }`` of the base value."""
    if isinstance(values, dict):
        factors = values.get("times")
        if set(values) != {"times"} or not isinstance(factors, list) or not factors or not all(
                isinstance(f, int | float) and not isinstance(f, bool) for f in factors):
            raise PathValueError(f"{where}", f"must be a list of values or {{ times = [factors of the base value] }}, "
                             f"got {values!r}")
        return
    if not isinstance(values, list):
        raise PathValueError(f"{where}", f"must be a list of values or {{ times = [factors] }}, got {values!r}")
    if not values:
        raise PathValueError(f"{where}", "must list at least one value")
    if len(values) > 10_000:
        raise PathValueError(f"{where}", f"must list at most 10000 values, got {len(values)}")


def builtin_sweep_text(name: str) -> str:
    """Return the TOML text of a built-in sweep."""
    if name not in BUILTIN_SWEEPS:
        raise ConfigError(f"unknown built-in sweep {name!r}; known: {', '.join(BUILTIN_SWEEPS)}")
    return (resources.files("safestop.experiments.sweep") / "builtin" / f"{name}.toml").read_text(encoding="utf-8")


def load_sweep(name_or_path: str | Path) -> tuple[SweepFile, str, str, Path | None]:
    """Read and validate a sweep file (or a built-in sweep by name).

    Returns the sweep, its source label, its exact text and the folder relative to which its
    scenario path is read (``None`` for a built-in).
    """
    if str(name_or_path) in BUILTIN_SWEEPS:
        text, source, folder = builtin_sweep_text(str(name_or_path)), str(name_or_path), None
    else:
        path = Path(name_or_path)
        if not path.exists():
            shown = str(name_or_path)[:200]
            raise ConfigError(f"sweep {shown!r} is neither a built-in ({', '.join(BUILTIN_SWEEPS)}) "
                              "nor an existing file")
        text = read_input_file(path, ConfigError).removeprefix("\ufeff")
        source, folder = str(path), path.parent
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from None
    try:
        # strict: TOML has real types, so "300" where a number belongs is an error, not 300
        sweep = SweepFile.model_validate(data, strict=True)
    except ValidationError as exc:
        raise ConfigError(f"{source}: {format_validation_error(exc)}", path=validation_error_path(exc)) from None
    return sweep, source, text, folder


def run_key(scenario: dict[str, Any], policy: str, params: dict[str, Any], seed: int, duration_s: int,
            record_timing: bool, backend: str = "builtin", traffic: str | None = None) -> str:
    """Return the store key of a run: a hash of everything that determines its results."""
    payload: dict[str, Any] = {"scenario": scenario, "policy": {"name": policy, "params": params}, "seed": seed,
                               "duration_s": duration_s, "record_timing": record_timing}
    if backend != "builtin":  # built-in runs keep the keys they had before plants were selectable
        payload["plant"] = {"backend": backend, "traffic": traffic}
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:24]
