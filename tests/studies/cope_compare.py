"""Issue 22: the same logged touches given to python-cope's Scaling Series (6 DOF) and to ours.

For each 6-DOF run log (simulator; made here from TASK.yaml and the seeds, or read from --logs)
and each k in --ks (3, 5, 8), the first k contacts of the run are given to

- theirs: python-cope's ``RunImprovedScalingSeries`` (``cope/particlelib.py``), run by the peer's
  own Python (``cope_peer.py``), the measurements as it takes them ([point, normal], world frame,
  metres, the unit normal out of the part, as its ``CalculateDistanceFace`` compares it with the
  mesh's face normals), its prior the space's ranges: one region about the middle of the ranges,
  half-widths the largest translation and the largest rotation half-range (its region has one
  width for the three translations and one for the three rotations), its other settings those of
  its example ``examples/test_touch_based_estimation.py``; numpy's global generator seeded per
  case with the run's seed;
- ours (a): the run's own estimate after its k-th contact, from the run log's action record;
- ours (b): the run's particle filter (``primitives/inference.ParticleFilter``, the subtask's own
  settings and particle count) fed only those k contacts, no misses, from a uniform draw over the
  same space (``ParticleBelief.uniform``), the run's seed's inference stream.

Success: the target within 5 mm of the true target and the rotation within 2 degrees (geodesic),
minding the part's symmetries (turns about the object z axis, ``ObjectModel.yaw_symmetries``).
One line per run, then the table: counts, Wilson 95 % intervals, seconds per estimate (theirs and
(b): CPU seconds in their process; (a): the run clock's update seconds up to the k-th contact, the
cost model).

    python tests/studies/cope_compare.py TASK.yaml --set ... --seeds 500:540 --workers 2 \\
        --logs /tmp/logs --cope /tmp/python-cope --cope-python /tmp/cope_venv/bin/python

The log runs must stay in one 6-DOF subtask for their first max(k) contacts (a case that does not
is reported and left out). docs/peer-cope.md has the commands, the peer's commit and the results.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
PEER = HERE / "cope_peer.py"
GET_PEER = (
    "python-cope is not here: git clone https://github.com/dinhhuy2109/python-cope /tmp/python-cope, "
    "a venv with numpy scipy trimesh matplotlib, then --cope /tmp/python-cope --cope-python VENV/bin/python"
)
SIX = ("x", "y", "z", "roll", "pitch", "yaw")
#: python-cope's example settings (examples/test_touch_based_estimation.py)
PEER_PARAMS = {
    "M": 6,
    "prune": 0.8,
    "pos_err": 2e-3,
    "nor_err": 5.0 / 180.0 * math.pi,
    "sigma_desired": (2e-6 * np.eye(6)).tolist(),
    "hash_units": 100,
}
TARGET_TOL_M = 0.005
ANGLE_TOL_RAD = math.radians(2.0)

_TASKS: dict = {}


def load(path: str, sets: tuple[str, ...]):
    """The task (loaded once per process) with its kernels prepared."""
    key = (path, sets)
    if key not in _TASKS:
        from actsense.engine.build.loader import load_task
        from actsense.engine.run.prepare import prepare_task

        task = load_task(path, list(sets))[0]
        prepare_task(task)
        _TASKS[key] = task
    return _TASKS[key]


def make_log(job: tuple[str, tuple[str, ...], int, str]) -> str:
    """(task, overrides, seed, log path): run it in the simulator, its log written there."""
    from actsense.engine.run.compose import make_run

    path, sets, seed, log = job
    if not Path(log).exists():
        tmp = Path(log).with_suffix(".part")
        make_run(load(path, sets), seed, log_path=tmp).run()
        tmp.rename(log)
    return log


# ---- the conversion ------------------------------------------------------------------------


def contact_steps(rec) -> list:
    """The run's contacts its filter used, in order: ``Step``s whose observation is a contact and
    whose update was not refused (a refused one never reached our belief either)."""
    out = []
    for s in rec.steps:
        act = rec.actions.get(s.i)
        if s.obs.contact and act is not None and act.belief.refused is None:
            out.append(s)
    return out


def peer_measurement(step) -> list[np.ndarray]:
    """A logged contact as python-cope takes it: [point (3,), normal (3,)], world frame, metres,
    the unit normal pointing out of the part (the logged z_P and z_n)."""
    p = np.asarray(step.obs.point, dtype=float)
    n = np.asarray(step.obs.normal, dtype=float)
    return [p, n / np.linalg.norm(n)]


def peer_prior(space) -> tuple[np.ndarray, np.ndarray]:
    """The space's ranges as python-cope's initial region: (centre (4, 4), sigma0 (6, 6)).

    Its region is the box of half-width delta_trans about the centre's translation and delta_rot
    about its rotation vector, with delta the square root of sigma0's largest diagonal entry per
    block (``ScalingSeries``): here the largest half-range of x, y, z and of roll, pitch, yaw."""
    from actsense.primitives.transforms import pose_matrices

    mid = space.full_poses(((space.low + space.high) / 2.0)[None, :])[0]
    half = {d: (h - lo) / 2.0 for d, lo, h in zip(space.dofs, space.low, space.high)}
    dt = max(half.get(d, 0.0) for d in SIX[:3])
    dr = max(half.get(d, 0.0) for d in SIX[3:])
    return pose_matrices(mid[None])[0], np.diag([dt * dt] * 3 + [dr * dr] * 3)


# ---- scoring -------------------------------------------------------------------------------


def rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """Geodesic angle (rad) between two (3, 3) rotations."""
    c = (np.trace(Ra.T @ Rb) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def score(T_est: np.ndarray, T_true: np.ndarray, target: np.ndarray, turns: list[float]) -> dict:
    """Target error (m) and rotation error (rad) of an estimate (4, 4) against the truth (4, 4),
    the best over the part's symmetries (turns about the object z axis, the identity included):
    ``ok`` when both are within tolerance under one of them."""
    best = None
    for t in [0.0, *[k * u for u in turns for k in range(1, int(round(2 * math.pi / u)))]]:
        c, s = math.cos(t), math.sin(t)
        S = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
        T = T_est @ S
        err = float(np.linalg.norm((T[:3, :3] - T_true[:3, :3]) @ target + T[:3, 3] - T_true[:3, 3]))
        ang = rotation_angle(T[:3, :3], T_true[:3, :3])
        row = {"target_m": err, "angle_rad": ang, "ok": err <= TARGET_TOL_M and ang <= ANGLE_TOL_RAD}
        if best is None or (row["ok"], -err - ang) > (best["ok"], -best["target_m"] - best["angle_rad"]):
            best = row
    return best


# ---- ours: the filter replayed offline ---------------------------------------------------


def replay(task, subtask: str, steps, seed: int) -> tuple[np.ndarray, float]:
    """The subtask's particle filter fed ``steps`` (their moves and observations) from a uniform
    draw over its space, the seed's inference stream -> (the estimate's (6,) pose, CPU s)."""
    from actsense.engine.backends.world import seeded_streams
    from actsense.primitives.belief import ParticleBelief
    from actsense.primitives.context import Evidence, NullClock, RunContext

    sub = task.subtasks[subtask]
    t0 = time.process_time()
    rng = seeded_streams(seed)["inference"]
    belief = ParticleBelief.uniform(sub.space, sub.particles, rng)
    ctx = RunContext(NullClock(), None, [])
    memory = sub.inference.enter_subtask(sub.inference.start_run())
    for s in steps:
        ctx.evidence.append(Evidence(s.move, s.obs))
        belief = sub.inference.update(belief, s.move, s.obs, ctx, rng, memory).belief
    pose = belief.estimate_pose()
    return pose, time.process_time() - t0


def case(job: tuple[str, tuple[str, ...], str, tuple[int, ...]]) -> dict:
    """One run log: its k-contact cases for the peer, ours (a) and (b) scored."""
    from actsense.engine.runlog.recording import read_recording, task_fingerprint
    from actsense.primitives.transforms import pose_matrices

    path, sets, log, ks = job
    task = load(path, sets)
    rec = read_recording(log)
    if rec.start.task_fingerprint != task_fingerprint(task):
        raise SystemExit(f"{log}:1:1: not a run of {path} with these --set overrides (task_fingerprint differs)")
    T_true = pose_matrices(np.asarray(rec.start.true_pose, dtype=float)[None])[0]
    target = np.asarray(task.target, dtype=float)
    turns = [t for t in task.object_model.yaw_symmetries if t > 0]
    steps = contact_steps(rec)
    out = {"log": log, "seed": rec.seed, "contacts": len(steps), "k": {}}
    for k in ks:
        first = steps[:k]
        subs = {s.subtask for s in first}
        if len(first) < k or len(subs) != 1:
            out["k"][k] = {"skipped": f"{len(first)} contacts" if len(first) < k else f"subtasks {sorted(subs)}"}
            continue
        name = first[0].subtask
        space = task.subtasks[name].space
        if tuple(space.dofs) != SIX:
            out["k"][k] = {"skipped": f"space {space.name} is not 6-DOF"}
            continue
        act = rec.actions[first[-1].i]
        est_a = space.full_poses(np.array([[act.belief.estimate[d] for d in space.dofs]]))[0]
        ours_a = score(pose_matrices(est_a[None])[0], T_true, target, turns)
        ours_a["mass_within"] = act.belief.mass_within
        ours_a["actions"] = first[-1].i
        ours_a["cpu_s"] = sum(rec.actions[i].timing.update_s for i in range(1, first[-1].i + 1) if i in rec.actions)
        est_b, cpu_b = replay(task, name, first, rec.seed)
        ours_b = score(pose_matrices(est_b[None])[0], T_true, target, turns) | {"cpu_s": cpu_b}
        centre, sigma0 = peer_prior(space)
        peer_case = {
            "id": f"{rec.seed}:{k}",
            "seed": int(rec.seed),
            "measurements": [[v.tolist() for v in peer_measurement(s)] for s in first],
            "centre": centre.tolist(),
            "sigma0": sigma0.tolist(),
        }
        out["k"][k] = {"ours_a": ours_a, "ours_b": ours_b, "peer_case": peer_case, "T_true": T_true.tolist()}
    out["target"] = target.tolist()
    out["turns"] = turns
    return out


# ---- theirs ----------------------------------------------------------------------------------


def read_rows(files) -> dict:
    """{case id: row} of cope_peer.py's JSONL outputs (a later row of an id wins)."""
    rows = [json.loads(line) for f in files for line in Path(f).read_text().splitlines() if line.strip()]
    return {r["id"]: r for r in rows}


