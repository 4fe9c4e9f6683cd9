"""Yaw error modulo pi (the v-block's half-turn symmetry) of the circular mean over the whole final
belief and of its heaviest mode's estimate (what a run reports), the same final belief of each
localized run, simulator:

    python tests/studies/mode_estimate.py tasks/fig8/v_block_decoupled.yaml 100:140
"""

import sys

import numpy as np
from actsense.engine.build.loader import load_task
from actsense.engine.run.compose import make_run
from actsense.primitives.verification import mode_belief


def main() -> None:
    task = load_task(sys.argv[1])[0]
    a, b = (int(v) for v in sys.argv[2].split(":"))
    rows = []
    for seed in range(a, b):
        run = make_run(task, seed)
        res = run.run().to_dict()
        if not res["localized"]:
            continue
        t = res["true_pose"]["yaw"]
        sp = run.belief.space
        i = sp.dofs.index("yaw")

        def e(v):
            d = (v - t) % np.pi
            return np.degrees(min(d, np.pi - d))

        rows.append((e(run.belief.estimate()[i]), e(mode_belief(run.belief).estimate()[i])))
    r = np.array(rows)
    for name, col in (("circular mean", r[:, 0]), ("heaviest mode", r[:, 1])):
        print(
            f"{name:14s}: mean {col.mean():.2f} deg, median {np.median(col):.2f}, max {col.max():.2f}, beyond 5 deg {int((col > 5).sum())} of {len(col)}"
        )
    d = r[:, 0] - r[:, 1]
    print(f"paired difference (mean - mode): {d.mean():.2f} +- {1.96 * d.std(ddof=1) / np.sqrt(len(d)):.2f} deg (95 %)")


if __name__ == "__main__":
    main()
