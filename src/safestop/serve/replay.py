"""``safestop replay``: the simulator as a fake vehicle-location system, closing the loop over HTTP.

Each simulated second the simulated buses' positions go to the service as a GTFS-realtime
``FeedMessage`` (and, in lockstep, the stop and on-board passenger counts to ``/v1/stop-counts``);
the advice is read back from ``GET /v1/advice`` and applied: where the rules leave a bus a choice
it takes the feasible level nearest the advice, where they do not (a bus that must stop, a bus
held by its timetable or doors) the rules decide, as they do for the simulator's own controller.

*Lockstep* sends exactly what the plant knows (odometer, status and stop sequence, every second,
with the counts), so the service's estimate is the plant's state and the run's tables equal
``safestop simulate --policy lookahead`` for the seed. With GPS noise, reporting intervals and
dropped reports the service sees only latitude/longitude, speed and trip, and the report says what
that costs in waiting and how far each estimate was off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import httpx
import numpy as np
import pandas as pd

from safestop.errors import FieldError
from safestop.model.plant import DWELL, GARAGE, MOVE, PlantModel, PlantState
from safestop.policies.base import Policy
from safestop.policies.wrapped import WrappedPolicy
from safestop.serve.engine import trip_ids_of
from safestop.serve.feed import VehicleReport, encode_feed
from safestop.serve.geometry import RouteShape

__all__ = ["FeedNoise", "RemotePolicy", "estimate_errors", "parse_interval"]

REPLAY_EPOCH_S = 1_767_225_600  # 2026-01-01T00:00:00Z: scenario second 0 of a replay's feed


@dataclass(frozen=True)
class FeedNoise:
    """How the fake vehicle-location system degrades its feed (all zero: lockstep)."""

    gps_noise_m: float = 0.0
    interval_s: tuple[int, int] = (1, 1)
    drop: float = 0.0
    counts: bool = False

    @property
    def lockstep(self) -> bool:
        """Exact reports every second, with the passenger counts."""
        return self.gps_noise_m == 0 and self.interval_s == (1, 1) and self.drop == 0

    def check(self) -> None:
        """Refuse values out of range, naming the flag."""
        if not self.gps_noise_m >= 0:
            raise FieldError("gps_noise_m", f"must be at least 0, got {self.gps_noise_m}")
        lo, hi = self.interval_s
        if not 1 <= lo <= hi:
            raise FieldError("interval_s", f"must be N or LO-HI with 1 <= LO <= HI, got {lo}-{hi}")
        if not 0 <= self.drop < 1:
            raise FieldError("drop", f"must be from 0 to below 1, got {self.drop}")


def parse_interval(text: str) -> tuple[int, int]:
    """``interval_s``: ``N`` or ``LO-HI`` seconds."""
    try:
        parts = [int(p) for p in text.split("-")]
    except ValueError:
        raise FieldError("interval_s", f"must be N or LO-HI seconds, got {text!r}") from None
    if len(parts) == 1:
        parts = parts * 2
    if len(parts) != 2:
        raise FieldError("interval_s", f"must be N or LO-HI seconds, got {text!r}")
    return parts[0], parts[1]


@dataclass
class _Log:
    rows: list[dict[str, Any]] = field(default_factory=list)
    queue_rows: list[dict[str, Any]] = field(default_factory=list)
    followed: int = 0
    no_advice: int = 0
    off_advice: int = 0


class RemotePolicy(WrappedPolicy):
    """A policy whose decisions come from the advisory service over HTTP (see the module's docstring).

    ``controller`` is the policy the service runs: its contract (horizon, operating mode, scenario,
    name) is this one's, and it is reset with this one (its horizon and description as the
    service's controller has them).
    """

    def __init__(self, client: httpx.Client, route: str, shape: RouteShape, noise: FeedNoise, seed: int,
                 controller: Policy, token: str | None = None) -> None:
        super().__init__(controller)
        self.client, self.route, self.shape, self.noise = client, route, shape, noise
        self.rng = np.random.default_rng([seed, 0x5E57E])  # the feed's own stream: the plant's draws are untouched
        self.headers = {"Authorization": f"Bearer {token}"} if token else {}
        self.log = _Log()

    def reset(self, model: PlantModel) -> None:
        super().reset(model)
        self.trip_ids = trip_ids_of(model.scenario)
        self.next_report = [0] * model.n_buses
        self.log = _Log()

    def _report(self, state: PlantState, h: int) -> VehicleReport | None:
        model, bus = self.model, state.buses[h]
        if bus.mode == GARAGE:
            return None
        n = model.timetable.trip_of(h, bus.ordinal)
        trip = self.trip_ids[n] if n is not None else None
        ts = REPLAY_EPOCH_S + state.t_s
        speed = bus.level * model.lam * bus.traffic_mps if bus.mode == MOVE else 0.0
        lat, lon = self.shape.point_at(bus.position_m)
        vid = f"{self.route}-bus-{h}"
        if self.noise.lockstep:
            s = model.n_stops
            seq = bus.stop + 1 if not (bus.mode == MOVE and bus.stop == 0) else s + 1
            return VehicleReport(vid, trip, self.route, ts, lat, lon, bus.position_m, speed, seq, None,
                                 "STOPPED_AT" if bus.mode == DWELL else "IN_TRANSIT_TO")
        if self.noise.gps_noise_m > 0:
            dx, dy = self.rng.normal(0.0, self.noise.gps_noise_m, 2)
            lat += math.degrees(dy / 6_371_008.8)
            lon += math.degrees(dx / (6_371_008.8 * math.cos(math.radians(lat))))
        return VehicleReport(vid, trip, self.route, ts, lat, lon, None, speed)

    def decide(self, state: PlantState) -> list[int]:
        model, t = self.model, state.t_s
        ts = REPLAY_EPOCH_S + t
        if self.noise.lockstep or self.noise.counts:
            counts = {"timestamp": ts, "route": self.route,
                      "stops": [{"stop": m, "waiting": int(q)} for m, q in enumerate(state.queues)],
                      "vehicles": [{"vehicle_id": f"{self.route}-bus-{b.index}", "onboard": b.onboard}
                                   for b in state.buses if b.mode != GARAGE]}
            self.client.post("/v1/stop-counts", json=counts, headers=self.headers).raise_for_status()
        reports = []
        for h in range(model.n_buses):
            if t < self.next_report[h]:
                continue
            lo, hi = self.noise.interval_s
            self.next_report[h] = t + (lo if lo == hi else int(self.rng.integers(lo, hi + 1)))
            if self.noise.drop and self.rng.random() < self.noise.drop:
                continue
            rep = self._report(state, h)
            if rep is not None:
                reports.append(rep)
        self.client.post("/v1/vehicle-positions", content=encode_feed(reports, ts),
                         headers={**self.headers, "Content-Type": "application/x-protobuf"}).raise_for_status()
        snap = self.client.get("/v1/advice").json()
        advice = {a["vehicle_id"]: a for a in snap["vehicles"] if a["route"] == self.route}
        self._log_errors(state, advice, snap)
        levels = []
        for bus in state.buses:
            options = model.feasible_levels(state, bus)
            if len(options) == 1:
                levels.append(options[0])
                continue
            adv = advice.get(f"{self.route}-bus-{bus.index}")
            if adv is None:
                self.log.no_advice += 1
                target = bus.level if bus.mode == MOVE else 0
            else:
                target = int(adv["level"])
                self.log.followed += 1
                if target not in options or adv["t_s"] != t:
                    self.log.off_advice += 1
            levels.append(min(options, key=lambda o: (abs(o - target), o)))
        return levels

    def _log_errors(self, state: PlantState, advice: dict[str, dict[str, Any]], snap: dict[str, Any]) -> None:
        model, t = self.model, state.t_s
        for bus in state.buses:
            adv = advice.get(f"{self.route}-bus-{bus.index}")
            if bus.mode == GARAGE or adv is None or adv["t_s"] != t:
                continue
            st = adv["state"]
            sched = model.timetable.scheduled(bus.index, bus.ordinal, bus.stop)
            true_dev = float(bus.arrival_s - sched[0]) if (bus.mode == DWELL and sched) else None
            self.log.rows.append({
                "t_s": t, "bus": bus.index, "report_age_s": t - st["report_t_s"],
                "position_error_m": st["position_m"] - bus.position_m,
                "level_error": st["speed_ratio_reported"] / model.lam - (bus.level if bus.mode == MOVE else 0),
                "at_stop_true": bus.mode == DWELL, "at_stop_estimated": bool(st["at_stop"]),
                "onboard_error": st["onboard"] - bus.onboard,
                "arrival_deviation_error_s": (st["schedule_deviation_s"] - true_dev
                                              if true_dev is not None and st["at_stop"] else np.nan),
            })
        route = next(r for r in snap["routes"] if r["route"] == self.route)
        for s, q in zip(route["stops"], state.queues, strict=True):
            self.log.queue_rows.append({"t_s": t, "stop": s["stop"], "queue_error": s["expected_waiting"] - q})

    def describe(self) -> dict[str, object]:
        return {"name": self.name, "horizon_s": self.inner.describe().get("horizon_s"),
                "via": "safestop serve over HTTP",
                "lockstep": self.noise.lockstep, "gps_noise_m": self.noise.gps_noise_m,
                "interval_s": list(self.noise.interval_s), "drop": self.noise.drop}


def estimate_errors(log: _Log) -> pd.DataFrame:
    """Each estimate's error over the run: mean, RMS / share correct, and the 95th percentile of |error|."""
    df = pd.DataFrame(log.rows)
    q = pd.DataFrame(log.queue_rows)
    rows = []
    for name, values in (("position (m)", df.get("position_error_m")), ("speed level (levels)", df.get("level_error")),
                         ("riders on board", df.get("onboard_error")),
                         ("arrival deviation at a stop (s)", df.get("arrival_deviation_error_s")),
                         ("stop queue (passengers)", q.get("queue_error"))):
        v = pd.Series(values, dtype=float).dropna() if values is not None else pd.Series(dtype=float)
        rows.append({"estimate": name, "samples": int(v.size), "mean_error": float(v.mean()) if v.size else np.nan,
                     "rms_error": float(np.sqrt((v ** 2).mean())) if v.size else np.nan,
                     "p95_abs_error": float(v.abs().quantile(0.95)) if v.size else np.nan})
    if len(df):
        agree = float((df["at_stop_true"] == df["at_stop_estimated"]).mean())
        rows.append({"estimate": "at a stop (share right)", "samples": len(df), "mean_error": 1 - agree,
                     "rms_error": np.nan, "p95_abs_error": np.nan})
    return pd.DataFrame(rows)
