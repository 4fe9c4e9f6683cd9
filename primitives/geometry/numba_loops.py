"""numba loops of the grid kernel, of the yaw-only object-frame transform and of the normal
term's arithmetic (imported by ``compiled`` on first use; see its docstring).

Point kernels (``_lookup``, ``_gradient``, ``_outside``, ``_signed``) repeat
``DistanceGrid.lookup`` / ``outside`` for one point; ``_trace`` repeats ``tracing.sphere_trace``
for one segment; the ``*_rows`` loops run them over rows.
"""

from __future__ import annotations

import math

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

#: Row kernels: compiled once each and inlined into the loops by LLVM (``forceinline``), rather
#: than copied into every call site at numba's level, which costs the loops far more compile
#: time. Without numba's reference counting (``_nrt=False``: they allocate nothing), whose
#: atomic increments at every inlined call would slow the rows (docs/performance.md). Only
#: compiled code calls them, so numba builds no wrapper to call them from Python with: those
#: wrappers, boxing every argument and result, were about half of the helpers' compile.
_jit = njit(cache=True, nogil=True, forceinline=True, _nrt=False, no_cpython_wrapper=True, no_cfunc_wrapper=True)
#: the loops Python calls: they allocate nothing either, so they keep no reference counts; and
#: no wrapper for a call from C (``no_cfunc_wrapper``), which nothing makes (the rows' loops too)
_loop_jit = njit(cache=True, nogil=True, _nrt=False, no_cfunc_wrapper=True)
#: a helper the row kernels call out of line (a rare branch), wrapped for nothing either
_inner_jit = njit(cache=True, nogil=True, _nrt=False, no_cpython_wrapper=True, no_cfunc_wrapper=True)
#: an index cast to unsigned: numba then reads a[i] without the wrap-around of a negative i (a
#: sign test and a select per subscript); every index cast is one already non-negative
_u = np.uintp
# ------------------------------------------------------------------ point kernels


@_jit
def _lookup(flat, nx, ny, nz, ox, oy, oz, inv_cell, px, py, pz):
    """Trilinear s~ at (px, py, pz) with the point clamped to the box, as DistanceGrid.lookup:
    -> s, squared distance to the box in cells, nearest node, and the clamped fractions."""
    gx = (px - ox) * inv_cell
    gy = (py - oy) * inv_cell
    gz = (pz - oz) * inv_cell
    ux, uy, uz = float(nx - 1), float(ny - 1), float(nz - 1)
    cx = min(max(gx, 0.0), ux)
    cy = min(max(gy, 0.0), uy)
    cz = min(max(gz, 0.0), uz)
    ix = min(int(cx), nx - 2)
    iy = min(int(cy), ny - 2)
    iz = min(int(cz), nz - 2)
    fx, fy, fz = cx - ix, cy - iy, cz - iz
    sy = nz
    sx = ny * nz
    b = ix * sx + iy * sy + iz
    c000, c001 = flat[_u(b)], flat[_u(b + 1)]
    c010, c011 = flat[_u(b + sy)], flat[_u(b + sy + 1)]
    c100, c101 = flat[_u(b + sx)], flat[_u(b + sx + 1)]
    c110, c111 = flat[_u(b + sx + sy)], flat[_u(b + sx + sy + 1)]
    z00 = c000 + (c001 - c000) * fz
    z01 = c010 + (c011 - c010) * fz
    z10 = c100 + (c101 - c100) * fz
    z11 = c110 + (c111 - c110) * fz
    y0 = z00 + (z01 - z00) * fy
    y1 = z10 + (z11 - z10) * fy
    s = y0 + (y1 - y0) * fx
    ox2 = (gx - cx) * (gx - cx) + (gy - cy) * (gy - cy) + (gz - cz) * (gz - cz)
    return s, ox2, cx, cy, cz, fx, fy, fz, b


@_jit
def _gradient(flat, ny, nz, b, fx, fy, fz, inv_cell):
    """grad s~ in the cell with base node b at fractions (fx, fy, fz), as DistanceGrid.lookup."""
    sy = nz
    sx = ny * nz
    c000, c001 = flat[_u(b)], flat[_u(b + 1)]
    c010, c011 = flat[_u(b + sy)], flat[_u(b + sy + 1)]
    c100, c101 = flat[_u(b + sx)], flat[_u(b + sx + 1)]
    c110, c111 = flat[_u(b + sx + sy)], flat[_u(b + sx + sy + 1)]
    z00 = c000 + (c001 - c000) * fz
    z01 = c010 + (c011 - c010) * fz
    z10 = c100 + (c101 - c100) * fz
    z11 = c110 + (c111 - c110) * fz
    y0 = z00 + (z01 - z00) * fy
    y1 = z10 + (z11 - z10) * fy
    gx = y1 - y0
    a0 = z01 - z00
    a1 = z11 - z10
    gy = a0 + (a1 - a0) * fx
    d00, d01 = c001 - c000, c011 - c010
    d10, d11 = c101 - c100, c111 - c110
    e0 = d00 + (d01 - d00) * fy
    e1 = d10 + (d11 - d10) * fy
    gz = e0 + (e1 - e0) * fx
    return gx * inv_cell, gy * inv_cell, gz * inv_cell


@_inner_jit
def _outside(flat, nx, ny, nz, ox, oy, oz, cell, inv_cell, box, bmin, px, py, pz, dbox):
    """DistanceGrid.outside for one point at distance dbox > 0 from the grid box."""
    qx = min(max(px, box[0, 0]), box[1, 0])
    qy = min(max(py, box[0, 1]), box[1, 1])
    qz = min(max(pz, box[0, 2]), box[1, 2])
    sq, _, _, _, _, fx, fy, fz, b = _lookup(flat, nx, ny, nz, ox, oy, oz, inv_cell, qx, qy, qz)
    gx, gy, gz = _gradient(flat, ny, nz, b, fx, fy, fz, inv_cell)
    gn = math.sqrt(gx * gx + gy * gy + gz * gz)
    if gn > 1e-9:
        ux, uy, uz = gx / gn, gy / gn, gz / gn
    else:
        ux, uy, uz = (px - qx) / dbox, (py - qy) / dbox, (pz - qz) / dbox
    zx, zy, zz = qx - sq * ux, qy - sq * uy, qz - sq * uz
    est = math.sqrt((px - zx) ** 2 + (py - zy) ** 2 + (pz - zz) ** 2)
    lower = max(dbox + bmin, sq - dbox)
    return min(max(est, lower), sq + dbox)


