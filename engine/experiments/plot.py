"""`actsense plot RUN.jsonl -o DIR`: pictures of one run, from its log.

- ``action-NNN.png``: a top-down view after each action: the part's outline at the true pose
  (grey) and at the belief's estimate (red, the subtask's own model: S1's bounding cylinder,
  S2's mesh), the logged particle sample coloured by weight, every probe path so far (the last
  one bold, cut where the probe stopped), the contacts with their measured normals; beside it
  the same view zoomed on the true pose
- ``run.gif``: those frames in order
- ``progress.png``: mass within the tolerance and entropy against time, subtask changes marked

What it reads from the log (``read_recording``): ``start`` (``file``: the task, whose meshes are
drawn; ``true_pose``), each ``executed`` record (``move.waypoints``, ``move.label``,
``observation``: contact, stop, point, normal, travelled), each ``action`` record (``subtask``;
``belief``: estimate, mass_within, entropy; ``timing.t``; and ``particles``: dofs, x, w, a
weighted particle sample), ``arc`` and ``end``. A log without ``particles`` is drawn without them.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from actsense.primitives.transforms import to_world_frame

from actsense.engine.errors import ConfigError
from actsense.engine.runlog.recording import read_recording
from actsense.engine.runlog.records import ActionRecord
from actsense.engine.experiments.scene import RunScene, end_face_words, face_words, load_task_of
from actsense.engine.experiments.deps import require
from actsense.engine.experiments.report import pyplot


def add_parser(sub) -> None:
    p = sub.add_parser(
        "plot", help="pictures of one run: a top-down view per action, a GIF, mass within and entropy against time"
    )
    p.add_argument("log", metavar="RUN.jsonl", help="a run log")
    p.add_argument("-o", "--output", required=True, metavar="DIR")
    p.add_argument("--task", help="the task file (default: the one the log names)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="PATH=VALUE",
        help="the overrides the run used, if they change the geometry",
    )
    p.add_argument("--fps", type=float, default=2.0, help="GIF frames per second (default 2)")
    p.add_argument("--zoom", type=float, default=0.06, help="half-width of the zoomed view in m (default 0.06)")
    p.add_argument("--no-frames", action="store_true", help="write the GIF and the progress plot only")
    p.set_defaults(func=cmd_plot)


def silhouette(mesh) -> np.ndarray:
    """(E, 2, 3) the mesh edges seen from above as its outline: edges between a face turned up
    and one that is not (plus open edges), in the object frame."""
    up = mesh.face_normals[:, 2] > 1e-6
    adj = mesh.face_adjacency
    edges = mesh.face_adjacency_edges[up[adj[:, 0]] != up[adj[:, 1]]]
    counts = np.bincount(mesh.edges_unique_inverse, minlength=len(mesh.edges_unique))
    open_edges = mesh.edges_unique[counts == 1]
    edges = np.concatenate([edges, open_edges]) if len(open_edges) else edges
    return mesh.vertices[edges]


def outline_at(edges_obj: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """(E, 2, 2) outline segments in the world's xy plane for a (6,) pose."""
    pts = to_world_frame(edges_obj.reshape(-1, 3), np.asarray(pose, dtype=float)[None])[0]
    return pts.reshape(-1, 2, 3)[:, :, :2]


class RunPictures(RunScene):
    """The geometry and records of one run, ready to draw (the scene of ``scene.py``, with its
    outlines seen from above)."""

    def __init__(self, log: str | Path, task_file: str | None = None, overrides: list[str] | None = None) -> None:
        rec = read_recording(log)
        super().__init__(load_task_of(log, task_file or rec.start.file, overrides), rec.start.task, rec.start.true_pose)
        for r in rec.records:
            self.add(r)
        if not self.actions:
            raise ConfigError(f"{log}: the run made no action: nothing to draw")
        self._outlines: dict[int, np.ndarray] = {}

    def model_edges(self, subtask: str | None) -> np.ndarray:
        model = self.model(subtask)
        key = id(model)
        if key not in self._outlines:
            self._outlines[key] = silhouette(model.mesh)
        return self._outlines[key]

    def particles_xy(self, rec: ActionRecord) -> tuple[np.ndarray, np.ndarray] | None:
        poses = self.particle_poses(rec)
        return None if poses is None else (poses[0][:, :2], poses[1])

    def extent(self) -> tuple[float, float, float, float]:
        pts = [np.asarray(self.executed[a.i].move.waypoints)[:, :2] for a in self.actions]
        if self.true_pose is not None:
            pts.append(outline_at(self.model_edges(None), self.true_pose).reshape(-1, 2))
        for a in self.actions:
            xy = self.particles_xy(a)
            if xy is not None:
                pts.append(xy[0])
                break
        allp = np.concatenate(pts)
        lo, hi = allp.min(axis=0) - 0.03, allp.max(axis=0) + 0.03
        return lo[0], hi[0], lo[1], hi[1]


