"""Helpers for the robot-link tests: real sockets on OS-chosen ports, fake servers, raw clients."""

from __future__ import annotations

import json
import socket
import threading

import numpy as np

from actsense.engine.wire import protocol as P
from actsense.engine.link.drivers.base import Driver, DriverInfo, DriverLimits, MoveResult


class RecordingDriver(Driver):
    """A stand-in robot: every move ends at its last waypoint at once; records calls."""

    def __init__(self, low=(0.0, 0.0, 0.0), high=(1.0, 1.0, 0.5), table_z=0.1, radius=0.01, max_move_s=1e6):
        self._info = DriverInfo(
            "recording stand-in",
            "recording",
            radius,
            DriverLimits(1.0, 50.0, max_move_s, np.array(low, float), np.array(high, float), table_z),
            capabilities=("guarded_move", "home", "reset"),
        )
        self.moves: list[np.ndarray] = []
        self.stops = 0
        self.state = "ok"

    @property
    def info(self):
        return self._info

    def guarded_move(self, waypoints, speeds, force_threshold, retract, abort):
        self.moves.append(np.asarray(waypoints))
        return MoveResult("no_contact", np.asarray(waypoints[-1], float), 0.0, 0.0)

    def home(self, abort):
        return MoveResult("no_contact", np.zeros(3), 0.0, 0.0)

    def stop(self):
        self.stops += 1

    def safety_state(self):
        return self.state

    def reset_protective_stop(self):
        self.state = "ok"


class RawClient:
    """A client speaking raw JSON lines (bypassing the engine)."""

    def __init__(self, address, timeout=5.0):
        self.sock = socket.create_connection(address, timeout=timeout)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.reader = P.LineReader(self.sock)

    def send(self, obj) -> None:
        line = obj if isinstance(obj, (bytes, str)) else json.dumps(obj)
        if isinstance(line, str):
            line = line.encode()
        self.sock.sendall(line.rstrip(b"\n") + b"\n")

    def recv(self) -> dict | None:
        line = self.reader.readline()
        return None if line is None else json.loads(line)

    def recv_type(self, *types) -> dict:
        while True:
            m = self.recv()
            if m is None or m["type"] in types:
                return m

    def hello(self, token=None) -> dict:
        self.send({"type": "hello", "v": 1, "client": "raw test", "session": "t", "token": token})
        return self.recv()

    def close(self) -> None:
        self.sock.close()


def welcome_for(task, **kw) -> P.Welcome:
    ws, r = task.workspace, task.probe.radius
    return P.Welcome(
        robot=P.Robot(model="fake", driver="fake"),
        capabilities=["guarded_move", "home", "simulated"],
        probe=P.ProbeInfo(radius=r),
        limits=P.Limits(
            max_speed=1.0,
            max_force=50.0,
            max_move_s=600.0,
            envelope=P.Envelope(low=tuple(ws.low - r), high=tuple(ws.high + r)),
            table_z=ws.table_z,
        ),
        heartbeat_s=0.1,
        watchdog_s=1.0,
        session="t",
        **kw,
    )


class FakeServer:
    """A scripted server on a real socket: handshakes (``welcome`` line), answers pings, and
    answers each guarded_move with ``on_move(msg) -> list of raw lines``. Records what it got."""

    def __init__(self, welcome_line: bytes, on_move):
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.sock.settimeout(5.0)
        self.address = self.sock.getsockname()[:2]
        self.welcome_line = welcome_line
        self.on_move = on_move
        self.received: list[dict] = []
        self.got_stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        try:
            conn, _ = self.sock.accept()
        except OSError:
            return
        conn.settimeout(5.0)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        reader = P.LineReader(conn)
        with conn:
            try:
                while True:
                    line = reader.readline()
                    if line is None:
                        return
                    msg = json.loads(line)
                    self.received.append(msg)
                    t = msg["type"]
                    out = []
                    if t == "hello":
                        out = [self.welcome_line]
                    elif t == "ping":
                        out = [P.encode(P.Pong(seq=msg["seq"]))]
                    elif t == "guarded_move":
                        out = self.on_move(msg)
                    elif t == "stop":
                        self.got_stop.set()
                        out = [P.encode(P.Stopped())]
                    elif t == "bye":
                        return
                    for o in out:
                        conn.sendall(o)
            except OSError:
                return

    def close(self):
        self.sock.close()
        self.thread.join(timeout=10)


def make_remote_run(task, seed, address, *, timeouts=None, token_file=None, **plan):
    """A run of ``task`` against the server at ``address`` ("HOST:PORT"), composed as `actsense run
    --backend tcp://...` composes it; ``plan`` holds further RunPlan fields (``make_run``'s)."""
    from actsense.engine.backends.table import BackendChoice
    from actsense.engine.run.compose import make_run

    choice = BackendChoice("tcp", address, token_file=token_file, timeouts=timeouts)
    return make_run(task, seed, backend_factory=choice, **plan)
