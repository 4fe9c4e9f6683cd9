"""`actsense benchmark bench-scaling`: the same bench serially in this process and in parallel
on a Dask LocalCluster, side by side on the same seeds: wall times, the speed-up, and whether
every trial gave the same result both ways."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from actsense.engine.tools.benchmarks.base import Benchmark, add_json_arguments, bundled, positive_int, wants_json
from actsense.engine.experiments.results import identity


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("tasks", nargs="*", default=None, help="task files (default tasks/table2/*.yaml)")
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=None, help="parallel workers (default: one per core)")
    p.add_argument("--compute-slowdown", default=None)
    p.add_argument("--grid", action="append", default=[])
    p.add_argument("--set", action="append", default=[])
    p.add_argument("--log-dir", default="runs/bench-scaling")
    p.add_argument("--results", metavar="FILE", help="also write the parallel bench's rows here (.parquet or .csv)")
    p.add_argument(
        "--repeat",
        type=positive_int,
        default=1,
        help="serial and parallel benches this many times each, alternating (the machine's speed drifts "
        "between minutes: the mean speed-up over pairs, with its 95%% interval)",
    )
    add_json_arguments(p)


def _timed(trials, **where) -> tuple[float, list[dict], str]:
    from actsense.engine.experiments import executor

    rows: list[dict] = []
    t0 = time.perf_counter()
    ran = executor.run(trials, rows.append, **where)
    return time.perf_counter() - t0, rows, ran


def compare(serial: list[dict], parallel: list[dict]) -> list[str]:
    """Differences between two benches of the same trials, one line per differing trial."""
    by_key = {(r["file"], r["settings"], r["seed"]): identity(r) for r in serial}
    out = []
    for r in parallel:
        k = (r["file"], r["settings"], r["seed"])
        a, b = by_key.get(k), identity(r)
        if a is None:
            out.append(f"{r['task']} seed {r['seed']}: only in the parallel bench")
        elif a != b:
            fields = sorted(f for f in set(a) | set(b) if a.get(f) != b.get(f))
            out.append(f"{r['task']} seed {r['seed']}: differs in {', '.join(fields)}")
    missing = set(by_key) - {(r["file"], r["settings"], r["seed"]) for r in parallel}
    out += [f"{Path(k[0]).stem} seed {k[2]}: only in the serial bench" for k in sorted(missing)]
    return out


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from actsense.engine.experiments.plan import plan
    from actsense.engine.experiments.executor import default_workers

    if not args.tasks:
        args.tasks = sorted(str(p) for p in Path(bundled("tasks/table2")).glob("*.yaml"))
    workers = args.workers or default_workers()
    args.log_dir = str(Path(args.log_dir) / "serial")
    trials = plan(args)
    par_dir = str(Path(args.log_dir).parent.resolve() / "parallel")
    load0 = os.getloadavg()
    print(
        f"{len(trials)} trials ({len(args.tasks)} tasks x {args.seeds} seeds); load average before: "
        f"{load0[0]:.2f} (1 min) on {os.cpu_count()} cores",
        file=sys.stderr,
        flush=True,
    )
    pairs = []
    for _ in range(max(1, args.repeat)):
        t_serial, serial, _ = _timed(trials, workers=1)
        print(f"serial: {t_serial:.1f} s", file=sys.stderr, flush=True)
        par_trials = [replace(t, log_dir=par_dir) for t in trials]
        t_par, parallel, where = _timed(par_trials, workers=workers)
        print(f"parallel: {t_par:.1f} s ({t_serial / t_par:.2f}x)", file=sys.stderr, flush=True)
        diffs = compare(serial, parallel)
        pairs.append(
            {
                "serial_s": t_serial,
                "parallel_s": t_par,
                "speedup": t_serial / t_par,
                "sum_trial_wall_serial_s": sum(r.get("wall_s") or 0.0 for r in serial),
                "sum_trial_wall_parallel_s": sum(r.get("wall_s") or 0.0 for r in parallel),
                "identical": not diffs,
                "differences": diffs,
                "trial_errors": sum(bool(r.get("error")) for r in serial + parallel),
            }
        )
    load2 = os.getloadavg()
    if args.results:
        from actsense.engine.experiments.results import write_results

        order = {t.key: t.index for t in par_trials}
        write_results(args.results, sorted(parallel, key=lambda r: order.get((r["file"], r["settings"], r["seed"]), 0)))
    from actsense.engine.experiments.stats import mean_ci

    speedups = [p["speedup"] for p in pairs]
    mean, half = mean_ci(speedups)
    lo, hi = (None, None) if half is None else (mean - half, mean + half)
    diffs = [d for p in pairs for d in p["differences"]]
    errors = sum(p["trial_errors"] for p in pairs)
    out = {
        "trials": len(trials),
        "workers": workers,
        "ran_on": where,
        "repeat": len(pairs),
        "serial_s": float(np.mean([p["serial_s"] for p in pairs])),  # means over the pairs
        "parallel_s": float(np.mean([p["parallel_s"] for p in pairs])),
        "speedup": mean,
        "speedup_ci95": [lo, hi],
        "speedups": speedups,
        "pairs": pairs,
        "identical": not diffs,
        "differences": diffs,
        "trial_errors": errors,
        "load_average_1min": {"before": load0[0], "after": load2[0]},
    }
    if wants_json(args):
        print(json.dumps(out, indent=2))
    else:
        print(f"trials          {len(trials)}")
        for k, p in enumerate(pairs, 1):
            tag = f" #{k}" if len(pairs) > 1 else ""
            print(f"serial{tag:<9} {p['serial_s']:8.1f} s (in process)")
            print(f"parallel{tag:<7} {p['parallel_s']:8.1f} s ({where}, cluster start-up included)")
        if len(pairs) > 1:
            print(
                f"speed-up        {mean:8.2f} x (95 % CI {lo:.2f}-{hi:.2f}; each: {', '.join(f'{v:.2f}' for v in speedups)})"
            )
        else:
            print(f"speed-up        {mean:8.2f} x")
        n_same = sum(len(trials) - len(p["differences"]) for p in pairs)
        print(f"identical       {n_same}/{len(trials) * len(pairs)} trials" + ("" if not diffs else ":"))
        for d in diffs[:20]:
            print(f"  {d}")
        print(f"trial errors    {errors}")
        print(
            f"load average    {load0[0]:.2f} before, {load2[0]:.2f} after "
            f"({os.cpu_count()} cores; other processes share them)"
        )
    return 0 if not diffs and not errors else 1


BENCHMARK = Benchmark(
    "bench-scaling",
    "a bench serially and on a Dask LocalCluster, side by side: speed-up, identical trials",
    _arguments,
    run,
)