def _draw_view(ax, pics: RunPictures, i: int, xlim, ylim, cmap, norm, zoomed: bool) -> object:
    from matplotlib.collections import LineCollection

    rec = pics.actions[i]
    sc = None
    if pics.true_pose is not None:
        ax.add_collection(
            LineCollection(
                outline_at(pics.model_edges(None), pics.true_pose), colors="0.35", lw=2.2, label="part at the true pose"
            )
        )
    xy = pics.particles_xy(rec)
    if xy is not None:
        order = np.argsort(xy[1])
        sc = ax.scatter(
            xy[0][order, 0],
            xy[0][order, 1],
            c=xy[1][order],
            s=6 if zoomed else 4,
            cmap=cmap,
            norm=norm,
            linewidths=0,
            zorder=2,
        )
    est = pics.estimate_pose(rec)
    if est is not None:
        ax.add_collection(
            LineCollection(
                outline_at(pics.model_edges(rec.subtask), est),
                colors="#d62728",
                lw=1.4,
                linestyles="--",
                zorder=3,
                label=f"{rec.subtask} model at the estimate",
            )
        )
    for j, a in enumerate(pics.actions[: i + 1]):
        ex = pics.executed[a.i]
        obs = ex.observation
        path = pics.path(a)
        last = j == i
        ax.plot(
            path[:, 0],
            path[:, 1],
            color="#1f77b4" if last else "#7fa7c9",
            lw=2.0 if last else 0.8,
            alpha=1.0 if last else 0.6,
            zorder=4,
            label="probe path (last bold)" if last else None,
        )
        if last:
            ax.plot(obs.stop[0], obs.stop[1], "o", ms=5, mfc="none", mec="#1f77b4", zorder=5)
        if obs.contact and obs.point is not None:
            p, n = np.asarray(obs.point), np.asarray(obs.normal or [0, 0, 0])
            ax.plot(
                p[0],
                p[1],
                "o",
                color="#ff7f0e",
                ms=4,
                zorder=6,
                label="contact, measured normal"
                if not any(pics.executed[b.i].observation.contact for b in pics.actions[:j])
                else None,
            )
            scale = 0.012 if zoomed else 0.03
            ax.annotate(
                "",
                xy=(p[0] + scale * n[0], p[1] + scale * n[1]),
                xytext=(p[0], p[1]),
                arrowprops={"arrowstyle": "->", "color": "#ff7f0e", "lw": 1.3},
                zorder=6,
            )
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    return sc


def draw_frame(plt, pics: RunPictures, i: int, extent, zoom: float):
    """The figure after action ``i`` (0-based): the whole scene and a zoom on the true pose."""
    import matplotlib.colors as mcolors

    rec = pics.actions[i]
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.4), gridspec_kw={"width_ratios": [1.35, 1]}, layout="constrained")
    cmap = plt.get_cmap("viridis")
    xy = pics.particles_xy(rec)
    w = xy[1] if xy is not None and xy[1].size else np.array([0.0, 1.0])
    varied = w.max() > w.min() * 1.01
    # equal shares: one colour from the middle of the map
    norm = mcolors.Normalize(
        vmin=float(w.min()) if varied else float(w.min()) - 1.0, vmax=float(w.max()) if varied else float(w.min()) + 1.0
    )
    sc = _draw_view(axes[0], pics, i, extent[:2], extent[2:], cmap, norm, zoomed=False)
    centre = (
        pics.true_pose[:2] if pics.true_pose is not None else np.asarray([np.mean(extent[:2]), np.mean(extent[2:])])
    )
    from matplotlib.patches import Rectangle

    axes[0].add_patch(
        Rectangle((centre[0] - zoom, centre[1] - zoom), 2 * zoom, 2 * zoom, fill=False, ec="0.6", lw=0.8, ls=":")
    )
    _draw_view(
        axes[1],
        pics,
        i,
        (centre[0] - zoom, centre[0] + zoom),
        (centre[1] - zoom, centre[1] + zoom),
        cmap,
        norm,
        zoomed=True,
    )
    axes[1].set_title(f"zoom: ±{zoom * 100:.0f} cm about the true pose", fontsize=10)
    b = rec.belief
    ex = pics.executed[rec.i]
    last = rec is pics.actions[-1] and pics.end is not None
    axes[0].set_title(
        f"{pics.name}  action {rec.i} [{rec.subtask}] {ex.move.label}: "
        f"{'contact' if ex.observation.contact else 'miss'}\n t = {rec.timing.t:.1f} s, "
        f"mass within tol {b.mass_within * 100:.1f} %, entropy {b.entropy:.2f}{face_words(b.estimate)}"
        + (f"\nthe run ended: {pics.end.final_state}{end_face_words(pics.end)}" if last else ""),
        fontsize=10,
    )
    handles, labels = axes[0].get_legend_handles_labels()
    if handles:
        axes[0].legend(handles, labels, loc="upper left", fontsize=7, framealpha=0.8)
    if sc is not None and varied:
        fig.colorbar(sc, ax=axes, shrink=0.85, pad=0.01, label="particle weight (share of the logged sample)")
    elif sc is not None:
        axes[1].text(
            0.02,
            0.02,
            f"{w.size} particles drawn by weight, all distinct (equal shares)",
            transform=axes[1].transAxes,
            fontsize=8,
            color="0.3",
        )
    return fig


