"""Plants by name, for every command that runs a policy: ``builtin``, ``sumo``, or one registered.

A plant is registered once, with :func:`register_plant` (the two of safestop's own here); every
command's backend setting (``--backend``, a sweep file's ``backend``) then takes its name.

``make_plant`` builds the plant a run needs (``safestop.sim.results.write_run`` writes its folder: the standard
tables of :meth:`RunResult.write_into`, plus whatever the plant adds (SUMO's stop output, the
commanded and achieved speeds, the generated network), all in one atomic replace.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from safestop.errors import ConfigError

if TYPE_CHECKING:
    from safestop.model.scenario import Scenario
    from safestop.plants.builtin import Plant
    from safestop.plants.sumo.config import BackgroundTraffic

__all__ = ["BACKENDS", "PlantBackend", "check_backend", "export_into", "make_plant", "register_plant"]

PlantFactory = Callable[..., "Plant"]
"""``factory(scenario, *, out_dir, seed, traffic) -> Plant``: a fresh plant for one run."""


@dataclass(frozen=True)
class PlantBackend:
    """A plant by name: how to build one, and whether it takes background traffic."""

    name: str
    factory: PlantFactory
    traffic: bool = False  # whether --traffic applies (the street traffic of a co-simulation)
    check_traffic: Callable[[str | None], object] | None = None  # refuse a bad traffic setting early
    label: str = ""  # how messages name it ("built-in"); default its name


BACKENDS: dict[str, PlantBackend] = {}
"""Every plant by name, in the order registered (``builtin`` first)."""


def register_plant(backend: PlantBackend) -> PlantBackend:
    """Register a plant under ``backend.name``; every command's backend setting then takes the name."""
    if BACKENDS.get(backend.name, backend) != backend:
        raise TypeError(f"plant {backend.name!r} is already registered")
    BACKENDS[backend.name] = backend
    return backend


def _builtin(scenario: Scenario, **_: object) -> Plant:
    from safestop.plants.builtin import BuiltinPlant

    return BuiltinPlant(scenario)


def _sumo(scenario: Scenario, *, out_dir: Path | str | None = None, seed: int | None = None,
          traffic: BackgroundTraffic | str | None = None) -> Plant:
    from safestop.plants.sumo.plant import SumoPlant

    return SumoPlant(scenario, traffic, work_dir=out_dir, sumo_seed=seed)


def _sumo_traffic(traffic: str | None) -> object:
    from safestop.plants.sumo.config import load_traffic

    return load_traffic(traffic)


register_plant(PlantBackend("builtin", _builtin, label="built-in"))
register_plant(PlantBackend("sumo", _sumo, traffic=True, check_traffic=_sumo_traffic))


def _backend(name: str) -> PlantBackend:
    found = BACKENDS.get(name)
    if found is None:
        raise ConfigError(f"must be one of {', '.join(BACKENDS)}, got {name!r}", field="backend")
    return found


def _refuse_traffic(backend: PlantBackend, traffic: object) -> None:
    if not backend.traffic and traffic not in (None, "none"):
        plant = backend.label or backend.name
        raise ConfigError(f"{traffic} needs the sumo backend (the {plant} plant has no street traffic)",
                          field="traffic")


def make_plant(
    backend: str,
    scenario: Scenario,
    *,
    out_dir: Path | str | None = None,
    seed: int | None = None,
    traffic: BackgroundTraffic | str | None = None,
) -> Plant:
    """Build a fresh plant for one run of ``scenario``.

    ``out_dir`` (sumo): folder for the generated network and SUMO's outputs, kept after the run;
    by default a temporary folder removed with the plant (``write_run`` copies what matters into
    the run folder). ``seed`` (sumo): SUMO's ``--seed``; by default derived from the run's seed.
    ``traffic`` (sumo): a preset name (``none``, ``light``, ``medium``, ``heavy``), a TOML file or
    a :class:`~safestop.plants.sumo.config.BackgroundTraffic`; default ``none``.
    """
    found = _backend(backend)
    _refuse_traffic(found, traffic)
    return found.factory(scenario, out_dir=out_dir, seed=seed, traffic=traffic)


def check_backend(backend: str, traffic: str | None) -> None:
    """Refuse a bad backend / traffic pair before any run starts (one-line errors)."""
    found = _backend(backend)
    _refuse_traffic(found, traffic)
    if found.check_traffic is not None:
        found.check_traffic(traffic)


def export_into(plant: Plant | None, folder: Path) -> None:
    """Add the plant's own files (SUMO's outputs) to a run folder being written."""
    if plant is not None:
        plant.export(folder)
