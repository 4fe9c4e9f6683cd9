"""The live 3D view of a run, served on loopback by viser (its own bundled web client, three.js).

``RunView`` owns a viser server and one render thread. Records arrive on a queue (``feed.py``);
the render thread takes every record waiting, adds them to a ``RunScene``
(``experiments/scene.py``, the scene `actsense plot` draws), and draws one frame: the records
are all kept, the frames in between are skipped, so a slow browser or a burst of records never
queues work behind the run. Frames are drawn at most ``max_fps`` times a second.

The page: the table and the workspace's box; the part at the true pose (grey, when known) and
the subtask's model at the belief's estimate (red: S1's bounding cylinder, S2's mesh); the
logged particle sample at the parts' origins, coloured by weight (viridis, dark = light); every
probe path so far (the last one bold) and the probe where it stopped; each contact (orange) with
its measured normal. In the panel: the action shown and its numbers, the task graph with the
current subtask lit, mass within the tolerance and entropy against time, the contacts, and a
timeline (a slider, previous / next / live) to scrub the run; the view follows the run while
the timeline is at its end.

The panel's HTML carries the figures as ``data-`` attributes (``.as-status``, ``.as-graph``,
``.as-contact`` rows) so that a test in a real browser can read what the page shows.
"""

from __future__ import annotations

import contextlib
import html
import os
import queue
import threading
import time

import numpy as np
from actsense.primitives.transforms import rotation_matrices

from actsense.engine.errors import ConfigError
from actsense.engine.experiments.scene import RunScene, end_face_words, face_words
from actsense.engine.runlog.records import StartRecord
from actsense.engine.tools.view.feed import DONE, ViewFeed

#: viridis at 9 stops (matplotlib's table), interpolated per particle: no matplotlib needed
_VIRIDIS = np.array(
    [
        [68, 1, 84],
        [71, 44, 122],
        [59, 81, 139],
        [44, 113, 142],
        [33, 144, 141],
        [39, 173, 129],
        [92, 200, 99],
        [170, 220, 50],
        [253, 231, 37],
    ],
    dtype=float,
)

TRUTH_RGB = (110, 110, 110)
ESTIMATE_RGB = (214, 39, 40)
PATH_RGB, LAST_PATH_RGB = (127, 167, 201), (31, 119, 180)
CONTACT_RGB = (255, 127, 14)


@contextlib.contextmanager
def _quiet():
    """viser prints its banner and "Server stopped" on stdout (through rich), where `run --json`
    writes its result: they go nowhere (the command prints the page's URL on stderr itself)."""
    with open(os.devnull, "w") as null, contextlib.redirect_stdout(null):
        yield


def viser_module():
    """viser, or a one-line ConfigError naming the extra that brings it."""
    try:
        import viser
    except ImportError:
        raise ConfigError("the live view needs viser: pip install 'actsense[view]'") from None
    return viser


def weight_colours(w: np.ndarray) -> np.ndarray:
    """(N,) weights -> (N, 3) uint8 viridis colours, the lightest particle dark, the heaviest
    yellow; equal weights take the middle of the map (no NaN from a zero range)."""
    w = np.asarray(w, dtype=float)
    lo, hi = (float(w.min()), float(w.max())) if w.size else (0.0, 0.0)
    u = (w - lo) / (hi - lo) if hi > lo else np.full(w.shape, 0.5)
    stops = np.linspace(0.0, 1.0, len(_VIRIDIS))
    rgb = np.stack([np.interp(u, stops, _VIRIDIS[:, c]) for c in range(3)], axis=1)
    return rgb.round().astype(np.uint8)


def pose_wxyz(pose: np.ndarray) -> np.ndarray:
    """(6,) pose [x, y, z, roll, pitch, yaw] -> (4,) unit quaternion w, x, y, z of its rotation."""
    viser = viser_module()
    return viser.transforms.SO3.from_matrix(rotation_matrices(np.asarray(pose[3:6], dtype=float)[None])[0]).wxyz


