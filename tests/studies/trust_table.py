"""The trust table of issue 21 ("never confidently wrong"): every bundled task on its own backend
and the procedural test families in the fig8 graph, each as written and with verification, the
physics rows at 0.5x, 1x and 2x the friction their filters assume, the same seeds both ways;
per row: runs, localized, within tolerance, beyond twice it (and its seeds), worst error,
calibration against the task's ``at_least``, mean actions and time (cost-model clock: a seed gives
the same run anywhere), and what verification costs, paired by seed.

    python tests/studies/trust_table.py --workers 2 --json trust.json
    python tests/studies/trust_table.py --seeds 2 --only t_slot             # two seeds per row
    python tests/studies/trust_table.py --verified-only --json verified.json   # e.g. on another checkout
    python tests/studies/trust_table.py --report trust.json.partial.jsonl      # the table of the runs so far

Each run's row is appended to ``<json>.partial.jsonl`` as it ends. A task that has no verified
twin among the bundled files gets one built from its own YAML (tests/studies/verified_variant.py).
The simulator models no friction (its normal is the face's, plus noise): friction is varied on
the physics rows only.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
TASKS = ROOT / "tasks"
sys.path[:0] = [str(HERE), str(HERE.parent)]

from procedural_parts import FAMILIES, TARGETS, write_families, write_parts  # noqa: E402
from trials import run_one, wilson  # noqa: E402
from verified_variant import write_verified  # noqa: E402

SIM_DIRS = ("table2", "table3", "fig8", "examples")
# bundled verified files and the bundled task each verifies
BUNDLED_TWINS = {"fig8/v_block_decoupled": "fig8/v_block_verified", "table2/v_block": "table2/v_block_verified"}
FIG8 = TASKS / "fig8" / "v_block_decoupled.yaml"
FIG8_VERIFIED = TASKS / "fig8" / "v_block_verified.yaml"
FIG8_PHYSICS = TASKS / "physics" / "fig8_v_block_decoupled.yaml"
REACHABLE = ["subtasks.S2.actions.face_touches.reachable=true"]
REACHABLE_V = ["subtasks.V.actions.face_touches.reachable=true"]
PHYSICS_PARTS = ("t_slot_block", "stepped_block")  # the two parts the stop rule was wrong on
FRICTION_FACTORS = (0.5, 1.0, 2.0)
# seeds per row by what a run costs: the cheap rows get more seeds, the slow ones fewer, so that
# the whole matrix (over 1,000 runs) fits in about an hour of two shared cores (docs/trust.md)
SEEDS = {"sim": {"cheap": 44, "normal": 16, "slow": 8}, "physics": {"cheap": 12, "normal": 6, "slow": 4}}
TIERS = {
    "table2/v_block": "cheap",
    "table3/v_block_act_reason": "cheap",
    "table3/v_block_random": "cheap",
    "fig8/v_block_decoupled": "cheap",
    "fig8/v_block_flat": "slow",
    "fig8 graph, cut_out_plate": "slow",
    "fig8 graph, bored_block": "slow",
    "physics/v_block": "cheap",
    "physics/solid_rectangle": "cheap",
    "physics/fig8_v_block_decoupled": "slow",
    "physics fig8 graph, t_slot_block": "slow",
    "physics fig8 graph, stepped_block": "slow",
}


@dataclass
class Family:
    """One row of the table: a task (or a part in the fig8 graph) on one backend, as written and
    verified; ``mus`` the probe's true friction values (physics only; None on the simulator)."""

    name: str
    backend: str
    plain: tuple[str, list[str]]
    verified: tuple[str, list[str]]
    mus: list[float | None] = field(default_factory=lambda: [None])


def assumed_mu(path: Path) -> float:
    """The friction a physics task's filters assume (every particle_filter's ``friction``, which
    must agree)."""
    data = yaml.safe_load(path.read_text())
    mus = {
        float(sub["inference"]["particle_filter"].get("friction", 0.0))
        for sub in data["subtasks"].values()
        if isinstance(sub.get("inference"), dict) and "particle_filter" in sub["inference"]
    }
    mus.discard(0.0)  # S1's sweeps on the bounding cylinder model no friction
    if len(mus) != 1:
        raise SystemExit(
            f"{path}: field 'subtasks.*.inference.particle_filter.friction': expected one assumed mu, found {sorted(mus)}"
        )
    return mus.pop()


