"""Warm-up before the clock starts: compile the numba kernels, build (or load) every geometry
structure a task's subtasks query, so none of it is charged to a run.

``prepare_task(task)`` is called by ``compose_run`` before the run's clock exists; it is
idempotent and cheap once done (the structures are cached in memory and on disk). It also calls
every subtask's selector and inference scheme once on a tiny belief (``exercise``): numba
compiles a kernel per array layout and type, and only the real calls show which ones a task
needs. What is done only once per machine (compiling the kernels, building a mesh's exact
kernel and distance grids: seconds each, docs/performance.md) is announced in one line on stderr, so a
user knows why the first run waits.

A kernel group compiled for the first time is compiled in ``compiled.compile_processes()``
processes when the machine has cores to spare: they start before the geometry is loaded and
fill numba's disk cache, from which this process then loads the kernels (compiling here what a
failed process left); the notice says how many processes compiled.

Once per machine is tracked by a marker file in the geometry cache directory
(``ACTSENSE_CACHE_DIR``, default ``~/.cache/actsense``), keyed by the kernels' source, the numba
and Python versions and ``NUMBA_CACHE_DIR``; mesh structures by their own disk-cache files.
"""

from __future__ import annotations

import hashlib
import os
import platform
import sys
import time
import weakref
from pathlib import Path

import numpy as np

from actsense.primitives.actions import Observation
from actsense.primitives.belief import ParticleBelief
from actsense.primitives.context import Evidence, NullClock, RunContext
from actsense.primitives.geometry import cache as geo_cache
from actsense.primitives.geometry import compiled

from actsense.engine.build.task import Subtask, TaskGraph

_WARM: set[str] = set()  # the kernel groups (``compiled.GROUPS``) compiled or loaded in this process
_EXERCISED: dict[int, weakref.ref] = {}  # tasks whose primitives were exercised in this process


def exercise(sub: Subtask) -> None:
    """Call the subtask's primitives once on a tiny belief, with throwaway memory, context and
    generator, so every compiled kernel their queries use (each array layout and type numba
    specializes on) is compiled or loaded now. The primitives keep no run state, so this
    cannot change any run."""
    rng = np.random.default_rng(0)
    ctx = RunContext(NullClock(), position=None, evidence=[])
    belief = ParticleBelief.uniform(sub.space, 16, rng)
    sel = sub.selector.select(belief, sub.actions, ctx, rng, sub.selector.enter_subtask(sub.selector.start_run()))
    move = sel.action
    if move is None:
        return
    end = move.waypoints[-1]
    direction = end - move.waypoints[-2]
    normal = -direction / max(float(np.linalg.norm(direction)), 1e-12)
    total = float(np.sum(move.lengths))
    for obs in (
        Observation(False, end.copy(), None, None, total, 1.0),
        Observation(True, end.copy(), end.copy(), normal, total, 1.0),
    ):
        ctx.evidence.append(Evidence(move, obs))
        sub.inference.update(belief, move, obs, ctx, rng, sub.inference.enter_subtask(sub.inference.start_run()))


def kernel_groups(task: TaskGraph) -> tuple[str, ...]:
    """The compiled kernel groups ``task`` calls: the geometry kernels always, the rotations of
    tilted poses when a subtask's space can hold roll or pitch (``ConfigurationSpace.tilts``; a
    space's fixed values change during a run only to another subtask's estimate, so a task none
    of whose spaces tilts never has a tilted pose), the decision's fused pass when a subtask's
    selector computes an information gain."""
    from actsense.primitives.information import InformationGain

    subs = task.subtasks.values()
    groups = ["geometry"]
    if any(sub.space.tilts for sub in subs):
        groups.append("tilted")
    if any(isinstance(getattr(sub.selector, "gain", None), InformationGain) for sub in subs):
        groups.append("decision")
    return tuple(groups)


def _numba_marker(group: str = "geometry") -> Path:
    """The file whose presence says the kernels of ``group`` were compiled on this machine."""
    src = Path(compiled.__file__).with_name("numba_loops.py")
    h = hashlib.sha256(group.encode())
    try:
        h.update(src.read_bytes())
    except OSError:
        pass
    try:
        import numba

        h.update(numba.__version__.encode())
    except ImportError:
        pass
    h.update(sys.version.encode())
    h.update(platform.machine().encode())
    h.update(os.environ.get("NUMBA_CACHE_DIR", "").encode())
    return geo_cache.default_cache_dir() / f"numba-compiled-{h.hexdigest()[:24]}"


def _structures(task: TaskGraph) -> list[tuple[str, object, str, int | None]]:
    """(label, model, kind, resolution) of every geometry structure the task's subtasks use;
    the exact kernels first (a grid is built from its mesh's exact kernel)."""
    seen, out = set(), []
    for sub in task.subtasks.values():
        m = sub.model
        kinds = [("exact", None)] + ([("grid", m.grid_resolution)] if sub.geometry == "grid" else [])
        for kind, res in kinds:
            key = (id(m), kind, res)
            if key not in seen:
                seen.add(key)
                file = Path(m.source).name if m.source else "the mesh"
                label = file if m.name == "object" else f"{m.name.split('(')[0]} of {file}"
                out.append((label, m, kind, res))
    return sorted(out, key=lambda s: s[2] != "exact")