@_jit
def _signed(flat, nx, ny, nz, ox, oy, oz, cell, inv_cell, box, bmin, extrapolate, px, py, pz):
    """DistanceGrid.signed (extrapolate) or the clamped trilinear value (signed_in_box)."""
    s, ox2, _, _, _, _, _, _, _ = _lookup(flat, nx, ny, nz, ox, oy, oz, inv_cell, px, py, pz)
    if extrapolate and ox2 > 0.0:
        s = _outside(flat, nx, ny, nz, ox, oy, oz, cell, inv_cell, box, bmin, px, py, pz, math.sqrt(ox2) * cell)
    return s


@_jit
def _nearest_xyz(px, py, pz, flat, nx, ny, nz, ox, oy, oz, cell, inv_cell, box, bmin, face_flat, face_normals):
    """GridGeometry.nearest for one point -> (s, face, point x, y, z, face normal x, y, z)."""
    s, ox2, cx, cy, cz, fx, fy, fz, b = _lookup(flat, nx, ny, nz, ox, oy, oz, inv_cell, px, py, pz)
    gx, gy, gz = _gradient(flat, ny, nz, b, fx, fy, fz, inv_cell)
    if ox2 > 0.0:
        s = _outside(flat, nx, ny, nz, ox, oy, oz, cell, inv_cell, box, bmin, px, py, pz, math.sqrt(ox2) * cell)
    node = int(np.rint(cx)) * (ny * nz) + int(np.rint(cy)) * nz + int(np.rint(cz))
    f = face_flat[_u(node)]
    fu = _u(f)
    nrx, nry, nrz = face_normals[fu, 0], face_normals[fu, 1], face_normals[fu, 2]
    gn = math.sqrt(gx * gx + gy * gy + gz * gz)
    if gn > 1e-6:
        dx, dy, dz = gx / gn, gy / gn, gz / gn
    else:
        dx, dy, dz = nrx, nry, nrz
    return s, f, px - s * dx, py - s * dy, pz - s * dz, nrx, nry, nrz


@_jit
def _nearest_one(
    p, n, flat, nx, ny, nz, origin, cell, box, bmin, face_flat, face_normals, out_s, out_face, out_point, out_normal
):
    """GridGeometry.nearest for row n of p: the row-by-row reference that the batched
    ``_nearest_rows`` is tested against, bit for bit."""
    m = _u(n)
    s, f, qx, qy, qz, nrx, nry, nrz = _nearest_xyz(
        p[m, 0],
        p[m, 1],
        p[m, 2],
        flat,
        nx,
        ny,
        nz,
        origin[0],
        origin[1],
        origin[2],
        cell,
        1.0 / cell,
        box,
        bmin,
        face_flat,
        face_normals,
    )
    out_face[m] = f
    out_normal[m, 0], out_normal[m, 1], out_normal[m, 2] = nrx, nry, nrz
    out_point[m, 0] = qx
    out_point[m, 1] = qy
    out_point[m, 2] = qz
    out_s[m] = s


# ------------------------------------------------------------------ sweeps
@_jit
def _clip_axis(a, b, lo, hi, t_in, t_out):
    """One axis of tracing.clip_to_box for a -> b, narrowing (t_in, t_out)."""
    d = b - a
    if d == 0.0:
        if not (a >= lo and a <= hi):
            return np.inf, -np.inf
        return t_in, t_out
    inv = 1.0 / d
    ta = (lo - a) * inv
    tb = (hi - a) * inv
    return max(t_in, min(ta, tb)), min(t_out, max(ta, tb))


@_jit
def _clip(ax, ay, az, bx, by, bz, lo, hi):
    """tracing.clip_to_box for one segment a -> b: (t_in, t_out), t_in > t_out on a miss."""
    t_in, t_out = _clip_axis(ax, bx, lo[0], hi[0], -np.inf, np.inf)
    t_in, t_out = _clip_axis(ay, by, lo[1], hi[1], t_in, t_out)
    t_in, t_out = _clip_axis(az, bz, lo[2], hi[2], t_in, t_out)
    return max(t_in, 0.0), min(t_out, 1.0)


@_jit
def _trace(
    ax, ay, az, dx, dy, dz, t, te, r, min_step, flat, nx, ny, nz, ox, oy, oz, cell, inv_cell, box, bmin, extrapolate
):
    """tracing.sphere_trace (tol 0, min_step > 0) for one segment a + t d on [t, te]:
    -> (hit, t of first contact, or te)."""
    if t > te:
        return False, 1.0
    length = math.sqrt(dx * dx + dy * dy + dz * dz)
    inv_len = 1.0 / max(length, 1e-300)
    t_prev = t
    gap_prev = np.inf
    while True:
        gap = (
            _signed(
                flat,
                nx,
                ny,
                nz,
                ox,
                oy,
                oz,
                cell,
                inv_cell,
                box,
                bmin,
                extrapolate,
                ax + t * dx,
                ay + t * dy,
                az + t * dz,
            )
            - r
        )
        if gap <= 0.0:
            frac = 1.0
            if gap_prev != np.inf and gap < 0.0:
                frac = min(max(gap_prev / (gap_prev - gap), 0.0), 1.0)
            return True, t_prev + (t - t_prev) * frac
        if gap * inv_len >= te - t:
            return False, te
        t_prev, gap_prev = t, gap
        t = min(t + max(gap, min_step) * inv_len, te)


