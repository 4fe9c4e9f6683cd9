"""Compiling the numba kernels in other processes (``compiled.compile_in_processes``): they fill
the same disk cache one process would, a process that fails or is killed leaves no broken cache
(this process compiles what it left), and ``prepare_task`` says so in its one-line notice."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from actsense.primitives.geometry import compiled

pytestmark = pytest.mark.skipif(not compiled.enabled(), reason="numba not importable or disabled")

ROOT = Path(__file__).resolve().parent.parent
#: three short kernels (about a second each to compile)
KERNELS = ("chord", "arc", "yaw_frame")

#: in a fresh process: the kernels named, compiled here (serial) or in 2 processes (parallel) or
#: only warmed (load); -> for every dispatcher touched, its machine-code versions, cache hits and
#: misses, the kernels of failed processes, and the versions the processes and this one say
#: they compiled
SCRIPT = r"""
import json, sys
from actsense.primitives.geometry import compiled
mode, kernels = sys.argv[1], tuple(sys.argv[2:])
failed, in_processes = [], 0
if mode in ("parallel", "parallel-load"):
    job = compiled.compile_in_processes(kernels, 2)
    failed, in_processes = job.wait(load=mode == "parallel-load"), job.compiled
elif mode == "serial":
    compiled.warm_up(kernels=kernels)
if mode != "parallel":
    compiled.warm_up(kernels=kernels)
loops = compiled._loops()
stats = {}
for name in dir(loops):
    fn = getattr(loops, name)
    if hasattr(fn, "signatures") and fn.signatures:
        s = fn.stats
        stats[name] = [len(fn.signatures), sum(s.cache_hits.values()), sum(s.cache_misses.values())]
here = compiled.compiled_here()
print(json.dumps({"stats": stats, "failed": failed, "in_processes": in_processes, "here": here}))
"""


def _run(mode: str, cache: Path, kernels=KERNELS, timeout=600) -> dict:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT, mode, *kernels], env=env, capture_output=True, text=True, timeout=timeout
    )
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def _cache_files(cache: Path) -> set[str]:
    """The cache's index and machine-code files (numba's ``.nbi`` / ``.nbc``), by name."""
    return {p.name for p in cache.rglob("*") if p.suffix in (".nbi", ".nbc")}


def test_partition_is_disjoint_balanced_and_complete():
    kernels = compiled.group_kernels(compiled.GROUPS)
    assert set(kernels) == {k for g in compiled.GROUPS for k in compiled.GROUP_KERNELS[g]}
    for n in (1, 2, 3, 20):
        parts = compiled.partition(kernels, n)
        assert len(parts) == min(n, len(kernels)) and all(parts)
        flat = [k for p in parts for k in p]
        assert sorted(flat) == sorted(kernels)  # each kernel in exactly one subset
    both = compiled.group_kernels(("geometry", "decision"))
    two = compiled.partition(both, 2)
    first, second = sorted(both, key=compiled.alone_cost)[-2:]
    assert [first in p for p in two] != [second in p for p in two]  # the two longest apart
    # balanced: no kernel moved out of the fuller subset would end both sooner
    for parts in (two, compiled.partition(compiled.group_kernels(("geometry",)), 2)):
        loads = compiled.partition_costs(parts)
        high = max(loads)
        fuller = parts[loads.index(high)]
        for k in fuller:
            moved = [tuple(x for x in p if x != k) + ((k,) if p is not fuller else ()) for p in parts]
            assert max(compiled.partition_costs(moved)) >= high - 1e-9, (parts, k)
    # a helper family is counted once: the kernels that share it cost less together than alone
    assert sum(compiled.partition_costs([("sweep", "signed")])) < compiled.alone_cost("sweep") + compiled.alone_cost(
        "signed"
    )
    assert compiled.partition_costs([("sweep",), ("signed",)]) == [
        compiled.alone_cost("sweep"),
        compiled.COMPILE_COST["signed"],
    ]
    with pytest.raises(ValueError, match="unknown kernel groups"):
        compiled.group_kernels(("geometry", "nope"))
    with pytest.raises(ValueError, match="unknown kernels"):
        compiled.warm_up(kernels=("nope",))


def test_parallel_compile_leaves_the_cache_a_serial_one_does(tmp_path):
    serial, parallel = tmp_path / "serial", tmp_path / "parallel"
    s = _run("serial", serial)
    p = _run("parallel", parallel)
    assert p["failed"] == [] and p["stats"] == {} and p["here"] == 0  # the parent compiled nothing itself
    assert _cache_files(parallel) == _cache_files(serial) and _cache_files(serial)
    # each side says what it compiled: every version, counted as numba counts its cache misses
    assert s["here"] == sum(misses for _, _, misses in s["stats"].values()) > 0
    assert p["in_processes"] >= s["here"]
    # a later process loads every kernel from either cache, compiling none: the same versions
    after_serial, after_parallel = _run("load", serial), _run("load", parallel)
    assert after_parallel["stats"] == after_serial["stats"]
    assert set(after_parallel["stats"]) == set(s["stats"])
    for versions, hits, misses in after_parallel["stats"].values():
        assert misses == 0 and hits == versions >= 1
    assert after_serial["here"] == after_parallel["here"] == 0
    again = _run("parallel", parallel)  # processes that only load say they compiled nothing
    assert again["failed"] == [] and again["in_processes"] == 0


def test_waiting_with_load_loads_each_share_here_as_its_process_ends(tmp_path):
    """``wait(load=True)``: this process holds every kernel's machine code when it returns, all
    of it loaded from what the processes stored (nothing compiled here)."""
    cache = tmp_path / "numba"
    r = _run("parallel-load", cache)
    assert r["failed"] == [] and r["in_processes"] > 0 and r["here"] == 0
    assert set(r["stats"]) >= {"_chord", "_arc_prepare", "_arc_finish", "_yaw_frame_rows"}
    for versions, hits, misses in r["stats"].values():
        assert misses == 0 and hits == versions >= 1


def test_a_failing_process_is_reported_and_its_kernels_compiled_here(tmp_path, monkeypatch):
    monkeypatch.setattr(compiled, "_WORKER", "import sys; sys.exit(1)")
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "numba"))
    job = compiled.compile_in_processes(KERNELS, 2)
    assert job.processes == 2
    assert sorted(job.wait()) == sorted(KERNELS)
    assert not _cache_files(tmp_path / "numba")


def test_a_process_of_another_package_copy_fails_rather_than_filling_another_cache(tmp_path, monkeypatch):
    """A compiling process that imported a different copy of actsense exits with an error (its
    machine code would be keyed by that copy's files, useless to this process)."""
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "numba"))
    monkeypatch.setattr(compiled, "__file__", str(tmp_path / "elsewhere" / "compiled.py"))
    job = compiled.compile_in_processes(("chord",), 2)
    assert job.wait() == ["chord"]
    assert not _cache_files(tmp_path / "numba")


