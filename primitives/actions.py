"""Actions: guarded linear motions of a spherical probe that stop at the first contact.

A GuardedMove is a polyline of probe-centre waypoints (world frame, metres); every segment is
guarded. Action spaces generate moves from the belief (touches aimed at the largest faces of
the best-estimate pose, Section 7.1).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from actsense.primitives.belief import ParticleBelief
from actsense.primitives.errors import WorkspaceError
from actsense.primitives.geometry.tracing import clip_to_box
from actsense.primitives.object_model import ObjectModel
from actsense.primitives.transforms import pose_matrices, to_object_frame


@dataclass(frozen=True)
class Probe:
    """The spherical end-effector and how fast it moves.

    radius        : m; touch_speed : m/s along the last (touching) segment
    transit_speed : m/s along approach segments and retracts; overhead : s per action
    """

    radius: float = 0.005
    touch_speed: float = 0.05
    transit_speed: float = 0.25
    overhead: float = 0.5


@dataclass(frozen=True)
class Workspace:
    """The box the probe centre may occupy (world, metres); never below table + radius."""

    low: np.ndarray
    high: np.ndarray
    table_z: float = 0.0

    def contains(self, points: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """points : (M, 3) -> (M,) bool."""
        p = np.atleast_2d(points)
        return np.all((p >= self.low - tol) & (p <= self.high + tol), axis=1)

    def check(self, move: "GuardedMove") -> None:
        """Raise WorkspaceError if any waypoint lies outside (the box is convex: segments follow)."""
        bad = ~self.contains(move.waypoints)
        if bad.any():
            p = move.waypoints[np.argmax(bad)]
            raise WorkspaceError(
                f"motion '{move.label}' leaves the workspace at "
                f"({p[0]:.4f}, {p[1]:.4f}, {p[2]:.4f}) m; workspace {self.low.tolist()} .. {self.high.tolist()}"
            )

    def home_position(self) -> np.ndarray:
        """(3,) where the probe waits before a run: the centre of the box's top face (world, m)."""
        return np.array([*(self.low[:2] + self.high[:2]) / 2.0, self.high[2]], dtype=float)

    def clip_segment_end(self, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
        """The furthest point of segment a->b inside the box, or None when a is outside."""
        if not self.contains(a[None])[0]:
            return None
        _, t_out = clip_to_box(a[None], b[None], self.low, self.high)  # the slab test
        return a + max(float(t_out[0]), 0.0) * (b - a)


@dataclass(frozen=True)
class GuardedMove:
    """A guarded polyline of the probe centre.

    waypoints : (K, 3) metres, world; speeds : (K-1,) m/s per segment
    label     : for logs; aim : free-form description (face, point) for logs
    retract   : "reverse" (back along the path to the first waypoint) or "up" (straight up to the
                first waypoint's height, for sweeps)
    """

    waypoints: np.ndarray
    speeds: np.ndarray
    label: str = "move"
    aim: dict = field(default_factory=dict)
    retract: str = "reverse"

    def point_at(self, travelled: float) -> np.ndarray:
        """(3,) the probe centre after ``travelled`` m along the path."""
        cum = np.concatenate([[0.0], np.cumsum(self.lengths)])
        k = int(np.clip(np.searchsorted(cum, travelled, side="right") - 1, 0, len(self.lengths) - 1))
        seg = self.lengths[k]
        t = 0.0 if seg <= 0 else np.clip((travelled - cum[k]) / seg, 0.0, 1.0)
        return self.waypoints[k] + t * (self.waypoints[k + 1] - self.waypoints[k])

    def rest_position(self, travelled: float | None = None) -> np.ndarray:
        """(3,) where the probe waits after the move (and its retract)."""
        if self.retract == "up":
            stop = self.waypoints[-1] if travelled is None else self.point_at(travelled)
            return np.array([stop[0], stop[1], self.waypoints[0][2]])
        return self.waypoints[0].copy()

    @property
    def segments(self) -> np.ndarray:
        """(K-1, 2, 3) consecutive waypoint pairs."""
        w = self.waypoints
        return np.stack([w[:-1], w[1:]], axis=1)

    @property
    def lengths(self) -> np.ndarray:
        return np.linalg.norm(np.diff(self.waypoints, axis=0), axis=1)

    def duration(self, probe: Probe, travelled: float | None = None) -> float:
        """Execution time (s): segments at their speeds (up to ``travelled`` m along the path),
        the retract back to the first waypoint at transit speed, and the fixed overhead."""
        lengths = self.lengths
        if travelled is not None:
            cum = np.concatenate([[0.0], np.cumsum(lengths)])
            lengths = np.clip(travelled - cum[:-1], 0.0, lengths)
        moving = float(np.sum(lengths / self.speeds))
        if self.retract == "up":
            stop = self.waypoints[-1] if travelled is None else self.point_at(travelled)
            back = abs(float(self.waypoints[0][2] - stop[2]))
        else:
            back = float(np.sum(lengths))
        return moving + back / probe.transit_speed + probe.overhead

    def durations(self, probe: Probe, travelled: np.ndarray) -> np.ndarray:
        """(U,) ``duration(probe, t)`` for each of (U,) distances t travelled (vectorised): the
        move's time when it stops after t m (a contact), its retract and the overhead."""
        t = np.asarray(travelled, dtype=float)
        lengths = self.lengths
        cum = np.concatenate([[0.0], np.cumsum(lengths)])
        part = np.clip(t[:, None] - cum[None, :-1], 0.0, lengths[None, :])  # (U, K-1)
        moving = np.sum(part / self.speeds[None, :], axis=1)
        if self.retract == "up":
            k = np.clip(np.searchsorted(cum, t, side="right") - 1, 0, len(lengths) - 1)
            seg = np.where(lengths[k] > 0, lengths[k], 1.0)
            frac = np.clip((t - cum[k]) / seg, 0.0, 1.0)
            z = self.waypoints[k, 2] + frac * (self.waypoints[k + 1, 2] - self.waypoints[k, 2])
            back = np.abs(self.waypoints[0, 2] - z)
        else:
            back = part.sum(axis=1)
        return moving + back / probe.transit_speed + probe.overhead

    def to_dict(self) -> dict:
        return {"label": self.label, "waypoints": np.round(self.waypoints, 6).tolist(), "aim": self.aim}


@dataclass
class Observation:
    """What a guarded move returned.

    contact : bool; stop : (3,) probe centre where the motion ended (world, m)
    point   : (3,) measured contact point z_P, or None; normal : (3,) measured unit normal z_n
    travelled : m along the path before stopping; exec_time : s the motion took
    info    : backend-specific facts for the run log (e.g. how far a free part was pushed)
    """

    contact: bool
    stop: np.ndarray
    point: np.ndarray | None = None
    normal: np.ndarray | None = None
    travelled: float = 0.0
    exec_time: float = 0.0
    info: dict = field(default_factory=dict)

    def executed_path(self, move: GuardedMove) -> np.ndarray:
        """(K', 3) the waypoints actually followed, ending at ``stop``."""
        if not self.contact:
            return move.waypoints
        cum = np.concatenate([[0.0], np.cumsum(move.lengths)])
        k = int(np.searchsorted(cum, self.travelled, side="right"))
        k = min(max(k, 1), len(move.waypoints) - 1)
        return np.vstack([move.waypoints[:k], self.stop[None, :]])

    def to_dict(self) -> dict:
        r = lambda v: None if v is None else np.round(np.asarray(v, dtype=float), 6).tolist()  # noqa: E731
        out = {
            "contact": bool(self.contact),
            "stop": r(self.stop),
            "point": r(self.point),
            "normal": r(self.normal),
            "travelled": round(float(self.travelled), 6),
            "exec_time": round(float(self.exec_time), 4),
        }
        if self.info:
            out["info"] = dict(self.info)
        return out


class ActionSpace(ABC):
    """The set of guarded moves a subtask may choose from.

    Must provide ``candidates``; may override ``sample``, ``open_loop`` (an action to start
    act-reason from) and ``t_exec``. An action space is set up once per task and holds no
    per-run state: where the probe is comes in as an argument (``RunContext.position``).
    """

    def __init__(self, probe: Probe, workspace: Workspace) -> None:
        self.probe = probe
        self.workspace = workspace

    def why_none(self, belief: ParticleBelief) -> str | None:
        """Why ``candidates`` offers no move for ``belief``, in one line (None: it cannot say)."""
        return None

    def t_exec(self, move: GuardedMove, position: np.ndarray | None = None) -> float:
        """Estimated execution time (s) of a move that runs to its end: the transit from
        ``position`` ((3,) world m, where the probe waits: ``RunContext.position``; None = no
        transit), the move, the retract and the overhead."""
        transit = 0.0 if position is None else float(np.linalg.norm(move.waypoints[0] - position))
        return transit / self.probe.transit_speed + move.duration(self.probe)

    def t_exec_expected(
        self,
        move: GuardedMove,
        position: np.ndarray | None = None,
        travelled: np.ndarray | None = None,
        counts: np.ndarray | None = None,
        p_contact: float = 0.0,
    ) -> float:
        """Expected execution time (s) of a move that stops at contact.

        travelled, counts : (U,) m along the path before the move stops under each predicted
            outcome (``GainResult.travelled``) and their weights: the belief's own prediction.
        Without them: the move stops where it is aimed (``move.aim["contact_at"]``, m along the
        path) with probability ``p_contact``, else runs to its end; a move with no aim point
        runs to its end (``t_exec``).
        """
        full = self.t_exec(move, position)
        at = move.aim.get("contact_at") if isinstance(move.aim, dict) else None
        if travelled is None and (at is None or p_contact <= 0.0):
            return full
        transit = full - move.duration(self.probe)
        if travelled is not None and len(travelled):
            w = np.ones(len(travelled)) if counts is None else np.asarray(counts, dtype=float)
            return transit + float(w @ move.durations(self.probe, travelled) / w.sum())
        hit = transit + float(move.durations(self.probe, np.array([at]))[0])
        return p_contact * hit + (1.0 - p_contact) * full

    @abstractmethod
    def candidates(self, belief: ParticleBelief, rng: np.random.Generator, n: int) -> list[GuardedMove]:
        """Up to n moves, every one inside the workspace."""

    def sample(self, belief: ParticleBelief, rng: np.random.Generator) -> GuardedMove | None:
        """One move drawn at random, or None when the space offers none."""
        c = self.candidates(belief, rng, 1)
        return c[0] if c else None

    def open_loop(self, belief: ParticleBelief, rng: np.random.Generator) -> GuardedMove | None:
        return None

    def safe_height(self, model_height: float) -> float:
        """Transit height of the probe centre: above the tallest object pose, inside the workspace."""
        z = self.workspace.table_z + model_height + self.probe.radius + 0.02
        return float(min(z, self.workspace.high[2]))


class FaceTouches(ActionSpace):
    """Touches aimed at the largest planar faces of the object in its best-estimate pose.

    For each touch: pick one of the ``faces`` largest patches (normals within ``max_tilt`` of
    horizontal when ``sides_only``), a point on it, start ``standoff`` m off the face along its
    normal, and move against the normal until ``overshoot`` m past the face. With ``reachable``,
    only touches that reach their face in the best-estimate pose are offered (``_reachable``).
    With ``any_face`` (a space with a face DOF: which way is up depends on the face) the
    patches are not sorted out by their object-frame normal; a touch's patch must look sideways
    (``sides_only``) or not down in the best-estimate pose itself.
    """

    def __init__(
        self,
        probe: Probe,
        workspace: Workspace,
        model: ObjectModel,
        faces: int = 4,
        standoff: float = 0.03,
        overshoot: float = 0.03,
        sides_only: bool = True,
        inset: float = 0.6,
        clearance: float = 0.002,
        reachable: bool = False,
        any_face: bool = False,
    ) -> None:
        super().__init__(probe, workspace)
        self.model = model
        self.reachable = bool(reachable)
        self.any_face = bool(any_face)
        self.sides_only = bool(sides_only)
        self.standoff = standoff
        self.overshoot = overshoot
        self.inset = inset
        self.clearance = clearance
        mesh = model.surface
        min_z = workspace.table_z + probe.radius + clearance
        usable = []
        for p in model.patches:
            if any_face:  # up depends on the face: judged in the estimated pose (_touch)
                usable.append(p)
                continue
            if sides_only and abs(p.normal[2]) > 0.5:
                continue
            if p.normal[2] < -0.3:  # faces looking down cannot be touched from above the table
                continue
            top = mesh.vertices[mesh.faces[p.faces]].reshape(-1, 3)[:, 2].max()
            if top + probe.radius * p.normal[2] < min_z - workspace.table_z:
                continue
            usable.append(p)
        self.patches = usable[:faces]
        self._z_safe = self.safe_height(model.height)

    def _aim_points(self, patch, rng: np.random.Generator, n: int) -> np.ndarray:
        """(n, 3) object-frame points on a patch, pulled toward their triangle's centroid."""
        mesh = self.model.surface
        areas = mesh.area_faces[patch.faces]
        tri = rng.choice(patch.faces, size=n, p=areas / areas.sum())
        uv = rng.uniform(size=(n, 2))
        flip = uv.sum(axis=1) > 1.0
        uv[flip] = 1.0 - uv[flip]
        v = mesh.triangles[tri]
        pts = v[:, 0] + uv[:, :1] * (v[:, 1] - v[:, 0]) + uv[:, 1:] * (v[:, 2] - v[:, 0])
        centre = v.mean(axis=1)
        return centre + self.inset * (pts - centre)

    def _touch(self, k: int, p_obj: np.ndarray, R: np.ndarray, t: np.ndarray) -> GuardedMove | str:
        """The touch of patch ``k`` at object-frame point ``p_obj`` with the object at (R, t), or
        why there is none (its contact below the table, its start or approach outside the
        workspace)."""
        r = self.probe.radius
        min_z = self.workspace.table_z + r + self.clearance
        p = R @ p_obj + t
        nrm = R @ self.patches[k].normal
        if self.any_face and self.sides_only and abs(nrm[2]) > 0.5:
            return "not a side face in this pose"
        if self.any_face and nrm[2] < -0.3:
            return "looking down in this pose"
        contact_centre = p + r * nrm
        if contact_centre[2] < min_z:
            return "below the table"
        start = p + (r + self.standoff) * nrm
        end = p + r * nrm - self.overshoot * nrm
        end[2] = max(end[2], min_z)
        above = np.array([start[0], start[1], max(self._z_safe, start[2])])
        end = self.workspace.clip_segment_end(start, end) if self.workspace.contains(above[None])[0] else None
        if end is None:
            return "outside the workspace"
        return GuardedMove(
            np.vstack([above, start, end]),
            np.array([self.probe.transit_speed, self.probe.touch_speed]),
            label=f"touch face {k}",
            aim={
                "face": k,
                "point_object": np.round(p_obj, 5).tolist(),
                # where the probe meets the face if the estimate is right (m along the path)
                "contact_at": float(np.linalg.norm(start - above) + self.standoff),
            },
        )

    def candidates(self, belief: ParticleBelief, rng: np.random.Generator, n: int) -> list[GuardedMove]:
        if not self.patches:
            return []
        T = pose_matrices(belief.estimate_pose()[None, :])[0]
        R, t = T[:3, :3], T[:3, 3]
        out: list[GuardedMove] = []
        pending: list[GuardedMove] = []  # drawn, their approach not checked yet
        tries = 0
        while len(out) < n and tries < 20 * n:
            if len(out) + len(pending) >= n:
                out += self._reachable(pending, belief.estimate_pose())
                pending = []
                continue
            tries += 1
            k = int(rng.integers(len(self.patches)))
            move = self._touch(k, self._aim_points(self.patches[k], rng, 1)[0], R, t)
            if isinstance(move, GuardedMove):
                pending.append(move)
        if pending and len(out) < n:
            out += self._reachable(pending, belief.estimate_pose())
        return out[:n]

    def why_none(self, belief: ParticleBelief, draws: int = 200) -> str | None:
        """Why ``candidates`` finds no touch in the belief's best-estimate pose: ``draws`` aims
        (a fixed seed: the run's random numbers are not used) counted by what stops them."""
        if not self.patches:
            return "the object model has no face this action space may touch (see `faces`, `sides_only`)"
        rng = np.random.default_rng(0)
        pose = belief.estimate_pose()
        T = pose_matrices(pose[None, :])[0]
        counts: dict[str, int] = {}
        moves = []
        for _ in range(draws):
            k = int(rng.integers(len(self.patches)))
            move = self._touch(k, self._aim_points(self.patches[k], rng, 1)[0], T[:3, :3], T[:3, 3])
            if isinstance(move, GuardedMove):
                moves.append(move)
            else:
                counts[move] = counts.get(move, 0) + 1
        blocked = len(moves) - len(self._reachable(moves, pose))
        if blocked:
            counts["blocked by another part of the object before their face (reachable)"] = blocked
        if not counts:
            return None
        parts = ", ".join(f"{c} {why}" for why, c in sorted(counts.items(), key=lambda kv: -kv[1]))
        return f"no face touch is possible in the estimated pose {np.round(pose, 4).tolist()}: of {draws} aims, {parts}"

    def _reachable(self, moves: list[GuardedMove], pose: np.ndarray) -> list[GuardedMove]:
        """With ``reachable``, the moves that reach their aimed face in ``pose`` ((6,) the best
        estimate): the probe meets nothing on the way down to the standoff point nor before the
        face (1 mm slack); else all of them. A touch of a face behind another part of the object
        (a step's face above a lower section) stops on that part every time: never what it is
        aimed at, always a short contact in the same place, which a time-aware selector favours.
        One sweep of every move's two segments, in the pose's frame (draws the same random
        numbers either way: with nothing blocked, the candidates are the same)."""
        if not self.reachable or not moves:
            return list(moves)
        w = np.stack([m.waypoints for m in moves])  # (G, 3, 3)
        local = to_object_frame(w.reshape(-1, 3), pose[None, :])[0].reshape(len(moves), 3, 3)
        segs = np.stack([local[:, :2], local[:, 1:]], axis=1).reshape(-1, 2, 3)  # descent, touch
        res = self.model.geometry("exact").sweep(segs, self.probe.radius, penetration=False)
        hit = res.hit.reshape(-1, 2)
        early = hit[:, 1] & (res.distance.reshape(-1, 2)[:, 1] < self.standoff - 1e-3)
        return [m for m, blocked in zip(moves, hit[:, 0] | early) if not blocked]


class ZigzagSweeps(ActionSpace):
    """Section 7.2's S1 action space: parallel guarded sweeps across the region where the object
    can be, back and forth, at a fixed height above the table (retract straight up).

    region   : (2, 2) [[x_lo, y_lo], [x_hi, y_hi]] where the object's origin can be (world, m)
    radius   : the object's radius about its z axis (m): lines start and end this far beyond
    spacing  : distance between lines (m)
    height   : probe-centre height above the table (m), or a sequence of heights, best first
               (e.g. from ``ObjectModel.sweep_profile(...).alternatives()``)

    A pass is one set of parallel lines across the region. When a pass finds nothing, the next
    one does not repeat it: ``PASSES`` gives each pass's height (an index into ``height``) and
    offset (a fraction of the spacing), so pass 2 runs between pass 1's lines, pass 3 at the
    second height a quarter spacing off, and so on; ``lines`` holds every pass in order (the
    sequential selector cycles through them), ``passes`` how many lines each pass has.
    """

    #: (height index, offset as a fraction of the line spacing) of each successive pass
    PASSES = ((0, 0.0), (0, 0.5), (1, 0.25), (1, 0.75))

    def __init__(
        self,
        probe: Probe,
        workspace: Workspace,
        region: np.ndarray,
        radius: float,
        spacing: float,
        height,
        model_height: float,
        axis: str = "x",
        margin: float = 0.02,
        speed: float | None = None,
    ) -> None:
        super().__init__(probe, workspace)
        self.speed = speed or probe.touch_speed
        heights = [float(h) for h in np.atleast_1d(np.asarray(height, dtype=float))]
        self.heights = heights
        self.z_safe = self.safe_height(model_height)
        a = 0 if axis == "x" else 1  # sweep along axis a, step along axis b
        self.axis = (a, 1 - a)
        lo, hi = np.asarray(region, dtype=float)
        reach = radius + probe.radius + margin
        self.span = (lo[a] - reach, hi[a] + reach)
        b = 1 - a
        n_lines = max(int(np.ceil((hi[b] - lo[b]) / spacing)), 1)
        self.step = (hi[b] - lo[b]) / n_lines if hi[b] > lo[b] else 0.0
        self.lines: list[GuardedMove] = []
        self.passes: list[int] = []
        self.clipped = False
        for p, (hk, frac) in enumerate(self.PASSES):
            if self.step == 0.0 and p > 0:
                break  # a single line position: another offset is the same line
            i = np.arange(-1, n_lines + 1)
            offsets = lo[b] + (i + 0.5 + frac) * self.step
            keep = (offsets >= lo[b] - 0.5 * self.step - 1e-12) & (offsets <= hi[b] + 0.5 * self.step + 1e-12)
            if frac == 0.0:
                keep = (i >= 0) & (i < n_lines)
            lines = self._pass(offsets[keep], workspace.table_z + heights[hk % len(heights)], p)
            self.lines += lines
            self.passes.append(len(lines))

    def _pass(self, offsets: np.ndarray, z: float, p: int) -> list[GuardedMove]:
        """One pass's lines at height z (world), alternating direction."""
        a, b = self.axis
        out = []
        for i, off in enumerate(offsets):
            p0, p1 = np.zeros(3), np.zeros(3)
            p0[a], p1[a] = self.span if i % 2 == 0 else self.span[::-1]
            p0[b] = p1[b] = off
            p0[2] = p1[2] = z
            above = np.array([p0[0], p0[1], self.z_safe])
            if not self.workspace.contains(np.vstack([above, p0])).all():
                above, p0 = np.clip(np.vstack([above, p0]), self.workspace.low, self.workspace.high)
                self.clipped = True
            end = self.workspace.clip_segment_end(p0, p1)
            if end is None or np.linalg.norm(end - p0) < 1e-6:
                continue
            self.clipped |= bool(np.linalg.norm(end - p1) > 1e-9)
            out.append(
                GuardedMove(
                    np.vstack([above, p0, end]),
                    np.array([self.probe.transit_speed, self.speed]),
                    label=f"sweep {i}" if p == 0 else f"sweep {i} (pass {p + 1})",
                    aim={"line": i, "pass": p, "offset": float(off), "height": float(z - self.workspace.table_z)},
                    retract="up",
                )
            )
        return out

    @property
    def first_pass(self) -> list[GuardedMove]:
        """The lines of the first pass (the best height, no offset)."""
        return self.lines[: self.passes[0]] if self.passes else []

    def candidates(self, belief: ParticleBelief, rng: np.random.Generator, n: int) -> list[GuardedMove]:
        """Every pass's lines in zig-zag order (the belief does not change them)."""
        return self.lines[:n]

    def sample(self, belief: ParticleBelief, rng: np.random.Generator) -> GuardedMove | None:
        return self.lines[int(rng.integers(len(self.lines)))] if self.lines else None

    def open_loop(self, belief: ParticleBelief, rng: np.random.Generator) -> GuardedMove | None:
        return self.lines[0] if self.lines else None


def sweep_heights(model: ObjectModel, probe_radius: float, setting="auto") -> tuple[list[float], float]:
    """The zig-zag's heights above the table (best first) and the width (m) its lines can be
    apart without passing the part by, from the part's own cross-sections (``sweep_profile``).

    setting : "auto" (the height whose section's guaranteed width is largest, then the one that
              fills the footprint best; a second height for the later passes) or a height in m,
              used for every pass.
    The width is the narrowest, over every yaw, solid run of the section at the (first) height,
    the probe's diameter included; never more than the footprint's.
    """
    profile = model.sweep_profile(probe_radius)
    if setting == "auto":
        heights = profile.alternatives(2)
        width = float(profile.width[profile.ranked()[0]])
    else:
        heights = [float(setting)]
        width = profile.width_at(float(setting))[0]
    if width <= 0.0:  # the height misses the part altogether: fall back on the footprint
        width = model.min_width + 2.0 * probe_radius
    return heights, min(width, profile.footprint)
