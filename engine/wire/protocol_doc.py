"""docs/protocol.md, generated from the protocol models by `actsense schema` (a test checks it)."""

from __future__ import annotations

import inspect
import json

from pydantic import BaseModel

from actsense.engine.wire import protocol as P

V = P.PROTOCOL_VERSION


def _jtype(prop: dict) -> str:
    if "$ref" in prop:
        return f"[{prop['$ref'].rsplit('/', 1)[-1]}](#{prop['$ref'].rsplit('/', 1)[-1].lower()})"
    if "const" in prop:
        return f"`{prop['const']!r}`".replace("'", '"')
    if "enum" in prop:
        return " \\| ".join(f'`"{e}"`' for e in prop["enum"])
    if "anyOf" in prop:
        return " \\| ".join(_jtype(p) for p in prop["anyOf"])
    t = prop.get("type")
    if t == "array":
        if "prefixItems" in prop:
            inner = {_jtype(p) for p in prop["prefixItems"]}
            return f"[{inner.pop()} × {len(prop['prefixItems'])}]" if len(inner) == 1 else "array"
        items = _jtype(prop.get("items", {}))
        lo, hi = prop.get("minItems"), prop.get("maxItems")
        n = f" ({lo}..{hi})" if lo is not None or hi is not None else ""
        return f"list of {items}{n}"
    if t == "null":
        return "null"
    if t == "number":
        bounds = []
        if "exclusiveMinimum" in prop:
            bounds.append(f"> {prop['exclusiveMinimum']:g}")
        if "minimum" in prop:
            bounds.append(f">= {prop['minimum']:g}")
        return "number" + (f" ({', '.join(bounds)})" if bounds else "")
    if t == "integer":
        return "integer" + (f" (>= {prop['minimum']})" if "minimum" in prop else "")
    if t == "string":
        return "string" + (" (id)" if prop.get("pattern") == P.ID_PATTERN else "")
    return str(t)


def _table(model: type[BaseModel]) -> list[str]:
    schema = model.model_json_schema()
    required = set(schema.get("required", [])) | {"type", "v"}
    rows = ["| field | type | required | meaning |", "|---|---|---|---|"]
    for name, prop in schema.get("properties", {}).items():
        if name in ("type", "v") and name not in model.model_fields:
            continue
        field = model.model_fields[name]
        desc = field.description or ""
        if name == "type":
            desc = "The message type"
        if name == "id" and not desc:
            desc = "Client-chosen id, unique per session (`[A-Za-z0-9_.:-]{1,64}`)"
        default = field.get_default(call_default_factory=True)
        req = "yes" if name in required else f"no (default `{json.dumps(default)}`)"
        if name not in required and default is None:
            req = "no"
        rows.append(f"| `{name}` | {_jtype(prop)} | {req} | {desc} |")
    return rows


def _example(msg: P.Message) -> list[str]:
    return ["```json", P.encode(msg).decode().rstrip("\n"), "```"]


