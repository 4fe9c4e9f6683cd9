"""The robot link does what its protocol says: range checks answered `rejected`, strict types,
empty lines, reconnect after bye, `stopped` at rest, a move's time counted whole (retract and
overhead included) and watched against its own time, the client's heartbeat floor."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest

from actsense.primitives.actions import GuardedMove, Probe
from actsense.primitives.transforms import pose_matrices

from actsense.engine.backends.remote import RemoteBackend
from actsense.engine.build.loader import load_task
from actsense.engine.errors import BackendError
from actsense.engine.link.drivers.backend_driver import position_at
from actsense.engine.link.drivers.base import DriverLimits, MoveResult
from actsense.engine.link.drivers.sim import SimDriver
from actsense.engine.link.safety import check_move, motion_time
from actsense.engine.link.server import ProbeServer
from actsense.engine.wire import protocol as P
from actsense.engine.wire.protocol_doc import protocol_markdown
from conftest import TASKS
from linkutil import FakeServer, RawClient, RecordingDriver

A, B = [0.5, 0.5, 0.3], [0.5, 0.5, 0.2]  # inside RecordingDriver's allowed box


def _move(mid="m1", waypoints=None, speed=0.5, force=5.0, **extra):
    pts = waypoints if waypoints is not None else [A, B]
    return {
        "type": "guarded_move",
        "v": 1,
        "id": mid,
        "waypoints": [{"p": p, "speed": speed} for p in pts],
        "guard": {"force_threshold": force},
        **extra,
    }


def _session(server) -> RawClient:
    c = RawClient(server.address)
    assert c.hello()["type"] == "welcome"
    assert c.recv()["type"] == "state"
    return c


def _still_open(c: RawClient, seq=7) -> None:
    c.send({"type": "ping", "v": 1, "seq": seq})
    assert c.recv_type("pong", "error") == {"v": 1, "type": "pong", "seq": seq}


# ---------------------------------------------------------------- ranges are rejected, not errors


@pytest.mark.parametrize(
    "move, code",
    [
        (_move(speed=0.0), "SPEED_LIMIT"),
        (_move(speed=-0.1), "SPEED_LIMIT"),
        (_move(force=0.0), "FORCE_LIMIT"),
        (_move(force=-5.0), "FORCE_LIMIT"),
        (_move(waypoints=[A]), "BAD_MOVE"),
        (_move(waypoints=[]), "BAD_MOVE"),
        (_move(waypoints=[A, B] * ((P.MAX_WAYPOINTS + 2) // 2)), "BAD_MOVE"),
    ],
)
def test_out_of_range_values_are_rejected_with_their_code_and_the_connection_stays(move, code):
    driver = RecordingDriver()
    with ProbeServer(driver, heartbeat_s=0.5, watchdog_s=5.0).start() as server:
        c = _session(server)
        try:
            c.send(move)
            ans = c.recv_type("rejected", "accepted", "error")
            assert ans["type"] == "rejected" and ans["code"] == code, ans
            _still_open(c)
            c.send(_move(mid="m2"))  # and the next move runs
            assert c.recv_type("accepted", "rejected", "error")["type"] == "accepted"
        finally:
            c.close()
    assert driver.moves and len(driver.moves) == 1


@pytest.mark.parametrize(
    "field, value",
    [("speed", "0.05"), ("speed", True), ("force", True), ("force", "5"), ("p", ["0.5", 0.5, 0.3])],
)
def test_wrong_types_are_bad_messages_never_coerced(field, value):
    move = _move()
    if field == "speed":
        move["waypoints"][0]["speed"] = value
    elif field == "force":
        move["guard"]["force_threshold"] = value
    else:
        move["waypoints"][0]["p"] = value
    driver = RecordingDriver()
    with ProbeServer(driver, heartbeat_s=0.5, watchdog_s=5.0).start() as server:
        c = _session(server)
        try:
            c.send(move)
            ans = c.recv_type("error", "accepted", "rejected")
            assert ans["type"] == "error" and ans["code"] == "BAD_MESSAGE", ans
        finally:
            c.close()
    assert driver.moves == []


def test_integers_are_numbers():
    msg = P.decode(json.dumps(_move(speed=1, force=5)), "server")
    assert msg.waypoints[0].speed == 1.0 and isinstance(msg.guard.force_threshold, float)


# ---------------------------------------------------------------- framing and connections


def test_empty_lines_before_the_hello_are_ignored():
    with ProbeServer(RecordingDriver(), heartbeat_s=0.5, watchdog_s=5.0).start() as server:
        c = RawClient(server.address)
        try:
            c.sock.sendall(b"\n   \n\r\n")
            time.sleep(0.1)  # the blank lines arrive alone, before the hello
            assert c.hello()["type"] == "welcome"
        finally:
            c.close()


@pytest.mark.parametrize("wait_for_close", [True, False])
def test_a_client_that_reconnects_right_after_bye_gets_control(wait_for_close):
    with ProbeServer(RecordingDriver(), heartbeat_s=0.5, watchdog_s=5.0).start() as server:
        for i in range(20):
            c = RawClient(server.address)
            try:
                w = c.hello()
                assert w["type"] == "welcome", (i, w)
                c.send({"type": "bye", "v": 1})
                if wait_for_close:
                    while c.recv() is not None:
                        pass
            finally:
                c.close()


def test_a_second_client_is_still_refused_busy():
    with ProbeServer(RecordingDriver(), heartbeat_s=0.5, watchdog_s=5.0).start() as server:
        first = _session(server)
        try:
            t0 = time.monotonic()
            second = RawClient(server.address)
            assert second.hello()["code"] == "BUSY"
            assert time.monotonic() - t0 < 2.0
            second.close()
            _still_open(first)
        finally:
            first.close()


def test_reset_is_accepted_and_no_result_follows():
    with ProbeServer(RecordingDriver(), heartbeat_s=0.5, watchdog_s=5.0).start() as server:
        c = _session(server)
        try:
            c.send({"type": "reset", "v": 1, "id": "r1"})
            assert c.recv_type("accepted", "rejected")["id"] == "r1"
            c.send({"type": "ping", "v": 1, "seq": 3})
            while (m := c.recv())["type"] != "pong":
                assert m["type"] == "state", m  # never a result
        finally:
            c.close()


# ---------------------------------------------------------------- stopped once at rest


class _SlowStop(RecordingDriver):
    """Runs until aborted, then takes ``brake_s`` to come to rest."""

    def __init__(self, brake_s=0.4):
        super().__init__()
        self.brake_s = brake_s
        self.at_rest_at: float | None = None

    def guarded_move(self, waypoints, speeds, force_threshold, retract, abort):
        abort.wait(10.0)
        time.sleep(self.brake_s)
        self.at_rest_at = time.monotonic()
        return MoveResult("aborted", np.asarray(waypoints[0], float), 0.0, self.brake_s, message="stopped")


def test_stopped_is_sent_once_the_driver_has_brought_the_robot_to_rest():
    driver = _SlowStop()
    with ProbeServer(driver, heartbeat_s=0.5, watchdog_s=5.0).start() as server:
        c = _session(server)
        try:
            c.send(_move())
            assert c.recv_type("accepted")["id"] == "m1"
            c.send({"type": "stop", "v": 1})
            stopped = c.recv_type("stopped", "result")
            t_stopped = time.monotonic()
            assert stopped == {"v": 1, "type": "stopped", "id": "m1"}
            assert driver.at_rest_at is not None and driver.at_rest_at <= t_stopped
            assert c.recv_type("result", "stopped")["outcome"] == "aborted"
            c.send({"type": "stop", "v": 1})  # nothing runs: at once
            assert c.recv_type("stopped") == {"v": 1, "type": "stopped", "id": None}
        finally:
            c.close()


# ---------------------------------------------------------------- a move's time, whole


def _limits(**kw):
    base = dict(max_speed=0.5, max_force=20.0, max_move_s=4.0)
    base.update(kw)
    return DriverLimits(
        base.pop("max_speed"),
        base.pop("max_force"),
        base.pop("max_move_s"),
        np.zeros(3),
        np.array([1.0, 1.0, 0.5]),
        0.1,
        **base,
    )


def test_a_path_that_fits_but_whose_retract_does_not_is_rejected():
    w = np.array([[0.1, 0.5, 0.3], [0.49, 0.5, 0.3]])  # 0.39 m at 0.1 m/s: a 3.9 s path
    s = np.array([0.5, 0.1])
    for lim, total in ((_limits(), 3.9 + 0.39 / 0.5), (_limits(retract_speed=0.25), 3.9 + 0.39 / 0.25)):
        assert motion_time(w, s, lim, "path") == pytest.approx(total)
        v = check_move(w, s, 5.0, lim, 0.01)  # max_move_s 4
        assert v is not None and v.code == "DURATION_LIMIT" and "retract" in v.message
    assert check_move(w, s, 5.0, _limits(max_move_s=3.9 + 0.39 / 0.5 + 1e-6), 0.01) is None
    up = np.array([[0.1, 0.5, 0.3], [0.2, 0.5, 0.15], [0.3, 0.5, 0.3]])  # 'up' from the lowest point: 0.15 m
    t = motion_time(up, np.array([0.5, 0.5, 0.5]), _limits(retract_speed=0.1, overhead_s=0.5), "up")
    assert t == pytest.approx(2 * np.hypot(0.1, 0.15) / 0.5 + 0.15 / 0.1 + 0.5)
    here = np.array([0.1, 0.5, 0.45])  # the driver's own transit speed, not the client's
    t = motion_time(w, s, _limits(transit_speed=0.05, retract_speed=0.5), "path", here)
    assert t == pytest.approx(0.15 / 0.05 + 3.9 + 0.39 / 0.5)


CORNER = np.array([0.15, -0.35, 0.03])  # in a corner of the V-block task's workspace, far from the part


@pytest.fixture(scope="module")
def task():
    return load_task(TASKS / "table2" / "v_block.yaml", ["subtasks.S.particles=2000"])[0]


def test_a_sim_move_that_passes_the_check_is_not_stopped_as_overrun_and_takes_what_was_counted(task):
    """The simulator's limits declare its transit, retract and overhead: the time the server counts
    bounds the duration it reports, and a move over the limit is rejected up front."""
    driver = SimDriver(task, seed=1, max_move_s=6.0)
    lim = driver.info.limits
    here = driver.position()
    w = np.array([CORNER, CORNER + [0.0, 0.15, 0.0]])  # far from the part: no contact
    # + 2.5 s of transit, 0.6 s of retract, 0.5 s of overhead: 5.1 s in all at 0.1 m/s; 6.6 s at 0.05 m/s
    for speed, ok in ((0.1, True), (0.05, False)):
        s = np.array([task.probe.transit_speed, speed])
        verdict = check_move(w, s, 5.0, lim, task.probe.radius, here)
        assert (verdict is None) == ok, verdict
        if ok:
            res = driver.guarded_move(w, s[1:], 5.0, "path", threading.Event())
            assert res.duration_s <= motion_time(w, s, lim, "path", here) + 1e-9
            assert res.duration_s == pytest.approx(motion_time(w, s, lim, "path", here))  # it ran to the end
        else:
            assert verdict.code == "DURATION_LIMIT"
    driver.close()


class _Hangs(RecordingDriver):
    """Never ends a move by itself (until aborted)."""

    def guarded_move(self, waypoints, speeds, force_threshold, retract, abort):
        self.t0 = time.monotonic()
        abort.wait(60.0)
        self.t_abort = time.monotonic()
        return MoveResult("aborted", np.asarray(waypoints[0], float), 0.0, self.t_abort - self.t0, message="stopped")


def test_the_overrun_watchdog_is_the_moves_own_time():
    """A 0.3 s move (max_move_s 600) still running after 1.5 x 0.3 + 2 s is stopped then, not at 902 s."""
    driver = _Hangs(max_move_s=600.0)
    with ProbeServer(driver, heartbeat_s=0.5, watchdog_s=30.0).start() as server:
        c = _session(server)
        try:
            c.send(_move(speed=0.5))  # 0.1 m at 0.5 m/s, retract 0.1 m at max_speed 1.0
            assert c.recv_type("accepted")["id"] == "m1"
            c.sock.settimeout(10.0)
            res = c.recv_type("result")
            assert res["outcome"] == "aborted"
            took = driver.t_abort - driver.t0
            assert 1.5 * 0.3 + 2.0 - 0.2 <= took <= 1.5 * 0.3 + 2.0 + 1.0, took
        finally:
            c.close()


def test_a_stop_during_the_retract_reports_where_the_probe_was():
    probe = Probe(radius=0.005, touch_speed=0.05, transit_speed=0.25, overhead=0.5)
    w = np.array([[0.0, 0.0, 0.1], [0.1, 0.0, 0.1]])
    move = GuardedMove(w, np.array([0.05]), retract="reverse")
    start = np.array([0.0, 0.0, 0.2])
    # transit 0.1 m at 0.25 m/s = 0.4 s; path to a contact at 0.06 m at 0.05 m/s = 1.2 s; retract 0.24 s
    p, along, phase = position_at(move, start, 0.06, probe, 0.2)
    assert phase == "transit" and along == 0.0 and np.allclose(p, [0, 0, 0.15])
    p, along, phase = position_at(move, start, 0.06, probe, 1.0)
    assert phase == "path" and along == pytest.approx(0.03) and np.allclose(p, [0.03, 0, 0.1])
    p, along, phase = position_at(move, start, 0.06, probe, 1.6 + 0.12)
    assert phase == "retract" and along == pytest.approx(0.06) and np.allclose(p, [0.03, 0, 0.1])
    p, _, phase = position_at(move, start, 0.06, probe, 1.6 + 0.3)
    assert phase == "rest" and np.allclose(p, w[0])
    up = GuardedMove(np.array([[0.0, 0.0, 0.2], [0.0, 0.0, 0.1]]), np.array([0.05]), retract="up")
    p, _, phase = position_at(up, None, 0.1, probe, 2.0 + 0.2)  # 0.05 m up of the 0.1 m
    assert phase == "retract" and np.allclose(p, [0, 0, 0.15])


def test_a_realtime_sim_stopped_during_its_retract_reports_a_point_of_the_retract(task):
    fast = SimDriver(task, seed=1)
    here = fast.position()
    w = np.array([CORNER, CORNER + [0.0, 0.3, 0.0]])  # far from the part: no contact
    speeds = np.array([0.25])
    ref = fast.guarded_move(w, speeds, 5.0, "path", threading.Event())
    assert ref.outcome == "no_contact"
    transit = float(np.linalg.norm(w[0] - here)) / task.probe.transit_speed
    t_retract = transit + 1.2  # the path takes 1.2 s; the retract 1.2 s (at 0.25 m/s)
    driver = SimDriver(task, seed=1, realtime=0.5)
    abort = threading.Event()
    timer = threading.Timer(0.5 * (t_retract + 0.6), abort.set)  # half-way along the retract, in wall s
    timer.start()
    res = driver.guarded_move(w, speeds, 5.0, "path", abort)
    timer.join()
    assert res.outcome == "aborted" and "retract" in res.message, res
    assert res.travelled == pytest.approx(0.3)
    y = res.stop_position[1] - w[0][1]
    assert 0.0 < y < 0.3 and abs(y - 0.15) < 0.1, res.stop_position  # back along the path, not at its end
    np.testing.assert_allclose(driver.position(), res.stop_position)
    fast.close()
    driver.close()


def test_the_sim_transit_is_not_guarded_as_documented(task):
    """A transit through the part reports no contact in the simulator (the docs say so)."""
    driver = SimDriver(task, seed=1)
    x, y = driver.true_pose[:2]
    z = task.workspace.table_z + 0.01
    side_a, side_b = np.array([x - 0.12, y, z]), np.array([x + 0.12, y, z])
    first = driver.guarded_move(
        np.array([side_a, side_a - [0.02, 0, 0]]), np.array([0.05]), 5.0, "path", threading.Event()
    )
    assert first.outcome == "no_contact" and np.allclose(driver.position(), side_a)
    through = driver.guarded_move(
        np.array([side_b, side_b + [0.02, 0, 0]]), np.array([0.05]), 5.0, "path", threading.Event()
    )
    assert through.outcome == "no_contact"  # the transit from side a to side b went through the part
    straight = driver.guarded_move(np.array([side_a, side_b]), np.array([0.05]), 5.0, "path", threading.Event())
    assert straight.outcome == "contact"  # the same line, guarded, meets it
    driver.close()
    assert "The transit is not guarded by every robot" in protocol_markdown()


# ---------------------------------------------------------------- the client's heartbeat floor


def _welcome(task, **kw):
    ws, r = task.workspace, task.probe.radius
    fields = dict(heartbeat_s=0.1, watchdog_s=1.0)
    fields.update(kw)
    return P.Welcome(
        robot=P.Robot(model="fake", driver="fake"),
        capabilities=["guarded_move"],
        probe=P.ProbeInfo(radius=r),
        limits=P.Limits(
            max_speed=1.0,
            max_force=50.0,
            max_move_s=600.0,
            envelope=P.Envelope(low=tuple(ws.low - r), high=tuple(ws.high + r)),
            table_z=ws.table_z,
        ),
        session="t",
        **fields,
    )


@pytest.mark.parametrize(
    "hb, dog, words",
    [(1e-4, 1.0, "below the floor"), (1.0, 1.0, "not below its watchdog"), (3.0, 1.0, "not below its watchdog")],
)
def test_the_client_refuses_a_heartbeat_below_the_floor_or_not_below_the_watchdog(task, hb, dog, words):
    fake = FakeServer(P.encode(_welcome(task, heartbeat_s=hb, watchdog_s=dog)), lambda m: [])
    try:
        host, port = fake.address
        with pytest.raises(BackendError) as e:
            RemoteBackend(f"{host}:{port}", task.probe, task.workspace)
        assert words in str(e.value) and "\n" not in str(e.value)
        pings = [m for m in fake.received if m["type"] == "ping"]
        assert pings == []  # refused before a single heartbeat
    finally:
        fake.close()


def test_the_server_refuses_to_announce_a_heartbeat_below_the_floor():
    from actsense.primitives.errors import ActsenseError

    with pytest.raises(ActsenseError, match="at least"):
        ProbeServer(RecordingDriver(), heartbeat_s=1e-4, watchdog_s=2.0)


# ---------------------------------------------------------------- the generated doc


def test_the_doc_shows_real_defaults_and_the_euler_convention_of_the_code():
    doc = protocol_markdown()
    assert "PydanticUndefined" not in doc
    assert "| `signals` | list of string | no (default `[]`) |" in doc
    desc = P.Welcome.model_fields["true_pose"].description
    assert "Rz(yaw) Ry(pitch) Rx(roll)" in desc and "p_world = R p_object" in desc
    roll, pitch, yaw = 0.3, -0.2, 0.7

    def rot(axis, a):
        c, s = np.cos(a), np.sin(a)
        i, j = [(1, 2), (0, 2), (0, 1)][axis]
        m = np.eye(3)
        m[i, i] = m[j, j] = c
        m[i, j], m[j, i] = (-s, s) if axis != 1 else (s, -s)
        return m

    T = pose_matrices(np.array([[0.1, 0.2, 0.3, roll, pitch, yaw]]))[0]
    np.testing.assert_allclose(T[:3, :3], rot(2, yaw) @ rot(1, pitch) @ rot(0, roll), atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], [0.1, 0.2, 0.3])


def test_the_welcome_carries_the_drivers_transit_retract_and_overhead(task):
    driver = SimDriver(task, seed=1)
    with ProbeServer(driver, heartbeat_s=0.5, watchdog_s=5.0).start() as server:
        c = RawClient(server.address)
        try:
            lim = c.hello()["limits"]
        finally:
            c.close()
    driver.close()
    p = task.probe
    assert (lim["transit_speed"], lim["retract_speed"], lim["overhead_s"]) == (
        p.transit_speed,
        p.transit_speed,
        p.overhead,
    )
