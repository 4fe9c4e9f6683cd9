"""Runs python-cope's Scaling Series on cases written by cope_compare.py; run by the peer's own
Python (its venv has numpy, scipy, trimesh, matplotlib; actsense is not importable there).

    PYTHON_OF_THE_PEER tests/studies/cope_peer.py --cope PATH CASES.json OUT.jsonl

CASES.json: {"mesh": {"vertices": (V, 3), "faces": (F, 3)}, "params": {...}, "cases": [...]}, one
case per (run, k): its seed, the k measurements [[point (3,), normal (3,)], ...] (world frame, m,
unit normal out of the part) and the prior: "centre" (4, 4) and "sigma0" (6, 6). One JSON line per
case: the estimate (4, 4) and the CPU seconds it took, or the peer's error. Cases already in OUT.jsonl
are skipped, so a stopped run carries on where it stopped. Nothing of the peer is
copied here: it is imported from its checkout.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import sys
import time


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cope", required=True, help="python-cope checkout (the folder holding cope/)")
    ap.add_argument("cases")
    ap.add_argument("out")
    args = ap.parse_args(argv)
    sys.path.insert(0, args.cope)
    import numpy as np
    import trimesh

    import cope.particlelib as ptcl

    spec = json.load(open(args.cases))
    mesh = trimesh.Trimesh(np.asarray(spec["mesh"]["vertices"]), np.asarray(spec["mesh"]["faces"]), process=False)
    p = spec["params"]
    done = set()
    if os.path.exists(args.out):  # a stopped stage resumes: the cases it finished are kept
        with open(args.out) as f:
            done = {json.loads(line)["id"] for line in f if line.strip()}
    with open(args.out, "a") as out:
        for case in spec["cases"]:
            if case["id"] in done:
                continue
            # the peer draws from numpy's global generator (and Python's random in its RANSAC):
            # seeded per case, so each estimate is a function of the case alone
            np.random.seed(case["seed"])
            random.seed(case["seed"])
            meas = [[np.asarray(m[0], dtype=float), np.asarray(m[1], dtype=float)] for m in case["measurements"]]
            t0 = time.process_time()
            try:
                sorted_face = ptcl.NormalHashing(mesh, p["hash_units"], False)
                est = ptcl.RunImprovedScalingSeries(
                    mesh,
                    sorted_face,
                    [np.asarray(case["centre"], dtype=float)],
                    meas,
                    p["pos_err"],
                    p["nor_err"],
                    p["M"],
                    np.asarray(case["sigma0"], dtype=float),
                    np.asarray(p["sigma_desired"], dtype=float),
                    p["prune"],
                    dim=6,
                    visualize=False,
                )
                row = {"estimate": np.asarray(est).tolist(), "error": None}
            except Exception as exc:  # the peer's own failure is a result of the comparison
                row = {"estimate": None, "error": f"{type(exc).__name__}: {exc}"}
            row.update(id=case["id"], cpu_s=time.process_time() - t0)
            out.write(json.dumps(row) + "\n")
            out.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
