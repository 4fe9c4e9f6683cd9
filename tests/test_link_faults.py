"""Faults over real sockets: each ends with the robot side stopped, the run `failed` with a clear
reason, and a complete run log (start ... fault, arc to failed, end)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time

import pytest

from actsense.engine.backends.remote import RemoteTimeouts
from actsense.engine.wire import protocol as P
from actsense.engine.link.drivers.sim import SimDriver
from actsense.engine.link.server import ProbeServer
from actsense.engine.build.loader import load_task
from actsense.engine.runlog.jsonl import read_records
from linkutil import make_remote_run
from conftest import ROOT, TASKS
from linkutil import FakeServer, RawClient, welcome_for

TASK_FILE = TASKS / "table2" / "v_block.yaml"
FAST = ["subtasks.S.particles=2000"]
QUICK = RemoteTimeouts(connect=2.0, handshake=2.0, ack=1.0, move_slack=0.0, move_margin=0.5)


@pytest.fixture(scope="module")
def task():
    return load_task(TASK_FILE, FAST)[0]


def _run(task, address, tmp_path, **kw):
    log = tmp_path / "run.jsonl"
    run = make_remote_run(task, 1, f"{address[0]}:{address[1]}", log_path=log, timeouts=kw.pop("timeouts", QUICK), **kw)
    try:
        result = run.run()
    finally:
        if run.log is not None:
            run.log.close()
    return result, read_records(log)


def _assert_failed(result, records, *words):
    assert not result.localized and result.final_state == "failed"
    for w in words:
        assert w in result.reason, (w, result.reason)
    types = [r.type for r in records]
    assert types[0] == "start" and types[-1] == "end"
    assert records[-1].final_state == "failed" and records[-1].reason == result.reason
    assert any(r.type == "arc" and r.to == "failed" for r in records)


def _fake(task, on_move, welcome=None):
    return FakeServer(welcome if welcome is not None else P.encode(welcome_for(task)), on_move)


def test_server_never_answers_the_move_deadline(task, tmp_path):
    fake = _fake(task, lambda m: [P.encode(P.Accepted(id=m["id"]))])
    try:
        t0 = time.monotonic()
        result, records = _run(task, fake.address, tmp_path)
        assert time.monotonic() - t0 < 30
    finally:
        fake.close()
    _assert_failed(result, records, "no result for move", "deadline")
    assert fake.got_stop.is_set()  # the robot was told to stop
    assert [r for r in records if r.type == "fault"]


def test_server_never_acknowledges(task, tmp_path):
    fake = _fake(task, lambda m: [])
    try:
        result, records = _run(task, fake.address, tmp_path)
    finally:
        fake.close()
    _assert_failed(result, records, "no answer to move")
    assert fake.got_stop.is_set()


def test_garbage_line(task, tmp_path):
    fake = _fake(task, lambda m: [P.encode(P.Accepted(id=m["id"])), b"%%% this is not json %%%\n"])
    try:
        result, records = _run(task, fake.address, tmp_path)
    finally:
        fake.close()
    _assert_failed(result, records, "garbage")
    assert fake.got_stop.is_set()


def test_nan_in_a_result(task, tmp_path):
    def on_move(m):
        p = m["waypoints"][-1]["p"]
        line = (
            f'{{"type":"result","v":1,"id":"{m["id"]}","outcome":"no_contact","stop_position":[{p[0]},NaN,{p[2]}],'
            f'"travelled":0.01,"duration_s":1.0}}\n'
        ).encode()
        return [P.encode(P.Accepted(id=m["id"])), line]

    fake = _fake(task, on_move)
    try:
        result, records = _run(task, fake.address, tmp_path)
    finally:
        fake.close()
    _assert_failed(result, records, "garbage", "finite number")
    assert fake.got_stop.is_set()


def test_wrong_protocol_version_from_the_server(task, tmp_path):
    line = P.encode(welcome_for(task)).replace(b'"v":1', b'"v":2', 1)
    fake = _fake(task, lambda m: [], welcome=line)
    try:
        result, records = _run(task, fake.address, tmp_path)
    finally:
        fake.close()
    _assert_failed(result, records, "VERSION_MISMATCH")
    assert not [m for m in fake.received if m["type"] == "guarded_move"]  # nothing was ever sent to move


def test_wrong_protocol_version_from_a_client_is_refused():
    driver = SimDriver(load_task(TASK_FILE, FAST)[0], seed=1)
    with ProbeServer(driver).start() as server:
        c = RawClient(server.address)
        try:
            c.send({"type": "hello", "v": 2, "client": "future", "session": "s"})
            err = c.recv()
            assert err["type"] == "error" and err["code"] == "VERSION_MISMATCH"
            assert c.recv() is None  # closed
        finally:
            c.close()
    assert driver.moves == 0


def test_wrong_token(task, tmp_path):
    driver = SimDriver(task, seed=1)
    token_file = tmp_path / "token"
    token_file.write_text("the-wrong-secret-0123456789")
    with ProbeServer(driver, token="the-right-secret-0123456789").start() as server:
        result, records = _run(task, server.address, tmp_path, token_file=str(token_file))
    _assert_failed(result, records, "BAD_TOKEN")
    assert driver.moves == 0


def test_non_loopback_without_token_is_refused(task):
    from actsense.primitives.errors import ActsenseError

    with pytest.raises(ActsenseError, match="token"):
        ProbeServer(SimDriver(task, seed=1), host="0.0.0.0")


def test_second_client_busy_and_the_first_unaffected(task, tmp_path):
    driver = SimDriver(task, seed=1)
    with ProbeServer(driver).start() as server:
        first = RawClient(server.address)
        try:
            assert first.hello()["type"] == "welcome"
            result, records = _run(task, server.address, tmp_path)
            _assert_failed(result, records, "BUSY")
            assert driver.stops == 0  # the refused client stopped nothing
            first.send({"type": "ping", "v": 1, "seq": 1})
            assert first.recv_type("pong")["seq"] == 1
        finally:
            first.close()


def _serve_subprocess(extra):
    cmd = [
        sys.executable,
        "-m",
        "actsense.engine.cli.main",
        "serve",
        "--driver",
        "sim",
        "--task",
        str(TASK_FILE),
        "--listen",
        "127.0.0.1:0",
        "-v",
        *extra,
    ]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, cwd=ROOT)
    lines = []
    for line in proc.stderr:
        lines.append(line)
        if "connect with --backend tcp://" in line:
            addr = line.rsplit("tcp://", 1)[1].strip()
            host, port = addr.rsplit(":", 1)
            return proc, (host, int(port)), lines
    proc.kill()
    proc.wait()
    raise AssertionError("".join(lines))


def test_server_killed_mid_move(task, tmp_path):
    proc, address, _ = _serve_subprocess(["--seed", "1", "--realtime", "1"])
    try:

        def killer():
            for line in proc.stderr:
                if "accepted m2" in line:  # the second move is under way
                    time.sleep(0.3)
                    proc.send_signal(signal.SIGKILL)
                    return

        k = threading.Thread(target=killer, daemon=True)
        k.start()
        result, records = _run(task, address, tmp_path, timeouts=RemoteTimeouts(move_margin=2.0))
        k.join(timeout=10)
    finally:
        proc.kill()
        proc.wait()
        proc.stderr.close()
    _assert_failed(result, records, "connection lost")
    assert [r.type for r in records].count("action") == 1  # the first move's evidence is logged


CLIENT = r"""
import json, socket, sys, time
s = socket.create_connection(("127.0.0.1", int(sys.argv[1])), timeout=5)
s.sendall(json.dumps({"type": "hello", "v": 1, "client": "doomed", "session": "s"}).encode() + b"\n")
f = s.makefile("rb")
while json.loads(f.readline())["type"] != "state":
    pass
