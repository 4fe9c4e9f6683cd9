"""`actsense benchmark physics`: the physics probe against the exact simulator on the same moves.

For each friction mu, the same guarded moves (face touches aimed from a perturbed estimate of
the true pose, so some graze edges or miss) run on a noise-free physics probe and a noise-free
exact simulator. Printed: hit/miss agreement, stop-position difference, the probe's depth into
the part (the contact surface Bullet meets against the mesh), the measured normal's angle to the
true one against atan mu, and the wall time of one 10 cm guarded touch.
"""

from __future__ import annotations

import json
import statistics
import time
from pathlib import Path

import numpy as np

from actsense.engine.tools.benchmarks.base import Benchmark, bundled, add_json_arguments, wants_json

PARTS = ("solid_rectangle", "cylinder_box", "feature_part", "v_block")


def _arguments(p) -> None:
    p.add_argument("--moves", type=int, default=1000, help="moves per friction value (default 1000; 0: timing only)")
    p.add_argument("--mu", type=float, action="append", help="friction values (default 0, 0.3, 0.8)")
    p.add_argument("--timing-touches", type=int, default=30, help="10 cm touches timed (default 30)")
    p.add_argument("--first-seed", type=int, default=0)
    add_json_arguments(p)


def _tasks_dir() -> Path:
    return Path(bundled("tasks/table2")).parent


def _moves(task, pose: np.ndarray, n: int, rng: np.random.Generator):
    """n face touches aimed from estimates scattered about the true pose (5 mm, 0.05 rad)."""
    from actsense.primitives.actions import FaceTouches
    from actsense.primitives.belief import ParticleBelief

    sub = next(iter(task.subtasks.values()))
    space = sub.space
    acts = FaceTouches(task.probe, task.workspace, task.object_model, faces=8, standoff=0.03, overshoot=0.04)
    out = []
    while len(out) < n:
        est = pose.copy()
        est[:2] += rng.normal(scale=0.005, size=2)
        est[5] += rng.normal(scale=0.05)
        x = np.array([[est[space.dofs.index(d)] if d in space.dofs else 0.0 for d in space.dofs]])
        belief = ParticleBelief(space, x, np.zeros(1))
        out += acts.candidates(belief, rng, min(10, n - len(out)))
    return out[:n]


def compare(moves_total: int, mus: list[float], seed: int) -> list[dict]:
    from actsense.primitives.geometry import ExactGeometry
    from actsense.primitives.transforms import to_object_frame

    from actsense.engine.backends.physics import PhysicsBackend, PhysicsSettings
    from actsense.engine.backends.sim import SimBackend
    from actsense.engine.build.loader import load_task

    root = _tasks_dir()
    per_part = int(np.ceil(moves_total / len(PARTS)))
    rows = []
    for mu in mus:
        agree, both, stop_diff, depth, angle, steps, hits_sim, hits_phys, n = 0, 0, [], [], [], [], 0, 0, 0
        for j, part in enumerate(PARTS):
            task, _ = load_task(root / "table2" / f"{part}.yaml")
            rng = np.random.default_rng([seed, j])
            pose = np.array([0.5 + rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), 0, 0, 0, rng.uniform(-0.5, 0.5)])
            moves = _moves(task, pose, min(per_part, moves_total - n), rng)
            sim = SimBackend(
                task.object_model,
                pose,
                task.probe,
                task.workspace,
                np.random.default_rng(0),
                point_noise=0.0,
                normal_noise=0.0,
                false_negative_rate=0.0,
            )
            phys = PhysicsBackend(
                task.object_model,
                pose,
                task.probe,
                task.workspace,
                np.random.default_rng(0),
                PhysicsSettings(friction=mu, force_noise=0.0, force_bias=0.0, position_noise=0.0),
            )
            geo = ExactGeometry(task.object_model.mesh)
            r = task.probe.radius
            try:
                for mv in moves:
                    a, b = sim.execute(mv), phys.execute(mv)
                    n += 1
                    steps.append(phys.last_trace.steps)
                    hits_sim += a.contact
                    hits_phys += b.contact
                    agree += a.contact == b.contact
                    if a.contact and b.contact:
                        both += 1
                        stop_diff.append(float(np.linalg.norm(a.stop - b.stop)))
                        local = to_object_frame(b.stop[None], pose[None])[0]
                        depth.append(r - float(geo.signed_distance(local)[0]))
                        angle.append(float(np.degrees(np.arccos(np.clip(a.normal @ b.normal, -1, 1)))))
            finally:
                phys.close()
        ang = np.array(angle)
        atan = float(np.degrees(np.arctan(mu)))
        q = lambda v, p: float(np.quantile(v, p)) if len(v) else float("nan")  # noqa: E731
        rows.append(
            {
                "mu": mu,
                "moves": n,
                "hits_sim": hits_sim,
                "hits_physics": hits_phys,
                "agreement": agree / max(n, 1),
                "both_hit": both,
                "stop_diff_median_mm": q(stop_diff, 0.5) * 1e3,
                "stop_diff_p99_mm": q(stop_diff, 0.99) * 1e3,
                "depth_median_mm": q(depth, 0.5) * 1e3,
                "depth_max_mm": (max(depth) if depth else float("nan")) * 1e3,
                "angle_median_deg": q(ang, 0.5),
                "angle_p99_deg": q(ang, 0.99),
                "angle_max_deg": float(ang.max()) if ang.size else float("nan"),
                "atan_mu_deg": atan,
                "within_cone": float(np.mean(ang <= atan + 1.0)) if ang.size else float("nan"),
                "steps_median": statistics.median(steps) if steps else 0,
            }
        )
    return rows


