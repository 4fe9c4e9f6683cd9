"""The task-graph spec: pydantic models that describe the YAML and nothing else.

Every primitive choice is a one-key mapping (``{face_touches: {faces: 4}}``) or, where it
needs no settings, its bare name (``selection: random``); both resolve through a
discriminated union so an unknown name fails with the list of valid ones.
"""

from __future__ import annotations

import typing
from typing import Annotated, Any, Callable, Literal, Union

from pydantic import BaseModel, ConfigDict, Discriminator, Field, Tag, create_model, model_validator

Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]
Range = tuple[float, float]
DofName = Literal["x", "y", "z", "roll", "pitch", "yaw"]


class Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", populate_by_name=True, allow_inf_nan=False)  # NaN/inf: an error


def _choice_tag(value: Any) -> str | None:
    """The tag of a one-key choice: its bare name, its only key, or a built model's field."""
    if isinstance(value, str):
        return value
    if isinstance(value, dict) and len(value) == 1:
        return next(iter(value))
    if isinstance(value, BaseModel):
        return next(iter(type(value).model_fields))
    return None


class Empty(Spec):
    """A choice that takes no settings."""


class Choice(Spec):
    """A one-key wrapper; a bare string or a null body means the defaults."""

    @model_validator(mode="before")
    @classmethod
    def _shorthand(cls, value: Any) -> Any:
        (name,) = cls.model_fields
        if isinstance(value, str) and value == name:
            return {name: {}}
        if isinstance(value, dict) and len(value) == 1 and value.get(name, 0) is None:
            return {name: {}}
        return value

    @property
    def kind(self) -> str:
        return next(iter(type(self).model_fields))

    @property
    def body(self) -> Any:
        return getattr(self, self.kind)


def choice(*members: type[Choice], what: str, tag: Callable[[Any], str | None] = _choice_tag):
    """Annotated discriminated union over one-key Choice models (adding a member is one argument)."""
    names = [next(iter(m.model_fields)) for m in members]
    tagged = tuple(Annotated[m, Tag(n)] for m, n in zip(members, names))
    return Annotated[
        Union[tagged],  # type: ignore[valid-type]
        Discriminator(
            tag,
            custom_error_type="unknown_choice",
            custom_error_message=f"unknown {what}; expected one of: {', '.join(names)}",
            custom_error_context={"expected": ", ".join(names)},
        ),
    ]


def choice_members(union: Any) -> list[type[Choice]]:
    """The Choice models of a union made by `choice`."""
    inner = typing.get_args(union)[0]  # Union[...] of Annotated members; one member flattens
    if isinstance(inner, type):
        return [inner]
    return [typing.get_args(m)[0] for m in typing.get_args(inner)]


# ---------------------------------------------------------------- object, scene, probe


class StableRest(Spec):
    stable: Annotated[int, Field(ge=1)] = Field(
        description="Rest on the n-th most probable stable pose (1 = the most probable)"
    )


class ObjectSpec(Spec):
    mesh: str = Field(description="Mesh file (STL/OBJ/PLY), relative to this YAML file; object frame, in `units`")
    units: Literal["m", "cm", "mm", "in"] = Field("m", description="Length unit of the mesh file's coordinates")
    up: Literal["z", "y", "x"] = Field("z", description="The mesh file's axis that points up (CAD exports often use y)")
    rest: Literal["stable"] | StableRest | None = Field(
        None,
        description="Set the part down on one of its stable resting poses (trimesh.poses.compute_stable_poses): "
        "`stable` for the most probable, `{stable: n}` for the n-th; the pose's origin is the centroid's footprint "
        "on the table. Without it the mesh frame is used as it is (after `units` and `up`), resting on z = 0",
    )
    target: tuple[float, float, float] | None = Field(
        None,
        description="Target point in the object frame (m, after units, up and rest): the point the stop rule "
        "and mass_within events measure",
    )


class WorkspaceSpec(Spec):
    x: Range = Field(description="Probe-centre x range (m, world)")
    y: Range = Field(description="Probe-centre y range (m, world)")
    z: Range = Field(description="Probe-centre z range (m, world); never below table + probe radius")


