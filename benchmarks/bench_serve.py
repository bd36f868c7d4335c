"""Load on the advisory service: a fleet reporting every second, p99 from a report's arrival to its advice.

``safestop serve`` runs in its own process on 127.0.0.1 (an ephemeral port) with ``--routes`` copies
of the paper's loop, each run by ``buses / routes`` buses; this process is the fleet's AVL system:
once a second each route's buses are posted in one GTFS-realtime ``FeedMessage`` (as an agency's
feed carries them; ``--per-bus``: every bus posts its own), GPS with 10 m of noise, speed, trip and
timestamp, the senders spread evenly over the second, and the advice the service computed from
those reports is read from the response. Measured:

* the time from sending a report to holding the advice computed from it (client side; the
  service's own histogram from the report's arrival to its advice being ready is read from
  ``/metrics`` too), its p50, p99 and max, against the 50 ms deadline;
* reports lost: every report must come back accepted, with advice whose report time is the one
  sent, and the service's accepted count must equal the reports sent;
* memory: the service's resident set size each 10 s; flat means the last minute's is within
  10% of the first minute's.

Then (unless ``--no-ramp``) the fleet grows in short stages until the deadline or a report fails,
which gives the largest fleet this machine serves within the deadline. Everything is bounded: the
run stops by itself after ``--minutes`` and the ramp after ``--max-fleet`` or ``--max-stages``.

With ``--fleets 1000,2000`` each fleet size instead runs ``--runs`` stages of ``--stage-s`` seconds
(routes of ``--per-route`` buses), the median run's figures reported with the load average before and
after; ``--peer-src DIR`` measures another checkout's service (its ``src``) the same way, side by side.
``decisions_per_report`` is the service's controller decisions over the reports it accepted: 1 when
the cost grows with the reports received, not with the fleet. ``service_cpu_ms_per_report`` is the
CPU time the service's process used (user + system, ``/proc``) over the reports sent: what a report
costs whatever else the machine runs, so ``1000 / it`` bounds the reports a second one core serves.

Run: ``python benchmarks/bench_serve.py [--minutes 10] [--buses 200] [--routes 10] [--stage-s 30]``, or
``python benchmarks/bench_serve.py --fleets 1000,2000 --stage-s 30 --runs 3``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

from safestop.model.builtin import _bellaire
from safestop.model.scenario import Scenario
from safestop.model.timetable import build_timetable
from safestop.serve.feed import VehicleReport, encode_feed
from safestop.serve.geometry import RouteShape

DEADLINE_MS = 50.0


def route_scenarios(routes: int, buses_per_route: int) -> list[Scenario]:
    """``routes`` copies of the paper's loop, each with its own name and ``buses_per_route`` buses."""
    out = []
    for i in range(routes):
        data = _bellaire()
        data["name"] = f"route-{i}"
        data["timetable"] = {"nominal_speed_mps": 5.0, "buses": buses_per_route, "service_span_s": 7200}
        out.append(Scenario.from_dict(data))
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status", encoding="ascii") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return math.nan


