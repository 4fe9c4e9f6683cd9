"""A run plan: everything that decides one run, in one value.

Every entry point (`actsense run`, a bench trial, resume, replay, a test) writes a ``RunPlan``
and hands it to ``compose.compose_run``; nothing is patched onto a run afterwards.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Mapping

from actsense.engine.backends.table import BackendChoice

if TYPE_CHECKING:
    import numpy as np


@dataclass(frozen=True)
class RunPlan:
    """One run of ``task``.

    seed             : every random stream's seed (``backends.world.seeded_streams``)
    backend          : a ``BackendChoice`` (``backends/table.py``); None = the task's own
                       ``backend:``; or a builder ``f(task, true_pose (6,), rng) -> ProbeBackend``
                       (a backend of your own; rng is the seed's "sensor" stream)
    true_pose        : the simulated ground truth: DOF -> value (the rest drawn by the seed, or
                       the task's ``backend.sim.true_pose``), or a full (6,) pose
    clock            : "model" | "wall" (``run/clock.py: make_clock``) or a clock object; None =
                       the backend's default (the cost model for simulators, real time for a robot)
    compute_slowdown : scales the computation a model or wall clock charges
    log_path         : the run log (JSONL); None = no log
    listeners        : attached after the log writer, in order (``listeners.py``)
    policy           : the named path through the graph; None = the graph's default
    signals          : (seconds, name) operator signals raised once the run clock passes seconds
    resume           : a recorded run (``runlog.recording.Recording``) already checked against this
                       task and seed (``resume.load_for_resume``): its logged prefix is replayed
                       without moving the robot, then the run goes on live
    """

    task: object
    seed: int = 0
    backend: BackendChoice | Callable | None = None
    true_pose: "Mapping[str, float] | np.ndarray | None" = None
    clock: object = None
    compute_slowdown: float = 1.0
    log_path: str | Path | None = None
    listeners: tuple = ()
    policy: str | None = None
    signals: tuple[tuple[float, str], ...] = ()
    resume: object = None
