"""`actsense benchmark clock`: fit the cost-model clock's coefficients on this machine.

Runs bundled tasks under a ``RecordingClock`` (wall-timed computing blocks, cut into segments
at the primitives' ``charge`` calls, each with the work charged there), then fits seconds per
unit of each kind of work by non-negative least squares over the segments (wall time = sum_k
c_k units_k). Prints the
coefficients as a Python literal for ``engine/run/clock.py``'s ``COEFFICIENTS`` and the fit's error
against the measured wall time: per block (blocks of at least 10 ms) and per run (total compute
time, modelled vs measured), both on the fitted runs and on held-out seeds.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from actsense.engine.tools.benchmarks.base import CHECKOUT, Benchmark, add_json_arguments, wants_json

ROOT = CHECKOUT
#: (task file, overrides): the bundled tasks (grid kernels where `geometry: auto` picks them) and
#: two on the exact kernel, so every kind of counted work is in the fit
DEFAULT_TASKS = [
    ("tasks/fig8/v_block_decoupled.yaml", []),
    ("tasks/table2/v_block.yaml", []),
    ("tasks/table2/feature_part.yaml", []),
    ("tasks/table3/v_block_entropy.yaml", []),
    ("tasks/table3/v_block_act_reason.yaml", []),
    ("tasks/table2/v_block.yaml", ["subtasks.S.geometry=exact"]),
    ("tasks/table3/v_block_act_reason.yaml", ["subtasks.S.geometry=exact"]),
]


def record_runs(tasks: list[tuple[str, list[str]]], seeds: list[int], timer: str = "wall", progress=None) -> list[dict]:
    """One run per (task, seed) under a RecordingClock -> [{"task", "seed", "blocks"}], each
    block (seconds by ``timer``: "wall" or "cpu", {kind: units})."""
    from actsense.engine.run.clock import RecordingClock
    from actsense.engine.build.loader import load_task
    from actsense.engine.run.compose import make_run

    out = []
    for path, overrides in tasks:
        task, _ = load_task(path, overrides)
        name = task.name + ("[" + ",".join(o.rsplit(".", 1)[-1] for o in overrides) + "]" if overrides else "")
        for seed in seeds:
            clock = RecordingClock()
            make_run(task, seed, clock=clock).run()
            cpu = [(c, w) for c, (_, w) in zip(clock.cpu_blocks, clock.blocks)]
            seg_wall = [(t, w) for t, _, w, _ in clock.segments]
            seg_cpu = [(c, w) for _, c, w, _ in clock.segments]
            out.append(
                {
                    "task": name,
                    "seed": seed,
                    "blocks": clock.blocks if timer == "wall" else cpu,
                    "segments": seg_wall if timer == "wall" else seg_cpu,
                    "other": cpu if timer == "wall" else clock.blocks,
                }
            )
            if progress is not None:
                progress(f"  {task.name} seed {seed}: {len(clock.blocks)} blocks, {clock.compute_s:.2f} s computing")
    return out


def _matrix(runs: list[dict], kinds: list[str], key: str = "blocks") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rows, times, run_of = [], [], []
    for i, r in enumerate(runs):
        for dt, work in r[key]:
            rows.append([work.get(k, 0.0) for k in kinds])
            times.append(dt)
            run_of.append(i)
    return np.array(rows, dtype=float).reshape(-1, len(kinds)), np.array(times), np.array(run_of)


def fit(runs: list[dict], fixed: dict[str, float] | None = None) -> dict[str, float]:
    """Non-negative least squares: seconds per unit of each kind charged in ``runs``, over the
    blocks' segments (a primitive's work up to its charge: ``RecordingClock``).

    fixed : kind -> seconds per unit held as given (their modelled time is taken off the
    measured one first); only the other kinds are fitted. The result holds both."""
    from scipy.optimize import nnls

    fixed = dict(fixed or {})
    key = "segments" if all("segments" in r for r in runs) else "blocks"
    kinds = sorted({k for r in runs for _, w in r[key] for k in w} - set(fixed))
    held = sorted(fixed)
    a, y, _ = _matrix(runs, kinds + held, key)
    if held:
        y = y - a[:, len(kinds) :] @ np.array([fixed[k] for k in held])
        a = a[:, : len(kinds)]
    out = dict(fixed)
    if kinds:
        scale = np.maximum(a.max(axis=0), 1e-12)  # columns of very different magnitudes
        c, _ = nnls(a / scale, y)
        out.update({k: float(v / s) for k, v, s in zip(kinds, c, scale)})
    return dict(sorted(out.items()))


def errors(runs: list[dict], coefficients: dict[str, float]) -> dict:
    """Fit error against the measured wall time: per block and per run."""
    kinds = sorted(coefficients)
    a, y, run_of = _matrix(runs, kinds)
    model = a @ np.array([coefficients[k] for k in kinds]) if len(y) else np.zeros(0)
    big = y >= 0.01
    rel_block = np.abs(model[big] - y[big]) / y[big]
    per_run = []
    for i, r in enumerate(runs):
        m, t = float(model[run_of == i].sum()), float(y[run_of == i].sum())
        per_run.append(
            {
                "task": r["task"],
                "seed": r["seed"],
                "measured_s": t,
                "model_s": m,
                "rel_error": (m - t) / t if t > 0 else None,
            }
        )
    ss_res = float(np.sum((model - y) ** 2))
    ss_tot = float(np.sum((y - y.mean()) ** 2)) if len(y) else 0.0
    rel_runs = [abs(p["rel_error"]) for p in per_run if p["rel_error"] is not None]
    return {
        "blocks": int(len(y)),
        "blocks_10ms": int(big.sum()),
        "r2_blocks": 1.0 - ss_res / ss_tot if ss_tot > 0 else None,
        "block_rel_error_median": float(np.median(rel_block)) if rel_block.size else None,
        "block_rel_error_p90": float(np.quantile(rel_block, 0.9)) if rel_block.size else None,
        "run_rel_error_median": float(np.median(rel_runs)) if rel_runs else None,
        "run_rel_error_max": float(np.max(rel_runs)) if rel_runs else None,
        "total_measured_s": float(y.sum()),
        "total_model_s": float(model.sum()),
        "runs": per_run,
    }


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--tasks", nargs="+", default=None, help="task files (default: the bundled fig8, table2, table3 ones)"
    )
    p.add_argument("--seeds", type=int, default=2, help="fitted seeds per task (default 2)")
    p.add_argument("--holdout", type=int, default=1, help="further seeds per task to check the fit on (default 1)")
    p.add_argument(
        "--timer",
        choices=["wall", "cpu"],
        default="wall",
        help="fit against wall time (default) or the process's CPU time (steadier on a loaded machine)",
    )
    p.add_argument(
        "--new-kinds-only",
        action="store_true",
        help="hold the coefficients engine/run/clock.py already has and fit only kinds of work it lacks "
        "(a new primitive's), so the figures measured on the current table stay comparable",
    )
    add_json_arguments(p)


def _run(args) -> int:
    import sys

    tasks = [(t, []) for t in args.tasks] if args.tasks else [(str(ROOT / t), o) for t, o in DEFAULT_TASKS]
    say = (lambda s: print(s, file=sys.stderr, flush=True)) if not wants_json(args) else None
    train = record_runs(tasks, list(range(args.seeds)), args.timer, say)
    test = (
        record_runs(tasks, list(range(args.seeds, args.seeds + args.holdout)), args.timer, say) if args.holdout else []
    )
    if args.new_kinds_only:
        from actsense.engine.run.clock import COEFFICIENTS

        coef = fit(train, COEFFICIENTS)
    else:
        coef = fit(train)
    other = "cpu" if args.timer == "wall" else "wall"
    swap = lambda runs: [{**r, "blocks": r["other"]} for r in runs]  # noqa: E731
    result = {
        "timer": args.timer,
        "coefficients": coef,
        "fit": errors(train, coef),
        "holdout": errors(test, coef) if test else None,
        f"fit_vs_{other}": errors(swap(train), coef),
        f"holdout_vs_{other}": errors(swap(test), coef) if test else None,
    }
    for r in train + test:
        r.pop("other")
        r.pop("segments", None)
    if wants_json(args):
        print(json.dumps(result, indent=2, default=float))
        return 0
    print(
        "COEFFICIENTS = {  # seconds per unit; `actsense benchmark clock "
        f"--seeds {args.seeds} --holdout {args.holdout} --timer {args.timer}"
        f"{' --new-kinds-only' if args.new_kinds_only else ''}`"
    )
    for k, v in coef.items():
        print(f'    "{k}": {v:.3e},')
    print("}")
    for name in ("fit", "holdout", f"fit_vs_{other}", f"holdout_vs_{other}"):
        e = result[name]
        if e is None:
            continue
        timer = other if name.endswith(other) else args.timer
        print(
            f"{name.split('_vs_')[0]} ({timer} time): {e['blocks']} blocks ({e['blocks_10ms']} of >= 10 ms), R^2 {e['r2_blocks']:.3f}; "
            f"block error median {e['block_rel_error_median'] * 100:.0f} %, p90 {e['block_rel_error_p90'] * 100:.0f} %; "
            f"run compute error median {e['run_rel_error_median'] * 100:.0f} %, max {e['run_rel_error_max'] * 100:.0f} %; "
            f"total {e['total_model_s']:.2f} s modelled vs {e['total_measured_s']:.2f} s measured"
        )
        for r in e["runs"] if not name.endswith(other) else []:
            print(
                f"    {r['task']:40s} seed {r['seed']}: measured {r['measured_s']:7.2f} s, model {r['model_s']:7.2f} s"
            )
    return 0


BENCHMARK = Benchmark(
    "clock", "fit the cost-model clock's coefficients on this machine (and print its error)", _add_arguments, _run
)
