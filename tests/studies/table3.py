"""Table 3 with confidence: the three selectors of tasks/table3 on the same seeds, at several
compute slowdowns, in one command on both cores; mean total time with 95 % t intervals.

    python tests/studies/table3.py --seeds 0:100 --slowdowns 1,3,9 [--json OUT]

By default compute is charged by the session's default clock, the cost-model clock
(deterministic: the same figures on any machine and under any load); ``--clock cpu`` charges
process CPU time instead (``trials.ProcessTimeClock``, after one warm-up run per task and process),
``--clock wall`` the wall time the engine spent computing (``SimClock``, as ``actsense run --clock
wall``; after the same warm-up). Act-reason's rows are followed by its paired difference from the
others on the same seeds (mean and 95 % t interval).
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
sys.path[:0] = [str(HERE)]

from trials import run_one  # noqa: E402

from actsense.engine.experiments.stats import mean_ci  # noqa: E402


def mean_interval(values):
    m, h = mean_ci(values)
    h = h or 0.0
    return m, m - h, m + h


SELECTORS = {"act-reason": "v_block_act_reason.yaml", "H-min": "v_block_entropy.yaml", "random": "v_block_random.yaml"}
PAPER = {"act-reason": 40.1, "H-min": 61.0, "random": 54.0}  # Table 3, mean total time (s)


def paired_differences(runs, keys, slowdowns, chosen) -> list[dict]:
    """Act-reason's total time minus each other selector's on the same seeds, per slowdown:
    the mean, its 95 % t half-width and the mean relative to the other's mean (printed too)."""
    paired = []
    if "act-reason" not in chosen:
        return paired
    for k in slowdowns:
        by = {n: {r["seed"]: r["time"]["total_s"] for r, kk in zip(runs, keys) if kk == (k, n)} for n in chosen}
        for other in (n for n in chosen if n != "act-reason"):
            d = [by["act-reason"][s] - by[other][s] for s in by["act-reason"] if s in by[other]]
            m, h = mean_ci(d)
            rel = m / mean_interval(list(by[other].values()))[0]
            paired.append({"slowdown": k, "minus": other, "n": len(d), "mean_s": m, "ci95_half_s": h, "relative": rel})
            print(f"{k:>8g} act-reason - {other:<8s} {m:+7.2f} +/- {h or 0:.2f} s ({rel:+.1%}) over {len(d)} seeds")
    return paired


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0:100")
    ap.add_argument("--slowdowns", default="1,3,9")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", default=None)
    ap.add_argument("--selectors", default=",".join(SELECTORS), help="comma list of " + ", ".join(SELECTORS))
    ap.add_argument(
        "--clock",
        choices=["cpu", "wall", "default"],
        default="default",
        help="default: the session's default clock (the cost-model clock); cpu: compute charged in "
        "process CPU time, wall: in wall time, each after a warm-up run per process",
    )
    a = ap.parse_args(argv)
    lo, hi = map(int, a.seeds.split(":"))
    slowdowns = [float(x) for x in a.slowdowns.split(",")]
    unknown = [n for n in a.selectors.split(",") if n not in SELECTORS]
    if unknown:
        ap.error(f"--selectors: unknown {', '.join(unknown)} (known: {', '.join(SELECTORS)})")
    chosen = {n: SELECTORS[n] for n in a.selectors.split(",")}
    jobs, keys = [], []
    for seed in range(lo, hi):  # interleaved: every selector sees the same machine state
        for k in slowdowns:
            for name, f in chosen.items():
                jobs.append((str(ROOT / "tasks" / "table3" / f), [], seed, k, a.clock))
                keys.append((k, name))
    t0 = time.perf_counter()
    runs = []
    partial = open(a.json + ".partial.jsonl", "w") if a.json else None
    with ProcessPoolExecutor(a.workers) as pool:
        for (k, n), r in zip(keys, pool.map(run_one, jobs, chunksize=1)):
            runs.append(r)
            if partial:
                partial.write(json.dumps(dict(r, slowdown=k, selector=n), default=float) + "\n")
                partial.flush()
    rows = []
    print(
        f"{'slowdown':>8s} {'selector':>10s} {'n':>4s} {'loc':>4s} {'total s (95% CI)':>22s} {'compute s':>9s} "
        f"{'exec s':>7s} {'actions':>7s} {'paper s':>7s}"
    )
    for k in slowdowns:
        for name in chosen:
            rs = [r for r, kk in zip(runs, keys) if kk == (k, name)]
            m, lo_, hi_ = mean_interval([r["time"]["total_s"] for r in rs])
            c = mean_interval([r["time"]["compute_s"] for r in rs])[0]
            e = mean_interval([r["time"]["execution_s"] for r in rs])[0]
            n_act = mean_interval([r["actions"] for r in rs])[0]
            loc = sum(r["localized"] for r in rs)
            rows.append(
                {
                    "slowdown": k,
                    "selector": name,
                    "n": len(rs),
                    "localized": loc,
                    "total_mean_s": m,
                    "total_ci95_s": [lo_, hi_],
                    "compute_mean_s": c,
                    "execution_mean_s": e,
                    "actions_mean": n_act,
                }
            )
            print(
                f"{k:>8g} {name:>10s} {len(rs):>4d} {loc:>4d} {m:>8.1f} [{lo_:>5.1f}, {hi_:>5.1f}] {c:>9.1f} {e:>7.1f} "
                f"{n_act:>7.1f} {PAPER[name] if k == 1 else '':>7}"
            )
    paired = paired_differences(runs, keys, slowdowns, chosen)
    print(f"wall {time.perf_counter() - t0:.0f} s, {len(runs)} runs")
    if a.json:
        Path(a.json).write_text(
            json.dumps(
                {
                    "rows": rows,
                    "paired": paired,
                    "runs": [dict(r, slowdown=k, selector=n) for r, (k, n) in zip(runs, keys)],
                },
                default=float,
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
