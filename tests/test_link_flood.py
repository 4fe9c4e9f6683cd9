"""The server's front door under hostile connections, on 127.0.0.1 only: accept errors (EMFILE in a
subprocess at a file limit of 64), the hello deadline against trickling bytes, the pending cap,
garbage lines next to a controlling session, and threads and file descriptors back at their idle
values afterwards. Each test opens a bounded number of connections and ends within seconds."""

from __future__ import annotations

import errno
import json
import os
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from actsense.engine.link.server import ProbeServer
from conftest import ROOT
from linkutil import RawClient, RecordingDriver

pytestmark = pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="counts threads and fds in /proc")

TESTS = Path(__file__).resolve().parent
GARBAGE = b"%%% not a message %%%\n"
MOVE = {
    "type": "guarded_move",
    "v": 1,
    "guard": {"force_threshold": 5},
    "waypoints": [{"p": [0.5, 0.5, 0.3], "speed": 0.5}, {"p": [0.5, 0.5, 0.2], "speed": 0.5}],
}


def wait_until(predicate, timeout: float, step: float = 0.02) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(step)
    return predicate()


def counts(pid: int | str = "self") -> tuple[int, int]:
    """(threads, open fds) of process ``pid`` from /proc."""
    status = Path(f"/proc/{pid}/status").read_text()
    threads = int(re.search(r"^Threads:\s+(\d+)", status, re.M).group(1))
    return threads, len(os.listdir(f"/proc/{pid}/fd"))


def settled(read, timeout: float = 5.0) -> tuple[int, int]:
    """read() once two readings 0.2 s apart agree (threads that are starting or ending settle)."""
    last, deadline = read(), time.monotonic() + timeout
    while time.monotonic() < deadline:
        time.sleep(0.2)
        now = read()
        if now == last:
            return now
        last = now
    return last


def own_counts() -> tuple[int, int]:
    """(Python threads, open fds) of this process."""
    return threading.active_count(), len(os.listdir("/proc/self/fd"))


def connect(address) -> socket.socket:
    return socket.create_connection(address, timeout=5.0)


def read_reply(sock: socket.socket) -> tuple[dict | None, bool]:
    """(the first line as JSON or None, whether the server then closed the connection)."""
    buf = b""
    try:
        while b"\n" not in buf:
            chunk = sock.recv(4096)
            if not chunk:
                return None, True
            buf += chunk
        first = json.loads(buf.split(b"\n", 1)[0])
        while sock.recv(4096):
            pass
        return first, True
    except ConnectionResetError:
        return (json.loads(buf.split(b"\n", 1)[0]) if b"\n" in buf else None), True
    except TimeoutError:
        return None, False


def good_session(address, moves: int = 3) -> None:
    """hello -> welcome, ``moves`` moves answered, ping -> pong, bye."""
    c = RawClient(address, timeout=10.0)
    try:
        assert c.hello()["type"] == "welcome"
        for i in range(moves):
            c.send({**MOVE, "id": f"m{i}"})
            assert c.recv_type("accepted")["id"] == f"m{i}"
            assert c.recv_type("result")["outcome"] == "no_contact"
        c.send({"type": "ping", "v": 1, "seq": 7})
        assert c.recv_type("pong")["seq"] == 7
        c.send({"type": "bye", "v": 1})
        assert c.recv_type() is None  # the server closes after bye
    finally:
        c.close()


# ---------------------------------------------------------------- accept errors

SERVER_AT_64_FDS = r"""
import logging, resource, sys
resource.setrlimit(resource.RLIMIT_NOFILE, (64, 64))
sys.path.insert(0, sys.argv[1])
from linkutil import RecordingDriver
from actsense.engine.link.server import ProbeServer
logging.basicConfig(level=logging.WARNING, stream=sys.stderr, format="%(levelname)s %(message)s")
server = ProbeServer(RecordingDriver(), max_pending=1000, hello_s=60.0).start()  # no cap, no deadline in play
print(server.address[1], flush=True)
sys.stdin.read()  # serve until the test closes stdin
server.close()
print("closed", flush=True)
"""


