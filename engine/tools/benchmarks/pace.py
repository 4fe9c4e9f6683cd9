"""`actsense benchmark pace`: the figures a user feels, each against its target, in one command.

Rows (each a figure, its target and the ratio of the two, > 1 where the target is not met):

- contact update: one ``ParticleFilter.update`` of 20,000 particles after a contact,
  feature_part, grid kernels (`benchmark geometry`'s pipeline), median ms;
- decision: one entropy-minimization decision (50 candidates x 100 hypotheses x 1,000
  particles), grid kernels, median s;
- grid nearest against trimesh: queries per second of the grid's nearest face over
  ``trimesh.proximity.closest_point`` on feature_part, 10,000 points;
- first compile: the compiled kernels compiled in a fresh process with an empty numba cache as
  ``prepare_task`` does it (in ``compiled.compile_processes()`` processes, then ``warm_up``;
  what a first run on a fresh install waits for), median s of ``--repeats`` such processes: the
  geometry kernels every task uses, and those with the decision's fused pass (a task whose
  selector computes a gain);
- time to the first move: a fresh process from its start to the first move sent by a
  ``tasks/table2/v_block.yaml`` run (imports, task, caches warm), median s;
- warm run: `actsense run tasks/table2/v_block.yaml --seed 1` in a fresh process, wall, caches
  warm, median s;
- with ``--suite``: the test command of the README (`pytest -q -n auto`), wall s;
- with ``--table2``: the Table 2 bench (4 tasks x 20 seeds) with ``--workers 1`` (three times:
  its spread run to run) and with the default workers, wall s.

Every figure is wall time on this machine as it is now: the load average is printed with them,
and a figure taken while other work shares the cores is not the machine's. So is this machine's
own speed, before and after (``machine_ms``: a fixed pure-Python loop and a fixed numpy loop, the
same work on every machine and day): a shared or virtual machine's speed drifts by tens of per
cent within an hour, and a figure measured while those loops ran slow is slow for the machine, not
for the code. Only paired, alternated runs (``benchmark runs --against``) compare two versions.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from actsense.engine.tools.benchmarks.base import CHECKOUT, Benchmark, add_json_arguments, median_seconds, wants_json

ROOT = CHECKOUT
RUN_TASK = ROOT / "tasks" / "table2" / "v_block.yaml"

#: (key, what, unit, target, "max": the figure must stay at or below the target / "min": at or above)
TARGETS = (
    ("contact_update_ms", "contact update, 20,000 particles, feature_part, grid", "ms", 8.0, "max"),
    ("decision_s", "entropy-min decision, 50 x 100 x 1,000, grid", "s", 0.5, "max"),
    ("grid_nearest_x", "grid nearest face against trimesh, 10,000 points", "x", 3000.0, "min"),
    ("first_compile_s", "first compile, geometry kernels (empty numba cache)", "s", 3.0, "max"),
    ("first_compile_decision_s", "first compile, + decision kernels (a task with a gain)", "s", 3.0, "max"),
    ("first_move_s", "fresh process to the first move of a v_block run", "s", None, "max"),
    ("warm_run_s", "`actsense run` of a v_block task, warm caches", "s", 1.5, "max"),
    ("suite_s", "test suite, `pytest -q -n auto`", "s", 180.0, "max"),
    ("table2_serial_s", "Table 2 bench, --workers 1 (median of 3)", "s", None, "max"),
    ("table2_serial_spread", "Table 2 bench, --workers 1: (max - min) / median of 3", "", 0.05, "max"),
    ("table2_parallel_s", "Table 2 bench, default workers", "s", 30.0, "max"),
)

#: a fresh process: from its start (``ACTSENSE_T0``, the parent's clock before the launch) to
#: the first move the run sends, on the same clock (time.time: both processes read it)
_FIRST_MOVE = """
import os, sys, time
from actsense.engine.build.loader import load_task
from actsense.engine.run.compose import compose_run
from actsense.engine.run.listeners import Listener
from actsense.engine.run.plan import RunPlan

class FirstMove(Listener):
    seen = None
    def on_move(self, run, move):
        if FirstMove.seen is None:
            FirstMove.seen = time.time()

task, _ = load_task(sys.argv[1])
compose_run(RunPlan(task, 1, listeners=(FirstMove(),))).run()
print(FirstMove.seen - float(os.environ["ACTSENSE_T0"]))
"""


def _checked(cmd: list[str], env: dict | None, what: str, ok: tuple[int, ...] = (0,)) -> subprocess.CompletedProcess:
    """``cmd`` in a fresh process from the repository's root; an exit status not in ``ok`` is
    one ActsenseError naming what was timed and the process's last line of stderr."""
    out = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, **(env or {})}, cwd=ROOT)
    if out.returncode not in ok:
        from actsense.engine.errors import ActsenseError

        last = (out.stderr.strip().splitlines() or ["no output"])[-1]
        raise ActsenseError(f"benchmark pace: {what} failed (exit {out.returncode}): {last}")
    return out


