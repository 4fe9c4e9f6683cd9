"""The engine side of the robot link: a ProbeBackend that talks protocol v1 to `actsense serve`.

Connects with a timeout, checks the handshake (protocol version, the heartbeat period between
MIN_HEARTBEAT_S and the watchdog, the probe radius against the task's, the task's workspace
inside the robot's envelope), then sends each move with a deadline
computed from the move's own duration. A background thread sends heartbeats; another reads every
line the server sends (`state` pushes feed ``signals()``). On any fault -- connection lost,
deadline passed, garbage or NaN in a message, a rejected move, a protective stop, a result no
probe on the sent path could have produced (``result_checks.py``) -- it sends `stop`, closes the
link and raises BackendFault with the reason (naming the move id in flight); it never reconnects
after a fault, never re-sends a move, and moves nothing more (not even home).

Every session names its run (``hello.run``, a random ``run_id`` the run log's ``start`` record keeps
in ``backend.settings``) and every move is ``mN``, N the run's move number: with a server that
announces ``move_results`` the pair names one move for ever. A resumed run goes on with the logged
run id (``continue_run``: one more handshake, before any move, so a simulated server keeps or
rebuilds that run's world) and asks ``result_of`` the move in flight when its log was cut
(``recover``) before sending it.
"""

from __future__ import annotations

import logging
import os
import queue
import socket
import threading
import time
import uuid
import dataclasses
from dataclasses import dataclass

import numpy as np

from actsense.primitives.actions import GuardedMove, Observation, Probe, Workspace

from actsense.engine.errors import BackendError
from actsense.engine.wire import protocol as P
from actsense.engine.backends.base import BackendFault, ProbeBackend
from actsense.engine.backends.result_checks import check_result

log = logging.getLogger("actsense.link.client")

RADIUS_TOL = 1e-6  # m: the robot's probe radius must equal the task's within this
MAX_RETRIES = 100  # retry ids (.r1 ...) a resumed run tries for a move cut short again and again
_DONE = object()  # wakes a waiting execute() after a fault


@dataclass(frozen=True)
class RemoteTimeouts:
    """Seconds. connect: TCP connect; handshake: hello -> welcome; ack: a move -> accepted;
    move_slack: a move's deadline is ack + its expected duration x (1 + move_slack) + move_margin;
    close: how long close() waits for the server to acknowledge."""

    connect: float = 5.0
    handshake: float = 5.0
    ack: float = 2.0
    move_slack: float = 0.5
    move_margin: float = 5.0
    close: float = 2.0


def _fmt(v) -> str:
    return f"{float(v):.4f}"


def check_timing(welcome: P.Welcome) -> None:
    """Refuse a welcome whose heartbeat the client should not obey: below MIN_HEARTBEAT_S (a
    flood of pings), or not below the watchdog (the server would drop the client between pings)."""
    hb, dog = welcome.heartbeat_s, welcome.watchdog_s
    if hb < P.MIN_HEARTBEAT_S:
        raise BackendError(
            f"robot link: the server asks for a heartbeat every {hb:g} s, below the floor of "
            f"{P.MIN_HEARTBEAT_S:g} s; start it with a longer --heartbeat-s"
        )
    if hb >= dog:
        raise BackendError(
            f"robot link: the server asks for a heartbeat every {hb:g} s, not below its watchdog of {dog:g} s "
            "(it would drop the client between two pings); start it with --heartbeat-s below --watchdog-s"
        )