class SceneSpec(Spec):
    table_height: float = Field(0.0, description="Height of the table top (m, world); objects rest on it")
    workspace: WorkspaceSpec = Field(description="The box the probe centre may occupy; no motion leaves it")


class ProbeSpec(Spec):
    radius: Positive = Field(0.005, description="Radius of the spherical probe (m)")
    touch_speed: Positive = Field(0.05, description="Speed of the touching segment of a move (m/s)")
    transit_speed: Positive = Field(0.25, description="Speed of approach and retract motions (m/s)")
    overhead: NonNegative = Field(0.5, description="Fixed time per action (s): contact detection, settling")


class SpaceSpec(Spec):
    """Ranges over a subset of the pose DOFs; DOFs left out are fixed by the scene."""

    x: Range | None = None
    y: Range | None = None
    z: Range | None = None
    roll: Range | None = None
    pitch: Range | None = None
    yaw: Range | None = None
    fixed: dict[DofName, float] = Field(
        default_factory=dict, description="Values of DOFs not in the space (default: z = table height, angles 0)"
    )
    resolution: dict[DofName, Positive] = Field(
        default_factory=dict, description="Grid step per DOF for Eq. 1 and histogram entropy"
    )

    def ranges(self) -> dict[str, Range]:
        return {d: getattr(self, d) for d in ("x", "y", "z", "roll", "pitch", "yaw") if getattr(self, d) is not None}


class ToleranceSpec(Spec):
    radius: Positive = Field(0.005, description="Tolerance radius about the target estimate (m)")
    at_least: Annotated[float, Field(gt=0, le=1)] = Field(0.8, description="Probability mass required")


class LimitsSpec(Spec):
    max_actions: Annotated[int, Field(ge=1)] = Field(150, description="Fail after this many actions in the whole run")
    max_time: Positive = Field(900.0, description="Fail after this much task time in the whole run (s, run clock)")


class LogSpec(Spec):
    particles: Annotated[int, Field(ge=0, le=100_000)] = Field(
        200,
        description="Particles sampled by weight into every `action` record of the run log, for plots "
        "(0 = none); drawn from a generator of their own, so logging never changes the run",
    )


# ---------------------------------------------------------------- primitive choices


class ObjectRef(Choice):
    object: Empty = Empty()


class BoundingCylinderModel(Choice):
    bounding_cylinder: Literal["object"] = "object"


class ConvexHullModel(Choice):
    convex_hull: Literal["object"] = "object"


class BoundingBoxModel(Choice):
    bounding_box: Literal["object"] = "object"


def _model_tag(value: Any) -> str | None:
    return "object" if value is None else _choice_tag(value)


ModelChoice = choice(
    ObjectRef, BoundingCylinderModel, ConvexHullModel, BoundingBoxModel, what="object model", tag=_model_tag
)


class FaceTouchesSpec(Spec):
    faces: Annotated[int, Field(ge=1)] = Field(4, description="Aim at this many of the largest planar faces")
    standoff: Positive = Field(0.03, description="Start this far off the face along its normal (m)")
    overshoot: Positive = Field(0.03, description="Move this far past the face before giving up (m)")
    sides_only: bool = Field(True, description="Only faces within 60 degrees of vertical (touched sideways)")
    reachable: bool = Field(
        False,
        description="Only offer touches that reach their face in the best-estimate pose (nothing in the "
        "probe's way down to the standoff point or before the face): drops faces behind another part of "
        "the object, such as a step's face above a lower section",
    )


class FaceTouchesChoice(Choice):
    face_touches: FaceTouchesSpec = FaceTouchesSpec()


class ZigzagSpec(Spec):
    """Section 7.2's S1: parallel sweeps across the table, back and forth (zig-zag)."""

    spacing: Positive | Literal["auto"] = Field(
        "auto",
        description="Distance between sweep lines (m); auto: 0.9 x the narrowest solid width of the part's cross-section at the sweep height, over every yaw, probe diameter included",
    )
    height: Positive | Literal["auto"] = Field(
        "auto",
        description="Probe-centre height above the table (m); auto: from the part's cross-sections, the height whose section is widest at every yaw and fills the footprint best (never through a slot or bore), with a second height for later passes",
    )
    axis: Literal["x", "y"] = Field("x", description="Sweep lines run along this axis")
    margin: NonNegative = Field(0.02, description="Start and end this far beyond where the object can be (m)")
    speed: Positive | None = Field(None, description="Sweep speed (m/s); default the probe's touch speed")