def _examples() -> dict[str, P.Message]:
    hello = P.Hello(client="actsense 0.1.0", session="runs/table2_v_block-seed3.jsonl", token=None)
    welcome = P.Welcome(
        robot=P.Robot(model="actsense simulator (table2_v_block, seed 3)", driver="sim"),
        capabilities=["guarded_move", "home", "reset", "simulated", "sim_truth"],
        probe=P.ProbeInfo(radius=0.005),
        limits=P.Limits(
            max_speed=0.25,
            max_force=50.0,
            max_move_s=600.0,
            envelope=P.Envelope(low=(0.095, -0.405, 0.0), high=(0.905, 0.405, 0.405)),
            table_z=0.0,
            transit_speed=0.25,
            retract_speed=0.25,
            overhead_s=0.5,
        ),
        heartbeat_s=0.5,
        watchdog_s=2.0,
        session=hello.session,
        position=(0.5, 0.0, 0.4),
        true_pose=(0.4731, -0.0213, 0.0, 0.0, 0.0, 0.3127),
    )
    move = P.GuardedMoveMsg(
        id="m1",
        waypoints=[
            P.Waypoint(p=(0.4412, 0.0951, 0.0300), speed=0.25),
            P.Waypoint(p=(0.4412, 0.0251, 0.0300), speed=0.05),
        ],
        guard=P.Guard(force_threshold=5.0),
        retract="path",
    )
    result = P.Result(
        id="m1",
        outcome="contact",
        stop_position=(0.4412, 0.0583, 0.0300),
        travelled=0.0368,
        duration_s=1.7513,
        contact=P.ContactInfo(point=(0.4408, 0.0531, 0.0297), normal=(0.0215, 0.9989, -0.0412), normal_source="sim"),
    )
    return {
        "hello": hello,
        "welcome": welcome,
        "guarded_move": move,
        "accepted": P.Accepted(id="m1"),
        "rejected": P.Rejected(
            id="m7",
            code="OUTSIDE_ENVELOPE",
            message="waypoint 1 takes the probe sphere outside the envelope in x: centre x "
            "0.912000 m, allowed [0.100000, 0.900000] m (envelope [0.095000, 0.905000] shrunk "
            "by the radius 0.005000)",
        ),
        "result": result,
        "home": P.HomeMsg(id="h12"),
        "stop": P.StopMsg(),
        "stopped": P.Stopped(id="m4"),
        "reset": P.ResetMsg(id="r1"),
        "result_of": P.ResultOf(id="m4"),
        "unknown": P.Unknown(id="m4"),
        "ping": P.Ping(seq=17),
        "pong": P.Pong(seq=17),
        "bye": P.Bye(),
        "state": P.State(safety="ok", signals=[]),
        "error": P.ErrorMsg(code="BAD_TOKEN", message="wrong or missing token"),
    }


def _transcript(ex: dict) -> list[str]:
    """One short run, message by message (C: client, S: server)."""
    w = ex["welcome"]
    steps: list[tuple[str, P.Message, str]] = [
        ("C", ex["hello"], "open the session (no token: the server listens on loopback)"),
        ("S", w, "the robot, its limits and timing; a simulated driver also reports its ground truth"),
        ("S", P.State(safety="ok", signals=[]), "the first state push"),
        ("C", ex["guarded_move"], "a touch: transit to the first waypoint at 0.25 m/s, then guarded at 0.05 m/s"),
        ("S", ex["accepted"], "every check passed; the probe moves"),
        ("C", P.Ping(seq=0), "heartbeats go on while the move runs (every heartbeat_s)"),
        ("S", P.Pong(seq=0), ""),
        ("S", ex["result"], "contact after 36.8 mm; the probe retracted along the path"),
        (
            "C",
            P.GuardedMoveMsg(
                id="m2",
                waypoints=[
                    P.Waypoint(p=(0.5722, -0.0103, 0.03), speed=0.25),
                    P.Waypoint(p=(0.5022, -0.0103, 0.03), speed=0.05),
                ],
                guard=P.Guard(force_threshold=5.0),
                retract="path",
            ),
            "the next touch",
        ),
        ("S", P.Accepted(id="m2"), ""),
        (
            "S",
            P.Result(
                id="m2", outcome="no_contact", stop_position=(0.5022, -0.0103, 0.03), travelled=0.07, duration_s=2.6583
            ),
            "the path ended without contact",
        ),
        ("S", P.State(safety="ok", signals=["operator_done"]), "an operator pressed a pendant button"),
        ("C", P.HomeMsg(id="h3"), "the run reached a terminal state"),
        ("S", P.Accepted(id="h3"), ""),
        (
            "S",
            P.Result(id="h3", outcome="no_contact", stop_position=(0.5, 0.0, 0.4), travelled=0.0, duration_s=1.5532),
            "",
        ),
        ("C", P.Bye(), "the server closes the connection and waits for the next client"),
    ]
    out = ["```"]
    for side, msg, note in steps:
        if note:
            out.append(f"# {note}")
        out.append(f"{side}: {P.encode(msg).decode().rstrip()}")
    out.append("```")
    return out