@_jit
def _sweep_ab(
    ax, ay, az, bx, by, bz, r, lo, hi, min_step, flat, nx, ny, nz, ox, oy, oz, cell, inv_cell, box, bmin, extrapolate
):
    """sweep_segments with the grid tracer for one segment a -> b -> (hit, t_first, distance,
    penetration)."""
    t_in, t_out = _clip(ax, ay, az, bx, by, bz, lo, hi)
    dx, dy, dz = bx - ax, by - ay, bz - az
    length = math.sqrt(dx * dx + dy * dy + dz * dz)
    hit, tf = _trace(
        ax,
        ay,
        az,
        dx,
        dy,
        dz,
        t_in,
        t_out,
        r,
        min_step,
        flat,
        nx,
        ny,
        nz,
        ox,
        oy,
        oz,
        cell,
        inv_cell,
        box,
        bmin,
        extrapolate,
    )
    pen = 0.0
    if hit:
        bh, sl = _trace(
            bx,
            by,
            bz,
            -dx,
            -dy,
            -dz,
            1.0 - t_out,
            1.0 - tf,
            r,
            min_step,
            flat,
            nx,
            ny,
            nz,
            ox,
            oy,
            oz,
            cell,
            inv_cell,
            box,
            bmin,
            extrapolate,
        )
        tl = 1.0 - sl if bh else tf
        pen = max(tl - tf, 0.0) * length
    else:
        tf = 1.0
    return hit, tf, tf * length, pen


# The loops over rows, each over the rows [lo, hi) of its batch (``compiled._run`` splits a
# large batch between threads: the GIL released, the rows independent, so the same bits on any
# number of threads). Serial loops compile in less than numba's parallel ones, and run as fast
# per row once numba's reference counting is off (``_nrt=False``: they allocate nothing).
_rows_jit = njit(cache=True, nogil=True, _nrt=False, no_cfunc_wrapper=True)


@intrinsic
def _prefetch(typingctx, arr, idx):
    """A hint that arr[idx] will be read soon: LLVM's prefetch, into every cache level. It
    changes no value; a scattered point's grid cell is then on its way while the rows before it
    compute."""
    sig = types.void(arr, idx)

    def codegen(context, builder, signature, args):
        a = context.make_array(signature.args[0])(context, builder, args[0])
        i8p = ir.IntType(8).as_pointer()
        i32 = ir.IntType(32)
        fn = builder.module.declare_intrinsic(
            "llvm.prefetch", [i8p], ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32])
        )
        ptr = builder.bitcast(builder.gep(a.data, [args[1]]), i8p)
        # a read (0), kept in every cache level (3), of data (1)
        builder.call(fn, [ptr, ir.Constant(i32, 0), ir.Constant(i32, 3), ir.Constant(i32, 1)])
        return context.get_dummy_value()

    return sig, codegen


#: rows ahead whose grid cell ``_prefetch_cell`` asks for
_AHEAD = 4


@_jit
def _prefetch_cell(p, m, flat, nx, ny, nz, ox, oy, oz, inv_cell):
    """Prefetch the cache lines ``_lookup`` reads for row m of p, the cell found as ``_lookup``
    finds it."""
    mu = _u(m)
    cx = min(max((p[mu, 0] - ox) * inv_cell, 0.0), float(nx - 1))
    cy = min(max((p[mu, 1] - oy) * inv_cell, 0.0), float(ny - 1))
    cz = min(max((p[mu, 2] - oz) * inv_cell, 0.0), float(nz - 1))
    sy = nz
    sx = ny * nz
    b = min(int(cx), nx - 2) * sx + min(int(cy), ny - 2) * sy + min(int(cz), nz - 2)
    _prefetch(flat, b)
    _prefetch(flat, b + sy)
    _prefetch(flat, b + sx)
    _prefetch(flat, b + sx + sy)


@_rows_jit
def _signed_rows(lo, hi, p, flat, nx, ny, nz, origin, cell, box, bmin, out):
    inv_cell = 1.0 / cell
    for n in range(lo, hi):
        if n + _AHEAD < hi:
            _prefetch_cell(p, n + _AHEAD, flat, nx, ny, nz, origin[0], origin[1], origin[2], inv_cell)
        m = _u(n)
        out[m] = _signed(
            flat,
            nx,
            ny,
            nz,
            origin[0],
            origin[1],
            origin[2],
            cell,
            inv_cell,
            box,
            bmin,
            True,
            p[m, 0],
            p[m, 1],
            p[m, 2],
        )


@intrinsic
def _stack(typingctx, rows, cols, dtype):
    """A (rows, cols) C-ordered array of ``dtype`` (rows, cols: constants) on the calling loop's
    stack: scratch for one batch of rows that costs no allocation, keeps no reference count and
    is private to the thread."""
    if not (isinstance(rows, types.IntegerLiteral) and isinstance(cols, types.IntegerLiteral)):
        return None
    arr = types.Array(dtype.dtype, 2, "C")

    def codegen(context, builder, signature, args):
        n, k = rows.literal_value, cols.literal_value
        item = context.get_value_type(dtype.dtype)
        size = context.get_abi_sizeof(item)
        intp = context.get_value_type(types.intp)
        out = context.make_array(arr)(context, builder)
        context.populate_array(
            out,
            data=cgutils.alloca_once(builder, item, size=n * k),
            shape=[intp(n), intp(k)],
            strides=[intp(k * size), intp(size)],
            itemsize=intp(size),
            meminfo=None,
        )
        return out._getvalue()

    return arr(rows, cols, dtype), codegen


#: rows per batch of ``_nearest_rows``: its scratch, 21 x 16 doubles, stays in the first-level
#: cache, and a batch is long enough for the vector passes
_BATCH = 16


