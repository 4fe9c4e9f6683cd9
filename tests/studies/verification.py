"""Verified localization, measured: the fig8 graph with and without its confirming touch
(tasks/fig8/v_block_decoupled.yaml against v_block_verified.yaml), on the v_block and on the
procedural T-slot block with ``face_touches: {reachable: true}`` (docs/trust.md, "Verified
localization"), the same seeds for both; per configuration: runs, localized, within tolerance,
worst error, mean actions and time (cost-model clock: a seed gives the same run anywhere).

    python tests/studies/verification.py --seeds 40:80 --workers 1 --json verification.json
    python tests/studies/verification.py --seeds 40:80 --only "v_block verified" --touches 2
    python tests/studies/verification.py --seeds 40:80 --only "v_block verified" --without-recheck
    python tests/studies/verification.py --report verification.json.partial.jsonl
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
sys.path[:0] = [str(HERE), str(HERE.parent)]

from procedural_parts import TARGETS, write_parts  # noqa: E402
from trials import digest, run_one  # noqa: E402

PLAIN = str(ROOT / "tasks" / "fig8" / "v_block_decoupled.yaml")
VERIFIED = str(ROOT / "tasks" / "fig8" / "v_block_verified.yaml")
REACHABLE = ["subtasks.S2.actions.face_touches.reachable=true"]


def configs(parts_dir: Path) -> dict[str, tuple[str, list[str]]]:
    """name -> (task file, overrides): each part with and without verification."""
    t_slot = write_parts(parts_dir)["t_slot_block"]
    part = [f"object.mesh={t_slot}", f"object.target={TARGETS['t_slot_block']}"]
    return {
        "v_block": (PLAIN, []),
        "v_block verified": (VERIFIED, []),
        "t_slot reachable": (PLAIN, part + REACHABLE),
        "t_slot reachable verified": (VERIFIED, part + REACHABLE + ["subtasks.V.actions.face_touches.reachable=true"]),
    }


def verification_counts(r: dict) -> tuple[int, int]:
    """(entries of V, refutations) of one run, from its path."""
    path = r["path"]
    return sum(p == "V" for p in path), sum(a == "V" and b == "S2" for a, b in zip(path, path[1:]))


def print_table(runs: list[dict]) -> None:
    print(
        f"{'configuration':28s} {'runs':>4s} {'loc':>4s} {'within':>6s} {'>10mm':>5s} {'worst mm':>8s} "
        f"{'actions':>7s} {'time s':>7s} {'V':>5s} {'refuted':>7s}"
    )
    for name in dict.fromkeys(r["config"] for r in runs):
        rs = [r for r in runs if r["config"] == name]
        d = digest(rs)
        ok = [r for r in rs if r["localized"]]
        far = sum(r["target_error_m"] > 0.01 for r in ok)
        v = np.array([verification_counts(r) for r in rs])
        worst = "-" if d["err_max_mm"] is None else f"{d['err_max_mm']:.2f}"
        print(
            f"{name:28s} {d['trials']:>4d} {d['localized']:>4d} {d['within_tol']:>6d} {far:>5d} {worst:>8s} "
            f"{d['actions_mean']:>7.1f} {d['time_mean_s']:>7.1f} {v[:, 0].mean():>5.2f} {v[:, 1].mean():>7.2f}"
        )
    paired_costs(runs)


def paired_costs(runs: list[dict]) -> None:
    """Per verified configuration: mean (verified - plain) time and actions on the seeds both ran,
    with a 95 % interval of the time's mean."""
    names = list(dict.fromkeys(r["config"] for r in runs))
    for name in names:
        base = name.split(" verified")[0]
        if name == base or base not in names:
            continue
        plain = {r["seed"]: r for r in runs if r["config"] == base}
        pairs = [(r, plain[r["seed"]]) for r in runs if r["config"] == name and r["seed"] in plain]
        if not pairs:
            continue
        dt = np.array([a["time"]["total_s"] - b["time"]["total_s"] for a, b in pairs])
        da = np.array([a["actions"] - b["actions"] for a, b in pairs])
        ci = 1.96 * dt.std(ddof=1) / np.sqrt(len(dt)) if len(dt) > 1 else 0.0
        print(
            f"{name} - {base}: {len(pairs)} seeds, time {dt.mean():+.1f} +- {ci:.1f} s "
            f"(median {np.median(dt):+.1f} s), actions {da.mean():+.1f}"
        )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="40:80")
    ap.add_argument("--only", nargs="*", default=None)
    ap.add_argument("--json", default=None)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--touches", type=int, default=None, help="override the confirming touches of V")
    ap.add_argument(
        "--without-recheck",
        action="store_true",
        help="verified configurations without the global re-check and the power bound (recheck: null, "
        "min_power: 0): the verification before them, for an A/B in one checkout",
    )
    ap.add_argument("--report", default=None, help="print the table of a (partial) JSONL of runs and stop")
    a = ap.parse_args(argv)
    if a.report:
        print_table([json.loads(line) for line in open(a.report) if line.strip()])
        return 0
    lo, hi = map(int, a.seeds.split(":"))
    cfg = configs(Path("/tmp/actsense_verification_parts"))
    if a.only:
        cfg = {k: v for k, v in cfg.items() if any(o == k for o in a.only)}
    jobs, names = [], []
    if a.touches is not None:
        touches = f"subtasks.V.selection.confirm.touches={a.touches}"
        cfg = {
            f"{k} touches={a.touches}" if p == VERIFIED else k: (p, s + [touches] if p == VERIFIED else s)
            for k, (p, s) in cfg.items()
        }
    if a.without_recheck:
        conf = "subtasks.V.selection.confirm"
        cfg = {
            f"{k} without recheck" if p == VERIFIED else k: (
                p,
                s + [f"{conf}.recheck=null", f"{conf}.min_power=0"] if p == VERIFIED else s,
            )
            for k, (p, s) in cfg.items()
        }
    for seed in range(lo, hi):  # seed-major: a study cut short still pairs its seeds
        for name, (path, sets) in cfg.items():
            jobs.append((path, sets, seed, 1.0))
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
    print_table(runs)
    print(f"wall {time.perf_counter() - t0:.0f} s")
    if a.json:
        Path(a.json).write_text(json.dumps({"runs": runs}, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
