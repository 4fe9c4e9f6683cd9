"""The run log's records, one pydantic model per ``type``: start, executed, action, arc, fault,
noise_check, end.

A run log is JSONL, one record per line, in the order: one ``start``; per action an ``executed``
record (written the moment the backend returns) and an ``action`` record (after the belief
update); a ``noise_check`` record when a stop rule into ``localized`` is tested against the noise
model; an ``arc`` record per state change; a ``fault`` record when the backend stopped the
run; one ``end`` (absent when the process was killed). Units are SI throughout: metres,
radians, seconds; every position is a probe-centre position in the task's world (table) frame.

Each executed move and observation is written once, in the ``executed`` record, at full float
precision (a JSON float round-trips a float64 exactly), so resume and replay rebuild the very
``GuardedMove`` and ``Observation``; the ``action`` record refers to it by ``i``. A non-finite
number (a broken backend's observation) is written as ``null`` so that every line is strict
JSON (RFC 8259); fields that may hold one are typed "number or null" and read back as NaN.

``docs/runlog.md`` and ``schemas/runlog.schema.json`` are generated from these models
(`actsense schema`; a test checks that both are fresh).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, JsonValue, TypeAdapter, WithJsonSchema

from actsense.primitives.actions import GuardedMove, Observation


def _nan_if_null(v: Any) -> Any:
    return math.nan if v is None else v


def _plain(o: Any) -> Any:
    """``o`` as plain JSON values: numpy arrays and scalars, tuples and paths converted."""
    if isinstance(o, dict):
        return {str(k): _plain(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_plain(v) for v in o]
    if isinstance(o, np.ndarray):
        return _plain(o.tolist())
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    return o


#: a float that is written as null when it is not finite (NaN, +-inf) and read back as NaN
Real = Annotated[
    float,
    BeforeValidator(_nan_if_null),
    WithJsonSchema({"anyOf": [{"type": "number"}, {"type": "null"}]}),
]
Vec3 = Annotated[list[Real], Field(min_length=3, max_length=3)]
Pose6 = Annotated[list[Real], Field(min_length=6, max_length=6)]
#: free-form JSON (numpy values converted), for settings and diagnostics whose keys depend on the plugin
Json = Annotated[JsonValue, BeforeValidator(_plain)]
JsonObject = dict[str, Json]


class Part(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Record(Part):
    model_config = ConfigDict(extra="forbid", populate_by_name=True)


# ---------------------------------------------------------------- parts


class Move(Part):
    """A guarded move exactly as it was sent: enough to rebuild the identical ``GuardedMove``."""

    label: str = Field(description="What the move is for, e.g. 'sweep 0', 'touch face 3'")
    waypoints: list[Vec3] = Field(
        min_length=2, description="Probe-centre polyline, m, world frame: the first waypoint is reached in transit"
    )
    speeds: list[float] = Field(description="m/s per guarded segment (one fewer than the waypoints)")
    retract: str = Field(
        description="How the probe leaves after the move: 'reverse' (back along the path to the first "
        "waypoint) or 'up' (straight up to the first waypoint's height)"
    )
    aim: JsonObject = Field(
        default_factory=dict,
        description="The action space's description of the move: line and offset for sweeps; face, "
        "point_object (object frame, m) and contact_at (m along the path) for touches",
    )

    @classmethod
    def of(cls, move: GuardedMove) -> "Move":
        return cls(
            label=move.label,
            waypoints=np.asarray(move.waypoints, dtype=float).tolist(),
            speeds=np.asarray(move.speeds, dtype=float).reshape(-1).tolist(),
            retract=move.retract,
            aim=move.aim or {},
        )

    def to_move(self) -> GuardedMove:
        return GuardedMove(
            np.asarray(self.waypoints, dtype=float).reshape(-1, 3),
            np.asarray(self.speeds, dtype=float).reshape(-1),
            label=self.label,
            aim=dict(self.aim),
            retract=self.retract,
        )


class ObservationRecord(Part):
    """What the probe felt, at full precision (non-finite values, from a broken backend, are null)."""

    contact: bool = Field(description="A contact stopped the move")
    stop: Vec3 = Field(description="Probe centre where the motion ended, m, world frame")
    point: Vec3 | None = Field(description="Measured contact point z_P on the surface, m, world; null without contact")
    normal: Vec3 | None = Field(
        description="Measured unit surface normal z_n, out of the object, world; null without contact"
    )
    travelled: Real = Field(description="m along the move's path before it stopped")
    exec_time: Real = Field(description="s the motion took (transit to the first waypoint included)")
    info: JsonObject = Field(
        default_factory=dict, description="Backend-specific facts, e.g. how far a free part was pushed (m)"
    )

    @classmethod
    def of(cls, obs: Observation) -> "ObservationRecord":
        vec = lambda v: None if v is None else np.asarray(v, dtype=float).tolist()  # noqa: E731
        return cls(
            contact=bool(obs.contact),
            stop=vec(obs.stop),
            point=vec(obs.point),
            normal=vec(obs.normal),
            travelled=float(obs.travelled),
            exec_time=float(obs.exec_time),
            info=obs.info or {},
        )

    def to_observation(self) -> Observation:
        vec = lambda v: None if v is None else np.asarray(v, dtype=float)  # noqa: E731
        return Observation(
            self.contact,
            vec(self.stop),
            vec(self.point),
            vec(self.normal),
            float(self.travelled),
            float(self.exec_time),
            dict(self.info),
        )


class BackendInfo(Part):
    """The probe backend that produced the run and every setting that shapes its observations."""

    kind: str = Field(description="'sim', 'physics', 'tcp' (a robot behind `actsense serve`), 'replay', ...")
    settings: JsonObject = Field(
        default_factory=dict,
        description="The backend's settings (`ProbeBackend.describe()`): the simulator's noise, the physics "
        "probe's friction (mu), stiffness (N/m), force threshold (N), noise; a robot link's address, "
        "its run id (`run_id`: hello.run, which a resumed run goes on with) and the server's welcome; the log "
        "a replay reads",
    )


class Belief(Part):
    """The belief after the update."""

    estimate: dict[str, Real] = Field(description="Weighted mean per DOF of the subtask's space (m, rad)")
    mass_within: Real = Field(description="Probability mass with the target within the task's tolerance radius")
    entropy: Real = Field(description="Differential entropy of the belief, nats")
    ess: Real = Field(description="Effective sample size before any resampling")
    resampled: bool = Field(description="The posterior was resampled (equal weights)")
    recovered: bool = Field(description="No particle explained the observation: the belief was drawn afresh")
    refused: str | None = Field(description="Why the observation was not used (the belief is unchanged), or null")
    details: JsonObject = Field(
        default_factory=dict, description="The inference scheme's further diagnostics, e.g. tempering_stages"
    )


class SelectionInfo(Part):
    """How the move was chosen."""

    candidates_evaluated: int = Field(description="Candidate moves the selector scored")
    info: JsonObject = Field(
        default_factory=dict,
        description="What the selector reports: index/of (sequential); gain, p_contact, t_exec (s)... "
        "(entropy_min, act_reason); replayed (a replay backend's move); selection_differed and chose (a resumed "
        "run whose selector chose another move than the logged one)",
    )


class WallTiming(Part):
    select_s: float = Field(description="Wall seconds the selection really took")
    update_s: float = Field(description="Wall seconds the update really took")


class Timing(Part):
    select_s: float = Field(description="Run-clock seconds charged to the selection")
    update_s: float = Field(description="Run-clock seconds charged to the update")
    exec_s: Real = Field(description="Motion time of the move, s")
    t: float = Field(description="Run clock after the update, s")
    wall: WallTiming = Field(description="The wall time selection and update really took")


class ParticleSample(Part):
    """A weighted sample of the posterior, for plots: at most ``log.particles`` distinct particles."""

    dofs: list[str] = Field(description="The DOFs of the subtask's space, in column order")
    x: list[list[Real]] = Field(description="One row per particle, a value per DOF (m, rad), rounded to 1e-6")
    w: list[Real] = Field(description="Share of the draw each particle got (sums to 1)")


class Refined(Part):
    """The least-squares refinement of the estimate over the run's accepted contacts of the
    subtask's space, beside the filter's estimate (which the run's decisions used); see
    docs/refinement.md. Covariances are (J^T J)^-1 of the residuals in sigma_p / sigma_n units."""

    subtask: str = Field(description="The subtask whose space and model were refined over (qualified)")
    contacts: int = Field(description="Accepted contacts used")
    normals_used: int = Field(description="Of which the normal took part too (the model trusts it: no friction)")
    estimate: dict[str, Real] = Field(description="Refined estimate per DOF (m, rad)")
    std: dict[str, Real] | None = Field(description="Standard deviation per DOF from the covariance, null if singular")
    covariance: list[list[Real]] | None = Field(
        description="Covariance over the space's DOFs (m, rad), null when the touches leave a DOF free"
    )
    target_estimate: Vec3 | None = Field(description="The target's position under the refined estimate, m, world")
    target_std_m: Real | None = Field(
        description="sqrt(trace) of the target's covariance, m (the RMS error it predicts)"
    )
    target_error_m: Real | None = Field(description="Distance of the refined target from the true target, m")
    crb_std: dict[str, Real] | None = Field(description="Cramér-Rao bound per DOF, standard deviation (m, rad)")
    crb_target_m: Real | None = Field(description="sqrt(trace) of the Cramér-Rao bound on the target's position, m")
    crb_at: str = Field(description="Where the bound was taken: 'true_pose' when known, else 'estimate'")
    chi2: Real = Field(description="Sum of squared normalized residuals at the optimum")
    residual_dof: int = Field(description="Residual components minus the DOFs")
    nees: Real | None = Field(
        description="Normalized error e^T C^-1 e of the refined estimate against the true pose (yaw folded by "
        "the part's symmetries); chi^2 with D dof if the covariance is right; null without a true pose"
    )
    iterations: int = Field(description="Residual evaluations of the solver")
    converged: bool = Field(description="The solver met its tolerance")
    wall_s: float = Field(description="Wall seconds the refinement took (never charged to the run clock)")


class RunTime(Part):
    total_s: Real = Field(description="Run clock at the end, s")
    execution_s: Real = Field(description="Of which moving, s")
    compute_s: Real = Field(description="Of which computing, s (charged by the clock)")


# ---------------------------------------------------------------- records

Replayed = Annotated[
    bool, Field(description="Written again by a resumed run replaying its log's prefix (not executed anew)")
]


class StartRecord(Record):
    """Once, first: what the run is (the task, the seed, the backend and its settings)."""

    type: Literal["start"] = "start"
    task: str = Field(description="The task's name")
    file: str = Field(description="The task file")
    start: str = Field(description="The first leaf subtask (qualified, e.g. FINE.TOUCH)")
    policy: str | None = Field(description="The policy followed, or null")
    true_pose: Pose6 | None = Field(
        description="Ground truth [x, y, z, roll, pitch, yaw] (m, rad, world) the run is scored against; "
        "null for a real robot"
    )
    seed: int | None = Field(description="Seed of every random stream")
    task_fingerprint: str = Field(description="sha256 of the validated spec (overrides included) and the mesh")
    backend: BackendInfo = Field(description="The backend that produced the run and its settings")
    resumed_from: str | None = Field(None, description="A resumed run: the log it resumes")
    replayed_actions: int | None = Field(None, description="A resumed run: the actions replayed from that log")


class ExecutedRecord(Record):
    """Per action, the moment the backend returned: the move and the observation (before the update,
    so an executed touch is never lost)."""

    type: Literal["executed"] = "executed"
    i: int = Field(ge=1, description="Action number in the run, from 1")
    subtask: str = Field(description="The qualified subtask that chose the move")
    move: Move = Field(description="The move executed")
    observation: ObservationRecord = Field(description="What the probe felt")
    t: float = Field(description="Run clock after the motion, s")
    replayed: Replayed = False


class ActionRecord(Record):
    """Per action, after the update: the belief, how the move was chosen, what it cost. The move and
    the observation are those of the ``executed`` record with the same ``i``."""

    type: Literal["action"] = "action"
    i: int = Field(ge=1, description="Action number in the run, from 1 (the executed record's)")
    subtask: str = Field(description="The qualified subtask that learnt from the observation")
    belief: Belief = Field(description="The belief after the update")
    selection: SelectionInfo = Field(description="How the move was chosen")
    timing: Timing = Field(description="What choosing, moving and updating cost")
    particles: ParticleSample | None = Field(description="Posterior sample, null with `log.particles: 0`")
    replayed: Replayed = False


class ArcRecord(Record):
    """Per state change."""

    type: Literal["arc"] = "arc"
    from_: str = Field(alias="from", description="The leaf subtask or nested terminal left (qualified)")
    to: str = Field(description="The state entered (qualified)")
    arc: str | None = Field(
        None,
        description="The arc as declared, 'SOURCE -> DEST'; null for a nested terminal's default propagation "
        "and for the end of a run by a limit",
    )
    scope: str | None = Field(None, description="The graph the arc belongs to ('' the top level)")
    index: int | None = Field(None, description="The arc's position in its graph's arcs list")
    event: str = Field(
        description="What fired it: 'contact', 'misses_in_a_row=4', 'finished=localized', or why the run failed"
    )
    carried: dict[str, tuple[float, float]] | None = Field(
        None,
        description="A `carry` arc: the DOFs the entered subtask's space leaves out that take the left "
        "belief's estimate, {dof: [value, std]} (m, rad); null on other arcs",
    )
    t: float = Field(description="Run clock, s")
    replayed: Replayed = False


class FaultRecord(Record):
    """The backend could not execute a move (link lost, protective stop...): the run ends failed."""

    type: Literal["fault"] = "fault"
    i: int = Field(ge=1, description="The number the action would have had")
    subtask: str = Field(description="The qualified subtask that chose the move")
    move: Move = Field(description="The move that was sent or about to be")
    reason: str = Field(description="The backend's message")
    t: float = Field(description="Run clock, s")


class NoiseCheckRecord(Record):
    """A stop rule fired into `localized` in a subtask whose filter checks its noise model
    (`noise_check`): the residuals of its accepted contacts at the refined estimate against the
    model's distribution (docs/refinement.md). When they say the model is too confident the arc
    is refused and the subtask goes on."""

    type: Literal["noise_check"] = "noise_check"
    subtask: str = Field(description="The qualified subtask")
    arc: str = Field(description="The arc refused or let through")
    contacts: int = Field(description="Accepted contacts tested")
    points_chi2: Real = Field(description="Sum of squared point residuals / sigma_p^2")
    points_dof: int = Field(description="Its degrees of freedom (contacts - DOFs)")
    points_p: Real = Field(description="P(chi^2 >= points_chi2) under the model")
    sigma_p_fit: Real = Field(description="The point noise the residuals suggest, m")
    normals_beyond: int = Field(description="Normals beyond 3 sigma_n of their face's (friction allowed for)")
    normals: int = Field(description="Normals tested")
    normals_p: Real = Field(description="Binomial P(that many or more) at the model's rate")
    false_alarm: float = Field(description="The stated false-alarm rate (half to each test)")
    refused: bool = Field(description="The model looked too confident: the arc was refused")
    t: float = Field(description="Run clock, s")
    wall_s: float = Field(description="Wall seconds the check took")


class FaceOutcome(Part):
    """The resting face at the end of a run whose last space has a face DOF."""

    estimate: int = Field(description="The face estimate: the stable pose of most probability mass (1-based)")
    probability: Real = Field(description="The probability mass on that face and those alike to it")
    alike: list[int] = Field(
        description="The kept faces touch cannot tell from it (the part's symmetry maps one onto the other), "
        "itself included"
    )
    probabilities: dict[str, Real] = Field(description="Probability mass per kept face number")
    true: int | None = Field(description="The true face in a simulated run, null for a real robot")
    right: bool | None = Field(description="The estimate is the true face or one alike to it; null for a real robot")
    true_dofs: dict[str, Real] | None = Field(
        description="The ground truth over the space's DOFs (x, y of the centre of mass, yaw, face), as the "
        "estimate is given; null for a real robot"
    )


class EndRecord(Record):
    """Once, last: the run's result (what `actsense run --json` prints). Absent when the process died."""

    type: Literal["end"] = "end"
    localized: bool = Field(description="The run ended in the terminal state `localized`")
    final_state: str = Field(description="The terminal state reached")
    estimate: dict[str, Real] = Field(
        description="Final estimate per DOF of the last subtask's space (m, rad): the pose of the belief's "
        "heaviest mode in its angles (the weighted mean of the particles within pi/2 of the peak in each angle)"
    )
    true_pose: dict[str, Real] | None = Field(description="Ground truth per DOF (m, rad), null for a real robot")
    target_estimate: Vec3 | None = Field(description="The task target's estimated position, m, world")
    target_error_m: Real | None = Field(description="Distance of the target estimate from the true target, m")
    mass_within: Real = Field(description="Final probability mass within the tolerance")
    actions: int = Field(description="Actions executed")
    contacts: int = Field(description="Of which ended by a contact")
    time: RunTime = Field(description="Where the run's time went")
    path: list[str] = Field(description="States visited, in order")
    log: str | None = Field(description="This log's path")
    policy: str | None = Field(description="The policy followed, or null")
    recoveries: int = Field(description="Updates that drew the belief afresh")
    reason: str = Field(description="Why the run failed ('' otherwise)")
    second_contact_s: Real | None = Field(description="Run clock at the second contact, s")
    particles: dict[str, int] = Field(description="Particle count per subtask")
    refined: Refined | None = Field(
        None, description="The least-squares refinement beside the filter's estimate; null with too few contacts"
    )
    noise_alarms: int = Field(0, description="Arcs into `localized` refused by the noise check")
    face: FaceOutcome | None = Field(None, description="The resting face, when the last space has a face DOF")


RECORD_TYPES: tuple[type[Record], ...] = (
    StartRecord,
    ExecutedRecord,
    ActionRecord,
    ArcRecord,
    FaultRecord,
    NoiseCheckRecord,
    EndRecord,
)
RunRecord = Annotated[Union[RECORD_TYPES], Field(discriminator="type")]  # noqa: UP007
RECORDS: TypeAdapter = TypeAdapter(RunRecord)

#: record types after which the log is fsync'ed (jsonl.py's module docstring)
FSYNC_TYPES = frozenset({"start", "arc", "end"})


def encode_record(record: Record) -> bytes:
    """One record as one strict-JSON line (UTF-8, ending in a newline; NaN and inf as null)."""
    return record.model_dump_json(by_alias=True).encode("utf-8") + b"\n"


# ---------------------------------------------------------------- the schema

SCHEMA_ID = "https://actsense.dev/schemas/runlog.schema.json"


def runlog_schema() -> dict:
    """JSON Schema (2020-12) of one run-log line."""
    schema = RECORDS.json_schema(by_alias=True)
    for d in schema.get("$defs", {}).values():  # every record carries its `type`
        if d.get("properties", {}).get("type", {}).get("const"):
            d["required"] = sorted(set(d.get("required", [])) | {"type"})
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["$id"] = SCHEMA_ID
    schema["title"] = "actsense run log record"
    schema["description"] = (
        "One record per line (JSONL, strict JSON: non-finite numbers are null). SI units; positions are "
        "probe-centre positions in the task's world (table) frame. Records: "
        + ", ".join(m.model_fields["type"].default for m in RECORD_TYPES)
        + "."
    )
    return schema


def runlog_schema_text() -> str:
    return json.dumps(runlog_schema(), indent=2, sort_keys=True) + "\n"


__all__ = [
    "ActionRecord",
    "ArcRecord",
    "BackendInfo",
    "Belief",
    "EndRecord",
    "ExecutedRecord",
    "FaultRecord",
    "FSYNC_TYPES",
    "Move",
    "NoiseCheckRecord",
    "ObservationRecord",
    "ParticleSample",
    "RECORDS",
    "RECORD_TYPES",
    "Record",
    "Refined",
    "RunRecord",
    "RunTime",
    "SelectionInfo",
    "StartRecord",
    "Timing",
    "WallTiming",
    "encode_record",
    "runlog_schema",
    "runlog_schema_text",
]