class ZigzagChoice(Choice):
    zigzag: ZigzagSpec = ZigzagSpec()


ActionChoice = choice(FaceTouchesChoice, ZigzagChoice, what="action space")


class ParticleFilterSpec(Spec):
    sigma_p: Positive = Field(0.005, description="Contact point noise (m), Eq. 12")
    sigma_n: Positive = Field(0.1, description="Contact normal noise, Eq. 13")
    alpha_length: Positive = Field(0.005, description="lambda of alpha(l) = exp(-l / lambda) (m), Eq. 6")
    alpha_min: Annotated[float, Field(gt=0, lt=1)] = Field(1e-3, description="Floor of alpha(l)")
    beta: Annotated[float, Field(gt=0, lt=1)] = Field(1e-3, description="False-contact rate, Eq. 6")
    normal_outlier: Annotated[float, Field(ge=0, lt=1)] = Field(
        0.01, description="Flat outlier weight in the normal likelihood (edge and vertex contacts); 0 = Eq. 13"
    )
    friction: NonNegative = Field(
        0.0,
        description="Coulomb mu the normal term allows for: a force probe's measured normal is tilted up to "
        "atan mu off the face, opposite to the sliding; 0 = Eq. 13",
    )
    normal_model: Literal["arc", "cone"] = Field(
        "arc",
        description="With friction: the measured normal may lie on the arc from the face normal toward the "
        "reversed motion (arc), or anywhere within atan mu of it (cone); the distance beyond is Gaussian in sigma_n",
    )
    sigma_contact: NonNegative = Field(0.001, description="Transition noise on contact, linear DOFs (m), Eq. 24")
    sigma_contact_angle: NonNegative = Field(0.005, description="Transition noise on contact, angles (rad), Eq. 24")
    resample_threshold: Annotated[float, Field(gt=0, le=1)] = Field(0.5, description="Resample when ESS < this * N")
    roughening: NonNegative = Field(0.2, description="Gordon roughening constant K after resampling")
    recovery_sigmas: Positive = Field(5.0, description="Recover when every particle misses a touch by this many sigmas")
    min_ess: Annotated[float, Field(ge=0, le=1)] = Field(
        0.05,
        description="Temper the update (progressive correction) when it would leave fewer than this * N effective particles",
    )
    max_stages: Annotated[int, Field(ge=1, le=50)] = Field(
        8, description="At most this many tempered stages per update"
    )
    regularization: NonNegative = Field(
        0.75,
        description="Scale of the regularised filter's kernel after resampling (x the Gaussian-optimal "
        "bandwidth x the posterior's spread per DOF); 0: Gordon roughening instead",
    )


class ParticleFilterChoice(Choice):
    particle_filter: ParticleFilterSpec = ParticleFilterSpec()


InferenceChoice = choice(ParticleFilterChoice, what="inference scheme")


class RandomChoice(Choice):
    random: Empty = Empty()


class SequentialChoice(Choice):
    sequential: Empty = Empty()


class GainSettings(Spec):
    """Expected information gain (Eqs. 2, 26) with the subtask's filter's measurement model."""

    hypotheses: Annotated[int, Field(ge=1, le=100_000)] = Field(
        100, description="M: outcomes simulated per candidate, hypotheses drawn from the belief by weight"
    )
    particles: Annotated[int, Field(ge=1, le=100_000)] = Field(
        1000, description="P: particles the posterior entropy is computed on (subsample by weight)"
    )


class EntropyMinSpec(GainSettings):
    """Entropy minimization: the best expected gain over a full candidate set (Eq. 2)."""

    candidates: Annotated[int, Field(ge=1, le=100_000)] = Field(
        50, description="n: candidate moves scored per decision"
    )


class EntropyMinChoice(Choice):
    entropy_min: EntropyMinSpec = EntropyMinSpec()