def test_the_accept_loop_survives_emfile_and_a_good_client_gets_in_afterwards():
    proc = subprocess.Popen(
        [sys.executable, "-c", SERVER_AT_64_FDS, str(TESTS)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    errors: list[str] = []
    emfile = threading.Event()

    def collect():
        for line in proc.stderr:
            errors.append(line)
            if "Too many open files" in line:
                emfile.set()

    collector = threading.Thread(target=collect, daemon=True)
    collector.start()
    socks: list[socket.socket] = []
    try:
        address = ("127.0.0.1", int(proc.stdout.readline()))
        idle = settled(lambda: counts(proc.pid))
        socks = [connect(address) for _ in range(100)]  # more than the 64 fds the server may hold
        assert emfile.wait(10.0), "the server never hit EMFILE:\n" + "".join(errors)
        during = counts(proc.pid)
        assert during[0] == idle[0] and during[1] <= 64  # no thread per connection
        for s in socks:
            s.close()
        socks = []
        good_session(address)  # the front door still accepts, after the back-off
        assert wait_until(lambda: counts(proc.pid) == idle, 10.0), (counts(proc.pid), idle)
        proc.stdin.close()
        assert proc.stdout.readline().strip() == "closed"
        assert proc.wait(timeout=10) == 0
    finally:
        for s in socks:
            s.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        collector.join(timeout=5)
        proc.stdout.close()
        proc.stderr.close()
    assert any("accept failed" in line and "not accepting for" in line for line in errors), errors


class _FlakyListener:
    """The server's listening socket, whose accept() first raises the given errors."""

    def __init__(self, sock: socket.socket, errors: list[BaseException]) -> None:
        self._sock = sock
        self._errors = list(errors)

    def accept(self):
        if self._errors:
            raise self._errors.pop(0)
        return self._sock.accept()

    def __getattr__(self, name):
        return getattr(self._sock, name)


def test_the_accept_loop_survives_every_kind_of_accept_error():
    errors = [
        OSError(errno.ECONNABORTED, "Software caused connection abort"),
        OSError(errno.EMFILE, "Too many open files"),
        OSError(errno.ENFILE, "Too many open files in system"),
        OSError(errno.ENOBUFS, "No buffer space available"),
        RuntimeError("an error accept() is not documented to raise"),
    ]
    server = ProbeServer(RecordingDriver())
    server._sock = _FlakyListener(server._sock, errors)
    with server.start():
        good_session(server.address)
        assert server.stats.accept_errors == len(errors)


# ---------------------------------------------------------------- the hello deadline


def test_a_trickling_client_is_dropped_at_the_hello_deadline_and_costs_no_thread():
    hello_s = 1.0
    with ProbeServer(RecordingDriver(), hello_s=hello_s).start() as server:
        idle_threads = threading.active_count()
        socks, opened, dropped, replies = [], [], {}, {}
        for _ in range(30):
            s = connect(server.address)
            s.sendall(b'{"type": "hello", ')
            s.setblocking(False)
            socks.append(s)
            opened.append(time.monotonic())
        busiest = threading.active_count()
        t_end = time.monotonic() + 4 * hello_s
        while len(dropped) < len(socks) and time.monotonic() < t_end:  # one byte per client every 0.1 s
            for i, s in enumerate(socks):
                if i not in dropped:
                    _trickle(s, i, dropped, replies)
            busiest = max(busiest, threading.active_count())
            time.sleep(0.1)
        for s in socks:
            s.close()
        assert len(dropped) == len(socks), f"{len(socks) - len(dropped)} trickling clients never dropped"
        after = [dropped[i] - opened[i] for i in range(len(socks))]
        assert min(after) >= hello_s - 0.05 and max(after) <= hello_s + 1.0, after
        assert all(r is not None and r["code"] == "NOT_READY" for r in replies.values()), replies
        assert busiest == idle_threads  # pending connections never get a thread
        assert server.stats.hello_timeouts == len(socks)
        good_session(server.address)


def _trickle(s: socket.socket, i: int, dropped: dict, replies: dict) -> None:
    try:
        data = s.recv(4096)
    except BlockingIOError:
        data = None
    except ConnectionResetError:
        data = b""
    if data is not None:  # the server spoke or closed: dropped
        dropped[i] = time.monotonic()
        replies[i] = json.loads(data.split(b"\n", 1)[0]) if b"\n" in data else None
        return
    try:
        s.send(b" ")
    except OSError:
        dropped[i] = time.monotonic()
        replies[i] = None


# ---------------------------------------------------------------- the pending cap


def test_at_the_pending_cap_the_oldest_are_refused_and_a_good_client_gets_in():
    cap = 8
    with ProbeServer(RecordingDriver(), max_pending=cap, hello_s=30.0).start() as server:
        older = [connect(server.address) for _ in range(cap)]
        assert wait_until(lambda: server.pending == cap, 5.0)
        newer = [connect(server.address) for _ in range(cap)]  # each takes the place of an older one
        try:
            for s in older:
                reply, closed = read_reply(s)
                assert closed and reply is not None and reply["code"] == "BUSY", reply
                assert "too many connections waiting for their hello" in reply["message"]
            assert wait_until(lambda: server.pending == cap, 5.0)
            good_session(server.address)  # takes the oldest newer one's place, then its hello passes
            assert server.pending == cap - 1 and server.stats.pending_dropped == cap + 1
        finally:
            for s in older + newer:
                s.close()
        assert wait_until(lambda: server.pending == 0, 5.0)


# ---------------------------------------------------------------- garbage next to a session


def test_garbage_lines_do_not_stall_the_controlling_session():
    with ProbeServer(RecordingDriver(), heartbeat_s=0.5, watchdog_s=2.0).start() as server:
        c = RawClient(server.address, timeout=10.0)
        try:
            assert c.hello()["type"] == "welcome"
            replies: list[dict | None] = []
            flood = [threading.Thread(target=_garbage, args=(server.address, 50, replies)) for _ in range(4)]
            for t in flood:
                t.start()
            rounds, slowest = 0, 0.0
            while any(t.is_alive() for t in flood) or rounds < 20:
                t0 = time.monotonic()
                c.send({**MOVE, "id": f"m{rounds}"})
                assert c.recv_type("accepted", "rejected")["type"] == "accepted"
                assert c.recv_type("result")["id"] == f"m{rounds}"
                c.send({"type": "ping", "v": 1, "seq": rounds})
                assert c.recv_type("pong")["seq"] == rounds
                slowest = max(slowest, time.monotonic() - t0)
                rounds += 1
            for t in flood:
                t.join()
            c.send({"type": "bye", "v": 1})
        finally:
            c.close()
    assert len(replies) == 200 and all(r is not None and r["code"] == "BAD_MESSAGE" for r in replies)
    assert server.stats.watchdog_stops == 0 and server.stats.refused == 200
    assert slowest < server.watchdog_s, f"a round trip of the session took {slowest:.3f} s"


def test_hellos_while_a_session_controls_are_busy_without_a_thread():
    with ProbeServer(RecordingDriver()).start() as server:
        c = RawClient(server.address)
        try:
            assert c.hello()["type"] == "welcome"
            busy = settled(lambda: threading.active_count())
            others = [RawClient(server.address) for _ in range(100)]
            peak = busy
            for o in others:
                o.send({"type": "hello", "v": 1, "client": "second", "session": "s"})
                peak = max(peak, threading.active_count())
            replies = [read_reply(o.sock)[0] for o in others]
            for o in others:
                o.close()
            assert all(r is not None and r["code"] == "BUSY" for r in replies), replies
            assert peak == busy  # refused by the front door: no session, no thread
            c.send({"type": "ping", "v": 1, "seq": 1})
            assert c.recv_type("pong")["seq"] == 1  # the controlling session is undisturbed
        finally:
            c.close()
    assert server.stats.sessions == 1


def _garbage(address, n: int, replies: list) -> None:
    """n connections, each 10 garbage lines at once; the server's reply to each."""
    for _ in range(n):
        with connect(address) as s:
            try:
                s.sendall(GARBAGE * 10)
            except OSError:
                pass
            replies.append(read_reply(s)[0])


def test_lines_sent_with_the_hello_reach_the_session():
    """The front door reads the hello; what came in the same packet is the session's."""
    with ProbeServer(RecordingDriver()).start() as server:
        c = RawClient(server.address)
        try:
            hello = {"type": "hello", "v": 1, "client": "raw test", "session": "t"}
            c.send(json.dumps(hello) + "\n" + json.dumps({"type": "ping", "v": 1, "seq": 3}))
            assert c.recv()["type"] == "welcome"
            assert c.recv_type("pong")["seq"] == 3
        finally:
            c.close()


# ---------------------------------------------------------------- back to idle


def test_threads_and_fds_return_to_their_idle_values_after_the_load():
    with ProbeServer(RecordingDriver(), max_pending=16, hello_s=1.0).start() as server:
        good_session(server.address)  # the front door is up (its selector open)
        idle = settled(own_counts)  # and the session's threads have ended
        idlers = [connect(server.address) for _ in range(40)]  # 24 of them dropped at the cap
        tricklers = [connect(server.address) for _ in range(10)]
        for s in tricklers:
            s.sendall(b"{")
        replies: list[dict | None] = []
        _garbage(server.address, 20, replies)
        during = own_counts()
        good_session(server.address)
        for s in idlers + tricklers:
            s.close()
        assert during[0] == idle[0] and server.pending <= 16
        assert len(replies) == 20 and server.stats.pending_dropped >= 24
        assert wait_until(lambda: server.pending == 0 and own_counts() == idle, 10.0), (own_counts(), idle)
