"""The simulated world of one seed: its random streams and the ground-truth pose.

The in-process simulator, the physics probe and the robot-side simulated drivers
(`actsense serve --driver sim|physics`) all draw their world here, so a run over the link makes
the same observations as the in-process run with the same seed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from actsense.primitives.errors import ActsenseError

DOFS = ("x", "y", "z", "roll", "pitch", "yaw")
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


def true_pose_for(task, given: Mapping[str, float] | None, rng: np.random.Generator) -> np.ndarray:
    """The ground truth (6,): given DOFs as given; every other DOF drawn uniformly over the range
    of the start subtask's space, or else of the first subtask's space that has it; else fixed."""
    start = task.subtasks[task.leaf_start(task.start)].space
    spaces = [start] + [s.space for s in task.subtasks.values()]
    face_space = next((sp for sp in spaces if sp.faces is not None), None)
    if face_space is not None:
        return _true_pose_on_face(task, face_space, given, rng)
    pose = start.full_poses(start.sample_uniform(1, rng))[0]
    for i, dof in enumerate(DOFS):
        if dof in start.dofs:
            continue
        for sp in spaces[1:]:
            if dof in sp.dofs:
                j = sp.dofs.index(dof)
                pose[i] = rng.uniform(sp.low[j], sp.high[j])
                break
    for k, v in (given or {}).items():
        if k not in DOFS:
            raise ActsenseError(f"--true-pose: unknown DOF '{k}' (DOFs: {', '.join(DOFS)})")
        if v is not None:
            pose[DOFS.index(k)] = float(v)
    return pose


def _true_pose_on_face(task, space, given: Mapping[str, float] | None, rng: np.random.Generator) -> np.ndarray:
    """The ground truth (6,) of a task with a face DOF: the part dropped on a face drawn with
    trimesh's probabilities (over the faces the first space with a face keeps; a user's prior
    is the belief's, not the world's), x, y and yaw uniform over that space, given values as
    given (``face`` among them); z, roll and pitch come from the face."""
    from dataclasses import replace

    from actsense.primitives.spaces import FACE, Faces

    faces = space.faces
    probs = task.object_model.stable_poses[1][faces.numbers - 1]
    prior = probs if probs.sum() > 0 else np.ones(len(probs))
    world = replace(space, faces=Faces(faces.numbers, prior, faces.transforms))
    particle = world.sample_uniform(1, rng)[0]
    for k, v in (given or {}).items():
        if k not in (*DOFS, FACE):
            raise ActsenseError(f"--true-pose: unknown DOF '{k}' (DOFs: {', '.join((*DOFS, FACE))})")
        if v is None:
            continue
        if k not in space.dofs:
            raise ActsenseError(
                f"--true-pose: {k} is set by the resting face in space {space.name} (give x, y, yaw and face)"
            )
        if k == FACE and int(v) not in faces.numbers.tolist():
            raise ActsenseError(
                f"--true-pose: face {v:g} is not one space {space.name} keeps ({', '.join(map(str, faces.numbers))})"
            )
        particle[space.dofs.index(k)] = float(v)
    return space.full_poses(particle[None])[0]


def task_true_pose(task, kinds: tuple[str, ...] = ("sim", "physics")) -> dict[str, float]:
    """The DOFs the task file fixes for a simulated backend (``backend.<kind>.true_pose``)."""
    spec = task.spec.backend
    if spec.kind in kinds and spec.body.true_pose is not None:
        return {k: v for k, v in spec.body.true_pose.model_dump().items() if v is not None}
    return {}


@dataclass
class World:
    """One seed's world: ``streams`` (``seeded_streams``) and ``true_pose`` (6,) world m / rad."""

    seed: int
    streams: dict[str, np.random.Generator]
    true_pose: np.ndarray

    @classmethod
    def draw(
        cls,
        task,
        seed: int,
        given: Mapping[str, float] | np.ndarray | None = None,
        kinds: tuple[str, ...] = ("sim", "physics"),
    ) -> "World":
        """The world ``task`` and ``seed`` give: a full (6,) pose as given, else the given DOFs
        (else the task's ``backend.<kind>.true_pose``), the rest from the "truth" stream."""
        streams = seeded_streams(seed)
        if isinstance(given, np.ndarray):
            pose = np.asarray(given, dtype=float).reshape(6)
        else:
            pose = true_pose_for(task, dict(given or {}) or task_true_pose(task, kinds), streams["truth"])
        return cls(int(seed), streams, pose)