def families(work: Path) -> list[Family]:
    """Every row of the matrix; procedural meshes and generated verified variants go to ``work``."""
    out = []
    variants = work / "variants"
    for d in SIM_DIRS:
        for p in sorted((TASKS / d).glob("*.yaml")):
            key = f"{d}/{p.stem}"
            if key in BUNDLED_TWINS.values():
                continue  # the verified twin of another row
            twin = TASKS / f"{BUNDLED_TWINS[key]}.yaml" if key in BUNDLED_TWINS else write_verified(p, variants / d)
            out.append(Family(key, "sim", (str(p), []), (str(twin), [])))
    for p in sorted((TASKS / "physics").glob("*.yaml")):
        mu = assumed_mu(p)
        twin = write_verified(p, variants / "physics")
        out.append(
            Family(f"physics/{p.stem}", "physics", (str(p), []), (str(twin), []), [f * mu for f in FRICTION_FACTORS])
        )
    parts = {n: (str(m), FAMILIES[n][1]) for n, m in write_families(work / "parts").items()}
    parts.update({n: (str(m), TARGETS[n]) for n, m in write_parts(work / "parts").items()})
    for name, (mesh, target) in parts.items():
        part = [f"object.mesh={mesh}", f"object.target={list(target)}"]
        out.append(Family(f"fig8 graph, {name}", "sim", (str(FIG8), part), (str(FIG8_VERIFIED), part)))
        if name == "t_slot_block":
            out.append(
                Family(
                    "fig8 graph, t_slot_block reachable",
                    "sim",
                    (str(FIG8), part + REACHABLE),
                    (str(FIG8_VERIFIED), part + REACHABLE + REACHABLE_V),
                )
            )
    fig8_physics_verified = str(write_verified(FIG8_PHYSICS, variants / "physics"))
    mu = assumed_mu(FIG8_PHYSICS)
    for name in PHYSICS_PARTS:
        mesh, target = parts[name]
        part = [f"object.mesh={mesh}", f"object.target={list(target)}"]
        out.append(
            Family(
                f"physics fig8 graph, {name}",
                "physics",
                (str(FIG8_PHYSICS), part),
                (fig8_physics_verified, part),
                [f * mu for f in FRICTION_FACTORS],
            )
        )
    return out


def run_job(job: dict) -> dict:
    """One run of the matrix -> its row (trials.run_one's digest and the job's keys); a run that
    raises is a row too, with its traceback, so the study goes on and the table shows it."""
    sets = list(job["overrides"]) + ([f"backend.physics.friction={job['mu']}"] if job["mu"] is not None else [])
    c0 = time.process_time()
    try:
        row = run_one((job["file"], sets, job["seed"], 1.0))
    except Exception as exc:  # noqa: BLE001 - a crash is a result of the study, reported per run
        row = {
            "localized": False,
            "final_state": "error",
            "target_error_m": None,
            "actions": 0,
            "time": {"total_s": float("nan")},
            "path": [],
            "reason": f"{type(exc).__name__}: {exc}",
            "traceback": traceback.format_exc(),
        }
    row.update({k: job[k] for k in ("family", "backend", "verified", "mu", "seed", "file", "overrides")})
    row["cpu_s"] = time.process_time() - c0
    return row


def seeds_of(fam: Family, first: int, count: int | None) -> list[int]:
    """The seeds of a row: ``count`` of them from ``first``, or as many as its cost tier gets."""
    n = count if count is not None else SEEDS[fam.backend][TIERS.get(fam.name, "normal")]
    return list(range(first, first + n))


def jobs_of(fams: list[Family], first: int, count: int | None, verified_only: bool) -> list[dict]:
    """Every run, ordered so that a study cut short holds about the same share of every row: by
    the seed's place in its row's seed list, a run and its verified twin next to each other."""
    jobs = []
    for fam in fams:
        seeds = seeds_of(fam, first, count)
        for mu in fam.mus:
            for i, seed in enumerate(seeds):
                for verified in (False, True):
                    if verified_only and not verified:
                        continue
                    path, sets = fam.verified if verified else fam.plain
                    jobs.append(
                        {
                            "family": fam.name,
                            "backend": fam.backend,
                            "verified": verified,
                            "mu": mu,
                            "seed": seed,
                            "file": path,
                            "overrides": sets,
                            "_order": (i + 0.5) / len(seeds),
                        }
                    )
    jobs.sort(key=lambda j: j["_order"])
    for j in jobs:
        del j["_order"]
    return jobs


