"""The simulated probe: exact geometry against a ground-truth pose, with sensor noise.

Always uses the exact kernel, so an approximation can never hide on both sides of a test.
"""

from __future__ import annotations

import numpy as np

from actsense.primitives.actions import GuardedMove, Observation, Probe, Workspace
from actsense.primitives.errors import WorkspaceError
from actsense.primitives.object_model import ObjectModel
from actsense.primitives.transforms import pose_matrices

from actsense.engine.backends.base import ProbeBackend
from actsense.engine.errors import BackendError
from actsense.engine.spec.models import SimBackendSpec


class SimBackend(ProbeBackend):
    """A force probe touching ``model`` resting in ``true_pose`` (6-vector, world).

    point_noise : m std of the reported contact point; normal_noise : std per normal component
    false_negative_rate : chance that a grazing contact (normal more than ``grazing_angle``
    degrees from the reversed motion) is not detected, the probe sliding on.
    """

    def __init__(
        self,
        model: ObjectModel,
        true_pose: np.ndarray,
        probe: Probe,
        workspace: Workspace,
        rng: np.random.Generator,
        point_noise: float = 0.001,
        normal_noise: float = 0.03,
        false_negative_rate: float = 0.1,
        grazing_angle: float = 75.0,
        home_position: np.ndarray | None = None,
    ) -> None:
        self.capabilities = frozenset({"simulated", "fast_forward"})
        self.model = model
        self.geometry = model.geometry("exact")  # the cached exact kernel (built once per mesh, kept on disk)
        self.true_pose = np.asarray(true_pose, dtype=float)
        T = pose_matrices(self.true_pose[None])[0]
        self._R, self._t = T[:3, :3], T[:3, 3]
        self.probe = probe
        self.workspace = workspace
        self.rng = rng
        self.point_noise = point_noise
        self.normal_noise = normal_noise
        self.false_negative_rate = false_negative_rate
        self.cos_grazing = float(np.cos(np.radians(grazing_angle)))
        if home_position is None:
            home_position = np.array([*(workspace.low[:2] + workspace.high[:2]) / 2.0, workspace.high[2]])
        self.home_position = np.asarray(home_position, dtype=float)
        self.position = self.home_position.copy()
        self.false_negatives = 0

    def _local(self, p: np.ndarray) -> np.ndarray:
        return (np.atleast_2d(p) - self._t) @ self._R

    def _check(self, move: GuardedMove) -> None:
        self.workspace.check(move)
        floor = self.workspace.table_z + self.probe.radius - 1e-9
        if np.any(move.waypoints[:, 2] < floor):
            raise WorkspaceError(f"motion '{move.label}' would take the probe below the table surface")

    def execute(self, move: GuardedMove) -> Observation:
        self._check(move)
        transit = float(np.linalg.norm(move.waypoints[0] - self.position)) / self.probe.transit_speed
        r = self.probe.radius
        travelled = 0.0
        for seg in move.segments:
            a, b = seg
            length = float(np.linalg.norm(b - a))
            if length <= 0.0:
                continue
            d = (b - a) / length
            start = a
            while True:
                res = self.geometry.sweep(self._local(np.stack([start, b]))[None], r, penetration=False)
                if not res.hit[0]:
                    break
                c = start + float(res.t_first[0]) * (b - start)
                near = self.geometry.nearest(self._local(c))
                p_local = near.point[0]
                offset = self._local(c)[0] - p_local
                n_local = offset / np.linalg.norm(offset) if np.linalg.norm(offset) > 1e-9 else near.normal[0]
                n = self._R @ n_local
                p = self._R @ p_local + self._t
                grazing = float(-d @ n) < self.cos_grazing
                if grazing and self.rng.uniform() < self.false_negative_rate:
                    # the probe slides over the surface unnoticed, to the end of this segment
                    self.false_negatives += 1
                    break
                travelled += float(np.linalg.norm(c - a))
                z_p = p + self.rng.normal(scale=self.point_noise, size=3)
                z_n = n + self.rng.normal(scale=self.normal_noise, size=3)
                z_n /= np.linalg.norm(z_n)
                exec_time = transit + move.duration(self.probe, travelled)
                self.position = move.rest_position(travelled)
                return Observation(True, c, z_p, z_n, travelled, exec_time)
            travelled += length
        self.position = move.rest_position()
        return Observation(False, move.waypoints[-1].copy(), None, None, travelled, transit + move.duration(self.probe))

    def home(self) -> float:
        dt = float(np.linalg.norm(self.home_position - self.position)) / self.probe.transit_speed
        self.position = self.home_position.copy()
        return dt

    def close(self) -> None:
        pass

    def describe(self) -> dict:
        """The simulator's sensor settings (m, per-component std, rate, degrees) and home (world m)."""
        return {
            "kind": "sim",
            "settings": {
                "point_noise": float(self.point_noise),
                "normal_noise": float(self.normal_noise),
                "false_negative_rate": float(self.false_negative_rate),
                "grazing_angle": round(float(np.degrees(np.arccos(self.cos_grazing))), 9),
                "home_position": self.home_position.tolist(),
            },
        }


def sim_backend(task, true_pose: np.ndarray | None, rng: np.random.Generator) -> SimBackend:
    """The built-in simulator configured by the task's ``backend: sim`` settings (their defaults
    when the task names another backend, so any task can run in the simulator on the same seeds)."""
    if true_pose is None:
        raise BackendError("the simulator needs a true pose")
    spec = task.spec.backend
    sim = spec.body if spec.kind == "sim" else SimBackendSpec()
    return SimBackend(
        task.object_model,
        true_pose,
        task.probe,
        task.workspace,
        rng,
        point_noise=sim.point_noise,
        normal_noise=sim.normal_noise,
        false_negative_rate=sim.false_negative_rate,
        grazing_angle=sim.grazing_angle,
        home_position=task.workspace.home_position(),
    )
