"""`actsense serve --driver sim`: the in-process simulator behind the wire protocol.

Its world comes from a task file, drawn exactly as `actsense run` draws it from the seed: the
mesh, the table, the ground-truth pose (the "truth" stream, or --true-pose / the task's
backend.sim.true_pose) and the sensor-noise stream ("sensor"). So a run over loopback makes
the same observations, and reaches the same estimate, as the in-process run with the same seed.

The world follows the run (``hello.run``), not the session: a session of the run whose world the
driver holds goes on in it; a session of another run, or without a run, starts the seed's world
afresh. A run whose world is gone (the server restarted, another run came between) gets it
rebuilt: the seed's world, then that run's moves as the server's store lists them (its journal),
re-simulated in order, each of which must give its stored result again (``rebuild``). With
``as_robot`` (``serve --as-robot``) the driver stands in for a robot: it announces neither
``simulated`` nor ``sim_truth``, and its one world runs on through every session and run, as a
physical one does (after a restart: the seed's world and every journaled move, in order).
"""

from __future__ import annotations


import threading

import numpy as np

from actsense.primitives.errors import ActsenseError

from actsense.engine.backends.table import BackendChoice, build_backend
from actsense.engine.backends.world import World
from actsense.engine.link.drivers.backend_driver import NOT_STARTED, BackendDriver, limits_for_task
from actsense.engine.link.drivers.base import DriverInfo

DEFAULT_MAX_FORCE = 50.0  # N
DEFAULT_MAX_MOVE_S = 600.0  # s
ROBOT = object()  # the key of the one world of a driver standing in for a robot (``as_robot``)


def world_backend(task, seed: int, true_pose: dict | None, kind: str, pose_kinds: tuple[str, ...]):
    """(true pose (6,), backend) of ``kind`` (``backends/table.py``) for ``task`` and ``seed``,
    drawn as an in-process run draws them (``backends.world.World``): the given DOFs, else the
    task's ``backend.<k>.true_pose`` for a backend of one of ``pose_kinds``, the rest by the seed."""
    world = World.draw(task, seed, true_pose, pose_kinds)
    return world.true_pose, build_backend(BackendChoice(kind), task, world)


def sim_world(task, seed: int, true_pose: dict | None = None):
    """(true pose (6,), SimBackend) for ``task`` and ``seed``, drawn as an in-process sim run draws
    them (a task written for a robot gets the simulator's default sensor model)."""
    return world_backend(task, seed, true_pose, "sim", ("sim",))


class SimDriver(BackendDriver):
    """The simulator as a robot. Its envelope is the task's workspace grown by the probe radius
    (so the probe centre may go exactly where the task's workspace allows), above the table.

    A simulated driver of another world (physics) overrides ``name``, ``label``,
    ``normal_source``, ``world`` and ``extra``."""

    name = "sim"
    label = "actsense simulator"
    normal_source = "sim"
    world = staticmethod(sim_world)

    def extra(self, backend) -> dict:
        """Driver-specific facts for the welcome besides the true pose."""
        return {}

    def __init__(
        self,
        task,
        seed: int = 0,
        true_pose: dict | None = None,
        realtime: float = 0.0,
        max_force: float = DEFAULT_MAX_FORCE,
        max_move_s: float = DEFAULT_MAX_MOVE_S,
        as_robot: bool = False,
    ) -> None:
        self.task = task
        self.as_robot = bool(as_robot)
        self._world_of: object = None  # the run whose world the driver holds (None: a session of its own)
        self.seed = int(seed)
        self.given_pose = true_pose
        pose, backend = self.world(task, self.seed, true_pose)
        self.true_pose = pose
        info = DriverInfo(
            model=f"{self.label} ({task.name}, seed {self.seed})",
            driver=self.name,
            probe_radius=float(task.probe.radius),
            limits=limits_for_task(task, max_force, max_move_s),
            capabilities=("guarded_move", "home", "reset") + (() if self.as_robot else ("simulated", "sim_truth")),
            extra={"true_pose": [float(v) for v in pose], **self.extra(backend)},
        )
        super().__init__(backend, info, task.probe, realtime=realtime, normal_source=self.normal_source)

    def begin_session(self) -> None:
        """Restart the world from the seed: the same run, whoever connects and whenever."""
        old = self.backend
        self.true_pose, self.backend = self.world(self.task, self.seed, self.given_pose)
        self._world_of = None
        old.close()

    def begin_run(self, run: str | None, moves) -> None:
        """Go on in the world of ``run`` when the driver holds it; else start the seed's world and
        rebuild that run's from the store's moves (``rebuild``). A standing-in robot keeps its one world."""
        key = ROBOT if self.as_robot else run
        if key is not None and key == self._world_of:
            return
        self.begin_session()
        if key is not None:
            self.rebuild(moves.moves(None if self.as_robot else run))
            self._world_of = key

    def rebuild(self, entries: list[dict]) -> None:
        """Re-simulate ``entries`` (the store's, in the order they ran) in the fresh world: each move
        (at once, whatever ``realtime``) must give its stored result again, a move cut short leaves the
        probe where it stopped (one stopped before it started is skipped, as the world never saw it); nothing is sent and nothing is journaled. Raises ActsenseError at the
        first result that differs (another seed, task or true pose than the journal's)."""
        realtime, self.realtime = self.realtime, 0.0
        try:
            for e in entries:
                req, res = e["request"], e["result"]
                if e["kind"] == "home":
                    self.backend.home()
                    continue
                if res["outcome"] == "aborted" and res["message"] == NOT_STARTED:
                    continue  # the world never saw it
                w = np.array([wp["p"] for wp in req["waypoints"]], dtype=float)
                s = np.array([wp["speed"] for wp in req["waypoints"]], dtype=float)
                got = self.guarded_move(w, s[1:], req["guard"]["force_threshold"], req["retract"], threading.Event())
                if res["outcome"] in ("aborted", "faulted"):
                    if hasattr(self.backend, "position"):
                        self.backend.position = np.array(res["stop_position"], dtype=float)
                    continue
                same = got.outcome == res["outcome"] and np.array_equal(got.stop_position, res["stop_position"])
                if same and got.contact is not None:
                    same = np.array_equal(got.contact.point, res["contact"]["point"])
                if not same:
                    raise ActsenseError(
                        f"sim driver: re-simulating move {e['id']} gives {got.outcome} at "
                        f"{np.round(got.stop_position, 6).tolist()}, the journal has {res['outcome']} at "
                        f"{res['stop_position']} (another seed, task or true pose than the journal's?)"
                    )
        finally:
            self.realtime = realtime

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
        g.add_argument(
            "--as-robot",
            action="store_true",
            help="sim: stand in for a robot: announce neither simulated nor sim_truth (the client runs on wall "
            "time and never fast-forwards), one world through every session",
        )

    @classmethod
    def from_args(cls, args) -> "SimDriver":
        from actsense.engine.build.loader import load_task

        if not getattr(args, "task", None):
            raise ActsenseError(f"--driver {cls.name} needs --task TASK.yaml (its world: mesh, table, ground truth)")
        task, _ = load_task(args.task, getattr(args, "set", None))
        return cls(
            task,
            seed=args.seed,
            true_pose=getattr(args, "true_pose_dict", None),
            realtime=getattr(args, "realtime", 0.0),
            max_force=getattr(args, "max_force", DEFAULT_MAX_FORCE),
            max_move_s=getattr(args, "max_move_s", DEFAULT_MAX_MOVE_S),
            as_robot=getattr(args, "as_robot", False),
        )
