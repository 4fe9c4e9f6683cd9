"""The physics probe: a sphere driven by a position controller in PyBullet, with a wrist F/T sensor.

What a real force probe does, in a world we did not write (Bullet's contact solver):

* The probe is a rigid sphere (the task's radius, ``probe_mass`` kg, rotation locked as on a
  robot flange) driven along each guarded segment by a PD position controller with velocity
  feed-forward at ``control_rate`` Hz; its reference moves at the segment's speed.
* The simulated F/T sensor sums every contact's normal force and both friction forces acting on
  the probe (Coulomb friction ``friction`` = mu, contacts softened by ``contact_stiffness`` and
  ``contact_damping``), then adds a per-run bias and per-sample noise from the sensor stream.
* A guarded move stops when the sensed force exceeds ``force_threshold``: the reference freezes
  where the probe is, the controller brings it to rest, and the observation is what a robot
  computes: ``stop`` where it came to rest, ``normal`` the unit mean force measured while
  stopping, ``point = stop - radius * normal``.
* Far from the part the probe is in free flight: the controller tracks its reference exactly
  (no contact force, the velocity feed-forward cancels the lag), so the probe is advanced along
  the segment by Bullet's own closest-point query (conservative advancement) and stepped at the
  control rate only within ``approach_margin`` of the part. ``fast_forward=False`` steps all the
  way (same physics, slower; the benchmark compares them).

The object is a static concave triangle mesh (GEOM_FORCE_CONCAVE_TRIMESH: the part's own
surface, no convex hull) fixed on the table; with ``object_mass`` it is a free body (Bullet
cannot move a concave mesh, so a free part collides through a V-HACD convex decomposition) and
every observation records how far it has moved.
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
from dataclasses import dataclass, field

import numpy as np
from actsense.primitives.actions import GuardedMove, Observation, Probe, Workspace
from actsense.primitives.errors import WorkspaceError
from actsense.primitives.object_model import ObjectModel
from actsense.primitives.transforms import pose_matrices

from actsense.engine.errors import BackendError, ConfigError
from actsense.engine.backends.base import ProbeBackend

INSTALL_HINT = "the physics backend needs PyBullet: pip install 'actsense[physics]'"


def import_pybullet():
    """The pybullet module, or a one-line ConfigError naming the extra to install.

    PyBullet's C code prints its build banner ("pybullet build time: ...") on import, straight to
    the process's file descriptors, past sys.stdout and sys.stderr: both descriptors point at
    /dev/null while it is imported, so a run's output and a pipe's stay the user's."""
    try:
        with _quiet_fds():
            import pybullet
    except ImportError:
        raise ConfigError(INSTALL_HINT) from None
    return pybullet


class _quiet_fds:
    """File descriptors 1 and 2 on /dev/null inside the block (C code's prints included)."""

    def __enter__(self):
        import sys

        self.saved = []
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError, AttributeError):
                pass
        devnull = os.open(os.devnull, os.O_WRONLY)
        try:
            for fd in (1, 2):
                try:
                    self.saved.append((fd, os.dup(fd)))
                except OSError:  # closed: nothing to silence
                    continue
                os.dup2(devnull, fd)
        finally:
            os.close(devnull)

    def __exit__(self, *exc):
        for fd, copy in self.saved:
            os.dup2(copy, fd)
            os.close(copy)


