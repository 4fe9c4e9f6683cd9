"""Seeded trials of a task graph on both cores, each run on a freshly loaded task (so no run can
see another's state), summarised per task: success, calibration, target error, time.

    python tests/studies/trials.py TASK.yaml --seeds 0:20 [--set PATH=VALUE ...] [--json OUT]

Used by the studies of issue 11 (sweeps on new parts, the stop rule's calibration, Table 3).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from actsense.engine.run.clock import SimClock


_TASKS: dict = {}


def ProcessTimeClock(compute_slowdown: float = 1.0):
    """SimClock charging compute in this process's CPU time (``time.process_time``), so other
    processes on the two cores do not inflate it the way they inflate wall time."""
    return SimClock(compute_slowdown, timer=time.process_time)


def run_one(job: tuple) -> dict:
    """(task path, overrides, seed, compute_slowdown) -> the run's result digest. A task is
    loaded once per process: runs own their state (make_run), so they cannot see each other."""
    path, overrides, seed, slowdown = job[:4]
    clock_kind = job[4] if len(job) > 4 else "default"
    measured = clock_kind in ("cpu", "wall")
    from actsense.engine.build.loader import load_task
    from actsense.engine.run.compose import make_run

    key = (path, tuple(overrides))
    if key not in _TASKS:
        _TASKS[key] = load_task(path, overrides)[0]
        if measured and not _TASKS.get("warm"):  # compile the numba kernels before any measured run
            make_run(_TASKS[key], 10**6 + seed, clock=ProcessTimeClock()).run()
            _TASKS["warm"] = True
    task = _TASKS[key]
    t0 = time.perf_counter()
    records = []
    clock = {"cpu": ProcessTimeClock, "wall": SimClock}.get(clock_kind)
    clock = clock(slowdown) if clock else None
    run = make_run(task, seed, compute_slowdown=slowdown, clock=clock, on_action=lambda r, rec: records.append(rec))
    res = run.run().to_dict()
    tol = task.spec.tolerance
    out = {
        k: res[k]
        for k in (
            "localized",
            "final_state",
            "target_error_m",
            "mass_within",
            "actions",
            "contacts",
            "time",
            "recoveries",
            "reason",
            "path",
        )
    }
    out.update(
        seed=seed,
        task=task.name,
        file=str(path),
        tolerance=tol.radius,
        at_least=tol.at_least,
        wall_s=time.perf_counter() - t0,
        ess_final=float(run.belief.ess()),
        n_final=int(run.belief.n),
    )
    return out


def run_many(
    path: str, seeds: list[int], overrides: list[str] | None = None, slowdown: float = 1.0, workers: int = 2
) -> list[dict]:
    jobs = [(str(path), list(overrides or []), s, slowdown) for s in seeds]
    with ProcessPoolExecutor(workers) as pool:
        return list(pool.map(run_one, jobs))


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a share k / n."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return float(c - h), float(c + h)


def digest(runs: list[dict]) -> dict:
    ok = [r for r in runs if r["localized"]]
    tol = runs[0]["tolerance"] if runs else 0.005
    within = [r for r in ok if r["target_error_m"] is not None and r["target_error_m"] <= tol]
    errs = [r["target_error_m"] for r in ok if r["target_error_m"] is not None]
    tt = np.array([r["time"]["total_s"] for r in runs])
    return {
        "trials": len(runs),
        "localized": len(ok),
        "within_tol": len(within),
        "calibration": len(within) / len(ok) if ok else None,
        "calibration_ci": wilson(len(within), len(ok)),
        "beyond_2x": sum(e > 2 * tol for e in errs),
        "err_max_mm": 1000 * max(errs) if errs else None,
        "err_mean_mm": 1000 * float(np.mean(errs)) if errs else None,
        "time_mean_s": float(tt.mean()),
        "time_ci_s": 1.96 * float(tt.std(ddof=1) / np.sqrt(len(tt))) if len(tt) > 1 else 0.0,
        "actions_mean": float(np.mean([r["actions"] for r in runs])),
        "failed": [(r["seed"], r["reason"]) for r in runs if not r["localized"]],
        "wrong": [(r["seed"], round(1000 * r["target_error_m"], 2)) for r in ok if r["target_error_m"] > tol],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("task")
    ap.add_argument("--seeds", default="0:20", help="A:B (half-open) or a comma list")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--slowdown", type=float, default=1.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    if ":" in a.seeds:
        lo, hi = map(int, a.seeds.split(":"))
        seeds = list(range(lo, hi))
    else:
        seeds = [int(s) for s in a.seeds.split(",")]
    t0 = time.perf_counter()
    runs = run_many(a.task, seeds, a.set, a.slowdown, a.workers)
    d = digest(runs)
    print(json.dumps({k: v for k, v in d.items()}, default=float))
    print(f"wall {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    if a.json:
        Path(a.json).write_text(json.dumps({"task": a.task, "set": a.set, "runs": runs, "digest": d}, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
