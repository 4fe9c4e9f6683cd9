"""`actsense benchmark validate`: how long `actsense validate FILE` takes, as a user runs it.

Each sample is a fresh process (`python -m actsense.engine.cli.main validate FILE`), so interpreter
start-up and imports count, as they do for an editor or a pre-commit hook. The first run fills
the mesh-facts cache (engine/build/mesh_facts.py) and is reported apart ("cold"); the median is over
the runs after it. `--cold` measures every run with an empty cache instead. The CPU seconds
(user + system) of each child are shown too: on a shared machine they vary less than the wall
clock.
"""

from __future__ import annotations

import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time

from actsense.engine.tools.benchmarks.base import bundled, Benchmark, add_json_arguments, wants_json

DEFAULT_TASK = "tasks/table2/v_block.yaml"


def _add_arguments(p) -> None:
    p.add_argument("files", nargs="*", default=[bundled(DEFAULT_TASK)], help=f"task files (default {DEFAULT_TASK})")
    p.add_argument("--runs", type=int, default=15, help="timed runs per file after the first (default 15)")
    p.add_argument("--cold", action="store_true", help="an empty mesh-facts cache for every run")
    add_json_arguments(p)


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _once(path: str, cache: str) -> tuple[float, int, float]:
    """(wall s, exit status, CPU s of the child) of one fresh `actsense validate` process."""
    env = {**os.environ, "ACTSENSE_CACHE_DIR": cache}
    c0, t0 = _cpu(), time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "actsense.engine.cli.main", "validate", path], env=env, capture_output=True, text=True
    )
    return time.perf_counter() - t0, proc.returncode, _cpu() - c0


def _measure(path: str, runs: int, cold: bool) -> dict:
    with tempfile.TemporaryDirectory(prefix="actsense-bench-validate-") as cache:
        first, code, _ = _once(path, cache)
        samples = [_once(path, tempfile.mkdtemp(dir=cache) if cold else cache) for _ in range(runs)]
    times = [s[0] for s in samples]
    return {
        "file": path,
        "exit": code,
        "first_s": first,
        "runs": runs,
        "median_s": statistics.median(times),
        "min_s": min(times),
        "max_s": max(times),
        "median_cpu_s": statistics.median(s[2] for s in samples),
        "cold": cold,
    }


def _run(args) -> int:
    baseline = statistics.median([_time([sys.executable, "-c", "pass"]) for _ in range(5)])
    rows = [_measure(p, max(1, args.runs), args.cold) for p in args.files]
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    if wants_json(args):
        print(json.dumps({"files": rows, "python_startup_s": baseline, "load_average": load}, indent=2))
        return 0
    print(
        f"{'file':40s} {'exit':>4s} {'first s':>8s} {'median s':>9s} {'min s':>7s} {'max s':>7s} "
        f"{'median cpu s':>12s}  runs"
    )
    for r in rows:
        print(
            f"{r['file']:40s} {r['exit']:4d} {r['first_s']:8.3f} {r['median_s']:9.3f} {r['min_s']:7.3f} "
            f"{r['max_s']:7.3f} {r['median_cpu_s']:12.3f}  {r['runs']}{' (cold cache each)' if r['cold'] else ''}"
        )
    print(
        f"note: each run is a fresh process; bare `python -c pass` takes {baseline:.3f} s here; "
        f"load average {load:.1f} on {os.cpu_count()} cores"
    )
    return 0


def _time(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, capture_output=True)
    return time.perf_counter() - t0


BENCHMARK = Benchmark("validate", "seconds per `actsense validate FILE` (fresh process; median)", _add_arguments, _run)
