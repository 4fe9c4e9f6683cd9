"""The Universal Robots driver: a force probe on a UR arm, moved through ur_rtde.

`actsense serve --driver ur --robot-ip IP [--ur-config ur.yaml]` hosts it over the probe
protocol. It needs the optional extra ``pip install 'actsense[ur]'`` (PyPI ``ur-rtde``).

How a guarded move runs (all positions are probe-centre positions; the TCP offset set on the
controller puts the TCP at the probe centre):

1. Checks, before anything moves: every waypoint inside the driver's own envelope and the probe
   sphere above the table (the server checked too; this is the robot side's second look),
   speeds under the limit, and every waypoint pose accepted by the controller's own safety
   limits (``isPoseWithinSafetyLimits``). A refused move returns ``faulted`` without motion.
2. Transit to the first waypoint (``moveL``, asynchronous, at ``transit_speed``), guarded by
   contact detection: a contact on the way is a fault, never a measurement.
3. ``zeroFtSensor`` while at rest, then one asynchronous ``moveL`` along the remaining
   waypoints (per-segment speeds, blend 0 at every corner), then ``startContactDetection``.
   At ``control_hz`` the driver kicks the RTDE watchdog and polls: the abort flag / ``stop()``
   -> ``stopL`` and ``aborted``; ``isEmergencyStopped`` / ``isProtectiveStopped`` -> ``faulted``;
   ``readContactDetection`` or the measured force magnitude above the guard's threshold ->
   ``stopL`` and ``contact``; ``getAsyncOperationProgressEx`` not running after the move ran -> the path
   ended, ``no_contact``.
4. At a contact the wrench is read from ``getActualTCPForce`` (base frame) once the arm is at
   rest and turned into the world frame; the contact normal is the unit force direction
   (``normal_source: ft``), the contact point is stop - radius * normal.
5. Retract (``path``: back along the followed path to the first waypoint; ``up``: straight up
   to the first waypoint's height), asynchronous and watched like the move itself.

Frames: the task's world (table) frame sits in the robot base frame at ``table_in_base``
(position m, roll/pitch/yaw rad); tool orientation is held constant (``tool_rotvec`` in the
base frame, default: the orientation found at connect).

Tested against stand-in RTDE classes (tests/test_ur_driver.py) and the real ur_rtde module's
refused connection only, not against a robot or URSim: see docs/ur.md before commissioning.
"""

from __future__ import annotations

import contextlib
import json
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pydantic
from pydantic import BaseModel, ConfigDict, Field
from scipy.spatial.transform import Rotation

from actsense.engine.errors import ActsenseError, BackendError, ConfigError, SpecError
from actsense.engine.link.drivers.base import Contact, Driver, DriverInfo, DriverLimits, MoveResult

INSTALL_HINT = "pip install 'actsense[ur]'"

# RTDE safety_mode values (UR RTDE guide: "safety_mode")
SAFETY_MODES = {
    1: "normal",
    2: "reduced",
    3: "protective stop",
    4: "recovery",
    5: "safeguard stop",
    6: "system emergency stop",
    7: "robot emergency stop",
    8: "violation",
    9: "fault",
    10: "validate joint id",
    11: "undefined safety mode",
    12: "automatic mode safeguard stop",
    13: "system three position enabling stop",
}
_OK_MODES = {1, 2}
_EMERGENCY_MODES = {6, 7, 8, 9}  # an emergency stop, a violation or a fault: no remote reset
ROBOT_STATUS_POWER_ON, ROBOT_STATUS_PROGRAM_RUNNING = 0x1, 0x2


# ------------------------------------------------------------------ configuration


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


Vec3 = tuple[float, float, float]


class FramePose(_Model):
    """A frame in the robot base: position (m) and roll, pitch, yaw (rad, extrinsic x-y-z)."""

    position: Vec3 = (0.0, 0.0, 0.0)
    rpy: Vec3 = (0.0, 0.0, 0.0)


class EnvelopeConfig(_Model):
    low: Vec3 = Field(description="m, world: the lowest corner the probe centre may reach")
    high: Vec3 = Field(description="m, world: the highest corner")


