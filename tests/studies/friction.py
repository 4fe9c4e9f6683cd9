"""Friction learnt from the runs, and the filter when the task's friction is wrong: the physics
probe (tasks/physics/*.yaml, whose filter assumes mu = 0.3) run with the probe's true friction set
to each of ``--mu`` (default 0.15, 0.3, 0.6: 0.5x, 1x and 2x the assumed mu), the same seeds for
each; then

* ``actsense calibrate`` on each true mu's run logs, not told mu: the mu it estimates and its
  95 % profile-likelihood interval (and sigma_p, sigma_n with theirs), beside the true mu;
* per true mu and per task: runs, localized, within the tolerance, beyond twice it, worst error
  and mean actions of the filter that assumes mu = 0.3 (cost-model clock: a seed gives the same
  run anywhere).

    python tests/studies/friction.py --seeds 0:4 --json friction.json
    python tests/studies/friction.py --report friction.json.partial.jsonl   # tables of the runs so far

The run logs go to ``--logs`` (default /tmp/actsense_friction_logs), one per (mu, task, seed).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
sys.path[:0] = [str(HERE), str(HERE.parent)]

from trials import digest  # noqa: E402

PHYSICS = sorted(str(p) for p in (ROOT / "tasks" / "physics").glob("*.yaml"))
ASSUMED = 0.3  # the mu every tasks/physics filter assumes (its particle_filter's friction)

_TASKS: dict = {}


def run_logged(job: tuple) -> dict:
    """(task path, true mu, seed, log path) -> the run's digest row, its log written."""
    path, mu, seed, log = job
    from actsense.engine.build.loader import load_task
    from actsense.engine.run.compose import make_run

    key = (path, mu)
    if key not in _TASKS:
        _TASKS[key] = load_task(path, [f"backend.physics.friction={mu}"])[0]
    task = _TASKS[key]
    t0 = time.perf_counter()
    res = make_run(task, seed, log_path=log).run().to_dict()
    out = {k: res[k] for k in ("localized", "target_error_m", "actions", "contacts", "time", "reason", "path")}
    out.update(
        seed=seed,
        task=task.name,
        mu=mu,
        log=str(log),
        tolerance=task.spec.tolerance.radius,
        wall_s=time.perf_counter() - t0,
    )
    return out


def calibrate_per_mu(runs: list[dict]) -> dict:
    """true mu -> calibrate's estimates from that mu's logs (not told mu)."""
    from actsense.engine.tools.calibrate import calibrate

    out = {}
    for mu in sorted({r["mu"] for r in runs}):
        logs = [r["log"] for r in runs if r["mu"] == mu]
        cal = calibrate(logs)
        out[mu] = {
            "logs": len(logs),
            "contacts": cal["contacts"],
            "friction_estimate": cal["friction_estimate"],
            "sigma_p_estimate": cal["sigma_p_estimate"],
            "sigma_n_estimate": cal["sigma_n_estimate"],
        }
    return out


def print_tables(runs: list[dict], cal: dict | None) -> None:
    print(f"the filter assumes mu = {ASSUMED:g} (tasks/physics); true mu of the probe per row")
    print(
        f"{'true mu':>7s} {'x':>4s} {'task':32s} {'runs':>4s} {'loc':>4s} {'within':>6s} {'>2x':>3s} "
        f"{'worst mm':>8s} {'actions':>7s}"
    )
    for mu in sorted({r["mu"] for r in runs}):
        rs = [r for r in runs if r["mu"] == mu]
        for name in sorted({r["task"] for r in rs}) + ["ALL"]:
            sel = rs if name == "ALL" else [r for r in rs if r["task"] == name]
            d = digest(sel)
            worst = "-" if d["err_max_mm"] is None else f"{d['err_max_mm']:.2f}"
            print(
                f"{mu:>7g} {mu / ASSUMED:>4.2g} {name:32s} {d['trials']:>4d} {d['localized']:>4d} "
                f"{d['within_tol']:>6d} {d['beyond_2x']:>3d} {worst:>8s} {d['actions_mean']:>7.1f}"
            )
            if name == "ALL" and d["wrong"]:
                wrong = [(r["task"], r["seed"], round(1000 * r["target_error_m"], 2)) for r in sel if r["localized"]]
                wrong = [w for w in wrong if w[2] > 1000 * sel[0]["tolerance"]]
                print(f"{'':13s}localized beyond the tolerance (task, seed, mm): {wrong}")
    if not cal:
        return
    print()
    print(
        f"{'true mu':>7s} {'logs':>4s} {'contacts':>8s}  calibrate's mu (95 % interval)      sigma_p mm        sigma_n"
    )
    for mu, c in cal.items():
        f, sp, sn = c["friction_estimate"], c["sigma_p_estimate"], c["sigma_n_estimate"]
        print(f"{float(mu):>7g} {c['logs']:>4d} {c['contacts']:>8d}  {f['text']:34s} {_iv(sp, 1000):17s} {_iv(sn, 1)}")


def _iv(e: dict, scale: float) -> str:
    lo, hi = e["interval"]
    hi_s = "-" if hi is None else f"{hi * scale:.3g}"
    return f"{e['value'] * scale:.3g} [{lo * scale:.3g}, {hi_s}]"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0:4", help="A:B, half-open")
    ap.add_argument("--mu", type=float, nargs="+", default=[0.15, 0.3, 0.6], help="the probe's true friction")
    ap.add_argument("--only", nargs="*", default=None, help="task file name parts to keep")
    ap.add_argument("--logs", default="/tmp/actsense_friction_logs")
    ap.add_argument("--json", default=None)
    ap.add_argument("--workers", type=int, default=1, help="processes (the machine is shared: 1)")
    ap.add_argument("--report", default=None, help="print the tables of a (partial) JSONL of runs and stop")
    a = ap.parse_args(argv)
    if a.report:
        runs = [json.loads(line) for line in open(a.report) if line.strip()]
        print_tables(runs, calibrate_per_mu(runs))
        return 0
    lo, hi = map(int, a.seeds.split(":"))
    tasks = [p for p in PHYSICS if not a.only or any(o in p for o in a.only)]
    logs = Path(a.logs)
    logs.mkdir(parents=True, exist_ok=True)
    jobs = [
        (p, mu, seed, str(logs / f"mu{mu:g}-{Path(p).stem}-seed{seed}.jsonl"))
        for seed in range(lo, hi)  # seed-major: a study cut short still spans every task and mu
        for mu in a.mu
        for p in tasks
    ]
    t0 = time.perf_counter()
    runs = []
    partial = open(a.json + ".partial.jsonl", "w") if a.json else None
    with ProcessPoolExecutor(a.workers) as pool:
        for r in pool.map(run_logged, jobs, chunksize=1):
            runs.append(r)
            if partial:
                partial.write(json.dumps(r, default=float) + "\n")
                partial.flush()
    cal = calibrate_per_mu(runs)
    print_tables(runs, cal)
    print(f"wall {time.perf_counter() - t0:.0f} s")
    if a.json:
        Path(a.json).write_text(json.dumps({"runs": runs, "calibrate": cal}, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
