"""`actsense benchmark link`: what the robot link costs per guarded move.

A sim-driver server and a RemoteBackend client over loopback TCP (one process, two sides, real
sockets): the median round trip of `execute(move)` minus the driver's own time for that move
(measured on the server side), over the task's own moves (touches drawn from its action space).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

from actsense.engine.tools.benchmarks.base import bundled, Benchmark, add_json_arguments, wants_json

DEFAULT_TASK = "tasks/table2/v_block.yaml"


class _Series:
    """Floats appended into a numpy buffer that doubles when full: a soak's own bookkeeping costs
    8 bytes a move, not a Python float and a list slot (which would show as the link's growth)."""

    def __init__(self, size: int = 1024) -> None:
        self._buf = np.empty(size)
        self._n = 0

    def append(self, v: float) -> None:
        if self._n == len(self._buf):
            self._buf = np.concatenate([self._buf, np.empty(len(self._buf))])
        self._buf[self._n] = v
        self._n += 1

    def __len__(self) -> int:
        return self._n

    def array(self) -> np.ndarray:
        return self._buf[: self._n]


class _Timed:
    """Wraps a driver's guarded_move, recording its own time (s) per call."""

    def __init__(self, driver) -> None:
        self.driver = driver
        self.times = _Series()
        inner = driver.guarded_move

        def timed(*a, **kw):
            t0 = time.perf_counter()
            try:
                return inner(*a, **kw)
            finally:
                self.times.append(time.perf_counter() - t0)

        driver.guarded_move = timed


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--task", default=bundled(DEFAULT_TASK), help=f"task whose world and moves to use (default {DEFAULT_TASK})"
    )
    p.add_argument("--moves", type=int, default=300, help="guarded moves to time (default 300)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--target-ms", type=float, default=5.0, help="pass when the median link cost is below (ms)")
    p.add_argument(
        "--soak-every",
        type=int,
        default=0,
        metavar="N",
        help="a soak: every N moves print this process's resident memory and thread count (client and "
        "server share the process), so growth over a long session shows (default 0: off)",
    )
    add_json_arguments(p)


def _rss_mib() -> float:
    """This process's resident set size (MiB), from /proc (0 where there is none)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


def _run(args) -> int:
    from actsense.primitives.belief import ParticleBelief
    from actsense.engine.backends.remote import RemoteBackend
    from actsense.engine.build.loader import load_task
    from actsense.engine.link.drivers.sim import SimDriver
    from actsense.engine.link.server import ProbeServer

    task, _ = load_task(args.task)
    driver = SimDriver(task, seed=args.seed)
    sub = task.subtasks[task.leaf_start(task.start)]
    rng = np.random.default_rng(args.seed)
    belief = ParticleBelief.uniform(sub.space, 100, rng)
    moves = []
    while len(moves) < min(args.moves, 2000):  # a long soak cycles through 2,000 distinct moves
        moves += sub.actions.candidates(belief, rng, min(50, args.moves - len(moves)))
    with ProbeServer(driver, heartbeat_s=0.5, watchdog_s=5.0).start() as server:
        timed = _Timed(driver)
        client = RemoteBackend(f"{server.address[0]}:{server.address[1]}", task.probe, task.workspace)
        rtt, soak = _Series(), []
        as_json = wants_json(args)
        try:
            for k in range(args.moves):
                t0 = time.perf_counter()
                client.execute(moves[k % len(moves)])
                rtt.append(time.perf_counter() - t0)
                if args.soak_every and (k + 1) % args.soak_every == 0:
                    soak.append({"moves": k + 1, "resident_mib": _rss_mib(), "threads": threading.active_count()})
                    print(
                        f"  after {k + 1:7d} moves: resident {soak[-1]['resident_mib']:7.1f} MiB, "
                        f"{soak[-1]['threads']} threads",
                        file=sys.stderr if as_json else sys.stdout,
                        flush=True,
                    )
        finally:
            client.close()
    rtt_a = rtt.array()
    own = timed.times.array()[: len(rtt)]
    cost = (rtt_a - own) * 1000
    med = float(np.median(cost))
    ok = med < args.target_ms
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    if as_json:
        result = {
            "task": task.name,
            "moves": len(rtt),
            "round_trip_median_ms": float(np.median(rtt_a) * 1000),
            "driver_median_ms": float(np.median(own) * 1000),
            "link_cost_ms": {
                "median": med,
                "p90": float(np.percentile(cost, 90)),
                "p99": float(np.percentile(cost, 99)),
                "max": float(cost.max()),
            },
            "target_ms": args.target_ms,
            "met": bool(ok),
            "load_average": load,
            "cores": os.cpu_count(),
            "soak": soak,
        }
        print(json.dumps(result, indent=2))
        return 0 if ok else 1
    print(f"link benchmark: {len(rtt)} guarded moves of {task.name} over loopback TCP (sim driver, one process)")
    print(f"  round trip      median {np.median(rtt_a) * 1000:.3f} ms")
    print(f"  driver's time   median {np.median(own) * 1000:.3f} ms")
    print(
        f"  link cost       median {med:.3f} ms, p90 {np.percentile(cost, 90):.3f} ms, "
        f"p99 {np.percentile(cost, 99):.3f} ms, max {cost.max():.3f} ms "
        f"(round trip minus the driver's own time per move)"
    )
    print(f"  machine load    {load:.1f} (1 min average, {os.cpu_count()} cores): timings grow with it")
    print(f"  target < {args.target_ms:g} ms: {'met' if ok else 'NOT met'}")
    return 0 if ok else 1


BENCHMARK = Benchmark(
    "link", "robot link: round trip of a guarded move over loopback minus the driver's time", _add_arguments, _run
)
