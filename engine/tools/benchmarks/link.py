"""`actsense benchmark link`: what the robot link costs per guarded move.

A sim-driver server and a RemoteBackend client over loopback TCP (one process, two sides, real
sockets): the median round trip of `execute(move)` minus the driver's own time for that move
(measured on the server side), over the task's own moves (touches drawn from its action space).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from actsense.engine.tools.benchmarks.base import Benchmark

DEFAULT_TASK = "tasks/table2/v_block.yaml"


class _Timed:
    """Wraps a driver's guarded_move, recording its own time (s) per call."""

    def __init__(self, driver) -> None:
        self.driver = driver
        self.times: list[float] = []
        inner = driver.guarded_move

        def timed(*a, **kw):
            t0 = time.perf_counter()
            try:
                return inner(*a, **kw)
            finally:
                self.times.append(time.perf_counter() - t0)

        driver.guarded_move = timed


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", default=DEFAULT_TASK, help=f"task whose world and moves to use (default {DEFAULT_TASK})")
    p.add_argument("--moves", type=int, default=300, help="guarded moves to time (default 300)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--target-ms", type=float, default=5.0, help="pass when the median link cost is below (ms)")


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
    while len(moves) < args.moves:
        moves += sub.actions.candidates(belief, rng, min(50, args.moves - len(moves)))
    with ProbeServer(driver, heartbeat_s=0.5, watchdog_s=5.0).start() as server:
        timed = _Timed(driver)
        client = RemoteBackend(f"{server.address[0]}:{server.address[1]}", task.probe, task.workspace)
        rtt = []
        try:
            for m in moves[: args.moves]:
                t0 = time.perf_counter()
                client.execute(m)
                rtt.append(time.perf_counter() - t0)
        finally:
            client.close()
    rtt_a = np.array(rtt)
    own = np.array(timed.times[: len(rtt)])
    cost = (rtt_a - own) * 1000
    med = float(np.median(cost))
    print(f"link benchmark: {len(rtt)} guarded moves of {task.name} over loopback TCP (sim driver, one process)")
    print(f"  round trip      median {np.median(rtt_a) * 1000:.3f} ms")
    print(f"  driver's time   median {np.median(own) * 1000:.3f} ms")
    print(
        f"  link cost       median {med:.3f} ms, p90 {np.percentile(cost, 90):.3f} ms, max {cost.max():.3f} ms "
        f"(round trip minus the driver's own time per move)"
    )
    try:
        load = os.getloadavg()
        print(f"  machine load    {load[0]:.1f} (1 min average, {os.cpu_count()} cores): timings grow with it")
    except OSError:
        pass
    ok = med < args.target_ms
    print(f"  target < {args.target_ms:g} ms: {'met' if ok else 'NOT met'}")
    return 0 if ok else 1


BENCHMARK = Benchmark(
    "link", "robot link: round trip of a guarded move over loopback minus the driver's time", _add_arguments, _run
)