class URConfig(_Model):
    """The UR driver's settings (a YAML/JSON file, or CLI flags; flags win)."""

    robot_ip: str = Field(description="the controller's address")
    model: str = Field("UR", description="robot model for the handshake, e.g. UR5e")
    rtde_frequency: float = Field(
        -1.0, description="RTDE frequency, Hz (-1: the controller's default, 500 on e-Series)"
    )
    control_hz: float = Field(125.0, gt=0, le=1000, description="polling rate of contact, force and safety, Hz")
    watchdog_hz: float = Field(10.0, gt=0, description="RTDE watchdog minimum kick frequency, Hz")
    probe_radius: float = Field(gt=0, description="m, the probe sphere")
    tcp_offset: tuple[float, float, float, float, float, float] | None = Field(
        None,
        description="flange -> probe centre as a UR pose [x, y, z, rx, ry, rz] (m, rotation vector); "
        "None keeps the controller's TCP",
    )
    table_in_base: FramePose = Field(default_factory=FramePose, description="the world (table) frame in the robot base")
    tool_rotvec: Vec3 | None = Field(
        None,
        description="tool orientation held during moves, base frame rotation vector; None = the orientation at connect",
    )
    envelope: EnvelopeConfig
    table_z: float = Field(0.0, description="m, world: the table surface")
    max_speed: float = Field(0.25, gt=0, le=1.0, description="m/s, the fastest segment speed accepted")
    max_force: float = Field(30.0, gt=0, description="N, the highest guard threshold accepted")
    max_move_s: float = Field(60.0, gt=0, description="s, the longest move accepted")
    transit_speed: float = Field(0.1, gt=0, description="m/s, transit to the first waypoint, retract, home")
    acceleration: float = Field(0.5, gt=0, le=5.0, description="m/s^2, moveL acceleration")
    stop_deceleration: float = Field(5.0, gt=0, le=20.0, description="m/s^2, stopL deceleration at contact / stop")
    force_sign: Literal[1, -1] = Field(
        1,
        description="+1: getActualTCPForce is the force on the tool (points out "
        "of the touched surface); -1: the force the tool exerts",
    )
    min_normal_force: float = Field(
        1.0,
        ge=0,
        description="N: below it the wrench gives no direction and the "
        "normal is taken as the reversed motion (normal_source model)",
    )
    settle_s: float = Field(0.5, ge=0, description="s to wait for the arm to come to rest after a stop")
    start_slack: float = Field(
        0.005,
        ge=0,
        le=0.02,
        description="m: how far outside the envelope the arm may "
        "already be (a stop's overshoot) and still move back in",
    )
    home: Vec3 | None = Field(None, description="m, world: the home position (default: envelope centre, top)")
    signal_inputs: dict[int, str] = Field(
        default_factory=dict,
        description="standard digital input -> operator signal raised when it goes high, "
        "e.g. {0: stop_search} (a button wired to DI0)",
    )

    @pydantic.model_validator(mode="after")
    def _check(self) -> URConfig:
        lo, hi = np.array(self.envelope.low), np.array(self.envelope.high)
        if np.any(lo >= hi):
            raise ValueError("envelope: every low must be below its high")
        if self.transit_speed > self.max_speed:
            raise ValueError(f"transit_speed {self.transit_speed} m/s exceeds max_speed {self.max_speed} m/s")
        return self


def load_config(path: str | Path | None, overrides: dict[str, Any]) -> URConfig:
    """The file (YAML or JSON) merged with the non-None ``overrides`` (CLI flags); every problem
    as ``file:line:col: message`` (SpecError)."""
    from actsense.engine.spec.diagnostics import Diagnostic, pydantic_errors_to_diagnostics
    from actsense.engine.spec.yamlio import Marks, load_yaml

    if path is not None:
        loaded = load_yaml(path)
        data, marks, file = loaded.data, loaded.marks, loaded.file
        if not isinstance(data, dict):
            raise SpecError(
                [Diagnostic(file, 1, 1, "error", "a UR driver configuration holds a mapping (robot_ip, ...)")]
            )
    else:
        data, marks, file = {}, Marks("<flags>"), "<flags>"
    data = {**data, **{k: v for k, v in overrides.items() if v is not None}}
    try:
        return URConfig.model_validate(data)
    except pydantic.ValidationError as exc:
        diags = pydantic_errors_to_diagnostics(exc, marks, file, model=URConfig)
        if path is None:  # name the flag that gives a missing field
            diags = [Diagnostic(d.file, d.line, d.col, d.severity, _flag_hint(d.message), d.path) for d in diags]
        raise SpecError(diags) from None


