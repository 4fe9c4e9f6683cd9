"""The robot side of the link: a TCP server hosting one Driver over protocol v1.

Threads, per server: the accept loop. Per connection: its reader (reads every line, so `stop`
and `ping` are handled while a move runs), a worker (runs moves one at a time), a state monitor
(pushes `state` when the driver's safety state changes or it raises signals) and a heartbeat
watchdog. No thread polls in a tight loop: each blocks in recv / accept / a queue / an event with
a timeout. Every thread is joined on close.

Safety, whatever the client sends: each move is checked by `safety.check_move` before the
driver sees it; a move runs under a duration watchdog; the motion is stopped when the client's
messages stop for `watchdog_s`, when its socket closes, on a bad line, and on `stop`. A
protective stop (a faulted move, or the driver reporting one) is latched until a `reset`.
"""

from __future__ import annotations

import hmac
import inspect
import ipaddress
import logging
import queue
import socket
import threading
from dataclasses import dataclass

import numpy as np
from pydantic import ValidationError

from actsense.primitives.errors import ActsenseError

from actsense.engine.wire import protocol as P
from actsense.engine.link.drivers.base import Driver, MoveResult
from actsense.engine.link.safety import Watchdog, check_move

log = logging.getLogger("actsense.link.server")

HANDSHAKE_S = 5.0  # s a new connection has to send its hello
STATE_POLL_S = 0.1  # s between reads of the driver's safety state and signals
ACCEPT_WAKE_S = 0.25  # s: the accept loop's timeout (to notice close())


def is_loopback(host: str) -> bool:
    if host in ("localhost", ""):
        return host == "localhost"
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        try:
            return all(ipaddress.ip_address(a[4][0]).is_loopback for a in socket.getaddrinfo(host, None))
        except OSError:
            return False


def read_token_file(path: str) -> str:
    try:
        with open(path, encoding="utf-8") as f:
            token = f.read().strip()
    except OSError as exc:
        raise ActsenseError(f"--token-file {path}: cannot read it: {exc.strerror}") from None
    if len(token) < 16:
        raise ActsenseError(f"--token-file {path}: the token must be at least 16 characters")
    return token


@dataclass
class ServerStats:
    sessions: int = 0
    moves: int = 0
    rejected: int = 0
    watchdog_stops: int = 0
    stops: int = 0