def verification_counts(r: dict) -> tuple[int, int]:
    """(entries of a verification subtask, refutations) of one run, from its path."""
    path = r.get("path") or []
    is_v = [p.split(".")[-1].startswith("V") for p in path]
    entries = sum(is_v)
    refuted = sum(a and not b and q not in ("localized", "failed") for a, b, q in zip(is_v, is_v[1:], path[1:]))
    return entries, refuted


def _mm(v: float | None) -> str:
    return "-" if v is None else f"{1000 * v:.2f}"


def row_stats(rs: list[dict]) -> dict:
    tol = next((r["tolerance"] for r in rs if "tolerance" in r), None)
    at_least = next((r["at_least"] for r in rs if "at_least" in r), None)
    ok = [r for r in rs if r["localized"]]
    within = [r for r in ok if tol is not None and r["target_error_m"] <= tol]
    beyond = sorted((r for r in ok if r["target_error_m"] > 2 * tol), key=lambda r: r["seed"]) if tol else []
    times = np.array([r["time"]["total_s"] for r in rs], dtype=float)
    v = np.array([verification_counts(r) for r in rs]) if rs else np.zeros((0, 2))
    return {
        "runs": len(rs),
        "localized": len(ok),
        "within": len(within),
        "beyond_2x": [(r["seed"], round(1000 * r["target_error_m"], 2)) for r in beyond],
        "worst_m": max((r["target_error_m"] for r in ok), default=None),
        "calibration": len(within) / len(ok) if ok else None,
        "calibration_ci": wilson(len(within), len(ok)),
        "at_least": at_least,
        "actions_mean": float(np.mean([r["actions"] for r in rs])) if rs else float("nan"),
        "time_mean_s": float(np.nanmean(times)) if rs else float("nan"),
        "errors": [(r["seed"], r["reason"]) for r in rs if r["final_state"] == "error"],
        "refuted_mean": float(v[:, 1].mean()) if len(v) else 0.0,
        "tolerance": tol,
    }


def paired(plain: list[dict], verified: list[dict]) -> str:
    """verified - plain, on the seeds both ran: mean time +- its 95 % interval, mean actions."""
    base = {r["seed"]: r for r in plain}
    pairs = [(r, base[r["seed"]]) for r in verified if r["seed"] in base]
    if not pairs:
        return "-"
    dt = np.array([a["time"]["total_s"] - b["time"]["total_s"] for a, b in pairs])
    da = np.array([a["actions"] - b["actions"] for a, b in pairs])
    ci = 1.96 * dt.std(ddof=1) / np.sqrt(len(dt)) if len(dt) > 1 else 0.0
    return f"{dt.mean():+.1f} ± {ci:.1f} s, {da.mean():+.1f} act ({len(pairs)})"


