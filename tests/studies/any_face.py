"""Parts dropped on any stable face: tasks/examples/any_face_v_block.yaml on every bundled part
with more than one stable pose and a few procedural parts, against the same part with its face
given (the same graph's POSE subtask alone, its space's face the true one), the same true pose,
seeds and simulator (cost-model clock).

Per run: localized or not; the face estimate right (the true face, or one the part's symmetry
maps onto it) or wrong; the target error; the pose error: the largest distance of the part's
vertices, placed by the estimate, from the true part's surface (it sees a wrong yaw, and no
symmetry of the part); actions and task time. The target (stop rule) is the part's centre of
mass: the one point every symmetry of a part keeps, so faces alike to touch agree on it; it does
not see the yaw, the pose error does. One line per run, then a table.

    python tests/studies/any_face.py --seeds 300:305 --workers 2
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
sys.path[:0] = [str(HERE), str(HERE.parent)]

from procedural_parts import FAMILIES, write_families, write_parts  # noqa: E402

GRAPH = ROOT / "tasks" / "examples" / "any_face_v_block.yaml"
BUNDLED = sorted((ROOT / "tasks" / "meshes").glob("*.stl"))
PROCEDURAL = ("stepped_block", "t_slot_block")
#: the tallest bundled part stands 440 mm on its end
WORKSPACE = ["scene.workspace.z=[0.0, 0.6]"]


def _part_overrides(mesh: Path) -> list[str]:
    from actsense.primitives.object_model import ObjectModel

    com = ObjectModel.from_file(mesh).mesh.center_mass
    return [f"object.mesh={mesh}", f"object.target={[round(float(v), 6) for v in com]}", *WORKSPACE]


def pose_error(model, estimate_pose: np.ndarray, true_pose: np.ndarray) -> float:
    """Largest distance (m) of the vertices placed by ``estimate_pose`` from the surface placed by
    ``true_pose`` (both (6,) world poses)."""
    import trimesh

    from actsense.primitives.transforms import pose_matrices

    est = model.mesh.copy()
    est.apply_transform(pose_matrices(estimate_pose[None])[0])
    true = model.mesh.copy()
    true.apply_transform(pose_matrices(true_pose[None])[0])
    _, dist, _ = trimesh.proximity.closest_point(true, est.vertices)
    return float(np.max(dist))


def trial(job: tuple[str, str, int]) -> dict:
    """One (part, mesh, seed): the any-face run and the given-face run on the same true pose."""
    from actsense.engine.backends.world import World
    from actsense.engine.build.loader import load_task
    from actsense.engine.run.compose import make_run

    name, mesh, seed = job
    part = _part_overrides(Path(mesh))
    task = load_task(GRAPH, part)[0]
    space = task.subtasks["POSE"].space
    truth = World.draw(task, seed).true_pose
    true_face = int(space.from_full_poses(truth[None])[0, -1])
    rows = {"part": name, "seed": seed, "true_face": true_face, "faces": len(space.faces.numbers)}
    given = load_task(GRAPH, [*part, f"spaces.C.face=[{true_face}]", "start=POSE"])[0]
    for label, t in (("any", task), ("given", given)):
        run = make_run(t, seed, true_pose=truth)
        r = run.run().to_dict()
        err = pose_error(t.object_model, run.belief.estimate_pose(), truth)
        rows[label] = {
            "localized": r["localized"],
            "right": bool(r["face"]["right"]),
            "face": r["face"]["estimate"],
            "pose_error_mm": 1000 * err,
            "target_error_mm": 1000 * r["target_error_m"],
            "actions": r["actions"],
            "time_s": r["time"]["total_s"],
            "path": ">".join(r["path"]),
        }
    return rows


def _jobs(seeds: range, tmp: str) -> list[tuple[str, str, int]]:
    from actsense.primitives.object_model import ObjectModel

    parts = {p.stem: p for p in BUNDLED if len(ObjectModel.from_file(p).stable_poses[1]) > 1}
    fam, sym = write_families(tmp), write_parts(tmp)
    for name in PROCEDURAL:
        parts[name] = fam[name] if name in FAMILIES else sym[name]
    return [(name, str(path), seed) for name, path in parts.items() for seed in seeds]


def _summary(rows: list[dict]) -> str:
    out = [
        "| part | runs | any face: localized, right face, target within 5 mm | of which every vertex within 5 mm "
        "| localized on a wrong face | mean actions / time (s) | face given: localized, target within 5 mm "
        "| of which every vertex within 5 mm | mean actions / time (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    keys = ("n", "ok", "ok_v", "wrong", "g_ok", "g_ok_v")
    total = dict.fromkeys(keys, 0)
    for part in dict.fromkeys(r["part"] for r in rows):
        mine = [r for r in rows if r["part"] == part]
        a = [r["any"] for r in mine]
        g = [r["given"] for r in mine]
        good = [x["localized"] and x["right"] and x["target_error_mm"] <= 5.0 for x in a]
        g_good = [x["localized"] and x["target_error_mm"] <= 5.0 for x in g]
        counts = {
            "n": len(mine),
            "ok": sum(good),
            "ok_v": sum(ok and x["pose_error_mm"] <= 5.0 for ok, x in zip(good, a)),
            "wrong": sum(x["localized"] and not x["right"] for x in a),
            "g_ok": sum(g_good),
            "g_ok_v": sum(ok and x["pose_error_mm"] <= 5.0 for ok, x in zip(g_good, g)),
        }
        for k in keys:
            total[k] += counts[k]
        out.append(
            f"| {part} | {counts['n']} | {counts['ok']} | {counts['ok_v']} | {counts['wrong']} "
            f"| {np.mean([x['actions'] for x in a]):.1f} / {np.mean([x['time_s'] for x in a]):.0f} "
            f"| {counts['g_ok']} | {counts['g_ok_v']} "
            f"| {np.mean([x['actions'] for x in g]):.1f} / {np.mean([x['time_s'] for x in g]):.0f} |"
        )
    n = max(total["n"], 1)
    a_all = [r["any"] for r in rows]
    g_all = [r["given"] for r in rows]
    out.append(
        f"| all | {total['n']} | {total['ok']} ({100 * total['ok'] / n:.0f} %) | {total['ok_v']} | {total['wrong']} "
        f"| {np.mean([x['actions'] for x in a_all]):.1f} / {np.mean([x['time_s'] for x in a_all]):.0f} "
        f"| {total['g_ok']} ({100 * total['g_ok'] / n:.0f} %) | {total['g_ok_v']} "
        f"| {np.mean([x['actions'] for x in g_all]):.1f} / {np.mean([x['time_s'] for x in g_all]):.0f} |"
    )
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="300:305", help="a:b, seeds a..b-1 (default 300:305)")
    ap.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument("--parts", default="", help="comma-separated part names (default: all)")
    args = ap.parse_args(argv)
    a, b = (int(v) for v in args.seeds.split(":"))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        jobs = _jobs(range(a, b), tmp)
        if args.parts:
            keep = set(args.parts.split(","))
            jobs = [j for j in jobs if j[0] in keep]
        with ProcessPoolExecutor(max_workers=args.workers) as pool:
            for r in pool.map(trial, jobs):
                rows.append(r)
                cells = []
                for label in ("any", "given"):
                    x = r[label]
                    state = "localized" if x["localized"] else "failed"
                    face = f"face {x['face']} {'right' if x['right'] else 'WRONG'}"
                    cells.append(
                        f"{label}: {state:9s} {face:13s} target {x['target_error_mm']:6.2f} mm, vertices "
                        f"{x['pose_error_mm']:6.2f} mm {x['actions']:3d} actions "
                        f"{x['time_s']:6.1f} s {x['path']}"
                    )
                print(
                    f"{r['part']:16s} seed {r['seed']} true face {r['true_face']}  " + "  |  ".join(cells), flush=True
                )
    print(_summary(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