class ActReasonSpec(GainSettings):
    """act-reason (Algorithm 1): evaluate candidates while the best one still fits t_alloc."""

    t_alloc: Literal["eq27"] | NonNegative = Field(
        "eq27",
        description="Time allowed per action, reasoning + execution (s): a number, or eq27: "
        "t_rand + Pi (t_ent - t_rand), Pi = mass within tolerance / at_least (Eqs. 27, 28)",
    )
    candidates_max: Annotated[int, Field(ge=1, le=100_000)] = Field(
        100, description="Candidate moves sampled per round of Algorithm 1 (bounds one round's work)"
    )
    n_full: Annotated[int, Field(ge=1, le=100_000)] = Field(
        50, description="Candidates of a full entropy minimization, for t_ent = t_rand + t_prep + n_full t_eval"
    )
    t_eval_prior: NonNegative = Field(0.05, description="Evaluation time of one candidate before any is measured (s)")
    t_prep_prior: NonNegative = Field(
        0.05, description="Per-decision set-up time of the gain before any is measured (s)"
    )
    max_doublings: Annotated[int, Field(ge=0, le=64)] = Field(
        6, description="Doublings of t_alloc on 'stay still' before a random candidate is taken"
    )
    objective: Literal["rate", "gain"] = Field(
        "rate",
        description="What the chosen move maximises: rate, expected information per second of its "
        "(contact-aware) execution; gain, expected information (Algorithm 1 as written)",
    )
    stop: Literal["value", "budget"] = Field(
        "value",
        description="When a decision stops thinking: value, as soon as one more evaluation is expected "
        "to lower the decision's information per second (thinking included), within t_alloc; budget, "
        "only when t_alloc is used up (Algorithm 1 as written)",
    )
    min_evaluations: Annotated[int, Field(ge=2, le=100_000)] = Field(
        3, description="Evaluations a decision always makes (within t_alloc) before the value stop may end it"
    )
    refine: Annotated[int, Field(ge=0, le=1000)] = Field(
        0,
        description="Re-score this many of a decision's best candidates on a fresh, larger hypothesis "
        "sample and choose among them by it (0: no re-scoring)",
    )
    refine_hypotheses: Annotated[int, Field(ge=1, le=100_000)] = Field(
        100, description="Hypotheses of the re-scoring sample"
    )
    screen: bool = Field(
        True,
        description="Rank each round's candidates first by a cheap estimate of their information (the "
        "hypotheses' predicted observations, all candidates in one batch) per expected second, and give "
        "only the best screen_top the full evaluation",
    )
    screen_top: Annotated[int, Field(ge=1, le=100_000)] = Field(
        5, description="With screen: full evaluations per decision, best-screened first (within t_alloc)"
    )


class ActReasonChoice(Choice):
    act_reason: ActReasonSpec = ActReasonSpec()


SelectionChoice = choice(RandomChoice, SequentialChoice, EntropyMinChoice, ActReasonChoice, what="action selection")


class SubtaskSpec(Spec):
    space: str = Field(description="Name of a configuration space in `spaces`")
    particles: Annotated[int, Field(ge=10, le=2_000_000)] = Field(5000, description="Particle count")
    model: ModelChoice = Field(ObjectRef(), description="Object model: the mesh or a shape derived from it")
    actions: ActionChoice = Field(FaceTouchesChoice(), description="Action space")
    inference: InferenceChoice = Field(ParticleFilterChoice(), description="Inference scheme")
    selection: SelectionChoice = Field(RandomChoice(), description="Action-selection scheme")
    geometry: Literal["auto", "exact", "grid"] = Field(
        "auto",
        description="Geometry kernel of the filter and selector: exact (AABB tree), grid (signed distance "
        "grid, faster, approximate) or auto: the grid when its cell is no larger than sigma_p, else exact",
    )
    grid_resolution: Annotated[int, Field(ge=16, le=512)] | None = Field(
        None, description="Grid cells along the object's longest side; default derived from sigma_p (128 to 160)"
    )


class GraphSpec(Spec):
    """A task graph nested in a subtask: inline, or the graph part of another task file."""

    file: str | None = Field(None, description="A task file whose spaces, subtasks, arcs and start make this graph")
    spaces: dict[str, SpaceSpec] = Field(
        default_factory=dict, description="Spaces of the inner graph (add to the outer ones)"
    )
    subtasks: dict[str, "AnySubtask"] = Field(default_factory=dict)
    arcs: list["ArcSpec"] | None = None
    start: str | None = None