@_rows_jit
def _nearest_rows(lo, hi, p, flat, nx, ny, nz, origin, cell, box, bmin, face_flat, face_normals, s, f, pt, nr):
    """``_nearest_one`` over rows [lo, hi), a batch of ``_BATCH`` rows at a time in four passes:
    the cells and fractions; the scattered reads (the cell's corners, the nearest node's face
    and its normal); the trilinear value, gradient and direction; the stores, with the rare rows
    outside the grid box. The first and third read no memory that depends on a row, so LLVM
    runs them on the vector unit. The same operations in the same order as ``_lookup``,
    ``_gradient`` and ``_nearest_xyz``, so the same bits: a corner difference is taken in
    float32, as there, before it is widened."""
    # the scratch, a column per row of the batch. w: 0-2 the fractions, 3 the squared distance
    # to the grid box in cells, 4-11 each z-edge's first corner and its difference, 12-13 the
    # differences of those differences along y, 14-16 the face normal, 17-19 the direction,
    # 20 the trilinear value. iw: 0 the cell's base node, 1 the nearest node, 2 its face.
    w = _stack(21, _BATCH, np.float64)
    iw = _stack(3, _BATCH, np.int64)
    inv_cell = 1.0 / cell
    ox, oy, oz = origin[0], origin[1], origin[2]
    ux, uy, uz = float(nx - 1), float(ny - 1), float(nz - 1)
    # min(int(c), n - 2) as a float: c >= 0 once clamped, so its floor is its truncation
    mx, my, mz = float(nx - 2), float(ny - 2), float(nz - 2)
    sy = nz
    sx = ny * nz
    for b0 in range(lo, hi, _BATCH):
        m = min(_BATCH, hi - b0)
        # a short last batch repeats its last row to fill the vector passes (a constant trip
        # count: no remainder loops), and stores only its own rows
        last = b0 + m - 1
        for j in range(_BATCH):
            r = _u(min(b0 + j, last))
            gx = (p[r, 0] - ox) * inv_cell
            gy = (p[r, 1] - oy) * inv_cell
            gz = (p[r, 2] - oz) * inv_cell
            cx = min(max(gx, 0.0), ux)
            cy = min(max(gy, 0.0), uy)
            cz = min(max(gz, 0.0), uz)
            ix = min(math.floor(cx), mx)
            iy = min(math.floor(cy), my)
            iz = min(math.floor(cz), mz)
            w[0, j] = cx - ix
            w[1, j] = cy - iy
            w[2, j] = cz - iz
            w[3, j] = (gx - cx) * (gx - cx) + (gy - cy) * (gy - cy) + (gz - cz) * (gz - cz)
            iw[0, j] = int(ix) * sx + int(iy) * sy + int(iz)
            iw[1, j] = int(np.rint(cx)) * sx + int(np.rint(cy)) * sy + int(np.rint(cz))
        for j in range(_BATCH):
            b = iw[0, j]
            c000, c001 = flat[_u(b)], flat[_u(b + 1)]
            c010, c011 = flat[_u(b + sy)], flat[_u(b + sy + 1)]
            c100, c101 = flat[_u(b + sx)], flat[_u(b + sx + 1)]
            c110, c111 = flat[_u(b + sx + sy)], flat[_u(b + sx + sy + 1)]
            w[4, j], w[5, j] = c000, c001 - c000
            w[6, j], w[7, j] = c010, c011 - c010
            w[8, j], w[9, j] = c100, c101 - c100
            w[10, j], w[11, j] = c110, c111 - c110
            w[12, j] = (c011 - c010) - (c001 - c000)
            w[13, j] = (c111 - c110) - (c101 - c100)
            fj = face_flat[_u(iw[1, j])]
            iw[2, j] = fj
            fu = _u(fj)
            w[14, j], w[15, j], w[16, j] = face_normals[fu, 0], face_normals[fu, 1], face_normals[fu, 2]
        for j in range(_BATCH):
            fx, fy, fz = w[0, j], w[1, j], w[2, j]
            c000, d00, c010, d01 = w[4, j], w[5, j], w[6, j], w[7, j]
            c100, d10, c110, d11 = w[8, j], w[9, j], w[10, j], w[11, j]
            z00 = c000 + d00 * fz
            z01 = c010 + d01 * fz
            z10 = c100 + d10 * fz
            z11 = c110 + d11 * fz
            y0 = z00 + (z01 - z00) * fy
            y1 = z10 + (z11 - z10) * fy
            w[20, j] = y0 + (y1 - y0) * fx
            a0 = z01 - z00
            a1 = z11 - z10
            e0 = d00 + w[12, j] * fy
            e1 = d10 + w[13, j] * fy
            gx = (y1 - y0) * inv_cell
            gy = (a0 + (a1 - a0) * fx) * inv_cell
            gz = (e0 + (e1 - e0) * fx) * inv_cell
            gn = math.sqrt(gx * gx + gy * gy + gz * gz)
            big = gn > 1e-6
            # the divisor is 1 where the quotient is not used: no division by zero
            gd = gn if big else 1.0
            w[17, j] = gx / gd if big else w[14, j]
            w[18, j] = gy / gd if big else w[15, j]
            w[19, j] = gz / gd if big else w[16, j]
        for j in range(m):
            r = _u(b0 + j)
            px, py, pz = p[r, 0], p[r, 1], p[r, 2]
            sj = w[20, j]
            if w[3, j] > 0.0:
                sj = _outside(
                    flat, nx, ny, nz, ox, oy, oz, cell, inv_cell, box, bmin, px, py, pz, math.sqrt(w[3, j]) * cell
                )
            f[r] = iw[2, j]
            nr[r, 0], nr[r, 1], nr[r, 2] = w[14, j], w[15, j], w[16, j]
            pt[r, 0] = px - sj * w[17, j]
            pt[r, 1] = py - sj * w[18, j]
            pt[r, 2] = pz - sj * w[19, j]
            s[r] = sj


