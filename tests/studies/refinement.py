"""Accuracy at the sensor's limit and a filter that notices a wrong noise model, measured
(docs/refinement.md). Simulator, seeded: a seed gives the same run anywhere.

Part "refine": bundled tasks over the seeds; per run the filter's target error, the refined
estimate's error, the Cramér-Rao bound of the touches taken (sqrt trace of the target's bound
at the true pose) with the task's sigma_p / sigma_n and with the simulator's own noise, and the
normalized error e^T C^-1 e of the refined covariance (chi^2 with D dof if it is right), again
both with the task's noise model and refitted with the simulator's.

Part "noise": a copy of tasks/table2/cylinder_box.yaml whose filter assumes the simulator's
nominal noise (sigma_p 1 mm, sigma_n 0.03), at the nominal noise and at 2.5 x it, with and
without ``noise_check``, the same seeds: how many runs end localized, and localized wrong.

    python tests/studies/refinement.py --seeds 0:40 --workers 1 --json refinement.json
    python tests/studies/refinement.py --part noise --seeds 0:40 --workers 1
    python tests/studies/refinement.py --report refinement.json.partial.jsonl
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from scipy.stats import chi2

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
TASKS = {
    "table2 cylinder_box": (ROOT / "tasks" / "table2" / "cylinder_box.yaml", []),
    "table2 v_block": (ROOT / "tasks" / "table2" / "v_block.yaml", []),
    "table2 solid_rectangle": (ROOT / "tasks" / "table2" / "solid_rectangle.yaml", []),
    "fig8 v_block_decoupled": (ROOT / "tasks" / "fig8" / "v_block_decoupled.yaml", []),
}
PF = "subtasks.S.inference.particle_filter"
MATCHED = [f"{PF}.sigma_p=0.001", f"{PF}.sigma_n=0.03", "limits.max_actions=40"]
NOISE = {
    "nominal": ["backend.sim.point_noise=0.001", "backend.sim.normal_noise=0.03"],
    "2.5x": ["backend.sim.point_noise=0.0025", "backend.sim.normal_noise=0.075"],
}
CHECK = [f"{PF}.noise_check=0.01"]
_CACHE: dict = {}


def _task(path: str, overrides: tuple):
    from actsense.engine.build.loader import load_task

    key = (path, overrides)
    if key not in _CACHE:
        _CACHE[key] = load_task(path, list(overrides))[0]
    return _CACHE[key]


def _true_noise_refit(run, task) -> dict:
    """The refinement's bound and normalized error with the simulator's own noise as the model."""
    from actsense.engine.run.refined import _starts, subtask_contacts
    from actsense.primitives.refinement import cramer_rao, pose_error, refine, target_covariance

    sim = task.spec.backend.body
    sub = task.subtasks[run._subtask]
    contacts = subtask_contacts(task, sub, run.accepted)
    use_normals = sub.inference.measurement.friction <= 0.0
    ref = refine(sub.model, sub.space, _starts(run.belief), contacts, sim.point_noise, sim.normal_noise, use_normals)
    if ref is None or ref.covariance is None:
        return {}
    truth = sub.space.from_full_poses(run.true_pose[None])[0]
    crb = cramer_rao(sub.model, sub.space, truth, contacts, sim.point_noise, sim.normal_noise, ref.normals_used)
    e = pose_error(sub.space, ref.estimate, truth, sub.model.yaw_symmetries)
    out = {"nees_sim": float(e @ np.linalg.solve(ref.covariance, e))}
    if crb is not None and task.target is not None:
        out["crb_target_sim_m"] = float(np.sqrt(np.trace(target_covariance(sub.space, truth, task.target, crb))))
    return out


def run_one(job: tuple) -> dict:
    """(config name, task path, overrides, seed) -> the run's figures."""
    from actsense.engine.run.compose import make_run

    name, path, overrides, seed = job
    task = _task(path, tuple(overrides))
    run = make_run(task, seed, log_path=None)
    res = run.run().to_dict()
    ref = res["refined"] or {}
    out = {
        "config": name,
        "seed": seed,
        "localized": res["localized"],
        "filter_error_m": res["target_error_m"],
        "actions": res["actions"],
        "noise_alarms": res["noise_alarms"],
        "tolerance": task.spec.tolerance.radius,
        "dim": task.subtasks[run._subtask].space.dim,
        **{k: ref.get(k) for k in ("target_error_m", "target_std_m", "crb_target_m", "nees", "contacts")},
    }
    if ref and task.spec.backend.kind == "sim":
        out.update(_true_noise_refit(run, task))
    return out


def _ci(x: np.ndarray) -> str:
    x = x[np.isfinite(x)]
    if x.size < 2:
        return "n/a"
    half = 1.96 * x.std(ddof=1) / np.sqrt(x.size)
    return f"{x.mean():.3f} ± {half:.3f}"


def _q(x: np.ndarray) -> str:
    x = x[np.isfinite(x)]
    return "n/a" if not x.size else " / ".join(f"{v:.2f}" for v in np.percentile(x, [10, 50, 90]))