def check_envelope(
    welcome: P.Welcome, probe: Probe, workspace: Workspace, force_threshold: float | None = None
) -> None:
    """Refuse a task whose probe radius differs from the robot's, whose workspace (probe-centre
    box) is not inside the robot's envelope shrunk by the radius (and above its table), or whose
    speeds or guard force exceed the robot's limits; the message names the DOF and the numbers."""
    r = welcome.probe.radius
    if abs(r - probe.radius) > RADIUS_TOL:
        raise BackendError(
            f"robot link: the robot's probe radius is {r * 1000:.3f} mm, the task's "
            f"{probe.radius * 1000:.3f} mm; fix probe.radius in the task (or mount the right probe)"
        )
    env = welcome.limits.envelope
    low = np.asarray(env.low) + r
    high = np.asarray(env.high) - r
    low[2] = max(low[2], welcome.limits.table_z + r)
    problems = []
    for i, dof in enumerate("xyz"):
        if workspace.low[i] < low[i] - 1e-9:
            problems.append(f"{dof} low {_fmt(workspace.low[i])} m is below the robot's {_fmt(low[i])} m")
        if workspace.high[i] > high[i] + 1e-9:
            problems.append(f"{dof} high {_fmt(workspace.high[i])} m is above the robot's {_fmt(high[i])} m")
    if not problems:
        lim = welcome.limits
        for name, v in (("probe.touch_speed", probe.touch_speed), ("probe.transit_speed", probe.transit_speed)):
            if v > lim.max_speed:
                raise BackendError(
                    f"robot link: the task's {name} {v:g} m/s is above the robot's max_speed {lim.max_speed:g} m/s"
                )
        if force_threshold is not None and force_threshold > lim.max_force:
            raise BackendError(
                f"robot link: the guard force_threshold {force_threshold:g} N is above the robot's "
                f"max_force {lim.max_force:g} N (backend.remote.force_threshold)"
            )
        return
    if problems:
        raise BackendError(
            "robot link: the task's workspace is not inside the robot's envelope (probe-centre limits: "
            f"envelope {list(env.low)} .. {list(env.high)} m shrunk by the radius {r:g} m, above the table at "
            f"{welcome.limits.table_z:g} m): " + "; ".join(problems)
        )


class _RunRefused(Exception):
    """The server refused ``hello.run`` as an unknown field: it predates ``move_results``."""


def remote_capabilities(announced) -> frozenset[str]:
    """The backend capabilities of a link to a server announcing ``announced``: ``simulated`` from
    a simulator; ``move_results`` when the server keeps results by id (a resumed run asks it for
    the move in flight; a simulated one keeps the run's world, so the logged prefix is not sent
    again); ``fast_forward`` only for a simulator without ``move_results``, whose world restarts
    from its seed every session (the resumed run replays the logged moves through it)."""
    caps = set(announced)
    out = {c for c in ("simulated", "move_results") if c in caps}
    if "simulated" in caps and "move_results" not in caps:
        out.add("fast_forward")
    return frozenset(out)


