"""How well act-reason's screen ranks moves: at every decision of entropy-minimization runs of
tasks/table3 (the beliefs a run really meets), 100 candidates scored both ways on one sample.

    python tests/studies/screening.py --seeds 0:20 [--json OUT]

Per decision: the Spearman correlation of the screen (``InformationGain.screen``) with Eq. 26's
full estimate (``InformationGain.gain``), of gains and of rates (information per expected second),
and the best full rate among the screen's top k as a share of the best of all 100, against the
best of k drawn at random. The runs themselves are not changed (the study's candidates and
sample come from their own random stream, outside the run's clock).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

ROOT = Path(__file__).resolve().parent.parent.parent


def study(seeds: range, candidates: int = 100) -> list[dict]:
    from actsense.engine.build.loader import load_task
    from actsense.engine.run.compose import make_run
    from actsense.primitives import selection

    records: list[dict] = []
    original = selection.EntropyMinSelector.select

    def observed(self, belief, actions, ctx, rng, memory=None):
        own = np.random.default_rng([len(records), 20261219])
        moves = actions.candidates(belief, own, candidates)
        sample = self.gain.prepare(belief, own)
        full = [self.gain.gain(sample, m) for m in moves]
        gains = np.array([f.gain for f in full])
        t_full = np.array(
            [actions.t_exec_expected(m, ctx.position, f.travelled, f.counts) for m, f in zip(moves, full)]
        )
        scr = self.gain.screen(sample, moves)
        t_scr = np.array(
            [actions.t_exec_expected(m, ctx.position, scr.travelled[i], scr.counts) for i, m in enumerate(moves)]
        )
        rate, rate_scr = gains / t_full, scr.mi / t_scr
        order, best, n = np.argsort(-rate_scr), rate.max(), len(moves)
        rec = {
            "rho_gain": float(spearmanr(gains, scr.mi)[0]),
            "rho_rate": float(spearmanr(rate, rate_scr)[0]),
            "t_exec_abs_diff": float(np.abs(t_full - t_scr).max()),
        }
        for k in (1, 3, 5, 10):
            rec[f"top{k}"] = float(rate[order[:k]].max() / best)
        for k in (5, 10, 25, 50):
            rec[f"random{k}"] = float(np.mean([rate[own.choice(n, k, replace=False)].max() / best for _ in range(100)]))
        records.append(rec)
        return original(self, belief, actions, ctx, rng, memory)

    selection.EntropyMinSelector.select = observed
    try:
        task, _ = load_task(ROOT / "tasks" / "table3" / "v_block_entropy.yaml", [])
        for seed in seeds:
            make_run(task, seed).run()
    finally:
        selection.EntropyMinSelector.select = original
    return records


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0:20", help="a:b, seeds a..b-1 (default 0:20)")
    ap.add_argument("--json", default=None, help="write the per-decision records here")
    a = ap.parse_args(argv)
    lo, hi = (int(x) for x in a.seeds.split(":"))
    records = study(range(lo, hi))
    print(f"{len(records)} decisions of {hi - lo} runs (tasks/table3/v_block_entropy.yaml, seeds {lo}-{hi - 1})")
    for key in records[0]:
        v = np.array([r[key] for r in records])
        print(f"  {key:16s} mean {np.nanmean(v):.3f}  median {np.nanmedian(v):.3f}")
    if a.json:
        Path(a.json).write_text(json.dumps(records, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