class NestedSubtaskSpec(Spec):
    graph: GraphSpec


def _subtask_tag(value: Any) -> str:
    if isinstance(value, dict):
        return "graph" if "graph" in value else "subtask"
    return "graph" if isinstance(value, NestedSubtaskSpec) else "subtask"


AnySubtask = Annotated[
    Union[Annotated[SubtaskSpec, Tag("subtask")], Annotated[NestedSubtaskSpec, Tag("graph")]],
    Discriminator(_subtask_tag),
]


# ---------------------------------------------------------------- events and arcs


class MassWithinSpec(Spec):
    radius: Positive | None = Field(None, description="Tolerance radius (m); default the task's tolerance.radius")
    at_least: Annotated[float, Field(gt=0, le=1)] | None = Field(
        None, description="Probability mass required; default the task's tolerance.at_least"
    )


class MassWithinChoice(Choice):
    mass_within: MassWithinSpec = MassWithinSpec()


class MissesInARowChoice(Choice):
    misses_in_a_row: Annotated[int, Field(ge=1)]


class EntropyBelowChoice(Choice):
    entropy_below: float


class ActionsOverChoice(Choice):
    actions_over: Annotated[int, Field(ge=0)]


class TimeOverChoice(Choice):
    time_over: NonNegative


class SignalChoice(Choice):
    signal: str


class FinishedChoice(Choice):
    finished: str = Field(description="A nested graph in this subtask reached this terminal state")


class ContactChoice(Choice):
    contact: Empty = Empty()


class NoContactChoice(Choice):
    no_contact: Empty = Empty()


EventChoice = choice(
    ContactChoice,
    NoContactChoice,
    MissesInARowChoice,
    MassWithinChoice,
    EntropyBelowChoice,
    ActionsOverChoice,
    TimeOverChoice,
    SignalChoice,
    FinishedChoice,
    what="event",
)


class ArcSpec(Spec):
    from_: str = Field(alias="from", description="Source subtask, or '*' for any subtask")
    to: str = Field(description="Target subtask or terminal state")
    when: EventChoice
    transfer: Literal["auto", "lift", "project", "reset"] = Field(
        "auto",
        description="How the belief moves to the target's space: keep shared DOFs and draw new ones "
        "(auto), lift, project, or start afresh (reset)",
    )


# ---------------------------------------------------------------- backends


class PoseSpec(Spec):
    """A pose; DOFs left out are drawn from the prior by the seed."""

    x: float | None = None
    y: float | None = None
    z: float | None = None
    roll: float | None = None
    pitch: float | None = None
    yaw: float | None = None


class SimBackendSpec(Spec):
    point_noise: NonNegative = Field(0.001, description="Std of the simulated contact point (m)")
    normal_noise: NonNegative = Field(0.03, description="Std of the simulated contact normal (per component)")
    false_negative_rate: Annotated[float, Field(ge=0, le=1)] = Field(
        0.1, description="Chance that a grazing contact goes undetected"
    )
    grazing_angle: Annotated[float, Field(gt=0, lt=90)] = Field(
        75.0, description="Contacts whose normal is more than this many degrees from the motion are grazing"
    )
    true_pose: PoseSpec | None = Field(
        None, description="Ground truth; drawn from the start space by the seed if absent"
    )


class SimChoice(Choice):
    sim: SimBackendSpec = SimBackendSpec()


