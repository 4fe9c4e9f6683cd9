"""A run log as an MCAP file in Foxglove's schemas, so that a recorded run opens and scrubs in
Foxglove (`actsense export RUN.jsonl --mcap OUT.mcap`).

The run log stays the source: this is a pure function of the log (``read_recording``) and of the
task it names, rebuilt as `actsense plot` and `actsense view` rebuild it (``RunScene`` of
engine/experiments/scene.py: the task file of the start record, or ``--task``; the subtask's own
model at the estimate, S1's bounding cylinder, S2's mesh; the logged particles as full poses).
Every message is stamped with the run's clock (the log's ``t``, in ns from the run's start), so
the file's timeline is the run's.

Topics (docs/cli.md#export lists them with their schemas):

========================  ======================  ==================================================
topic                     schema                  one message
========================  ======================  ==================================================
``/tf``                   foxglove.FrameTransform world -> table, world -> truth (at 0); world ->
                                                  estimate after every belief update
``/scene/table``          foxglove.SceneUpdate    the table top and the workspace box (at 0)
``/scene/truth``          foxglove.SceneUpdate    the object's mesh at the true pose (at 0, if known)
``/scene/estimate``       foxglove.SceneUpdate    the subtask's model at the estimate, per update
``/scene/probe``          foxglove.SceneUpdate    the probe sphere where it stopped and every path so
                                                  far (entity ``path-NNN`` per action), per action
``/scene/contacts``       foxglove.SceneUpdate    every contact so far (entity ``contact-NNN``: the
                                                  point and an arrow along the measured normal)
``/particles``            foxglove.PointCloud     the logged posterior sample: x, y, z (the pose's
                                                  position), yaw, weight (float32), per update
``/log``                  foxglove.Log            arcs, faults, the end, and a cut-off log's note
``/metrics``              JSON (jsonschema)       t, i, subtask, mass_within, entropy, ess, contact...
========================  ======================  ==================================================

Each scene message is the whole of its topic at that time (paths and contacts so far, not only
the new one), so a viewer that seeks shows the full scene from the last message before the seek.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from actsense.engine.errors import ConfigError
from actsense.engine.runlog.recording import read_recording

if TYPE_CHECKING:
    from actsense.engine.experiments.scene import RunScene

#: the schema of every topic (the protobuf ones are Foxglove's, by full name)
TOPIC_SCHEMAS = {
    "/tf": "foxglove.FrameTransform",
    "/scene/table": "foxglove.SceneUpdate",
    "/scene/truth": "foxglove.SceneUpdate",
    "/scene/estimate": "foxglove.SceneUpdate",
    "/scene/probe": "foxglove.SceneUpdate",
    "/scene/contacts": "foxglove.SceneUpdate",
    "/particles": "foxglove.PointCloud",
    "/log": "foxglove.Log",
    "/metrics": "actsense.Metrics",
}

#: /metrics: one object per belief update, for Foxglove's Plot panel (e.g. /metrics.mass_within)
METRICS_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "actsense.Metrics",
    "description": "The belief after one update of an actsense run (non-finite numbers are null)",
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "Run clock after the update, s"},
        "i": {"type": "integer", "description": "Action number, from 1"},
        "subtask": {"type": "string", "description": "The qualified subtask that learnt from the observation"},
        "label": {"type": "string", "description": "The move's label"},
        "contact": {"type": "boolean", "description": "The move ended in a contact"},
        "mass_within": {"type": ["number", "null"], "description": "Mass with the target within the tolerance"},
        "at_least": {"type": "number", "description": "The task's tolerance.at_least"},
        "entropy": {"type": ["number", "null"], "description": "Differential entropy of the belief, nats"},
        "ess": {"type": ["number", "null"], "description": "Effective sample size before any resampling"},
        "resampled": {"type": "boolean"},
        "recovered": {"type": "boolean"},
    },
    "required": ["t", "i", "subtask", "mass_within", "entropy"],
}

EXTRA = "export"
GREY, RED, BLUE, PALE_BLUE, ORANGE, TABLE = (
    (0.45, 0.45, 0.45, 0.55),
    (0.84, 0.15, 0.16, 0.6),
    (0.12, 0.47, 0.71, 0.9),
    (0.5, 0.65, 0.79, 0.6),
    (1.0, 0.5, 0.05, 1.0),
    (0.8, 0.75, 0.65, 0.5),
)


@dataclass
class ExportSummary:
    """What `export_mcap` wrote."""

    path: Path
    actions: int  # executed actions of the log, every one exported
    updates: int  # of which the log holds the belief update
    complete: bool  # the log has its end record
    note: str  # '' for a complete log; else what the log lacks
    messages: dict[str, int] = field(default_factory=dict)  # topic -> messages
    bytes: int = 0

    def to_dict(self) -> dict:
        return {
            "mcap": str(self.path),
            "bytes": self.bytes,
            "actions": self.actions,
            "updates": self.updates,
            "complete": self.complete,
            "note": self.note,
            "messages": dict(self.messages),
            "schemas": {t: TOPIC_SCHEMAS[t] for t in self.messages},
        }


class _Libs:
    """The export extra's modules, imported once; a missing one is a one-line ConfigError."""

    def __init__(self) -> None:
        try:
            from mcap.writer import CompressionType, Writer
            from mcap_protobuf.schema import register_schema
            from foxglove_schemas_protobuf import (
                ArrowPrimitive_pb2,
                Color_pb2,
                CubePrimitive_pb2,
                FrameTransform_pb2,
                LinePrimitive_pb2,
                Log_pb2,
                PackedElementField_pb2,
                Point3_pb2,
                PointCloud_pb2,
                Pose_pb2,
                Quaternion_pb2,
                SceneEntity_pb2,
                SceneUpdate_pb2,
                SpherePrimitive_pb2,
                TextPrimitive_pb2,
                TriangleListPrimitive_pb2,
                Vector3_pb2,
            )
            from google.protobuf.timestamp_pb2 import Timestamp
        except ImportError as exc:
            name = (exc.name or "mcap").split(".")[0]
            raise ConfigError(f"actsense export --mcap needs {name}: pip install 'actsense[{EXTRA}]'") from None
        self.Writer, self.CompressionType, self.register_schema, self.Timestamp = (
            Writer,
            CompressionType,
            register_schema,
            Timestamp,
        )
        self.Arrow, self.Color, self.Cube = (
            ArrowPrimitive_pb2.ArrowPrimitive,
            Color_pb2.Color,
            CubePrimitive_pb2.CubePrimitive,
        )
        self.FrameTransform, self.Line, self.Log = (
            FrameTransform_pb2.FrameTransform,
            LinePrimitive_pb2.LinePrimitive,
            Log_pb2.Log,
        )
        self.Field, self.Point3, self.PointCloud = (
            PackedElementField_pb2.PackedElementField,
            Point3_pb2.Point3,
            PointCloud_pb2.PointCloud,
        )
        self.Pose, self.Quaternion, self.Vector3 = Pose_pb2.Pose, Quaternion_pb2.Quaternion, Vector3_pb2.Vector3
        self.Entity, self.SceneUpdate, self.Sphere = (
            SceneEntity_pb2.SceneEntity,
            SceneUpdate_pb2.SceneUpdate,
            SpherePrimitive_pb2.SpherePrimitive,
        )
        self.Text, self.Triangles = TextPrimitive_pb2.TextPrimitive, TriangleListPrimitive_pb2.TriangleListPrimitive


