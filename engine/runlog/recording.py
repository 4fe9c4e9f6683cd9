"""A recorded run, read back from its log (``jsonl.read_numbered``): what resume and replay build on.

A run log holds one ``start`` record (task, file, fingerprint, seed, policy, true pose, backend),
one ``executed`` record per action written right after the backend returned (the exact move and
observation), an ``action`` record per action after the belief update, ``arc`` records, maybe a
``fault``, and an ``end`` record (absent when the process was killed). A torn last line is
ignored. The record models are in ``records.py``.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from actsense.primitives.actions import GuardedMove, Observation

from actsense.engine.errors import ConfigError
from actsense.engine.runlog.jsonl import read_numbered
from actsense.engine.runlog.records import (
    ActionRecord,
    ArcRecord,
    EndRecord,
    ExecutedRecord,
    FaultRecord,
    Record,
    StartRecord,
)


def task_fingerprint(task) -> str:
    """sha256 of what decides a run: the validated spec (overrides included; not its ``log``
    section, which never changes a run) and the mesh."""
    h = hashlib.sha256()
    h.update(json.dumps(task.spec.model_dump(mode="json", exclude={"log"}), sort_keys=True).encode())
    mesh = task.object_model.surface
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    return h.hexdigest()


@dataclass
class Step:
    """One executed action of a recorded run: its record, rebuilt as the engine's objects."""

    i: int
    subtask: str
    move: GuardedMove
    obs: Observation
    record: ExecutedRecord
    line: int


@dataclass
class Recording:
    path: Path
    start: StartRecord
    steps: list[Step]
    actions: dict[int, ActionRecord]  # i -> the `action` record (belief after the update)
    arcs: list[ArcRecord]
    end: EndRecord | None
    faults: list[FaultRecord] = field(default_factory=list)
    torn: bool = False  # the last line was cut (the process was killed mid-write)
    records: list[Record] = field(default_factory=list)

    @property
    def seed(self) -> int | None:
        return self.start.seed

    def executed(self, i: int) -> ExecutedRecord | None:
        """The ``executed`` record of action ``i`` (None when the log has none)."""
        return self.steps[i - 1].record if 1 <= i <= len(self.steps) else None


def recording_from(path: Path, numbered: list[tuple[int, Record]], torn: bool = False) -> Recording:
    """A Recording of already-read records; a log without a start record or with its actions out
    of order is a ConfigError naming file:line."""
    start = next((r for _, r in numbered if isinstance(r, StartRecord)), None)
    if start is None:
        raise ConfigError(f"{path}:1:1: not a run log: no 'start' record")
    steps = [
        Step(r.i, r.subtask, r.move.to_move(), r.observation.to_observation(), r, n)
        for n, r in numbered
        if isinstance(r, ExecutedRecord)
    ]
    for k, s in enumerate(steps, 1):
        if s.i != k:
            raise ConfigError(f"{path}:{s.line}:1: action {s.i} where action {k} was expected (records out of order)")
    records = [r for _, r in numbered]
    ends = [r for r in records if isinstance(r, EndRecord)]
    return Recording(
        path,
        start,
        steps,
        {r.i: r for r in records if isinstance(r, ActionRecord)},
        [r for r in records if isinstance(r, ArcRecord)],
        ends[-1] if ends else None,
        [r for r in records if isinstance(r, FaultRecord)],
        torn,
        records,
    )


def read_recording(path: str | Path) -> Recording:
    """Read a run log; every problem is a one-line ActsenseError naming file:line."""
    p = Path(path)
    numbered, torn = read_numbered(p)
    return recording_from(p, numbered, torn)


__all__ = ["Recording", "Step", "read_recording", "recording_from", "task_fingerprint"]
