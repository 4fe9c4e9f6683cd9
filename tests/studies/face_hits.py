"""Do face touches land on the face they are aimed at? Per part family, with and without
``face_touches: {reachable: true}``: the fig8 graph (tasks/fig8/v_block_decoupled.yaml) on each
part, the same seeds both ways, in the simulator (cost-model clock). A touch of S2 counts as on
its face when its contact point, taken into the object frame at the true pose, lies within
``ON_FACE_M`` of the aimed patch's triangles; a touch that stops elsewhere (on the plate's top, on
the step above, on a pocket wall) or misses is counted for what it is. Also per configuration:
runs, localized, within tolerance, worst error, mean actions.

    python tests/studies/face_hits.py --seeds 0:20 --json face_hits.json
    python tests/studies/face_hits.py --seeds 0:4 --only cut_out_plate
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
sys.path[:0] = [str(HERE), str(HERE.parent)]

from procedural_parts import FAMILIES, TARGETS, write_families, write_parts  # noqa: E402

GRAPH = str(ROOT / "tasks" / "fig8" / "v_block_decoupled.yaml")
REACHABLE = ["subtasks.S2.actions.face_touches.reachable=true"]
ON_FACE_M = 0.002  # a contact this close to the aimed patch is on it (the sim's point noise is 1 mm)
STUDY_PARTS = ("t_slot_block", "pocketed_block")  # from the half-turn-symmetric set


def parts(out: Path) -> dict[str, tuple[str, list[float]]]:
    """name -> (mesh file, object-frame target) of every part measured."""
    sym = write_parts(out)
    fam = write_families(out)
    chosen = {n: (str(sym[n]), TARGETS[n]) for n in STUDY_PARTS}
    chosen.update({n: (str(fam[n]), FAMILIES[n][1]) for n in FAMILIES})
    chosen["v_block"] = (None, None)
    return chosen


class _Executed:
    """Keeps the run's executed records (move and observation)."""

    def __init__(self) -> None:
        self.records = []

    def on_record(self, run, record) -> None:
        if getattr(record, "type", None) == "executed":
            self.records.append(record)

    def on_end(self, run) -> None:
        pass


def on_aimed_face(actions, model, pose: np.ndarray, records) -> tuple[int, int, int]:
    """(touches aimed at a face, of which on it, of which missed) among ``records``."""
    from actsense.primitives.transforms import to_object_frame

    aimed = on = missed = 0
    subs = {}
    for rec in records:
        face = (rec.move.aim or {}).get("face")
        if face is None:
            continue
        aimed += 1
        obs = rec.observation
        if not obs.contact:
            missed += 1
            continue
        if face not in subs:
            subs[face] = model.mesh.submesh([actions.patches[face].faces], append=True)
        p = to_object_frame(np.asarray(obs.point, dtype=float)[None], pose[None])[0]
        _, dist, _ = subs[face].nearest.on_surface(p)
        on += int(dist[0] <= ON_FACE_M)
    return aimed, on, missed


def run_config(name: str, mesh: str | None, target, reachable: bool, seeds: list[int]) -> list[dict]:
    from actsense.engine.build.loader import load_task
    from actsense.engine.run.compose import make_run

    overrides = [] if mesh is None else [f"object.mesh={mesh}", f"object.target={list(target)}"]
    overrides += REACHABLE if reachable else []
    task = load_task(GRAPH, overrides)[0]
    s2 = next(s for n, s in task.subtasks.items() if n.endswith("S2"))
    out = []
    for seed in seeds:
        seen = _Executed()
        run = make_run(task, seed, listeners=(seen,))
        res = run.run().to_dict()
        touches = [r for r in seen.records if r.subtask.endswith("S2")]
        aimed, on, missed = on_aimed_face(s2.actions, s2.actions.model, np.asarray(run.true_pose, float), touches)
        out.append(
            {
                "part": name,
                "reachable": reachable,
                "seed": seed,
                "aimed": aimed,
                "on_face": on,
                "missed": missed,
                "localized": bool(res["localized"]),
                "target_error_m": res["target_error_m"],
                "tolerance": task.spec.tolerance.radius,
                "actions": res["actions"],
                "reason": res["reason"],
            }
        )
        print(
            f"  {name:16s} reachable={reachable!s:5s} seed {seed:3d}: {on}/{aimed} on their face, "
            f"{missed} missed, localized={res['localized']}, error {1000 * res['target_error_m']:.1f} mm",
            flush=True,
        )
    return out


def print_table(rows: list[dict]) -> None:
    print(
        f"\n{'part':16s} {'reachable':9s} {'runs':>4s} {'touches':>7s} {'on face':>8s} {'missed':>6s} "
        f"{'loc':>4s} {'within':>6s} {'worst mm':>8s} {'actions':>7s}"
    )
    for key in dict.fromkeys((r["part"], r["reachable"]) for r in rows):
        rs = [r for r in rows if (r["part"], r["reachable"]) == key]
        aimed = sum(r["aimed"] for r in rs)
        on = sum(r["on_face"] for r in rs)
        ok = [r for r in rs if r["localized"]]
        within = sum(r["target_error_m"] <= r["tolerance"] for r in ok)
        worst = max((r["target_error_m"] for r in ok), default=float("nan")) * 1000
        share = f"{100 * on / aimed:.0f} %" if aimed else "-"
        print(
            f"{key[0]:16s} {key[1]!s:9s} {len(rs):>4d} {aimed:>7d} {share:>8s} {sum(r['missed'] for r in rs):>6d} "
            f"{len(ok):>4d} {within:>6d} {worst:>8.2f} {np.mean([r['actions'] for r in rs]):>7.1f}"
        )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0:10", help="a:b, seeds a..b-1 (default 0:10)")
    ap.add_argument("--only", nargs="*", help="part names to measure (default all)")
    ap.add_argument("--json", help="write every run's row to this file")
    args = ap.parse_args(argv)
    a, b = (int(v) for v in args.seeds.split(":"))
    seeds = list(range(a, b))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, (mesh, target) in parts(Path(tmp)).items():
            if args.only and name not in args.only:
                continue
            for reachable in (False, True):
                rows += run_config(name, mesh, target, reachable, seeds)
    print_table(rows)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
