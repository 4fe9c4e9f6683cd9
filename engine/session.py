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
    """Independent generators for the engine, the simulated sensor and the ground truth."""
    engine, sensor, truth = np.random.SeedSequence(seed).spawn(3)
    return {"engine": np.random.default_rng(engine), "sensor": np.random.default_rng(sensor),
            "truth": np.random.default_rng(truth)}


def true_pose_for(task: TaskGraph, given: dict | None, rng: np.random.Generator) -> np.ndarray:
    """The ground truth: given DOFs, the rest drawn uniformly from the start space by the seed."""
    space = task.subtasks[task.start].space
    pose = space.full_poses(space.sample_uniform(1, rng))[0]
    names = ("x", "y", "z", "roll", "pitch", "yaw")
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
) -> TaskRun:
    """A TaskRun against the simulator, fully determined by ``seed`` (and the given pose)."""
    spec = task.spec.backend
    if spec.kind != "sim":
        raise ActsenseError(f"the task's backend is '{spec.kind}', not sim")
    sim = spec.body
    streams = seeded_streams(seed)
    given = dict(true_pose or {})
    if not given and sim.true_pose is not None:
        given = {k: v for k, v in sim.true_pose.model_dump().items() if v is not None}
    pose = true_pose_for(task, given, streams["truth"])
    backend = SimBackend(
        task.object_model, pose, task.probe, task.workspace, streams["sensor"],
        point_noise=sim.point_noise, normal_noise=sim.normal_noise,
        false_negative_rate=sim.false_negative_rate, grazing_angle=sim.grazing_angle,
    )
    log = RunLog(log_path) if log_path is not None else None
    clock = SimClock(compute_slowdown)
    return TaskRun(task, backend, clock, streams["engine"], log=log, true_pose=pose, on_action=on_action)