def _python(code: str, env: dict | None = None, args: tuple = ()) -> str:
    out = _checked([sys.executable, "-c", code, *args], env, "a fresh process")
    return out.stdout.strip().splitlines()[-1]


def _wall(cmd: list[str], what: str, ok: tuple[int, ...] = (0,)) -> float:
    t0 = time.perf_counter()
    _checked(cmd, None, what, ok)
    return time.perf_counter() - t0


#: the first compile as ``prepare_task`` does it: in ``compile_processes()`` processes (when
#: more than 1) while this one imports numba, loading each process's kernels as it ends, then
#: ``warm_up`` here (the rest); prints the seconds
_FIRST_COMPILE = """
import sys, time
from actsense.primitives.geometry import compiled
groups = tuple(sys.argv[1:])
t0 = time.perf_counter()
n = compiled.compile_processes()
compiling = compiled.compile_in_processes(compiled.group_kernels(groups), n) if n > 1 and compiled.ENABLED else None
compiled.enabled()
if compiling is not None:
    compiling.wait(load=True)
compiled.warm_up(groups)
print(time.perf_counter() - t0)
"""


def first_compile_s(groups: tuple[str, ...]) -> float:
    """The kernels of ``groups`` compiled in a fresh process with an empty numba cache, as
    ``prepare_task`` compiles them (``compiled.compile_processes()`` processes)."""
    with tempfile.TemporaryDirectory(prefix="actsense-pace-") as tmp:
        return float(_python(_FIRST_COMPILE, {"NUMBA_CACHE_DIR": tmp, "ACTSENSE_CACHE_DIR": tmp}, groups))


def first_move_s(repeats: int) -> float:
    """Median over ``repeats`` fresh processes (after one that warms the caches)."""
    times = []
    for k in range(repeats + 1):
        t = float(_python(_FIRST_MOVE, {"ACTSENSE_T0": repr(time.time())}, (str(RUN_TASK),)))
        if k:
            times.append(t)
    return statistics.median(times)


def warm_run_s(repeats: int) -> float:
    with tempfile.TemporaryDirectory(prefix="actsense-pace-") as tmp:
        cmd = [sys.executable, "-m", "actsense.engine.cli.main", "run", str(RUN_TASK), "--seed", "1", "--quiet"]
        cmd += ["--log", str(Path(tmp) / "run.jsonl")]
        _wall(cmd, "actsense run")  # the caches warm
        return statistics.median(_wall(cmd, "actsense run") for _ in range(repeats))


def table2_s(workers: int | None, out: Path) -> float:
    """The Table 2 bench (its four tasks, 20 seeds each), wall s; logs and results under ``out``."""
    tasks = sorted(str(p) for p in (ROOT / "tasks" / "table2").glob("*.yaml") if "verified" not in p.name)
    cmd = [sys.executable, "-m", "actsense.engine.cli.main", "bench", *tasks, "--seeds", "20", "--quiet"]
    cmd += ["--log-dir", str(out), "--results", str(out / "results.csv")]
    if workers is not None:
        cmd += ["--workers", str(workers)]
    # exit 1 (the CLI's EXIT_NOT_LOCALIZED): a trial ended unlocalized (the random selector's
    # budget, say), which is a result of the bench, not a failure of its timing
    return _wall(cmd, "the Table 2 bench", ok=(0, 1))


def machine_ms(repeats: int = 5) -> dict:
    """This machine's speed now: median ms of a fixed pure-Python loop and of a fixed numpy loop
    (exponential, product and sum of 20,000 values, 50 times)."""
    import numpy as np

    a = np.linspace(-1.0, 1.0, 20_000)
    b = np.empty_like(a)

    def python_loop() -> None:
        x = 0
        for i in range(300_000):
            x += i * i

    def numpy_loop() -> None:
        for _ in range(50):
            np.exp(a, out=b)
            np.multiply(b, a, out=b)
            b.sum()

    return {
        "python_ms": median_seconds(python_loop, repeats) * 1e3,
        "numpy_ms": median_seconds(numpy_loop, repeats) * 1e3,
    }


