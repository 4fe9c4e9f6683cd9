"""The UR driver against stand-in RTDE classes that record every call.

No robot or URSim is reachable here: the stand-ins below model a TCP that follows moveL paths at
their speeds on a simulated clock, a wall (a plane in the base frame) that pushes back with a
spring force, and injectable protective / emergency stops. What is tested is the driver's call
sequence, its frames and its fault mapping, not the controller. One test uses the real ur_rtde
module: a refused connection.
"""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest

from actsense.engine.errors import ActsenseError, BackendError, ConfigError, SpecError
from actsense.engine.link.drivers import ur
from actsense.engine.link.drivers.ur import RTDEModules, URConfig, URDriver


class SimTime:
    """The stand-in clock: sleep() advances the simulated robot."""

    def __init__(self) -> None:
        self.t = 0.0
        self.robot: Robot | None = None

    def now(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += dt
        if self.robot is not None:
            self.robot.advance(dt)


class Robot:
    """The shared state of the stand-in controller (base frame)."""

    def __init__(self, time_: SimTime, start=(0.3, 0.0, 0.3), rot=(np.pi, 0.0, 0.0)) -> None:
        self.time = time_
        time_.robot = self
        self.pose = np.array([*start, *rot], dtype=float)
        self.queue: list[tuple[np.ndarray, float]] = []
        self.speed = np.zeros(6)
        self.wall: tuple[np.ndarray, float] | None = None  # (unit normal n, offset d): free where n.p > d
        self.stiffness = 2000.0  # N/m
        self.detect_force = 8.0  # N: the controller's own contact detection (force estimate)
        self.detecting = False
        self.detected = False
        self.protective = False
        self.emergency = False
        self.fault_at: tuple[float, str] | None = None  # (time, "protective" | "emergency")
        self.bias = np.zeros(6)  # F/T offset that zeroFtSensor removes
        self.zero = np.zeros(6)
        self.connected = True
        self.kicks: list[float] = []
        self.inputs = 0  # standard digital input bits
        self.running = False
        self.op_started_at: float | None = None

    def force(self) -> np.ndarray:
        f = np.zeros(6)
        if self.wall is not None:
            n, d = self.wall
            pen = d - float(n @ self.pose[:3])
            if pen > 0:
                f[:3] = self.stiffness * pen * n  # the force on the tool, out of the wall
        return f + self.bias - self.zero

    def advance(self, dt: float) -> None:
        if self.fault_at is not None and self.time.t >= self.fault_at[0]:
            if self.fault_at[1] == "protective":
                self.protective = True
            else:
                self.emergency = True
            self.fault_at = None
        if self.protective or self.emergency:
            self.queue.clear()
        while dt > 0 and self.queue:
            target, v = self.queue[0]
            delta = target - self.pose[:3]
            dist = float(np.linalg.norm(delta))
            step = v * dt
            if self.detecting and self.wall is not None:
                _n, _d = self.wall
                if np.linalg.norm(self.force()[:3]) >= self.detect_force:  # the robot's own detection stops it
                    self.detected = True
                    self.queue.clear()
                    break
            if step >= dist:
                self.pose[:3] = target
                self.queue.pop(0)
                dt -= dist / v
            else:
                self.pose[:3] += delta / dist * step
                dt = 0
        self.running = bool(self.queue)
        self.speed[:3] = 0.0


class Recorder:
    def __init__(self, log: list, prefix: str) -> None:
        self._log, self._prefix = log, prefix

    def _rec(self, name, *args):
        self._log.append((self._prefix + name, args))


class FakeControl(Recorder):
    def __init__(self, robot: Robot, log: list, hostname: str, frequency: float) -> None:
        super().__init__(log, "c.")
        self.r = robot
        self.safe_region = None  # optional (low, high) in base: isPoseWithinSafetyLimits
        self._rec("__init__", hostname, frequency)

    def setTcp(self, pose):
        self._rec("setTcp", pose)
        return True

    def setWatchdog(self, hz):
        self._rec("setWatchdog", hz)
        return True

    def kickWatchdog(self):
        self.r.kicks.append(self.r.time.t)
        return True

    def isPoseWithinSafetyLimits(self, pose):
        self._rec("isPoseWithinSafetyLimits", pose)
        if self.safe_region is None:
            return True
        lo, hi = self.safe_region
        return bool(np.all(np.asarray(pose[:3]) >= lo) and np.all(np.asarray(pose[:3]) <= hi))

    def isConnected(self):
        return self.r.connected

    def zeroFtSensor(self):
        self._rec("zeroFtSensor")
        self.r.zero = self.r.force() + self.r.zero
        return True

    def moveL(self, path, asynchronous=False):
        self._rec("moveL", [list(p) for p in path], asynchronous)
        assert asynchronous, "the driver must move asynchronously"
        for p in path:
            assert len(p) == 9 and p[8] == 0.0, "pose, speed, acceleration, blend 0"
            self.r.queue.append((np.asarray(p[:3], float), float(p[6])))
        self.r.running = True
        return True

    def startContactDetection(self, direction=(0, 0, 0, 0, 0, 0)):
        self._rec("startContactDetection")
        self.r.detecting, self.r.detected = True, False
        return False

    def readContactDetection(self):
        return self.r.detected

    def stopContactDetection(self):
        self._rec("stopContactDetection")
        self.r.detecting = False
        return self.r.detected

    def getAsyncOperationProgressEx(self):
        running = self.r.running

        class Status:
            def isAsyncOperationRunning(self):
                return running

        return Status()

    def stopL(self, a=10.0, asynchronous=False):
        self._rec("stopL", a)
        self.r.queue.clear()
        self.r.running = False

    def reuploadScript(self):
        self._rec("reuploadScript")
        return True

    def stopScript(self):
        self._rec("stopScript")

    def disconnect(self):
        self._rec("disconnect")


class FakeReceive(Recorder):
    def __init__(self, robot: Robot, log: list, hostname: str, frequency: float) -> None:
        super().__init__(log, "r.")
        self.r = robot
        self._rec("__init__", hostname, frequency)

    def getActualTCPPose(self):
        return list(self.r.pose)

    def getActualTCPSpeed(self):
        return list(self.r.speed)

    def getActualTCPForce(self):
        return list(self.r.force())

    def getActualDigitalInputBits(self):
        return self.r.inputs

    def isProtectiveStopped(self):
        return self.r.protective

    def isEmergencyStopped(self):
        return self.r.emergency

    def getSafetyMode(self):
        return 7 if self.r.emergency else 3 if self.r.protective else 1

    def getRobotStatus(self):
        return 0x3

    def isConnected(self):
        return self.r.connected

    def disconnect(self):
        self._rec("disconnect")


class FakeDashboard(Recorder):
    def __init__(self, robot: Robot, log: list, hostname: str) -> None:
        super().__init__(log, "d.")
        self.r = robot

    def connect(self, timeout_ms=2000):
        self._rec("connect")

    def closeSafetyPopup(self):
        self._rec("closeSafetyPopup")

    def unlockProtectiveStop(self):
        self._rec("unlockProtectiveStop")
        self.r.protective = False

    def disconnect(self):
        self._rec("disconnect")


def make(table_in_base=None, **cfg):
    t = SimTime()
    robot = Robot(t)
    log: list = []
    holder = {}

    def control(h, f):
        holder["c"] = FakeControl(robot, log, h, f)
        return holder["c"]

    modules = RTDEModules(control, lambda h, f: FakeReceive(robot, log, h, f), lambda h: FakeDashboard(robot, log, h))
    config = URConfig(
        robot_ip="10.0.0.2",
        probe_radius=0.005,
        envelope={"low": [-0.2, -0.2, 0.0], "high": [0.2, 0.2, 0.3]},
        table_in_base=table_in_base or {"position": [0.3, 0.0, 0.0], "rpy": [0, 0, 0]},
        watchdog_hz=10.0,
        control_hz=125.0,
        tcp_offset=[0, 0, 0.1, 0, 0, 0],
        **cfg,
    )
    driver = URDriver(config, rtde=modules, monotonic=t.now, sleep=t.sleep)
    return driver, robot, log, holder["c"]


def names(log, prefix=("c.", "d.")):
    return [n for n, _ in log if n.startswith(prefix) and n not in ("c.isPoseWithinSafetyLimits",)]


def test_connect_sets_tcp_and_arms_the_watchdog():
    driver, _robot, log, _ = make()
    assert names(log)[:3] == ["c.__init__", "c.setTcp", "c.setWatchdog"]
    assert ("c.setWatchdog", (10.0,)) in log
    assert ("c.setTcp", ([0, 0, 0.1, 0, 0, 0],)) in log
    assert driver.info.driver == "ur" and driver.info.probe_radius == 0.005
    np.testing.assert_allclose(driver.tool_rotvec, [np.pi, 0, 0])  # the orientation found at connect
    driver.close()


def test_no_contact_move_sequence_speeds_blend_and_retract():
    driver, _robot, log, _ = make()
    w = np.array([[0.0, 0.0, 0.2], [0.0, 0.0, 0.1], [0.05, 0.0, 0.1]])  # world
    res = driver.guarded_move(w, np.array([0.05, 0.02]), 5.0, "path", threading.Event())
    assert res.outcome == "no_contact", res.message
    np.testing.assert_allclose(res.stop_position, w[-1], atol=1e-9)
    assert res.travelled == pytest.approx(0.15, abs=1e-6)
    # zero at rest, guarded transit, zero, guarded moveL then contact detection, retract along the path
    assert names(log) == [
        "c.__init__",
        "c.setTcp",
        "c.setWatchdog",
        "c.zeroFtSensor",
        "c.moveL",
        "c.startContactDetection",
        "c.stopContactDetection",
        "c.zeroFtSensor",
        "c.moveL",
        "c.startContactDetection",
        "c.stopContactDetection",
        "c.moveL",
    ]
    _transit, guarded, retract = [args for n, args in log if n == "c.moveL"]
    seq = names(log)
    # world -> base: +0.3 in x; the speeds are the segments'; blend 0 at the corner
    np.testing.assert_allclose([p[:3] for p in guarded[0]], w[1:] + [0.3, 0, 0], atol=1e-12)
    assert [p[6] for p in guarded[0]] == [0.05, 0.02]
    assert all(p[8] == 0.0 for p in guarded[0])
    np.testing.assert_allclose([p[:3] for p in retract[0]], w[[1, 0]] + [0.3, 0, 0], atol=1e-12)
    assert "c.stopL" not in seq
    assert res.duration_s > 0.15 / 0.05
    # the driver checked every moveL's poses against the controller's limits just before sending it
    for k, (name, args) in enumerate(log):
        if name == "c.moveL":
            checked = [a[0][:3] for n, a in log[:k] if n == "c.isPoseWithinSafetyLimits"]
            assert all(any(np.allclose(p[:3], q) for q in checked[-len(args[0]) - 1 :]) for p in args[0])
    driver.close()


def test_contact_wrench_normal_and_point_in_world_frame():
    # the table frame rotated 90 deg about z in the base: world +x is base +y
    driver, robot, log, _ = make(table_in_base={"position": [0.3, 0.1, 0.0], "rpy": [0, 0, np.pi / 2]})
    # a wall in the base frame: free where base y < 0.1 + 0.03, i.e. world x < 0.03 (a face at world x = 0.035)
    robot.wall = (np.array([0.0, -1.0, 0.0]), -(0.1 + 0.03))
    w = np.array([[-0.05, 0.0, 0.1], [0.1, 0.0, 0.1]])
    res = driver.guarded_move(w, np.array([0.02]), 3.0, "path", threading.Event())
    assert res.outcome == "contact", res.message
    c = res.contact
    assert c.normal_source == "ft"
    np.testing.assert_allclose(c.normal, [-1.0, 0.0, 0.0], atol=1e-9)  # out of the wall, world frame
    np.testing.assert_allclose(c.point, res.stop_position - 0.005 * c.normal, atol=1e-12)
    assert c.wrench.shape == (6,) and c.wrench[0] < 0
    assert 0.03 < res.stop_position[0] < 0.04
    assert res.travelled == pytest.approx(res.stop_position[0] + 0.05, abs=1e-6)
    seq = names(log)
    last_zero = len(seq) - 1 - seq[::-1].index("c.zeroFtSensor")
    assert seq[last_zero:] == [
        "c.zeroFtSensor",
        "c.moveL",
        "c.startContactDetection",
        "c.stopL",
        "c.stopContactDetection",
        "c.moveL",
    ]  # the last: the retract
    driver.close()


def test_force_threshold_stops_before_the_robots_own_detection():
    driver, robot, log, control = make()
    robot.wall = (np.array([-1.0, 0.0, 0.0]), -(0.3 + 0.05))  # world x = 0.05
    robot.detecting = False
    control.startContactDetection = lambda direction=None: False  # the robot's detection never fires

    robot_detect = robot.advance

    def advance(dt):  # detection disabled: the arm would push on; only the force guard stops it
        robot.detecting = False
        robot_detect(dt)

    robot.advance = advance
    w = np.array([[0.0, 0.0, 0.15], [0.0, 0.0, 0.1], [0.1, 0.0, 0.1]])
    res = driver.guarded_move(w, np.array([0.05, 0.02]), 4.0, "up", threading.Event())
    assert res.outcome == "contact"
    pen = res.stop_position[0] - 0.05
    assert 4.0 / 2000.0 <= pen < 4.0 / 2000.0 + 0.02 / 125.0 + 1e-9  # stopped within one control period
    # retract "up" goes straight up to the first waypoint's height
    last_move = [args for n, args in log if n == "c.moveL"][-1][0]
    np.testing.assert_allclose(last_move[0][:3], [res.stop_position[0] + 0.3, 0.0, 0.15], atol=1e-9)
    np.testing.assert_allclose(driver.position(), [res.stop_position[0], 0.0, 0.15], atol=1e-9)
    driver.close()


@pytest.mark.parametrize("kind, state", [("protective", "protective_stop"), ("emergency", "emergency_stop")])
def test_safety_stops_mid_move_are_faults(kind, state):
    driver, robot, log, _ = make()
    w = np.array([[0.0, 0.0, 0.1], [0.1, 0.0, 0.1]])
    robot.pose[:3] = [0.3, 0.0, 0.1]
    robot.fault_at = (1.0, kind)
    res = driver.guarded_move(w, np.array([0.02]), 4.0, "path", threading.Event())
    assert res.outcome == "faulted"
    assert ("protective stop" if kind == "protective" else "emergency stop") in res.message
    assert driver.safety_state() == state
    assert "c.stopL" in names(log)
    assert len([n for n, _ in log if n == "c.moveL"]) == 1  # no retract after a fault
    # the next move is refused before anything moves
    n_moves = len([n for n, _ in log if n == "c.moveL"])
    again = driver.guarded_move(w, np.array([0.02]), 4.0, "path", threading.Event())
    assert again.outcome == "faulted" and len([n for n, _ in log if n == "c.moveL"]) == n_moves
    if kind == "protective":
        driver.reset_protective_stop()
        assert names(log)[-6:] == [
            "d.connect",
            "d.closeSafetyPopup",
            "d.unlockProtectiveStop",
            "d.disconnect",
            "c.reuploadScript",
            "c.setWatchdog",
        ]
        assert driver.safety_state() == "ok"
    else:
        with pytest.raises(BackendError, match="cannot be reset remotely"):
            driver.reset_protective_stop()
    driver.close()


def test_abort_and_stop_from_another_thread():
    driver, robot, log, _ = make()
    robot.pose[:3] = [0.3, 0.0, 0.1]
    w = np.array([[0.0, 0.0, 0.1], [0.1, 0.0, 0.1]])
    abort = threading.Event()
    sleep = driver._sleep

    def sleep_then_abort(dt):
        sleep(dt)
        if robot.time.t > 0.5:
            abort.set()

    driver._sleep = sleep_then_abort
    res = driver.guarded_move(w, np.array([0.02]), 4.0, "path", abort)
    assert res.outcome == "aborted"
    assert 0.009 < res.travelled < 0.012
    assert "c.stopL" in names(log)

    driver._sleep = sleep
    robot.pose[:3] = [0.3, 0.0, 0.1]

    def stop_later(dt):
        sleep(dt)
        if robot.time.t > 1.5:
            driver.stop()

    driver._sleep = stop_later
    res = driver.guarded_move(w, np.array([0.02]), 4.0, "path", threading.Event())
    assert res.outcome == "aborted"
    driver.close()


def test_driver_side_envelope_and_controller_limits_refuse_before_motion():
    driver, _robot, log, control = make()
    ev = threading.Event()
    outside = np.array([[0.0, 0.0, 0.1], [0.25, 0.0, 0.1]])
    res = driver.guarded_move(outside, np.array([0.02]), 4.0, "path", ev)
    assert res.outcome == "faulted" and "outside the driver's envelope" in res.message
    below = np.array([[0.0, 0.0, 0.1], [0.0, 0.0, 0.004]])
    res = driver.guarded_move(below, np.array([0.02]), 4.0, "path", ev)
    assert res.outcome == "faulted" and "below the table" in res.message
    fast = np.array([[0.0, 0.0, 0.1], [0.1, 0.0, 0.1]])
    res = driver.guarded_move(fast, np.array([0.5]), 4.0, "path", ev)
    assert res.outcome == "faulted" and "speeds" in res.message
    res = driver.guarded_move(fast, np.array([0.02]), 400.0, "path", ev)
    assert res.outcome == "faulted" and "force threshold" in res.message
    control.safe_region = (np.array([0.0, -1, 0]), np.array([0.35, 1, 1]))  # base x <= 0.35: world x <= 0.05
    res = driver.guarded_move(fast, np.array([0.02]), 4.0, "path", ev)
    assert res.outcome == "faulted" and "safety limits" in res.message
    assert not [n for n, _ in log if n == "c.moveL"]
    driver.close()


def test_unexpected_contact_on_the_transit_is_a_fault():
    driver, robot, _log, _ = make()
    robot.wall = (np.array([-1.0, 0.0, 0.0]), -(0.3 + 0.02))  # world x = 0.02, between here and waypoint 0
    robot.pose[:3] = [0.3, 0.0, 0.1]
    w = np.array([[0.1, 0.0, 0.1], [0.15, 0.0, 0.1]])
    res = driver.guarded_move(w, np.array([0.02]), 4.0, "path", threading.Event())
    assert res.outcome == "faulted" and "transit" in res.message
    driver.close()


def test_watchdog_kicked_faster_than_its_frequency_during_a_move():
    driver, robot, _log, _ = make()
    w = np.array([[0.0, 0.0, 0.2], [0.0, 0.0, 0.1]])
    robot.kicks.clear()
    res = driver.guarded_move(w, np.array([0.02]), 4.0, "path", threading.Event())
    assert res.outcome == "no_contact"
    kicks = np.array(robot.kicks)
    assert kicks.max() - kicks.min() > 5.0
    assert np.diff(kicks).max() < 1.0 / 10.0  # every gap under the watchdog's period
    driver.close()


def test_home_goes_to_the_envelope_top_centre():
    driver, _robot, _log, _ = make()
    res = driver.home(threading.Event())
    assert res.outcome == "no_contact", res.message
    np.testing.assert_allclose(driver.position(), [0.0, 0.0, 0.3], atol=1e-9)
    driver.close()


def test_missing_ur_rtde_is_one_line(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "rtde_control", None)  # the import fails as if not installed
    with pytest.raises(ConfigError, match=r"pip install 'actsense\[ur\]'") as e:
        ur.import_rtde()
    assert "\n" not in str(e.value)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_refused_connection_with_the_real_ur_rtde_is_one_line():
    pytest.importorskip("rtde_control")
    with socket.socket() as s:  # the RTDE port must be free here for the test to mean anything
        if s.connect_ex(("127.0.0.1", 30004)) == 0:
            pytest.skip("something listens on 127.0.0.1:30004")
    config = URConfig(robot_ip="127.0.0.1", probe_radius=0.005, envelope={"low": [0, 0, 0], "high": [1, 1, 1]})
    with pytest.raises(BackendError, match="cannot connect to the UR controller at 127.0.0.1") as e:
        URDriver(config)
    assert "\n" not in str(e.value)


def test_config_file_errors_name_file_line_and_field(tmp_path):
    p = tmp_path / "ur.yaml"
    p.write_text(
        "robot_ip: 10.0.0.2\nprobe_radius: 0.005\nenvelope:\n  low: [0, 0, 0]\n  high: [1, 1, 1]\nmax_sped: 0.2\n",
        encoding="utf-8",
    )
    with pytest.raises(SpecError) as e:
        ur.load_config(p, {})
    text = str(e.value)
    assert f"{p}:6:" in text and "max_sped" in text
    p.write_text(
        '{"robot_ip": "10.0.0.2", "probe_radius": 0.005, "envelope": {"low": [0,0,0], "high": [1,1,1]}}',
        encoding="utf-8",
    )
    cfg = ur.load_config(p, {"robot_ip": "10.0.0.9"})  # JSON works; flags win
    assert cfg.robot_ip == "10.0.0.9"
    with pytest.raises(ActsenseError):
        ur._floats("1,2", 6, "--ur-envelope")


def test_lost_link_and_ur_rtde_errors_mid_move_are_faults():
    driver, robot, log, control = make()
    robot.pose[:3] = [0.3, 0.0, 0.1]
    w = np.array([[0.0, 0.0, 0.1], [0.1, 0.0, 0.1]])
    sleep = driver._sleep

    def drop(dt):
        sleep(dt)
        if robot.time.t > 1.0:
            robot.connected = False

    driver._sleep = drop
    res = driver.guarded_move(w, np.array([0.02]), 4.0, "path", threading.Event())
    assert res.outcome == "faulted" and "connection" in res.message
    driver._sleep = sleep
    robot.connected = True

    def broken(path, asynchronous=False):
        raise RuntimeError("RTDE control script is not running!")

    control.moveL = broken
    n_stops = names(log).count("c.stopL")
    res = driver.guarded_move(w, np.array([0.02]), 4.0, "path", threading.Event())
    assert res.outcome == "faulted" and res.message == "ur_rtde: RTDE control script is not running!"
    assert names(log).count("c.stopL") == n_stops + 1  # stopped first, explained second
    driver.close()


def test_from_args_builds_the_config_from_flags_and_file(tmp_path):
    import argparse

    parser = argparse.ArgumentParser()
    URDriver.add_arguments(parser)
    p = tmp_path / "ur.yaml"
    p.write_text("probe_radius: 0.005\nmodel: UR5e\ntable_z: 0.01\n", encoding="utf-8")
    args = parser.parse_args(
        [
            "--robot-ip",
            "10.0.0.3",
            "--ur-config",
            str(p),
            "--ur-envelope",
            "0,-0.3,0,0.8,0.3,0.4",
            "--ur-table-in-base",
            "0.3,0,0.02,0,0,1.5708",
        ]
    )
    cfg = ur.config_from_args(args)
    assert cfg.robot_ip == "10.0.0.3" and cfg.model == "UR5e" and cfg.table_z == 0.01
    assert cfg.envelope.high == (0.8, 0.3, 0.4) and cfg.table_in_base.rpy[2] == 1.5708
    with pytest.raises(SpecError, match="robot_ip"):
        ur.config_from_args(parser.parse_args(["--ur-probe-radius", "0.005", "--ur-envelope", "0,0,0,1,1,1"]))


def test_serve_driver_ur_is_registered_and_fails_in_one_line(tmp_path, capsys):
    from actsense.engine.cli.main import EXIT_FAULT, EXIT_INVALID, main
    from actsense.engine.link.drivers import DRIVERS, resolve_driver

    assert DRIVERS["ur"].endswith(":URDriver") and resolve_driver("ur") is URDriver
    pytest.importorskip("rtde_control")
    with socket.socket() as s:
        if s.connect_ex(("127.0.0.1", 30004)) == 0:
            pytest.skip("something listens on 127.0.0.1:30004")
    code = main(
        [
            "serve",
            "--driver",
            "ur",
            "--robot-ip",
            "127.0.0.1",
            "--ur-probe-radius",
            "0.005",
            "--ur-envelope",
            "0,-0.3,0,0.8,0.3,0.4",
            "--listen",
            "127.0.0.1:0",
        ]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert code == EXIT_FAULT and len(err) == 1  # a backend that cannot be reached: a fault, one line
    assert err[-1].startswith("actsense: fault: cannot connect to the UR controller at 127.0.0.1")
    code = main(["serve", "--driver", "ur", "--ur-probe-radius", "0.005", "--listen", "127.0.0.1:0"])
    err = capsys.readouterr().err
    assert code == EXIT_INVALID and "the ur driver needs --robot-ip" in err and "--ur-envelope" in err


def test_a_stop_overshoot_may_start_a_move_but_an_arm_outside_may_not():
    driver, robot, log, _ = make()
    w = np.array([[0.0, 0.0, 0.1], [0.05, 0.0, 0.1]])
    robot.pose[:3] = [0.3, 0.0, 0.003]  # 2 mm below table + radius: a stop's overshoot
    res = driver.guarded_move(w, np.array([0.02]), 4.0, "path", threading.Event())
    assert res.outcome == "no_contact", res.message
    robot.pose[:3] = [0.3 + 0.23, 0.0, 0.1]  # 3 cm outside the envelope
    n = len([x for x, _ in log if x == "c.moveL"])
    res = driver.guarded_move(w, np.array([0.02]), 4.0, "path", threading.Event())
    assert res.outcome == "faulted" and "jog it inside first" in res.message
    assert len([x for x, _ in log if x == "c.moveL"]) == n
    driver.close()


def test_digital_inputs_raise_operator_signals_on_their_rising_edge():
    driver, robot, _, _ = make(signal_inputs={0: "stop_search", 3: "operator_ok"})
    assert driver.signals() == []
    robot.inputs = 0b1001
    assert driver.signals() == ["stop_search", "operator_ok"]
    assert driver.signals() == []  # still held: no new edge
    robot.inputs = 0b1000
    assert driver.signals() == []
    robot.inputs = 0b1001
    assert driver.signals() == ["stop_search"]
    driver.close()


@pytest.mark.parametrize("retract", ["path", "up"])
def test_a_move_takes_no_longer_than_the_server_counts_for_it(retract):
    """The driver declares its transit and retract speed (transit_speed) and its settle time as its
    limits, so the server's duration check (safety.motion_time) bounds what a move really takes."""
    from actsense.engine.link.safety import motion_time

    driver, robot, _log, _ = make()
    lim = driver.info.limits
    c = driver.config
    assert (lim.transit_speed, lim.retract_speed, lim.overhead_s) == (c.transit_speed, c.transit_speed, c.settle_s)
    here = driver.position()
    w = np.array([[0.0, 0.0, 0.2], [0.0, 0.0, 0.1], [0.1, 0.0, 0.1]])
    speeds = np.array([0.05, 0.02])
    res = driver.guarded_move(w, speeds, 5.0, retract, threading.Event())
    assert res.outcome == "no_contact", res.message
    counted = motion_time(w, np.concatenate([[c.max_speed], speeds]), lim, retract, here)
    assert res.duration_s <= counted
    assert res.duration_s > counted - c.settle_s - 0.5  # the count is a bound, not a guess
    driver.close()


def test_a_stop_during_the_retract_reports_where_the_arm_is_and_the_outward_distance():
    driver, robot, log, _ = make()
    robot.pose[:3] = [0.3, 0.0, 0.1]  # at the first waypoint: no transit
    w = np.array([[0.0, 0.0, 0.1], [0.1, 0.0, 0.1]])  # 5 s at 0.02 m/s, then 1 s of retract at 0.1 m/s
    abort = threading.Event()
    sleep = driver._sleep

    def sleep_then_abort(dt):
        sleep(dt)
        if robot.time.t > 5.5:
            abort.set()

    driver._sleep = sleep_then_abort
    res = driver.guarded_move(w, np.array([0.02]), 4.0, "path", abort)
    assert res.outcome == "aborted" and "retract" in res.message, res.message
    assert res.travelled == pytest.approx(0.1, abs=1e-3)  # the outward motion, the retract not counted
    assert 0.02 < res.stop_position[0] < 0.08  # on the way back, where the arm stopped
    np.testing.assert_allclose(res.stop_position, driver.position())
    driver.close()


def test_served_ur_driver_keeps_each_result_for_result_of_and_never_reruns_a_runs_move():
    """Behind `actsense serve` (capability move_results): a move of a run is answered by result_of in a
    later session of that run, and sending it again is refused, so the arm never runs it twice."""
    from actsense.engine.link.server import ProbeServer
    from linkutil import RawClient

    driver, _robot, log, _ = make()
    w = np.array([[0.0, 0.0, 0.2], [0.0, 0.0, 0.1]])
    assert driver.guarded_move(w, np.array([0.02]), 5.0, "path", threading.Event()).outcome == "no_contact"
    move = {  # from where the arm rests now (the first waypoint), inside the envelope
        "type": "guarded_move",
        "v": 1,
        "id": "m1",
        "guard": {"force_threshold": 5.0},
        "waypoints": [{"p": [0.0, 0.0, 0.2], "speed": 0.05}, {"p": [0.0, 0.0, 0.1], "speed": 0.02}],
    }
    hello = {"type": "hello", "v": 1, "client": "t", "session": "s", "run": "R"}
    with ProbeServer(driver, "127.0.0.1", 0).start() as server:
        c = RawClient(server.address)
        try:
            c.send(hello)
            assert "move_results" in c.recv_type("welcome")["capabilities"]
            c.send(move)
            first = c.recv_type("result")
            assert first["outcome"] == "no_contact", first
            c.send({"type": "bye", "v": 1})
        finally:
            c.close()
        time.sleep(0.1)
        moves = len([n for n, _ in log if n == "c.moveL"])
        c = RawClient(server.address)
        try:
            c.send(hello)
            c.recv_type("welcome")
            c.send({"type": "result_of", "v": 1, "id": "m1"})
            assert c.recv_type("result", "unknown") == first
            c.send(move)
            assert c.recv_type("rejected")["code"] == "DUPLICATE_ID"
        finally:
            c.close()
        assert len([n for n, _ in log if n == "c.moveL"]) == moves  # the arm did not move again