def _on_disk(model, kind: str, res: int | None) -> bool:
    disk = geo_cache.default_cache_dir()
    digest = geo_cache.mesh_hash(model.surface)
    path = geo_cache.exact_cache_path(disk, digest) if kind == "exact" else geo_cache.grid_cache_path(disk, digest, res)
    return path.exists()


def prepare_task(task: TaskGraph, out=None, processes: int | None = None) -> dict:
    """Compile the kernels and build every geometry structure ``task`` will query.

    out : a text stream for the one-line notice (default stderr); only written when something
    is compiled or built from scratch. processes : how many processes compile a kernel group
    whose marker is missing (default ``compiled.compile_processes()``); above 1 (and more than one
    kernel to compile) they compile disjoint kernels into numba's disk cache while this process
    loads or builds the geometry, then this process loads each one's kernels from the cache as it
    ends (and compiles any a failed process left). A group counts as compiled when its marker
    is there and numba's cache holds its kernels for this CPU (``compiled.cached``). Returns
    {"compiled": bool, "built": [labels], "seconds": float, "processes": int}; "compiled" is
    False when every kernel was ready (the notice then ends saying none was compiled).
    """
    t0 = time.perf_counter()
    todo = []
    groups = tuple(g for g in kernel_groups(task) if g not in _WARM)
    markers = {g: _numba_marker(g) for g in groups}
    # a marker without the machine code (numba's cache emptied since, or written by another
    # computer sharing this home directory) is not ready: compiled as on a first use, and said
    fresh_groups = [
        g
        for g in groups
        if compiled.ENABLED and not (markers[g].exists() and compiled.cached(compiled.group_kernels((g,))))
    ]
    processes = compiled.compile_processes() if processes is None else max(1, int(processes))
    compiling = None
    kernels = compiled.group_kernels(tuple(fresh_groups))
    if processes > 1 and len(kernels) > 1:  # started first: they compile while the geometry loads
        compiling = compiled.compile_in_processes(kernels, processes)
    if fresh_groups and not compiled.enabled():  # numba not importable: the numpy path, nothing compiles
        fresh_groups = []
    if fresh_groups:
        where = f" (in {compiling.processes} processes)" if compiling else ""
        todo.append(f"the numba {' and '.join(fresh_groups)} kernels{where}")
    structures = _structures(task)
    fresh = [s for s in structures if not _on_disk(s[1], s[2], s[3])]
    todo += [f"the {kind} kernel of {label}" + (f" ({res} cells)" if res else "") for label, _, kind, res in fresh]
    stream = out if out is not None else sys.stderr
    if todo:
        print(
            f"actsense: first use on this machine: compiling {', '.join(todo)} (once; not charged to the run) ...",
            end="",
            file=stream,
            flush=True,
        )
    before = compiled.compiled_here()
    try:
        for _, model, kind, res in structures:
            model.geometry(kind, res)
        # each process's kernels loaded here as soon as it ends, while the others still compile
        failed = compiling.wait(load=True) if compiling is not None else []
    except BaseException:  # an error or Ctrl-C: no compiling process outlives this one's run
        if compiling is not None:
            compiling.stop()
        raise
    if failed and fresh_groups:
        print(f" (a compiling process failed: {', '.join(failed)} compiled here)", end="", file=stream, flush=True)
    _warm(groups, [markers[g] for g in fresh_groups])
    _exercise_once(task)
    seconds = time.perf_counter() - t0
    # no marker, yet every kernel was ready (numba's disk cache filled by a program that calls
    # the kernels without this preparation, or this process compiled them before): say so
    ready = (
        bool(fresh_groups)
        and not failed
        and compiled.compiled_here() == before
        and (compiling is None or compiling.compiled == 0)
    )
    if todo:
        note = " (the numba kernels were ready: none compiled)" if ready else ""
        print(f" done in {seconds:.1f} s{note}", file=stream, flush=True)
    used = (compiling.processes if compiling is not None else 1) if fresh_groups else 0
    compiled_now = bool(fresh_groups) and not ready
    return {"compiled": compiled_now, "built": [s[0] for s in fresh], "seconds": seconds, "processes": used}


def _warm(groups: tuple[str, ...], markers: list[Path]) -> None:
    """Compile or load the kernels of ``groups`` in this process; then write the ``markers`` of
    the groups compiled for the first time."""
    if not groups:
        return
    compiled.warm_up(groups)
    _WARM.update(groups)
    for marker in markers:
        try:
            marker.parent.mkdir(parents=True, exist_ok=True)
            marker.write_text("compiled\n", encoding="utf-8")
        except OSError:
            pass


def _exercise_once(task: TaskGraph) -> None:
    """``exercise`` every subtask of ``task``, once per task object in this process."""
    ref = _EXERCISED.get(id(task))
    if ref is not None and ref() is task:
        return
    for sub in task.subtasks.values():
        try:
            exercise(sub)
        except Exception:  # noqa: BLE001 - warm-up only: the run itself reports any error
            pass
    _EXERCISED[id(task)] = weakref.ref(task)