def _cpu_s(pid: int) -> float:
    """User plus system CPU seconds the process has used (``/proc/PID/stat``)."""
    with open(f"/proc/{pid}/stat", encoding="ascii") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class Fleet:
    """The buses of every route: where the timetable puts them at a time, as a GPS report."""

    def __init__(self, scenarios: list[Scenario], epoch_s: float, seed: int = 0) -> None:
        self.epoch_s = epoch_s
        self.rng = np.random.default_rng(seed)
        self.buses = []
        for sc in scenarios:
            tt = build_timetable(sc)
            shape = RouteShape.circle(sc.route.loop_length_m)
            for h in range(sc.timetable.buses):
                self.buses.append((sc.name, h, tt, shape))

    def report(self, i: int, now: float, second_s: int) -> VehicleReport:
        """Bus ``i``'s report at unix time ``now`` stamped ``second_s``: on schedule, with GPS noise of 10 m."""
        name, h, tt, shape = self.buses[i]
        t = now - self.epoch_s
        pos = tt.desired_position(h, t)
        speed = max(0.0, tt.desired_position(h, t + 1) - pos)
        ordinal = int(pos // tt.loop_length_m)
        trips = tt.bus_trips[h]
        trip = f"{name}-{trips[min(ordinal, len(trips) - 1)]}"
        lat, lon = shape.point_at(pos)
        dx, dy = self.rng.normal(0.0, 10.0, 2)
        lat += math.degrees(dy / 6_371_008.8)
        lon += math.degrees(dx / (6_371_008.8 * math.cos(math.radians(lat))))
        return VehicleReport(f"{name}-bus-{h}", trip, name, float(second_s), lat, lon, None, speed)


async def drive(url: str, fleet: Fleet, n_buses: int, seconds: float, pid: int, group: int) -> dict[str, object]:
    """The first ``n_buses`` buses report once a second for ``seconds``, ``group`` to a FeedMessage; the figures."""
    latencies: list[float] = []
    failures = {"http": 0, "rejected": 0, "wrong_advice": 0}
    rss: list[tuple[float, float]] = []
    limits = httpx.Limits(max_connections=64, max_keepalive_connections=64)
    groups = [list(range(i, min(i + group, n_buses))) for i in range(0, n_buses, group)]
    async with httpx.AsyncClient(base_url=url, timeout=10.0, limits=limits) as client:
        start = float(math.ceil(time.time()))  # whole seconds: each bus's report timestamps one apart
        cpu_start = _cpu_s(pid)
        sent = 0
        pending: set[asyncio.Task[None]] = set()

        async def one(members: list[int], second_s: int) -> None:
            now = time.time()
            reports = [fleet.report(i, now, second_s) for i in members]
            body = encode_feed(reports, second_s)
            t0 = time.perf_counter()
            try:
                resp = await client.post("/v1/vehicle-positions", content=body,
                                         headers={"Content-Type": "application/x-protobuf"})
            except httpx.HTTPError:
                failures["http"] += len(members)
                return
            latencies.extend([(time.perf_counter() - t0) * 1e3] * len(members))
            if resp.status_code != 200:
                failures["http"] += len(members)
                return
            got = resp.json()
            failures["rejected"] += len(members) - got["accepted"]
            by_vehicle = {a["vehicle_id"]: a for a in got["advice"]}
            for rep in reports:
                adv = by_vehicle.get(rep.vehicle_id)
                if adv is not None and adv["state"]["report_timestamp"] != second_s:
                    failures["wrong_advice"] += 1

        next_rss = start
        second = 0
        while time.time() - start < seconds:
            base = start + second
            for k, members in enumerate(groups):
                due = base + k / len(groups)  # the senders spread evenly over the second
                delay = due - time.time()
                if delay > 0:
                    await asyncio.sleep(delay)
                task = asyncio.create_task(one(members, int(base)))
                pending.add(task)
                task.add_done_callback(pending.discard)
                sent += len(members)
            second += 1
            if time.time() >= next_rss:
                rss.append((time.time() - start, _rss_mb(pid)))
                next_rss += 10.0
        if pending:
            await asyncio.wait(pending, timeout=15.0)
        cpu_used = _cpu_s(pid) - cpu_start
        health = (await client.get("/healthz")).json()
        t_board = time.perf_counter()  # the dispatcher's page asks for one route, whatever the fleet
        board = await client.get(f"/v1/routes/{fleet.buses[0][0]}/board")
        board_ms = (time.perf_counter() - t_board) * 1e3 if board.status_code == 200 else math.nan
        metrics = (await client.get("/metrics")).text
    lat = np.asarray(latencies)
    first = [m for t, m in rss if t < 60] or [rss[0][1]]
    last = [m for t, m in rss if t >= rss[-1][0] - 60] or [rss[-1][1]]
    return {
        "buses": n_buses, "seconds": seconds, "sent": sent, "answered": int(lat.size),
        "service_accepted": health["accepted"], "service_rejected": health["rejected"], "failures": failures,
        "p50_ms": float(np.percentile(lat, 50)) if lat.size else math.nan,
        "p99_ms": float(np.percentile(lat, 99)) if lat.size else math.nan,
        "max_ms": float(lat.max()) if lat.size else math.nan,
        "server_p99_ms": _server_p99_ms(metrics),
        "decisions_per_report": _decisions(metrics) / max(1, int(health["accepted"])),
        "service_cpu_ms_per_report": cpu_used / max(1, sent) * 1e3,
        "board_ms": board_ms, "board_kb": len(board.content) / 1e3,
        "rss_first_minute_mb": float(np.mean(first)), "rss_last_minute_mb": float(np.mean(last)),
        "rss_samples_mb": [round(m, 1) for _, m in rss],
    }


def _server_p99_ms(metrics: str) -> float:
    """The p99 bucket bound of the service's report-to-advice histogram (Prometheus text format)."""
    buckets = []
    total = 0.0
    for line in metrics.splitlines():
        if line.startswith("safestop_report_to_advice_seconds_bucket"):
            le = line.split('le="')[1].split('"')[0]
            buckets.append((math.inf if le == "+Inf" else float(le), float(line.rsplit(" ", 1)[1])))
        elif line.startswith("safestop_report_to_advice_seconds_count"):
            total = float(line.rsplit(" ", 1)[1])
    for bound, count in sorted(buckets):
        if total and count >= 0.99 * total:
            return bound * 1e3
    return math.nan


def run_stage(scenarios: list[Scenario], n_buses: int, seconds: float, folder: Path, group: int,
              src: str | None = None) -> dict[str, object]:
    """Start the service (``src``: another checkout's), drive ``n_buses`` of the fleet for ``seconds``, stop it."""
    port = _free_port()
    epoch = math.floor(time.time()) - 1200  # every bus in service (the longest start is one round trip)
    files = []
    for sc in scenarios:
        path = folder / f"{sc.name}.toml"
        path.write_text(sc.to_toml(), encoding="utf-8")
        files.append(path)
    cmd = [sys.executable, "-m", "safestop.cli.main", "serve", "--port", str(port), "--epoch", str(epoch),
           "--horizon", "5", *[a for f in files for a in ("--scenario", str(f))]]
    # the service's log goes to a file: a pipe nobody reads would block the service once full
    log = open(folder / "serve.log", "w", encoding="utf-8")  # noqa: SIM115 - closed in finally
    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = src
    server = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, text=True, env=env)
    try:
        url = f"http://127.0.0.1:{port}"
        deadline = time.time() + 600  # a hundred routes warm up their controllers first
        while True:
            try:
                if httpx.get(url + "/healthz", timeout=1.0).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if server.poll() is not None or time.time() > deadline:
                raise RuntimeError(f"the service did not start: {(folder / 'serve.log').read_text()[-2000:]}")
            time.sleep(0.2)
        fleet = Fleet(scenarios, epoch)
        result = asyncio.run(drive(url, fleet, n_buses, seconds, server.pid, group))
        result["buses_per_feed_message"] = group
        return result
    finally:
        server.terminate()
        try:
            server.wait(timeout=20)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait(timeout=10)
        log.close()
        tail = (folder / "serve.log").read_text(encoding="utf-8")[-1500:]
        if tail.strip():
            print(f"service log (last lines):\n{tail}", file=sys.stderr, flush=True)