def time_touch(touches: int, fast_forward: bool) -> dict:
    """Wall time of one 10 cm guarded touch (5 cm of it in free flight, then the part's face)."""
    from actsense.primitives.actions import GuardedMove

    from actsense.engine.backends.physics import PhysicsBackend, PhysicsSettings
    from actsense.engine.build.loader import load_task

    task, _ = load_task(_tasks_dir() / "table2" / "solid_rectangle.yaml")
    pose = np.zeros(6)
    pose[0] = 0.5
    be = PhysicsBackend(
        task.object_model,
        pose,
        task.probe,
        task.workspace,
        np.random.default_rng(1),
        PhysicsSettings(fast_forward=fast_forward),
    )
    times, cpu, steps = [], [], []
    try:
        for i in range(touches):
            y = -0.05 + 0.1 * i / max(touches - 1, 1)
            start = np.array([0.575 + 0.005 + 0.05, y, 0.05])
            move = GuardedMove(np.vstack([start, start + [-0.1, 0, 0]]), np.array([task.probe.touch_speed]))
            t, c = time.perf_counter(), time.process_time()
            obs = be.execute(move)
            times.append(time.perf_counter() - t)
            cpu.append(time.process_time() - c)
            steps.append(be.last_trace.steps)
            assert obs.contact
    finally:
        be.close()
    return {
        "fast_forward": fast_forward,
        "touches": touches,
        "median_ms": statistics.median(times) * 1e3,
        "cpu_median_ms": statistics.median(cpu) * 1e3,
        "p90_ms": float(np.quantile(times, 0.9)) * 1e3,
        "steps_median": statistics.median(steps),
    }


def format_tables(rows: list[dict], timing: list[dict]) -> str:
    head = [
        "mu",
        "moves",
        "hit sim/phys",
        "agree",
        "stop diff med mm",
        "p99 mm",
        "depth med mm",
        "max mm",
        "normal err med deg",
        "p99",
        "max",
        "atan mu",
        "within cone+1deg",
    ]
    body = [
        [
            f"{r['mu']:g}",
            r["moves"],
            f"{r['hits_sim']}/{r['hits_physics']}",
            f"{r['agreement'] * 100:.1f} %",
            f"{r['stop_diff_median_mm']:.3f}",
            f"{r['stop_diff_p99_mm']:.2f}",
            f"{r['depth_median_mm']:.3f}",
            f"{r['depth_max_mm']:.3f}",
            f"{r['angle_median_deg']:.2f}",
            f"{r['angle_p99_deg']:.2f}",
            f"{r['angle_max_deg']:.2f}",
            f"{r['atan_mu_deg']:.2f}",
            f"{r['within_cone'] * 100:.1f} %",
        ]
        for r in rows
    ]
    widths = [max(len(str(x)) for x in col) for col in zip(head, *body)]
    line = lambda r: "  ".join(str(x).rjust(w) for x, w in zip(r, widths))  # noqa: E731
    out = [line(head), line(["-" * w for w in widths])] + [line(r) for r in body]
    out.append("")
    for t in timing:
        out.append(
            f"one 10 cm guarded touch ({'fast-forward' if t['fast_forward'] else 'stepped all the way'}): "
            f"wall median {t['median_ms']:.1f} ms (p90 {t['p90_ms']:.1f} ms), CPU median {t['cpu_median_ms']:.1f} ms, "
            f"{t['steps_median']} steps at 1 kHz ({t['touches']} touches)"
        )
    if timing:
        try:
            import os

            out.append(f"machine load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
        except OSError:
            pass
    return "\n".join(out)


def _run(args) -> int:
    mus = args.mu or [0.0, 0.3, 0.8]
    rows = compare(args.moves, mus, args.first_seed) if args.moves > 0 else []
    timing = [time_touch(args.timing_touches, True), time_touch(max(args.timing_touches // 3, 3), False)]
    if wants_json(args):
        print(json.dumps({"comparison": rows, "timing": timing}, indent=2))
    else:
        print(format_tables(rows, timing))
    return 0


BENCHMARK = Benchmark(
    "physics", "the PyBullet probe against the exact simulator on the same moves; touch wall time", _arguments, _run
)
