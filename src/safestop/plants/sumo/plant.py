"""The SUMO plant: the project's rules for passengers and dwell, SUMO's microscopic traffic for motion.

Each second, :meth:`SumoPlant.step`

1. applies the policy's levels with :func:`safestop.model.plant.advance` (the built-in plant's own
   code): it validates them, charges the cost J, arrives, alights, boards and departs buses, and
   draws passengers from the run's :class:`~safestop.model.randomness.ExogenousProcess`;
2. commands SUMO through libsumo: a moving bus gets ``vehicle.setSpeed(level * lam * c_hat)``; a
   bus that has just stopped (the policy chose 0 inside the zone) gets a SUMO stop at the spot
   where it stands, held until the rules release it with ``vehicle.resume``;
3. advances SUMO one second and reads back each bus's driven distance, which replaces the
   position ``advance`` predicted: what SUMO achieved is what happened;
4. updates each bus's traffic-factor estimate (:mod:`safestop.plants.sumo.estimator`) and hands it to the
   controller as ``traffic_mps``; where the scenario gives per-segment speeds the estimate is of the
   bus's relative factor (kept as its draw, ``f_hat * traffic.factor_mps``) and ``traffic_mps`` is
   ``c_s * f_hat`` of the segment it is on.

The policy sees the same :class:`~safestop.model.plant.PlantState` as on the built-in plant, and the
simulator's recorder writes the same tables from it. SUMO's own side (commanded and achieved
speed, the estimate, lane and stop state) is kept in :meth:`SumoPlant.speeds` and written beside
the standard tables by :meth:`SumoPlant.export`.
"""

from __future__ import annotations

import shutil
import tempfile
import weakref
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import tomli_w

from safestop.model.distributions import CountDistribution
from safestop.model.events import Event
from safestop.model.plant import DWELL, GARAGE, MOVE, BusState, PlantModel, PlantState, advance, initial_state
from safestop.model.randomness import ExogenousProcess, check_seed
from safestop.model.rules import EPS
from safestop.model.scenario import Scenario
from safestop.plants.builtin import StepInfo
from safestop.plants.sumo._lazy import libsumo, sumo_binary
from safestop.plants.sumo.config import BackgroundTraffic, load_traffic
from safestop.plants.sumo.estimator import TrafficFactorEstimator
from safestop.plants.sumo.network import BUS_LINE, SumoError, SumoNetwork, build_network

__all__ = ["SumoPlant", "sumo_seed_for"]

_RESOLUTION_M = 1e-5  # positions are read to the micrometre: a residue up to this past the command is rounding
_HOLD_S = 10_000_000.0  # a SUMO stop "until released": the plant's rules decide when the bus leaves
_SUMO_STREAM = 0x5EED  # spawn key of SUMO's seed, apart from the passenger streams of the run
_ACTIVE: list[SumoPlant] = []  # libsumo runs one simulation per process


def sumo_seed_for(seed: int) -> int:
    """SUMO's ``--seed`` for a run seed: its own stream of the run's SeedSequence."""
    state = np.random.SeedSequence(check_seed(seed), spawn_key=(_SUMO_STREAM,)).generate_state(1)
    return int(state[0] & 0x7FFFFFFF)


class _Exogenous:
    """The run's passenger process, with the traffic factor replaced by the online estimate."""

    def __init__(self, exo: ExogenousProcess, estimators: list[TrafficFactorEstimator]) -> None:
        self._exo, self._est = exo, estimators

    def arrivals(self, stop: int, t_s: int) -> int:
        return self._exo.arrivals(stop, t_s)

    def alighting(self, bus: int, visit: int, dist: CountDistribution | None = None) -> int:
        return self._exo.alighting(bus, visit, dist)

    def destination(self, stop: int, rider: int, dist: CountDistribution) -> int:
        return self._exo.destination(stop, rider, dist)
    def boarding_done(self, bus: int, n: int, elapsed_s: int, dist: CountDistribution) -> bool:
        return self._exo.boarding_done(bus, n, elapsed_s, dist)

    def traffic(self, bus: int, ordinal: int) -> float:
        return self._est[bus].value

    def link_time_factor(self, bus: int, ordinal: int, segment: int) -> float:
        return 1.0  # SUMO's own traffic times the links


