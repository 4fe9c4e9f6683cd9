"""Golden runs: every bundled task x 3 seeds on its own backend, the fig8 graph on the physics
probe, and one run over the TCP link, reduced to what a run did (moves, observations,
estimates, arcs, result). A refactor proves itself by reproducing them exactly.

Record (only when behaviour is meant to change, with the reason in the commit message):
    python tests/golden/golden.py record [--missing]   # --missing: only the cases the file lacks (a new task)
Check (tests/test_golden.py does this):
    python tests/golden/golden.py check [NAME...]

The runs are reproduced to the last bit only on the machine and library versions that recorded
them (the CPU and the generation LLVM names it by, Python, numpy, scipy, numba, llvmlite,
trimesh, pybullet): elsewhere the last digits differ (numba compiles for the host CPU; numpy's
and BLAS's kernels depend on the CPU and the release), a touch's decision can flip on them, and
the runs part ways. A CPU's model name alone does not tell generations apart ("AMD EPYC" is
several, with and without AVX-512), so the generation is part of the machine. The file keeps one
record per machine, ``records/<cpu>-<generation>.json`` (the machine and its runs), and the
check compares against the record of this machine. ``record`` writes this machine's record: run it on the commit
before a change (its behaviour proven by another machine's record, or by the commit's own tests),
then check the change against it. A machine with no record is told so instead of compared.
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
RECORDS = Path(__file__).resolve().parent / "records"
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


def records() -> dict[str, dict]:
    """Every stored record by file name: {"machine": ..., "runs": {case name: digest}}."""
    return {p.name: json.loads(p.read_text()) for p in sorted(RECORDS.glob("*.json"))}


def record_path(here: dict | None = None) -> Path:
    """Where this machine's record is (or would be) stored: named by its CPU."""
    here = here or machine()
    slug = "".join(c if c.isalnum() else "-" for c in f"{here['cpu']} {here['host']} {here['arch']}".lower())
    return RECORDS / ("-".join(w for w in slug.split("-") if w) + ".json")


def this_machine_record() -> dict | None:
    """The stored record made on this machine with these library versions (None: none is)."""
    here = machine()
    return next((r for r in records().values() if r["machine"] == here), None)


def load() -> dict:
    """This machine's recorded runs, else those of the first record (to read, not to compare)."""
    rec = this_machine_record() or next(iter(records().values()), None)
    return rec["runs"] if rec else {}


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _host() -> str | None:
    """The CPU generation numba compiles for (LLVM's name for the host: znver3, znver4, ...)."""
    try:
        import llvmlite.binding
    except ImportError:
        return None
    return str(llvmlite.binding.get_host_cpu_name())


def machine() -> dict:
    """What the runs' last digits depend on: the CPU, Python and the numeric libraries."""
    from importlib.metadata import PackageNotFoundError, version

    out = {"cpu": _cpu(), "host": _host(), "arch": platform.machine(), "python": platform.python_version()}
    for name in LIBRARIES:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = None
    return out


def other_machine() -> str | None:
    """Why this machine cannot reproduce a recorded run bit for bit (None: a record is its own)."""
    if this_machine_record() is not None:
        return None
    here = machine()
    stored = [r["machine"] for r in records().values()]
    if not stored:
        return "no golden runs are recorded"
    near = min(stored, key=lambda m: sum(m.get(k) != here.get(k) for k in here))
    diff = ", ".join(f"{k} {near.get(k)} there, {here.get(k)} here" for k in here if near.get(k) != here.get(k))
    return f"the golden runs were recorded on other machines (the nearest: {diff})"


def record(missing_only: bool = False) -> None:
    """Run every case and store them as this machine's record (``missing_only``: only the cases
    its record lacks, a new task's, keeping every recorded one as it is)."""
    mine = this_machine_record()
    if missing_only and mine is None and records():
        raise SystemExit(f"cannot add to the golden runs: {other_machine()}; record them all here first")
    runs = dict(mine["runs"]) if missing_only and mine else {}
    for case in cases():
        if case["name"] in runs:
            continue
        runs[case["name"]] = run_case(case)
        print(case["name"], runs[case["name"]]["end"]["final_state"], len(runs[case["name"]]["steps"]), flush=True)
    RECORDS.mkdir(exist_ok=True)
    record_path().write_text(json.dumps({"machine": machine(), "runs": runs}, indent=1, sort_keys=True) + "\n")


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