def test_a_killed_process_leaves_no_broken_cache(tmp_path):
    """Processes killed part way, and an index whose machine-code file is gone: a later process
    compiles what is missing, never fails, and leaves a complete cache."""
    cache = tmp_path / "numba"
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    kill = r"""
import sys, time
from actsense.primitives.geometry import compiled
job = compiled.compile_in_processes(tuple(sys.argv[2:]), 2)
time.sleep(float(sys.argv[1]))
for p in job._procs:
    p.kill()
print(job.wait())
"""
    for delay in (0.5, 2.0):  # during the workers' imports, then during their compiles
        out = subprocess.run(
            [sys.executable, "-c", kill, str(delay), *KERNELS], env=env, capture_output=True, text=True
        )
        assert out.returncode == 0, out.stderr
    first = _run("serial", cache)  # whatever the killed processes left: loads or compiles
    assert set(first["stats"]) >= {"_chord", "_arc_prepare", "_arc_finish", "_yaw_frame_rows"}
    data = sorted(p for p in cache.rglob("*.nbc") if "_chord" in p.name)
    assert data
    data[0].unlink()  # the index still names it
    again = _run("load", cache)
    assert again["stats"]["_chord"][2] == 1  # recompiled, the rest loaded
    assert all(m == 0 for n, (_, _, m) in again["stats"].items() if n != "_chord")
    final = _run("load", cache)
    assert all(m == 0 for _, _, m in final["stats"].values())


