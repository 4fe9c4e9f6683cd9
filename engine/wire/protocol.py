"""The probe link's wire protocol, version 1: every message defined once, as a pydantic model.

Newline-delimited JSON over TCP: one UTF-8 JSON object per line, at most ``MAX_LINE_BYTES``
bytes including the newline. Every message carries ``type`` (the discriminator) and ``v``
(the protocol version, 1). SI units throughout: metres, m/s, newtons, seconds; every position
is a probe-centre position in the task's world (table) frame. Every float must be finite (NaN
and infinities are rejected, and so are unknown fields).

Types are strict: a number field takes a JSON number only (an integer such as ``1`` is taken as
``1.0``, since JSON writers print whole floats that way), never a string (``"0.05"``) nor a
boolean (``true``); an integer field (``seq``) takes an integer only. The model checks structure
(types, finiteness, required fields); the ranges a robot allows (speeds, the force threshold, the
number of waypoints) are the server's safety check, answered with ``rejected``, not ``error``.

``docs/protocol.md`` and ``schemas/probe-protocol.schema.json`` are generated from these models
(`actsense schema`; a test checks that both are fresh).
"""

from __future__ import annotations

import json
import math
from typing import Annotated, Any, Literal, Union

import pydantic_core
from pydantic import BaseModel, ConfigDict, Field, Strict, TypeAdapter, ValidationError, field_validator

from actsense.primitives.errors import ActsenseError

PROTOCOL_VERSION = 1
MAX_LINE_BYTES = 1 << 20  # 1 MiB, newline included
MAX_WAYPOINTS = 1000  # a guarded_move with more (or fewer than 2) is rejected BAD_MOVE
MIN_HEARTBEAT_S = 0.01  # s: the shortest heartbeat period a server may ask for (the client refuses less)
ID_PATTERN = r"^[A-Za-z0-9_.:-]{1,64}$"
MOVE_RESULTS_KEPT = 1000  # results a server with `move_results` keeps in memory (its journal keeps all)

# ---------------------------------------------------------------- codes

ERROR_CODES: dict[str, str] = {
    "BAD_MESSAGE": "The line is not JSON, not an object, an unknown type, a missing or unknown field, a wrong "
    "type (a string or a boolean where a number belongs, a float where an integer belongs), or a non-finite "
    "number. The connection closes.",
    "LINE_TOO_LONG": f"A line longer than {MAX_LINE_BYTES} bytes. The connection closes.",
    "VERSION_MISMATCH": "The message's `v` is not the server's protocol version. The connection closes.",
    "BAD_TOKEN": "`hello` without the token, or with a wrong one, on a server that requires one. The "
    "connection closes.",
    "BUSY": "Another client controls the robot (only one at a time); or, sent to a connection still "
    "waiting for its `hello`, too many connections are waiting (the server's pending cap): the oldest "
    "one makes room for a new one. The connection closes.",
    "NOT_READY": "A message other than `hello` before the handshake, a second `hello`, or no `hello` "
    "within the server's hello deadline (5 s from the connection, in total: bytes that trickle in do not "
    "extend it). The connection closes.",
    "WATCHDOG": "No message from the client for `watchdog_s`: the motion was stopped. The connection closes.",
    "INTERNAL": "The server or its driver failed unexpectedly; the motion was stopped. The connection closes.",
}

