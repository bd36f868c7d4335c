"""The policy contract: what a policy declares, and how it decides one level per bus each second."""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from typing import Any, ClassVar, Literal

from safestop.errors import FieldError
from safestop.model.plant import PlantModel, PlantState
from safestop.model.scenario import Scenario
from safestop.policies.params import PolicyParams, check_params, policy_error

__all__ = ["OperatingMode", "Policy"]

OperatingMode = Literal["schedule", "headway"]
"""How the plant dispatches buses from street stops (``operations.mode``)."""


class Policy(ABC):
    """A decision rule for every bus, every second.

    The contract, which every part of the code reads through these members (never by probing):

    * :attr:`horizon_s`: how far the policy looks ahead, in seconds (None: it does not look ahead);
    * :attr:`operating_mode`: the operating mode it needs (None: it runs in either);
    * :meth:`adapt_scenario`: the scenario it runs on, given the one asked for (by default the same
      scenario in :attr:`operating_mode`); every command runs a policy on the scenario this returns;
    * :meth:`reset` before a run, then :meth:`decide` each second;
    * :attr:`name` (the registry's name, recorded in every summary) and ``Params``, the frozen
      dataclass of its parameters (:mod:`safestop.policies.params`), held checked in :attr:`params`.

    ``Policy(**values)`` or ``Policy(params)`` checks the parameters against ``Params``, so a policy
    built directly is checked as :func:`~safestop.policies.make_policy` checks it.

    ``decide`` sees the state at the start of the second (time, every bus, every stop's queue;
    the timetable through ``self.model``) and returns one level index per bus: for a moving bus
    its speed level, for a dwelling bus 1 to depart and 0 to stay. It must treat the state as
    read-only. ``model.feasible_levels`` tells what the rules allow; the plant refuses anything
    else.
    """

    name: str = "policy"
    Params: ClassVar[type[PolicyParams]] = PolicyParams
    params: PolicyParams

    def __init__(self, params: PolicyParams | None = None, /, **values: Any) -> None:
        if params is not None:
            if values:
                raise TypeError("give a policy its Params or keyword values, not both")
            values = {f.name: getattr(params, f.name) for f in dataclasses.fields(params)}
        self.params = check_params(self.name, self.Params, values)
        self._model: PlantModel | None = None

    def param_error(self, reason: str, param: str | None = None) -> FieldError:
        """An error of this policy's setting (of its parameter ``param``), as every command words it."""
        return policy_error(self.name, reason, param)

    @property
    def horizon_s(self) -> int | None:
        """The policy's look-ahead in seconds, or None if it does not look ahead."""
        return None

    @property
    def operating_mode(self) -> OperatingMode | None:
        """The operating mode the policy needs, or None if it runs in the scenario's."""
        return None

    def adapt_scenario(self, scenario: Scenario) -> Scenario:
        """The scenario this policy runs on when ``scenario`` is asked for: in its operating mode."""
        mode = self.operating_mode
        if mode is None or scenario.operations.mode == mode:
            return scenario
        data = scenario.model_dump()
        data["operations"]["mode"] = mode
        return Scenario.from_dict(data, source=scenario.name)

    @property
    def model(self) -> PlantModel:
        """The plant model this policy was reset with."""
        if self._model is None:
            raise RuntimeError(f"policy {self.name!r} used before reset()")
        return self._model

    def reset(self, model: PlantModel) -> None:
        """Prepare for a new run on ``model``; a policy that releases buses itself needs headway mode."""
        if self.operating_mode == "headway" and model.schedule_mode:
            raise self.param_error(
                f"releases buses itself and needs `operations.mode = \"headway\"`, but scenario "
                f"{model.scenario.name!r} is in schedule mode (`safestop compare` sets the mode itself)")
        self._model = model

    @abstractmethod
    def decide(self, state: PlantState) -> list[int]:
        """One level index per bus for second ``state.t_s``."""

    def describe(self) -> dict[str, object]:
        """Name and parameters, for the run's summary."""
        return {"name": self.name, **dataclasses.asdict(self.params)}