class RunView:
    """A viser page showing one run; records go in through ``feed()`` (a listener) or ``put``."""

    def __init__(self, task, *, host: str = "127.0.0.1", port: int = 8080, max_fps: float = 4.0) -> None:
        viser = viser_module()
        self.task = task
        with _quiet():
            self.server = viser.ViserServer(host=host, port=port, label="actsense", verbose=False)
        self.url = f"http://{host}:{self.server.get_port()}/"
        self.queue: queue.SimpleQueue = queue.SimpleQueue()
        self.scene: RunScene | None = None
        self.done = threading.Event()  # every record is in (the run is over, the log complete)
        self.frames_drawn = 0
        self._min_dt = 1.0 / max_fps
        self._shown: int | None = None  # actions shown; None: follow the run
        # viser runs the buttons' and the slider's callbacks on its thread pool, several at once:
        # two quick clicks on "previous" would both step back from the same action without it
        self._timeline = threading.RLock()
        self._dirty = threading.Event()
        self._closed = threading.Event()
        self._models: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._drawn: tuple | None = None  # what the last frame showed (a frame is drawn when it changes)
        self._estimate: tuple[int, object] | None = None  # (id of the model drawn, its handle)
        self._build_static()
        self._build_panel()
        self._thread = threading.Thread(target=self._loop, name="actsense-view", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------ feeding

    def feed(self) -> ViewFeed:
        """The listener to attach to a run (``RunPlan.listeners``)."""
        return ViewFeed(self.queue)

    def put(self, record) -> None:
        self.queue.put(record)

    def browsers(self) -> int:
        return len(self.server.get_clients())

    def wait_for_browser(self, timeout_s: float | None = None) -> bool:
        """Block until a browser has the page open (or ``timeout_s`` passes): True if one has."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while not self.browsers():
            if deadline is not None and time.monotonic() > deadline:
                return False
            time.sleep(0.05)
        return True

    def close(self) -> None:
        self._closed.set()
        self._dirty.set()
        self._thread.join(timeout=5)
        with _quiet():
            self.server.stop()

    # ------------------------------------------------------------ the render thread

    def _loop(self) -> None:
        last = 0.0
        while not self._closed.is_set():
            got = self._drain(timeout=0.1)
            if self._dirty.is_set():
                got = True
            if not got:
                continue
            wait = last + self._min_dt - time.monotonic()
            if wait > 0 and self._closed.wait(wait):
                return
            self._drain(timeout=0)  # what came while waiting is drawn in this frame too
            self._dirty.clear()
            self._draw()
            last = time.monotonic()

    def _drain(self, timeout: float) -> bool:
        """Add every waiting record to the scene (blocking up to ``timeout`` s for the first)."""
        got = False
        try:
            item = self.queue.get(timeout=timeout) if timeout > 0 else self.queue.get_nowait()
            while True:
                got = True
                self._take(item)
                item = self.queue.get_nowait()
        except queue.Empty:
            pass
        return got

    def _take(self, item) -> None:
        if item is DONE:
            self.done.set()
        elif isinstance(item, StartRecord):
            self.scene = RunScene(self.task, item.task, item.true_pose)
            self._draw_truth()
        elif self.scene is not None:
            self.scene.add(item)

    # ------------------------------------------------------------ the static scene

    def _build_static(self) -> None:
        t = self.task
        lo, hi, table = t.workspace.low, t.workspace.high, float(t.workspace.table_z)
        centre = (lo + hi) / 2
        size = hi - lo
        s = self.server.scene
        s.set_up_direction("+z")
        # No image-based lighting and no shadow maps: with viser's default environment map the
        # page keeps redrawing while any lit mesh is shown, even when nothing changes, and shadow
        # maps double what each frame costs; rendered in software, the two took about half a core
        # from the run on a small machine (docs/view.md). The default lights alone light the parts.
        s.configure_environment_map(hdri=None)
        s.configure_default_lights(cast_shadow=False)
        s.add_box(
            "/table",
            color=(225, 220, 205),
            dimensions=(float(size[0]), float(size[1]), 0.004),
            position=(float(centre[0]), float(centre[1]), table - 0.002),
        )
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (table, hi[2])])
        edges = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
        s.add_line_segments("/workspace", corners[np.array(edges)], (170, 170, 170), thickness=0.0015)
        cam = self.server.initial_camera
        cam.look_at = (float(centre[0]), float(centre[1]), table)
        reach = 0.6 * max(size[0], size[1])  # the workspace fills the view, the part is not lost in it
        cam.position = (float(centre[0]), float(centre[1] - 0.8 * reach), table + 0.7 * reach)
        cam.up = (0.0, 0.0, 1.0)

    def _mesh(self, model) -> tuple[np.ndarray, np.ndarray]:
        key = id(model)
        if key not in self._models:
            m = model.mesh
            self._models[key] = (np.asarray(m.vertices, dtype=np.float32), np.asarray(m.faces, dtype=np.uint32))
        return self._models[key]

    def _draw_truth(self) -> None:
        if self.scene is None or self.scene.true_pose is None:
            return
        v, f = self._mesh(self.task.object_model)
        pose = self.scene.true_pose
        self.server.scene.add_mesh_simple(
            "/part/truth",
            v,
            f,
            color=TRUTH_RGB,
            opacity=0.55,
            position=pose[:3],
            wxyz=pose_wxyz(pose),
        )

    # ------------------------------------------------------------ the panel

    def _build_panel(self) -> None:
        gui = self.server.gui
        gui.configure_theme(control_width="large", dark_mode=False, show_logo=False, show_share_button=False)
        self._status = gui.add_html(self._status_html(0))
        self._graph = gui.add_html(self._graph_html(None))
        with gui.add_folder("timeline"):
            self._slider = gui.add_slider("action", min=0, max=1, step=1, initial_value=0, disabled=True)
            prev, nxt, live = gui.add_button("previous"), gui.add_button("next"), gui.add_button("live")
        self._slider.on_update(self._on_slider)
        prev.on_click(lambda e: self._step(-1))
        nxt.on_click(lambda e: self._step(+1))
        live.on_click(lambda e: self._show(None))
        with gui.add_folder("progress"):
            import viser.uplot as up

            self._plot = gui.add_uplot(
                (np.zeros(0), np.zeros(0), np.zeros(0)),
                (
                    up.Series(label="t (s)"),
                    up.Series(label="mass within", stroke="#1f77b4", width=2, scale="m"),
                    up.Series(label="entropy", stroke="#d62728", width=1.5, scale="h"),
                ),
                scales={"x": up.Scale(time=False), "m": up.Scale(range=(0.0, 1.0)), "h": up.Scale()},
                axes=(up.Axis(), up.Axis(scale="m"), up.Axis(scale="h", side=1)),
                aspect=1.6,
            )
        with gui.add_folder("contacts", expand_by_default=False):
            self._contacts = gui.add_html(self._contacts_html(0))

    def _on_slider(self, event) -> None:
        if event.client is not None:  # a browser moved it (not the render thread following the run)
            self._show(int(self._slider.value))

    def _step(self, d: int) -> None:
        with self._timeline:
            n = self._count()
            cur = n if self._shown is None else self._shown
            self._show(min(max(cur + d, 0), n))

    def _show(self, k: int | None) -> None:
        """Show the run after its first ``k`` actions; None (or the last) follows the run."""
        with self._timeline:
            self._shown = None if k is None or k >= self._count() else k
        self._dirty.set()

    def _count(self) -> int:
        return 0 if self.scene is None else len(self.scene.actions)

    # ------------------------------------------------------------ one frame

    def _draw(self) -> None:
        n = self._count()
        shown = self._shown
        k = n if shown is None else min(shown, n)
        key = (id(self.scene), n, k, shown is None, self.scene is not None and self.scene.end is not None)
        if key == self._drawn:  # records that change nothing shown (executed, arc) draw no frame
            return
        self._drawn = key
        with self.server.atomic():
            self._slider.max = max(n, 1)
            self._slider.disabled = n == 0
            self._slider.value = k
            self._status.content = self._status_html(k)
            self._graph.content = self._graph_html(self._state_at(k))
            self._contacts.content = self._contacts_html(k)
            self._draw_plot(k)
            self._draw_scene(k)
        self.frames_drawn += 1

    def _state_at(self, k: int) -> str | None:
        sc = self.scene
        if sc is None:
            return None
        if k == len(sc.actions) and sc.end is not None:
            return sc.end.final_state
        if k == 0:
            return self.task.leaf_start(self.task.start)
        return sc.actions[k - 1].subtask

    def _draw_plot(self, k: int) -> None:
        acts = [] if self.scene is None else self.scene.actions[:k]
        self._plot.data = (
            np.array([a.timing.t for a in acts], dtype=float),
            np.array([a.belief.mass_within for a in acts], dtype=float),
            np.array([a.belief.entropy for a in acts], dtype=float),
        )

    def _draw_scene(self, k: int) -> None:
        sc, s = self.scene, self.server.scene
        if sc is None:
            return
        acts = sc.actions[:k]
        rec = acts[-1] if acts else None
        est = None if rec is None else sc.estimate_pose(rec)
        if est is not None:
            model = sc.model(rec.subtask)
            if self._estimate is None or self._estimate[0] != id(model):  # the mesh is sent once per model
                v, f = self._mesh(model)
                handle = s.add_mesh_simple("/part/estimate", v, f, color=ESTIMATE_RGB, opacity=0.45)
                self._estimate = (id(model), handle)
            handle = self._estimate[1]
            handle.position, handle.wxyz, handle.visible = est[:3], pose_wxyz(est), True
        elif self._estimate is not None:
            self._estimate[1].visible = False
        parts = None if rec is None else sc.particle_poses(rec)
        if parts is not None and len(parts[1]):
            pts = parts[0][:, :3] + np.array([0.0, 0.0, 0.001])  # just above the table
            s.add_point_cloud("/particles", pts.astype(np.float32), weight_colours(parts[1]), point_size=0.004)
        else:
            s.remove_by_name("/particles")
        self._draw_paths(sc, acts)
        pts, nrm, _ = sc.contacts(k)
        if len(pts):
            s.add_point_cloud("/contacts/points", pts.astype(np.float32), CONTACT_RGB, point_size=0.006)
            arrows = np.stack([pts, pts + 0.03 * nrm], axis=1)
            s.add_arrows(
                "/contacts/normals", arrows, CONTACT_RGB, shaft_radius=0.0012, head_radius=0.003, head_length=0.006
            )
        else:
            s.remove_by_name("/contacts/points")
            s.remove_by_name("/contacts/normals")

    def _draw_paths(self, sc: RunScene, acts: list) -> None:
        s = self.server.scene
        r = self.task.probe.radius
        if not acts:
            for name in ("/paths/past", "/paths/last", "/probe"):
                s.remove_by_name(name)
            return
        paths = [sc.path(a) for a in acts]
        past = [np.stack([p[:-1], p[1:]], axis=1) for p in paths[:-1] if len(p) > 1]
        if past:
            s.add_line_segments("/paths/past", np.concatenate(past), PATH_RGB, thickness=0.0012)
        else:
            s.remove_by_name("/paths/past")
        last = paths[-1]
        if len(last) > 1:
            s.add_line_segments("/paths/last", np.stack([last[:-1], last[1:]], axis=1), LAST_PATH_RGB, thickness=0.003)
        s.add_icosphere("/probe", radius=r, color=LAST_PATH_RGB, position=last[-1])

    # ------------------------------------------------------------ the panel's HTML

    def _status_html(self, k: int) -> str:
        sc = self.scene
        n = self._count()
        if sc is None:
            return '<div class="as-status" data-action="0" data-actions="0">waiting for the run to start</div>'
        contacts = len(sc.contacts(k)[2])
        head = f"<b>{html.escape(sc.name)}</b>"
        if k == 0:
            body = "before the first action"
            sub = ""
        else:
            a = sc.actions[k - 1]
            ex = sc.executed[a.i]
            b = a.belief
            sub = a.subtask
            body = (
                f"action {a.i} of {n} [{html.escape(a.subtask)}] {html.escape(ex.move.label)}: "
                f"{'contact' if ex.observation.contact else 'miss'}<br>"
                f"t = {a.timing.t:.1f} s, mass within tol {b.mass_within * 100:.1f} %, "
                f"entropy {b.entropy:.2f}, contacts {contacts}"
            )
            body += face_words(b.estimate)
        live = "live" if self._shown is None else "scrubbing"
        end = ""
        if sc.end is not None and k == n:
            end = f"<br>the run ended: <b>{html.escape(sc.end.final_state)}</b>"
            if sc.end.reason:
                end += f" ({html.escape(sc.end.reason)})"
            end += end_face_words(sc.end)
        return (
            f'<div class="as-status" data-action="{k}" data-actions="{n}" data-subtask="{html.escape(sub)}" '
            f'data-contacts="{contacts}" data-mode="{live}" style="font-size:0.85em;line-height:1.4">'
            f"{head} ({live})<br>{body}{end}</div>"
        )

    def _graph_html(self, current: str | None) -> str:
        t = self.task
        nodes = list(t.subtasks) + [g for g in t.graphs if g not in t.subtasks] + list(t.terminals)
        lit = {current} if current else set()
        if current:  # a nested subtask lights its enclosing graphs too
            parts = current.split(".")
            lit |= {".".join(parts[:i]) for i in range(1, len(parts))}

        def box(n: str) -> str:
            on = n in lit
            style = (
                "background:#d62728;color:white;border-color:#d62728"
                if on
                else "background:#f4f4f4;color:#333;border-color:#bbb"
            )
            cls = "as-node as-current" if on else "as-node"
            return (
                f'<span class="{cls}" data-node="{html.escape(n)}" style="display:inline-block;padding:1px 6px;'
                f'margin:2px;border:1px solid;border-radius:4px;{style}">{html.escape(n)}</span>'
            )

        arcs = "".join(
            f"<li>{html.escape(a.source)} &rarr; {html.escape(a.dest)}: {html.escape(a.describe())}"
            f"{'' if a.transfer == 'auto' else f' [{html.escape(a.transfer)}]'}</li>"
            for a in t.arcs
        )
        return (
            f'<div class="as-graph" data-current="{html.escape(current or "")}" style="font-size:0.8em">'
            f"<div>{''.join(box(n) for n in nodes)}</div>"
            f'<ul style="margin:2px 0 0 1em;padding:0">{arcs}</ul></div>'
        )

    def _contacts_html(self, k: int) -> str:
        if self.scene is None:
            return '<table class="as-contacts"></table>'
        pts, nrm, ids = self.scene.contacts(k)
        rows = "".join(
            f'<tr class="as-contact" data-i="{i}"><td>{i}</td><td>{p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}</td>'
            f"<td>{q[0]:+.2f}, {q[1]:+.2f}, {q[2]:+.2f}</td></tr>"
            for i, p, q in zip(ids, pts, nrm)
        )
        return (
            '<table class="as-contacts" style="font-size:0.75em"><tr><th>action</th><th>point (m)</th>'
            f"<th>normal</th></tr>{rows}</table>"
        )


__all__ = ["RunView", "pose_wxyz", "viser_module", "weight_colours"]