_FLAGS = {"robot_ip": "--robot-ip", "probe_radius": "--ur-probe-radius", "envelope": "--ur-envelope"}


def _flag_hint(message: str) -> str:
    for key, flag in _FLAGS.items():
        if message == f"missing required key '{key}'":
            return f"the ur driver needs {flag} (or {key} in --ur-config FILE)"
    return message


# ------------------------------------------------------------------ frames


@dataclass(frozen=True)
class Frames:
    """world (table) <-> robot base. ``R`` (3, 3), ``t`` (3,): p_base = R @ p_world + t."""

    R: np.ndarray
    t: np.ndarray

    @classmethod
    def from_config(cls, pose: FramePose) -> Frames:
        return cls(Rotation.from_euler("xyz", pose.rpy).as_matrix(), np.asarray(pose.position, dtype=float))

    def to_base(self, p: np.ndarray) -> np.ndarray:
        """(…, 3) world points -> base points."""
        return np.asarray(p, dtype=float) @ self.R.T + self.t

    def to_world(self, p: np.ndarray) -> np.ndarray:
        """(…, 3) base points -> world points."""
        return (np.asarray(p, dtype=float) - self.t) @ self.R

    def vector_to_world(self, v: np.ndarray) -> np.ndarray:
        """(…, 3) base vectors (forces, torques) -> world vectors."""
        return np.asarray(v, dtype=float) @ self.R


# ------------------------------------------------------------------ the RTDE modules


@dataclass
class RTDEModules:
    """The constructors of the three ur_rtde interfaces (tests pass stand-ins)."""

    control: Callable  # RTDEControlInterface(hostname, frequency)
    receive: Callable  # RTDEReceiveInterface(hostname, frequency)
    dashboard: Callable  # DashboardClient(hostname)


def import_rtde() -> RTDEModules:
    """The real ur_rtde interfaces, or a one-line error naming the extra."""
    try:
        import dashboard_client
        import rtde_control
        import rtde_receive
    except ImportError:
        raise ConfigError(f"the ur driver needs the ur-rtde package: {INSTALL_HINT}") from None
    return RTDEModules(
        rtde_control.RTDEControlInterface, rtde_receive.RTDEReceiveInterface, dashboard_client.DashboardClient
    )


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


@contextlib.contextmanager
def _native_stderr_muted():
    """Silence file descriptor 2 (what a C++ library writes) for the block."""
    try:
        saved = os.dup(2)
    except OSError:
        yield
        return
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


class _Fault(Exception):
    """A fault seen while moving: the motion is already stopped when it is raised."""


class _Aborted(Exception):
    pass


class _Contact(Exception):
    def __init__(self, why: str) -> None:
        super().__init__(why)
        self.why = why


# ------------------------------------------------------------------ the driver


