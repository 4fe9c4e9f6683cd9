"""Parts unlike the bundled ones, built procedurally (no mesh files, no booleans).

Rectilinear parts (slots, pockets, thin walls) are a union of cells of a rectilinear grid: the
boundary quads between filled and empty cells, on shared grid vertices, make a closed,
consistently wound mesh. Parts with round bores are one ``trimesh.creation.extrude_polygon`` of
a polygon with a hole. Every part rests on z = 0 with its footprint centred on the origin and is
symmetric under a half turn about z (so a target on the z axis can be localized by touch).

    python tests/procedural_parts.py OUT_DIR    writes each part as OUT_DIR/<name>.stl
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import trimesh


def rectilinear_mesh(xs, ys, zs, filled: np.ndarray) -> trimesh.Trimesh:
    """The closed surface of the filled cells of a rectilinear grid.

    xs, ys, zs : (nx+1,), (ny+1,), (nz+1,) increasing breakpoints (m); filled : (nx, ny, nz) bool.
    Cells that touch only along an edge would make a non-manifold surface: avoid them.
    """
    grids = [np.asarray(v, dtype=float) for v in (xs, ys, zs)]
    occ = np.pad(np.asarray(filled, dtype=bool), 1)
    shape = tuple(len(g) for g in grids)  # grid points per axis
    vid = lambda i, j, k: np.ravel_multi_index((i, j, k), shape)  # noqa: E731
    quads = []
    for a in range(3):
        b, c = (a + 1) % 3, (a + 2) % 3
        lo = np.take(occ, range(0, occ.shape[a] - 1), axis=a)
        hi = np.take(occ, range(1, occ.shape[a]), axis=a)
        for sign, mask in ((1, lo & ~hi), (-1, ~lo & hi)):  # normal +a: filled below, empty above
            idx = np.argwhere(mask)  # padded cell indices; the plane index along a is idx[:, a]
            if idx.size == 0:
                continue
            plane = idx[:, a]
            ib, ic = idx[:, b] - 1, idx[:, c] - 1  # cell index in b, c -> corners ib, ib+1
            corners = []
            for db, dc in ((0, 0), (1, 0), (1, 1), (0, 1)):
                ijk = [None, None, None]
                ijk[a], ijk[b], ijk[c] = plane, ib + db, ic + dc
                corners.append(vid(*ijk))
            q = np.stack(corners, axis=1)
            quads.append(q if sign > 0 else q[:, ::-1])
    q = np.vstack(quads)
    faces = np.vstack([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
    gi, gj, gk = np.meshgrid(*grids, indexing="ij")
    vertices = np.stack([gi.ravel(), gj.ravel(), gk.ravel()], axis=1)
    mesh = trimesh.Trimesh(vertices, faces, process=True)
    mesh.remove_unreferenced_vertices()
    return mesh


def _cells(breaks: list[float]) -> np.ndarray:
    return np.asarray(sorted(set(round(b, 9) for b in breaks)))


def _fill(xs, ys, zs, solids: list[tuple], voids: list[tuple]) -> np.ndarray:
    """Cells whose centre lies in a solid box and in no void box ((x0, x1, y0, y1, z0, z1))."""
    cx, cy, cz = [(g[:-1] + g[1:]) / 2 for g in (xs, ys, zs)]
    X, Y, Z = np.meshgrid(cx, cy, cz, indexing="ij")

    def inside(box):
        x0, x1, y0, y1, z0, z1 = box
        return (X > x0) & (X < x1) & (Y > y0) & (Y < y1) & (Z > z0) & (Z < z1)

    filled = np.zeros(X.shape, dtype=bool)
    for box in solids:
        filled |= inside(box)
    for box in voids:
        filled &= ~inside(box)
    return filled


def boxes_part(solids: list[tuple], voids: list[tuple] = ()) -> trimesh.Trimesh:
    """Union of solid boxes minus void boxes, each (x0, x1, y0, y1, z0, z1) in m."""
    boxes = list(solids) + list(voids)
    xs = _cells([v for b in boxes for v in b[0:2]])
    ys = _cells([v for b in boxes for v in b[2:4]])
    zs = _cells([v for b in boxes for v in b[4:6]])
    return rectilinear_mesh(xs, ys, zs, _fill(xs, ys, zs, list(solids), list(voids)))


def t_slot_block(
    length=0.25, width=0.1, height=0.07, neck=0.024, neck_depth=0.02, channel=0.06, channel_height=0.025
) -> trimesh.Trimesh:
    """A block with a T-shaped slot along its length (x), open at the top and at both ends:
    a neck ``neck`` wide from the top down ``neck_depth``, then a channel ``channel`` wide."""
    L, W, H = length / 2, width / 2, height
    z_neck = H - neck_depth
    z_chan = z_neck - channel_height
    return boxes_part(
        [(-L, L, -W, W, 0.0, H)],
        [
            (-L - 1, L + 1, -neck / 2, neck / 2, z_neck, H + 1),
            (-L - 1, L + 1, -channel / 2, channel / 2, z_chan, z_neck),
        ],
    )


def pocketed_block(
    length=0.2, width=0.12, height=0.06, pocket=(0.13, 0.07), depth=0.045, side_pocket=(0.06, 0.025, 0.025)
) -> trimesh.Trimesh:
    """A block with a deep rectangular pocket from the top and a blind pocket in each long side
    (``side_pocket`` = (length along x, depth into y, height), centred at half height)."""
    L, W, H = length / 2, width / 2, height
    px, py = pocket[0] / 2, pocket[1] / 2
    sx, sd, sh = side_pocket[0] / 2, side_pocket[1], side_pocket[2] / 2
    zc = H / 2
    return boxes_part(
        [(-L, L, -W, W, 0.0, H)],
        [
            (-px, px, -py, py, H - depth, H + 1),
            (-sx, sx, W - sd, W + 1, zc - sh, zc + sh),
            (-sx, sx, -W - 1, -W + sd, zc - sh, zc + sh),
        ],
    )


def thin_walled_box(length=0.16, width=0.1, height=0.06, wall=0.004, floor=0.004) -> trimesh.Trimesh:
    """An open-topped box (a tray) with walls and floor ``wall`` / ``floor`` m thick."""
    L, W = length / 2, width / 2
    return boxes_part([(-L, L, -W, W, 0.0, height)], [(-L + wall, L - wall, -W + wall, W - wall, floor, height + 1)])


def bored_block(length=0.16, width=0.1, height=0.06, bore=0.036, sections=48) -> trimesh.Trimesh:
    """A block with a round through-bore along its length (x), its axis at half height: one
    extrusion of the end face (a rectangle with a circular hole) along x."""
    from shapely.geometry import Point, box

    profile = box(-width / 2, 0.0, width / 2, height).difference(Point(0.0, height / 2).buffer(bore / 2, sections // 4))
    mesh = trimesh.creation.extrude_polygon(profile, length)  # profile in (u, v), extruded along w
    # (u, v, w) -> (x, y, z) = (w - length / 2, u, v): a cyclic permutation, a proper rotation
    T = np.array([[0.0, 0.0, 1.0, -length / 2], [1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    mesh.apply_transform(T)
    return mesh


def cut_out_plate(side=0.2, thickness=0.016, hexagon=0.028, hole=0.012, sections=32) -> trimesh.Trimesh:
    """A thin triangular plate (an equilateral triangle of ``side`` m, ``thickness`` m thick) with
    three hexagonal cut-outs (across flats ``hexagon`` m) and a round tab hole near one corner:
    side faces only ``thickness`` high, so a side touch aimed a little off lands on the top."""
    from shapely.affinity import translate
    from shapely.geometry import Point, Polygon

    h = side * np.sqrt(3) / 2
    tri = Polygon([(-side / 2, -h / 3), (side / 2, -h / 3), (0.0, 2 * h / 3)])
    r = hexagon / np.sqrt(3)
    hexagon_at = lambda x, y: Polygon(  # noqa: E731
        [(x + r * np.cos(a), y + r * np.sin(a)) for a in np.arange(6) * np.pi / 3]
    )
    profile = tri
    for x, y in ((-0.045, -0.02), (0.045, -0.02), (0.0, 0.035)):
        profile = profile.difference(hexagon_at(x, y))
    profile = profile.difference(translate(Point(0.0, 0.0).buffer(hole / 2, sections // 4), 0.0, 0.09))
    return trimesh.creation.extrude_polygon(profile, thickness)


def stepped_block(length=0.2, width=0.1, low=0.03, high=0.06, step_at=0.02) -> trimesh.Trimesh:
    """A block ``low`` m high with a raised section ``high`` m high over x < ``step_at``: a step
    face at the height a side touch of the low section aims at."""
    L, W = length / 2, width / 2
    return boxes_part([(-L, L, -W, W, 0.0, low), (-L, step_at, -W, W, 0.0, high)])


def notched_block(length=0.16, width=0.1, height=0.06, notch=0.012) -> trimesh.Trimesh:
    """A box with a square notch down one vertical edge: symmetric under a half turn but for the
    notch, so the yaw modes differ only where the notch is."""
    L, W = length / 2, width / 2
    return boxes_part([(-L, L, -W, W, 0.0, height)], [(L - notch, L + 1, W - notch, W + 1, -1, height + 1)])


#: parts of other families (not symmetric under a half turn): FAMILIES[name] = (make, target)
FAMILIES = {
    "cut_out_plate": (cut_out_plate, [0.0, 0.0, 0.016]),
    "stepped_block": (stepped_block, [0.0, 0.0, 0.03]),
    "notched_block": (notched_block, [0.0, 0.0, 0.06]),
}


def write_families(out: str | Path) -> dict[str, Path]:
    """Write every part of FAMILIES as OUT/<name>.stl -> {name: path}."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name, (make, _) in FAMILIES.items():
        paths[name] = out / f"{name}.stl"
        make().export(paths[name])
    return paths


PARTS = {
    "t_slot_block": t_slot_block,
    "pocketed_block": pocketed_block,
    "thin_walled_box": thin_walled_box,
    "bored_block": bored_block,
}

#: object-frame target points on each part's half-turn axis (the top centre, or the floor's)
TARGETS = {
    "t_slot_block": [0.0, 0.0, 0.07],
    "pocketed_block": [0.0, 0.0, 0.06],
    "thin_walled_box": [0.0, 0.0, 0.004],
    "bored_block": [0.0, 0.0, 0.06],
}


def write_parts(out: str | Path) -> dict[str, Path]:
    """Write every part as OUT/<name>.stl -> {name: path}."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name, make in PARTS.items():
        paths[name] = out / f"{name}.stl"
        make().export(paths[name])
    return paths


if __name__ == "__main__":
    for name, path in write_parts(sys.argv[1] if len(sys.argv) > 1 else "parts").items():
        print(name, path)