def _ns(t: float) -> int:
    """Run-clock seconds -> integer nanoseconds (MCAP's log time)."""
    return max(0, round(float(t) * 1e9))


def _finite(v) -> float | None:
    return float(v) if v is not None and math.isfinite(v) else None


def quaternions(poses: np.ndarray) -> np.ndarray:
    """(N, 6) poses [x, y, z, roll, pitch, yaw] -> (N, 4) unit quaternions (x, y, z, w) of their
    rotations, R = Rz(yaw) Ry(pitch) Rx(roll) (primitives/transforms.py)."""
    from scipy.spatial.transform import Rotation

    from actsense.primitives.transforms import rotation_matrices

    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    return Rotation.from_matrix(rotation_matrices(poses[:, 3:6])).as_quat()


class _Scene:
    """Builds the Foxglove messages of one run; every builder is a function of the records."""

    def __init__(self, libs: _Libs, run: "RunScene", probe_radius: float) -> None:
        self.L = libs
        self.run = run
        self.radius = float(probe_radius)
        self._meshes: dict[int, object] = {}

    # ---------------------------------------------------------------- primitives

    def stamp(self, t: float):
        ns = _ns(t)
        return self.L.Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000)

    def color(self, rgba) -> object:
        r, g, b, a = rgba
        return self.L.Color(r=r, g=g, b=b, a=a)

    def pose(self, position=(0.0, 0.0, 0.0), q=(0.0, 0.0, 0.0, 1.0)) -> object:
        x, y, z = (float(v) for v in position)
        return self.L.Pose(
            position=self.L.Vector3(x=x, y=y, z=z),
            orientation=self.L.Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
        )

    def points(self, xyz: np.ndarray) -> list:
        return [self.L.Point3(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in np.asarray(xyz, dtype=float)]

    def mesh(self, mesh, rgba) -> object:
        """The mesh (object frame) as one indexed triangle list, built once per mesh and colour."""
        key = (id(mesh), rgba)
        if key not in self._meshes:
            self._meshes[key] = self.L.Triangles(
                pose=self.pose(),
                points=self.points(mesh.vertices),
                color=self.color(rgba),
                indices=np.asarray(mesh.faces, dtype=np.int64).reshape(-1).tolist(),
            )
        return self._meshes[key]

    def entity(self, t: float, frame: str, eid: str, **prims) -> object:
        e = self.L.Entity(timestamp=self.stamp(t), frame_id=frame, id=eid, frame_locked=frame != "world")
        for kind, items in prims.items():
            for item in items:
                getattr(e, kind).add().CopyFrom(item)
        return e

    def transform(self, t: float, child: str, pose6) -> object:
        pose6 = np.asarray(pose6, dtype=float)
        q = quaternions(pose6[None])[0]
        return self.L.FrameTransform(
            timestamp=self.stamp(t),
            parent_frame_id="world",
            child_frame_id=child,
            translation=self.L.Vector3(x=float(pose6[0]), y=float(pose6[1]), z=float(pose6[2])),
            rotation=self.L.Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
        )

    def log(self, t: float, level: str, text: str) -> object:
        return self.L.Log(timestamp=self.stamp(t), level=getattr(self.L.Log, level), message=text, name="actsense")

    # ---------------------------------------------------------------- the scene

    def table(self) -> object:
        """The table top (2 cm thick, under the table surface) and the workspace's box, frame table."""
        ws = self.run.task.spec.scene.workspace
        lo = np.array([ws.x[0], ws.y[0], ws.z[0]], dtype=float)
        hi = np.array([ws.x[1], ws.y[1], ws.z[1]], dtype=float)
        top = self.L.Cube(
            pose=self.pose(((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, -0.01)),
            size=self.L.Vector3(x=float(hi[0] - lo[0]), y=float(hi[1] - lo[1]), z=0.02),
            color=self.color(TABLE),
        )
        corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float)
        corners = lo + corners * (hi - lo)
        edges = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
        box = self.L.Line(
            type=self.L.Line.LINE_LIST,
            pose=self.pose(),
            thickness=1.0,
            scale_invariant=True,
            points=self.points(corners),
            indices=[k for e in edges for k in e],
            color=self.color((0.5, 0.5, 0.5, 0.8)),
        )
        return self.L.SceneUpdate(entities=[self.entity(0.0, "table", "table", cubes=[top], lines=[box])])

    def truth(self) -> object:
        mesh = self.run.task.object_model.mesh
        tri = self.mesh(mesh, GREY)
        return self.L.SceneUpdate(entities=[self.entity(0.0, "truth", "part-truth", triangles=[tri])])

    def estimate(self, t: float, rec) -> object:
        """The subtask's model in the estimate frame (which /tf moves), with the task target and a label."""
        model = self.run.model(rec.subtask)
        target = self.L.Sphere(
            pose=self.pose(self.run.task.target),
            size=self.L.Vector3(x=0.004, y=0.004, z=0.004),
            color=self.color((0.84, 0.15, 0.16, 1.0)),
        )
        label = self.L.Text(
            pose=self.pose(np.asarray(self.run.task.target) + [0.0, 0.0, 0.05]),
            billboard=True,
            font_size=14.0,
            scale_invariant=True,
            color=self.color((0.1, 0.1, 0.1, 1.0)),
            text=f"{rec.subtask}  action {rec.i}  mass within {rec.belief.mass_within * 100:.1f} %",
        )
        ent = self.entity(
            t, "estimate", "part-estimate", triangles=[self.mesh(model.mesh, RED)], spheres=[target], texts=[label]
        )
        return self.L.SceneUpdate(entities=[ent])

    def probe(self, t: float, executed: list) -> object:
        """The probe sphere where the last move stopped, and every path so far (the last one bold)."""
        from actsense.engine.experiments.scene import travelled_path

        last = executed[-1]
        d = 2.0 * self.radius
        ents = [
            self.entity(
                t,
                "world",
                "probe",
                spheres=[
                    self.L.Sphere(
                        pose=self.pose(last.observation.stop),
                        size=self.L.Vector3(x=d, y=d, z=d),
                        color=self.color(BLUE),
                    )
                ],
            )
        ]
        for ex in executed:
            path = travelled_path(np.asarray(ex.move.waypoints, dtype=float), _finite(ex.observation.travelled))
            bold = ex is last
            line = self.L.Line(
                type=self.L.Line.LINE_STRIP,
                pose=self.pose(),
                thickness=3.0 if bold else 1.0,
                scale_invariant=True,
                points=self.points(path),
                color=self.color(BLUE if bold else PALE_BLUE),
            )
            ents.append(self.entity(t, "world", f"path-{ex.i:03d}", lines=[line]))
        return self.L.SceneUpdate(entities=ents)

    def contacts(self, t: float, executed: list) -> object | None:
        """Every contact so far: the measured point and an arrow along the measured normal (3 cm)."""
        ents = []
        for ex in executed:
            obs = ex.observation
            if not obs.contact or obs.point is None:
                continue
            p = np.asarray(obs.point, dtype=float)
            prims = {
                "spheres": [
                    self.L.Sphere(
                        pose=self.pose(p), size=self.L.Vector3(x=0.004, y=0.004, z=0.004), color=self.color(ORANGE)
                    )
                ]
            }
            n = np.asarray(obs.normal if obs.normal is not None else [np.nan] * 3, dtype=float)
            if np.all(np.isfinite(n)) and np.linalg.norm(n) > 0:
                from scipy.spatial.transform import Rotation

                # an arrow points along its pose's +x: the rotation taking x onto the normal
                rot, _ = Rotation.align_vectors([n / np.linalg.norm(n)], [[1.0, 0.0, 0.0]])
                prims["arrows"] = [
                    self.L.Arrow(
                        pose=self.pose(p, rot.as_quat()),
                        shaft_length=0.022,
                        shaft_diameter=0.0015,
                        head_length=0.008,
                        head_diameter=0.004,
                        color=self.color(ORANGE),
                    )
                ]
            ents.append(self.entity(t, "world", f"contact-{ex.i:03d}", **prims))
        return self.L.SceneUpdate(entities=ents) if ents else None

    def particles(self, t: float, rec) -> object | None:
        """The logged posterior sample as one point cloud: x, y, z, yaw, weight (float32, packed)."""
        sample = self.run.particle_poses(rec)
        if sample is None:
            return None
        poses, w = sample
        packed = np.column_stack([poses[:, 0], poses[:, 1], poses[:, 2], poses[:, 5], w]).astype("<f4")
        f32 = self.L.Field.FLOAT32
        names = ("x", "y", "z", "yaw", "weight")
        return self.L.PointCloud(
            timestamp=self.stamp(t),
            frame_id="world",
            pose=self.pose(),
            point_stride=4 * len(names),
            fields=[self.L.Field(name=n, offset=4 * k, type=f32) for k, n in enumerate(names)],
            data=packed.tobytes(),
        )


def _metrics(t: float, rec, executed, at_least: float) -> dict:
    b = rec.belief
    return {
        "t": float(t),
        "i": rec.i,
        "subtask": rec.subtask,
        "label": executed.move.label if executed is not None else "",
        "contact": bool(executed.observation.contact) if executed is not None else False,
        "mass_within": _finite(b.mass_within),
        "at_least": float(at_least),
        "entropy": _finite(b.entropy),
        "ess": _finite(b.ess),
        "resampled": bool(b.resampled),
        "recovered": bool(b.recovered),
    }


def _cut_off(rec) -> str:
    """'' for a log with its end record; else what it holds and where it stops."""
    if rec.end is not None:
        return ""
    n = len(rec.steps)
    updated = sum(1 for s in rec.steps if s.i in rec.actions)
    why = "its last line torn" if rec.torn else "no end record"
    tail = "" if updated == n else f"; action {n}'s belief update is missing"
    return f"the log ends mid-run ({why}) after {n} action{'s' * (n != 1)}{tail}: exported what it holds"


def _messages(scene: _Scene, rec) -> list[tuple[float, str, object]]:
    """(run-clock t, topic, message) of the whole run, in the log's order."""
    run = scene.run
    table_z = float(run.task.spec.scene.table_height)
    out: list[tuple[float, str, object]] = [
        (0.0, "/tf", scene.transform(0.0, "table", [0.0, 0.0, table_z, 0.0, 0.0, 0.0])),
        (0.0, "/scene/table", scene.table()),
    ]
    if run.true_pose is not None:
        out.append((0.0, "/tf", scene.transform(0.0, "truth", run.true_pose)))
        out.append((0.0, "/scene/truth", scene.truth()))
    at_least = float(run.task.spec.tolerance.at_least)
    done = []
    for step in rec.steps:
        ex = step.record
        done.append(ex)
        out.append((ex.t, "/scene/probe", scene.probe(ex.t, done)))
        if ex.observation.contact:
            contacts = scene.contacts(ex.t, done)
            if contacts is not None:
                out.append((ex.t, "/scene/contacts", contacts))
        act = rec.actions.get(step.i)
        if act is None:
            continue
        t = act.timing.t
        est = run.estimate_pose(act)
        if est is not None:
            out.append((t, "/tf", scene.transform(t, "estimate", est)))
            out.append((t, "/scene/estimate", scene.estimate(t, act)))
        cloud = scene.particles(t, act)
        if cloud is not None:
            out.append((t, "/particles", cloud))
        out.append((t, "/metrics", _metrics(t, act, ex, at_least)))
    for arc in rec.arcs:
        out.append((arc.t, "/log", scene.log(arc.t, "INFO", f"{arc.from_} -> {arc.to} ({arc.event})")))
    for fault in rec.faults:
        out.append((fault.t, "/log", scene.log(fault.t, "ERROR", f"fault at action {fault.i}: {fault.reason}")))
    last_t = max((t for t, _, _ in out), default=0.0)
    if rec.end is not None:
        e = rec.end
        word = "LOCALIZED" if e.localized else "NOT LOCALIZED"
        text = f"{word} ({e.final_state}) after {e.actions} actions, {e.contacts} contacts" + (
            f": {e.reason}" if e.reason else ""
        )
        t_end = max(last_t, _finite(e.time.total_s) or 0.0)
        out.append((t_end, "/log", scene.log(t_end, "INFO", text)))
    else:
        out.append((last_t, "/log", scene.log(last_t, "WARNING", _cut_off(rec))))
    return out


def export_mcap(
    log: str | Path, out: str | Path, *, task_file: str | None = None, overrides: list[str] | None = None
) -> ExportSummary:
    """Write the run log ``log`` as the MCAP file ``out`` (module docstring: the topics) -> what
    was written. A log cut off mid-run (no end record, a torn last line) is exported as far as it
    goes, and the summary's ``note`` says so; a file that is not a run log is a ConfigError."""
    libs = _Libs()
    from actsense.engine.experiments.scene import RunScene, load_task_of

    rec = read_recording(log)
    if not rec.steps:
        raise ConfigError(f"{log}: the run made no action: nothing to export")
    run = RunScene.of_recording(rec, load_task_of(log, task_file or rec.start.file, overrides))
    scene = _Scene(libs, run, run.task.probe.radius)
    messages = sorted(_messages(scene, rec), key=lambda m: m[0])  # stable: the log's order at equal times
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    part = out.with_name(out.name + ".part")
    counts: dict[str, int] = {}
    note = _cut_off(rec)
    try:  # written beside the target, then renamed: a failed export leaves no half file
        with open(part, "wb") as f:
            _write(libs, f, messages, counts, _metadata(rec, note))
        os.replace(part, out)
    finally:
        part.unlink(missing_ok=True)
    return ExportSummary(out, len(rec.steps), len(rec.actions), rec.end is not None, note, counts, out.stat().st_size)


def _write(libs: _Libs, f, messages, counts: dict[str, int], metadata: dict[str, str]) -> None:
    """The messages, in order, as one indexed, zstd-chunked MCAP stream; ``counts`` gets topic -> messages."""
    writer = libs.Writer(f, compression=libs.CompressionType.ZSTD)
    writer.start(profile="", library="actsense export")
    channels: dict[str, int] = {}
    for t, topic, msg in messages:
        if topic not in channels:
            channels[topic] = _channel(libs, writer, topic, msg)
        ns = _ns(t)
        data = json.dumps(msg).encode() if isinstance(msg, dict) else msg.SerializeToString()
        writer.add_message(
            channel_id=channels[topic], log_time=ns, publish_time=ns, data=data, sequence=counts.get(topic, 0)
        )
        counts[topic] = counts.get(topic, 0) + 1
    writer.add_metadata("actsense", metadata)
    writer.finish()


def _channel(libs: _Libs, writer, topic: str, msg) -> int:
    if isinstance(msg, dict):
        sid = writer.register_schema(
            name=METRICS_SCHEMA["title"], encoding="jsonschema", data=json.dumps(METRICS_SCHEMA).encode()
        )
        return writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)
    sid = libs.register_schema(writer, type(msg))
    return writer.register_channel(topic=topic, message_encoding="protobuf", schema_id=sid)


def _metadata(rec, note: str) -> dict[str, str]:
    s = rec.start
    meta = {
        "task": s.task,
        "file": s.file,
        "seed": "" if s.seed is None else str(s.seed),
        "task_fingerprint": s.task_fingerprint,
        "backend": s.backend.kind,
        "actions": str(len(rec.steps)),
        "complete": "true" if rec.end is not None else "false",
        "time": "run clock: log time 0 is the run's start",
    }
    if rec.end is not None:
        meta["final_state"] = rec.end.final_state
    if note:
        meta["note"] = note
    return meta


__all__ = ["ExportSummary", "METRICS_SCHEMA", "TOPIC_SCHEMAS", "export_mcap", "quaternions"]