def run_peer(cope: Path, python: str, mesh, cases: list[dict], params: dict, workers: int, tmp: Path) -> dict:
    """python-cope on every case not already in ``tmp``'s outputs (a stopped stage resumes,
    with any number of workers), split over ``workers`` processes of the peer's Python ->
    {case id: {"estimate", "error", "cpu_s"}}."""
    rows = read_rows(sorted(tmp.glob("peer_out_*.jsonl")))
    todo = [c for c in cases if c["id"] not in rows]
    chunks = [todo[i::workers] for i in range(workers)]
    procs = []
    for j, chunk in enumerate(c for c in chunks if c):
        spec = tmp / f"peer_cases_{j}.json"
        spec.write_text(
            json.dumps(
                {
                    "mesh": {"vertices": mesh.vertices.tolist(), "faces": mesh.faces.tolist()},
                    "params": params,
                    "cases": chunk,
                }
            )
        )
        out = tmp / f"peer_out_{j}.jsonl"
        procs.append(subprocess.Popen([python, str(PEER), "--cope", str(cope), str(spec), str(out)]))
    for p in procs:
        if p.wait() != 0:
            raise SystemExit(f"{PEER}: the peer's run failed (exit {p.returncode})")
    return read_rows(sorted(tmp.glob("peer_out_*.jsonl")))


