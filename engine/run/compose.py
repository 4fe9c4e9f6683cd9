"""Compose a run from its plan: the one place where a task, a seed and a backend become a run.

RunPlan ──> prepare the task's kernels (never charged to the run's clock)
        ──> the seed's World (streams, true pose; a resumed run's logged one)
        ──> the backend (``backends/table.py``), its ground truth and start position
        ──> the clock (the plan's, else the backend's default) and the policy
        ──> the move source (selectors, a replay, a resume prefix)
        ──> TaskRun + listeners: the log writer first, then the plan's, and what closes the backend
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from actsense.primitives.errors import ActsenseError

from actsense.engine.backends.table import BackendChoice, build_backend, default_clock, task_backend_choice
from actsense.engine.backends.world import World
from actsense.engine.build.task import TaskGraph
from actsense.engine.run.clock import WallClock, make_clock
from actsense.engine.run.listeners import Closes, LogWriter, OnAction
from actsense.engine.run.loop import TaskRun
from actsense.engine.run.plan import RunPlan
from actsense.engine.run.prepare import prepare_task
from actsense.engine.run.resume import MarkingLog, ResumeError, ResumeSource
from actsense.engine.run.sources import ReplaySource
from actsense.engine.runlog.jsonl import RunLog

DOFS = ("x", "y", "z", "roll", "pitch", "yaw")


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


def _resumed(plan: RunPlan) -> RunPlan:
    """A resumed run's plan: the logged true pose and policy (a different one given is an error)."""
    rec = plan.resume
    if rec is None:
        return plan
    if plan.true_pose is not None:
        raise ResumeError(f"--true-pose with --resume: the resumed run uses the logged true pose ({rec.path})")
    logged = rec.start.policy
    if plan.policy not in (None, logged):
        raise ResumeError(f"--policy {plan.policy} with --resume: the log followed policy {logged}")
    true = rec.start.true_pose
    pose = None if true is None else dict(zip(DOFS, map(float, true)))
    return replace(plan, true_pose=pose, policy=logged)


def _backend(plan: RunPlan, world: World):
    """-> (backend, the BackendChoice it was built from, or None for a builder of the plan's own)."""
    task = plan.task
    if callable(plan.backend) and not isinstance(plan.backend, BackendChoice):
        return plan.backend(task, world.true_pose, world.streams["sensor"]), None
    choice = plan.backend or task_backend_choice(task)
    if choice.kind == "tcp":
        choice = replace(choice, session=str(plan.log_path or ""))
    return build_backend(choice, task, world), choice


def _clock(plan: RunPlan, choice: BackendChoice | None, backend):
    kind = plan.clock
    if kind is None:
        kind = "model" if choice is None else default_clock(choice, backend)
    if kind == "real":  # a robot's default: time as it passes, not a simulation's
        return WallClock()
    if isinstance(kind, str):
        return make_clock(kind, plan.compute_slowdown)
    return kind


def compose_run(plan: RunPlan) -> TaskRun:
    """The TaskRun ``plan`` describes, fully determined by it: the task graph is not changed, so
    any number of runs, in any order and in any process, give the same results."""
    plan = _resumed(plan)
    task = plan.task
    prepare_task(task)
    world = World.draw(task, plan.seed, plan.true_pose)
    backend, choice = _backend(plan, world)
    truth = backend.reported_true_pose(world.true_pose)
    start = backend.start_position
    source = None
    marking = None
    if "dictates_moves" in backend.capabilities:
        source = ReplaySource()
    elif plan.resume is not None:
        marking = MarkingLog(RunLog(plan.log_path), plan.resume) if plan.log_path is not None else None
        source = ResumeSource(plan.resume, marking)
    run = TaskRun(
        task,
        backend,
        _clock(plan, choice, backend),
        world.streams,
        true_pose=None if truth is None else np.asarray(truth, dtype=float).reshape(6),
        policy=choose_policy(task, plan.policy, world.streams["policy"]),
        signals=list(plan.signals),
        start_position=None if start is None else np.asarray(start, dtype=float).copy(),
        seed=plan.seed,
        source=source,
    )
    if plan.log_path is not None:
        run.attach(LogWriter(marking if marking is not None else RunLog(plan.log_path)))
    for listener in plan.listeners:
        run.attach(listener)
    return run.attach(Closes(backend))


def make_run(task: TaskGraph, seed: int = 0, *, backend_factory=None, on_action=None, signals=None, **plan) -> TaskRun:
    """``compose_run(RunPlan(task, seed, ...))`` for callers that hold a task and a few settings:
    ``backend_factory`` is ``RunPlan.backend``, ``on_action(run, record)`` is called after every
    action (an ``OnAction`` listener); every other keyword is a RunPlan field."""
    listeners = tuple(plan.pop("listeners", ())) + ((OnAction(on_action),) if on_action is not None else ())
    return compose_run(
        RunPlan(task, seed, backend=backend_factory, listeners=listeners, signals=tuple(signals or ()), **plan)
    )