@_rows_jit
def _yaw_frame_rows(lo, hi, points, t, c, s, out):
    """out[n, m] = Rz(yaw_n)^T (points[m] - t[n]) with c, s = cos, sin(yaw_n), as
    ``transforms._rotate_into``'s yaw path computes it (x c + y s, y c - x s, z), frames n in
    [lo, hi)."""
    for n in range(lo, hi):
        cn, sn = c[n], s[n]
        tx, ty, tz = t[n, 0], t[n, 1], t[n, 2]
        for m in range(points.shape[0]):
            x = points[m, 0] - tx
            y = points[m, 1] - ty
            out[n, m, 0] = x * cn + y * sn
            out[n, m, 1] = y * cn - x * sn
            out[n, m, 2] = points[m, 2] - tz


# ------------------------------------------------------------------ the normal term's arithmetic
# ``MeasurementModel.normal_residual`` in two serial passes (a few arithmetic operations per row:
# they never pay for a second thread) around numpy's arctan2 (numpy's runs on the
# vector unit and differs from the C library's, numba's, in the last bits; numpy's float64 cos and
# sin are the C library's, so they run here): each line repeats the numpy expression's operations in its order. A dot product
# as ``np.einsum("ij,ij->i")`` sums it on this CPU's vector unit, ((x0 y0 + x2 y2) + x1 y1) + 0
# (the + 0 turns a -0 into +0, as einsum's zero-filled lanes do: arctan2 tells them apart); a norm as
# ``np.linalg.norm(axis=1)`` does, sqrt((x0^2 + x1^2) + x2^2).
@_loop_jit
def _arc_prepare(z, nf, d, cos_zn, c, st, u, zu):
    """Per row: cos_zn = clip(z . n, -1, 1); w = -d, c = w . n, t = w - c n, st = |t|,
    u = t / st (0 where st <= 1e-9), zu = z . u."""
    for i in range(z.shape[0]):
        z0, z1, z2 = z[i, 0], z[i, 1], z[i, 2]
        n0, n1, n2 = nf[i, 0], nf[i, 1], nf[i, 2]
        cz = ((z0 * n0 + z2 * n2) + z1 * n1) + 0.0
        if cz < -1.0:
            cz = -1.0
        elif cz > 1.0:
            cz = 1.0
        cos_zn[i] = cz
        w0, w1, w2 = -d[i, 0], -d[i, 1], -d[i, 2]
        cc = ((w0 * n0 + w2 * n2) + w1 * n1) + 0.0
        c[i] = cc
        t0, t1, t2 = w0 - cc * n0, w1 - cc * n1, w2 - cc * n2
        s = math.sqrt((t0 * t0 + t1 * t1) + t2 * t2)
        st[i] = s
        if s > 1e-9:
            u0, u1, u2 = t0 / s, t1 / s, t2 / s
        else:
            u0, u1, u2 = 0.0, 0.0, 0.0
        u[i, 0], u[i, 1], u[i, 2] = u0, u1, u2
        zu[i] = ((z0 * u0 + z2 * u2) + z1 * u1) + 0.0


@_loop_jit
def _arc_finish(z, nf, u, phi, phi_max, out):
    """Per row: |z - (cos(phi) n + sin(phi) u)| (phi = 0 and phi = phi_max, the clipped rows,
    as in ``_touch_finish``)."""
    c_max, s_max = math.cos(phi_max), math.sin(phi_max)
    for i in range(z.shape[0]):
        ph = phi[i]
        if ph == 0.0:
            cp, sp = 1.0, ph
        elif ph == phi_max:
            cp, sp = c_max, s_max
        else:
            cp, sp = math.cos(ph), math.sin(ph)
        e0 = z[i, 0] - (cp * nf[i, 0] + sp * u[i, 0])
        e1 = z[i, 1] - (cp * nf[i, 1] + sp * u[i, 1])
        e2 = z[i, 2] - (cp * nf[i, 2] + sp * u[i, 2])
        out[i] = math.sqrt((e0 * e0 + e1 * e1) + e2 * e2)


@_loop_jit
def _chord(z, nf, out):
    """Per row: |z - n| (the normal residual without friction)."""
    for i in range(z.shape[0]):
        e0, e1, e2 = z[i, 0] - nf[i, 0], z[i, 1] - nf[i, 1], z[i, 2] - nf[i, 2]
        out[i] = math.sqrt((e0 * e0 + e1 * e1) + e2 * e2)


# ------------------------------------------------------------------ the decision's touch rows
# ``InformationGain.outcome_log_likelihoods`` for contact outcomes, one row per (particle i,
# outcome j), in one pass: the outcome's stop, contact point, normal and motion direction into
# particle i's (yaw-only) frame as ``_yaw_frame_rows`` moves them, the partial segment's
# sweep, the nearest face of the contact point and the normal term's dot products, as the
# separate kernels and ``_arc_prepare`` compute them; nothing of shape (P, U, 3) is
# stored. ``_touch_finish`` is ``_arc_finish`` on the same rows, the frames
# and the tangent direction recomputed (the same operations give the same values).
@_jit
def _yaw(x, y, z, tx, ty, tz, cn, sn):
    """One point into a yaw-only frame, as ``_yaw_frame_rows`` computes it."""
    x = x - tx
    y = y - ty
    return x * cn + y * sn, y * cn - x * sn, z - tz


@_jit
def _arc_dots(z0, z1, z2, n0, n1, n2, d0, d1, d2):
    """``_arc_prepare`` for one row -> (cos_zn, c, st, u0, u1, u2, zu)."""
    cz = ((z0 * n0 + z2 * n2) + z1 * n1) + 0.0
    if cz < -1.0:
        cz = -1.0
    elif cz > 1.0:
        cz = 1.0
    w0, w1, w2 = -d0, -d1, -d2
    cc = ((w0 * n0 + w2 * n2) + w1 * n1) + 0.0
    t0, t1, t2 = w0 - cc * n0, w1 - cc * n1, w2 - cc * n2
    s = math.sqrt((t0 * t0 + t1 * t1) + t2 * t2)
    if s > 1e-9:
        u0, u1, u2 = t0 / s, t1 / s, t2 / s
    else:
        u0, u1, u2 = 0.0, 0.0, 0.0
    return cz, cc, s, u0, u1, u2, ((z0 * u0 + z2 * u2) + z1 * u1) + 0.0


