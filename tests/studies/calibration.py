"""The stop rule's calibration: over every bundled task graph and the procedural parts (in the
fig8 graph), the share of localized runs whose true target error is within the tolerance,
against the stop rule's ``at_least``; per part and overall, with 95 % Wilson intervals.

    python tests/studies/calibration.py --seeds 100:116 --json calibration.json [--only NAME ...]
    python tests/studies/calibration.py --report calibration.json.partial.jsonl

Compute is charged by the cost-model clock (the default of simulated runs: a seed gives the
same run on any machine and under any load); ``--clock cpu`` charges process CPU time instead
(``trials.ProcessTimeClock``, after a warm-up run per task and process).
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

from procedural_parts import TARGETS, write_parts  # noqa: E402
from trials import digest, run_one  # noqa: E402

BUNDLED = sorted(str(p) for d in ("table2", "fig8", "table3") for p in (ROOT / "tasks" / d).glob("*.yaml"))
FIG8 = str(ROOT / "tasks" / "fig8" / "v_block_decoupled.yaml")


def configs(parts_dir: Path) -> dict[str, tuple[str, list[str]]]:
    out = {Path(p).parent.name + "/" + Path(p).stem: (p, []) for p in BUNDLED}
    for name, path in write_parts(parts_dir).items():
        out["fig8/" + name] = (FIG8, [f"object.mesh={path}", f"object.target={TARGETS[name]}"])
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="100:116")
    ap.add_argument("--only", nargs="*", default=None)
    ap.add_argument("--set", action="append", default=[], help="extra overrides for every task")
    ap.add_argument("--json", default=None)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument(
        "--clock",
        choices=["model", "cpu"],
        default="model",
        help="model: the cost-model clock (deterministic, the default); cpu: compute charged in process CPU time",
    )
    ap.add_argument("--report", default=None, help="print the table of a (partial) JSONL of runs and stop")
    a = ap.parse_args(argv)
    if a.report:
        runs = [json.loads(line) for line in open(a.report) if line.strip()]
        names = list(dict.fromkeys(r["config"] for r in runs))
        print_table({n: digest([r for r in runs if r["config"] == n]) for n in names}, digest(runs), runs)
        return 0
    lo, hi = map(int, a.seeds.split(":"))
    cfg = configs(Path("/tmp/actsense_calibration_parts"))
    if a.only:
        cfg = {k: v for k, v in cfg.items() if any(o in k for o in a.only)}
    jobs, names = [], []
    for seed in range(lo, hi):  # seed-major: a study cut short still spans every part
        for name, (path, sets) in cfg.items():
            jobs.append((path, sets + a.set, seed, 1.0, a.clock))
            names.append(name)
    t0 = time.perf_counter()
    runs = []
    partial = open(a.json + ".partial.jsonl", "w") if a.json else None
    with ProcessPoolExecutor(a.workers) as pool:
        for n, r in zip(names, pool.map(run_one, jobs, chunksize=1)):
            r["config"] = n
            runs.append(r)
            if partial:
                partial.write(json.dumps(r, default=float) + "\n")
                partial.flush()
    cfg = {n: v for n, v in cfg.items() if any(r["config"] == n for r in runs)}
    table = {n: digest([r for r in runs if r["config"] == n]) for n in cfg}
    allr = digest(runs)
    print_table(table, allr, runs)
    print(f"wall {time.perf_counter() - t0:.0f} s")
    if a.json:
        Path(a.json).write_text(json.dumps({"runs": runs, "table": table, "all": allr}, default=float))
    return 0


def print_table(table: dict, allr: dict, runs: list) -> None:
    """One row per part / task and one for all runs."""
    print(
        f"{'part / task':34s} {'loc':>7s} {'within':>6s} {'calib':>6s} {'95% CI':>13s} {'>2x':>3s} {'max mm':>7s} "
        f"{'t mean s':>8s}"
    )
    for n, d in list(table.items()) + [("ALL", allr)]:
        ci = d["calibration_ci"]
        cal = "-" if d["calibration"] is None else f"{d['calibration']:.3f}"
        mx = "-" if d["err_max_mm"] is None else f"{d['err_max_mm']:.2f}"
        print(
            f"{n:34s} {d['localized']:>3d}/{d['trials']:<3d} {d['within_tol']:>6d} {cal:>6s} "
            f"[{ci[0]:.3f},{ci[1]:.3f}] {d['beyond_2x']:>3d} {mx:>7s} {d['time_mean_s']:>8.1f}"
        )
    print(f"at_least of the stop rule: {sorted({r['at_least'] for r in runs})}")


if __name__ == "__main__":
    sys.exit(main())