def print_table(runs: list[dict]) -> dict:
    """The markdown table of ``runs`` (any subset of the matrix) -> the totals it ends with."""
    print(
        "| family | backend | true mu | verified | runs | localized | within tol | beyond 2x tol (seed: mm) "
        "| worst mm | calibration (95 % Wilson) vs at_least | mean actions | mean time s | refuted / run "
        "| verified − as written (paired) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    keys = list(dict.fromkeys((r["family"], r["backend"], r["mu"]) for r in runs))
    below, beyond, total, errors = [], [], 0, []
    for fam, backend, mu in keys:
        sel = [r for r in runs if (r["family"], r["backend"], r["mu"]) == (fam, backend, mu)]
        plain = [r for r in sel if not r["verified"]]
        for verified, rs in ((False, plain), (True, [r for r in sel if r["verified"]])):
            if not rs:
                continue
            s = row_stats(rs)
            total += s["runs"]
            cal = "-"
            if s["calibration"] is not None:
                lo, hi = s["calibration_ci"]
                flag = "" if s["calibration"] >= s["at_least"] else " **below**"
                cal = f"{s['calibration']:.3f} ({lo:.3f}-{hi:.3f}) vs {s['at_least']:g}{flag}"
                if flag:
                    below.append((fam, mu, verified))
            far = ", ".join(f"{seed}: {mm}" for seed, mm in s["beyond_2x"])
            beyond += [(fam, mu, verified, seed, mm) for seed, mm in s["beyond_2x"]]
            errors += [(fam, mu, verified, seed, why) for seed, why in s["errors"]]
            mu_s = "-" if mu is None else f"{mu:g}"
            print(
                f"| {fam} | {backend} | {mu_s} | {'yes' if verified else 'no'} | {s['runs']} | {s['localized']} "
                f"| {s['within']} | {len(s['beyond_2x'])}{' (' + far + ')' if far else ''} | {_mm(s['worst_m'])} "
                f"| {cal} | {s['actions_mean']:.1f} | {s['time_mean_s']:.1f} | {s['refuted_mean']:.2f} "
                f"| {paired(plain, rs) if verified else ''} |"
            )
    print(
        "\n| backend | verified | runs | localized | within tol | beyond tol | beyond 2x tol | failed | mean actions |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for backend in dict.fromkeys(r["backend"] for r in runs):
        for verified in (False, True):
            rs = [r for r in runs if r["backend"] == backend and r["verified"] == verified]
            if not rs:
                continue
            ok = [r for r in rs if r["localized"]]
            w = sum(r["target_error_m"] <= r["tolerance"] for r in ok)
            far = sum(r["target_error_m"] > 2 * r["tolerance"] for r in ok)
            print(
                f"| {backend} | {'yes' if verified else 'no'} | {len(rs)} | {len(ok)} | {w} | {len(ok) - w} | {far} "
                f"| {len(rs) - len(ok)} | {np.mean([r['actions'] for r in rs]):.1f} |"
            )
    print(f"\n{total} runs; rows with calibration below at_least: {below or 'none'}")
    print(f"localized beyond 2x the tolerance (family, mu, verified, seed, mm): {beyond or 'none'}")
    if errors:
        print(f"runs that raised (family, mu, verified, seed, error): {errors}")
    return {"runs": total, "below": below, "beyond_2x": beyond, "errors": errors}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--first-seed", type=int, default=200, help="every row's seeds start here")
    ap.add_argument("--seeds", type=int, default=None, help="seeds per row (default: by the row's cost, SEEDS)")
    ap.add_argument("--only", nargs="*", default=None, help="keep the families whose name holds one of these")
    ap.add_argument("--verified-only", action="store_true", help="run the verified variants only")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", default=None, help="write every run here (and <json>.partial.jsonl as they end)")
    ap.add_argument(
        "--work", default=None, help="folder for the parts and verified variants (default: a temporary one)"
    )
    ap.add_argument("--report", default=None, help="print the table of a (partial) JSONL or JSON of runs and stop")
    a = ap.parse_args(argv)
    if a.report:
        text = Path(a.report).read_text()
        runs = (
            json.loads(text)["runs"]
            if a.report.endswith(".json")
            else [json.loads(x) for x in text.splitlines() if x.strip()]
        )
        print_table(runs)
        return 0
    with tempfile.TemporaryDirectory(prefix="trust_table_") as tmp:
        fams = families(Path(a.work or tmp))
        if a.only:
            fams = [f for f in fams if any(o in f.name for o in a.only)]
        jobs = jobs_of(fams, a.first_seed, a.seeds, a.verified_only)
        print(f"{len(fams)} families, {len(jobs)} runs on {a.workers} workers", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        runs = []
        partial = open(a.json + ".partial.jsonl", "w") if a.json else None
        with ProcessPoolExecutor(a.workers) as pool:
            futures = [pool.submit(run_job, j) for j in jobs]
            for n, fut in enumerate(as_completed(futures), 1):
                r = fut.result()
                runs.append(r)
                if partial:
                    partial.write(json.dumps(r, default=float) + "\n")
                    partial.flush()
                err = "-" if r["target_error_m"] is None else f"{1000 * r['target_error_m']:.2f} mm"
                print(
                    f"[{n}/{len(jobs)} {time.perf_counter() - t0:.0f} s] {r['family']} mu={r['mu']} "
                    f"verified={r['verified']} seed {r['seed']}: {r['final_state']} {err}",
                    file=sys.stderr,
                    flush=True,
                )
    order = {(j["family"], j["mu"], j["verified"], j["seed"]): i for i, j in enumerate(jobs)}
    runs.sort(key=lambda r: order[(r["family"], r["mu"], r["verified"], r["seed"])])
    totals = print_table(runs)
    print(f"wall {time.perf_counter() - t0:.0f} s, CPU {sum(r['cpu_s'] for r in runs):.0f} s in the workers")
    if a.json:
        Path(a.json).write_text(json.dumps({"runs": runs, "totals": totals}, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
