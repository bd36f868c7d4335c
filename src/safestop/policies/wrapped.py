"""A policy that runs another one and adds to it (timing its decisions, asking a service for them).

The wrapper takes the wrapped policy's contract as its own: its name, horizon and operating mode,
the scenario it runs on, its reset and its description. A subclass says how it decides.
"""

from __future__ import annotations

from safestop.model.plant import PlantModel
from safestop.model.scenario import Scenario
from safestop.policies.base import OperatingMode, Policy

__all__ = ["WrappedPolicy"]


class WrappedPolicy(Policy):
    """A policy around :attr:`inner`, whose contract it keeps (it is recorded under the inner's name)."""

    def __init__(self, inner: Policy) -> None:
        super().__init__()
        self.inner = inner
        self.name = inner.name

    @property
    def horizon_s(self) -> int | None:
        """The wrapped policy's horizon."""
        return self.inner.horizon_s

    @property
    def operating_mode(self) -> OperatingMode | None:
        """The wrapped policy's operating mode."""
        return self.inner.operating_mode

    def adapt_scenario(self, scenario: Scenario) -> Scenario:
        """The scenario the wrapped policy runs on."""
        return self.inner.adapt_scenario(scenario)

    def reset(self, model: PlantModel) -> None:
        """Reset this policy and the wrapped one on ``model``."""
        super().reset(model)
        self.inner.reset(model)

    def describe(self) -> dict[str, object]:
        """The wrapped policy's description."""
        return self.inner.describe()