class SumoPlant:
    """A plant whose buses are SUMO vehicles in background traffic (see the module docstring)."""

    name = "sumo"

    def __init__(
        self,
        scenario: Scenario,
        traffic: BackgroundTraffic | str | None = None,
        *,
        work_dir: Path | str | None = None,
        sumo_seed: int | None = None,
    ) -> None:
        self.model = PlantModel(scenario)
        self.traffic = load_traffic(traffic)
        self._sumo_seed = None if sumo_seed is None else check_seed(sumo_seed)
        if work_dir is None:
            self.work_dir = Path(tempfile.mkdtemp(prefix="safestop-sumo-"))
            weakref.finalize(self, shutil.rmtree, self.work_dir, True)
        else:
            self.work_dir = Path(work_dir)
        self.network: SumoNetwork = build_network(scenario, self.traffic, self.work_dir)
        self._running = False
        self._state: PlantState | None = None
        self._est = self._estimators()
        self._rows: dict[str, list[Any]] = {}
        self.seed: int | None = None
        self.sumo_seed_used: int | None = None  # SUMO's --seed in the last run
        self.sumo_time_offset_s = 0.0

    # --- the Plant protocol --------------------------------------------------------------------
    def reset(self, *, seed: int, options: Mapping[str, object] | None = None) -> tuple[PlantState, StepInfo]:
        """Start SUMO (after closing any earlier run of this plant) and return the state at t = 0.

        ``options`` must be empty: the traffic and SUMO's seed are the plant's construction arguments.
        """
        if options:
            raise ValueError(f"the SUMO plant takes no reset options, got {sorted(options)}")
        self.seed = check_seed(seed)
        self.close()
        if _ACTIVE:
            raise SumoError("another SUMO plant is running in this process; libsumo runs one at a time")
        ls = libsumo()
        model = self.model
        self._ls = ls
        self._est = self._estimators()
        self._exo = _Exogenous(ExogenousProcess(model.scenario, self.seed), self._est)
        sumo_seed = self._sumo_seed if self._sumo_seed is not None else sumo_seed_for(self.seed)
        self.sumo_seed_used = sumo_seed
        args = [
            sumo_binary("sumo"), "-c", str(self.network.config_file), "--seed", str(sumo_seed),
            "--stop-output", str(self.work_dir / "sumo_stops.xml"), "--stop-output.write-unfinished", "true",
            "--log", str(self.work_dir / "sumo.log"), "--no-step-log", "true",
        ]
        try:
            ls.start(args)
        except ls.TraCIException as exc:
            raise SumoError(f"SUMO did not start on the generated network: {exc}") from None
        self._running = True
        _ACTIVE.append(self)
        for _ in range(self.traffic.warmup_s if self.traffic.has_cars else 0):
            ls.simulationStep()
        self._present: set[str] = set()
        self._stop_set = [False] * model.n_buses
        self._rows = {k: [] for k in (
            "t_s", "bus", "mode", "speed_ratio", "commanded_speed_mps", "achieved_speed_mps", "sumo_speed_mps",
            "traffic_factor_mps", "in_sumo", "edge", "lane", "lane_position_m", "sumo_stopped",
        )}
        state = initial_state(model, self._exo)
        for bus in state.buses:
            if bus.mode != GARAGE:
                self._add_vehicle(bus.index)
        ls.simulationStep()
        self._update_present()
        self.sumo_time_offset_s = float(ls.simulation.getTime())
        self._state = state
        return state, StepInfo()

    def step(self, levels: Sequence[int]) -> tuple[PlantState, float, StepInfo]:
        """One second: the rules, then SUMO; return the state SUMO produced, J and the events."""
        if self._state is None or not self._running:
            raise RuntimeError("SumoPlant.step() before reset()")
        ls, model, state = self._ls, self.model, self._state
        t = state.t_s
        before = [(b.mode, b.position_m, b.traffic_mps) for b in state.buses]
        events: list[Event] = []
        cost = advance(model, state, levels, self._exo, events)
        commanded = [0.0] * model.n_buses
        driven = [False] * model.n_buses  # whether SUMO was given a speed for this second
        for bus, level, (mode0, _, _) in zip(state.buses, levels, before, strict=True):
            vid = _vid(bus.index)
            if mode0 == GARAGE and bus.mode != GARAGE:
                self._add_vehicle(bus.index)
                continue
            if vid not in self._present:
                continue
            if bus.mode == MOVE:
                if self._stop_set[bus.index]:
                    self._release(vid, bus.index)
                # the estimate the bus chose under (advance changes a moving bus's traffic_mps only as
                # it departs onto a segment with its own speed: then that segment's c_s * f_hat)
                commanded[bus.index] = level * model.lam * bus.traffic_mps
                ls.vehicle.setSpeed(vid, commanded[bus.index])
                driven[bus.index] = True
            elif bus.mode == DWELL:
                if bus.stop == 0 and model.timetable.trip_of(bus.index, bus.ordinal) is None:
                    ls.vehicle.remove(vid)  # service over: the bus leaves the street for the garage
                    self._present.discard(vid)
                elif not self._stop_set[bus.index]:
                    self._hold(vid, bus.index)
        ls.simulationStep()
        self._update_present()
        for bus, level, (_, pos0, _) in zip(state.buses, levels, before, strict=True):
            vid = _vid(bus.index)
            present = vid in self._present
            if bus.mode == GARAGE:
                continue
            if present:
                reached = round(float(ls.vehicle.getDistance(vid)), 6)
                planned = pos0 + commanded[bus.index]
                if driven[bus.index] and bus.mode == MOVE and reached - planned <= _RESOLUTION_M and (
                        planned < model.zone_start(bus) - EPS <= reached):
                    # Rounding to the micrometre (or SUMO's float sum) put the bus in the zone where
                    # its command stops short of it: the rules allow a level that ends EPS before
                    # the zone, so the residue would have the bus enter at 2 lam, faster than it can
                    # stop in a second (SUMO then runs on past the stop). It drove the command.
                    reached = planned
                bus.position_m = max(reached, pos0)
            else:
                bus.position_m = pos0  # waiting for SUMO to insert it, or back in the garage
            achieved = bus.position_m - pos0
            scale = self._segment_scale(bus)
            if driven[bus.index] and present:
                self._est[bus.index].update(level * model.lam * scale, achieved)
                self._keep_brakeable(bus, scale)
            if model.segment_speeds is None:
                bus.traffic_mps = self._est[bus.index].value
            else:  # the estimate is of the draw, f_hat * traffic.factor_mps; the step is the segment's
                bus.traffic_draw_mps = self._est[bus.index].value
                bus.traffic_mps = model.segment_mps(bus, (bus.stop - 1) % model.n_stops)
            self._record(t, bus.index, bus.mode, level if bus.mode == MOVE else 0,
                         commanded[bus.index], achieved, present)
        return state, cost, StepInfo(events)

    def close(self) -> None:
        """Stop SUMO, which writes its stop output; the generated files stay in ``work_dir``."""
        if self._running:
            self._ls.close()
            self._running = False
            if self in _ACTIVE:
                _ACTIVE.remove(self)

    def _estimators(self) -> list[TrafficFactorEstimator]:
        traffic = self.model.scenario.traffic
        return [TrafficFactorEstimator(traffic.factor_mps, traffic.min_mps, self.model.scenario.max_traffic_mps)
                for _ in range(self.model.n_buses)]

    def _segment_scale(self, bus: BusState) -> float:
        """``c_s / traffic.factor_mps`` of the segment the bus is on or last ran; 1 with one speed.

        With per-segment speeds the estimator estimates the bus's draw (its relative factor times
        ``traffic.factor_mps``, the quantity the built-in plant draws): a command of level ``u``
        moves ``u * c_s * f`` metres, that is ``u * scale`` times the draw.
        """
        speeds = self.model.segment_speeds
        if speeds is None:
            return 1.0
        return speeds[(bus.stop - 1) % self.model.n_stops] / self.model.scenario.traffic.factor_mps

    def _keep_brakeable(self, bus: BusState, scale: float = 1.0) -> None:
        """Cap the estimate so that slowing one level keeps the bus able to brake to lam in time.

        The rules' braking check scales with c: had the estimate risen since the bus chose its
        level, even the slowest allowed level could fail it, leaving the policy nothing to choose.
        With the estimate the bus chose under, slowing one level is always feasible (the bus
        moved at most what was predicted), so the cap never goes below that estimate.
        """
        model = self.model
        slower = bus.level - 1
        distance = model.zone_start(bus) - bus.position_m
        if slower >= 2 and distance > 0.0:
            cap_mps = distance / (model.lam * (slower * (slower + 1) / 2 - 1)) * (1.0 - 1e-9)
            self._est[bus.index].cap(cap_mps if scale == 1.0 else cap_mps / scale)

    @property
    def state(self) -> PlantState:
        """The live state (after the last step); read it, do not change it."""
        if self._state is None:
            raise RuntimeError("SumoPlant.state before reset()")
        return self._state

    # --- SUMO commands ---------------------------------------------------------------------
    def _add_vehicle(self, bus: int) -> None:
        self._ls.vehicle.add(
            _vid(bus), self.network.bus_route, typeID=self.network.bus_type, depart="now", departLane="0",
            departPos=f"{self.network.depot_lane_pos_m:.3f}", departSpeed="0", line=BUS_LINE,
        )
        self._ls.vehicle.setLaneChangeMode(_vid(bus), 0)  # buses keep the curb lane and its stops
        self._stop_set[bus] = False

    def _hold(self, vid: str, bus: int) -> None:
        """Stop the bus where it stands (SUMO would otherwise run on to the busStop's far end)."""
        ls = self._ls
        edge, lane = ls.vehicle.getRoadID(vid), ls.vehicle.getLaneIndex(vid)
        pos = ls.vehicle.getLanePosition(vid)
        speed = ls.vehicle.getSpeed(vid)
        decel = ls.vehicle.getDecel(vid)
        ahead = speed * speed / (2.0 * decel) if speed > decel else 0.0  # entered faster than one step can stop
        end = min(pos + ahead, ls.lane.getLength(f"{edge}_{lane}"))
        ls.vehicle.setStop(vid, edge, pos=end, laneIndex=lane, duration=_HOLD_S, startPos=max(0.0, end - 0.1))
        ls.vehicle.setSpeed(vid, 0.0)
        self._stop_set[bus] = True

    def _release(self, vid: str, bus: int) -> None:
        ls = self._ls
        if ls.vehicle.getStopState(vid) & 1:
            ls.vehicle.resume(vid)
        else:  # the stop was not reached yet: drop it
            ls.vehicle.replaceStop(vid, 0, "")
        self._stop_set[bus] = False

    def _update_present(self) -> None:
        ls = self._ls
        for vid in ls.simulation.getDepartedIDList():
            if vid.startswith("bus"):
                self._present.add(vid)
        for vid in ls.simulation.getArrivedIDList():
            self._present.discard(vid)

    def _record(
        self, t: int, bus: int, mode: int, level: int, commanded: float, achieved: float, present: bool
    ) -> None:
        ls, rows, vid = self._ls, self._rows, _vid(bus)
        rows["t_s"].append(t)
        rows["bus"].append(bus)
        rows["mode"].append(("garage", "dwell", "move")[mode])
        rows["speed_ratio"].append(level * self.model.lam)
        rows["commanded_speed_mps"].append(commanded)
        rows["achieved_speed_mps"].append(achieved)
        rows["traffic_factor_mps"].append(self._est[bus].value)
        rows["in_sumo"].append(present)
        if present:
            rows["sumo_speed_mps"].append(float(ls.vehicle.getSpeed(vid)))
            rows["edge"].append(ls.vehicle.getRoadID(vid))
            rows["lane"].append(int(ls.vehicle.getLaneIndex(vid)))
            rows["lane_position_m"].append(float(ls.vehicle.getLanePosition(vid)))
            rows["sumo_stopped"].append(bool(ls.vehicle.getStopState(vid) & 1))
        else:
            rows["sumo_speed_mps"].append(0.0)
            rows["edge"].append("")
            rows["lane"].append(-1)
            rows["lane_position_m"].append(float("nan"))
            rows["sumo_stopped"].append(False)

    # --- outputs ---------------------------------------------------------------------------
    def speeds(self) -> pd.DataFrame:
        """Per second and bus in service: commanded and achieved speed, the estimate, SUMO's view.

        ``achieved_speed_mps`` is the distance SUMO moved the bus in second ``t_s`` (the move from
        the trajectory's ``position_m`` at ``t_s`` to that at ``t_s + 1``); ``commanded_speed_mps``
        is what the plant asked for in that second.
        """
        df = pd.DataFrame(self._rows)
        return df.astype({"t_s": "int64", "bus": "int64", "lane": "int64"})

    def stop_table(self) -> pd.DataFrame:
        """SUMO's stop output as a table, with the bus, the scenario's stop and plant times."""
        path = self.work_dir / "sumo_stops.xml"
        cols = ["bus", "stop", "edge", "lane_position_m", "started_s", "ended_s"]
        if not path.exists():
            return pd.DataFrame(columns=cols)
        rows = []
        edge_stop = {e: m for m, e in enumerate(self.network.edges)}
        for el in ET.parse(path).getroot().iter("stopinfo"):
            vid = el.get("id", "")
            if not vid.startswith("bus"):
                continue
            edge = el.get("lane", "").rsplit("_", 1)[0]
            ended = float(el.get("ended", "-1"))
            rows.append((
                int(vid[3:]), edge_stop.get(edge, -1), edge, float(el.get("pos", "nan")),
                float(el.get("started", "nan")) - self.sumo_time_offset_s,
                ended - self.sumo_time_offset_s if ended >= 0 else float("nan"),
            ))
        return pd.DataFrame(rows, columns=cols)

    def export(self, folder: Path) -> None:
        """Write SUMO's side of the run into ``folder`` (a run folder being written atomically).

        ``sumo_speeds.parquet`` and ``sumo_stops.parquet`` beside the standard tables, the traffic
        config as ``traffic.toml``, and the generated network, routes and SUMO's own outputs
        under ``sumo/``.
        """
        self.close()
        folder = Path(folder)
        self.speeds().to_parquet(folder / "sumo_speeds.parquet", index=False)
        self.stop_table().to_parquet(folder / "sumo_stops.parquet", index=False)
        meta = self.traffic.model_dump()
        used = self.sumo_seed_used if self.sumo_seed_used is not None else self._sumo_seed
        meta["sumo_seed"] = used if used is not None else -1
        meta["sumo_time_at_t0_s"] = self.sumo_time_offset_s
        (folder / "traffic.toml").write_text(tomli_w.dumps(meta), encoding="utf-8")
        sub = folder / "sumo"
        sub.mkdir(exist_ok=True)
        for path in sorted(self.work_dir.iterdir()):
            if path.is_file():
                shutil.copy2(path, sub / path.name)


def _vid(bus: int) -> str:
    return f"bus{bus}"