HEADER = f"""# The probe protocol, version {V}

Generated from the protocol models (`engine/wire/protocol.py`) by `actsense schema`; do not edit by
hand (a test checks that this file and `schemas/probe-protocol.schema.json` are fresh). This page
is enough to write a robot-side server in any language; validate your messages against the JSON
Schema.

actsense (the *client*, `actsense run TASK --backend tcp://HOST:PORT`) sends guarded moves to a
*server* next to the robot (`actsense serve --driver NAME`, or your own). The server owns the
robot's safety: it re-checks every move against its own envelope and limits, whatever the
client sent, and stops the motion on any doubt.

## Transport and framing

- TCP. One message per line: a UTF-8 JSON object followed by `\\n` (newline-delimited JSON). A line
  is at most {P.MAX_LINE_BYTES} bytes, newline included; a longer one is an error
  (`LINE_TOO_LONG`). Empty (or blank) lines are ignored, before `hello` too.
- Every message has `type` (which message) and `v` (the protocol version, the integer `{V}`). A
  message with another `v` gets `error VERSION_MISMATCH`; an unknown `type`, a missing or unknown
  field, a wrong type, or a non-finite number (`NaN`, `Infinity`) gets `error BAD_MESSAGE`. Either
  closes the connection (and stops the motion).
- Types are strict. A number field takes a JSON number only: `1` is taken as `1.0` (JSON writers
  print whole floats that way), but `"0.05"` or `true` is a wrong type (`BAD_MESSAGE`), never
  coerced. An integer field (`seq`) takes an integer only (`1.0` is a wrong type).
- Structure is the message's, ranges are the robot's: a well-formed `guarded_move` whose values are
  out of range (a speed or force threshold zero, negative or above the limit, fewer than 2 or more
  than {P.MAX_WAYPOINTS} waypoints) is answered `rejected` with its code (`SPEED_LIMIT`,
  `FORCE_LIMIT`, `BAD_MOVE`), and the connection stays open.
- Units: SI. Positions in metres, speeds in m/s, forces in N, torques in N m, times in s, angles
  in radians. Every position is the **probe centre** in the task's **world (table) frame**: z up,
  the table surface at `limits.table_z`.
- Ids (`id`) are chosen by the client, unique within a session (`[A-Za-z0-9_.:-]{{1,64}}`); a
  reused id is rejected (`DUPLICATE_ID`): a move is never run twice. A session that names its run
  (`hello.run`) on a server with `move_results` has the ids of that run's every session (and, with
  a journal, from before a restart): its move ids are unique within the run (the engine's: `mN`,
  the run's move number; [below](#moves-that-survive-the-link-result_of)).
- The server listens on 127.0.0.1 unless told otherwise, and requires a shared token
  (`hello.token`, compared in constant time) on any other address. Put it behind a VPN or an SSH
  tunnel on an untrusted network: the protocol has no encryption of its own.

## The connection, as a state machine

```mermaid
stateDiagram-v2
    [*] --> Connected: TCP accept
    Connected --> Closed: no hello in 5 s / bad token / version / BUSY (error, close)
    Connected --> Ready: hello -> welcome, state
    Ready --> Moving: guarded_move or home -> accepted
    Ready --> Ready: rejected (nothing moves) / ping -> pong / reset -> accepted / result_of -> result or unknown
    Moving --> Moving: ping -> pong / stop -> stopped / a second move -> rejected BUSY
    Moving --> Ready: result (contact, no_contact, aborted)
    Moving --> Latched: result faulted / state protective_stop
    Ready --> Latched: state protective_stop or emergency_stop
    Latched --> Latched: guarded_move or home -> rejected PROTECTIVE_STOP
    Latched --> Ready: reset -> accepted, state ok
    Ready --> Closed: bye / socket closed / watchdog / bad line
    Moving --> Closed: socket closed / watchdog / bad line (the motion is stopped first)
    Closed --> [*]
```

1. **Connected.** The client sends `hello` first. The server answers `welcome` and then a first
   `state`, or an `error` and closes: `VERSION_MISMATCH`, `BAD_TOKEN`, `BUSY` (another client
   controls the robot: one at a time), `NOT_READY` (no hello within 5 s, or another message first).
   A hello that finds the robot controlled is held up to 0.25 s before `BUSY`, in case the
   controlling session is ending (a client's `bye` still in flight when it reconnects).
2. **Ready.** The client sends `guarded_move` or `home`; the server answers `accepted` (the motion
   starts) or `rejected` (it failed a check; nothing moved). The client sends a `ping` at least every
   `heartbeat_s`; the server answers each with `pong`.
3. **Moving.** Exactly one `result` follows every `accepted`. Meanwhile the server keeps reading:
   `ping` is answered, `stop` stops the motion at once and is answered with `stopped` once the robot
   is at rest (the driver has ended the move; its `result`, outcome `aborted`, follows right after),
   another move is `rejected` with `BUSY`. A `stop` with nothing running is answered `stopped` at
   once.
4. **Latched.** A `faulted` result or a protective stop reported by the robot latches: every move is
   rejected with `PROTECTIVE_STOP` (or `EMERGENCY_STOP`) until the client sends `reset` (an explicit
   operator decision, never automatic) and the robot reports ok again. The latch outlives the
   connection.
5. **Closed.** On `bye`, on a closed socket, on a bad line, and when no message arrives for
   `watchdog_s` (`error WATCHDOG`), the server stops the motion first, releases control, and then
   closes: a client that connects once the connection has closed gets control.

## What the server checks before every move

A move passes only when every check passes; otherwise it is `rejected` and nothing moves.

0. **Shape.** 2 to {P.MAX_WAYPOINTS} waypoints. Code `BAD_MOVE`.
1. **Envelope and table.** The whole probe sphere (radius `probe.radius`) stays inside the box
   `limits.envelope` and above the table (`z >= limits.table_z`), along every segment, the transit
   from the current position to the first waypoint included. Equivalently (the swept sphere of a
   segment stays in a box iff both its ends lie in the box shrunk by the radius; proof in
   `engine/link/safety.py`), every waypoint, and the current position, has `envelope.low + r <= p
   <= envelope.high - r` and `p.z >= table_z + r`. Codes `OUTSIDE_ENVELOPE`, `BELOW_TABLE`.
2. **Speed.** Every waypoint's `speed` is in `(0, limits.max_speed]`. Code `SPEED_LIMIT`.
3. **Force.** `guard.force_threshold` is in `(0, limits.max_force]`. Code `FORCE_LIMIT`.
4. **Duration.** The whole motion may take at most `limits.max_move_s`, counted at its worst: the
   transit from the current position (at `limits.transit_speed` when set, else at
   `waypoints[0].speed`), every segment at its speed, the longest retract the move can need (back
   along the whole path for `"path"`; for `"up"`, from the waypoint farthest in z from the first one)
   at `limits.retract_speed` (else `max_speed`), and `limits.overhead_s`. Code `DURATION_LIMIT`.
   A move still running after 1.5 × that time (in the robot's wall time) + 2 s is stopped (outcome
   `aborted`): a move that passed the check is never stopped for its duration.
5. **State.** No other move is running (`BUSY`), the id is new (`DUPLICATE_ID`), no protective or
   emergency stop (`PROTECTIVE_STOP`, `EMERGENCY_STOP`).

The retract needs no check of its own: it runs back along the checked path (`retract: "path"`) or
straight up or down from a point of the path to the first waypoint's height (`retract: "up"`),
inside the same convex box.

## Motion semantics

- `guarded_move`: go from the current position to `waypoints[0]` at `waypoints[0].speed` (or at
  `limits.transit_speed` when the robot sets one), then along each segment `waypoints[k-1] ->
  waypoints[k]` at `waypoints[k].speed`, stopping as soon as the sensed force exceeds
  `guard.force_threshold` (outcome `contact`) or at the last waypoint (outcome `no_contact`); then
  retract. `stop_position` is where the probe came to rest *before* the retract; `travelled` the
  length of path (from `waypoints[0]`) covered before the stop; `duration_s` the whole motion's
  time, transit and retract included.
- **The transit is not guarded by every robot.** The simulator drivers move the transit through
  anything in the way and report no contact for it; a robot driver may guard it and fault on a
  contact (the `ur` driver does). A client plans every transit clear of the part, as the engine does:
  a face touch starts above the tallest pose of the part and retracts back there, a sweep line
  starts and ends beyond the part's reach.
- A move stopped early (`aborted`, `faulted`) reports as `stop_position` where the probe was when it
  stopped: on the transit, on the path, or on the retract (a stop during the retract reports that
  point of the retract); `travelled` never counts the retract.
- `home` goes to the robot's own home position. The server checks its state only (no move running,
  no latched stop, the `home` capability); the path home is the driver's (the `ur` driver checks it
  against its envelope). It is answered like a move: `accepted`, then one `result`.
- `reset` is answered `accepted` (the latch is cleared; a `state` ok follows) or `rejected`; nothing
  moves, so no `result` follows.
- `welcome.true_pose` (simulators only) is `[x, y, z, roll, pitch, yaw]`, object frame to world:
  `p_world = R p_object + [x, y, z]`, `R = Rz(yaw) Ry(pitch) Rx(roll)` (extrinsic x-y-z).
- On `contact`, `contact.point` is the measured contact point on the surface (for a force probe:
  the stop position minus `radius` × the normal), `contact.normal` the unit surface normal pointing
  out of the object, `normal_source` where the normal came from (`ft`: the force direction of a
  force/torque sensor; `model`: the robot's own model; `sim`: a simulator), `wrench` the measured
  `[fx, fy, fz, tx, ty, tz]` at the stop, when there is one.
- `aborted`: stopped by `stop`, the watchdog or the duration limit; `faulted`: the robot faulted
  (a protective stop, a controller error), or its driver reported a result no probe on the sent
  path could give (`actsense serve` checks every contact and miss its driver reports as the engine
  does, against the welcome's limits, before sending it: off the path or the envelope, a contact
  point not at the probe radius, faster than `max_speed`); `message` says why. The client treats
  both as the end of the run: it never re-sends the move.

## Capabilities (`welcome.capabilities`)

| capability | meaning |
|---|---|
| `guarded_move` | the server runs `guarded_move` (every server) |
| `home` | the server runs `home`; without it `home` is rejected with `BAD_MOVE` |
| `reset` | `reset` can clear a latched protective stop from the client side |
| `wrench` | results carry the measured `contact.wrench` |
| `simulated` | a simulator, not a robot: the client runs on the simulated clock, advanced by each move's `duration_s` |
| `sim_truth` | a simulator that reports its ground truth (`welcome.true_pose`), so the client can report the target error |
| `move_results` | the server keeps the result of every move (and home) it has run, by id: the last {P.MOVE_RESULTS_KEPT} in memory, all of them in its journal when it keeps one (`actsense serve --journal FILE`); it answers `result_of`, rejects a move whose id it has run for the session's run (`hello.run`) in any session (`DUPLICATE_ID`), and a simulated driver keeps the world of a run across that run's sessions ([below](#moves-that-survive-the-link-result_of)) |

Unknown capabilities are ignored by the client; a server may add its own.

## Moves that survive the link (`result_of`)

A link can break after the robot has run a move and before its `result` reaches the client. A
server with the capability `move_results` keeps each result it sends, by run (`hello.run`; a session
without one counts as run null, whose ids are unique per session only) and id, before sending it
(with a journal: one JSON line `{{"run", "id", "request", "result"}}` appended and fsync'd per move,
read back when the server starts, so it survives the server being killed). A client that lost the
link mid-move connects again with the same `hello.run` and sends `result_of {{id}}` before sending
that move again:

- `result` (the stored one): the move ran; its result is the answer to the move, checked like any
  result. An `aborted` result says the move was cut short: it did not end as asked, and a client
  that still wants it sends it again under a new id.
- `unknown`: the move never ran on this robot (never received, rejected, or cut by the server's
  own end before its result); sending it, under the same id, runs it once.

The engine names its run in `hello.run` (16 random hex digits, the same in a resumed run) and its
moves `mN`, N the run's move number (a resumed run goes on counting); a retry of a move cut short
is `mN.rK`, a home `hK.SESSION` (homes are never resumed).

**A simulated world follows its run, not the session.** A simulated driver with `move_results`
(`serve --driver sim|physics`) keeps one world per run: a session whose `hello.run` names the run
of the world it has goes on in that world (its sensor-noise stream, its probe position) as if the
link had never dropped; a session of another run, or without `run`, starts the seed's world afresh.
When the world of a run is gone (the server restarted, or another run came between), the driver
rebuilds it: the seed's world, then that run's moves in the order they ran, taken from the journal
(else from the results in memory) and re-simulated inside the driver, each of which must give the
stored result again (else the session is refused `INTERNAL`). Re-simulating moves nothing and sends
nothing: the journal holds every id once. So a run cut at any point and carried on against the
same server, or a restarted one with its journal, makes the observations of the uninterrupted run
and the client does not send the moves already run again.

**Servers without `move_results`.** `hello.run`, `result_of` and `unknown` belong with the
capability: a server without it may refuse a `hello` carrying `run` as an unknown field (`error
BAD_MESSAGE` naming `run`). The engine then connects once more with a `hello` without `run`, never
sends `result_of`, and, when the server is a simulator, resumes a run by fast-forwarding it (the
logged moves sent again to a world that restarts with every session).

## Timing and liveness

- The client sends `ping` at least every `heartbeat_s` (the welcome says how often), also during
  moves. A server announces a `heartbeat_s` of at least {P.MIN_HEARTBEAT_S:g} s and below
  `watchdog_s`; the client refuses a welcome outside that range (it would flood the link, or be
  dropped between two pings). The server stops the motion and closes the connection after
  `watchdog_s` without any message from the client (`error WATCHDOG`).
- The client expects a message from the server (a `pong` at least) within `watchdog_s`; it gives
  each move a deadline computed from the move's own duration (ack timeout + expected duration ×
  (1 + slack) + margin; `backend.remote.timeouts` in the task file); on a missed deadline it sends
  `stop`, closes, and fails the run.
- `state` is pushed after the welcome and whenever the safety state changes or the robot raises
  operator signals (each signal reported once); the engine feeds `signals` to the task graph's
  `signal` events. A `state` other than `ok` ends the client's run.
"""

