"""Background traffic and driver settings of a SUMO co-simulation, with named presets.

The scenario says what the buses do; this config says what street they do it on. It is kept
beside the scenario (``--traffic PRESET`` or a TOML file) so that every scenario runs on SUMO
unchanged, and the same scenario can be driven through several traffic levels.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from safestop.errors import ConfigError, PathValueError
from safestop.model.scenario import format_validation_error

__all__ = ["TRAFFIC_PRESETS", "BackgroundTraffic", "load_traffic"]


class BackgroundTraffic(BaseModel):
    """The street around the loop: lanes, speed limit, cars, signals, drivers."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)

    name: str = Field("custom", min_length=1)
    cars_per_hour: float = Field(0.0, ge=0.0, description="cars crossing any point of the loop an hour (all lanes)")
    lanes: int = Field(1, ge=1, le=4, description="lanes of the loop; the buses keep to the curb lane (lane 0)")
    speed_limit_mps: float = Field(13.89, gt=0.0, description="speed limit of every lane")
    bus_lane: bool = Field(False, description="reserve the curb lane for buses (needs lanes >= 2 with cars)")
    signals: bool = Field(False, description="a fixed-time signal at every junction between two stops")
    signal_cycle_s: int = Field(90, ge=10, description="signal cycle: green, 3 s amber, red")
    signal_green_s: int = Field(45, ge=5, description="green time of each cycle")
    car_sigma: float = Field(0.5, ge=0.0, le=1.0, description="Krauss driver imperfection of the cars")
    bus_sigma: float = Field(0.0, ge=0.0, le=1.0, description="driver imperfection of the buses (0: perfect)")
    warmup_s: int = Field(300, ge=0, description="SUMO seconds run before t = 0 to fill the street")

    @model_validator(mode="after")
    def _check(self) -> BackgroundTraffic:
        if self.signals and self.signal_green_s + 3 >= self.signal_cycle_s:
            raise PathValueError(
                "signal_green_s", f"plus 3 s amber must be below signal_cycle_s {self.signal_cycle_s}, "
                f"got {self.signal_green_s}"
            )
        if self.bus_lane and self.lanes < 2 and self.cars_per_hour > 0:
            raise PathValueError("bus_lane", "needs `lanes` of at least 2 when there are cars (the cars need a lane)")
        return self

    @property
    def has_cars(self) -> bool:
        """Whether any background car runs."""
        return self.cars_per_hour > 0.0


# Two lanes of about 1,800 cars an hour each, times the green share of the signals, give a
# capacity of about 2,700 (light), 2,100 (medium) and 1,800 (heavy) cars an hour: the presets'
# flows load it to about 11%, 43% and 89%. Every preset has signals: on two lanes the cars,
# faster than a bus, overtake it, so the signals and the queues at them are what slow a bus.
TRAFFIC_PRESETS: dict[str, dict[str, Any]] = {
    "none": {"name": "none", "cars_per_hour": 0.0, "lanes": 1, "warmup_s": 0},
    "light": {"name": "light", "cars_per_hour": 300.0, "lanes": 2, "signals": True,
              "signal_cycle_s": 60, "signal_green_s": 45},
    "medium": {"name": "medium", "cars_per_hour": 900.0, "lanes": 2, "signals": True,
               "signal_cycle_s": 60, "signal_green_s": 35},
    "heavy": {"name": "heavy", "cars_per_hour": 1600.0, "lanes": 2, "signals": True,
              "signal_cycle_s": 90, "signal_green_s": 45, "speed_limit_mps": 11.11},
}


def load_traffic(name_or_path: str | BackgroundTraffic | None) -> BackgroundTraffic:
    """Load a preset by name (``none``, ``light``, ``medium``, ``heavy``) or a TOML file by path."""
    if isinstance(name_or_path, BackgroundTraffic):
        return name_or_path
    if name_or_path is None:
        name_or_path = "none"
    if name_or_path in TRAFFIC_PRESETS:
        return BackgroundTraffic(**TRAFFIC_PRESETS[name_or_path])
    path = Path(name_or_path)
    if not path.is_file():
        raise ConfigError(
            f"must be one of {', '.join(TRAFFIC_PRESETS)} or a TOML file, got {str(name_or_path)!r}", field="traffic"
        )
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read: {exc}", field="traffic") from None
    data.setdefault("name", path.stem)
    try:
        return BackgroundTraffic.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(f"{path}: {format_validation_error(exc)}", field="traffic") from None