def passes(r: dict[str, object]) -> bool:
    """Within the deadline, nothing lost."""
    fails = r["failures"]
    assert isinstance(fails, dict)
    return (float(r["p99_ms"]) <= DEADLINE_MS and not any(fails.values()) and r["answered"] == r["sent"]  # type: ignore[arg-type]
            and r["service_accepted"] == r["sent"])


def _decisions(metrics: str) -> float:
    for line in metrics.splitlines():
        if line.startswith("safestop_decision_seconds_count"):
            return float(line.rsplit(" ", 1)[1])
    return math.nan


def fleet_runs(sizes: list[int], per_route: int, stage_s: float, runs: int, folder: Path, group: int,
               src: str | None, label: str) -> list[dict[str, object]]:
    """``runs`` stages of ``stage_s`` at each fleet size; the median run's figures and every run's p99."""
    out = []
    for n in sizes:
        routes = math.ceil(n / per_route)
        got = []
        for _ in range(runs):
            load_before = os.getloadavg()
            r = run_stage(route_scenarios(routes, per_route), n, stage_s, folder, group, src)
            r["load_average_before"], r["load_average_after"] = load_before, os.getloadavg()
            got.append(r)
        got.sort(key=lambda r: float(r["p99_ms"]))  # type: ignore[arg-type]
        med = got[len(got) // 2]
        row = {"service": label, "buses": n, "routes": routes, "runs": runs, "stage_s": stage_s,
               "p99_ms_median": med["p99_ms"], "p99_ms_runs": [round(float(r["p99_ms"]), 1) for r in got],  # type: ignore[arg-type]
               "p50_ms": med["p50_ms"], "max_ms": med["max_ms"], "server_p99_ms": med["server_p99_ms"],
               "sent": med["sent"], "answered": med["answered"], "service_accepted": med["service_accepted"],
               "lost": int(med["sent"]) - int(med["service_accepted"]),  # type: ignore[call-overload]
               "failures": med["failures"], "service_rejected": med["service_rejected"],
               "decisions_per_report": med["decisions_per_report"],
               "service_cpu_ms_per_report": med["service_cpu_ms_per_report"],
               "board_ms": med["board_ms"], "board_kb": med["board_kb"],
               "meets_deadline": all(passes(r) for r in got),
               "load_average_before": med["load_average_before"], "load_average_after": med["load_average_after"]}
        print(json.dumps({"fleet": row}), flush=True)
        out.append(row)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--buses", type=int, default=200)
    parser.add_argument("--routes", type=int, default=10)
    parser.add_argument("--stage-s", type=float, default=30.0, help="length of each ramp stage")
    parser.add_argument("--step", type=int, default=100, help="buses added per ramp stage")
    parser.add_argument("--max-fleet", type=int, default=2500)
    parser.add_argument("--max-stages", type=int, default=25)
    parser.add_argument("--no-ramp", action="store_true")
    parser.add_argument("--no-main", action="store_true", help="only the ramp")
    parser.add_argument("--fleets", default="",
                        help="fleet sizes to measure (e.g. 1000,2000), each --runs stages of --stage-s, routes of "
                             "--per-route buses; the median run reported (instead of the main run and the ramp)")
    parser.add_argument("--per-route", type=int, default=20)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--peer-src", default=None,
                        help="also measure the service of another checkout (its src folder), side by side")
    parser.add_argument("--per-bus", action="store_true",
                        help="every bus posts its own FeedMessage (default: one a route a second, as an AVL feed)")
    args = parser.parse_args()
    print(f"cpu count {os.cpu_count()}, load average {os.getloadavg()}", flush=True)
    with tempfile.TemporaryDirectory(prefix="bench-serve-") as tmp:
        folder = Path(tmp)
        if args.fleets:
            sizes = [int(x) for x in args.fleets.split(",")]
            if any(not 1 <= n <= args.max_fleet for n in sizes):
                parser.error(f"--fleets: each size from 1 to --max-fleet {args.max_fleet}")
            group = 1 if args.per_bus else args.per_route
            rows = fleet_runs(sizes, args.per_route, args.stage_s, args.runs, folder, group, None, "this")
            if args.peer_src:
                peer = fleet_runs(sizes, args.per_route, args.stage_s, args.runs, folder, group, args.peer_src, "peer")
                for mine, theirs in zip(rows, peer, strict=True):
                    print(json.dumps({"ratio": {"buses": mine["buses"], "p99_peer_over_this": round(
                        float(theirs["p99_ms_median"]) / float(mine["p99_ms_median"]), 2)}}), flush=True)  # type: ignore[arg-type]
            within = [int(r["buses"]) for r in rows if r["meets_deadline"]]  # type: ignore[call-overload]
            print(json.dumps({"largest_measured_fleet_within_deadline": max(within) if within else None,
                              "load_average_after": os.getloadavg()}), flush=True)
            return
        if not args.no_main:
            per_route = math.ceil(args.buses / args.routes)
            result = run_stage(route_scenarios(args.routes, per_route), args.buses, args.minutes * 60, folder,
                               1 if args.per_bus else per_route)
            result["meets_deadline"] = passes(result)
            print(json.dumps({"main": result}), flush=True)
        if not args.no_ramp:
            best = None
            n = args.buses
            for _ in range(args.max_stages):
                if n > args.max_fleet:
                    break
                per_route = math.ceil(n / args.routes)
                r = run_stage(route_scenarios(args.routes, per_route), n, args.stage_s, folder,
                              1 if args.per_bus else per_route)
                ok = passes(r)
                print(json.dumps({"stage": {k: r[k] for k in ("buses", "buses_per_feed_message", "sent", "answered",
                                                              "service_accepted", "p50_ms", "p99_ms",
                                                              "max_ms", "server_p99_ms", "failures")},
                                  "meets_deadline": ok}), flush=True)
                if not ok:
                    break
                best = n
                n += args.step
            print(json.dumps({"largest_fleet_within_deadline": best, "stage_s": args.stage_s,
                              "load_average_after": os.getloadavg()}), flush=True)


if __name__ == "__main__":
    main()