SERVER_GUIDE = """## Writing a server

A minimal robot-side server, in any language:

1. Listen on TCP (loopback by default). Accept one controlling client; answer a second one's
   `hello` with `error BUSY` and close it.
2. Read lines (at most the maximum length); parse JSON; check `v`, `type` and the fields against
   the schema (`schemas/probe-protocol.schema.json`); reject non-finite numbers.
3. On `hello`: check the token if you require one (constant-time compare), answer `welcome` and
   `state`. Start a watchdog of `watchdog_s`, restarted by every message.
4. Keep reading while a motion runs (a thread or an event loop): `stop` must work mid-move.
5. On `guarded_move`: run the checks above; `rejected` or `accepted`; run the motion with the
   robot's own guarded-motion primitive (e.g. a contact-detecting linear move); send one `result`.
6. On watchdog expiry, socket close or a bad line: stop the robot first, then close.
7. Latch protective stops until `reset`.

`actsense serve` is the reference implementation (`engine/link/server.py`); a driver for a new
robot is one class (`engine/link/drivers/base.py`: `guarded_move`, `home`, `stop`, and optionally
`safety_state`, `reset_protective_stop`, `signals`, `position`), plugged in by entry point
(`actsense.drivers`) or `--driver module:Class`.
"""

ROS = """## ROS 2: mapping the protocol onto a guarded-move action

A ROS bridge is not shipped yet (it waits until it can be tested against a real ROS graph); this is
how a ROS 2 node maps the protocol so that a robot already driven through ROS 2 (MoveIt, a
`ros2_control` controller with a force/torque sensor) can serve actsense. The node is a protocol
*server* as above, and a ROS 2 *action client* of the robot's guarded motion:

| protocol | ROS 2 |
|---|---|
| `guarded_move.waypoints[].p` | action goal `geometry_msgs/PoseStamped[] waypoints` (or `nav_msgs/Path`), `header.frame_id` = the task's world frame (e.g. `table`), orientation fixed (the probe tip is a sphere) |
| `guarded_move.waypoints[].speed` | goal `float64[] speeds` (m/s), one per waypoint |
| `guarded_move.guard.force_threshold` | goal `float64 force_threshold` (N) |
| `guarded_move.retract` | goal `uint8 retract` (`PATH=0`, `UP=1`) |
| `accepted` / `rejected` | the action server's goal response (accepted / rejected), after the node's own envelope checks |
| `result.outcome` | result `uint8 outcome` (`CONTACT`, `NO_CONTACT`, `ABORTED`, `FAULTED`); a canceled goal is `aborted` |
| `result.stop_position` | result `geometry_msgs/PoseStamped final_pose` (position part, world frame) |
| `result.travelled`, `result.duration_s` | result `float64 travelled`, `float64 duration` |
| `result.contact.wrench` | result `geometry_msgs/WrenchStamped wrench`, sampled from the wrench topic at the stop, transformed into the world frame (tf2) |
| `result.contact.normal` (`normal_source: ft`) | `-force / |force|` of that wrench (gravity- and bias-compensated) |
| `result.contact.point` | `final_pose.position - radius * normal` |
| `stop` | cancel the active goal (`CancelGoal`), then the controller's stop (e.g. a `std_srvs/Trigger` `~/stop`) |
| `state.safety` | the robot's safety topic (e.g. `ur_dashboard_msgs/SafetyMode` on a UR, `franka_msgs/FrankaState.robot_mode` on a Franka): protective stop -> `protective_stop`, emergency stop -> `emergency_stop` |
| `state.signals` | a `std_msgs/String` topic of operator signals (a pendant or a teleop button) |
| wrench stream | `geometry_msgs/WrenchStamped` on e.g. `/force_torque_sensor_broadcaster/wrench`, read during the motion to trip the guard (`force_threshold`) |

An action definition for such a node (`GuardedMove.action`):

```
# goal
geometry_msgs/PoseStamped[] waypoints
float64[] speeds
float64 force_threshold
uint8 PATH=0
uint8 UP=1
uint8 retract
---
# result
uint8 CONTACT=0
uint8 NO_CONTACT=1
uint8 ABORTED=2
uint8 FAULTED=3
uint8 outcome
geometry_msgs/PoseStamped final_pose
geometry_msgs/WrenchStamped wrench
float64 travelled
float64 duration
string message
---
# feedback
geometry_msgs/PoseStamped current_pose
float64 force
```

The node keeps the protocol's own safety duties (the envelope check, the heartbeat watchdog, the
protective-stop latch): ROS does not provide them.
"""