@dataclass(frozen=True)
class PhysicsSettings:
    """The physics probe's cell (defaults: a UR-class arm with a wrist F/T sensor, a steel ball tip).

    friction          : Coulomb mu between tip and part
    contact_stiffness : N/m of the contact (tip, part, flange compliance in series)
    contact_damping   : N s/m of the contact
    force_threshold   : N; the guarded move stops above it
    force_noise       : N std per axis and sample of the F/T sensor
    force_bias        : N std of the sensor's per-run bias (drawn once per backend, per axis)
    position_noise    : m std of the robot's reported stop position (repeatability)
    control_rate      : Hz of the position controller and the sensor
    probe_mass        : kg, effective mass of the probe the controller moves
    controller_bandwidth : Hz, natural frequency of the critically damped PD controller
    approach_margin   : m; closer than this to the part the probe is stepped at control_rate
    settle_time       : s, at most this long to bring the probe to rest after the threshold
    rest_speed        : m/s; the probe is at rest below this speed
    object_mass       : kg; None fixes the part on the table, a number makes it free
    fast_forward      : advance free flight by closest-point queries (False: step everywhere)
    """

    friction: float = 0.3
    contact_stiffness: float = 2.0e4
    contact_damping: float = 200.0
    force_threshold: float = 2.0
    force_noise: float = 0.05
    force_bias: float = 0.05
    position_noise: float = 5.0e-5
    control_rate: float = 1000.0
    probe_mass: float = 0.5
    controller_bandwidth: float = 10.0
    approach_margin: float = 0.002
    settle_time: float = 0.2
    rest_speed: float = 5e-4
    object_mass: float | None = None
    fast_forward: bool = True

    @property
    def dt(self) -> float:
        return 1.0 / self.control_rate

    def max_compression(self, speed: float) -> float:
        """m, the stated bound on how far a stop can be pressed into the part at ``speed``: the
        threshold force's compression plus the kinetic energy of the probe taken up by the
        contact spring, plus one control period of travel (the detection lag)."""
        k, m = self.contact_stiffness, self.probe_mass
        return self.force_threshold / k + speed * np.sqrt(m / k) + speed * self.dt + 1e-4


@dataclass
class TouchTrace:
    """Diagnostics of one guarded move (for tests and the benchmark)."""

    steps: int = 0
    skipped_m: float = 0.0
    forces: list = field(default_factory=list)  # (3,) true (noise-free) force at the stop samples
    contact_time: float = 0.0