class PhysicsBackendSpec(Spec):
    """The PyBullet force probe (docs/backends.md); defaults model a UR-class arm with a wrist F/T
    sensor and a steel ball tip touching a machined part."""

    friction: NonNegative = Field(0.3, description="Coulomb friction coefficient mu between tip and part")
    contact_stiffness: Positive = Field(2.0e4, description="Contact stiffness (N/m): tip, part and flange in series")
    contact_damping: NonNegative = Field(200.0, description="Contact damping (N s/m)")
    force_threshold: Positive = Field(2.0, description="A guarded move stops when the sensed force exceeds this (N)")
    force_noise: NonNegative = Field(0.05, description="F/T sensor noise, std per axis and sample (N)")
    force_bias: NonNegative = Field(
        0.05, description="F/T sensor bias after taring, std per axis, drawn once per run (N)"
    )
    position_noise: NonNegative = Field(5.0e-5, description="Std of the robot's reported stop position (m)")
    control_rate: Annotated[float, Field(ge=500, le=20000)] = Field(
        1000.0, description="Rate of the position controller, the simulation step and the sensor (Hz)"
    )
    probe_mass: Positive = Field(0.5, description="Effective mass the controller moves (kg)")
    controller_bandwidth: Positive = Field(
        10.0, description="Natural frequency of the critically damped PD controller (Hz)"
    )
    approach_margin: Positive = Field(
        0.002,
        description="Closer than this to the part the probe is stepped at control_rate; farther, free flight is "
        "advanced by the engine's closest-point query (m)",
    )
    settle_time: Positive = Field(
        0.2, description="At most this long to bring the probe to rest after the threshold (s)"
    )
    rest_speed: Positive = Field(
        5e-4, description="The probe is at rest (the stop position is read) below this speed (m/s)"
    )
    object_mass: Positive | None = Field(
        None,
        description="Mass of the part (kg): absent, the part is fixed on the table; set, it is free and can be pushed",
    )
    fast_forward: bool = Field(
        True, description="Advance free flight by closest-point queries (false: step everywhere)"
    )
    true_pose: PoseSpec | None = Field(
        None, description="Ground truth; drawn from the start space by the seed if absent"
    )


class PhysicsChoice(Choice):
    physics: PhysicsBackendSpec = PhysicsBackendSpec()


class RemoteTimeoutsSpec(Spec):
    """Seconds the engine waits on the robot link before it stops the probe and fails the run."""

    connect: Positive = Field(5.0, description="TCP connect (s)")
    handshake: Positive = Field(5.0, description="hello -> welcome (s)")
    ack: Positive = Field(2.0, description="a move -> accepted (s)")
    move_slack: NonNegative = Field(
        0.5, description="A move's deadline is ack + its expected duration x (1 + move_slack) + move_margin"
    )
    move_margin: NonNegative = Field(5.0, description="Added to every move's deadline (s)")
    close: Positive = Field(2.0, description="Waiting for the server when the run ends (s)")


class RemoteBackendSpec(Spec):
    """A robot behind `actsense serve` (docs/protocol.md); `--backend tcp://HOST:PORT` overrides the address."""

    address: Annotated[str, Field(pattern=r"^\S+:[0-9]{1,5}$")] | None = Field(
        None, description="HOST:PORT of the server, e.g. 127.0.0.1:7870"
    )
    token_file: str | None = Field(
        None, description="File holding the server's shared secret, relative to this YAML file"
    )
    force_threshold: Positive = Field(5.0, description="Guard of every move: stop above this force (N)")
    timeouts: RemoteTimeoutsSpec = Field(RemoteTimeoutsSpec(), description="Link timeouts")


class RemoteChoice(Choice):
    remote: RemoteBackendSpec = RemoteBackendSpec()


BackendChoice = choice(SimChoice, PhysicsChoice, RemoteChoice, what="backend")


# ---------------------------------------------------------------- the task graph


class TaskGraphSpec(Spec):
    """A task graph: spaces, subtasks, arcs fired by events, a start and terminal states."""

    version: Literal[1] = Field(description="The format's version: 1")
    name: str | None = Field(None, description="Name for logs and tables (default: the file's stem)")
    description: str | None = Field(None, description="Free text")
    object: ObjectSpec = Field(description="The object to localize")
    scene: SceneSpec = Field(description="The table and the workspace")
    probe: ProbeSpec = Field(ProbeSpec(), description="The spherical probe and its speeds")
    tolerance: ToleranceSpec = Field(ToleranceSpec(), description="The stop rule and progress metric (Eq. 28)")
    limits: LimitsSpec = Field(LimitsSpec(), description="Action and time budgets for the whole run")
    log: LogSpec = Field(LogSpec(), description="What the run log records")
    spaces: dict[str, SpaceSpec] = Field(description="Configuration spaces by name")
    subtasks: dict[str, AnySubtask] = Field(description="Subtasks (or nested graphs) by name")
    arcs: list[ArcSpec] | None = Field(
        None, description="Checked in order after every action; default: localized on the tolerance"
    )
    start: str | None = Field(None, description="First subtask (default: the only one)")
    terminals: list[str] = Field(default_factory=list, description="User terminal states besides localized, failed")
    policies: dict[str, list[str]] = Field(
        default_factory=dict, description="Named paths through the graph: the subtasks each policy may visit"
    )
    default_policy: str | None = Field(
        None,
        description="The policy used when none is named: a policy name, or 'random' (drawn by the seed); "
        "default the first one",
    )
    backend: BackendChoice = Field(SimChoice(), description="Default backend settings")


