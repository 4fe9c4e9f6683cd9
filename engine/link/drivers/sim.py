"""`actsense serve --driver sim`: the in-process simulator behind the wire protocol.

Its world comes from a task file, drawn exactly as `actsense run` draws it from the seed: the
mesh, the table, the ground-truth pose (the "truth" stream, or --true-pose / the task's
backend.sim.true_pose) and the sensor-noise stream ("sensor"). So a run over loopback makes
the same observations, and reaches the same estimate, as the in-process run with the same seed.
Every new session restarts the world from the seed (each run is reproducible on its own).
"""

from __future__ import annotations


from actsense.primitives.errors import ActsenseError

from ...backends.sim import SimBackend
from ...spec import SimBackendSpec
from .backend_driver import BackendDriver, limits_for_task
from .base import DriverInfo

DEFAULT_MAX_FORCE = 50.0  # N
DEFAULT_MAX_MOVE_S = 600.0  # s


def sim_world(task, seed: int, true_pose: dict | None = None):
    """(true pose (6,), SimBackend) for ``task`` and ``seed``, drawn as an in-process sim run draws them."""
    from ...session import seeded_streams, sim_backend, true_pose_for

    backend_spec = task.spec.backend
    streams = seeded_streams(seed)
    given = dict(true_pose or {})
    if backend_spec.kind == "sim":
        if not given and backend_spec.body.true_pose is not None:
            given = {k: v for k, v in backend_spec.body.true_pose.model_dump().items() if v is not None}
        pose = true_pose_for(task, given, streams["truth"])
        return pose, sim_backend(task, pose, streams["sensor"])
    sim = SimBackendSpec()  # a task written for a robot: the simulator's default sensor model
    pose = true_pose_for(task, given, streams["truth"])
    return pose, SimBackend(
        task.object_model,
        pose,
        task.probe,
        task.workspace,
        streams["sensor"],
        point_noise=sim.point_noise,
        normal_noise=sim.normal_noise,
        false_negative_rate=sim.false_negative_rate,
        grazing_angle=sim.grazing_angle,
        home_position=task.workspace.home_position(),
    )


class SimDriver(BackendDriver):
    """The simulator as a robot. Its envelope is the task's workspace grown by the probe radius
    (so the probe centre may go exactly where the task's workspace allows), above the table."""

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
        pose, backend = sim_world(task, self.seed, true_pose)
        self.true_pose = pose
        limits = limits_for_task(task, max_force, max_move_s)
        info = DriverInfo(
            model=f"actsense simulator ({task.name}, seed {self.seed})",
            driver="sim",
            probe_radius=float(task.probe.radius),
            limits=limits,
            capabilities=("guarded_move", "home", "reset", "simulated", "sim_truth"),
            extra={"true_pose": [float(v) for v in pose]},
        )
        super().__init__(backend, info, task.probe, realtime=realtime, normal_source="sim")

    def begin_session(self) -> None:
        """Restart the world from the seed: the same run, whoever connects and whenever."""
        pose, self.backend = sim_world(self.task, self.seed, self.given_pose)
        self.true_pose = pose

    # ------------------------------------------------------------ `actsense serve` options

    @staticmethod
    def add_arguments(parser) -> None:
        g = parser.add_argument_group("driver sim")
        g.add_argument(
            "--realtime",
            type=float,
            default=0.0,
            metavar="FACTOR",
            help="sim: a move takes FACTOR x its simulated duration of wall time (default 0: at once)",
        )
        g.add_argument(
            "--max-move-s",
            type=float,
            default=DEFAULT_MAX_MOVE_S,
            help=f"sim: longest allowed path time, s (default {DEFAULT_MAX_MOVE_S:g})",
        )
        g.add_argument(
            "--max-force",
            type=float,
            default=DEFAULT_MAX_FORCE,
            help=f"sim: highest allowed force threshold, N (default {DEFAULT_MAX_FORCE:g})",
        )

    @classmethod
    def from_args(cls, args) -> "SimDriver":
        from ...loader import load_task

        if not getattr(args, "task", None):
            raise ActsenseError("--driver sim needs --task TASK.yaml (its world: mesh, table, ground truth)")
        task, _ = load_task(args.task, getattr(args, "set", None))
        return cls(
            task,
            seed=args.seed,
            true_pose=getattr(args, "true_pose_dict", None),
            realtime=getattr(args, "realtime", 0.0),
            max_force=getattr(args, "max_force", DEFAULT_MAX_FORCE),
            max_move_s=getattr(args, "max_move_s", DEFAULT_MAX_MOVE_S),
        )