def protocol_markdown() -> str:
    ex = _examples()
    out = [HEADER]
    out += [
        "## Messages",
        "",
        "Client to server: "
        + ", ".join(f"`{m.model_fields['type'].default}`" for m in P.CLIENT_MESSAGES)
        + ". Server to client: "
        + ", ".join(f"`{m.model_fields['type'].default}`" for m in P.SERVER_MESSAGES)
        + ". Fields marked *no* may be left out (their default applies); `null` is allowed where the type "
        "says so.",
        "",
    ]
    for side, msgs in (("client -> server", P.CLIENT_MESSAGES), ("server -> client", P.SERVER_MESSAGES)):
        for m in msgs:
            name = m.model_fields["type"].default
            out += [f"### `{name}` ({side})", "", inspect.cleandoc(m.__doc__ or ""), ""] + _table(m) + [""]
            out += _example(ex[name]) + [""]
    out += ["## Parts", ""]
    for m in (P.Waypoint, P.Guard, P.Robot, P.ProbeInfo, P.Limits, P.Envelope, P.ContactInfo):
        out += [f"### {m.__name__}", ""] + _table(m) + [""]
    out += ["## Error codes (`error.code`)", "", "| code | meaning |", "|---|---|"]
    out += [f"| `{c}` | {t} |" for c, t in P.ERROR_CODES.items()] + [""]
    out += ["## Reject codes (`rejected.code`)", "", "| code | meaning |", "|---|---|"]
    out += [f"| `{c}` | {t} |" for c, t in P.REJECT_CODES.items()] + [""]
    out += [
        "## A worked transcript",
        "",
        "One short run against `actsense serve --driver sim`, line by line (`C:` client to server, `S:` "
        "server to client; the `#` lines are comments, not part of the stream; numbers rounded).",
        "",
    ]
    out += _transcript(ex) + [""]
    out += [SERVER_GUIDE, ROS]
    return "\n".join(out).rstrip() + "\n"