def run_pace(repeats: int = 3, suite: bool = False, table2: bool = False) -> dict:
    import numpy as np

    from actsense.engine.tools.benchmarks.geometry import bundled_meshes
    from actsense.engine.tools.benchmarks.kernel import run_geometry_benchmark
    from actsense.engine.tools.benchmarks.pipeline import run_pipeline_benchmark

    feature = next(m for m in bundled_meshes() if m.stem == "feature_part")
    load = os.getloadavg()[0]
    machine_before = machine_ms()
    fig: dict[str, float | None] = {k: None for k, *_ in TARGETS}
    pipe = run_pipeline_benchmark(feature, np.random.default_rng(0))
    fig["contact_update_ms"] = pipe["update"]["grid/contact"] * 1000
    fig["decision_s"] = (pipe.get("decision") or {}).get("grid")
    geo = run_geometry_benchmark([feature], sizes=(10_000,), rng=np.random.default_rng(0), ensure_large=False)
    fig["grid_nearest_x"] = geo["meshes"][0]["queries"][0]["nearest"].get("grid_x")
    geometry, both = [], []
    for _ in range(repeats):  # alternated: a drift of the machine's speed falls on both alike
        geometry.append(first_compile_s(("geometry",)))
        both.append(first_compile_s(("geometry", "decision")))
    fig["first_compile_s"] = statistics.median(geometry)
    fig["first_compile_decision_s"] = statistics.median(both)
    fig["first_move_s"] = first_move_s(repeats)
    fig["warm_run_s"] = warm_run_s(repeats)
    if suite:
        fig["suite_s"] = _wall([sys.executable, "-m", "pytest", "-q", "-n", "auto"], "the test suite")
    if table2:
        with tempfile.TemporaryDirectory(prefix="actsense-pace-") as tmp:
            serial = [table2_s(1, Path(tmp) / f"serial{k}") for k in range(3)]
            fig["table2_serial_s"] = statistics.median(serial)
            fig["table2_serial_spread"] = (max(serial) - min(serial)) / statistics.median(serial)
            fig["table2_parallel_s"] = table2_s(None, Path(tmp) / "parallel")
    return {
        "load_before": load,
        "load_after": os.getloadavg()[0],
        "cores": os.cpu_count(),
        "machine_before": machine_before,
        "machine_after": machine_ms(),
        "rows": rows_of(fig),
    }


def rows_of(fig: dict) -> list[dict]:
    """key -> figure (None: not measured) -> one row per ``TARGETS`` entry, with its ratio to the
    target (above 1: not met) and whether it is met (None without a target or a figure)."""
    rows = []
    for key, what, unit, target, sense in TARGETS:
        value = fig.get(key)
        ratio = None
        if value is not None and target:
            ratio = value / target if sense == "max" else (target / value if value > 0 else float("inf"))
        rows.append({"key": key, "what": what, "unit": unit, "value": value, "target": target, "sense": sense,
                     "ratio": ratio, "met": None if ratio is None else ratio <= 1.0})  # fmt: skip
    return rows


def format_pace(r: dict) -> str:
    lines = [
        f"the figures a user feels, against their targets ({r['cores']} cores, load average "
        f"{r['load_before']:.1f} before, {r['load_after']:.1f} after)",
    ]
    before, after = r.get("machine_before"), r.get("machine_after")
    if before and after:
        lines.append(
            f"this machine's speed (a fixed loop, median ms, before / after): pure Python "
            f"{before['python_ms']:.1f} / {after['python_ms']:.1f}, numpy {before['numpy_ms']:.1f} / "
            f"{after['numpy_ms']:.1f}; figures measured while these are slow are slow for the machine"
        )
    lines.append(f"  {'figure':58s} {'measured':>10s} {'target':>10s} {'ratio':>7s}")
    for row in r["rows"]:
        if row["value"] is None:
            continue
        sign = "<=" if row["sense"] == "max" else ">="
        target = "-" if row["target"] is None else f"{sign} {row['target']:g}"
        ratio = "-" if row["ratio"] is None else f"{row['ratio']:.2f}"
        met = "" if row["met"] is None else ("  met" if row["met"] else "  not met")
        v = row["value"]
        value = f"{v:,.0f} {row['unit']}" if abs(v) >= 1000 else f"{v:.3g} {row['unit']}"
        value = value.strip()
        lines.append(f"  {row['what']:58s} {value:>10s} {target:>10s} {ratio:>7s}{met}")
    lines.append("  ratio: measured / target (target / measured for a 'at least' row); above 1: not met")
    return "\n".join(lines)


def _arguments(p) -> None:
    p.add_argument("--repeats", type=int, default=3, help="fresh processes per start-up figure (median; default 3)")
    p.add_argument("--suite", action="store_true", help="also time the test suite (several minutes)")
    p.add_argument("--table2", action="store_true", help="also time the Table 2 bench, serial x3 and parallel")
    add_json_arguments(p)


def _run(args) -> int:
    r = run_pace(args.repeats, args.suite, args.table2)
    print(json.dumps(r, indent=2) if wants_json(args) else format_pace(r))
    return 0


BENCHMARK = Benchmark(
    "pace", "the figures a user feels (update, decision, first run, ...) against targets", _arguments, _run
)