REJECT_CODES: dict[str, str] = {
    "OUTSIDE_ENVELOPE": "A segment's swept probe sphere leaves the envelope box (or the transit from the current "
    "position to the first waypoint does).",
    "BELOW_TABLE": "A segment's swept probe sphere goes below the table surface.",
    "SPEED_LIMIT": "A waypoint's speed is above `limits.max_speed`, zero or negative.",
    "FORCE_LIMIT": "`guard.force_threshold` is above `limits.max_force`, zero or negative.",
    "DURATION_LIMIT": "The whole motion (transit, path, retract, overhead; see `limits.max_move_s`) may take "
    "longer than `limits.max_move_s`.",
    "BAD_MOVE": f"Fewer than 2 waypoints or more than {MAX_WAYPOINTS}, or a command the driver does not support "
    "(`home` without the capability).",
    "DUPLICATE_ID": "The id was already used in this session, or (a server with `move_results`, a session "
    "with `hello.run`) names a move the server has run for that run in any session since its journal began: "
    "a move is never run twice; `result_of` gives its result.",
    "BUSY": "A move or home is still running; wait for its `result` (or send `stop`).",
    "NOT_READY": "The robot is not ready to move (e.g. still stopping).",
    "PROTECTIVE_STOP": "A protective stop is latched; it needs an explicit `reset`.",
    "EMERGENCY_STOP": "The robot is in an emergency stop; release it on the robot, then `reset`.",
}

ErrorCode = Literal[tuple(ERROR_CODES)]  # type: ignore[valid-type]
RejectCode = Literal[tuple(REJECT_CODES)]  # type: ignore[valid-type]
Outcome = Literal["contact", "no_contact", "aborted", "faulted"]
Safety = Literal["ok", "protective_stop", "emergency_stop"]
NormalSource = Literal["ft", "model", "sim"]

# strict: a JSON number only (an integer is taken as a float), never a string or a boolean
Finite = Annotated[float, Strict(), Field(allow_inf_nan=False)]
PositiveFinite = Annotated[float, Strict(), Field(gt=0, allow_inf_nan=False)]
NonNegFinite = Annotated[float, Strict(), Field(ge=0, allow_inf_nan=False)]
Count = Annotated[int, Strict(), Field(ge=0)]
Vec3 = Annotated[tuple[Finite, Finite, Finite], Field(description="[x, y, z] m, world frame")]
MsgId = Annotated[
    str,
    Field(
        pattern=ID_PATTERN, description="Client-chosen, unique per session (per run, with hello.run and move_results)"
    ),
]
Text = Annotated[str, Field(max_length=4096)]