def report_refine(runs: list[dict]) -> None:
    print("refined vs filter target error (mm, paired, mean ± 95 % CI), ratios p10 / p50 / p90, NEES vs chi^2_D")
    for name in dict.fromkeys(r["config"] for r in runs):
        rs = [r for r in runs if r["config"] == name and r["target_error_m"] is not None]
        if not rs:
            continue
        f = np.array([r["filter_error_m"] for r in rs]) * 1000
        g = np.array([r["target_error_m"] for r in rs]) * 1000
        loc = np.array([r["localized"] for r in rs])
        crb = np.array([r["crb_target_m"] or np.nan for r in rs]) * 1000
        crb_sim = np.array([r.get("crb_target_sim_m", np.nan) for r in rs]) * 1000
        d = rs[0]["dim"]
        nees = np.array([np.nan if r["nees"] is None else r["nees"] for r in rs])
        nees_sim = np.array([r.get("nees_sim", np.nan) for r in rs])
        q95 = chi2.ppf(0.95, d)
        print(f"\n{name}: {len(rs)} runs ({int(loc.sum())} localized), D = {d}")
        print(f"  filter error        {_ci(f)} mm   refined error {_ci(g)} mm   refined - filter {_ci(g - f)} mm")
        print(f"  localized only      refined - filter {_ci(g[loc] - f[loc])} mm")
        print(f"  refined better in   {int(np.sum(g < f))} of {len(rs)} runs")
        print(f"  CRB (task sigmas)   {_ci(crb)} mm; error / CRB {_q(g / crb)}")
        print(f"  CRB (sim's noise)   {_ci(crb_sim)} mm; error / CRB {_q(g / crb_sim)}")
        for label, x in (("task sigmas", nees), ("sim's noise", nees_sim)):
            x = x[np.isfinite(x)]
            if x.size:
                print(
                    f"  NEES ({label}) mean {_ci(x)} (chi^2_{d}: {d}), share above chi^2 95 % {np.mean(x > q95):.2f} "
                    f"(0.05), p10/p50/p90 {_q(x)} (chi^2: {' / '.join(f'{v:.2f}' for v in chi2.ppf([0.1, 0.5, 0.9], d))})"
                )


def report_noise(runs: list[dict]) -> None:
    print(
        f"{'configuration':32s} {'runs':>4s} {'loc':>4s} {'wrong>tol':>9s} {'wrong>2tol':>10s} {'refusals':>8s} "
        f"{'actions':>7s}"
    )
    for name in dict.fromkeys(r["config"] for r in runs):
        rs = [r for r in runs if r["config"] == name]
        loc = [r for r in rs if r["localized"]]
        wrong = sum(r["filter_error_m"] > r["tolerance"] for r in loc)
        wrong2 = sum(r["filter_error_m"] > 2 * r["tolerance"] for r in loc)
        refused = sum(r["noise_alarms"] > 0 for r in rs)
        acts = np.mean([r["actions"] for r in rs])
        print(f"{name:32s} {len(rs):4d} {len(loc):4d} {wrong:9d} {wrong2:10d} {refused:8d} {acts:7.1f}")


def jobs(part: str, seeds: range, only: list[str] | None) -> list[tuple]:
    out = []
    if part == "refine":
        for name, (path, sets) in TASKS.items():
            if only is None or name in only:
                out += [(name, str(path), sets, s) for s in seeds]
    else:
        path = str(ROOT / "tasks" / "table2" / "cylinder_box.yaml")
        for noise, sets in NOISE.items():
            for check in (False, True):
                name = f"cylinder_box sim {noise} {'check' if check else 'no check'}"
                if only is None or name in only:
                    out += [(name, path, MATCHED + sets + (CHECK if check else []), s) for s in seeds]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", choices=("refine", "noise"), default="refine")
    ap.add_argument("--seeds", default="0:40")
    ap.add_argument("--only", nargs="*", default=None)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--json", default=None)
    ap.add_argument("--report", default=None, help="print the tables of a saved --json and stop")
    a = ap.parse_args(argv)
    if a.report:
        text = Path(a.report).read_text()
        if a.report.endswith(".jsonl"):
            runs = [json.loads(line) for line in text.splitlines() if line.strip()]
            data = {"part": "refine" if "cylinder_box sim" not in runs[0]["config"] else "noise", "runs": runs}
        else:
            data = json.loads(text)
        (report_refine if data["part"] == "refine" else report_noise)(data["runs"])
        return 0
    lo, hi = (int(v) for v in a.seeds.split(":"))
    todo = jobs(a.part, range(lo, hi), a.only)
    runs = []
    partial = Path(a.json + ".partial.jsonl") if a.json else None
    with ProcessPoolExecutor(a.workers) as pool:
        for r in pool.map(run_one, todo):  # each run kept as it ends: a long study can be read midway
            runs.append(r)
            if partial is not None:
                with partial.open("a") as f:
                    f.write(json.dumps(r) + "\n")
    if a.json:
        Path(a.json).write_text(json.dumps({"part": a.part, "seeds": a.seeds, "runs": runs}, indent=1))
    (report_refine if a.part == "refine" else report_noise)(runs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