class ProbeServer:
    """Hosts ``driver`` on HOST:PORT (port 0: the OS picks; see ``address``).

    token : the shared secret (required to listen on a non-loopback address);
    heartbeat_s / watchdog_s : announced in the welcome; the server stops the motion and drops
    the client after watchdog_s without a message."""

    def __init__(
        self,
        driver: Driver,
        host: str = "127.0.0.1",
        port: int = 0,
        token: str | None = None,
        heartbeat_s: float = 0.5,
        watchdog_s: float = 2.0,
    ) -> None:
        if not is_loopback(host) and not token:
            raise ActsenseError(
                f"--listen {host}: refusing to listen on a non-loopback address without "
                "--token-file (a shared secret every client must send)"
            )
        if not 0 < heartbeat_s < watchdog_s:
            raise ActsenseError(f"heartbeat_s {heartbeat_s} must be positive and below watchdog_s {watchdog_s}")
        self.driver = driver
        self.info = driver.info
        self.token = token
        self.heartbeat_s = float(heartbeat_s)
        self.watchdog_s = float(watchdog_s)
        self.stats = ServerStats()
        self._takes_transit = "transit_speed" in inspect.signature(driver.guarded_move).parameters
        self._lock = threading.Lock()
        self._active: _Session | None = None
        self._sessions: list[_Session] = []
        self._latched: str | None = None  # a protective stop waiting for a reset (its reason)
        self._closing = threading.Event()
        try:
            self._sock = socket.create_server((host, port))
        except OSError as exc:
            raise ActsenseError(f"--listen {host}:{port}: cannot listen: {exc.strerror or exc}") from None
        self._sock.settimeout(ACCEPT_WAKE_S)
        self.address: tuple[str, int] = self._sock.getsockname()[:2]
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------ lifecycle

    def start(self) -> "ProbeServer":
        """Serve in a background thread (tests, benchmarks)."""
        self._thread = threading.Thread(target=self.serve_forever, name="probe-server", daemon=True)
        self._thread.start()
        return self

    def serve_forever(self) -> None:
        log.info("listening on %s:%d (driver %s, %s)", *self.address, self.info.driver, self.info.model)
        while not self._closing.is_set():
            try:
                conn, peer = self._sock.accept()
            except TimeoutError:
                self._reap()
                continue
            except OSError:
                if self._closing.is_set():
                    break
                raise
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # small lines, no Nagle delay
            session = _Session(self, conn, peer)
            with self._lock:
                self._sessions.append(session)
            session.start()

    def _reap(self) -> None:
        with self._lock:
            done = [s for s in self._sessions if s.finished.is_set()]
            self._sessions = [s for s in self._sessions if not s.finished.is_set()]
        for s in done:
            s.join()

    def close(self) -> None:
        """Stop the motion, drop every client, join every thread, release the port."""
        self._closing.set()
        try:
            self.driver.stop()
        except Exception:  # noqa: BLE001
            log.exception("driver.stop failed")
        with self._lock:
            sessions = list(self._sessions)
        for s in sessions:
            s.shutdown("server closing")
        for s in sessions:
            s.join()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join()
        self._sock.close()

    def __enter__(self) -> "ProbeServer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------ shared state

    def take_control(self, session: "_Session") -> bool:
        with self._lock:
            active = self._active
        if active is not None and active is not session and active.closing.is_set():
            active.finished.wait(HANDSHAKE_S)  # a session on its way out: wait for its motion to end
        with self._lock:
            if self._active is not None and self._active is not session:
                return False
            self._active = session
            self.stats.sessions += 1
            return True

    def release(self, session: "_Session") -> None:
        with self._lock:
            if self._active is session:
                self._active = None

    def safety(self) -> str:
        """ok | protective_stop | emergency_stop: the driver's state, a latched stop included."""
        try:
            s = self.driver.safety_state()
        except Exception:  # noqa: BLE001 - a driver that cannot say is not ok
            log.exception("driver.safety_state failed")
            s = "protective_stop"
        if s not in ("ok", "protective_stop", "emergency_stop"):
            s = "protective_stop"
        if s != "ok" and self._latched is None:
            self._latched = f"the driver reports {s}"
        if s == "ok" and self._latched is not None:
            return "protective_stop"
        return s

    def latch(self, reason: str) -> None:
        if self._latched is None:
            self._latched = reason
            log.warning("protective stop latched: %s", reason)

    def welcome(self, hello: P.Hello) -> P.Welcome:
        i = self.info
        lim = i.limits
        pos = self.driver.position()
        true_pose = i.extra.get("true_pose") if "sim_truth" in i.capabilities else None
        return P.Welcome(
            robot=P.Robot(model=i.model, driver=i.driver),
            capabilities=list(i.capabilities),
            probe=P.ProbeInfo(radius=i.probe_radius),
            limits=P.Limits(
                max_speed=lim.max_speed,
                max_force=lim.max_force,
                max_move_s=lim.max_move_s,
                envelope=P.Envelope(low=tuple(map(float, lim.envelope_low)), high=tuple(map(float, lim.envelope_high))),
                table_z=float(lim.table_z),
            ),
            heartbeat_s=self.heartbeat_s,
            watchdog_s=self.watchdog_s,
            session=hello.session,
            position=None if pos is None else tuple(map(float, pos)),
            true_pose=None if true_pose is None else tuple(map(float, true_pose)),
        )


