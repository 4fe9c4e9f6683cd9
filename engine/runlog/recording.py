"""A recorded run, read back from its JSONL log: what resume and replay build on.

A run log holds one ``start`` record (task name, file, fingerprint, seed, policy, true pose), one
``executed`` record per action written right after the backend returned (i, subtask, action,
observation, t; and ``exact``: the same move, with speeds and retract, and observation at full
float precision, which resume and replay use), an ``action`` record per action after the belief update, ``arc`` records and an
``end`` record (absent when the process was killed). A torn last line is ignored.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from actsense.primitives.actions import GuardedMove, Observation, Probe

from actsense.engine.errors import ConfigError


def task_fingerprint(task) -> str:
    """sha256 of what decides a run: the validated spec (overrides included; not its ``log``
    section, which never changes a run) and the mesh."""
    h = hashlib.sha256()
    h.update(json.dumps(task.spec.model_dump(mode="json", exclude={"log"}), sort_keys=True).encode())
    mesh = task.object_model.mesh
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    return h.hexdigest()


@dataclass
class Step:
    """One executed action of a recorded run."""

    i: int
    subtask: str
    move: GuardedMove
    obs: Observation
    record: dict
    line: int


@dataclass
class Recording:
    path: Path
    start: dict
    steps: list[Step]
    actions: dict[int, dict]  # i -> the `action` record (belief after the update)
    arcs: list[dict]
    end: dict | None
    torn: bool = False  # the last line was cut (the process was killed mid-write)
    records: list[dict] = field(default_factory=list)

    @property
    def seed(self) -> int | None:
        return self.start.get("seed")


def move_record(move: GuardedMove) -> dict:
    """A move for the log's ``executed`` record, at full float precision (JSON floats round-trip
    exactly), with its speeds and retract: enough to rebuild the identical GuardedMove."""
    return {
        "label": move.label,
        "waypoints": np.asarray(move.waypoints, dtype=float).tolist(),
        "speeds": np.asarray(move.speeds, dtype=float).tolist(),
        "retract": move.retract,
        "aim": move.aim,
    }


def obs_record(obs: Observation) -> dict:
    """An observation for the ``executed`` record, at full precision (``Observation.to_dict``
    rounds to 1 um for reading; replaying rounded values would not give the same belief)."""
    arr = lambda v: None if v is None else np.asarray(v, dtype=float).tolist()  # noqa: E731
    return {
        "contact": bool(obs.contact),
        "stop": arr(obs.stop),
        "point": arr(obs.point),
        "normal": arr(obs.normal),
        "travelled": float(obs.travelled),
        "exec_time": float(obs.exec_time),
    }


def move_from_dict(d: dict, probe: Probe | None = None) -> GuardedMove:
    """A logged ``action`` -> GuardedMove. Logs written before speeds and retract were logged get
    the probe's touch speed on every segment and the reverse retract (they only matter for time
    estimates; the measurement model uses the waypoints)."""
    w = np.asarray(d["waypoints"], dtype=float).reshape(-1, 3)
    if "speeds" in d:
        speeds = np.asarray(d["speeds"], dtype=float).reshape(-1)
    else:
        speeds = np.full(len(w) - 1, (probe or Probe()).touch_speed)
    return GuardedMove(
        w, speeds, label=d.get("label", "move"), aim=d.get("aim", {}) or {}, retract=d.get("retract", "reverse")
    )


def obs_from_dict(d: dict) -> Observation:
    arr = lambda v: None if v is None else np.asarray(v, dtype=float)
    return Observation(
        bool(d["contact"]),
        arr(d["stop"]),
        arr(d.get("point")),
        arr(d.get("normal")),
        float(d.get("travelled", 0.0)),
        float(d.get("exec_time", 0.0)),
    )


def read_recording(path: str | Path, probe: Probe | None = None) -> Recording:
    """Read a run log; every problem is a one-line ConfigError naming file:line."""
    p = Path(path)
    try:
        lines = p.read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such run log") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: cannot read the run log ({exc})") from None
    records: list[tuple[int, dict]] = []
    torn = False
    numbered = [(n, t) for n, t in enumerate(lines, 1) if t.strip()]
    for k, (n, text) in enumerate(numbered):
        try:
            rec = json.loads(text)
        except json.JSONDecodeError as exc:
            if k == len(numbered) - 1:  # a torn last line: the process died mid-write
                torn = True
                break
            raise ConfigError(f"{p}:{n}:{exc.colno}: not a JSON record ({exc.msg})") from None
        if not isinstance(rec, dict) or "type" not in rec:
            raise ConfigError(f"{p}:{n}:1: not a run-log record (no 'type' field)")
        records.append((n, rec))
    starts = [(n, r) for n, r in records if r["type"] == "start"]
    if not starts:
        raise ConfigError(f"{p}:1:1: not a run log: no 'start' record")
    start = starts[0][1]
    steps: list[Step] = []
    executed = [(n, r) for n, r in records if r["type"] == "executed"]
    if not executed:  # logs written before `executed` records: the `action` records carry the same
        executed = [(n, r) for n, r in records if r["type"] == "action"]
    for n, r in executed:
        exact = r.get("exact") or {}  # full precision (the plain copies are rounded to 1 um for reading)
        try:
            steps.append(
                Step(
                    int(r["i"]),
                    str(r.get("subtask", "")),
                    move_from_dict(exact.get("action", r["action"]), probe),
                    obs_from_dict(exact.get("observation", r["observation"])),
                    r,
                    n,
                )
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"{p}:{n}:1: malformed '{r['type']}' record ({type(exc).__name__}: {exc})") from None
    for k, s in enumerate(steps, 1):
        if s.i != k:
            raise ConfigError(f"{p}:{s.line}:1: action {s.i} where action {k} was expected (records out of order)")
    actions = {int(r["i"]): r for _, r in records if r["type"] == "action" and "i" in r}
    arcs = [r for _, r in records if r["type"] == "arc"]
    ends = [r for _, r in records if r["type"] == "end"]
    return Recording(p, start, steps, actions, arcs, ends[-1] if ends else None, torn, [r for _, r in records])


__all__ = [
    "Recording",
    "Step",
    "move_record",
    "obs_record",
    "move_from_dict",
    "obs_from_dict",
    "read_recording",
    "task_fingerprint",
]
