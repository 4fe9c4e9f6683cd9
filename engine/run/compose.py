"""Set up one run: seeded random streams, the backend, the clock and the log."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from actsense.primitives.errors import ActsenseError

from actsense.engine.backends.base import ProbeBackend
from actsense.engine.backends.sim import SimBackend
from actsense.engine.build.task import TaskGraph
from actsense.engine.run.clock import make_clock
from actsense.engine.run.prepare import prepare_task
from actsense.engine.runlog.jsonl import RunLog
from actsense.engine.run.loop import TaskRun


STREAMS = ("inference", "sensor", "truth", "policy", "selection", "log")


def seeded_streams(seed: int) -> dict[str, np.random.Generator]:
    """Independent generators, each a pure function of ``seed``:

    inference : the filter's updates and the belief transfers on arcs (so replaying a run's
                logged observations through the filter reproduces its beliefs)
    selection : the action selectors' draws
    sensor    : the simulated sensor's noise (a backend's)
    truth     : the simulated ground-truth pose
    policy    : the draw of a random default policy
    log       : the particle samples written to the run log (logging never changes the run)
    """
    children = np.random.SeedSequence(seed).spawn(len(STREAMS))
    return {name: np.random.default_rng(ss) for name, ss in zip(STREAMS, children)}


def choose_policy(task: TaskGraph, name: str | None, rng: np.random.Generator) -> str | None:
    """The named policy, else the graph's default: a name, 'random' (by the seed) or the first."""
    if not task.policies:
        if name is not None:
            raise ActsenseError(f"--policy {name}: the task graph declares no policies")
        return None
    if name is not None:
        if name not in task.policies:
            raise ActsenseError(f"--policy {name}: unknown policy; known: {', '.join(task.policies)}")
        return name
    default = task.spec.default_policy
    if default == "random":
        return list(task.policies)[int(rng.integers(len(task.policies)))]
    return default or next(iter(task.policies))


def true_pose_for(task: TaskGraph, given: dict | None, rng: np.random.Generator) -> np.ndarray:
    """The ground truth: given DOFs as given; every other DOF drawn uniformly over the range of
    the start subtask's space, or else of the first subtask's space that has it; else fixed."""
    names = ("x", "y", "z", "roll", "pitch", "yaw")
    start = task.subtasks[task.leaf_start(task.start)].space
    spaces = [start] + [s.space for s in task.subtasks.values()]
    pose = start.full_poses(start.sample_uniform(1, rng))[0]
    for i, dof in enumerate(names):
        if dof in start.dofs:
            continue
        for sp in spaces[1:]:
            if dof in sp.dofs:
                j = sp.dofs.index(dof)
                pose[i] = rng.uniform(sp.low[j], sp.high[j])
                break
    for k, v in (given or {}).items():
        if k not in names:
            raise ActsenseError(f"--true-pose: unknown DOF '{k}' (DOFs: {', '.join(names)})")
        if v is not None:
            pose[names.index(k)] = float(v)
    return pose


BackendFactory = Callable[[TaskGraph, "np.ndarray | None", np.random.Generator], ProbeBackend]


def sim_backend(task: TaskGraph, true_pose: np.ndarray | None, rng: np.random.Generator) -> SimBackend:
    """The built-in simulator configured by the task's ``backend: sim`` settings (their defaults
    when the task names another backend, so any task can run in the simulator on the same seeds)."""
    from actsense.engine.spec.models import SimBackendSpec

    spec = task.spec.backend
    if true_pose is None:
        raise ActsenseError("the simulator needs a true pose")
    sim = spec.body if spec.kind == "sim" else SimBackendSpec()
    return SimBackend(
        task.object_model,
        true_pose,
        task.probe,
        task.workspace,
        rng,
        point_noise=sim.point_noise,
        normal_noise=sim.normal_noise,
        false_negative_rate=sim.false_negative_rate,
        grazing_angle=sim.grazing_angle,
        home_position=task.workspace.home_position(),
    )


def default_clock(compute_slowdown: float = 1.0):
    """The clock of a simulated run when none is given: the deterministic cost-model clock."""
    return make_clock("model", compute_slowdown)


def make_run(
    task: TaskGraph,
    seed: int,
    *,
    backend_factory: BackendFactory | None = None,
    clock=None,
    true_pose: dict | np.ndarray | None = None,
    log_path: str | Path | None = None,
    on_action=None,
    policy: str | None = None,
    signals: list[tuple[float, str]] | None = None,
    compute_slowdown: float = 1.0,
) -> TaskRun:
    """A TaskRun fully determined by ``task`` and ``seed`` (and the given pose, backend, clock).

    backend_factory : ``f(task, true_pose (6,) | None, rng) -> ProbeBackend``, rng the seed's
                      "sensor" stream; None = the built-in simulator (``sim_backend``), or the
                      physics probe when the task's ``backend:`` is ``physics``
    clock           : a clock instance; None = ``default_clock(compute_slowdown)``
    true_pose       : DOF -> value (the rest drawn by the seed's "truth" stream, or taken from the
                      task's ``backend.sim.true_pose``) or a full (6,) pose
    The task graph is not changed: any number of runs, in any order, give the same results.
    """
    prepare_task(task)  # compile kernels and build geometry now: never charged to the run
    streams = seeded_streams(seed)
    if isinstance(true_pose, np.ndarray):
        pose = np.asarray(true_pose, dtype=float).reshape(6)
    else:
        given = dict(true_pose or {})
        spec = task.spec.backend
        if not given and spec.kind in ("sim", "physics") and spec.body.true_pose is not None:
            given = {k: v for k, v in spec.body.true_pose.model_dump().items() if v is not None}
        pose = true_pose_for(task, given, streams["truth"])
    if backend_factory is None and task.spec.backend.kind == "physics":  # the task's own physics probe
        from actsense.engine.run.backend_choice import task_backend_factory

        backend_factory = task_backend_factory(task)
    factory = backend_factory or sim_backend
    backend = factory(task, pose, streams["sensor"])
    report = getattr(backend, "reported_true_pose", None)  # ProbeBackend's: a replay's, a robot's (None)
    if report is not None:
        rec = report(pose)
        pose = None if rec is None else np.asarray(rec, dtype=float).reshape(6)
    start = getattr(backend, "start_position", None)  # where a robot says its probe is
    log = RunLog(log_path) if log_path is not None else None
    clock = clock if clock is not None else default_clock(compute_slowdown)
    chosen = choose_policy(task, policy, streams["policy"])
    return TaskRun(
        task,
        backend,
        clock,
        streams,
        log=log,
        true_pose=pose,
        on_action=on_action,
        policy=chosen,
        signals=signals,
        seed=seed,
        start_position=None if start is None else np.asarray(start, dtype=float).copy(),
    )


def make_sim_run(
    task: TaskGraph,
    seed: int,
    true_pose: dict | None = None,
    log_path: str | Path | None = None,
    compute_slowdown: float = 1.0,
    on_action=None,
    policy: str | None = None,
    signals: list[tuple[float, str]] | None = None,
    clock=None,
) -> TaskRun:
    """``make_run`` against the built-in simulator (kept for existing callers)."""
    return make_run(
        task,
        seed,
        true_pose=true_pose,
        log_path=log_path,
        compute_slowdown=compute_slowdown,
        on_action=on_action,
        policy=policy,
        signals=signals,
        clock=clock,
    )