class _Session:
    """One client connection: reader (this object's thread), worker, monitor, watchdog."""

    def __init__(self, server: ProbeServer, conn: socket.socket, peer) -> None:
        self.server = server
        self.driver = server.driver
        self.conn = conn
        self.peer = f"{peer[0]}:{peer[1]}"
        self.finished = threading.Event()
        self.closing = threading.Event()  # the session is ending (no new commands)
        self._closed = threading.Event()
        self._send_lock = threading.Lock()
        self._jobs: queue.Queue = queue.Queue()
        self._busy_id: str | None = None  # the move (or home) accepted and not yet answered
        self._abort = threading.Event()
        self._ids: set[str] = set()
        self._controlling = False
        self._reader = threading.Thread(target=self._read_loop, name=f"link-reader-{self.peer}", daemon=True)
        self._worker = threading.Thread(target=self._work_loop, name=f"link-worker-{self.peer}", daemon=True)
        self._monitor = threading.Thread(target=self._monitor_loop, name=f"link-monitor-{self.peer}", daemon=True)
        self._heartbeat = Watchdog(self._on_heartbeat_lost, name=f"link-heartbeat-{self.peer}")
        self._move_dog = Watchdog(self._on_move_overrun, name=f"link-move-watchdog-{self.peer}")
        self._last_safety: str | None = None

    def start(self) -> None:
        self._reader.start()

    def join(self) -> None:
        for t in (self._reader, self._worker, self._monitor):
            if t.is_alive() and t is not threading.current_thread():
                t.join()

    # ------------------------------------------------------------ sending

    def send(self, msg: P.Message) -> bool:
        data = P.encode(msg)
        with self._send_lock:
            if self._closed.is_set():
                return False
            try:
                self.conn.sendall(data)
                return True
            except OSError:
                return False

    def _stop_motion(self, why: str) -> None:
        if self._busy_id is not None or not self._abort.is_set():
            log.info("%s: stopping the motion (%s)", self.peer, why)
        self._abort.set()
        try:
            self.driver.stop()
        except Exception:  # noqa: BLE001
            log.exception("driver.stop failed")
        self.server.stats.stops += 1

    def shutdown(self, why: str, error: tuple[str, str] | None = None) -> None:
        """Stop the motion, say why (an error message, best effort), close the socket."""
        if self._controlling:
            self._stop_motion(why)
        if error is not None:
            self.send(P.ErrorMsg(code=error[0], message=error[1]))
        with self._send_lock:
            if self._closed.is_set():
                return
            self._closed.set()
            try:
                self.conn.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    # ------------------------------------------------------------ watchdogs

    def _on_heartbeat_lost(self) -> None:
        self.server.stats.watchdog_stops += 1
        log.warning("%s: no message for %.3g s: watchdog stop", self.peer, self.server.watchdog_s)
        self.shutdown(
            "heartbeat lost",
            ("WATCHDOG", f"no message from the client for {self.server.watchdog_s:g} s; the motion was stopped"),
        )

    def _on_move_overrun(self) -> None:
        log.warning("%s: move %s overran its time: stopping", self.peer, self._busy_id)
        self._stop_motion("move overran")

    # ------------------------------------------------------------ the reader

    def _read_loop(self) -> None:
        reader = P.LineReader(self.conn)
        try:
            self.conn.settimeout(HANDSHAKE_S)
            if not self._handshake(reader):
                return
            self.conn.settimeout(self.server.watchdog_s)
            self._worker.start()
            self._monitor.start()
            self._heartbeat.arm(self.server.watchdog_s)
            while not self._closed.is_set():
                try:
                    line = reader.readline()
                except TimeoutError:
                    continue  # the heartbeat watchdog decides; this only bounds each recv
                if line is None:
                    if not self._closed.is_set():
                        log.info("%s: the client closed the connection", self.peer)
                    self.shutdown("connection closed")
                    break
                self._heartbeat.kick()
                if not line.strip():
                    continue
                msg = P.decode(line, "server")
                if not self._handle(msg):
                    break
        except P.ProtocolError as exc:
            log.warning("%s: %s: %s", self.peer, exc.code, exc.message)
            self.shutdown("bad message", (exc.code, exc.message))
        except OSError as exc:
            if not self._closed.is_set():
                log.info("%s: connection lost: %s", self.peer, exc)
            self.shutdown("connection lost")
        except Exception as exc:  # noqa: BLE001 - a server bug still stops the robot
            log.exception("%s: internal error", self.peer)
            self.shutdown("internal error", ("INTERNAL", f"{type(exc).__name__}: {exc}"))
        finally:
            self._finish()

    def _finish(self) -> None:
        """Stop the motion, wait for the worker, release control, then close the socket."""
        self.closing.set()
        self._heartbeat.close()
        if self._controlling:
            self._stop_motion("session ended")
        self._jobs.put(None)
        if self._worker.is_alive():
            self._worker.join()
        if self._controlling:
            self.server.release(self)
            self._controlling = False  # from here on, never stop a motion: it may be the next client's
            log.info("%s: released control", self.peer)
        self.shutdown("session ended")
        if self._monitor.is_alive():
            self._monitor.join()
        self._move_dog.close()
        try:
            self.conn.close()
        except OSError:
            pass
        self.finished.set()

    def _handshake(self, reader: P.LineReader) -> bool:
        try:
            line = reader.readline()
        except TimeoutError:
            self.shutdown("no hello", ("NOT_READY", f"no hello within {HANDSHAKE_S:g} s"))
            return False
        if line is None:
            self.shutdown("closed before hello")
            return False
        msg = P.decode(line, "server")
        if not isinstance(msg, P.Hello):
            self.shutdown("no hello", ("NOT_READY", f"the first message must be hello, got {msg.type}"))
            return False
        if self.server.token is not None:
            given = (msg.token or "").encode("utf-8")
            if not hmac.compare_digest(given, self.server.token.encode("utf-8")):
                log.warning("%s: wrong or missing token", self.peer)
                self.shutdown("bad token", ("BAD_TOKEN", "wrong or missing token"))
                return False
        if not self.server.take_control(self):
            log.info("%s: refused: another client controls the robot", self.peer)
            self.shutdown("busy", ("BUSY", "another client controls the robot; one at a time"))
            return False
        self._controlling = True
        try:
            self.driver.begin_session()
            welcome = self.server.welcome(msg)
        except Exception as exc:  # noqa: BLE001
            log.exception("%s: the driver failed to start a session", self.peer)
            self.shutdown("driver failed", ("INTERNAL", f"the driver failed to start: {type(exc).__name__}: {exc}"))
            return False
        log.info("%s: %s took control (session %r)", self.peer, msg.client, msg.session)
        self.send(welcome)
        self._push_state(force=True)
        return True

    def _handle(self, msg: P.Message) -> bool:
        """Answer one message; False ends the session."""
        if isinstance(msg, P.Ping):
            self.send(P.Pong(seq=msg.seq))
        elif isinstance(msg, P.StopMsg):
            busy = self._busy_id
            self._stop_motion("stop requested")
            self.send(P.Stopped(id=busy))
        elif isinstance(msg, (P.GuardedMoveMsg, P.HomeMsg, P.ResetMsg)):
            self._command(msg)
        elif isinstance(msg, P.Bye):
            log.info("%s: bye", self.peer)
            return False  # _finish stops, releases control, then closes (so a next client finds it free)
        elif isinstance(msg, P.Hello):
            self.shutdown("second hello", ("NOT_READY", "hello sent twice"))
            return False
        return True

    def _reject(self, mid: str, code: str, message: str) -> None:
        self.server.stats.rejected += 1
        log.info("%s: rejected %s: %s: %s", self.peer, mid, code, message)
        self.send(P.Rejected(id=mid, code=code, message=message))

    def _command(self, msg) -> None:
        caps = self.server.info.capabilities
        if msg.id in self._ids:
            return self._reject(msg.id, "DUPLICATE_ID", f"id {msg.id} was already used in this session")
        self._ids.add(msg.id)
        if self._busy_id is not None:
            return self._reject(msg.id, "BUSY", f"{self._busy_id} is still running")
        if isinstance(msg, P.ResetMsg):
            return self._reset(msg)
        safety = self.server.safety()
        if safety == "emergency_stop":
            return self._reject(msg.id, "EMERGENCY_STOP", "the robot is in an emergency stop")
        if safety == "protective_stop":
            return self._reject(
                msg.id,
                "PROTECTIVE_STOP",
                f"a protective stop is latched ({self.server._latched}); "
                "check the robot, then send reset (`actsense link reset`)",
            )
        if isinstance(msg, P.HomeMsg):
            if "home" not in caps:
                return self._reject(msg.id, "BAD_MOVE", "this driver has no home position")
            job = ("home", msg.id, None)
        else:
            w = np.array([wp.p for wp in msg.waypoints], dtype=float)
            s = np.array([wp.speed for wp in msg.waypoints], dtype=float)
            verdict = check_move(
                w,
                s,
                msg.guard.force_threshold,
                self.server.info.limits,
                self.server.info.probe_radius,
                self.driver.position(),
            )
            if verdict is not None:
                return self._reject(msg.id, verdict.code, verdict.message)
            job = ("move", msg.id, (w, s, msg.guard.force_threshold, msg.retract))
        self._abort.clear()
        self._busy_id = msg.id
        log.info("%s: accepted %s", self.peer, msg.id)
        self.send(P.Accepted(id=msg.id))
        self._jobs.put(job)

    def _reset(self, msg: P.ResetMsg) -> None:
        try:
            self.driver.reset_protective_stop()
            state = self.driver.safety_state()
        except Exception as exc:  # noqa: BLE001
            return self._reject(msg.id, "PROTECTIVE_STOP", f"the driver could not reset: {exc}")
        if state == "emergency_stop":
            return self._reject(msg.id, "EMERGENCY_STOP", "release the emergency stop on the robot first")
        if state != "ok":
            return self._reject(msg.id, "PROTECTIVE_STOP", f"the robot still reports {state}")
        self.server._latched = None
        log.info("%s: protective stop reset", self.peer)
        self.send(P.Accepted(id=msg.id))
        self._push_state(force=True)

    # ------------------------------------------------------------ the worker

    def _work_loop(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None:
                return
            kind, mid, args = job
            lim = self.server.info.limits
            self._move_dog.arm(1.5 * lim.max_move_s + 2.0)
            try:
                if kind == "home":
                    res = self.driver.home(self._abort)
                else:
                    w, s, force, retract = args
                    kw = {"transit_speed": float(s[0])} if self.server._takes_transit else {}
                    res = self.driver.guarded_move(w, s[1:], force, retract, self._abort, **kw)
                    self.server.stats.moves += 1
            except Exception as exc:  # noqa: BLE001 - a driver bug is a fault, and the robot stops
                log.exception("%s: driver failed during %s", self.peer, mid)
                self._stop_motion("driver error")
                res = MoveResult("faulted", np.full(3, 0.0), 0.0, 0.0, message=f"driver error: {exc}")
            finally:
                self._move_dog.disarm()
            self._answer(mid, res)

    def _answer(self, mid: str, res: MoveResult) -> None:
        try:
            c = res.contact
            contact = None
            if res.outcome == "contact":
                if c is None:
                    raise ValueError("a contact outcome without its contact")
                contact = P.ContactInfo(
                    point=tuple(map(float, c.point)),
                    normal=tuple(map(float, c.normal)),
                    normal_source=c.normal_source,
                    wrench=None if c.wrench is None else tuple(map(float, c.wrench)),
                )
            msg = P.Result(
                id=mid,
                outcome=res.outcome,
                stop_position=tuple(map(float, res.stop_position)),
                travelled=float(res.travelled),
                duration_s=float(res.duration_s),
                contact=contact,
                message=res.message,
            )
        except (ValidationError, ValueError, TypeError) as exc:
            self._stop_motion("driver returned an invalid result")
            self.server.latch(f"the driver returned an invalid result for {mid}")
            text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            pos = self.driver.position()
            msg = P.Result(
                id=mid,
                outcome="faulted",
                stop_position=(0.0, 0.0, 0.0) if pos is None else tuple(map(float, pos)),
                travelled=0.0,
                duration_s=0.0,
                message=f"the driver returned an invalid result: {text}",
            )
        if msg.outcome == "faulted":
            self.server.latch(msg.message or f"move {mid} faulted")
        self._busy_id = None
        self.send(msg)
        self._push_state()

    # ------------------------------------------------------------ state pushes

    def _push_state(self, force: bool = False) -> None:
        safety = self.server.safety()
        try:
            signals = [str(s) for s in self.driver.signals()]
        except Exception:  # noqa: BLE001
            log.exception("driver.signals failed")
            signals = []
        if force or signals or safety != self._last_safety:
            self._last_safety = safety
            self.send(P.State(safety=safety, signals=signals))

    def _monitor_loop(self) -> None:
        while not self._closed.wait(STATE_POLL_S):
            self._push_state()
