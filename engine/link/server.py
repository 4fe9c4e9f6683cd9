"""The robot side of the link: a TCP server hosting one Driver over protocol v1.

**Worker model.** One thread, the *front door*, runs a `selectors` event loop over the listening
socket and every connection that has not yet sent a valid `hello` (a *pending* connection): it
accepts, reads each first line without blocking, checks it and the token, and refuses the rest.
A pending connection costs a file descriptor and the bytes it sent, never a thread. Only a
connection whose hello passed (the right token, the robot free) becomes a *session*, with threads
of its own: its reader (reads every line, so `stop` and `ping` are handled while a move runs), a
worker (runs moves one at a time), a state monitor (pushes `state` when the driver's safety state
changes or it raises signals), a heartbeat watchdog and a move watchdog. At most one session
controls the robot, and besides it at most one is starting (waiting for the previous one to end
its motion); every other hello is answered `BUSY` by the front door. So the number of threads
does not grow with the number of connections.

Why this split: a fixed pool of N threads for pending connections is held by N slow clients; a
selector holds any number of them in one thread, and wakes only on readiness or the next
deadline. The session keeps its threads because it runs blocking driver code (a move takes
seconds and must stay stoppable mid-way), and shares no thread, queue or lock with the front door
(which never calls the driver), so what other connections do cannot delay it. asyncio would give
the same single loop at the cost of an async session or a bridge to the blocking driver;
`selectors` is enough for reading one line.

**Limits of the front door** (docs/robot-link.md):

- *hello deadline*: ``hello_s`` (5 s) from accept to a valid hello, in total: bytes trickling in
  do not extend it. Then `error NOT_READY` and close.
- *pending cap*: ``max_pending`` connections (64, or (file limit - 32) / 2 when that is lower).
  A new connection at the cap takes the place of the oldest pending one, which gets `error BUSY`
  and is closed (unless its first line has just arrived: that line is handled instead), so
  connections holding a slot without a hello never lock out a client that sends its hello
  promptly. (Refusing the newcomer instead would let `max_pending` slow connections, renewed
  every ``hello_s``, lock every client out.)
- *accept errors*: EMFILE, ENFILE, ENOBUFS, ENOMEM and any unexpected error pause accepting for a
  back-off (10 ms, doubling to 1 s, reset by the next accept) while pending connections are still
  served and timed out (freeing descriptors); ECONNABORTED and the like are skipped. An error in
  handling one connection drops that connection; an unexpected error of the loop itself is
  logged and the loop goes on. Refusals are logged one per connection at INFO, and summed in one
  WARNING every ``REPORT_S`` while they go on.
- *a hello while the robot is controlled*: held up to ``BUSY_GRACE_S`` (0.25 s) in case the
  controlling session is ending (its client's `bye` may still be in flight when the same client
  reconnects), then `error BUSY`. Held hellos count in the pending cap and keep their deadline.

Safety, whatever the client sends: each move is checked by `safety.check_move` before the
driver sees it; a move runs under an overrun watchdog of ``OVERRUN_FACTOR`` x its own worst-case
time (``safety.motion_time``, in the driver's wall time) + ``OVERRUN_MARGIN_S``; the motion is
stopped when the client's messages stop for `watchdog_s`, when its socket closes, on a bad line,
and on `stop` (answered `stopped` once the driver has returned the move, i.e. at rest). A
protective stop (a faulted move, or the driver reporting one) is latched until a `reset`.
"""

from __future__ import annotations

import errno
import functools
import hmac
import inspect
import ipaddress
import json
import logging
import os
import queue
import selectors
import socket
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from actsense.primitives.errors import ActsenseError

from actsense.primitives.actions import GuardedMove, Probe

from actsense.engine.backends.result_checks import check_result
from actsense.engine.wire import protocol as P
from actsense.engine.link.drivers.backend_driver import RETRACTS
from actsense.engine.link.drivers.base import Driver, MoveResult
from actsense.engine.link.ids import IdSet
from actsense.engine.link.safety import Watchdog, check_move, motion_time

try:
    import resource
except ImportError:  # not on every platform: the pending cap then stays at MAX_PENDING
    resource = None  # type: ignore[assignment]

log = logging.getLogger("actsense.link.server")

