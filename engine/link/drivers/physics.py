"""`actsense serve --driver physics`: the PyBullet force probe behind the wire protocol.

Its world comes from a task file, drawn exactly as `actsense run --backend physics` draws it
from the seed: the mesh, the table, the ground-truth pose ("truth" stream, or --true-pose / the
task's backend true_pose) and the F/T sensor's noise and bias ("sensor"); the physics settings
are the task's ``backend: {physics: ...}`` (their defaults otherwise). Each move's guard force
is the client's ``force_threshold``. The world follows the run, as the simulator driver's does
(``SimDriver.begin_run``): a session of the run whose world the driver holds goes on in it; any
other starts from the seed, rebuilding that run's stored moves.
"""

from __future__ import annotations

from actsense.engine.link.drivers.sim import SimDriver, world_backend


def physics_world(task, seed: int, true_pose: dict | None = None):
    """(true pose (6,), PhysicsBackend) for ``task`` and ``seed``, as an in-process physics run draws them."""
    return world_backend(task, seed, true_pose, "physics", ("sim", "physics"))


class PhysicsDriver(SimDriver):
    """The physics probe as a robot: envelope = the task's workspace grown by the probe radius;
    contact normals are force directions ("ft"). Options: driver sim's (--realtime,
    --max-force, --max-move-s)."""

    name = "physics"
    label = "actsense PyBullet probe"
    normal_source = "ft"
    world = staticmethod(physics_world)
    add_arguments = None  # its options are driver sim's group, which `serve` adds already

    def extra(self, backend) -> dict:
        return {"friction": float(backend.settings.friction)}

    def guarded_move(self, waypoints, speeds, force_threshold, retract, abort, transit_speed=None):
        self.backend.force_threshold = float(force_threshold)  # the client's guard, checked by the server
        return super().guarded_move(waypoints, speeds, force_threshold, retract, abort, transit_speed)