move = {"type": "guarded_move", "v": 1, "id": "m1", "guard": {"force_threshold": 5},
        "waypoints": [{"p": [0.2, 0.3, 0.2], "speed": 0.25}, {"p": [0.8, 0.3, 0.2], "speed": 0.05}]}
s.sendall(json.dumps(move).encode() + b"\n")
assert json.loads(f.readline())["type"] == "accepted"
print("moving", flush=True)
while True:  # heartbeats, until killed
    s.sendall(b'{"type":"ping","v":1,"seq":0}\n')
    time.sleep(0.1)
"""


class _StopClock(SimDriver):
    def stop(self):
        self.stopped_at = getattr(self, "stopped_at", None) or time.monotonic()
        super().stop()


@pytest.mark.parametrize("how", ["killed", "silent"])
def test_client_killed_or_silent_mid_move_server_stops_within_watchdog(task, how):
    driver = _StopClock(task, seed=1, realtime=1.0)  # the move takes ~15 s of wall time
    watchdog_s = 0.6
    with ProbeServer(driver, heartbeat_s=0.2, watchdog_s=watchdog_s).start() as server:
        proc = subprocess.Popen(
            [sys.executable, "-c", CLIENT, str(server.address[1])], stdout=subprocess.PIPE, text=True
        )
        try:
            assert proc.stdout.readline().strip() == "moving"
            time.sleep(0.3)
            t_kill = time.monotonic()
            proc.send_signal(signal.SIGKILL if how == "killed" else signal.SIGSTOP)
            deadline = time.monotonic() + 5
            while getattr(driver, "stopped_at", None) is None and time.monotonic() < deadline:
                time.sleep(0.02)
            assert driver.stopped_at is not None, "the server never stopped the motion"
            assert driver.stopped_at - t_kill <= watchdog_s + 0.5
            if how == "silent":  # the socket stayed open: only the watchdog could have stopped it
                assert server.stats.watchdog_stops == 1
        finally:
            proc.kill()
            proc.wait()
            proc.stdout.close()


def test_stop_mid_move_is_idempotent_and_protective_stop_latches(task):
    driver = SimDriver(task, seed=1, realtime=1.0)
    with ProbeServer(driver, heartbeat_s=0.2, watchdog_s=5.0).start() as server:
        c = RawClient(server.address)
        try:
            c.hello()
            move = {
                "type": "guarded_move",
                "v": 1,
                "guard": {"force_threshold": 5},
                "waypoints": [{"p": [0.2, 0.3, 0.2], "speed": 0.25}, {"p": [0.8, 0.3, 0.2], "speed": 0.05}],
            }
            c.send({**move, "id": "m1"})
            assert c.recv_type("accepted")["id"] == "m1"
            c.send({"type": "stop", "v": 1})
            c.send({"type": "stop", "v": 1})
            res = c.recv_type("result")
            assert res["outcome"] == "aborted" and res["id"] == "m1"
            c.send({**move, "id": "m1"})
            assert c.recv_type("rejected")["code"] == "DUPLICATE_ID"
            server.latch("test: the robot faulted")
            c.send({**move, "id": "m2"})
            assert c.recv_type("rejected")["code"] == "PROTECTIVE_STOP"
            c.send({"type": "reset", "v": 1, "id": "r1"})
            assert c.recv_type("accepted")["id"] == "r1"
            c.send({"type": "home", "v": 1, "id": "h1"})
            assert c.recv_type("accepted", "rejected")["type"] == "accepted"
        finally:
            c.close()


@pytest.mark.parametrize(
    "answer, words",
    [
        ("protective_stop", ("protective stop",)),
        ("faulted", ("ended faulted", "joint limit")),
        ("rejected", ("rejected", "SPEED_LIMIT")),
    ],
)
def test_protective_stop_faulted_or_rejected_move_fails_the_run(task, tmp_path, answer, words):
    def on_move(m):
        if answer == "rejected":
            return [P.encode(P.Rejected(id=m["id"], code="SPEED_LIMIT", message="too fast"))]
        if answer == "protective_stop":
            return [P.encode(P.Accepted(id=m["id"])), P.encode(P.State(safety="protective_stop"))]
        p = tuple(m["waypoints"][0]["p"])
        return [
            P.encode(P.Accepted(id=m["id"])),
            P.encode(
                P.Result(
                    id=m["id"], outcome="faulted", stop_position=p, travelled=0.0, duration_s=0.1, message="joint limit"
                )
            ),
        ]

    fake = _fake(task, on_move)
    try:
        result, records = _run(task, fake.address, tmp_path)
    finally:
        fake.close()
    _assert_failed(result, records, *words)
    assert len([m for m in fake.received if m["type"] == "guarded_move"]) == 1  # never re-sent
    if answer != "rejected":
        assert fake.got_stop.is_set()


def test_workspace_outside_the_envelope_is_refused_naming_the_dof(task, tmp_path):
    from linkutil import RecordingDriver

    r = task.probe.radius
    driver = RecordingDriver(low=(0.0, -0.5, -r), high=(0.7, 0.5, 0.5), table_z=0.0, radius=r)
    with ProbeServer(driver).start() as server:
        result, records = _run(task, server.address, tmp_path)
    _assert_failed(result, records, "not inside the robot's envelope", "x high 0.9000 m", "0.6950")
    assert driver.moves == []


def test_probe_radius_mismatch_is_refused(task, tmp_path):
    from linkutil import RecordingDriver

    driver = RecordingDriver(low=(-1, -1, -1), high=(2, 2, 2), table_z=0.0, radius=0.006)
    with ProbeServer(driver).start() as server:
        result, records = _run(task, server.address, tmp_path)
    _assert_failed(result, records, "probe radius is 6.000 mm", "5.000 mm")


def test_robot_signals_reach_the_backend(task):
    from actsense.engine.backends.remote import RemoteBackend
    from linkutil import RecordingDriver

    class Pendant(RecordingDriver):
        raised = False

        def signals(self):
            if self.moves and not self.raised:
                self.raised = True
                return ["operator_done"]
            return []

    r = task.probe.radius
    driver = Pendant(low=(0, -1, -r), high=(1, 1, 1), table_z=0.0, radius=r)
    with ProbeServer(driver).start() as server:
        be = RemoteBackend(f"{server.address[0]}:{server.address[1]}", task.probe, task.workspace)
        try:
            from actsense.primitives.actions import GuardedMove
            import numpy as np

            be.execute(GuardedMove(np.array([[0.5, 0.0, 0.2], [0.5, 0.1, 0.2]]), np.array([0.05])))
            deadline = time.monotonic() + 3
            got = set()
            while not got and time.monotonic() < deadline:
                got = be.signals()
                time.sleep(0.05)
            assert got == {"operator_done"} and be.signals() == set()
        finally:
            be.close()


def test_link_status_and_reset_commands(task, capsys):
    from actsense.engine.cli.main import main

    driver = SimDriver(task, seed=1)
    with ProbeServer(driver).start() as server:
        addr = f"tcp://{server.address[0]}:{server.address[1]}"
        assert main(["link", "status", addr]) == 0
        out = capsys.readouterr().out
        assert "actsense simulator" in out and "safety    ok" in out
        server.latch("test")
        assert main(["link", "status", addr]) == 1
        assert "protective_stop" in capsys.readouterr().out
        assert main(["link", "reset", addr]) == 0
        assert "reset     done; safety ok" in capsys.readouterr().out


def test_driver_fault_or_nan_latches_until_reset():
    import numpy as np

    from actsense.engine.link.drivers.base import MoveResult
    from linkutil import RecordingDriver

    class Faulty(RecordingDriver):
        def guarded_move(self, waypoints, speeds, force_threshold, retract, abort):
            self.moves.append(waypoints)
            if len(self.moves) == 1:
                return MoveResult("faulted", np.asarray(waypoints[0]), 0.0, 0.1, message="joint limit")
            return MoveResult("no_contact", np.array([np.nan, 0.0, 0.0]), 0.0, 0.1)

    driver = Faulty()
    move = {
        "type": "guarded_move",
        "v": 1,
        "guard": {"force_threshold": 5},
        "waypoints": [{"p": [0.5, 0.5, 0.3], "speed": 0.5}, {"p": [0.5, 0.5, 0.2], "speed": 0.5}],
    }
    with ProbeServer(driver).start() as server:
        c = RawClient(server.address)
        try:
            c.hello()
            for i, expect in ((1, "joint limit"), (3, "invalid result")):
                c.send({**move, "id": f"m{i}"})
                res = c.recv_type("result")
                assert res["outcome"] == "faulted" and expect in res["message"]
                assert c.recv_type("state")["safety"] == "protective_stop"
                c.send({**move, "id": f"m{i + 1}"})
                assert c.recv_type("rejected")["code"] == "PROTECTIVE_STOP"
                c.send({"type": "reset", "v": 1, "id": f"r{i}"})
                assert c.recv_type("accepted")["id"] == f"r{i}"
                assert c.recv_type("state")["safety"] == "ok"
        finally:
            c.close()


def test_a_real_robot_runs_on_wall_time_and_reports_no_ground_truth(task, tmp_path):
    from actsense.engine.run.clock import WallClock
    from linkutil import RecordingDriver

    r = task.probe.radius
    driver = RecordingDriver(low=(0, -1, -r), high=(1, 1, 1), table_z=0.0, radius=r)
    with ProbeServer(driver).start() as server:
        run = make_remote_run(task, 1, f"{server.address[0]}:{server.address[1]}", log_path=tmp_path / "r.jsonl")
        try:
            assert isinstance(run.clock, WallClock) and run.true_pose is None
            run.step()
            assert len(driver.moves) == 1 and run.actions == 1
        finally:
            run.backend.close()
            run.log.close()


def test_task_speed_above_the_robot_limit_is_refused(task, tmp_path):
    from linkutil import RecordingDriver

    r = task.probe.radius
    driver = RecordingDriver(low=(0, -1, -r), high=(1, 1, 1), table_z=0.0, radius=r)
    object.__setattr__(driver.info.limits, "max_speed", 0.1)
    with ProbeServer(driver).start() as server:
        result, records = _run(task, server.address, tmp_path)
    _assert_failed(result, records, "probe.transit_speed 0.25 m/s is above the robot's max_speed 0.1 m/s")


def test_backend_remote_in_the_task_file_with_a_token_file(tmp_path, capsys):
    """`backend: {remote: {address, token_file}}` in YAML: `actsense run` connects without --backend."""
    import yaml

    from actsense.engine.cli.main import main

    spec = yaml.safe_load(TASK_FILE.read_text())
    spec["object"]["mesh"] = str((TASK_FILE.parent / spec["object"]["mesh"]).resolve())
    spec["subtasks"]["S"]["particles"] = 2000
    secret = "a-shared-secret-for-the-test-0001"
    (tmp_path / "robot.token").write_text(secret + "\n")
    task = load_task(TASK_FILE, FAST)[0]
    driver = SimDriver(task, seed=2)
    with ProbeServer(driver, token=secret).start() as server:
        spec["backend"] = {
            "remote": {
                "address": f"127.0.0.1:{server.address[1]}",
                "token_file": "robot.token",
                "force_threshold": 4.0,
                "timeouts": {"ack": 1.5},
            }
        }
        path = tmp_path / "robot_task.yaml"
        path.write_text(yaml.safe_dump(spec))
        code = main(["run", str(path), "--seed", "2", "--quiet", "--json", "--log", str(tmp_path / "r.jsonl")])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["localized"] and driver.moves == out["actions"] > 0
    assert out["true_pose"] is not None  # the sim driver's ground truth came through the welcome