HANDSHAKE_S = 5.0  # s from accept to a valid hello, in total (the default of hello_s)
MAX_PENDING = 64  # connections waiting for their hello, at most (the default of max_pending)
FD_RESERVE = 32  # file descriptors left to the session, the driver and the process by the cap
LISTEN_BACKLOG = 4096  # connections the kernel queues before accept (it caps this at somaxconn)
STATE_POLL_S = 0.1  # s between reads of the driver's safety state and signals
ACCEPT_WAKE_S = 0.25  # s: the front door's longest wait (to notice close())
BACKOFF_MIN_S, BACKOFF_MAX_S = 0.01, 1.0  # s: the pause after an accept error, doubling
LOOP_ERROR_PAUSE_S = 0.05  # s the front door waits after an unexpected error of its own
REPORT_S = 10.0  # s between the front door's WARNING summaries of refused connections
BUSY_GRACE_S = 0.25  # s a hello that finds the robot controlled waits for the controlling session to end
HOLD_POLL_S = 0.01  # s between the front door's looks at whether a held hello may start
OVERRUN_FACTOR, OVERRUN_MARGIN_S = 1.5, 2.0  # a move is stopped after 1.5 x its worst-case time + 2 s
#: accept errors that concern one connection only (already gone): skipped without a pause
SKIP_ERRNOS = frozenset(
    getattr(errno, name)
    for name in ("ECONNABORTED", "ECONNRESET", "EPROTO", "EPERM", "EINTR", "ENETDOWN", "EHOSTUNREACH", "ENONET")
    if hasattr(errno, name)
)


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