TERMINALS = ("localized", "failed")


GraphSpec.model_rebuild()
NestedSubtaskSpec.model_rebuild()
TaskGraphSpec.model_rebuild()


# ---------------------------------------------------------------- the spec with installed plugins

#: the registry kind (entry-point group actsense.KIND) of each plugin-extensible union
PLUGIN_UNIONS: dict[str, tuple[str, Any]] = {
    "models": ("object model", ModelChoice),
    "actions": ("action space", ActionChoice),
    "inference": ("inference scheme", InferenceChoice),
    "selection": ("action selection", SelectionChoice),
    "events": ("event", EventChoice),
}


def plugin_choice(name: str, settings: type[BaseModel] | None) -> type[Choice]:
    """The one-key Choice model of a plugin: ``{name: settings}`` (or the bare name)."""
    body = settings or Empty
    if body.model_config.get("extra") != "forbid":  # unknown keys are errors, as for built-ins
        body = type(
            body.__name__,
            (body,),
            {
                "model_config": ConfigDict(**{**body.model_config, "extra": "forbid"}),
                "__module__": body.__module__,
                "__doc__": body.__doc__,
            },
        )
    required = any(f.is_required() for f in body.model_fields.values())
    default = ... if required else Field(default_factory=body)
    return create_model(f"{name}_choice", __base__=Choice, __module__=__name__, **{name: (body, default)})


def _retyped(base: type[Spec], name: str, **types: Any) -> type[Spec]:
    """A subclass of ``base`` whose fields ``types`` take new annotations (other field info kept)."""
    fields = {}
    for key, tp in types.items():
        f = base.model_fields[key]
        extra = {"description": f.description, "alias": f.alias}
        if f.default_factory is not None:
            fields[key] = (tp, Field(default_factory=f.default_factory, **extra))
        else:
            fields[key] = (tp, Field(f.default, **extra))
    return create_model(name, __base__=base, __module__=__name__, **fields)


def extended_spec(plugins: dict[str, dict[str, Any]]) -> type[TaskGraphSpec]:
    """TaskGraphSpec whose unions also hold the plugins (kind -> name -> settings model)."""
    unions = {}
    for kind, (what, union) in PLUGIN_UNIONS.items():
        tag = _model_tag if kind == "models" else _choice_tag
        extra = [plugin_choice(n, m) for n, m in sorted(plugins.get(kind, {}).items())]
        unions[kind] = choice(*choice_members(union), *extra, what=what, tag=tag)
    sub = _retyped(
        SubtaskSpec,
        "SubtaskSpec",
        model=unions["models"],
        actions=unions["actions"],
        inference=unions["inference"],
        selection=unions["selection"],
    )
    arc = _retyped(ArcSpec, "ArcSpec", when=unions["events"])
    graph = _retyped(GraphSpec, "GraphSpec", subtasks=dict[str, "AnyExtendedSubtask"], arcs=list[arc] | None)  # noqa: F821
    nested = _retyped(NestedSubtaskSpec, "NestedSubtaskSpec", graph=graph)
    any_subtask = Annotated[
        Union[Annotated[sub, Tag("subtask")], Annotated[nested, Tag("graph")]], Discriminator(_subtask_tag)
    ]
    graph.model_rebuild(_types_namespace={"AnyExtendedSubtask": any_subtask})
    nested.model_rebuild(force=True)
    return _retyped(TaskGraphSpec, "TaskGraphSpec", subtasks=dict[str, any_subtask], arcs=list[arc] | None)