def plot_progress(plt, pics: RunPictures, path: Path) -> None:
    t = [a.timing.t for a in pics.actions]
    m = [a.belief.mass_within for a in pics.actions]
    h = [a.belief.entropy for a in pics.actions]
    fig, ax = plt.subplots(figsize=(8, 4.2))
    ax.step([0.0] + t, [0.0] + m, where="post", color="C0", lw=2, label="mass within the tolerance")
    at_least = pics.task.spec.tolerance.at_least
    ax.axhline(at_least, color="C0", ls=":", lw=1)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("task time (s)")
    ax.set_ylabel("mass within the tolerance", color="C0")
    ax2 = ax.twinx()
    ax2.plot(t, h, "o-", color="C3", ms=3, lw=1.2, label="entropy")
    ax2.set_ylabel("entropy of the belief (nats, on its own space)", color="C3")
    for arc in pics.arcs:
        ax.axvline(arc.t, color="0.5", ls="--", lw=1)
        ax.text(arc.t, 1.0, f" {arc.from_}→{arc.to}", fontsize=8, va="top", rotation=90, color="0.3")
    ax.set_title(f"{pics.name}: progress")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def gif_durations_ms(n: int, fps: float) -> list[int]:
    """Each frame's delay in milliseconds (imageio 2.38's GIF writer, through Pillow, reads
    `duration` in ms): 1000 / fps, and the last frame held 3 s. A GIF stores delays in
    hundredths of a second, so fps above 50 plays at 50."""
    return [max(20, round(1000.0 / fps))] * (n - 1) + [3000]


def make_pictures(
    log: str,
    out: Path,
    *,
    task_file: str | None = None,
    overrides: list[str] | None = None,
    fps: float = 2.0,
    zoom: float = 0.06,
    frames: bool = True,
) -> dict:
    """Write the frames, the GIF and the progress plot -> {"frames": [...], "gif", "progress"}."""
    if not fps > 0:
        raise ConfigError(f"--fps {fps}: the GIF's frames per second must be above 0")
    plt = pyplot()
    imageio = require("imageio.v2", "actsense plot (the GIF)")
    pics = RunPictures(log, task_file, overrides)
    out.mkdir(parents=True, exist_ok=True)
    extent = pics.extent()
    written, images = [], []
    for i in range(len(pics.actions)):
        fig = draw_frame(plt, pics, i, extent, zoom)
        fig.canvas.draw()
        img = np.asarray(fig.canvas.buffer_rgba())[:, :, :3].copy()
        if frames:
            name = out / f"action-{pics.actions[i].i:03d}.png"
            fig.savefig(name, dpi=fig.dpi)
            written.append(str(name))
        plt.close(fig)
        images.append(img)
    gif = out / "run.gif"
    imageio.mimsave(gif, images, duration=gif_durations_ms(len(images), fps), loop=0)
    progress = out / "progress.png"
    plot_progress(plt, pics, progress)
    return {"frames": written, "gif": str(gif), "progress": str(progress), "particles": pics.has_particles}


def cmd_plot(args) -> int:
    res = make_pictures(
        args.log,
        Path(args.output),
        task_file=args.task,
        overrides=args.set,
        fps=args.fps,
        zoom=args.zoom,
        frames=not args.no_frames,
    )
    note = "" if res["particles"] else " (the log has no particle samples: drawn without them)"
    print(f"wrote {len(res['frames'])} frames, {res['gif']} and {res['progress']}{note}", file=sys.stderr)
    return 0