def pending_cap(requested: int | None = None) -> int:
    """The pending cap: ``requested`` when given, else MAX_PENDING or, under a low file limit,
    (soft limit - FD_RESERVE) / 2 (at least 1), so that pending connections alone never exhaust it."""
    if requested is not None:
        if requested < 1:
            raise ActsenseError(f"max_pending {requested} must be at least 1")
        return int(requested)
    if resource is None:
        return MAX_PENDING
    soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft == resource.RLIM_INFINITY:
        return MAX_PENDING
    return max(1, min(MAX_PENDING, (soft - FD_RESERVE) // 2))


@dataclass
class ServerStats:
    sessions: int = 0
    moves: int = 0
    rejected: int = 0
    watchdog_stops: int = 0
    stops: int = 0
    refused: int = 0  # connections the front door closed after their first line (bad line, token, busy)
    hello_timeouts: int = 0  # connections closed at the hello deadline
    pending_dropped: int = 0  # the oldest pending connection closed to make room at the cap
    accept_errors: int = 0  # failed accept() calls (the front door went on)


class MoveStore:
    """The results of the moves (and homes) this server has run, by run and id (capability
    ``move_results``; the run is the session's ``hello.run``, None without one): the last ``kept`` in memory, and, with ``journal`` (a file path), every one
    of them appended to that file as one JSON line ``{"run", "id", "kind", "request", "result"}``,
    flushed and fsync'd before the result is sent, so a result the client may have seen is on disk
    even if the server is killed. At start the journal is read back (a torn last line, from a kill
    mid-write, is skipped); the (run, id) pairs it holds are remembered for ever, so a run's move is
    never run twice. Sessions without a run keep the old rule (ids unique within a session): their
    results are kept under run None, the latest for an id.

    ``request`` is the client's message as received; ``result`` the ``result`` message sent."""

    def __init__(self, journal: str | Path | None = None, kept: int = P.MOVE_RESULTS_KEPT) -> None:
        self.kept = int(kept)
        self.path = None if journal is None else Path(journal)
        self._lock = threading.Lock()
        self._recent: OrderedDict[tuple, dict] = OrderedDict()  # (run, id) -> entry, oldest first
        self._ids: dict[str | None, IdSet] = {}  # run -> every id of the journal and of this process
        self._file = None
        if self.path is not None:
            for entry in self._read():
                self._remember(entry)
            try:
                self._file = open(self.path, "a", encoding="utf-8")
            except OSError as exc:
                raise ActsenseError(f"--journal {self.path}: cannot open it: {exc.strerror}") from None

    def _read(self) -> list[dict]:
        if self.path is None or not self.path.exists():
            return []
        out = []
        with open(self.path, encoding="utf-8") as f:
            lines = f.read().split("\n")
        for n, line in enumerate(lines, 1):
            if not line.strip():
                continue
            try:
                entry = json.loads(line)
            except ValueError:
                if n >= len(lines) - 1:  # the last line, cut by a kill mid-write: that move never answered
                    continue
                raise ActsenseError(f"--journal {self.path}:{n}: not a JSON line") from None
            if not isinstance(entry, dict) or not {"id", "kind", "request", "result"} <= set(entry):
                raise ActsenseError(f"--journal {self.path}:{n}: not a journal entry (id, kind, request, result)")
            out.append(entry)
        return out

    def _remember(self, entry: dict) -> None:
        key = (entry.get("run"), entry["id"])
        if key[0] is not None:  # a session without a run checks its ids itself
            ids = self._ids.get(key[0])
            if ids is None:
                ids = self._ids[key[0]] = IdSet()
            ids.add(key[1])
        self._recent[key] = entry
        self._recent.move_to_end(key)
        while len(self._recent) > self.kept:
            self._recent.popitem(last=False)

    def has_run(self, run: str | None, mid: str) -> bool:
        with self._lock:
            ids = self._ids.get(run)
            return ids is not None and mid in ids

    def result_of(self, run: str | None, mid: str) -> P.Result | None:
        """The result sent for move ``mid`` of ``run``, None when unknown (never run, or forgotten
        without a journal)."""
        with self._lock:
            entry = self._recent.get((run, mid))
        if entry is None and self.path is not None and self.has_run(run, mid):
            entry = next((e for e in reversed(self._read()) if (e.get("run"), e["id"]) == (run, mid)), None)
        return None if entry is None else P.Result.model_validate(entry["result"])

    def add(self, run: str | None, mid: str, kind: str, request: dict, result: P.Result) -> None:
        """Keep one result (and journal it, fsync'd) before it is sent."""
        entry = {"run": run, "id": mid, "kind": kind, "request": request, "result": result.model_dump(mode="json")}
        with self._lock:
            if self._file is not None:
                self._file.write(json.dumps(entry, separators=(",", ":")) + "\n")
                self._file.flush()
                os.fsync(self._file.fileno())
            self._remember(entry)

    def moves(self, run: str | None = None) -> list[dict]:
        """The entries of ``run`` (every entry when None) in the order they ran: from the journal
        when there is one, else the ones still in memory."""
        if self.path is not None:
            entries = self._read()
        else:
            with self._lock:
                entries = list(self._recent.values())
        return [e for e in entries if run is None or e.get("run") == run]

    def close(self) -> None:
        with self._lock:
            if self._file is not None:
                self._file.close()
                self._file = None


@dataclass(frozen=True)
class _Job:
    """An accepted guarded move: (K, 3) waypoints, (K,) speeds (the first one the transit's),
    the guard's force N, the retract (protocol spelling), ``planned`` s of worst-case motion,
    ``start`` (3,) m where the probe was when it was accepted (None: the driver cannot say)."""

    waypoints: np.ndarray
    speeds: np.ndarray
    force: float
    retract: str
    planned: float
    start: np.ndarray | None


class _Pending:
    """A connection that has not yet sent a valid hello: its socket, its bytes so far (in its
    line reader), and its deadline (accept + hello_s)."""

    __slots__ = ("conn", "peer", "reader", "deadline", "hello", "held_until")

    def __init__(self, conn: socket.socket, peer: str, deadline: float) -> None:
        self.conn = conn
        self.peer = peer
        self.reader = P.LineReader(conn)
        self.deadline = deadline
        self.hello: P.Hello | None = None  # a valid hello held while the robot is controlled
        self.held_until = 0.0  # monotonic s: when a held hello is refused BUSY


def _peer_text(peer) -> str:
    return f"{peer[0]}:{peer[1]}" if isinstance(peer, tuple) and len(peer) >= 2 else str(peer)


@functools.lru_cache(maxsize=64)
def _error_line(code: str, message: str) -> bytes:
    """The encoded error message (cached: under a flood the same few are sent thousands of times)."""
    return P.encode(P.ErrorMsg(code=code, message=message))


def _close_quietly(conn: socket.socket, error: tuple[str, str] | None = None) -> None:
    """Best effort, never blocking: discard what the peer sent (so the close is a FIN, not a
    reset that could swallow the error line), send ``error`` (code, message), close."""
    try:
        conn.setblocking(False)
        if error is not None:
            try:
                conn.recv(65536)
            except OSError:
                pass
            conn.send(_error_line(*error))
    except OSError:
        pass
    try:
        conn.shutdown(socket.SHUT_RDWR)
    except OSError:
        pass
    conn.close()


class ProbeServer:
    """Hosts ``driver`` on HOST:PORT (port 0: the OS picks; see ``address``).

    token : the shared secret (required to listen on a non-loopback address);
    heartbeat_s / watchdog_s : announced in the welcome; the server stops the motion and drops
    the client after watchdog_s without a message;
    hello_s : a new connection's deadline for its hello, counted from accept;
    max_pending : the pending cap (default: ``pending_cap()``);
    journal : a file the result of every move is appended to (``MoveStore``), read back at start."""

    def __init__(
        self,
        driver: Driver,
        host: str = "127.0.0.1",
        port: int = 0,
        token: str | None = None,
        heartbeat_s: float = 0.5,
        watchdog_s: float = 2.0,
        hello_s: float = HANDSHAKE_S,
        max_pending: int | None = None,
        journal: str | Path | None = None,
    ) -> None:
        if not is_loopback(host) and not token:
            raise ActsenseError(
                f"--listen {host}: refusing to listen on a non-loopback address without "
                "--token-file (a shared secret every client must send)"
            )
        if not P.MIN_HEARTBEAT_S <= heartbeat_s < watchdog_s:
            raise ActsenseError(
                f"heartbeat_s {heartbeat_s} must be at least {P.MIN_HEARTBEAT_S:g} s and below watchdog_s {watchdog_s}"
            )
        if not hello_s > 0:
            raise ActsenseError(f"hello_s {hello_s} must be positive")
        self.driver = driver
        self.info = driver.info
        self.token = token
        self.heartbeat_s = float(heartbeat_s)
        self.watchdog_s = float(watchdog_s)
        self.hello_s = float(hello_s)
        self.max_pending = pending_cap(max_pending)
        self.stats = ServerStats()
        self.moves = MoveStore(journal)
        self._takes_transit = "transit_speed" in inspect.signature(driver.guarded_move).parameters
        self._lock = threading.Lock()
        self._active: _Session | None = None
        self._starting = 0  # sessions handed over by the front door and not yet in control (or refused)
        self._sessions: list[_Session] = []
        self._latched: str | None = None  # a protective stop waiting for a reset (its reason)
        self._closing = threading.Event()
        self._serving = threading.Event()  # serve_forever has started
        self._served = threading.Event()  # serve_forever has returned (every pending connection closed)
        try:
            self._sock = socket.create_server((host, port), backlog=LISTEN_BACKLOG)
        except OSError as exc:
            self.moves.close()
            raise ActsenseError(f"--listen {host}:{port}: cannot listen: {exc.strerror or exc}") from None
        self._sock.setblocking(False)
        self.address: tuple[str, int] = self._sock.getsockname()[:2]
        self._thread: threading.Thread | None = None
        # the front door's own state (touched by its thread only)
        self._selector: selectors.BaseSelector | None = None
        self._pending: OrderedDict[_Pending, None] = OrderedDict()  # oldest first (= first deadline)
        self._held: list[_Pending] = []  # pending connections whose hello waits for the robot (oldest first)
        self._accepting = False  # the listening socket is registered with the selector
        self._accept_at = 0.0  # monotonic s: when accepting resumes after an error
        self._backoff = 0.0  # s: the last pause after an accept error (0 after a good accept)
        self._reported = ServerStats()  # the counts at the last WARNING summary
        self._report_from = self._report_at = 0.0  # monotonic s: the last summary, the next

    @property
    def pending(self) -> int:
        """Connections waiting for their hello now."""
        return len(self._pending)

    # ------------------------------------------------------------ lifecycle

    def start(self) -> "ProbeServer":
        """Serve in a background thread (tests, benchmarks)."""
        self._thread = threading.Thread(target=self.serve_forever, name="probe-server", daemon=True)
        self._thread.start()
        return self

    def serve_forever(self) -> None:
        """The front door, until close(): accept, read hellos, time them out, hand sessions over."""
        log.info("listening on %s:%d (driver %s, %s)", *self.address, self.info.driver, self.info.model)
        self._serving.set()
        self._selector = selectors.DefaultSelector()
        self._report_from = time.monotonic()
        self._report_at = self._report_from + REPORT_S
        try:
            self._resume_accepting()
            while not self._closing.is_set():
                try:
                    self._serve_once()
                except Exception:  # noqa: BLE001 - the front door must outlive its own bugs
                    log.exception("front door: unexpected error; going on")
                    self._closing.wait(LOOP_ERROR_PAUSE_S)
        finally:
            self._close_front_door()
            self._served.set()

    def _serve_once(self) -> None:
        now = time.monotonic()
        if not self._accepting and now >= self._accept_at:
            self._resume_accepting()
        accept = False
        for key, _ in self._selector.select(self._wait_s(now)):
            if key.data is None:
                accept = True
            else:
                self._on_readable(key.data)
        if accept:  # after the reads: a hello that arrived is read before its slot can be taken
            self._accept_some()
        now = time.monotonic()
        self._retry_held(now)
        self._expire(now)
        self._reap()
        self._report(now)

    def _wait_s(self, now: float) -> float:
        wait = ACCEPT_WAKE_S
        if self._pending:
            wait = min(wait, next(iter(self._pending)).deadline - now)
        if self._held:
            wait = min(wait, HOLD_POLL_S)
        if not self._accepting:
            wait = min(wait, self._accept_at - now)
        return max(wait, 0.0)

    def _close_front_door(self) -> None:
        self._report(time.monotonic(), final=True)
        self._held.clear()
        while self._pending:
            p, _ = self._pending.popitem(last=False)
            _close_quietly(p.conn)
        if self._selector is not None:
            self._selector.close()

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
        self._shutdown_sessions()  # their motion stops now
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join()
        elif self._serving.is_set():
            self._served.wait()
        self._shutdown_sessions()  # and any the front door handed over meanwhile
        with self._lock:
            sessions = list(self._sessions)
        for s in sessions:
            s.join()
        self._sock.close()
        self.moves.close()

    def _shutdown_sessions(self) -> None:
        with self._lock:
            sessions = list(self._sessions)
        for s in sessions:
            s.shutdown("server closing")

    def __enter__(self) -> "ProbeServer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------ the front door: accept

    def _resume_accepting(self) -> None:
        self._selector.register(self._sock, selectors.EVENT_READ, None)
        self._accepting = True

    def _pause_accepting(self, why: Exception) -> None:
        self._backoff = min(max(2 * self._backoff, BACKOFF_MIN_S), BACKOFF_MAX_S)
        self._accept_at = time.monotonic() + self._backoff
        if self._accepting:
            self._selector.unregister(self._sock)
            self._accepting = False
        log.warning(
            "accept failed (%s: %s): not accepting for %.3g s; %d pending connections still served",
            type(why).__name__,
            why,
            self._backoff,
            len(self._pending),
        )

    def _accept_some(self) -> None:
        """Accept up to a quarter of the cap: the next reads come before more connections can
        take the slots of those just accepted."""
        for _ in range(max(1, self.max_pending // 4)):
            try:
                conn, peer = self._sock.accept()
            except BlockingIOError:
                return
            except Exception as exc:  # noqa: BLE001 - EMFILE, ENFILE, ...: pause, then go on
                self.stats.accept_errors += 1
                if isinstance(exc, OSError) and exc.errno in SKIP_ERRNOS:
                    log.info("accept: a connection was gone before it was accepted (%s)", exc)
                    continue
                self._pause_accepting(exc)
                return
            self._backoff = 0.0
            self._admit(conn, peer)

    def _admit(self, conn: socket.socket, peer) -> None:
        try:
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # small lines, no Nagle delay
        except OSError:  # the peer is already gone
            conn.close()
            return
        if self._closing.is_set():
            conn.close()
            return
        if len(self._pending) >= self.max_pending:
            self._make_room()
        p = _Pending(conn, _peer_text(peer), time.monotonic() + self.hello_s)
        try:
            self._selector.register(conn, selectors.EVENT_READ, p)
        except (OSError, ValueError) as exc:
            log.warning("%s: cannot watch the connection (%s): closed", p.peer, exc)
            conn.close()
            return
        self._pending[p] = None

    def _make_room(self) -> None:
        """Close the oldest pending connection, unless a line of it has arrived meanwhile (then
        that line is handled, and the connection leaves the pending set either way)."""
        oldest = next(iter(self._pending))
        self._on_readable(oldest)
        if oldest not in self._pending:
            return
        self.stats.pending_dropped += 1
        log.info("%s: dropped at the pending cap (%d) for a new connection", oldest.peer, self.max_pending)
        self._drop(
            oldest,
            "BUSY",
            f"too many connections waiting for their hello (at most {self.max_pending}); "
            "this one, the oldest, was closed to make room",
        )

    # ------------------------------------------------------------ the front door: hellos

    def _drop(self, p: _Pending, code: str | None = None, message: str = "") -> None:
        """Forget a pending connection and close it (after an error line when ``code``)."""
        self._pending.pop(p, None)
        if p.hello is not None and p in self._held:
            self._held.remove(p)
        try:
            self._selector.unregister(p.conn)
        except (KeyError, ValueError, OSError):
            pass
        _close_quietly(p.conn, None if code is None else (code, message))

    def _expire(self, now: float) -> None:
        while self._pending:
            p = next(iter(self._pending))
            if p.deadline > now:
                return
            self.stats.hello_timeouts += 1
            log.info("%s: no hello within %g s: closed", p.peer, self.hello_s)
            self._drop(p, "NOT_READY", f"no hello within {self.hello_s:g} s")

    def _on_readable(self, p: _Pending) -> None:
        """Read what arrived: empty lines are skipped (as in a session), the first other line is
        the hello; a held hello's connection is not read (what follows belongs to its session)."""
        while p in self._pending and p.hello is None:
            try:
                line = p.reader.readline()
            except BlockingIOError:
                return  # no whole line yet; what came so far stays in the reader
            except P.ProtocolError as exc:
                self._refuse(p, exc.code, exc.message)
                return
            except OSError as exc:
                log.info("%s: connection lost before hello: %s", p.peer, exc)
                self._drop(p)
                return
            if line is None:
                log.info("%s: closed before hello", p.peer)
                self._drop(p)
                return
            if not line.strip():
                continue
            try:
                self._on_first_line(p, line)
            except Exception:  # noqa: BLE001 - one connection's trouble is that connection's
                log.exception("%s: internal error before the session", p.peer)
                self._drop(p, "INTERNAL", "the server failed to read the hello")
            return

    def _on_first_line(self, p: _Pending, line: bytes) -> None:
        try:
            msg = P.decode(line, "server")
        except P.ProtocolError as exc:
            return self._refuse(p, exc.code, exc.message)
        if not isinstance(msg, P.Hello):
            return self._refuse(p, "NOT_READY", f"the first message must be hello, got {msg.type}")
        if self.token is not None:
            given = (msg.token or "").encode("utf-8")
            if not hmac.compare_digest(given, self.token.encode("utf-8")):
                return self._refuse(p, "BAD_TOKEN", "wrong or missing token")
        if not self._may_start():
            return self._hold(p, msg)
        self._hand_over(p, msg)

    def _hold(self, p: _Pending, hello: P.Hello) -> None:
        """Keep a valid hello for up to BUSY_GRACE_S while the robot is controlled: if the
        controlling session ends meanwhile (a bye in flight), the hello gets control."""
        p.hello = hello
        p.held_until = min(time.monotonic() + BUSY_GRACE_S, p.deadline)
        try:
            self._selector.unregister(p.conn)  # its next lines are its session's
        except (KeyError, ValueError, OSError):
            pass
        self._held.append(p)

    def _retry_held(self, now: float) -> None:
        """Hand a held hello over once the robot may start a session; refuse it BUSY at its time."""
        for p in list(self._held):
            if self._may_start():
                self._held.remove(p)
                self._hand_over(p, p.hello)
            elif now >= p.held_until or self._closing.is_set():
                self._refuse(p, "BUSY", "another client controls the robot; one at a time")

    def _refuse(self, p: _Pending, code: str, message: str) -> None:
        self.stats.refused += 1
        log.info("%s: refused: %s: %s", p.peer, code, message)
        self._drop(p, code, message)

    def _may_start(self) -> bool:
        """A new session may start: none is starting, and the controlling one (if any) is ending."""
        with self._lock:
            active = self._active
            return self._starting == 0 and (active is None or active.closing.is_set())

    def _hand_over(self, p: _Pending, hello: P.Hello) -> None:
        """The hello passed: the connection leaves the front door and becomes a session."""
        self._pending.pop(p, None)
        if p.hello is None:
            self._selector.unregister(p.conn)
        try:
            session = _Session(self, p.conn, p.peer, p.reader, hello)
        except Exception:  # noqa: BLE001 - e.g. no thread could be started
            log.exception("%s: cannot start a session", p.peer)
            _close_quietly(p.conn, ("INTERNAL", "the server could not start a session"))
            return
        with self._lock:
            self._starting += 1
            self._sessions.append(session)
        try:
            session.start()
        except Exception:  # noqa: BLE001 - no thread could be started
            log.exception("%s: cannot start a session", p.peer)
            with self._lock:
                self._sessions.remove(session)
            session.abandon()

    def _report(self, now: float, final: bool = False) -> None:
        """One WARNING per REPORT_S while connections are being refused, with the counts (and
        one for the counts since the last, when the server closes)."""
        if now < self._report_at and not final:
            return
        s, r = self.stats, self._reported
        new = (
            s.refused - r.refused,
            s.hello_timeouts - r.hello_timeouts,
            s.pending_dropped - r.pending_dropped,
            s.accept_errors - r.accept_errors,
        )
        if any(new):
            log.warning(
                "front door, last %.3g s: %d refused after their first line, %d without hello in time, "
                "%d dropped at the pending cap, %d accept errors; %d pending now",
                now - self._report_from,
                *new,
                len(self._pending),
            )
        self._reported = ServerStats(**vars(s))
        self._report_from, self._report_at = now, now + REPORT_S

    # ------------------------------------------------------------ shared state

    def take_control(self, session: "_Session") -> bool:
        """Make ``session`` the controlling one (True), or refuse (False); either way it is no
        longer starting."""
        with self._lock:
            active = self._active
        if active is not None and active is not session and active.closing.is_set():
            active.finished.wait(HANDSHAKE_S)  # a session on its way out: wait for its motion to end
        with self._lock:
            self._done_starting(session)
            if self._active is not None and self._active is not session:
                return False
            self._active = session
            self.stats.sessions += 1
            return True

    def _done_starting(self, session: "_Session") -> None:
        """(Under the lock.) ``session`` no longer counts as starting; idempotent."""
        if session.starting:
            session.starting = False
            self._starting -= 1

    def done_starting(self, session: "_Session") -> None:
        with self._lock:
            self._done_starting(session)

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

    def wire_limits(self) -> P.Limits:
        """The driver's limits as the welcome states them."""
        lim = self.info.limits
        return P.Limits(
            max_speed=lim.max_speed,
            max_force=lim.max_force,
            max_move_s=lim.max_move_s,
            envelope=P.Envelope(low=tuple(map(float, lim.envelope_low)), high=tuple(map(float, lim.envelope_high))),
            table_z=float(lim.table_z),
            transit_speed=None if lim.transit_speed is None else float(lim.transit_speed),
            retract_speed=None if lim.retract_speed is None else float(lim.retract_speed),
            overhead_s=float(lim.overhead_s),
        )

    def welcome(self, hello: P.Hello) -> P.Welcome:
        i = self.info
        pos = self.driver.position()
        true_pose = i.extra.get("true_pose") if "sim_truth" in i.capabilities else None
        return P.Welcome(
            robot=P.Robot(model=i.model, driver=i.driver),
            capabilities=list(dict.fromkeys([*i.capabilities, "move_results"])),
            probe=P.ProbeInfo(radius=i.probe_radius),
            limits=self.wire_limits(),
            heartbeat_s=self.heartbeat_s,
            watchdog_s=self.watchdog_s,
            session=hello.session,
            position=None if pos is None else tuple(map(float, pos)),
            true_pose=None if true_pose is None else tuple(map(float, true_pose)),
        )


class _Session:
    """One client connection past its hello: reader (this object's thread), worker, monitor,
    watchdogs. ``reader`` holds what the front door read so far (lines after the hello included)."""

    def __init__(
        self, server: ProbeServer, conn: socket.socket, peer: str, reader: P.LineReader, hello: P.Hello
    ) -> None:
        self.server = server
        self.driver = server.driver
        self.conn = conn
        self.peer = peer
        self._lines = reader
        self._hello = hello
        self.starting = True  # counted in the server's starting sessions until it takes control or ends
        self.finished = threading.Event()
        self.closing = threading.Event()  # the session is ending (no new commands)
        self._closed = threading.Event()
        self._send_lock = threading.Lock()
        self._jobs: queue.Queue = queue.Queue()
        self._busy_id: str | None = None  # the move (or home) accepted and not yet answered
        self._busy_lock = threading.Lock()  # _busy_id and _stops_pending change together
        self._stops_pending = 0  # stops received during the running move, acknowledged at its end
        self._abort = threading.Event()
        self._ids = IdSet()
        self._controlling = False
        self._reader = threading.Thread(target=self._read_loop, name=f"link-reader-{self.peer}", daemon=True)
        self._worker = threading.Thread(target=self._work_loop, name=f"link-worker-{self.peer}", daemon=True)
        self._monitor = threading.Thread(target=self._monitor_loop, name=f"link-monitor-{self.peer}", daemon=True)
        self._heartbeat = Watchdog(self._on_heartbeat_lost, name=f"link-heartbeat-{self.peer}")
        self._move_dog = Watchdog(self._on_move_overrun, name=f"link-move-watchdog-{self.peer}")
        self._last_safety: str | None = None

    def start(self) -> None:
        self._reader.start()

    def abandon(self) -> None:
        """Undo a session whose reader never started: no longer starting, watchdogs ended, closed."""
        self.server.done_starting(self)
        self._heartbeat.close()
        self._move_dog.close()
        _close_quietly(self.conn, ("INTERNAL", "the server could not start a session"))
        self.finished.set()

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
        reader = self._lines
        try:
            self.conn.settimeout(self.server.watchdog_s)  # blocking from here on, each recv bounded
            if not self._begin():
                return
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
        self.server.done_starting(self)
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

    def _begin(self) -> bool:
        """Take control and welcome the client (its hello and token were checked by the front door)."""
        msg = self._hello
        if not self.server.take_control(self):
            log.info("%s: refused: another client controls the robot", self.peer)
            self.shutdown("busy", ("BUSY", "another client controls the robot; one at a time"))
            return False
        self._controlling = True
        try:
            self.driver.begin_run(msg.run, self.server.moves)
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
            with self._busy_lock:
                busy = self._busy_id
                if busy is not None:  # acknowledged by the worker once the driver has returned the move
                    self._stops_pending += 1
            self._stop_motion("stop requested")
            if busy is None:
                self.send(P.Stopped(id=None))  # nothing runs: at rest now
        elif isinstance(msg, (P.GuardedMoveMsg, P.HomeMsg, P.ResetMsg)):
            self._command(msg)
        elif isinstance(msg, P.ResultOf):
            self._result_of(msg)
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

    def _result_of(self, msg: P.ResultOf) -> None:
        """The stored result of ``msg.id``, or ``unknown``; nothing moves (``BUSY`` while a move runs)."""
        if self._busy_id is not None:
            return self._reject(msg.id, "BUSY", f"{self._busy_id} is still running")
        res = self.server.moves.result_of(self._hello.run, msg.id)
        log.info("%s: result_of %s: %s", self.peer, msg.id, "unknown" if res is None else res.outcome)
        self.send(P.Unknown(id=msg.id) if res is None else res)

    def _command(self, msg) -> None:
        caps = self.server.info.capabilities
        if msg.id in self._ids:
            return self._reject(msg.id, "DUPLICATE_ID", f"id {msg.id} was already used in this session")
        run = self._hello.run
        if run is not None and not isinstance(msg, P.ResetMsg) and self.server.moves.has_run(run, msg.id):
            return self._reject(
                msg.id, "DUPLICATE_ID", f"move {msg.id} of run {run} has already run (result_of gives its result)"
            )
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
            job = ("home", msg.id, None, msg)
        else:
            w = np.array([wp.p for wp in msg.waypoints], dtype=float)
            s = np.array([wp.speed for wp in msg.waypoints], dtype=float)
            lim, here = self.server.info.limits, self.driver.position()
            verdict = check_move(w, s, msg.guard.force_threshold, lim, self.server.info.probe_radius, here, msg.retract)
            if verdict is not None:
                return self._reject(msg.id, verdict.code, verdict.message)
            planned = motion_time(w, s, lim, msg.retract, here)
            job = ("move", msg.id, _Job(w, s, msg.guard.force_threshold, msg.retract, planned, here), msg)
        self._abort.clear()
        with self._busy_lock:
            self._busy_id = msg.id
            self._stops_pending = 0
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
            kind, mid, args, request = job
            self._move_dog.arm(self._overrun_s(None if args is None else args.planned))
            try:
                if kind == "home":
                    res = self.driver.home(self._abort)
                else:
                    kw = {"transit_speed": float(args.speeds[0])} if self.server._takes_transit else {}
                    res = self.driver.guarded_move(
                        args.waypoints, args.speeds[1:], args.force, args.retract, self._abort, **kw
                    )
                    self.server.stats.moves += 1
            except Exception as exc:  # noqa: BLE001 - a driver bug is a fault, and the robot stops
                log.exception("%s: driver failed during %s", self.peer, mid)
                self._stop_motion("driver error")
                res = MoveResult("faulted", np.full(3, 0.0), 0.0, 0.0, message=f"driver error: {exc}")
            finally:
                self._move_dog.disarm()
            self._answer(mid, res, kind, request, args)

    def _overrun_s(self, planned: float | None) -> float:
        """s of wall time after which the running move counts as overrun and is stopped:
        OVERRUN_FACTOR x its worst-case time (``planned`` s of motion; a home, which has none,
        counts as max_move_s) in the driver's wall time, + OVERRUN_MARGIN_S. A driver whose wall
        time is not tied to the motion (``wall_s`` None) gets max_move_s of wall time."""
        lim = self.server.info.limits
        motion = float(lim.max_move_s) if planned is None else float(planned)
        try:
            wall = self.driver.wall_s(motion)
        except Exception:  # noqa: BLE001 - a driver that cannot say gets the motion's own time
            log.exception("driver.wall_s failed")
            wall = motion
        if wall is None:
            wall = float(lim.max_move_s)
        return OVERRUN_FACTOR * float(wall) + OVERRUN_MARGIN_S

    def _impossible(self, msg: P.Result, job: "_Job") -> str | None:
        """Why the driver's ``msg`` for ``job`` cannot be true (``check_result``, the client's own
        check, against this server's limits), None when it is possible."""
        move = GuardedMove(job.waypoints, job.speeds[1:], label="link", retract=RETRACTS[job.retract])
        return check_result(
            msg,
            move,
            Probe(radius=self.server.info.probe_radius),
            self.server.wire_limits(),
            start=job.start,
            expected_s=job.planned,
            max_s=OVERRUN_FACTOR * job.planned + OVERRUN_MARGIN_S,  # what the move watchdog allows
        )

    def _answer(self, mid: str, res: MoveResult, kind: str, request: P.Message, job: "_Job | None") -> None:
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
            why = None if job is None or msg.outcome not in ("contact", "no_contact") else self._impossible(msg, job)
            if why is not None:
                raise ValueError(f"impossible for the move sent: {why}")
        except (ValidationError, ValueError, TypeError) as exc:
            self._stop_motion("driver returned an invalid result")
            text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            self.server.latch(f"the driver returned an invalid result for {mid}: {text}")
            pos = self.driver.position()
            pos = None if pos is None or not np.all(np.isfinite(pos)) else pos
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
        try:  # kept (and journaled) before it is sent: a result the client may see is on record
            self.server.moves.add(self._hello.run, mid, kind, request.model_dump(mode="json"), msg)
        except OSError as exc:  # a move off the record could run twice after a restart: nothing more moves
            log.error("%s: cannot journal the result of %s: %s", self.peer, mid, exc)
            self.server.latch(f"cannot journal the result of {mid}: {exc.strerror or exc}")
        with self._busy_lock:
            self._busy_id = None
            stops, self._stops_pending = self._stops_pending, 0
        for _ in range(stops):  # the driver has returned the move: the robot is at rest
            self.send(P.Stopped(id=mid))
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
