"""The scene of one run, rebuilt from its records: what `actsense plot` draws flat and `actsense view`
draws in 3D.

A ``RunScene`` holds the task (its meshes, spaces and probe) and the run's records, and grows
record by record (``add``), so the same code serves a finished log and a run still going. It
answers, per action: the subtask's model and the pose of its estimate, the logged particle
sample as full poses with their weights, the probe's path cut where it stopped, and the
contacts so far with their measured normals.

What it reads: ``start`` (``file``, ``task``, ``true_pose``), each ``executed`` record
(``move.waypoints``, ``observation``), each ``action`` record (``subtask``, ``belief``,
``timing.t``, ``particles``), ``arc``, ``fault`` and ``end``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from actsense.engine.errors import ConfigError
from actsense.engine.runlog.recording import Recording, read_recording
from actsense.engine.runlog.records import ActionRecord, ArcRecord, EndRecord, ExecutedRecord, FaultRecord


def travelled_path(waypoints: np.ndarray, travelled: float | None) -> np.ndarray:
    """The waypoints up to ``travelled`` m along the path (the stop point last)."""
    if travelled is None:
        return waypoints
    seg = np.linalg.norm(np.diff(waypoints, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    k = int(np.searchsorted(cum, travelled, side="right"))
    if k >= len(waypoints):
        return waypoints
    frac = (travelled - cum[k - 1]) / max(seg[k - 1], 1e-12)
    return np.vstack([waypoints[:k], waypoints[k - 1] + frac * (waypoints[k] - waypoints[k - 1])])


def face_words(estimate: dict) -> str:
    """ ", resting face n" when the belief's space has the resting-face DOF (a stable pose's number),
    else ""."""
    return f", resting face {int(round(estimate['face']))}" if "face" in estimate else ""


def end_face_words(end: EndRecord | None) -> str:
    """The run's end face: ", resting face n (p % of the mass, the right face)", or "" without one."""
    face = None if end is None else end.face
    if face is None:
        return ""
    right = "" if face.right is None else (", the right face" if face.right else ", the WRONG face")
    return f", resting face {face.estimate} ({face.probability * 100:.0f} % of the mass{right})"


class RunScene:
    """A run's task and records, in the order the run made them (``add`` one at a time)."""

    def __init__(self, task, name: str, true_pose) -> None:
        self.task = task
        self.name = name
        self.true_pose = None if true_pose is None else np.asarray(true_pose, dtype=float)
        #: i -> the executed record (the move and the observation of action i)
        self.executed: dict[int, ExecutedRecord] = {}
        self._actions: dict[int, ActionRecord] = {}
        self._ordered: list[ActionRecord] | None = []
        self.arcs: list[ArcRecord] = []
        self.faults: list[FaultRecord] = []
        self.end: EndRecord | None = None

    @classmethod
    def of_recording(cls, rec: Recording, task) -> "RunScene":
        scene = cls(task, rec.start.task, rec.start.true_pose)
        for r in rec.records:
            scene.add(r)
        return scene

    def add(self, record) -> None:
        """One more record (a ``start`` or an unknown type is ignored; a resumed run's replayed
        records take the place of the ones they repeat)."""
        if isinstance(record, ExecutedRecord):
            self.executed[record.i] = record
        elif isinstance(record, ActionRecord) and record.i in self.executed:
            self._actions[record.i] = record
            self._ordered = None
        elif isinstance(record, ArcRecord):
            self.arcs.append(record)
        elif isinstance(record, FaultRecord):
            self.faults.append(record)
        elif isinstance(record, EndRecord):
            self.end = record

    @property
    def actions(self) -> list[ActionRecord]:
        """The action records that have their executed record, by action number."""
        if self._ordered is None:
            self._ordered = [a for _, a in sorted(self._actions.items())]
        return self._ordered

    @property
    def has_particles(self) -> bool:
        return any(a.particles for a in self.actions)

    def model(self, subtask: str | None):
        """The subtask's object model (S1's bounding cylinder, S2's mesh); the task's part for None."""
        return self.task.subtasks[subtask].model if subtask in self.task.subtasks else self.task.object_model

    def estimate_pose(self, rec: ActionRecord) -> np.ndarray | None:
        """(6,) the full pose of the belief's estimate after action ``rec``, or None when the
        record's estimate does not name the subtask's DOFs."""
        sub = self.task.subtasks.get(rec.subtask)
        est = rec.belief.estimate
        if sub is None or not all(d in est for d in sub.space.dofs):
            return None
        return sub.space.full_poses(np.array([[est[d] for d in sub.space.dofs]], dtype=float))[0]

    def particle_poses(self, rec: ActionRecord) -> tuple[np.ndarray, np.ndarray] | None:
        """((N, 6) full poses, (N,) weights) of the logged particle sample, or None without one."""
        p = rec.particles
        sub = self.task.subtasks.get(rec.subtask)
        if not p or sub is None or list(p.dofs) != list(sub.space.dofs):
            return None
        x = np.asarray(p.x, dtype=float).reshape(-1, len(p.dofs))
        return sub.space.full_poses(x), np.asarray(p.w, dtype=float)

    def path(self, rec: ActionRecord) -> np.ndarray:
        """(K, 3) the probe centre's path of action ``rec``, cut where it stopped, m, world."""
        ex = self.executed[rec.i]
        return travelled_path(np.asarray(ex.move.waypoints, dtype=float), ex.observation.travelled)

    def contacts(self, upto: int) -> tuple[np.ndarray, np.ndarray, list[int]]:
        """((K, 3) points, (K, 3) unit normals, [action numbers]) of the contacts of the first
        ``upto`` actions, m, world (a contact without a measured point is left out)."""
        pts, nrm, ids = [], [], []
        for a in self.actions[:upto]:
            obs = self.executed[a.i].observation
            if obs.contact and obs.point is not None:
                pts.append(obs.point)
                nrm.append(obs.normal or [0.0, 0.0, 0.0])
                ids.append(a.i)
        return np.asarray(pts, dtype=float).reshape(-1, 3), np.asarray(nrm, dtype=float).reshape(-1, 3), ids


def load_task_of(log: str | Path, file: str | None, overrides: list[str] | None):
    """The task a run log names (or ``file``), built with ``overrides``; a missing file is a
    ConfigError asking for --task."""
    from actsense.engine.build.loader import load_task

    if not file or not Path(file).exists():
        raise ConfigError(f"{log}: the task file '{file}' it names is not here; give it with --task")
    return load_task(file, overrides)[0]


def read_scene(log: str | Path, task_file: str | None = None, overrides: list[str] | None = None) -> RunScene:
    """The scene of a run log (the task the log names, or ``task_file``)."""
    rec = read_recording(log)
    return RunScene.of_recording(rec, load_task_of(log, task_file or rec.start.file, overrides))


__all__ = ["RunScene", "load_task_of", "read_scene", "travelled_path"]