# ---- the table -------------------------------------------------------------------------------


def cell(oks: list[bool]) -> str:
    from actsense.engine.experiments.stats import wilson

    n, s = len(oks), sum(oks)
    lo, hi = wilson(s, n)
    return f"{s}/{n} [{lo:.2f}, {hi:.2f}]" if n else "-"


def table(results: list[dict], ks: tuple[int, ...]) -> str:
    """Per k: the cases the peer ran, theirs and ours (a), (b) on those same cases; then ours
    over every case (the same when the peer ran them all)."""
    lines = [
        "| k | theirs (python-cope) | ours (a) the run | ours (b) k contacts only | "
        "s per estimate: theirs CPU / (a) run clock / (b) CPU | ours (a) / (b), every case |",
        "|---|---|---|---|---|---|",
    ]
    for k in ks:
        every = [r["k"][k] for r in results if "ours_a" in r["k"].get(k, {})]
        rows = [c for c in every if "theirs" in c]
        mean = lambda key: np.mean([r[key]["cpu_s"] for r in rows]) if rows else float("nan")  # noqa: E731
        lines.append(
            f"| {k} | {cell([r['theirs']['ok'] for r in rows])} | {cell([r['ours_a']['ok'] for r in rows])} | "
            f"{cell([r['ours_b']['ok'] for r in rows])} | "
            f"{mean('theirs'):.2f} / {mean('ours_a'):.2f} / {mean('ours_b'):.2f} | "
            f"{cell([r['ours_a']['ok'] for r in every])} / {cell([r['ours_b']['ok'] for r in every])} |"
        )
    return "\n".join(lines)


