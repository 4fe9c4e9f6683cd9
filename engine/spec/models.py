"""The task-graph spec: pydantic models that describe the YAML and nothing else.

Every primitive choice is a one-key mapping (``{face_touches: {faces: 4}}``) or, where it
needs no settings, its bare name (``selection: random``); both resolve through a
discriminated union so an unknown name fails with the list of valid ones.

The primitives' unions are not written here: each primitive declares its settings in its
registry entry (engine/build/builtins/, and plugins), and :func:`task_spec` makes the model task
files are validated with from those names and settings (``build.registry.spec_model``). The
classes below that hold a choice (``SubtaskSpec``, ``ArcSpec``, ``GraphSpec``,
``NestedSubtaskSpec``, ``TaskGraphSpec``) are the templates it types.
"""

from __future__ import annotations

import typing
from dataclasses import dataclass
from typing import Annotated, Any, Callable, ClassVar, Literal, Union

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

    x: Range | None = Field(
        None, description="[low, high] of the object's x (m, world frame); left out: not a DOF here (see `fixed`)"
    )
    y: Range | None = Field(
        None, description="[low, high] of the object's y (m, world frame); left out: not a DOF here (see `fixed`)"
    )
    z: Range | None = Field(
        None, description="[low, high] of the object's z (m, world frame); left out: not a DOF here (see `fixed`)"
    )
    roll: Range | None = Field(
        None, description="[low, high] of the object's roll (rad); left out: not a DOF here (see `fixed`)"
    )
    pitch: Range | None = Field(
        None, description="[low, high] of the object's pitch (rad); left out: not a DOF here (see `fixed`)"
    )
    yaw: Range | None = Field(
        None, description="[low, high] of the object's yaw (rad); left out: not a DOF here (see `fixed`)"
    )
    face: Literal["any"] | list[Annotated[int, Field(ge=1)]] | dict[Annotated[int, Field(ge=1)], NonNegative] | None = (
        Field(
            None,
            description="The resting face as a discrete DOF, over the part's stable poses (numbered as `rest: "
            "{stable: n}` numbers them, on the mesh as placed by `units`, `up` and `rest`): `any` for every "
            "stable pose with trimesh's probabilities, a list of numbers to keep (trimesh's probabilities, "
            "renormalised), or {number: weight} for your own prior (relative weights). A particle (x, y, yaw, "
            "face) is the part set down on that face, its centre of mass over (x, y), turned by yaw; z, roll "
            "and pitch come from the face. One number: the face is given",
        )
    )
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


def _model_tag(value: Any) -> str | None:
    return "object" if value is None else _choice_tag(value)


#: the kinds of primitive choice (the registries' and entry-point groups' names, actsense.KIND),
#: what one is called in messages, and the union's tag function
CHOICE_KINDS: dict[str, tuple[str, Callable[[Any], str | None]]] = {
    "models": ("object model", _model_tag),
    "actions": ("action space", _choice_tag),
    "inference": ("inference scheme", _choice_tag),
    "selection": ("action selection", _choice_tag),
    "events": ("event", _choice_tag),
}


def _camel(name: str) -> str:
    return "".join(part[:1].upper() + part[1:] for part in name.split("_"))


def _forbidding(body: type[BaseModel]) -> type[BaseModel]:
    """``body``, or a subclass of it that rejects unknown keys (as every spec model does)."""
    if body.model_config.get("extra") == "forbid":
        return body
    config = ConfigDict(**{**body.model_config, "extra": "forbid"})
    return type(
        body.__name__, (body,), {"model_config": config, "__module__": body.__module__, "__doc__": body.__doc__}
    )


def choice_model(name: str, settings: Any) -> type[Choice]:
    """The one-key Choice model ``{name: settings}`` (``NameChoice``).

    ``settings``: None (no settings: ``{name: {}}`` or the bare name), a pydantic model (its
    defaults make the bare name valid), or another type such as ``Annotated[int, Field(ge=1)]``
    (required, unless it is a one-value Literal, whose value is its default).
    """
    if settings is None or (isinstance(settings, type) and issubclass(settings, BaseModel)):
        body = _forbidding(settings or Empty)
        required = any(f.is_required() for f in body.model_fields.values())
        field: Any = (body, ... if required else body())
    else:
        inner = typing.get_args(settings)[0] if typing.get_origin(settings) is Annotated else settings
        values = typing.get_args(inner) if typing.get_origin(inner) is Literal else ()
        field = (settings, values[0] if len(values) == 1 else ...)
    return create_model(f"{_camel(name)}Choice", __base__=Choice, __module__=__name__, **{name: field})


class SubtaskSpec(Spec):
    # the choices are typed by `task_spec`; a choice's default is written as its name
    space: str = Field(description="Name of a configuration space in `spaces`")
    particles: Annotated[int, Field(ge=10, le=2_000_000)] = Field(5000, description="Particle count")
    model: Choice = Field("object", description="Object model: the mesh or a shape derived from it")
    actions: Choice = Field("face_touches", description="Action space")
    inference: Choice = Field("particle_filter", description="Inference scheme")
    selection: Choice = Field("random", description="Action-selection scheme")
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
    subtasks: dict[str, "AnySubtask"] = Field(
        default_factory=dict, description="Subtasks (or nested graphs) of the inner graph, by name"
    )
    arcs: list["ArcSpec"] | None = Field(
        None, description="Arcs between the inner subtasks and to its terminals; default: localized on the tolerance"
    )
    start: str | None = Field(None, description="First inner subtask (default: the only one)")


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