@_rows_jit
def _touch_rows(
    row_lo,
    row_hi,
    t,
    cs,
    sn,
    local_w,
    m_idx,
    stops,
    points,
    normals,
    dirs,
    cpen,
    chit,
    r,
    lo,
    hi,
    min_step,
    flat,
    nx,
    ny,
    nz,
    origin,
    cell,
    box,
    bmin,
    extrapolate,
    face_flat,
    face_normals,
    arc,
    out_pen,
    out_hit,
    out_d,
    out_face,
    out_dn,
    out_cz,
    out_c,
    out_st,
    out_zu,
):
    inv_cell = 1.0 / cell
    ox, oy, oz = origin[0], origin[1], origin[2]
    nu = stops.shape[0]
    for row in range(row_lo, row_hi):
        i = row // nu
        j = row - i * nu
        ru, iu, ju = _u(row), _u(i), _u(j)
        cn, snn = cs[iu], sn[iu]
        tx, ty, tz = t[iu, 0], t[iu, 1], t[iu, 2]
        bx, by, bz = _yaw(stops[ju, 0], stops[ju, 1], stops[ju, 2], tx, ty, tz, cn, snn)
        ku = _u(m_idx[ju] - 1)
        hit, _, _, pen = _sweep_ab(
            local_w[iu, ku, 0],
            local_w[iu, ku, 1],
            local_w[iu, ku, 2],
            bx,
            by,
            bz,
            r,
            lo,
            hi,
            min_step,
            flat,
            nx,
            ny,
            nz,
            ox,
            oy,
            oz,
            cell,
            inv_cell,
            box,
            bmin,
            extrapolate,
        )
        out_pen[ru] = cpen[iu, ku] + pen
        out_hit[ru] = chit[iu, ku] > 0 or hit
        px, py, pz = _yaw(points[ju, 0], points[ju, 1], points[ju, 2], tx, ty, tz, cn, snn)
        s, f, _, _, _, n0, n1, n2 = _nearest_xyz(
            px, py, pz, flat, nx, ny, nz, ox, oy, oz, cell, inv_cell, box, bmin, face_flat, face_normals
        )
        out_d[ru] = abs(s)
        out_face[ru] = f
        z0, z1, z2 = _yaw(normals[ju, 0], normals[ju, 1], normals[ju, 2], 0.0, 0.0, 0.0, cn, snn)
        if arc:
            d0, d1, d2 = _yaw(dirs[ju, 0], dirs[ju, 1], dirs[ju, 2], 0.0, 0.0, 0.0, cn, snn)
            cz, cc, st, _, _, _, zu = _arc_dots(z0, z1, z2, n0, n1, n2, d0, d1, d2)
            out_cz[ru], out_c[ru], out_st[ru], out_zu[ru] = cz, cc, st, zu
        else:
            e0, e1, e2 = z0 - n0, z1 - n1, z2 - n2
            out_dn[ru] = math.sqrt((e0 * e0 + e1 * e1) + e2 * e2)


@_loop_jit
def _touch_finish(cs, sn, normals, dirs, face, face_normals, phi, phi_max, out_dn):
    # phi is mostly clipped to 0 or to phi_max: cos(+-0) = 1 and sin(+-0) = +-0 exactly, and
    # cos, sin of phi_max are the same C library calls made once
    c_max, s_max = math.cos(phi_max), math.sin(phi_max)
    nu = normals.shape[0]
    for row in range(cs.shape[0] * nu):
        i = row // nu
        j = row - i * nu
        ru, iu, ju = _u(row), _u(i), _u(j)
        cn, snn = cs[iu], sn[iu]
        fu = _u(face[ru])
        n0, n1, n2 = face_normals[fu, 0], face_normals[fu, 1], face_normals[fu, 2]
        z0, z1, z2 = _yaw(normals[ju, 0], normals[ju, 1], normals[ju, 2], 0.0, 0.0, 0.0, cn, snn)
        d0, d1, d2 = _yaw(dirs[ju, 0], dirs[ju, 1], dirs[ju, 2], 0.0, 0.0, 0.0, cn, snn)
        _, _, _, u0, u1, u2, _ = _arc_dots(z0, z1, z2, n0, n1, n2, d0, d1, d2)
        ph = phi[ru]
        if ph == 0.0:
            cp, sp = 1.0, ph
        elif ph == phi_max:
            cp, sp = c_max, s_max
        else:
            cp, sp = math.cos(ph), math.sin(ph)
        e0 = z0 - (cp * n0 + sp * u0)
        e1 = z1 - (cp * n1 + sp * u1)
        e2 = z2 - (cp * n2 + sp * u2)
        out_dn[ru] = math.sqrt((e0 * e0 + e1 * e1) + e2 * e2)


@_rows_jit
def _sweep_path_rows(
    row_lo, row_hi, pts, r, lo, hi, min_step, flat, nx, ny, nz, origin, cell, box, bmin, extrapolate, hit, t, dist, pen
):
    """sweep_segments with the grid tracer over the segments pts[n, k] -> pts[n, k+1] of
    (N, K+1, 3) paths, row n * K + k for rows in [row_lo, row_hi), read in place ((N, 2, 3)
    segments are paths of one)."""
    inv_cell = 1.0 / cell
    ox, oy, oz = origin[0], origin[1], origin[2]
    k = pts.shape[1] - 1
    for row in range(row_lo, row_hi):
        n = row // k
        j = row - n * k
        ru, pu, ju, ju1 = _u(row), _u(n), _u(j), _u(j + 1)
        h, tf, d, p = _sweep_ab(
            pts[pu, ju, 0],
            pts[pu, ju, 1],
            pts[pu, ju, 2],
            pts[pu, ju1, 0],
            pts[pu, ju1, 1],
            pts[pu, ju1, 2],
            r,
            lo,
            hi,
            min_step,
            flat,
            nx,
            ny,
            nz,
            ox,
            oy,
            oz,
            cell,
            inv_cell,
            box,
            bmin,
            extrapolate,
        )
        hit[ru] = h
        t[ru] = tf
        dist[ru] = d
        pen[ru] = p