def medians(results: list[dict], ks: tuple[int, ...]) -> str:
    """Per k, on the cases the peer ran: each side's median target error (mm) and rotation
    error (deg)."""
    lines = ["| k | theirs mm / deg | ours (a) mm / deg | ours (b) mm / deg |", "|---|---|---|---|"]
    for k in ks:
        rows = [r["k"][k] for r in results if "theirs" in r["k"].get(k, {}) and "ours_a" in r["k"][k]]
        cells = []
        for side in ("theirs", "ours_a", "ours_b"):
            got = [c[side] for c in rows if "target_m" in c[side]]
            if not got:
                cells.append("-")
                continue
            mm = 1000 * np.median([g["target_m"] for g in got])
            deg = math.degrees(np.median([g["angle_rad"] for g in got]))
            cells.append(f"{mm:.1f} / {deg:.1f}")
        lines.append(f"| {k} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def attach_peer(results: list[dict], peer: dict) -> None:
    """Score the peer's rows ({case id: row}) into ``results``; a case without a row stays
    without ``theirs`` (the peer was stopped before it)."""
    for r in results:
        for c in r["k"].values():
            if "peer_case" not in c or c["peer_case"]["id"] not in peer:
                continue
            p = peer[c["peer_case"]["id"]]
            if p["estimate"] is None:
                c["theirs"] = {"ok": False, "error": p["error"], "cpu_s": p["cpu_s"]}
            else:
                T = np.asarray(p["estimate"], dtype=float)
                c["theirs"] = score(T, np.asarray(c["T_true"]), np.asarray(r["target"]), r["turns"])
                c["theirs"]["cpu_s"] = p["cpu_s"]


def line(r: dict) -> str:
    """One run: its contacts and, per k, each side's target and rotation errors."""

    def side(c: dict, name: str) -> str:
        if name not in c:
            return f"{name} not run"
        if "target_m" not in c[name]:
            return f"{name} error"
        return f"{name} {c[name]['target_m'] * 1000:.1f} mm {math.degrees(c[name]['angle_rad']):.1f} deg"

    parts = [
        f"k={k}: " + (c["skipped"] if "skipped" in c else " ".join(side(c, n) for n in ("theirs", "ours_a", "ours_b")))
        for k, c in r["k"].items()
    ]
    return f"seed {r['seed']}: {r['contacts']} contacts; " + "; ".join(parts)


def parse_seeds(text: str) -> list[int]:
    a, _, b = text.partition(":")
    return list(range(int(a), int(b))) if b else [int(a)]


def peer_rows(args, results: list[dict], sets: tuple[str, ...], params: dict) -> dict:
    """The peer's rows: read from --peer-out files, else run (in --peer-dir when given)."""
    if args.peer_out:
        return read_rows(args.peer_out)
    cases = [c["peer_case"] for r in results for c in r["k"].values() if "peer_case" in c]
    mesh, workers = load(args.task, sets).object_model.mesh, args.peer_workers or args.workers
    if args.peer_dir:
        args.peer_dir.mkdir(parents=True, exist_ok=True)
        return run_peer(args.cope, args.cope_python, mesh, cases, params, workers, args.peer_dir)
    with tempfile.TemporaryDirectory(prefix="cope_compare_") as tmp:
        return run_peer(args.cope, args.cope_python, mesh, cases, params, workers, Path(tmp))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("task", help="a task whose run stays in one 6-DOF subtask")
    ap.add_argument("--set", action="append", default=[], dest="sets", metavar="PATH=VALUE")
    ap.add_argument("--seeds", default="500:540", help="A:B (B excluded) or one seed")
    ap.add_argument("--ks", default="3,5,8")
    ap.add_argument("--workers", type=int, default=2, choices=(1, 2))
    ap.add_argument("--logs", type=Path, help="folder of the run logs: read when there, made otherwise")
    ap.add_argument("--cope", type=Path, help="python-cope checkout (the folder holding cope/)")
    ap.add_argument("--cope-python", default=sys.executable, help="Python with the peer's packages")
    ap.add_argument("--cope-M", type=int, default=PEER_PARAMS["M"], help="peer's particles per neighbourhood")
    ap.add_argument("--json", type=Path, help="write every case here")
    ap.add_argument(
        "--peer-out",
        type=Path,
        action="append",
        default=[],
        help="score the peer's rows from this JSONL file of cope_peer.py (repeatable) instead of running it",
    )
    ap.add_argument("--no-peer", action="store_true", help="stop after our side (with --json: written there)")
    ap.add_argument("--peer-workers", type=int, choices=(1, 2), help="processes of the peer (default --workers)")
    ap.add_argument("--peer-dir", type=Path, help="keep the peer's cases and rows here; a rerun resumes them")
    ap.add_argument("--ours", type=Path, help="our side from this --json of an earlier run instead of computing it")
    args = ap.parse_args(argv)
    if not args.no_peer and (args.cope is None or not (args.cope / "cope" / "particlelib.py").exists()):
        print(GET_PEER)
        return 2
    ks = tuple(int(k) for k in args.ks.split(","))
    sets = tuple(args.sets)
    seeds = parse_seeds(args.seeds)
    logdir = args.logs or Path(tempfile.mkdtemp(prefix="cope_compare_logs_"))
    logdir.mkdir(parents=True, exist_ok=True)
    logs = [str(logdir / f"{Path(args.task).stem}-seed{s}.jsonl") for s in seeds]
    if args.ours:  # our side as an earlier --json wrote it (k keys come back as strings)
        results = json.loads(args.ours.read_text())["results"]
        for r in results:
            r["k"] = {int(k): c for k, c in r["k"].items()}
    else:
        with ProcessPoolExecutor(args.workers) as pool:  # before this process loads a task (no fork of its kernels)
            list(pool.map(make_log, [(args.task, sets, s, log) for s, log in zip(seeds, logs)]))
            results = list(pool.map(case, [(args.task, sets, log, ks) for log in logs]))
    params = dict(PEER_PARAMS, M=args.cope_M)
    if args.json:  # our side first: the peer's stage is the long one
        args.json.write_text(json.dumps({"task": args.task, "sets": sets, "results": results}, default=float))
    if args.no_peer and not args.peer_out:
        return 0
    attach_peer(results, peer_rows(args, results, sets, params))
    for r in results:
        print(line(r))
    print()
    print(table(results, ks))
    print()
    print(medians(results, ks))
    errors = sum(1 for r in results for c in r["k"].values() if c.get("theirs", {}).get("error"))
    skipped = sum(1 for r in results for c in r["k"].values() if "skipped" in c)
    print(f"peer errors: {errors}; cases left out: {skipped}; logs in {logdir}")
    if args.json:
        args.json.write_text(
            json.dumps({"task": args.task, "sets": sets, "params": params, "results": results}, default=float)
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