# ---------------------------------------------------------------- arcs


class ArcSpec(Spec):
    from_: str = Field(alias="from", description="Source subtask, or '*' for any subtask")
    to: str = Field(description="Target subtask or terminal state")
    when: Choice = Field(description="The event that fires the arc, by name (see Events below)")  # typed by `task_spec`
    transfer: Literal["auto", "lift", "project", "reset", "carry"] = Field(
        "auto",
        description="How the belief moves to the target's space: keep shared DOFs and draw new ones "
        "(auto), lift, project, start afresh (reset), or carry: as auto, and the DOFs the target's space "
        "leaves out are fixed at this belief's estimate (not the space's `fixed`), while those it adds that "
        "were carried here are drawn about their carried estimate (docs/task-graphs.md)",
    )


# ---------------------------------------------------------------- backends


class PoseSpec(Spec):
    """A pose; DOFs left out are drawn from the prior by the seed."""

    x: float | None = Field(None, description="x of the pose (m, world frame); left out: drawn by the seed")
    y: float | None = Field(None, description="y of the pose (m, world frame); left out: drawn by the seed")
    z: float | None = Field(None, description="z of the pose (m, world frame); left out: drawn by the seed")
    roll: float | None = Field(None, description="roll of the pose (rad, world frame); left out: drawn by the seed")
    pitch: float | None = Field(None, description="pitch of the pose (rad, world frame); left out: drawn by the seed")
    yaw: float | None = Field(None, description="yaw of the pose (rad, world frame); left out: drawn by the seed")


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
    force_threshold: Positive = Field(
        2.0,
        description="A guarded move stops when the sensed force exceeds this (N); run on a robot "
        "(--backend tcp://), the guard of every move",
    )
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

    parts: ClassVar[SpecParts | None] = None  # the models a `task_spec` class is made of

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


# ---------------------------------------------------------------- the model task files are validated with


@dataclass(frozen=True)
class SpecParts:
    """The models :func:`task_spec` made, for the code that needs one of them (the default arc,
    the reference): the choice models by kind and name, each kind's union, and the typed
    templates."""

    members: dict[str, dict[str, type[Choice]]]
    unions: dict[str, Any]
    subtask: type[SubtaskSpec]
    nested: type[NestedSubtaskSpec]
    graph: type[GraphSpec]
    arc: type[ArcSpec]


def _retyped(base: type[Spec], members: dict[str, dict[str, type[Choice]]] | None = None, **types: Any) -> type[Spec]:
    """A subclass of ``base`` (same name) whose fields ``types`` take new annotations, other field
    info kept; a default written as a choice's name becomes that choice (``members``: field ->
    the choice models of its union, by name)."""
    fields = {}
    for key, tp in types.items():
        f = base.model_fields[key]
        extra = {"description": f.description, "alias": f.alias}
        if f.default_factory is not None:
            fields[key] = (tp, Field(default_factory=f.default_factory, **extra))
        elif isinstance(f.default, str) and members is not None:
            fields[key] = (tp, Field(members[key][f.default].model_validate(f.default), **extra))
        else:
            fields[key] = (tp, Field(f.default, **extra))
    return create_model(base.__name__, __base__=base, __module__=__name__, __doc__=base.__doc__, **fields)


def task_spec(choices: dict[str, dict[str, Any]]) -> type[TaskGraphSpec]:
    """The TaskGraphSpec whose primitive choices are ``choices``: kind (a key of CHOICE_KINDS)
    -> name -> settings type, in the order the union lists them. Its ``parts`` hold the models
    it is made of."""
    members = {kind: {n: choice_model(n, s) for n, s in choices[kind].items()} for kind in CHOICE_KINDS}
    unions = {kind: choice(*members[kind].values(), what=what, tag=tag) for kind, (what, tag) in CHOICE_KINDS.items()}
    fields = {"model": "models", "actions": "actions", "inference": "inference", "selection": "selection"}
    sub = _retyped(
        SubtaskSpec, {key: members[kind] for key, kind in fields.items()}, **{k: unions[v] for k, v in fields.items()}
    )
    arc = _retyped(ArcSpec, when=unions["events"])
    graph = _retyped(GraphSpec, subtasks=dict[str, "AnyTypedSubtask"], arcs=list[arc] | None)  # noqa: F821
    nested = _retyped(NestedSubtaskSpec, graph=graph)
    any_subtask = Annotated[
        Union[Annotated[sub, Tag("subtask")], Annotated[nested, Tag("graph")]], Discriminator(_subtask_tag)
    ]
    graph.model_rebuild(_types_namespace={"AnyTypedSubtask": any_subtask})
    nested.model_rebuild(force=True)
    spec = _retyped(TaskGraphSpec, subtasks=dict[str, any_subtask], arcs=list[arc] | None)
    spec.parts = SpecParts(members, unions, sub, nested, graph, arc)
    return spec