class PhysicsBackend(ProbeBackend):
    """A force probe in PyBullet touching ``model`` resting in ``true_pose`` (6-vector, world).

    One p.DIRECT client per backend, disconnected on ``close()``.
    """

    capabilities = frozenset({"simulated"})

    def __init__(
        self,
        model: ObjectModel,
        true_pose: np.ndarray,
        probe: Probe,
        workspace: Workspace,
        rng: np.random.Generator,
        settings: PhysicsSettings | None = None,
        home_position: np.ndarray | None = None,
    ) -> None:
        self.p = import_pybullet()
        self.model = model
        self.true_pose = np.asarray(true_pose, dtype=float)
        self.probe = probe
        self.workspace = workspace
        self.rng = rng
        self.settings = s = settings or PhysicsSettings()
        if home_position is None:
            home_position = np.array([*(workspace.low[:2] + workspace.high[:2]) / 2.0, workspace.high[2]])
        self.home_position = np.asarray(home_position, dtype=float)
        self.position = self.home_position.copy()
        self.bias = rng.normal(scale=s.force_bias, size=3) if s.force_bias > 0 else np.zeros(3)
        #: N, the guard of the next moves (a robot link sets it per move); settings.force_threshold
        self.force_threshold = float(s.force_threshold)
        self.last_trace = TouchTrace()
        self.object_displacement = 0.0
        self._tmp: list[str] = []
        self._now: tuple[np.ndarray, np.ndarray] | None = None  # (x, v) after the last step or placement
        p = self.p
        self.cid = p.connect(p.DIRECT)
        if self.cid < 0:
            raise BackendError("PyBullet: cannot open a DIRECT physics client")
        try:
            self._build_world()
        except Exception:
            self.close()
            raise

    # ------------------------------------------------------------------ world

    def _build_world(self) -> None:
        p, s, c = self.p, self.settings, self.cid
        p.setTimeStep(s.dt, physicsClientId=c)
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        p.setPhysicsEngineParameter(numSolverIterations=50, physicsClientId=c)
        T = pose_matrices(self.true_pose[None])[0]
        self._R, self._t = T[:3, :3], T[:3, 3]
        quat = self._quaternion(self._R)
        mesh = self.model.mesh
        if s.object_mass is None:
            shape = p.createCollisionShape(
                p.GEOM_MESH,
                vertices=mesh.vertices.tolist(),
                indices=mesh.faces.reshape(-1).astype(int).tolist(),
                flags=p.GEOM_FORCE_CONCAVE_TRIMESH,
                physicsClientId=c,
            )
            mass = 0.0
        else:
            shape = self._convex_parts(mesh)
            mass = float(s.object_mass)
        if shape < 0:
            raise BackendError("PyBullet refused the part's collision mesh")
        self.obj = p.createMultiBody(
            mass, shape, basePosition=self._t.tolist(), baseOrientation=quat, physicsClientId=c
        )
        # the table: a large thin static box whose top is the table surface
        table = p.createCollisionShape(p.GEOM_BOX, halfExtents=[5.0, 5.0, 0.05], physicsClientId=c)
        self.table = p.createMultiBody(
            0.0, table, basePosition=[0, 0, self.workspace.table_z - 0.05], physicsClientId=c
        )
        sphere = p.createCollisionShape(p.GEOM_SPHERE, radius=self.probe.radius, physicsClientId=c)
        self.ball = p.createMultiBody(s.probe_mass, sphere, basePosition=self.home_position.tolist(), physicsClientId=c)
        # Bullet combines friction by product: the tip carries 1, the part and table carry mu
        for body, mu in ((self.obj, s.friction), (self.table, s.friction), (self.ball, 1.0)):
            p.changeDynamics(
                body,
                -1,
                lateralFriction=mu,
                spinningFriction=0.0,
                rollingFriction=0.0,
                restitution=0.0,
                contactStiffness=s.contact_stiffness,
                contactDamping=s.contact_damping,
                physicsClientId=c,
            )
        # the flange holds the tip's orientation: lock rotation through a huge inertia, no damping
        p.changeDynamics(
            self.ball,
            -1,
            localInertiaDiagonal=[1e6, 1e6, 1e6],
            linearDamping=0.0,
            angularDamping=0.0,
            physicsClientId=c,
        )
        if s.object_mass is not None:
            p.changeDynamics(self.obj, -1, linearDamping=0.0, angularDamping=0.0, physicsClientId=c)
        omega = 2.0 * np.pi * s.controller_bandwidth
        self.kp = s.probe_mass * omega**2
        self.kd = 2.0 * s.probe_mass * omega
        self.obj_start = self._object_pose()

    def _convex_parts(self, mesh) -> int:
        """A free part: V-HACD convex decomposition of the mesh (Bullet moves convex shapes only)."""
        p, c = self.p, self.cid
        fd, src = tempfile.mkstemp(suffix=".obj")
        os.close(fd)
        out, logf = src[:-4] + "_vhacd.obj", src[:-4] + "_vhacd.log"
        self._tmp += [src, out, logf]
        mesh.export(src)
        p.vhacd(src, out, logf, resolution=200000, physicsClientId=c)
        return p.createCollisionShape(p.GEOM_MESH, fileName=out, physicsClientId=c)

    @staticmethod
    def _quaternion(R: np.ndarray) -> list[float]:
        """(x, y, z, w) of a rotation matrix."""
        from scipy.spatial.transform import Rotation

        return Rotation.from_matrix(R).as_quat().tolist()

    def _object_pose(self) -> np.ndarray:
        pos, _ = self.p.getBasePositionAndOrientation(self.obj, physicsClientId=self.cid)
        return np.asarray(pos)

    # ------------------------------------------------------------------ probe state

    def _place(self, x: np.ndarray, v: np.ndarray) -> None:
        p, c = self.p, self.cid
        p.resetBasePositionAndOrientation(self.ball, x.tolist(), [0, 0, 0, 1], physicsClientId=c)
        p.resetBaseVelocity(self.ball, v.tolist(), [0, 0, 0], physicsClientId=c)
        self._now = (np.asarray(x, dtype=float).copy(), np.asarray(v, dtype=float).copy())

    def _state(self) -> tuple[np.ndarray, np.ndarray]:
        p, c = self.p, self.cid
        x, _ = p.getBasePositionAndOrientation(self.ball, physicsClientId=c)
        v, _ = p.getBaseVelocity(self.ball, physicsClientId=c)
        return np.asarray(x), np.asarray(v)

    def _clearance(self, x: np.ndarray, reach: float) -> float:
        """Bullet's distance (m) from the probe sphere placed at x to the part (inf beyond reach)."""
        p, c = self.p, self.cid
        self._now = None  # the probe is moved for the query: re-read the state before a step
        p.resetBasePositionAndOrientation(self.ball, x.tolist(), [0, 0, 0, 1], physicsClientId=c)
        pts = p.getClosestPoints(self.ball, self.obj, reach, physicsClientId=c)
        return min((q[8] for q in pts), default=np.inf)

    def contact_force(self) -> np.ndarray:
        """(3,) N, the total contact force on the probe from the last step: normal forces along
        Bullet's normal on B (pointing at the probe) plus both friction forces."""
        p, c = self.p, self.cid
        f = np.zeros(3)
        for q in p.getContactPoints(bodyA=self.ball, physicsClientId=c):
            f += q[9] * np.asarray(q[7]) + q[10] * np.asarray(q[11]) + q[12] * np.asarray(q[13])
        return f

    def _sense(self, f_true: np.ndarray) -> np.ndarray:
        s = self.settings
        noise = self.rng.normal(scale=s.force_noise, size=3) if s.force_noise > 0 else 0.0
        return f_true + self.bias + noise

    def _step(self, x_ref: np.ndarray, v_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One control period: PD force with feed-forward and gravity compensation, one Bullet step.
        -> (position, velocity, true contact force)."""
        p, c = self.p, self.cid
        x, v = self._now if self._now is not None else self._state()
        u = self.kp * (x_ref - x) + self.kd * (v_ref - v)
        u[2] += self.settings.probe_mass * 9.81
        p.applyExternalForce(self.ball, -1, u.tolist(), x.tolist(), p.WORLD_FRAME, physicsClientId=c)
        p.stepSimulation(physicsClientId=c)
        self.last_trace.steps += 1
        x, v = self._now = self._state()
        return x, v, self.contact_force()

    # ------------------------------------------------------------------ the guarded move

    def _check(self, move: GuardedMove) -> None:
        self.workspace.check(move)
        floor = self.workspace.table_z + self.probe.radius - 1e-9
        if np.any(move.waypoints[:, 2] < floor):
            raise WorkspaceError(f"motion '{move.label}' would take the probe below the table surface")

    def _guard(self, x: np.ndarray, move: GuardedMove) -> None:
        """The probe's actual position stays inside the workspace (a pushed probe is stopped)."""
        tol = 0.002
        if (
            np.any(x < self.workspace.low - tol)
            or np.any(x > self.workspace.high + tol)
            or x[2] < self.workspace.table_z + self.probe.radius - tol
        ):
            raise WorkspaceError(
                f"motion '{move.label}': the probe was pushed out of the workspace to "
                f"({x[0]:.4f}, {x[1]:.4f}, {x[2]:.4f}) m; stopped"
            )

    def execute(self, move: GuardedMove) -> Observation:
        self._check(move)
        s = self.settings
        self.last_trace = TouchTrace()
        transit = float(np.linalg.norm(move.waypoints[0] - self.position)) / self.probe.transit_speed
        # the transit to the first waypoint happens above the parts; the probe waits there at rest
        self._place(move.waypoints[0], np.zeros(3))
        travelled = 0.0
        thr = self.force_threshold
        for k, (a, b) in enumerate(move.segments):
            length = float(np.linalg.norm(b - a))
            if length <= 0.0:
                continue
            d = (b - a) / length
            speed = float(move.speeds[k])
            vel = speed * d
            along = 0.0  # the reference's distance from a
            x, v = a.copy(), vel.copy()
            stepping = False
            while along < length:
                if s.fast_forward and not stepping:
                    gap = self._clearance(a + along * d, length - along + s.approach_margin)
                    if gap > s.approach_margin:
                        # the clearance falls by at most the distance moved: after the jump it is
                        # still >= margin / 2 (never a Zeno chain of ever smaller jumps)
                        jump = min(gap - 0.5 * s.approach_margin, length - along)
                        along += jump
                        self.last_trace.skipped_m += jump
                        if along >= length:
                            break
                        continue
                    stepping = True
                    x, v = a + along * d, vel.copy()
                    self._place(x, v)
                elif not stepping:
                    stepping = True
                    self._place(a + along * d, vel)
                along = min(along + speed * s.dt, length)
                x, v, f = self._step(a + along * d, vel if along < length else np.zeros(3))
                self._guard(x, move)
                z = self._sense(f)
                if np.linalg.norm(z) > thr:
                    return self._stop(move, x, z, f, travelled + float(np.clip((x - a) @ d, 0.0, length)), transit)
                # back into free flight when the part is out of reach again (a near miss)
                if (
                    s.fast_forward
                    and np.linalg.norm(f) == 0.0
                    and self.last_trace.steps % 20 == 0
                    and self._clearance(x, 2 * s.approach_margin) > 1.5 * s.approach_margin
                ):
                    along = float(np.clip((x - a) @ d, along - speed * s.dt, length))
                    stepping = False
                    self._place(x, vel)
            # the segment's end: the controller carries the probe onto the next segment
            travelled += length
        self.position = move.rest_position()
        self._place(self.position, np.zeros(3))
        return Observation(
            False,
            move.waypoints[-1].copy(),
            None,
            None,
            travelled,
            transit + move.duration(self.probe),
            info=self._info(),
        )

    def _stop(
        self, move: GuardedMove, x: np.ndarray, z: np.ndarray, f: np.ndarray, travelled: float, transit: float
    ) -> Observation:
        """The threshold fired at x: freeze the reference there, bring the probe to rest."""
        s = self.settings
        hold = x.copy()
        sensed, true = [z], [f]
        t = 0.0
        while t < s.settle_time:
            x, v, f = self._step(hold, np.zeros(3))
            self._guard(x, move)
            t += s.dt
            z = self._sense(f)
            if np.linalg.norm(z) > 0.5 * self.force_threshold:
                sensed.append(z)
                true.append(f)
            if np.linalg.norm(v) < s.rest_speed and t > 0.01:
                break
        self.last_trace.forces = true
        self.last_trace.contact_time = t
        force = np.mean(sensed, axis=0)
        normal = force / np.linalg.norm(force)
        stop = x + (self.rng.normal(scale=s.position_noise, size=3) if s.position_noise > 0 else 0.0)
        point = stop - self.probe.radius * normal
        exec_time = transit + move.duration(self.probe, travelled) + t
        self.position = move.rest_position(travelled)
        self._place(self.position, np.zeros(3))
        info = self._info()
        info["force_n"] = np.round(force, 4).tolist()  # the mean sensed force while stopping (N, world)
        return Observation(True, stop, point, normal, travelled, exec_time, info=info)

    def describe(self) -> dict:
        """Every ``PhysicsSettings`` field (friction mu, contact stiffness N/m and damping N s/m,
        force threshold N, force noise and bias N, position noise m, control rate Hz, ...), the
        guard in force (N), the sensor bias drawn for this run (N, world) and the home (world m)."""
        return {
            "kind": "physics",
            "settings": {
                **dataclasses.asdict(self.settings),
                "guard_force_threshold": float(self.force_threshold),
                "force_bias_drawn": np.asarray(self.bias, dtype=float).tolist(),
                "home_position": self.home_position.tolist(),
            },
        }

    def _info(self) -> dict:
        info = {"steps": self.last_trace.steps}
        if self.settings.object_mass is not None:
            self.object_displacement = float(np.linalg.norm(self._object_pose() - self.obj_start))
            info["object_moved_m"] = round(self.object_displacement, 6)
        return info

    def home(self) -> float:
        dt = float(np.linalg.norm(self.home_position - self.position)) / self.probe.transit_speed
        self.position = self.home_position.copy()
        if self.cid is not None:
            self._place(self.position, np.zeros(3))
        return dt

    def close(self) -> None:
        if getattr(self, "cid", None) is not None:
            try:
                self.p.disconnect(physicsClientId=self.cid)
            except self.p.error:  # the client is already gone
                self.cid = None
            self.cid = None
        for f in self._tmp:
            try:
                os.unlink(f)
            except OSError:
                pass
        self._tmp = []


def settings_from_spec(spec) -> PhysicsSettings:
    """PhysicsSettings from a PhysicsBackendSpec (engine/spec/models.py); None gives the defaults."""
    if spec is None:
        return PhysicsSettings()
    names = PhysicsSettings.__dataclass_fields__
    return PhysicsSettings(**{k: v for k, v in spec.model_dump().items() if k in names})


def physics_factory(task, spec=None):
    """backend_factory(task, true_pose, rng) -> PhysicsBackend with the task's physics settings
    (``spec``, else the task's own ``backend: {physics: ...}``, else the defaults)."""
    import_pybullet()  # fail now, in one line, rather than at the first run
    if spec is None and task.spec.backend.kind == "physics":
        spec = task.spec.backend.body
    settings = settings_from_spec(spec)

    def factory(task, true_pose, rng):
        if true_pose is None:
            raise BackendError("the physics backend simulates a part: it needs a true pose")
        return PhysicsBackend(
            task.object_model,
            true_pose,
            task.probe,
            task.workspace,
            rng,
            settings,
            home_position=task.workspace.home_position(),
        )

    return factory
