"""Issue 22's tilted part in 6 DOF: the decoupled graph (tasks/examples/tilted_6dof.yaml) against
one flat 6-DOF filter (tasks/examples/tilted_6dof_flat.yaml) at several particle counts, on the
same seeds and the same true poses (drawn once per seed from the flat task's prior, which is the
decoupled graph's too), in the simulator or on the physics probe (cost-model clock).

Per run: localized or not; the target error (the top corner's estimate against the truth); the
orientation error, the geodesic angle between the estimated and the true rotation, the least over
the part's symmetries (the square block looks the same after a quarter turn about its axis and a
half turn about a horizontal one through its centre); success: localized, the target within 5 mm
and the orientation within 2 degrees; actions (touches), task time on the cost-model clock, the
run's CPU time, the most particles any subtask holds and the particle updates (particles times
actions, summed over the run). Then a table: success with its 95 % Wilson interval, and means
with their 95 % t intervals.

    python tests/studies/tilt_6dof.py --seeds 500:540 --workers 2
    python tests/studies/tilt_6dof.py --seeds 500:510 --backend physics --flat 240000
    python tests/studies/tilt_6dof.py --seeds 0:20 --set F:subtasks.F.particles=20000 --json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from trials import wilson  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
DECOUPLED = ROOT / "tasks" / "examples" / "tilted_6dof.yaml"
FLAT = ROOT / "tasks" / "examples" / "tilted_6dof_flat.yaml"
TOL_M, TOL_DEG = 0.005, 2.0
#: the physics probe's settings (tasks/physics/solid_rectangle.yaml), and the normal model its
#: calibration gave there: friction tilts the measured normal up to atan(mu) toward the reversed
#: motion (the arc model), a few normals are outliers; each subtask keeps its own sigma_n
PHYSICS = (
    "backend={physics: {friction: 0.3, force_threshold: 2.0, force_noise: 0.05, force_bias: 0.05, control_rate: 1000}}"
)
PHYSICS_FILTER = {"friction": 0.3, "normal_model": "arc", "normal_outlier": 0.075}
#: the 6-DOF filters (the decoupled F, the flat S) also take the physics probe's finer contact
#: points; the subtasks before F keep their wide sigma_p, which covers the DOFs they leave out
PHYSICS_FINE = {"sigma_p": 0.001}


def symmetries() -> np.ndarray:
    """(8, 3, 3) rotations mapping the square block (150 x 150 x 100 mm, its centre on the z
    axis) onto itself: quarter turns about z, with or without a half turn about x."""
    out = []
    for k in range(4):
        c, s = math.cos(k * math.pi / 2), math.sin(k * math.pi / 2)
        rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        out += [rz, rz @ np.diag([1.0, -1.0, -1.0])]
    return np.array(out)


def orientation_error_deg(est: np.ndarray, true: np.ndarray) -> float:
    """The geodesic angle (degrees) between two (6,) poses' rotations, least over the symmetries."""
    from actsense.primitives.transforms import rotation_matrices

    r_est, r_true = rotation_matrices(np.array([est[3:6], true[3:6]]))
    rel = np.einsum("ij,kjl->kil", r_true.T @ r_est, symmetries())
    cos = np.clip((np.trace(rel, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.degrees(np.arccos(cos.max())))


def physics_overrides(path: Path) -> list[str]:
    """The physics probe in place of the task's simulator, every subtask's filter given its noise."""
    from actsense.engine.build.loader import load_task

    task = load_task(path)[0]
    out = [PHYSICS]
    for name, sub in task.subtasks.items():
        noise = {**PHYSICS_FILTER, **(PHYSICS_FINE if sub.space.dim == 6 else {})}
        out += [f"subtasks.{name}.inference.particle_filter.{k}={v}" for k, v in noise.items()]
    return out


_TASKS: dict = {}


def _task(path: str, overrides: tuple[str, ...]):
    from actsense.engine.build.loader import load_task

    key = (path, overrides)
    if key not in _TASKS:
        _TASKS[key] = load_task(Path(path), list(overrides))[0]
    return _TASKS[key]


def trial(job: tuple[str, str, tuple[str, ...], int, list[float]]) -> dict:
    """One (label, task file, overrides, seed, true pose) run -> one row."""
    from actsense.engine.run.compose import make_run

    label, path, overrides, seed, truth = job
    task = _task(path, overrides)
    updates = [0]

    def count(run, record) -> None:
        updates[0] += task.subtasks[record.subtask].particles

    cpu = time.process_time()
    run = make_run(task, seed, true_pose=np.array(truth), on_action=count)
    r = run.run()
    cpu = time.process_time() - cpu
    est = run.belief.estimate_pose()
    angle = orientation_error_deg(est, np.array(truth))
    err = r.target_error_m
    return {
        "label": label,
        "seed": seed,
        "localized": r.localized,
        "success": bool(r.localized and err is not None and err <= TOL_M and angle <= TOL_DEG),
        "target_error_mm": 1000.0 * err,
        "orientation_error_deg": angle,
        "actions": r.actions,
        "contacts": r.contacts,
        "time_s": r.time["total_s"],
        "cpu_s": cpu,
        "particles": max(s.particles for s in task.subtasks.values()),
        "particle_updates": updates[0],
        "path": ">".join(r.path),
    }


def mean_ci(values: list[float]) -> tuple[float, float]:
    """Mean and the half-width of its 95 % t interval."""
    from scipy import stats

    v = np.asarray(values, dtype=float)
    if len(v) < 2:
        return float(v.mean()) if len(v) else float("nan"), float("nan")
    return float(v.mean()), float(stats.t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / math.sqrt(len(v)))


def summary(rows: list[dict]) -> list[dict]:
    out = []
    for label in dict.fromkeys(r["label"] for r in rows):
        mine = [r for r in rows if r["label"] == label]
        k, n = sum(r["success"] for r in mine), len(mine)
        lo, hi = wilson(k, n)
        row = {"label": label, "runs": n, "success": k, "success_ci": [lo, hi], "particles": mine[0]["particles"]}
        row["localized"] = sum(r["localized"] for r in mine)
        for key in ("actions", "time_s", "cpu_s", "particle_updates", "target_error_mm", "orientation_error_deg"):
            row[key] = mean_ci([r[key] for r in mine])
        out.append(row)
    return out


def table(stats: list[dict]) -> str:
    lines = [
        "| graph | particles (most in a subtask) | runs | success (5 mm and 2 deg) [95 % CI] | localized "
        "| touches | task time (s) | CPU (s) | particle updates (M) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for s in stats:
        lo, hi = s["success_ci"]
        cell = lambda key, f=1.0, d=1: f"{s[key][0] * f:.{d}f} +- {s[key][1] * f:.{d}f}"  # noqa: E731
        lines.append(
            f"| {s['label']} | {s['particles']:,} | {s['runs']} | {s['success']} ({100 * s['success'] / s['runs']:.0f} %) "
            f"[{100 * lo:.0f}, {100 * hi:.0f}] | {s['localized']} | {cell('actions')} | {cell('time_s')} "
            f"| {cell('cpu_s')} | {cell('particle_updates', 1e-6, 2)} |"
        )
    return "\n".join(lines)


def jobs(seeds: range, backend: str, flat_counts: list[int], sets: dict[str, list[str]], sides: set[str]) -> list:
    from actsense.engine.backends.world import World
    from actsense.engine.build.loader import load_task

    truth_task = load_task(FLAT)[0]
    extra = {p: physics_overrides(p) if backend == "physics" else [] for p in (DECOUPLED, FLAT)}
    variants = []
    if "decoupled" in sides:
        variants.append(("decoupled", DECOUPLED, (*extra[DECOUPLED], *sets.get("D", []))))
    if "flat" in sides:
        for n in flat_counts:
            ov = (*extra[FLAT], f"subtasks.S.particles={n}", *sets.get("S", []))
            variants.append((f"flat {n // 1000}k" if n % 1000 == 0 else f"flat {n}", FLAT, ov))
    out = []
    for seed in seeds:
        truth = World.draw(truth_task, seed).true_pose.tolist()
        out += [(label, str(path), ov, seed, truth) for label, path, ov in variants]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="500:540", help="a:b, seeds a..b-1 (default 500:540; seeds 0-19 tuned)")
    ap.add_argument("--workers", type=int, default=2, help="worker processes, at most 2 (default 2)")
    ap.add_argument("--backend", choices=("sim", "physics"), default="sim")
    ap.add_argument("--flat", default="20000,100000,240000", help="particle counts of the flat filter")
    ap.add_argument("--sides", default="decoupled,flat", help="decoupled, flat or both")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="D:KEY=VALUE",
        help="an override of the decoupled graph (D:) or the flat task (S:), for tuning",
    )
    ap.add_argument("--json", action="store_true", help="print the rows and the summary as JSON")
    args = ap.parse_args(argv)
    if not 1 <= args.workers <= 2:
        ap.error("--workers: 1 or 2 (the machine is shared)")
    a, b = (int(v) for v in args.seeds.split(":"))
    sets: dict[str, list[str]] = {}
    for s in args.set:
        side, _, ov = s.partition(":")
        if side not in ("D", "S") or "=" not in ov:
            ap.error(f"--set {s}: write D:KEY=VALUE or S:KEY=VALUE")
        sets.setdefault(side, []).append(ov)
    todo = jobs(
        range(a, b), args.backend, [int(v) for v in args.flat.split(",") if v], sets, set(args.sides.split(","))
    )
    rows = []
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        for r in pool.map(trial, todo):
            rows.append(r)
            if not args.json:
                print(
                    f"{r['label']:12s} seed {r['seed']:4d} {'ok  ' if r['success'] else 'FAIL'} "
                    f"{'localized' if r['localized'] else 'failed   '} target {r['target_error_mm']:6.2f} mm "
                    f"angle {r['orientation_error_deg']:5.2f} deg {r['actions']:3d} actions {r['time_s']:6.1f} s "
                    f"cpu {r['cpu_s']:6.1f} s {r['path']}",
                    flush=True,
                )
    stats = summary(rows)
    if args.json:
        print(json.dumps({"backend": args.backend, "seeds": [a, b], "rows": rows, "summary": stats}, indent=1))
    else:
        print(table(stats))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