def test_prepare_task_compiles_in_processes_and_the_notice_says_so(tmp_path, monkeypatch):
    """With the group's marker missing, prepare_task starts the compiling processes (here failing
    ones), says in its notice how many and that it compiled their kernels itself, and writes the
    marker; a notice without processes says nothing of them."""
    from actsense.engine.build.loader import load_task
    from actsense.engine.run import prepare

    task = load_task(ROOT / "tasks" / "table2" / "v_block.yaml", ["subtasks.S.particles=2000"])[0]
    monkeypatch.setattr(prepare, "_numba_marker", lambda group="geometry": tmp_path / f"marker-{group}")
    monkeypatch.setattr(compiled, "_WORKER", "import sys; sys.exit(1)")
    started = []
    real = compiled.compile_in_processes
    monkeypatch.setattr(compiled, "compile_in_processes", lambda k, n: started.append((k, n)) or real(k, n))
    monkeypatch.setattr(prepare, "_WARM", set())
    out = io.StringIO()
    r = prepare.prepare_task(task, out=out, processes=2)
    text = out.getvalue()
    assert started == [(compiled.GROUP_KERNELS["geometry"], 2)]
    assert "the numba geometry kernels (in 2 processes)" in text
    assert "a compiling process failed:" in text and "compiled here" in text and text.count("\n") == 1
    assert r["compiled"] and r["processes"] == 2 and (tmp_path / "marker-geometry").exists()
    # one process: no processes started, none named
    (tmp_path / "marker-geometry").unlink()
    monkeypatch.setattr(prepare, "_WARM", set())
    started.clear()
    out = io.StringIO()
    r = prepare.prepare_task(task, out=out, processes=1)
    assert started == [] and "processes" not in out.getvalue() and "the numba geometry kernels" in out.getvalue()
    assert r["processes"] == 1
    # the decision group alone is one kernel: compiled here, not in one other process
    gain = load_task(ROOT / "tasks" / "table3" / "v_block_entropy.yaml")[0]
    out = io.StringIO()
    r = prepare.prepare_task(gain, out=out, processes=2)
    assert started == [] and "the numba decision kernels (once" in out.getvalue() and r["processes"] == 1


def test_compile_processes_follows_the_environment_and_the_spare_cores(monkeypatch):
    monkeypatch.setenv("ACTSENSE_COMPILE_PROCESSES", "1")
    assert compiled.compile_processes() == 1
    monkeypatch.setenv("ACTSENSE_COMPILE_PROCESSES", "3")
    assert compiled.compile_processes() == 3
    monkeypatch.delenv("ACTSENSE_COMPILE_PROCESSES")
    for cores, load, n in ((1, 0.0, 1), (2, 0.0, 2), (2, 1.4, 2), (2, 1.6, 1), (8, 7.0, 2), (8, 7.6, 1)):
        monkeypatch.setattr(os, "cpu_count", lambda c=cores: c)
        monkeypatch.setattr(os, "getloadavg", lambda x=load: (x, x, x))
        assert compiled.compile_processes() == n, (cores, load)


def test_stop_ends_the_processes(monkeypatch):
    monkeypatch.setattr(compiled, "_WORKER", "import time; time.sleep(120)")
    job = compiled.compile_in_processes(KERNELS, 2)
    job.stop()
    assert all(p.poll() is not None for p in job._procs)
    assert sorted(job.wait(timeout=5)) == sorted(KERNELS)  # killed: failed


def test_prepare_task_stops_the_processes_when_it_fails(tmp_path, monkeypatch):
    """An error (or Ctrl-C) while the geometry loads ends the compiling processes with it."""
    from actsense.engine.build.loader import load_task
    from actsense.engine.run import prepare

    task = load_task(ROOT / "tasks" / "table2" / "v_block.yaml", ["subtasks.S.particles=2000"])[0]
    monkeypatch.setattr(prepare, "_numba_marker", lambda group="geometry": tmp_path / f"marker-{group}")
    monkeypatch.setattr(prepare, "_WARM", set())
    monkeypatch.setattr(compiled, "_WORKER", "import time; time.sleep(120)")
    jobs = []
    real = compiled.compile_in_processes
    monkeypatch.setattr(compiled, "compile_in_processes", lambda k, n: jobs.append(real(k, n)) or jobs[-1])
    model = next(iter(task.subtasks.values())).model

    def interrupted(kind, res=None):
        raise KeyboardInterrupt

    monkeypatch.setattr(model, "geometry", interrupted)
    with pytest.raises(KeyboardInterrupt):
        prepare.prepare_task(task, out=io.StringIO(), processes=2)
    assert len(jobs) == 1 and all(p.poll() is not None for p in jobs[0]._procs)
    assert not (tmp_path / "marker-geometry").exists()


def test_a_missing_marker_with_every_kernel_ready_says_nothing_was_compiled(tmp_path, monkeypatch):
    """numba's cache already holds the kernels (a program called them without ``prepare_task``,
    as this session's start did) but the group's marker is missing: the notice names the group,
    then says none was compiled, and "compiled" is False, whether this process loads them
    or compiling processes do (each reports the versions it compiled: none)."""
    from actsense.engine.build.loader import load_task
    from actsense.engine.run import prepare

    task = load_task(ROOT / "tasks" / "table2" / "v_block.yaml", ["subtasks.S.particles=2000"])[0]
    monkeypatch.setattr(prepare, "_numba_marker", lambda group="geometry": tmp_path / f"marker-{group}")
    jobs = []
    real = compiled.compile_in_processes
    monkeypatch.setattr(compiled, "compile_in_processes", lambda k, n: jobs.append(real(k, n)) or jobs[-1])
    for processes in (1, 2):
        (tmp_path / "marker-geometry").unlink(missing_ok=True)
        monkeypatch.setattr(prepare, "_WARM", set())
        out = io.StringIO()
        r = prepare.prepare_task(task, out=out, processes=processes)
        text = out.getvalue()
        assert "the numba geometry kernels" in text and text.count("\n") == 1, text
        assert text.rstrip().endswith("(the numba kernels were ready: none compiled)"), text
        assert not r["compiled"] and (tmp_path / "marker-geometry").exists()
    assert len(jobs) == 1 and jobs[0].processes == 2 and jobs[0].compiled == 0