class URDriver(Driver):
    """A UR arm with a spherical probe. ``rtde`` (stand-ins in tests) defaults to ur_rtde;
    ``monotonic`` / ``sleep`` default to the time module (tests drive a stand-in clock)."""

    def __init__(
        self,
        config: URConfig,
        rtde: RTDEModules | None = None,
        monotonic: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.config = config
        self.frames = Frames.from_config(config.table_in_base)
        self._now, self._sleep = monotonic, sleep
        self._lock = threading.RLock()  # RTDEControlInterface is not thread-safe
        self._stop_requested = threading.Event()
        self._closed = threading.Event()
        self._moving = False
        self._inputs_high: dict[int, bool] = {}
        rtde = rtde or import_rtde()
        self._rtde = rtde
        ip = config.robot_ip
        try:
            with _native_stderr_muted():  # ur_rtde prints its own "connect: ..." line; the error says it all
                self.rtde_c = rtde.control(ip, config.rtde_frequency)
                self.rtde_r = rtde.receive(ip, config.rtde_frequency)
        except RuntimeError as exc:
            raise BackendError(
                f"cannot connect to the UR controller at {ip}: {_one_line(exc)} (is the robot on, "
                "in remote control, and RTDE reachable on port 30004?)"
            ) from None
        with self._lock:
            if config.tcp_offset is not None and not self.rtde_c.setTcp(list(config.tcp_offset)):
                raise BackendError(f"UR controller at {ip} refused the TCP offset {list(config.tcp_offset)}")
            if not self.rtde_c.setWatchdog(config.watchdog_hz):
                raise BackendError(f"UR controller at {ip} refused to arm the RTDE watchdog")
            self.rtde_c.kickWatchdog()
        if config.tool_rotvec is not None:
            self.tool_rotvec = np.asarray(config.tool_rotvec, dtype=float)
        else:
            self.tool_rotvec = np.asarray(self.rtde_r.getActualTCPPose()[3:6], dtype=float)
        low, high = np.asarray(config.envelope.low, float), np.asarray(config.envelope.high, float)
        # the transit and the retract run at transit_speed; a contact waits up to settle_s at rest
        self._limits = DriverLimits(
            config.max_speed,
            config.max_force,
            config.max_move_s,
            low,
            high,
            config.table_z,
            transit_speed=config.transit_speed,
            retract_speed=config.transit_speed,
            overhead_s=config.settle_s,
        )
        self._home = (
            np.asarray(config.home, float)
            if config.home is not None
            else np.array([*(low[:2] + high[:2]) / 2.0, high[2]])
        )
        self._info = DriverInfo(
            model=config.model,
            driver="ur",
            probe_radius=config.probe_radius,
            limits=self._limits,
            capabilities=("guarded_move", "home", "wrench", "stop", "reset"),
            extra={"rtde_frequency": config.rtde_frequency, "control_hz": config.control_hz},
        )
        # between moves a kicker thread keeps the watchdog fed; it dies with this process
        self._kicker = threading.Thread(target=self._kick_loop, name="ur-watchdog", daemon=True)
        self._kicker.start()

    # ------------------------------------------------------------ the serve CLI (the driver registry's hooks)

    @staticmethod
    def add_arguments(parser) -> None:
        """The ur driver's `actsense serve` options."""
        add_arguments(parser)

    @classmethod
    def from_args(cls, args) -> URDriver:
        """The driver from the parsed `actsense serve --driver ur ...` options."""
        return cls(config_from_args(args))

    # ------------------------------------------------------------ facts

    @property
    def info(self) -> DriverInfo:
        return self._info

    def position(self) -> np.ndarray:
        """(3,) the probe centre now, world m."""
        return self.frames.to_world(np.asarray(self.rtde_r.getActualTCPPose()[:3], dtype=float))

    def safety_state(self) -> str:
        if self.rtde_r.isEmergencyStopped():
            return "emergency_stop"
        mode = int(self.rtde_r.getSafetyMode())
        if mode in _EMERGENCY_MODES:
            return "emergency_stop"
        if self.rtde_r.isProtectiveStopped() or mode not in _OK_MODES:
            return "protective_stop"
        return "ok"

    def signals(self) -> list[str]:
        """Operator signals: each configured digital input that went high since the last call."""
        if not self.config.signal_inputs:
            return []
        bits = int(self.rtde_r.getActualDigitalInputBits())
        out = []
        for k, name in sorted(self.config.signal_inputs.items()):
            high = bool(bits >> k & 1)
            if high and not self._inputs_high.get(k, False):
                out.append(name)
            self._inputs_high[k] = high
        return out

    def _safety_message(self) -> str:
        mode = int(self.rtde_r.getSafetyMode())
        return f"robot in {SAFETY_MODES.get(mode, 'unknown safety mode')} (safety mode {mode})"

    # ------------------------------------------------------------ checks

    def _check_path(
        self, here: np.ndarray, points: np.ndarray, speeds: np.ndarray, force_threshold: float | None
    ) -> str | None:
        """The driver-side check of a motion from ``here`` (3,) through the target ``points``
        (K, 3), world, at ``speeds`` (K,): why it is refused, or None. The targets must lie in the
        envelope with the probe sphere above the table (the box is convex: so do the segments);
        where the arm already is may be off by ``start_slack`` (a stop overshoots a little)."""
        c, lim = self.config, self._limits
        if not np.all(np.isfinite(points)) or not np.all(np.isfinite(speeds)) or not np.all(np.isfinite(here)):
            return "a waypoint, a speed or the robot's position is not a finite number"
        r = c.probe_radius
        slack = c.start_slack
        if (
            np.any(here < lim.envelope_low - slack)
            or np.any(here > lim.envelope_high + slack)
            or here[2] - r < lim.table_z - slack
        ):
            return (
                f"the probe is at ({here[0]:.4f}, {here[1]:.4f}, {here[2]:.4f}) m, outside the driver's envelope "
                f"{lim.envelope_low.tolist()} .. {lim.envelope_high.tolist()} (jog it inside first)"
            )
        for k, p in enumerate(points):
            if np.any(p < lim.envelope_low - 1e-9) or np.any(p > lim.envelope_high + 1e-9):
                return (
                    f"waypoint {k} ({p[0]:.4f}, {p[1]:.4f}, {p[2]:.4f}) m lies outside the driver's envelope "
                    f"{lim.envelope_low.tolist()} .. {lim.envelope_high.tolist()}"
                )
            if p[2] - r < lim.table_z - 1e-9:
                return f"waypoint {k} would take the probe sphere below the table (z {p[2]:.4f} m, radius {r} m)"
        if np.any(speeds <= 0) or np.any(speeds > lim.max_speed + 1e-12):
            return f"segment speeds {np.round(speeds, 4).tolist()} m/s outside (0, {lim.max_speed}]"
        if force_threshold is not None and not 0 < force_threshold <= lim.max_force:
            return f"force threshold {force_threshold} N outside (0, {lim.max_force}]"
        for k, p in enumerate(points):
            if not self.rtde_c.isPoseWithinSafetyLimits(self._pose(p)):
                return f"the controller's safety limits refuse waypoint {k} ({p[0]:.4f}, {p[1]:.4f}, {p[2]:.4f}) m"
        return None

    def _pose(self, p_world: np.ndarray) -> list[float]:
        """A UR TCP pose in the base frame for a probe-centre position in the world."""
        return [*map(float, self.frames.to_base(p_world)), *map(float, self.tool_rotvec)]

    def _ready(self) -> str | None:
        state = self.safety_state()
        if state != "ok":
            return self._safety_message()
        if not self.rtde_c.isConnected() or not self.rtde_r.isConnected():
            return "the RTDE connection to the controller is lost"
        status = int(self.rtde_r.getRobotStatus())
        if not status & ROBOT_STATUS_POWER_ON:
            return "the robot is not powered on"
        if not status & ROBOT_STATUS_PROGRAM_RUNNING:
            return "the RTDE control script is not running on the controller"
        return None

    # ------------------------------------------------------------ motion primitives

    def _kick_loop(self) -> None:
        period = 0.5 / self.config.watchdog_hz
        while not self._closed.wait(period):
            if self._moving:
                continue  # the move's own poll loop kicks
            with contextlib.suppress(Exception), self._lock:  # a dead link shows on the next move's checks
                self.rtde_c.kickWatchdog()

    def _stop_motion(self) -> None:
        # best effort: the controller's own safety system is the last word
        with contextlib.suppress(Exception), self._lock:
            self.rtde_c.stopL(self.config.stop_deceleration)

    def _follow(
        self,
        points_world: np.ndarray,
        speeds: np.ndarray,
        abort: threading.Event,
        guard: float | None,
        transit: bool = False,
    ) -> float:
        """Start one asynchronous moveL through ``points_world`` (M, 3) at ``speeds`` (M,) (the
        speed of the segment ending at each point) and watch it at ``control_hz``. ``guard``:
        force threshold N (contact detection on) or None (a retract). Returns the time it took;
        raises _Contact / _Aborted / _Fault with the arm stopped."""
        c = self.config
        refused = self._check_path(self.position(), points_world, np.asarray(speeds, float), guard)
        if refused:  # the driver's own check, again before every moveL (transit, path, retract, home)
            raise _Fault(f"ur driver refused the moveL: {refused}")
        path = [[*self._pose(p), float(v), c.acceleration, 0.0] for p, v in zip(points_world, speeds)]
        t0 = self._now()
        with self._lock:
            self._moving = True
            self.rtde_c.kickWatchdog()
            if not self.rtde_c.moveL(path, True):
                self._moving = False
                raise _Fault("the controller refused the moveL")
            if guard is not None:
                self.rtde_c.startContactDetection()
        expected = sum(
            float(np.linalg.norm(b - a)) / v
            for a, b, v in zip(np.vstack([self.position()[None], points_world])[:-1], points_world, speeds)
        )
        deadline = t0 + 2.0 * expected + 5.0
        period = 1.0 / c.control_hz
        seen_running = False
        try:
            while True:
                self._sleep(period)
                with self._lock:
                    self.rtde_c.kickWatchdog()
                if abort.is_set() or self._stop_requested.is_set():
                    self._stop_motion()
                    raise _Aborted()
                if self.rtde_r.isEmergencyStopped() or self.rtde_r.isProtectiveStopped():
                    self._stop_motion()
                    raise _Fault(self._safety_message())
                if not self.rtde_c.isConnected() or not self.rtde_r.isConnected():
                    raise _Fault("the RTDE connection to the controller was lost mid-move")
                if guard is not None:
                    with self._lock:
                        touched = self.rtde_c.readContactDetection()
                    force = float(np.linalg.norm(self.rtde_r.getActualTCPForce()[:3]))
                    if touched or force >= guard:
                        self._stop_motion()
                        why = "contact detection" if touched else f"force {force:.2f} N >= {guard} N"
                        raise (_Fault(f"unexpected contact during the transit ({why})") if transit else _Contact(why))
                with self._lock:  # the extended status covers moveL (the plain one only progress-reporting ops)
                    running = self.rtde_c.getAsyncOperationProgressEx().isAsyncOperationRunning()
                if running:
                    seen_running = True
                elif seen_running or float(np.linalg.norm(self.position() - points_world[-1])) < 1e-3:
                    return self._now() - t0
                if self._now() > deadline:
                    self._stop_motion()
                    raise _Fault(f"the move did not end within {deadline - t0:.1f} s")
        finally:
            if guard is not None:
                with contextlib.suppress(Exception), self._lock:
                    self.rtde_c.stopContactDetection()
            self._moving = False

    def _settle(self) -> None:
        """Wait (kicking the watchdog) until the TCP is at rest, at most ``settle_s``."""
        t_end = self._now() + self.config.settle_s
        while self._now() < t_end:
            speed = float(np.linalg.norm(self.rtde_r.getActualTCPSpeed()[:3]))
            if speed < 1e-3:
                return
            with self._lock:
                self.rtde_c.kickWatchdog()
            self._sleep(1.0 / self.config.control_hz)

    # ------------------------------------------------------------ the Driver interface

    def guarded_move(self, waypoints, speeds, force_threshold, retract, abort) -> MoveResult:
        c = self.config
        w = np.asarray(waypoints, dtype=float).reshape(-1, 3)
        v = np.asarray(speeds, dtype=float).reshape(-1)
        here = self.position()
        self._stop_requested.clear()

        def result(outcome, stop, travelled, t0, contact=None, message=""):
            return MoveResult(outcome, np.asarray(stop, float), float(travelled), self._now() - t0, contact, message)

        t_start = self._now()
        if len(w) < 2 or len(v) != len(w) - 1:
            return result(
                "faulted",
                here,
                0.0,
                t_start,
                message=f"{len(w)} waypoints need {max(len(w) - 1, 1)} speeds, got {len(v)}",
            )
        if retract not in ("path", "up"):
            return result("faulted", here, 0.0, t_start, message=f"retract '{retract}' is not path or up")
        refused = self._check_path(here, w, np.concatenate([[c.transit_speed], v]), force_threshold)
        if refused:
            return result("faulted", here, 0.0, t_start, message=f"ur driver refused the move: {refused}")
        not_ready = self._ready()
        if not_ready:
            return result("faulted", here, 0.0, t_start, message=not_ready)
        outward: float | None = None  # m along the path once the outward motion has ended (the retract's start)

        def stopped_at() -> tuple[np.ndarray, float]:
            """Where the arm is now and how far along the path it got: during the retract, the
            outward distance (the retract does not count), else the projection on the path."""
            pos = self.position()
            return pos, (_travelled(w, pos) if outward is None else outward)

        try:
            # 1. transit to the first waypoint, contact detection on (a contact there is a fault)
            if float(np.linalg.norm(w[0] - here)) > 1e-4:
                with self._lock:
                    self.rtde_c.zeroFtSensor()
                self._follow(w[:1], np.array([c.transit_speed]), abort, guard=force_threshold, transit=True)
            # 2. the guarded path
            with self._lock:
                self.rtde_c.zeroFtSensor()
            contact = None
            try:
                self._follow(w[1:], v, abort, guard=force_threshold)
                stop = self.position()
            except _Contact as hit:
                self._settle()
                stop = self.position()
                contact = self._contact(stop, w, hit.why)
            travelled = outward = _travelled(w, stop)
            # 3. retract
            back = _retract_path(w, stop, travelled, retract)
            if len(back):
                self._follow(back, np.full(len(back), c.transit_speed), abort, guard=None)
        except _Aborted:
            pos, along = stopped_at()
            phase = "during the retract" if outward is not None else "on request"
            return result("aborted", pos, along, t_start, message=f"stopped {phase}")
        except _Fault as f:
            self._stop_motion()
            pos, along = stopped_at()
            return result("faulted", pos, along, t_start, message=str(f))
        except RuntimeError as exc:  # ur_rtde reports a lost link or a controller error this way
            self._stop_motion()
            return result("faulted", here, 0.0, t_start, message=f"ur_rtde: {_one_line(exc)}")
        return result("contact" if contact else "no_contact", stop, travelled, t_start, contact)

    def _contact(self, stop: np.ndarray, w: np.ndarray, why: str) -> Contact:
        """The contact at rest: wrench (world) from the F/T reading, normal = unit force."""
        c = self.config
        raw = np.asarray(self.rtde_r.getActualTCPForce(), dtype=float)[:6]
        force = c.force_sign * self.frames.vector_to_world(raw[:3])
        torque = c.force_sign * self.frames.vector_to_world(raw[3:6])
        magnitude = float(np.linalg.norm(force))
        if magnitude >= max(c.min_normal_force, 1e-9) and np.isfinite(magnitude):
            normal, source = force / magnitude, "ft"
        else:  # the wrench gives no direction: the reversed motion of the segment the probe stopped on
            k = _segment_of(w, stop)
            d = w[k + 1] - w[k]
            normal, source = -d / np.linalg.norm(d), "model"
        return Contact(
            point=stop - c.probe_radius * normal,
            normal=normal,
            normal_source=source,
            wrench=np.concatenate([force, torque]),
        )

    def home(self, abort: threading.Event) -> MoveResult:
        c = self.config
        here = self.position()
        t0 = self._now()
        self._stop_requested.clear()
        refused = self._check_path(here, self._home[None], np.array([c.transit_speed]), None)
        if refused or self._ready():
            msg = refused and f"ur driver refused the home move: {refused}"
            return MoveResult("faulted", here, 0.0, 0.0, None, msg or self._ready() or "")
        try:
            with self._lock:
                self.rtde_c.zeroFtSensor()
            self._follow(self._home[None], np.array([c.transit_speed]), abort, guard=c.max_force, transit=True)
        except _Aborted:
            return MoveResult("aborted", self.position(), 0.0, self._now() - t0, None, "stopped on request")
        except _Fault as f:
            self._stop_motion()
            return MoveResult("faulted", self.position(), 0.0, self._now() - t0, None, str(f))
        except RuntimeError as exc:
            self._stop_motion()
            return MoveResult("faulted", here, 0.0, self._now() - t0, None, f"ur_rtde: {_one_line(exc)}")
        return MoveResult("no_contact", self.position(), float(np.linalg.norm(self._home - here)), self._now() - t0)

    def stop(self) -> None:
        self._stop_requested.set()
        self._stop_motion()

    def reset_protective_stop(self) -> None:
        state = self.safety_state()
        if state == "ok":
            return
        if state == "emergency_stop":
            raise BackendError(f"{self._safety_message()}: release it on the robot; it cannot be reset remotely")
        dash = self._rtde.dashboard(self.config.robot_ip)
        try:
            dash.connect()
            dash.closeSafetyPopup()
            dash.unlockProtectiveStop()
        except RuntimeError as exc:
            raise BackendError(f"dashboard server at {self.config.robot_ip}: {_one_line(exc)}") from None
        finally:
            with contextlib.suppress(Exception):
                dash.disconnect()
        with self._lock:
            self.rtde_c.reuploadScript()  # the control script stops on a protective stop
            self.rtde_c.setWatchdog(self.config.watchdog_hz)

    def close(self) -> None:
        self._closed.set()
        self._stop_motion()
        with self._lock:
            with contextlib.suppress(Exception):
                self.rtde_c.stopScript()
            for iface in (self.rtde_c, self.rtde_r):
                with contextlib.suppress(Exception):
                    iface.disconnect()


# ------------------------------------------------------------------ path geometry


def _segment_of(w: np.ndarray, p: np.ndarray) -> int:
    """Index of the segment of polyline ``w`` (K, 3) nearest to ``p``."""
    a, b = w[:-1], w[1:]
    d = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-18), 0.0, 1.0)
    dist = np.linalg.norm(a + t[:, None] * d - p, axis=1)
    return int(np.argmin(dist))