# ------------------------------------------------------------------ the filter's weight arithmetic
# Serial passes over particles that repeat numpy's expressions in its order, so that the results
# are numpy's to the bit. numpy sums an (N, D) array over axis 0 (D >= 2, C order) by adding the
# rows in turn to 0.0, which a pass does as it goes (``_weighted_sum``); a contiguous run of
# values (one column, or the F-ordered x[:, ang]) numpy sums pairwise: a pass writes those
# values and numpy's own sum adds them (a pairwise sum compiled here would cost more first-run
# compile time than the pass it saves). A cumulative sum starts from the first element. numpy's
# ``exp``, ``log`` and ``arctan2`` run on the vector unit and differ from the C library's
# (numba's) in the last bits, so they stay numpy's, between the passes; ``log1p``, the C
# library's ``exp`` inside ``np.logaddexp``, ``sin`` and ``cos`` are the C library's in both.
@_loop_jit
def _weighted_sum(w, x, out):
    """``belief.weighted_sum`` for x (N, D), D >= 2: out = (w[:, None] * x).sum(axis=0) in
    numpy's order, the rows in turn from 0.0."""
    n, dcols = x.shape
    for j in range(dcols):
        out[j] = 0.0
    for i in range(n):
        wi = w[i]
        for j in range(dcols):
            out[j] += wi * x[i, j]


@_jit
def _logaddexp(x, y):
    """numpy's ``npy_logaddexp`` (its C-library exp and log1p)."""
    if x == y:
        return x + 0.6931471805599453
    tmp = x - y
    if tmp > 0:
        return x + math.log1p(math.exp(-tmp))
    if tmp <= 0:
        return y + math.log1p(math.exp(tmp))
    return tmp


@_loop_jit
def _touch_terms(log_free, d, dn, sigma_p, sigma_n, log_keep, floor, cut, outlier, loglik, m2):
    """``MeasurementModel.touch_log_likelihood`` per row: the normal term with its outlier
    component (``log_normal_term``), then log_free - 0.5 (d / sigma_p)^2 + log_n and the squared
    Mahalanobis (d / sigma_p)^2 - 2 log_n (m2 of length 0: not wanted)."""
    want_m2 = m2.shape[0] > 0
    for i in range(d.shape[0]):
        e = dn[i] / sigma_n
        q = -0.5 * (e * e)
        if outlier:
            x = log_keep + q
            if x - floor < cut:
                ln = floor
            else:
                ln = _logaddexp(x, floor)
        else:
            ln = q
        r = d[i] / sigma_p
        sq = r * r
        loglik[i] = (log_free[i] - 0.5 * sq) + ln
        if want_m2:
            m2[i] = sq - 2.0 * ln


@_loop_jit
def _path_terms(pen, hit, pen_sum, penetrated):
    """``MeasurementModel.path_log_free``'s sums per row of (N, K) segments, K < 8:
    pen_sum = pen.sum(axis=1) (numpy adds a run shorter than 8 in turn, from 0.0) and
    penetrated = hit.any(axis=1) & (pen_sum > 0)."""
    n, k = pen.shape
    for i in range(n):
        s = 0.0
        h = False
        for j in range(k):
            s += pen[i, j]
            h = h or hit[i, j]
        pen_sum[i] = s
        penetrated[i] = h and s > 0


@_loop_jit
def _systematic_indices(w, u0, idx):
    """``inference.systematic_resample``'s indices from normalised weights w (N,): the
    cumulative sum (its last entry set to 1), the n points (u0 + i) / n, each's
    ``searchsorted(side="right")`` (one merge pass: the points increase), clipped to N - 1."""
    nw = w.shape[0]
    n = idx.shape[0]
    # c[j], the cumulative sum's entry j, is taken as j advances: the same additions in the same
    # order as the whole sum would take them, and no array allocated
    s = w[0]
    cj = 1.0 if nw == 1 else s
    j = 0
    for i in range(n):
        u = (u0 + i) / n
        while j < nw and cj <= u:
            j += 1
            if j == nw - 1:
                cj = 1.0
            elif j < nw:
                s += w[j]
                cj = s
        idx[i] = j if j < nw else nw - 1


@_loop_jit
def _spread_means(x, w, fold_j, fold_period, fold_mul, ang, mean, sv, cv):
    """``ParticleFilter.jitter_sigma``'s first pass, in place on x (a copy of the particles):
    the yaw column fold_j (-1: none) folded, mod(x, period) * 2 pi / period; mean = the
    weighted sum of x when D >= 2 (else left to numpy); sv, cv (K, N) = w sin and w cos of the
    angular columns ang (K,), for numpy to sum pairwise (x[:, ang] is F-ordered in numpy)."""
    n, dcols = x.shape
    if fold_j >= 0:
        for i in range(n):
            x[i, fold_j] = (x[i, fold_j] % fold_period) * fold_mul
    if dcols >= 2:
        _weighted_sum(w, x, mean)
    for i in range(n):
        wi = w[i]
        for m in range(ang.shape[0]):
            a = x[i, ang[m]]
            sv[m, i] = wi * math.sin(a)
            cv[m, i] = wi * math.cos(a)