class RemoteBackend(ProbeBackend):
    """A robot behind `actsense serve` at ``address`` ("HOST:PORT").

    probe, workspace : the task's; force_threshold : N, the guard of every move; token : the
    server's shared secret; session : a name for the server's log (the run log's file)."""

    def __init__(
        self,
        address: str,
        probe: Probe,
        workspace: Workspace,
        *,
        token: str | None = None,
        force_threshold: float = 5.0,
        timeouts: RemoteTimeouts = RemoteTimeouts(),
        session: str = "",
        client: str = "actsense",
    ) -> None:
        self.address = address
        self.probe = probe
        self.workspace = workspace
        self.force_threshold = float(force_threshold)
        self.timeouts = timeouts
        self._client, self._session, self._token = client, session, token
        self._signals: set[str] = set()
        self._signals_lock = threading.Lock()
        self._send_lock = threading.Lock()
        #: the run's id (16 hex digits, ``hello.run``), unique across sessions and servers; a move's id
        #: is ``mN``, N the run's move number, so (run, id) names one move of one run for ever and a
        #: server with ``move_results`` tells a move it has run from a new one; a resumed run takes
        #: the original's run id and goes on counting (``continue_run``)
        self.run_id = uuid.uuid4().hex[:16]
        self._n = 0  # moves of the run so far (the last move id's N)
        self._retry_id: str | None = None  # the id the next move is sent under, when ``recover`` chose one
        self._homes = 0
        self.moves_sent = 0
        self._hello_run = True  # False for a server that refused hello.run (older than move_results)
        self._connect()
        w = self.welcome
        self.position = None if w.position is None else np.array(w.position, dtype=float)
        self.start_position = None if self.position is None else self.position.copy()  # the run starts there
        self.true_pose = None if w.true_pose is None else np.array(w.true_pose, dtype=float)

    def _connect(self) -> None:
        """Connect, handshake (``hello.run`` = ``run_id``), check the welcome, start both threads."""
        address, timeouts = self.address, self.timeouts
        host, _, port = address.rpartition(":")
        self._fault: str | None = None
        self._closed = threading.Event()
        self._inbox: queue.Queue = queue.Queue()
        self.safety = "ok"
        self._last_rx = time.monotonic()
        self._saying_bye = False  # close() sent bye: the server's end of stream is expected
        self._tag = uuid.uuid4().hex[:6]  # this session's, in home ids (a home is never resumed)
        try:
            self._sock = socket.create_connection((host.strip("[]"), int(port)), timeout=timeouts.connect)
        except (ConnectionRefusedError, TimeoutError, socket.gaierror, OSError) as exc:
            why = (
                "connection refused (is `actsense serve` running there?)"
                if isinstance(exc, ConnectionRefusedError)
                else (exc.strerror or str(exc) or type(exc).__name__)
            )
            raise BackendError(f"robot link: cannot connect to tcp://{address}: {why}") from None
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._reader_lines = P.LineReader(self._sock)
        try:
            self.welcome = self._handshake(self._client, self._session, self._token)
            check_timing(self.welcome)
            check_envelope(self.welcome, self.probe, self.workspace, self.force_threshold)
        except _RunRefused:  # a server older than hello.run (and move_results): once more without it
            self._sock.close()
            self._hello_run = False
            return self._connect()
        except BaseException:
            self._sock.close()
            raise
        w = self.welcome
        self.simulated = "simulated" in w.capabilities
        self.move_results = "move_results" in w.capabilities
        self.capabilities = remote_capabilities(w.capabilities)
        self._sock.settimeout(max(w.heartbeat_s, 0.05))
        self._reader = threading.Thread(target=self._read_loop, name="link-client-reader", daemon=True)
        self._beater = threading.Thread(target=self._beat_loop, name="link-client-heartbeat", daemon=True)
        self._reader.start()
        self._beater.start()

    def continue_run(self, run_id: str, moves: int) -> None:
        """Carry on run ``run_id`` (a resumed run's, from its log) after its first ``moves`` moves: the
        next move is ``m{moves + 1}``. A server with ``move_results`` is connected to again
        with that run in the hello, before any move, so a simulated driver goes on in (or rebuilds)
        that run's world."""
        self._n = int(moves)
        self._retry_id = None
        if run_id == self.run_id:
            return
        self.run_id = run_id
        if self.move_results and self._fault is None:
            self.close()
            try:
                self._connect()
            except BackendError as exc:  # the run ends failed, like a link lost mid-run
                self._fault = str(exc)
                raise BackendFault(self._fault) from None

    def recover(self, move: GuardedMove) -> Observation | None:
        """The move in flight when the run was cut (the next one, ``mN``): asks the server
        ``result_of`` it (and of its retries ``mN.rK``) instead of sending it. A stored contact or
        no_contact result is its observation (checked like any result); a move cut short
        (``aborted``) is retried under the next retry id; ``unknown``: it never ran, and the next
        ``execute`` sends it under that id. None when it is to be sent; BackendFault on a fault."""
        if not self.move_results:
            return None
        n = self._n + 1
        base = f"m{n}"
        for k in range(MAX_RETRIES + 1):
            mid = base if k == 0 else f"m{n}.r{k}"
            res = self._ask(mid)
            if res is None:
                self._retry_id = None if k == 0 else mid
                return None
            if res.outcome == "faulted":
                self._raise(f"move {mid} ('{move.label}') had faulted on the robot: {res.message}")
            if res.outcome != "aborted":
                self._n = n
                diagonal = float(np.linalg.norm(self.workspace.high - self.workspace.low))
                transit = diagonal / self.probe.transit_speed  # unknown start: the longest transit
                return self._observation(res, move, f"move {mid} ('{move.label}')", None, transit)
        self._raise(f"move {base} ('{move.label}') was cut short {MAX_RETRIES + 1} times; giving up")
        return None

    def knows_move(self, n: int) -> bool:
        """Whether the server has a result for move ``mN`` of the run (False without ``move_results``)."""
        return self.move_results and self._ask(f"m{int(n)}") is not None

    def _ask(self, mid: str) -> P.Result | None:
        """``result_of mid``: the stored result, or None (``unknown``)."""
        if self._fault is not None:
            raise BackendFault(self._fault)
        try:
            self._send(P.ResultOf(id=mid))
        except OSError as exc:
            self._raise(f"connection lost while asking for the result of {mid} ({exc.strerror or exc})")
        t = self.timeouts
        msg = self._wait_for(
            mid, (P.Result, P.Unknown), time.monotonic() + t.ack, f"no answer to result_of {mid} within {t.ack:g} s"
        )
        return None if isinstance(msg, P.Unknown) else msg

    def reported_true_pose(self, drawn: np.ndarray) -> np.ndarray | None:
        """A simulated server's ground truth (its welcome's); None for a real robot."""
        return self.true_pose

    def describe(self) -> dict:
        """The server's address, the guard (N), the timeouts (s), the run id (the prefix of every move
        id; a resumed run goes on with it) and the server's welcome (its robot, driver, probe, limits,
        capabilities)."""
        return {
            "kind": "tcp",
            "settings": {
                "address": self.address,
                "force_threshold": self.force_threshold,
                "timeouts": dataclasses.asdict(self.timeouts),
                "run_id": self.run_id,
                "welcome": self.welcome.model_dump(mode="json"),
            },
        }

    # ------------------------------------------------------------ handshake

    def _handshake(self, client: str, session: str, token: str | None) -> P.Welcome:
        self._sock.settimeout(self.timeouts.handshake)
        try:
            hello = P.Hello(client=client, session=session or f"pid {os.getpid()}", token=token, run=self.run_id)
            if self._hello_run:
                self._sock.sendall(P.encode(hello))
            else:  # a server older than hello.run refuses the field, even as null
                self._sock.sendall(hello.model_dump_json(exclude={"run"}).encode("utf-8") + b"\n")
            deadline = time.monotonic() + self.timeouts.handshake
            while True:
                self._sock.settimeout(max(deadline - time.monotonic(), 0.001))
                line = self._reader_lines.readline()
                if line is None:
                    raise BackendError(f"robot link: tcp://{self.address} closed the connection during the handshake")
                msg = P.decode(line, "client")
                if (
                    isinstance(msg, P.ErrorMsg)
                    and self._hello_run
                    and msg.code == "BAD_MESSAGE"
                    and "run" in msg.message
                ):
                    raise _RunRefused(msg.message)
                if isinstance(msg, P.ErrorMsg):
                    raise BackendError(
                        f"robot link: tcp://{self.address} refused the connection: {msg.code}: {msg.message}"
                    )
                if isinstance(msg, P.Welcome):
                    return msg
                raise BackendError(f"robot link: expected welcome from tcp://{self.address}, got {msg.type}")
        except TimeoutError:
            raise BackendError(
                f"robot link: no welcome from tcp://{self.address} within {self.timeouts.handshake:g} s"
            ) from None
        except P.ProtocolError as exc:
            raise BackendError(
                f"robot link: bad handshake from tcp://{self.address}: {exc.code}: {exc.message}"
            ) from None
        except OSError as exc:
            raise BackendError(f"robot link: handshake with tcp://{self.address} failed: {exc}") from None

    # ------------------------------------------------------------ threads

    def _send(self, msg: P.Message) -> None:
        data = P.encode(msg)
        with self._send_lock:
            self._sock.sendall(data)

    def _read_loop(self) -> None:
        while not self._closed.is_set():
            try:
                line = self._reader_lines.readline()
            except TimeoutError:
                continue  # liveness is the heartbeat thread's job
            except P.ProtocolError as exc:
                self._trip(f"garbage from the server: {exc.message}")
                return
            except OSError as exc:
                if not self._closed.is_set() and not self._saying_bye:
                    self._trip(f"connection lost ({exc.strerror or exc})")
                return
            if line is None:
                if not self._closed.is_set() and not self._saying_bye:
                    self._trip("connection lost: the server closed the connection")
                return
            self._last_rx = time.monotonic()
            if not line.strip():
                continue
            try:
                msg = P.decode(line, "client")
            except P.ProtocolError as exc:
                self._trip(f"garbage from the server ({exc.code}): {exc.message}")
                return
            if isinstance(msg, P.State):
                with self._signals_lock:
                    self._signals.update(msg.signals)
                self.safety = msg.safety
                if msg.safety != "ok":
                    self._trip(
                        f"the robot reports {msg.safety.replace('_', ' ')}; once the robot is checked, "
                        f"clear it with `actsense link reset tcp://{self.address}`"
                    )
            elif isinstance(msg, P.ErrorMsg):
                self._trip(f"the server ended the session: {msg.code}: {msg.message}")
                return
            elif isinstance(msg, (P.Accepted, P.Rejected, P.Result, P.Unknown, P.Stopped)):
                self._inbox.put(msg)
            # pong: liveness only

    def _beat_loop(self) -> None:
        w = self.welcome
        seq = 0
        while not self._closed.wait(w.heartbeat_s):
            silent = time.monotonic() - self._last_rx
            if silent > w.watchdog_s:
                self._trip(
                    f"the server stopped answering (nothing for {silent:.1f} s, its watchdog is {w.watchdog_s:g} s)"
                )
                return
            try:
                self._send(P.Ping(seq=seq))
            except OSError as exc:
                self._trip(f"connection lost ({exc.strerror or exc})")
                return
            seq += 1

    # ------------------------------------------------------------ faults

    def _trip(self, reason: str) -> None:
        """The first fault wins: tell the robot to stop, close the link, wake execute()."""
        if self._fault is not None:
            return
        self._fault = f"robot link to tcp://{self.address}: {reason}"
        log.warning("%s", self._fault)
        try:
            self._send(P.StopMsg())
        except OSError:
            pass
        self._closed.set()
        try:
            self._sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self._inbox.put(_DONE)

    def _raise(self, reason: str | None = None) -> None:
        if reason is not None:
            self._trip(reason)
        raise BackendFault(self._fault or "robot link fault")

    @property
    def fault(self) -> str | None:
        return self._fault

    # ------------------------------------------------------------ commands

    def _move_id(self) -> str:
        """The next move's id: ``mN`` (N the run's move number), or the retry id ``recover`` chose."""
        if self._retry_id is not None:
            mid, self._retry_id = self._retry_id, None
            return mid
        self._n += 1
        return f"m{self._n}"

    def _wait_for(self, mid: str, kinds: tuple, deadline: float, what: str):
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                self._raise(what)
            try:
                msg = self._inbox.get(timeout=remaining)
            except queue.Empty:
                self._raise(what)
            if msg is _DONE:
                self._raise()
            if isinstance(msg, P.Stopped):
                continue
            if getattr(msg, "id", None) != mid:
                self._raise(f"garbage from the server: an answer for {getattr(msg, 'id', '?')} while waiting for {mid}")
            if isinstance(msg, P.Rejected):
                self._raise(f"the robot rejected {mid}: {msg.code}: {msg.message}")
            if isinstance(msg, kinds):
                return msg
            self._raise(f"garbage from the server: {msg.type} for {mid}")

    def _run(self, msg, expected_s: float, label: str) -> P.Result:
        if self._fault is not None:
            raise BackendFault(self._fault)
        try:
            self._send(msg)
        except OSError as exc:
            self._raise(f"connection lost while sending {label} ({exc.strerror or exc})")
        self.moves_sent += 1
        t0 = time.monotonic()
        t = self.timeouts
        self._wait_for(msg.id, (P.Accepted,), t0 + t.ack, f"no answer to {label} within {t.ack:g} s")
        budget = t.ack + expected_s * (1 + t.move_slack) + t.move_margin
        res = self._wait_for(
            msg.id,
            (P.Result,),
            t0 + budget,
            f"no result for {label} within its deadline of {budget:.1f} s (expected "
            f"{expected_s:.1f} s); the probe was told to stop",
        )
        if res.outcome in ("aborted", "faulted"):
            self._raise(f"{label} ended {res.outcome}" + (f": {res.message}" if res.message else ""))
        return res

    def execute(self, move: GuardedMove) -> Observation:
        w = move.waypoints
        transit_speed = self.probe.transit_speed
        transit = 0.0 if self.position is None else float(np.linalg.norm(w[0] - self.position)) / transit_speed
        mid = self._move_id()
        msg = P.GuardedMoveMsg(
            id=mid,
            waypoints=[P.Waypoint(p=tuple(map(float, w[0])), speed=float(transit_speed))]
            + [P.Waypoint(p=tuple(map(float, p)), speed=float(s)) for p, s in zip(w[1:], move.speeds)],
            guard=P.Guard(force_threshold=self.force_threshold),
            retract="path" if move.retract == "reverse" else "up",
        )
        label = f"move {mid} ('{move.label}')"
        try:
            res = self._run(msg, transit + move.duration(self.probe), label)
        except BackendFault as exc:  # the fault record names the move in flight
            if mid in str(exc):
                raise
            raise BackendFault(f"{exc} (move {mid} in flight)") from None
        return self._observation(res, move, label, self.position, transit)

    def _observation(
        self, res: P.Result, move: GuardedMove, label: str, start: np.ndarray | None, transit: float
    ) -> Observation:
        """``res`` for ``move`` as an observation, once ``check_result`` finds it possible (``start``:
        where the probe was when it was sent, None when unknown; ``transit``: s of transit allowed)."""
        expected = transit + move.duration(self.probe)
        t = self.timeouts
        why = check_result(
            res,
            move,
            self.probe,
            self.welcome.limits,
            start=start,
            expected_s=expected,
            max_s=t.ack + expected * (1 + t.move_slack) + t.move_margin,  # the deadline _run allowed
        )
        if why is not None:  # a robot reporting the impossible is not moved again (not even home)
            self._raise(f"impossible result for {label}: {why}")
        stop = np.array(res.stop_position, dtype=float)
        if res.outcome == "contact":
            c = res.contact
            obs = Observation(
                True,
                stop,
                np.array(c.point, dtype=float),
                np.array(c.normal, dtype=float),
                float(res.travelled),
                float(res.duration_s),
            )
        else:
            obs = Observation(False, stop, None, None, float(res.travelled), float(res.duration_s))
        self.position = move.rest_position(obs.travelled if obs.contact else None)
        return obs

    def home(self) -> float:
        """Home the robot; after a fault nothing moves (returns 0)."""
        if self._fault is not None:
            return 0.0
        self._homes += 1
        mid = f"h{self._homes}.{self._tag}"  # never resumed: unique per session
        # the way home is unknown here: allow twice the workspace's diagonal at transit speed
        diagonal = float(np.linalg.norm(self.workspace.high - self.workspace.low))
        expected = 2.0 * diagonal / self.probe.transit_speed
        try:
            res = self._run(P.HomeMsg(id=mid), expected, f"home {mid}")
        except BackendFault:
            return 0.0
        self.position = np.array(res.stop_position, dtype=float)
        return float(res.duration_s)

    def signals(self) -> set[str]:
        with self._signals_lock:
            out, self._signals = self._signals, set()
        return out

    def stop(self) -> None:
        """Tell the robot to stop now (idempotent)."""
        try:
            self._send(P.StopMsg())
        except OSError:
            pass

    def close(self) -> None:
        """Say bye, end both threads (joined), close the socket."""
        if not self._closed.is_set():
            self._saying_bye = True
            try:
                self._send(P.Bye())
            except OSError:
                pass
            else:  # the server stops, releases control, then closes: wait for that (bounded)
                self._reader.join(self.timeouts.close)
            self._closed.set()
            try:
                self._sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        for t in (self._reader, self._beater):
            if t.is_alive() and t is not threading.current_thread():
                t.join()
        self._sock.close()