def _travelled(w: np.ndarray, p: np.ndarray) -> float:
    """m along polyline ``w`` up to the point nearest ``p``."""
    k = _segment_of(w, p)
    lengths = np.linalg.norm(np.diff(w, axis=0), axis=1)
    seg = w[k + 1] - w[k]
    t = float(np.clip((p - w[k]) @ seg / max(float(seg @ seg), 1e-18), 0.0, 1.0))
    return float(lengths[:k].sum() + t * lengths[k])


def _retract_path(w: np.ndarray, stop: np.ndarray, travelled: float, retract: str) -> np.ndarray:
    """(M, 3) the points of the retract from ``stop``: back along the path to w[0], or up."""
    if retract == "up":
        up = np.array([stop[0], stop[1], w[0][2]])
        return up[None] if float(np.linalg.norm(up - stop)) > 1e-6 else np.zeros((0, 3))
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(w, axis=0), axis=1))])
    passed = [k for k in range(len(w) - 1, -1, -1) if cum[k] < travelled - 1e-9]
    return w[passed] if passed else np.zeros((0, 3))


# ------------------------------------------------------------------ the CLI side


def add_arguments(parser) -> None:
    """The ur driver's flags for `actsense serve --driver ur`."""
    g = parser.add_argument_group("ur driver (--driver ur; pip install 'actsense[ur]')")
    g.add_argument("--robot-ip", help="the UR controller's address")
    g.add_argument("--ur-config", metavar="FILE", help="UR driver settings, YAML or JSON (see docs/ur.md); flags win")
    g.add_argument("--ur-model", help="robot model for the handshake, e.g. UR5e")
    g.add_argument("--ur-probe-radius", type=float, help="m, the probe sphere")
    g.add_argument(
        "--ur-table-in-base",
        metavar="X,Y,Z,ROLL,PITCH,YAW",
        help="the world (table) frame in the robot base: m and rad",
    )
    g.add_argument(
        "--ur-tcp-offset", metavar="X,Y,Z,RX,RY,RZ", help="flange -> probe centre, a UR pose (m, rotation vector)"
    )
    g.add_argument(
        "--ur-envelope", metavar="XLO,YLO,ZLO,XHI,YHI,ZHI", help="m, world: the box the probe centre may reach"
    )


