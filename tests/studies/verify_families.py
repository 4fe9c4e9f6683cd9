"""The two parts whose fig8 runs ended "localized" beyond the tolerance in
tests/studies/face_hits.py (the stepped block; the T-slot block with ``reachable``), with and
without the confirming touches (tasks/fig8/v_block_verified.yaml), the same seeds, simulator
(cost-model clock): one line per run.

    python tests/studies/verify_families.py --seeds 0:12
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
sys.path[:0] = [str(HERE), str(HERE.parent)]

from procedural_parts import FAMILIES, TARGETS, write_families, write_parts  # noqa: E402

REACHABLE_S2 = ["subtasks.S2.actions.face_touches.reachable=true"]
REACHABLE_V = ["subtasks.V.actions.face_touches.reachable=true"]


def main(argv=None) -> int:
    from actsense.engine.build.loader import load_task
    from actsense.engine.run.compose import make_run

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0:12", help="a:b, seeds a..b-1 (default 0:12)")
    args = ap.parse_args(argv)
    a, b = (int(v) for v in args.seeds.split(":"))
    with tempfile.TemporaryDirectory() as tmp:
        fam, sym = write_families(tmp), write_parts(tmp)
        cases = [
            ("stepped_block", fam["stepped_block"], FAMILIES["stepped_block"][1], [], []),
            ("t_slot reachable", sym["t_slot_block"], TARGETS["t_slot_block"], REACHABLE_S2, REACHABLE_V),
        ]
        for name, mesh, target, s2, v in cases:
            for graph, extra in (("v_block_decoupled", []), ("v_block_verified", v)):
                part = [f"object.mesh={mesh}", f"object.target={list(target)}"]
                task = load_task(ROOT / "tasks" / "fig8" / f"{graph}.yaml", part + s2 + extra)[0]
                for seed in range(a, b):
                    r = make_run(task, seed).run().to_dict()
                    print(
                        f"{name:18s} {graph:18s} seed {seed:2d}: {r['final_state']:10s} "
                        f"{1000 * r['target_error_m']:7.2f} mm  actions {r['actions']:3d}  path {'>'.join(r['path'])}",
                        flush=True,
                    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
