"""`actsense serve --driver physics`: the PyBullet force probe behind the wire protocol.

Its world comes from a task file, drawn exactly as `actsense run --backend physics` draws it
from the seed: the mesh, the table, the ground-truth pose ("truth" stream, or --true-pose / the
task's backend true_pose) and the F/T sensor's noise and bias ("sensor"); the physics settings
are the task's ``backend: {physics: ...}`` (their defaults otherwise). Each move's guard force
is the client's ``force_threshold``. Every new session restarts the world from the seed.
"""

from __future__ import annotations

from actsense.primitives.errors import ActsenseError

from .backend_driver import BackendDriver, limits_for_task
from .base import DriverInfo
from .sim import DEFAULT_MAX_FORCE, DEFAULT_MAX_MOVE_S


def physics_world(task, seed: int, true_pose: dict | None = None):
    """(true pose (6,), PhysicsBackend) for ``task`` and ``seed``, as an in-process physics run draws them."""
    from ...backends.physics import physics_factory
    from ...session import seeded_streams, true_pose_for

    spec = task.spec.backend
    streams = seeded_streams(seed)
    given = dict(true_pose or {})
    if not given and spec.kind in ("sim", "physics") and spec.body.true_pose is not None:
        given = {k: v for k, v in spec.body.true_pose.model_dump().items() if v is not None}
    pose = true_pose_for(task, given, streams["truth"])
    return pose, physics_factory(task)(task, pose, streams["sensor"])


class PhysicsDriver(BackendDriver):
    """The physics probe as a robot: envelope = the task's workspace grown by the probe radius;
    contact normals are force directions ("ft")."""

    def __init__(
        self,
        task,
        seed: int = 0,
        true_pose: dict | None = None,
        realtime: float = 0.0,
        max_force: float = DEFAULT_MAX_FORCE,
        max_move_s: float = DEFAULT_MAX_MOVE_S,
    ) -> None:
        self.task = task
        self.seed = int(seed)
        self.given_pose = true_pose
        pose, backend = physics_world(task, self.seed, true_pose)
        self.true_pose = pose
        info = DriverInfo(
            model=f"actsense PyBullet probe ({task.name}, seed {self.seed})",
            driver="physics",
            probe_radius=float(task.probe.radius),
            limits=limits_for_task(task, max_force, max_move_s),
            capabilities=("guarded_move", "home", "reset", "simulated", "sim_truth"),
            extra={"true_pose": [float(v) for v in pose], "friction": float(backend.settings.friction)},
        )
        super().__init__(backend, info, task.probe, realtime=realtime, normal_source="ft")

    def begin_session(self) -> None:
        """Restart the world from the seed (a fresh PyBullet client; the old one is closed)."""
        old = self.backend
        pose, self.backend = physics_world(self.task, self.seed, self.given_pose)
        self.true_pose = pose
        old.close()

    def guarded_move(self, waypoints, speeds, force_threshold, retract, abort, transit_speed=None):
        self.backend.force_threshold = float(force_threshold)  # the client's guard, checked by the server
        return super().guarded_move(waypoints, speeds, force_threshold, retract, abort, transit_speed)

    @classmethod
    def from_args(cls, args) -> PhysicsDriver:
        from ...loader import load_task

        if not getattr(args, "task", None):
            raise ActsenseError("--driver physics needs --task TASK.yaml (its world: mesh, table, physics settings)")
        task, _ = load_task(args.task, getattr(args, "set", None))
        # --realtime, --max-force, --max-move-s are the simulated drivers' options (driver sim's group)
        return cls(
            task,
            seed=args.seed,
            true_pose=getattr(args, "true_pose_dict", None),
            realtime=getattr(args, "realtime", 0.0),
            max_force=getattr(args, "max_force", DEFAULT_MAX_FORCE),
            max_move_s=getattr(args, "max_move_s", DEFAULT_MAX_MOVE_S),
        )