def _floats(text: str | None, n: int, flag: str) -> list[float] | None:
    if text is None:
        return None
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise ConfigError(f"{flag}: expected {n} comma-separated numbers, got '{text}'") from None
    if len(vals) != n:
        raise ConfigError(f"{flag}: expected {n} comma-separated numbers, got {len(vals)}")
    return vals


def config_from_args(args) -> URConfig:
    """CLI flags (and --ur-config) -> URConfig."""
    table = _floats(getattr(args, "ur_table_in_base", None), 6, "--ur-table-in-base")
    env = _floats(getattr(args, "ur_envelope", None), 6, "--ur-envelope")
    overrides = {
        "robot_ip": getattr(args, "robot_ip", None),
        "model": getattr(args, "ur_model", None),
        "probe_radius": getattr(args, "ur_probe_radius", None),
        "tcp_offset": _floats(getattr(args, "ur_tcp_offset", None), 6, "--ur-tcp-offset"),
        "table_in_base": None if table is None else {"position": table[:3], "rpy": table[3:]},
        "envelope": None if env is None else {"low": env[:3], "high": env[3:]},
    }
    return load_config(getattr(args, "ur_config", None), overrides)


def build(args, rtde: RTDEModules | None = None) -> URDriver:
    """The driver for `actsense serve --driver ur ...` (the registry's entry point)."""
    config = config_from_args(args)
    return URDriver(config, rtde=rtde)


def describe(config: URConfig) -> str:
    return json.dumps(config.model_dump(), indent=2)


__all__ = [
    "ActsenseError",
    "Frames",
    "RTDEModules",
    "URConfig",
    "URDriver",
    "add_arguments",
    "build",
    "config_from_args",
    "import_rtde",
    "load_config",
]