class Model(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


class Message(Model):
    v: Literal[1] = Field(1, description="Protocol version")


# ---------------------------------------------------------------- parts


class Waypoint(Model):
    p: Vec3 = Field(description="Probe-centre position to reach, m, world frame")
    speed: Finite = Field(
        description="m/s on the way to this waypoint: for the first waypoint, the transit from the current "
        "position (unless `limits.transit_speed` is set: the robot then transits at that speed); for the "
        "others, the segment from the previous waypoint (guarded). Must be in (0, `limits.max_speed`]: "
        "otherwise the move is rejected SPEED_LIMIT"
    )


class Guard(Model):
    force_threshold: Finite = Field(
        description="N; the motion stops when the sensed force exceeds it. Must be in (0, `limits.max_force`]: "
        "otherwise the move is rejected FORCE_LIMIT"
    )


class Robot(Model):
    model: Text = Field(description="Robot model, e.g. 'UR5e' or 'actsense simulator'")
    driver: Text = Field(description="The server's driver name, e.g. 'sim', 'ur'")


class ProbeInfo(Model):
    radius: PositiveFinite = Field(description="Probe sphere radius, m")


class Envelope(Model):
    low: Vec3 = Field(description="Lower corner of the box the probe sphere must stay inside, m, world")
    high: Vec3 = Field(description="Upper corner, m, world")


class Limits(Model):
    max_speed: PositiveFinite = Field(description="m/s, on every waypoint's speed")
    max_force: PositiveFinite = Field(description="N, the highest allowed guard.force_threshold")
    max_move_s: PositiveFinite = Field(
        description="s, the longest a move may take, counted as the server counts it: the transit from the "
        "current position (at `transit_speed`, else at the first waypoint's speed), every segment at its "
        "speed, the longest retract the move can need (back along the whole path for 'path'; from the waypoint "
        "farthest in z from the first one for 'up') at `retract_speed`, and `overhead_s`"
    )
    envelope: Envelope = Field(description="The whole swept probe sphere stays inside this box")
    table_z: Finite = Field(0.0, description="Table surface height, m, world; the probe sphere stays above it")
    transit_speed: PositiveFinite | None = Field(
        None,
        description="m/s the robot moves the transit to the first waypoint at, whatever that waypoint's speed "
        "says (which is still checked against max_speed); null: at the first waypoint's speed",
    )
    retract_speed: PositiveFinite | None = Field(
        None, description="m/s the robot retracts at after the stop; null: at max_speed"
    )
    overhead_s: NonNegFinite = Field(
        0.0, description="s a move takes besides its motion (e.g. a simulator's modelled time per action)"
    )


class ContactInfo(Model):
    point: Vec3 = Field(description="Measured contact point on the surface, m, world")
    normal: Vec3 = Field(description="Measured unit surface normal, pointing out of the object, world")
    normal_source: NormalSource = Field(
        description="ft: from the force direction; model: from the robot's own model; sim: simulated"
    )
    wrench: tuple[Finite, Finite, Finite, Finite, Finite, Finite] | None = Field(
        None, description="[fx, fy, fz, tx, ty, tz] N and N m, world, at the stop, when measured"
    )

    @field_validator("normal")
    @classmethod
    def _unit(cls, n):
        norm = math.sqrt(sum(c * c for c in n))
        if abs(norm - 1.0) > 1e-3:
            raise ValueError(f"the normal must be a unit vector (its norm is {norm:.6g})")
        return n


# ---------------------------------------------------------------- client -> server


class Hello(Message):
    """First message of a connection, due within the server's hello deadline (5 s from connect)."""

    type: Literal["hello"] = "hello"
    client: Text = Field(description="Client name and version, e.g. 'actsense 0.1.0'")
    session: Text = Field(description="Free text naming the run (its log file), echoed in the welcome")
    token: Text | None = Field(None, description="The shared secret, when the server requires one")
    run: MsgId | None = Field(
        None,
        description="The run this session belongs to, the same in every session of one run (a resumed run "
        "sends the original's): a simulated driver with `move_results` keeps (or restores) that run's world "
        "across sessions; null: a session of its own (a simulator starts its world afresh)",
    )


class GuardedMoveMsg(Message):
    """Follow the waypoints until the force exceeds the threshold or the path ends, then retract.

    The transit from the current position to the first waypoint is not guarded by every driver: the
    simulator drivers (`sim`, `physics`) move through anything on the way and report no contact for
    it, a robot driver may guard it and fault on a contact (the `ur` driver does). So a client plans
    every transit clear of the part; the engine does: a face touch starts above the tallest pose of the
    part and its retract returns there, a sweep line starts and ends beyond the part's reach."""

    type: Literal["guarded_move"] = "guarded_move"
    id: MsgId
    waypoints: list[Waypoint] = Field(
        description=f"The polyline, in order: 2 to {MAX_WAYPOINTS} waypoints (otherwise rejected BAD_MOVE)"
    )
    guard: Guard = Field(description="When the motion stops")
    retract: Literal["path", "up"] = Field(
        "path",
        description="After the stop: 'path' back along the path to the first waypoint; 'up' straight "
        "up (or down) to the first waypoint's height",
    )


class HomeMsg(Message):
    """Go to the robot's home position (the driver's own, inside its envelope), unguarded by the client's
    force threshold. The server checks its state only: no move running (`BUSY`), no latched protective
    or emergency stop (`PROTECTIVE_STOP`, `EMERGENCY_STOP`), the capability `home` (else `BAD_MOVE`);
    the path home is the driver's to check (the `ur` driver checks it against its envelope, the
    simulators go straight there). Answered like a move: `accepted` and one `result`."""

    type: Literal["home"] = "home"
    id: MsgId


class ResultOf(Message):
    """Ask how a move (or home) sent earlier, in this session or an earlier one of the same run
    (`hello.run`), ended: answered with the `result` the server sent for it (the same fields) when it
    has run, or `unknown` when this server never ran it (it was never received, or rejected, or the
    server stopped before it ended). Nothing moves. Only to a server with the capability
    `move_results` (one without it answers an unknown type: `error BAD_MESSAGE`); while a move runs it
    is `rejected BUSY`. A client that lost the link mid-move asks this before sending the move again:
    a move is never run twice."""

    type: Literal["result_of"] = "result_of"
    id: MsgId


class StopMsg(Message):
    """Stop the motion now. Out of band (sent while a move runs), idempotent."""

    type: Literal["stop"] = "stop"


class ResetMsg(Message):
    """Clear a latched protective stop (an explicit operator decision). Answered `accepted` (cleared:
    a `state` with safety ok follows) or `rejected` (`PROTECTIVE_STOP`, `EMERGENCY_STOP`, `BUSY`,
    `DUPLICATE_ID`); nothing moves, so no `result` follows. A reset with nothing latched is accepted."""

    type: Literal["reset"] = "reset"
    id: MsgId


class Ping(Message):
    """Heartbeat; send one at least every `heartbeat_s`."""

    type: Literal["ping"] = "ping"
    seq: Count = Field(description="Counter, echoed in the pong")


class Bye(Message):
    """The client is done: the server stops any motion, releases control, then closes the connection,
    so a client that connects once the connection has closed gets control. A hello arriving while the
    controlling session is ending (its bye in flight) is held briefly rather than refused `BUSY`."""

    type: Literal["bye"] = "bye"


# ---------------------------------------------------------------- server -> client


class Welcome(Message):
    """The handshake's answer: what this robot is and allows."""

    type: Literal["welcome"] = "welcome"
    robot: Robot = Field(description="What the server moves")
    capabilities: list[Text] = Field(
        description="e.g. guarded_move, home, reset, wrench, simulated, sim_truth, move_results"
    )
    probe: ProbeInfo = Field(description="The probe mounted on the robot (must match the task's)")
    limits: Limits = Field(description="What the server allows; every move is checked against them")
    heartbeat_s: PositiveFinite = Field(
        description=f"s; the client sends a ping at least this often. At least {MIN_HEARTBEAT_S:g} s and below "
        "watchdog_s: a client refuses a welcome outside that range"
    )
    watchdog_s: PositiveFinite = Field(
        description="s without any client message after which the server stops the motion and closes the connection"
    )
    session: Text = Field(description="The hello's session, echoed")
    position: Vec3 | None = Field(None, description="Current probe-centre position, m, world, when known")
    true_pose: tuple[Finite, Finite, Finite, Finite, Finite, Finite] | None = Field(
        None,
        description="Simulated drivers only (capability sim_truth): the ground-truth object pose "
        "[x, y, z, roll, pitch, yaw] (m, rad), object frame to world: p_world = R p_object + [x, y, z] with "
        "R = Rz(yaw) Ry(pitch) Rx(roll) (extrinsic x-y-z: roll about world x first, then pitch about y, then "
        "yaw about z), so the client can report the target error",
    )


class ErrorMsg(Message):
    """A connection-level error; the server closes the connection after sending it."""

    type: Literal["error"] = "error"
    code: ErrorCode = Field(description="One of the error codes below")
    message: Text = Field(description="For a person: what went wrong, with the numbers")


class Accepted(Message):
    """The move (or home, or reset) passed every check and starts now."""

    type: Literal["accepted"] = "accepted"
    id: MsgId


class Rejected(Message):
    """The move failed a check; nothing moved."""

    type: Literal["rejected"] = "rejected"
    id: MsgId
    code: RejectCode = Field(description="One of the reject codes below")
    message: Text = Field(description="For a person: which check failed, with the numbers")


class Result(Message):
    """How an accepted move (or home) ended; exactly one per accepted id."""

    type: Literal["result"] = "result"
    id: MsgId
    outcome: Outcome = Field(
        description="contact: the guard tripped; no_contact: the path ended; aborted: "
        "stopped by a stop or the watchdog; faulted: the robot faulted (protective stop)"
    )
    stop_position: Vec3 = Field(
        description="m, world: for contact and no_contact, where the probe centre came to rest before the "
        "retract; for aborted and faulted, where it was when the motion stopped: on the transit, on the path, "
        "or on the retract (a stop during the retract reports that point of the retract, not the earlier stop)"
    )
    travelled: NonNegFinite = Field(
        description="m along the path (from the first waypoint) before the outward motion ended; the retract "
        "does not count"
    )
    duration_s: NonNegFinite = Field(description="s the motion took, transit and retract included")
    contact: ContactInfo | None = Field(None, description="Present exactly when outcome is contact")
    message: Text = Field("", description="Why, for aborted and faulted")


class Unknown(Message):
    """The answer to `result_of` for a move this server has not run, or no longer remembers (it keeps
    the last 1000 results in memory, and every result of its journal)."""

    type: Literal["unknown"] = "unknown"
    id: MsgId


class Pong(Message):
    type: Literal["pong"] = "pong"
    seq: Count = Field(description="The ping's seq")


class State(Message):
    """Pushed after the welcome and on every change."""

    type: Literal["state"] = "state"
    safety: Safety = Field(description="A protective stop stays reported until a reset clears it")
    signals: list[Text] = Field(
        default_factory=list,
        description="Operator signals raised since the last state (e.g. a pendant button); each is reported once",
    )


class Stopped(Message):
    """Acknowledges a stop once the robot is at rest: with a move (or home) running, when the driver has
    ended it (right before its `result`, outcome aborted unless it ended otherwise meanwhile); with
    nothing running, at once. One `stopped` per `stop`."""

    type: Literal["stopped"] = "stopped"
    id: MsgId | None = Field(None, description="The move that was running, if any")


CLIENT_MESSAGES = (Hello, GuardedMoveMsg, HomeMsg, ResultOf, StopMsg, ResetMsg, Ping, Bye)
SERVER_MESSAGES = (Welcome, ErrorMsg, Accepted, Rejected, Result, Unknown, Pong, State, Stopped)

ClientMessage = Annotated[Union[CLIENT_MESSAGES], Field(discriminator="type")]  # type: ignore[valid-type]
ServerMessage = Annotated[Union[SERVER_MESSAGES], Field(discriminator="type")]  # type: ignore[valid-type]
AnyMessage = Annotated[Union[CLIENT_MESSAGES + SERVER_MESSAGES], Field(discriminator="type")]  # type: ignore

_CLIENT = TypeAdapter(ClientMessage)
_SERVER = TypeAdapter(ServerMessage)
_ANY = TypeAdapter(AnyMessage)


# ---------------------------------------------------------------- encode / decode


class ProtocolError(ActsenseError):
    """A line that is not a valid message; ``code`` is the protocol error code to answer with."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message


def encode(msg: Message) -> bytes:
    """One message -> one line (UTF-8 JSON + newline)."""
    line = msg.model_dump_json(exclude_none=False).encode("utf-8") + b"\n"
    if len(line) > MAX_LINE_BYTES:
        raise ProtocolError("LINE_TOO_LONG", f"a {msg.type} message of {len(line)} bytes exceeds {MAX_LINE_BYTES}")
    return line


def _describe(exc: ValidationError) -> str:
    parts = []
    for e in exc.errors()[:3]:
        loc = ".".join(str(p) for p in e["loc"])
        parts.append(f"{loc}: {e['msg']}" if loc else e["msg"])
    return "; ".join(parts)


def decode(line: bytes | str, side: str = "any") -> Message:
    """One line -> a message, for a reader on ``side`` ('server' reads client messages, 'client'
    reads server messages, 'any'). Raises ProtocolError with the code to answer with."""
    if isinstance(line, str):
        line = line.encode("utf-8")
    if len(line) > MAX_LINE_BYTES:
        raise ProtocolError("LINE_TOO_LONG", f"line of {len(line)} bytes exceeds {MAX_LINE_BYTES}")
    try:
        # keys only: a long session's values (every move's id, messages) would fill the cache
        raw: Any = pydantic_core.from_json(line, allow_inf_nan=True, cache_strings="keys")
    except ValueError as exc:
        raise ProtocolError("BAD_MESSAGE", f"not JSON: {exc}") from None
    if not isinstance(raw, dict):
        raise ProtocolError("BAD_MESSAGE", f"expected a JSON object, got {type(raw).__name__}")
    if "v" not in raw:
        raise ProtocolError("BAD_MESSAGE", f"a '{raw.get('type', '?')}' message without its protocol version 'v'")
    if isinstance(raw["v"], bool) or not isinstance(raw["v"], int):
        raise ProtocolError("BAD_MESSAGE", f"protocol version 'v' must be an integer, got {raw['v']!r}")
    if raw["v"] != PROTOCOL_VERSION:
        raise ProtocolError("VERSION_MISMATCH", f"protocol version {raw['v']!r}; this side speaks {PROTOCOL_VERSION}")
    adapter = {"server": _CLIENT, "client": _SERVER}.get(side, _ANY)
    try:
        return adapter.validate_python(raw)
    except ValidationError as exc:
        kind = raw.get("type", "?")
        raise ProtocolError("BAD_MESSAGE", f"bad '{kind}' message: {_describe(exc)}") from None


class LineReader:
    """Splits a socket's byte stream into lines of at most MAX_LINE_BYTES (no busy loop: each
    ``readline`` blocks in ``recv`` up to the socket's timeout)."""

    def __init__(self, sock, max_line: int = MAX_LINE_BYTES) -> None:
        self.sock = sock
        self.max_line = max_line
        self._buf = bytearray()

    def readline(self) -> bytes | None:
        """The next line without its newline; None at end of stream. Raises socket.timeout
        (TimeoutError) when nothing arrives in time, ProtocolError on an overlong line."""
        while True:
            i = self._buf.find(b"\n")
            if i >= 0:
                line = bytes(self._buf[:i])
                del self._buf[: i + 1]
                if len(line) + 1 > self.max_line:
                    raise ProtocolError("LINE_TOO_LONG", f"line of {len(line) + 1} bytes exceeds {self.max_line}")
                return line
            if len(self._buf) >= self.max_line:
                raise ProtocolError("LINE_TOO_LONG", f"no newline within {self.max_line} bytes")
            chunk = self.sock.recv(65536)
            if not chunk:
                return None
            self._buf += chunk


# ---------------------------------------------------------------- the schema


SCHEMA_ID = "https://actsense.dev/schemas/probe-protocol.schema.json"


def protocol_schema() -> dict:
    """JSON Schema (2020-12) of every message of protocol v1, client and server side."""
    schema = _ANY.json_schema(by_alias=True)
    for name, d in schema.get("$defs", {}).items():  # every message must carry `type` and `v`
        if "type" in d.get("properties", {}) and "v" in d.get("properties", {}):
            d["required"] = sorted(set(d.get("required", [])) | {"type", "v"})
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["$id"] = SCHEMA_ID
    schema["title"] = f"actsense probe protocol v{PROTOCOL_VERSION}"
    schema["description"] = (
        "One message per line (newline-delimited JSON over TCP, at most "
        f"{MAX_LINE_BYTES} bytes per line). SI units; positions are probe-centre positions in the task's "
        "world (table) frame. Client messages: "
        + ", ".join(m.model_fields["type"].default for m in CLIENT_MESSAGES)
        + ". Server messages: "
        + ", ".join(m.model_fields["type"].default for m in SERVER_MESSAGES)
        + "."
    )
    return schema


def protocol_schema_text() -> str:
    return json.dumps(protocol_schema(), indent=2, sort_keys=True) + "\n"