#: in a fresh process on this session's cache: each kernel warmed in turn -> the loops Python
#: calls (numba's Python wrapper built) that it gave a machine-code version to
LOOPS_SCRIPT = r"""
import json, sys
from actsense.primitives.geometry import compiled
loops = compiled._loops()
def called():
    return {n for n in dir(loops) if getattr(getattr(loops, n), "signatures", None)
            and not getattr(loops, n).targetoptions.get("no_cpython_wrapper")}
seen, out = set(), {}
for kernel in compiled.CACHED_LOOPS:
    compiled.warm_up(kernels=(kernel,))
    now = called()
    out[kernel] = sorted(now - seen)
    seen = now
print(json.dumps(out))
"""


def test_cached_loops_are_the_loops_each_kernel_compiles():
    out = subprocess.run([sys.executable, "-c", LOOPS_SCRIPT], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    found = json.loads(out.stdout.strip().splitlines()[-1])
    assert set(compiled.CACHED_LOOPS) == set(compiled._WARM_CALLS)
    assert found == {k: sorted(v) for k, v in compiled.CACHED_LOOPS.items()}


CACHED_SCRIPT = r"""
import sys
from actsense.primitives.geometry import compiled
if sys.argv[1] == "warm":
    compiled.warm_up(kernels=("chord",))
print(compiled.cached(("chord",)), compiled.cached(("chord", "arc")))
"""


def test_cached_says_what_numbas_disk_cache_holds_for_this_machine(tmp_path, monkeypatch):
    """Empty, then filled (for chord only), then with chord's machine code deleted; and, here,
    a cache written by a computer of another CPU."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"))

    def ask(mode):
        out = subprocess.run([sys.executable, "-c", CACHED_SCRIPT, mode], env=env, capture_output=True, text=True)
        assert out.returncode == 0, out.stderr
        return out.stdout.split()

    assert ask("ask") == ["False", "False"]
    assert ask("warm") == ["True", "False"]
    assert ask("ask") == ["True", "False"]  # another process finds them
    for data in (tmp_path / "numba").rglob("*_chord-*.nbc"):
        data.unlink()
    assert ask("ask") == ["False", "False"]
    compiled.warm_up(kernels=("chord",))  # this session's cache
    assert compiled.cached(("chord",))
    from numba.core.registry import cpu_target

    codegen = cpu_target.target_context.codegen()
    monkeypatch.setattr(codegen, "magic_tuple", lambda: ("another-os", "another-cpu", ""))
    assert not compiled.cached(("chord",))


def test_a_marker_without_the_machine_code_compiles_and_says_so(tmp_path, monkeypatch):
    """The group's marker is there but numba's cache does not hold its kernels (emptied, or
    written by another computer): prepare_task compiles them in processes and its notice says
    so, as on a first use."""
    from actsense.engine.build.loader import load_task
    from actsense.engine.run import prepare

    task = load_task(ROOT / "tasks" / "table2" / "v_block.yaml", ["subtasks.S.particles=2000"])[0]
    monkeypatch.setattr(prepare, "_numba_marker", lambda group="geometry": tmp_path / f"marker-{group}")
    (tmp_path / "marker-geometry").write_text("compiled\n")
    monkeypatch.setattr(prepare, "_WARM", set())
    monkeypatch.setattr(compiled, "_WORKER", "import sys; sys.exit(1)")
    started = []
    real = compiled.compile_in_processes
    monkeypatch.setattr(compiled, "compile_in_processes", lambda k, n: started.append((k, n)) or real(k, n))
    out = io.StringIO()
    assert prepare.prepare_task(task, out=out, processes=2)["compiled"] is False  # loaded: this cache holds them
    assert started == [] and "numba" not in out.getvalue()  # (the geometry may be built, said)
    monkeypatch.setattr(prepare, "_WARM", set())
    monkeypatch.setattr(compiled, "cached", lambda kernels: False)
    out = io.StringIO()
    prepare.prepare_task(task, out=out, processes=2)
    assert started == [(compiled.GROUP_KERNELS["geometry"], 2)]
    assert "compiling the numba geometry kernels (in 2 processes)" in out.getvalue()
