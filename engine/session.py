"""Set up one run: seeded random streams, the backend, the clock and the log."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from actsense.primitives.errors import ActsenseError

from .backends.sim import SimBackend
from .build import TaskGraph
from .clock import SimClock
from .runlog import RunLog
from .runner import TaskRun


def seeded_streams(seed: int) -> dict[str, np.random.Generator]:
    """Independent generators for the engine, the simulated sensor, the ground truth and the
    policy draw."""
    engine, sensor, truth, policy = np.random.SeedSequence(seed).spawn(4)
    return {"engine": np.random.default_rng(engine), "sensor": np.random.default_rng(sensor),
            "truth": np.random.default_rng(truth), "policy": np.random.default_rng(policy)}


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


def make_sim_run(
    task: TaskGraph,
    seed: int,
    true_pose: dict | None = None,
    log_path: str | Path | None = None,
    compute_slowdown: float = 1.0,
    on_action=None,
    policy: str | None = None,
    signals: list[tuple[float, str]] | None = None,
    backend_factory=None,
) -> TaskRun:
    """A TaskRun against a simulated probe, fully determined by ``seed`` (and the given pose).

    backend_factory : ``factory(task, true_pose, rng) -> ProbeBackend`` (engine/backends/factory.py);
    None takes the task's own backend: its ``sim`` settings, or its ``physics`` probe.
    """
    from .backends.factory import task_backend_factory

    spec = task.spec.backend
    if backend_factory is None:
        backend_factory = task_backend_factory(task)
    streams = seeded_streams(seed)
    given = dict(true_pose or {})
    if not given and spec.body.true_pose is not None:
        given = {k: v for k, v in spec.body.true_pose.model_dump().items() if v is not None}
    pose = true_pose_for(task, given, streams["truth"])
    if backend_factory is not None:
        backend = backend_factory(task, pose, streams["sensor"])
    else:
        if spec.kind != "sim":
            raise ActsenseError(f"the task's backend is '{spec.kind}': give a backend factory")
        sim = spec.body
        backend = SimBackend(
            task.object_model, pose, task.probe, task.workspace, streams["sensor"],
            point_noise=sim.point_noise, normal_noise=sim.normal_noise,
            false_negative_rate=sim.false_negative_rate, grazing_angle=sim.grazing_angle,
        )
    log = RunLog(log_path) if log_path is not None else None
    clock = SimClock(compute_slowdown)
    chosen = choose_policy(task, policy, streams["policy"])
    return TaskRun(task, backend, clock, streams["engine"], log=log, true_pose=pose, on_action=on_action,
                   policy=chosen, signals=signals)