@_loop_jit
def _spread_second(x, w, mean, ang, circ, out, prod):
    """``jitter_sigma``'s second pass: the weighted sum of dev * dev, dev = x - mean with the
    angular columns ang (K,) wrapped about circ (K,), (a - circ + pi) % 2 pi - pi: into out
    when D >= 2, else the (N,) products into prod for numpy to sum pairwise."""
    n, dcols = x.shape
    two_pi = 2.0 * np.pi
    # column by column (each column's sum still taken over the rows in order, as numpy's
    # row-by-row sum takes it): a column's kind and centre are read once
    for j in range(dcols):
        m = -1
        for k in range(ang.shape[0]):
            if ang[k] == j:
                m = k
        acc = 0.0
        if m >= 0:
            c = circ[m]
            for i in range(n):
                v = (x[i, j] - c + np.pi) % two_pi - np.pi
                if dcols >= 2:
                    acc += w[i] * (v * v)
                else:
                    prod[i] = w[i] * (v * v)
        else:
            mj = mean[j]
            for i in range(n):
                v = x[i, j] - mj
                if dcols >= 2:
                    acc += w[i] * (v * v)
                else:
                    prod[i] = w[i] * (v * v)
        if dcols >= 2:
            out[j] = acc


@_jit
def _wrap(v, lo, two_pi):
    """lo + (v - lo) % 2 pi as numpy computes it (``%``: fmod, then the divisor's sign)."""
    r = v - lo
    # fmod(r, 2 pi) is r itself for 0 < r < 2 pi (zeros take the sign rule)
    return lo + (r if 0.0 < r < two_pi else r % two_pi)


@_jit
def _clamp(v, lo, hi):
    """numpy's clip loop on one value: a NaN kept; max(v, lo) is v only when v > lo, then
    min(., hi) is v only when v < hi."""
    if v == v:
        if not v > lo:
            v = lo
        if not v < hi:
            v = hi
    return v


# ``ConfigurationSpace.clip`` column by column (a column's bounds and kind are read once, and
# its rows run through one branch-free loop): the periodic columns wrapped into
# [low, low + 2 pi), the others clipped, each value as ``clip_numpy`` computes it.
@_loop_jit
def _clip_space(x, low, high, per, out):
    """``ConfigurationSpace.clip`` of (N, D) x without a face DOF, numpy's to the bit."""
    n, dcols = x.shape
    two_pi = 2.0 * np.pi
    for j in range(dcols):
        lo, hi = low[j], high[j]
        if per[j]:
            for i in range(n):
                out[i, j] = _wrap(x[i, j], lo, two_pi)
        else:
            for i in range(n):
                out[i, j] = _clamp(x[i, j], lo, hi)


@_loop_jit
def _jitter_clip(x, z, sig, low, high, per, out):
    """``clip(x + z * sig)`` of (N, D) x and noise z, sig (D,), numpy's to the bit: the product
    and the sum rounded one after the other, as numpy's two passes round them."""
    n, dcols = x.shape
    two_pi = 2.0 * np.pi
    for j in range(dcols):
        lo, hi, sj = low[j], high[j], sig[j]
        if per[j]:
            for i in range(n):
                out[i, j] = _wrap(x[i, j] + z[i, j] * sj, lo, two_pi)
        else:
            for i in range(n):
                out[i, j] = _clamp(x[i, j] + z[i, j] * sj, lo, hi)


@_loop_jit
def _rotation_fill(c, s, out):
    """R = Rz(yaw) Ry(pitch) Rx(roll) of each row's cosines c and sines s (roll, pitch, yaw),
    every entry as ``transforms.rotation_matrices_numpy`` computes it, left to right."""
    for i in range(c.shape[0]):
        cr, cp, cy = c[i, 0], c[i, 1], c[i, 2]
        sr, sp, sy = s[i, 0], s[i, 1], s[i, 2]
        out[i, 0, 0] = cy * cp
        out[i, 0, 1] = cy * sp * sr - sy * cr
        out[i, 0, 2] = cy * sp * cr + sy * sr
        out[i, 1, 0] = sy * cp
        out[i, 1, 1] = sy * sp * sr + cy * cr
        out[i, 1, 2] = sy * sp * cr - cy * sr
        out[i, 2, 0] = -sp
        out[i, 2, 1] = cp * sr
        out[i, 2, 2] = cp * cr


# ------------------------------------------------------------------ frames with roll or pitch
# ``transforms._rotate_into``'s general path is numpy's matmul of (N, M, 3) row vectors with
# (N, 3, 3) rotations, one small product per frame. numpy hands each to BLAS or to its own
# loop, and which one (and so the rounding) depends on the build and on M: ``compiled``
# checks on fixed rows which of the two orders below reproduces numpy's matmul to the bit for
# a given M, and uses this loop only then.
@intrinsic
def _fma(typingctx, a, b, c):
    """a * b + c rounded once (LLVM's fma intrinsic: the FMA instruction where the CPU has it)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        d = ir.DoubleType()
        fn = builder.module.declare_intrinsic("llvm.fma", [d], ir.FunctionType(d, [d, d, d]))
        return builder.call(fn, args)

    return sig, codegen


@_loop_jit
def _frame_rotate(p, t, R, fused, out):
    """out[n, m] = (p[m] - t[n]) R[n] for (M, 3) p, (N, 3) t and (N, 3, 3) R: each entry
    sum_k d_k R[n, k, j] as fma(d2, R2j, fma(d1, R1j, d0 * R0j)) (fused) or
    (d0 R0j + d1 R1j) + d2 R2j, the differences d = p[m] - t[n] as numpy takes them."""
    for n in range(t.shape[0]):
        t0, t1, t2 = t[n, 0], t[n, 1], t[n, 2]
        for m in range(p.shape[0]):
            d0, d1, d2 = p[m, 0] - t0, p[m, 1] - t1, p[m, 2] - t2
            for j in range(3):
                r0, r1, r2 = R[n, 0, j], R[n, 1, j], R[n, 2, j]
                if fused:
                    out[n, m, j] = _fma(d2, r2, _fma(d1, r1, d0 * r0))
                else:
                    out[n, m, j] = (d0 * r0 + d1 * r1) + d2 * r2
