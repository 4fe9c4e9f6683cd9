"""Golden runs: every bundled task x 3 seeds on its own backend, the fig8 graph on the physics
probe, and one run over the TCP link, reduced to what a run did (moves, observations,
estimates, arcs, result). A refactor proves itself by reproducing them exactly.

Record (only when behaviour is meant to change, with the reason in the commit message):
    python tests/golden/golden.py record [--missing]   # --missing: only the cases the file lacks (a new task)
Check (tests/test_golden.py does this):
    python tests/golden/golden.py check [NAME...]

The runs are reproduced to the last bit on the machine and library versions that recorded them
(``machine.json``: the CPU, numpy, scipy, numba, llvmlite, trimesh, pybullet). Elsewhere the last
digits differ (numba compiles for the host CPU; numpy's and BLAS's kernels depend on the CPU and
the release), a touch's decision can flip on them, and the runs part ways: there the check says so
instead of comparing, and ``record`` on the commit before a change makes a baseline for that
machine.
"""

from __future__ import annotations

import contextlib
import io
import json
import platform
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
TASKS = ROOT / "tasks"
GOLDEN = Path(__file__).resolve().parent / "runs.json"
MACHINE = Path(__file__).resolve().parent / "machine.json"
LIBRARIES = ("numpy", "scipy", "numba", "llvmlite", "trimesh", "pybullet")
SEEDS = (0, 1, 2)
LINK_TASK = TASKS / "table2" / "v_block.yaml"
LINK_SEED = 4


def cases() -> list[dict]:
    """Every run the golden file holds: name, task (relative to the repo), seed, extra CLI words."""
    out = []
    for path in sorted(TASKS.rglob("*.yaml")):
        rel = str(path.relative_to(ROOT))
        for seed in SEEDS:
            out.append({"name": f"{rel}@{seed}", "task": rel, "seed": seed, "args": []})
    out.append(
        {
            "name": f"link:{LINK_TASK.relative_to(ROOT)}@{LINK_SEED}",
            "task": str(LINK_TASK.relative_to(ROOT)),
            "seed": LINK_SEED,
            "args": [],
            "link": True,
        }
    )
    return out


def digest(records: list[dict]) -> dict:
    """What a run did, from its log: the exact moves and observations, the estimates, the arcs, the end."""
    steps, arcs, end = [], [], None
    for r in records:
        kind = r.get("type")
        if kind == "executed":
            steps.append(
                {
                    "i": r["i"],
                    "subtask": r["subtask"],
                    "move": r["move"],
                    "observation": {k: v for k, v in r["observation"].items() if k != "info"},
                }
            )
        elif kind == "action":
            steps[-1]["estimate"] = r["belief"]["estimate"]
            steps[-1]["mass_within"] = r["belief"]["mass_within"]
        elif kind == "arc":
            arcs.append([r.get("from"), r.get("to")])
        elif kind == "fault":
            arcs.append(["fault", r.get("reason")])
        elif kind == "end":
            end = {
                k: r[k]
                for k in (
                    "localized",
                    "final_state",
                    "estimate",
                    "true_pose",
                    "target_error_m",
                    "actions",
                    "contacts",
                    "path",
                    "reason",
                )
            }
            end["time"] = {k: r["time"][k] for k in ("total_s", "execution_s")}
    return {"steps": steps, "arcs": arcs, "end": end}


def _records(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _cli(words: list[str]) -> int:
    from actsense.engine.cli.main import main

    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        return main(words)


def run_case(case: dict) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "run.jsonl"
        words = ["run", str(ROOT / case["task"]), "--seed", str(case["seed"]), "--quiet", "--log", str(log)]
        if case.get("link"):
            return _run_link(case, words, log)
        _cli(words + case["args"])
        return digest(_records(log))


def _run_link(case: dict, words: list[str], log: Path) -> dict:
    sys.path.insert(0, str(ROOT / "tests"))
    from serving import serving

    args = ["--driver", "sim", "--task", str(ROOT / case["task"]), "--seed", str(case["seed"])]
    with serving(args, ROOT) as (address, _):
        _cli(words + ["--backend", f"tcp://{address}"])
    return digest(_records(log))


def load() -> dict:
    return json.loads(GOLDEN.read_text())


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> dict:
    """What the runs' last digits depend on: the CPU, Python and the numeric libraries."""
    from importlib.metadata import PackageNotFoundError, version

    out = {"cpu": _cpu(), "arch": platform.machine(), "python": platform.python_version()}
    for name in LIBRARIES:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = None
    return out


def recorded_machine() -> dict | None:
    return json.loads(MACHINE.read_text()) if MACHINE.exists() else None


def other_machine() -> str | None:
    """Why this machine cannot reproduce the recorded runs bit for bit (None: it is theirs)."""
    want, here = recorded_machine(), machine()
    if want is None or want == here:
        return None
    diff = ", ".join(f"{k} {want.get(k)} there, {here.get(k)} here" for k in here if want.get(k) != here.get(k))
    return f"the golden runs were recorded on another machine ({diff})"


def record(missing_only: bool = False) -> None:
    """Run and store every case (``missing_only``: only the cases the file lacks, a new task's,
    keeping every recorded one as it is)."""
    runs = load() if missing_only and GOLDEN.exists() else {}
    if missing_only and runs and other_machine():
        raise SystemExit(f"cannot add to the golden runs: {other_machine()}")
    for case in cases():
        if case["name"] in runs:
            continue
        runs[case["name"]] = run_case(case)
        print(case["name"], runs[case["name"]]["end"]["final_state"], len(runs[case["name"]]["steps"]), flush=True)
    GOLDEN.write_text(json.dumps(runs, indent=1, sort_keys=True) + "\n")
    MACHINE.write_text(json.dumps(machine(), indent=1, sort_keys=True) + "\n")


def differences(name: str, got: dict, want: dict) -> list[str]:
    """Where ``got`` departs from ``want`` (empty when identical)."""
    out = []
    for i, (a, b) in enumerate(zip(got["steps"], want["steps"])):
        if a != b:
            keys = [k for k in b if a.get(k) != b.get(k)]
            out.append(f"{name}: step {i + 1} differs in {keys}")
            break
    if len(got["steps"]) != len(want["steps"]):
        out.append(f"{name}: {len(got['steps'])} steps, golden {len(want['steps'])}")
    for key in ("arcs", "end"):
        if got[key] != want[key]:
            out.append(f"{name}: {key} differs: {got[key]} != {want[key]}")
    return out


def main(argv: list[str]) -> int:
    if argv and argv[0] == "record":
        record(missing_only="--missing" in argv[1:])
        return 0
    want = load()
    names = argv[1:] or list(want)
    why = other_machine()
    if why:
        print(f"cannot check: {why}; record a baseline here on the commit before the change")
        return 2
    bad = []
    for case in cases():
        if case["name"] in names:
            bad += differences(case["name"], run_case(case), want[case["name"]])
    print("\n".join(bad) or f"{len(names)} golden runs identical")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
