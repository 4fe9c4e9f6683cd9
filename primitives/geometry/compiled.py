"""Compiled (numba) loops of the grid kernel: trilinear lookup, nearest and swept-sphere tracing.

The numpy implementation (``DistanceGrid.lookup`` / ``outside``, ``tracing.sphere_trace``)
iterates over shrinking masks with many gathers; here each point or segment is one compiled
loop (``numba_loops.py``) over rows, a batch split between threads (``max_threads``, or
``threads``) from ``PARALLEL_ROWS[kernel]`` rows; below, where the split was measured to pay on
batches of that size (``_Pace``), else on one thread. Same arithmetic, same semantics:

- ``grid_signed`` / ``grid_nearest``: ``DistanceGrid.lookup`` (float32 node values, their
  differences taken in float32 as numpy does) and ``DistanceGrid.outside``, point by point;
  equal to the numpy path to rounding (|diff| <= 1e-12 m, the same faces).
- ``grid_sweep``: ``tracing.sweep_segments`` with ``GridGeometry._trace``: clip to the mesh's
  box dilated by r, sphere-trace from p0 with steps max(gap, min_step), the crossing
  interpolated linearly between the last two samples, then the same from p1 back to the first
  contact for the penetration (an upper bound across re-entries). Each segment is traced alone
  to its end, so the numpy path's batch-dependent shortcut (its last 64 segments finished by
  sampling every min_step) does not exist here. Against the numpy tracer without that shortcut
  (``GridGeometry.dense_tail = 0``): the same hit/miss and first contact / penetration within
  ~2e-9 m (float32 vs float64 interpolation); against the default numpy tracer: hit/miss
  differs on ~1 segment in 4,000 and first contact up to ~0.6 mm on a few grazing ones, inside
  the grid's own error against the exact kernel (tests/test_geometry_compiled.py).
- ``yaw_object_frame``: ``transforms.to_object_frame``'s yaw-only path, bit for bit.
- ``grid_sweep_path``: the sweep of (N, K+1, 3) paths' segments read in place; ``grid_sweep``'s
  (N, 2, 3) segments are paths of one segment (one kernel).
- ``touch_rows``: the decision's contact-outcome terms, one pass per (particle, outcome) row
  (``InformationGain._fused_contact_terms``), inlining the same row kernels: bit for bit.
- ``arc_residual`` / ``chord``: ``MeasurementModel.normal_residual`` (the arc model, and
  without friction), bit for bit: the products and sums in numpy's order, numpy's own
  arctan2 between the two passes (cos and sin are the C library's in both).

``ENABLED`` is the one switch: False (or numba not importable, or the environment variable
``ACTSENSE_NUMBA=0``) makes ``GridGeometry`` and ``transforms`` use the numpy path. numba is
imported on first use, so a process that never queries a grid does not pay for its import.
``cache=True`` stores the machine code in ``paths.numba_cache_dir()`` (``NUMBA_CACHE_DIR``, else
``numba/`` in actsense's cache directory, beside the marker ``engine/run/prepare.py`` keeps of
it; numba falls back on ``__pycache__`` next to ``numba_loops.py`` when that is not writable):
the first call on a new machine compiles every kernel (``warm_up``), later processes load the
compiled code instead, which is much faster (docs/performance.md gives the times).
``compile_in_processes`` compiles disjoint shares of the kernels (``partition``) in other
processes into that cache, for ``engine/run/prepare.py`` when the machine has cores to spare
(``compile_processes``).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import os
import threading
import time

import numpy as np

from actsense.primitives.geometry.paths import numba_cache_dir

# numba reads NUMBA_CACHE_DIR when it is imported (on first use, below); processes started from
# this one (a bench's workers) inherit the same place
os.environ.setdefault("NUMBA_CACHE_DIR", str(numba_cache_dir()))

#: Use the compiled loops when numba imports (False: the numpy path; env ACTSENSE_NUMBA=0 too).
ENABLED = os.environ.get("ACTSENSE_NUMBA", "1") != "0"
#: The kernels module once imported; False when numba cannot be imported (numpy path).
_LOOPS = None
#: Rows from which each kernel's batch is always split between threads (below, ``_Pace`` decides). A
#: parallel region ends when its slowest thread does: on a machine whose other cores are busy,
#: the helper thread waits a scheduler time slice (milliseconds) before it runs, which only a
#: batch of several milliseconds of one thread's work can pay for. The rows per kernel are
#: about that much work (a nearest row is a few memory reads that scattered points miss the
#: caches with, a sweep row tens of lookups, a frame row a few multiplications);
#: docs/performance.md gives the measurements. Results do not depend on the thread count.
PARALLEL_ROWS = {
    "signed": 32768,
    "nearest": 32768,
    "sweep": 16384,
    "yaw_frame": 1 << 20,
    "touch_rows": 16384,
}
#: Below PARALLEL_ROWS, a batch of at least this much of one thread's work (seconds, by the
#: kernel's measured time per row) is split when splitting has been measured to pay on batches
#: of its size: while the other cores are idle a split ends a batch of this size sooner, while
#: they are busy it waits for a time slice (docs/performance.md).
SPLIT_FROM_S = 1e-4
#: serial batches of fewer rows are not timed (the clock's cost against the batch's)
_TIMED_ROWS = 512


def _loops():
    """The numba kernels module, imported on first use (numba's import is slow)."""
    global _LOOPS
    if _LOOPS is None:
        try:
            _place_cache()
            from actsense.primitives.geometry import numba_loops
        except ImportError:  # numba missing or unusable with this numpy: the numpy path
            _LOOPS = False
        else:
            _LOOPS = numba_loops
    return _LOOPS


def _place_cache() -> None:
    """numba imported before this module read no NUMBA_CACHE_DIR: give it the same place."""
    import sys

    config = getattr(sys.modules.get("numba.core.config"), "CACHE_DIR", None)
    if config is not None and not config:
        sys.modules["numba.core.config"].CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]


def enabled() -> bool:
    """True when the compiled loops are used (``ENABLED`` and numba importable)."""
    return bool(ENABLED and _loops())


#: the loop over rows each name of PARALLEL_ROWS runs (``numba_loops``)
_KERNELS = {
    "signed": "_signed_rows",
    "nearest": "_nearest_rows",
    "sweep": "_sweep_path_rows",
    "yaw_frame": "_yaw_frame_rows",
    "touch_rows": "_touch_rows",
}
#: this thread's limit set by ``threads`` (none set: ``max_threads()``)
_LOCAL = threading.local()
#: the threads that run a split batch's other parts, and the process that made them (created on
#: first use; a process forked from this one has none of its threads and makes its own)
_POOL: concurrent.futures.ThreadPoolExecutor | None = None
_POOL_PID = 0
_POOL_LOCK = threading.Lock()
#: the clock ``_run`` times its batches with
_clock = time.perf_counter


def max_threads() -> int:
    """The threads a batch may use: ``NUMBA_NUM_THREADS`` when set (a bench's workers set 1), else
    the cores this process may run on."""
    env = os.environ.get("NUMBA_NUM_THREADS", "")
    if env.strip().isdigit() and int(env) > 0:
        return int(env)
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


class _Pace:
    """One kernel's wall time per row on one thread and split between threads, and which way a
    batch below PARALLEL_ROWS takes.

    A batch of less than SPLIT_FROM_S of one thread's work (by the one-thread figure) runs on
    one thread. From there (the zone), the way measured faster per row is taken, and the other
    is tried again after 1 batch, then 2, 4, ... up to MAX_WAIT while it keeps losing: a machine
    that becomes busy (or idle) is followed within a few batches, and a split that waits for a
    time slice costs a busy machine one zone batch in MAX_WAIT once the back-off is full. The
    way taken follows an exponential average of its times; a trial replaces the other way's
    figure, stale by then. Unlocked: threads racing on a kernel can only lose a figure, never
    change a result (the bits do not depend on the split).
    """

    MAX_WAIT = 1024
    WEIGHT = 0.25

    def __init__(self):
        self.serial: float | None = None
        self.split: float | None = None
        self._wait = 0
        self._backoff = 1

    def in_zone(self, rows: int) -> bool:
        return self.serial is not None and self.serial * rows >= SPLIT_FROM_S

    def choose(self) -> bool:
        """For a batch in the zone: True to split it."""
        if self.split is None:
            return True
        faster = self.split < self.serial
        if self._wait > 0:
            self._wait -= 1
            return faster
        return not faster

    def record(self, split: bool, seconds: float, rows: int, zone: bool) -> None:
        """A batch of ``rows`` took ``seconds``, split or not; ``zone``: the way was chosen."""
        rate = seconds / rows
        if not zone:  # a batch below the zone: the one-thread figure, where it is the way taken
            if self.serial is None:
                self.serial = rate
            elif self.split is None or self.serial <= self.split:
                self.serial += self.WEIGHT * (rate - self.serial)
            return
        if self.split is None:  # the first split
            self.split, self._wait = rate, self._backoff
            return
        faster = self.split < self.serial
        known = self.split if split else self.serial
        if split == faster:
            rate = known + self.WEIGHT * (rate - known)
        else:  # a trial: it decides when the next one comes
            won = rate < (self.serial if split else self.split)
            self._backoff = 1 if won else min(2 * self._backoff, self.MAX_WAIT)
            self._wait = self._backoff
        if split:
            self.split = rate
        else:
            self.serial = rate


#: a _Pace per kernel and batch size (rows rounded down to a power of 2: a split's fixed cost,
#: its threads' waking, weighs on small batches more), in this process
_PACE: dict[tuple[str, int], _Pace] = {}


def _run(name: str, n: int, *args, work: int | None = None) -> None:
    """Run the loop ``name`` over rows [0, n) (of ``work`` rows, when a loop's row does ``work /
    n`` of them): from PARALLEL_ROWS[name] rows, or below it where its ``_PACE`` measured a split
    to pay, in equal contiguous parts, one per thread, this one included; else, or with
    one thread allowed, on this thread. The loops release the GIL and each row is computed
    alone, so the bits do not depend on the split."""
    fn = getattr(_loops(), _KERNELS[name])
    k = min(getattr(_LOCAL, "threads", None) or max_threads(), n)
    rows = n if work is None else work
    if k > 1 and rows >= PARALLEL_ROWS[name]:
        _split(_pool(), fn, n, k, args)
        return
    key = (name, rows.bit_length())
    pace = _PACE.get(key) or _PACE.setdefault(key, _Pace())
    zone = k > 1 and pace.in_zone(rows)
    if not zone and rows < _TIMED_ROWS:
        fn(0, n, *args)
        return
    split = zone and pace.choose()
    pool = _pool() if split else None  # its threads start outside the timing
    t0 = _clock()
    if split:
        _split(pool, fn, n, k, args)
    else:
        fn(0, n, *args)
    pace.record(split, _clock() - t0, rows, zone)


def _split(pool, fn, n: int, k: int, args: tuple) -> None:
    """fn over rows [0, n) in k equal contiguous parts, the first on this thread, the others on
    ``pool``'s threads."""
    bounds = [n * i // k for i in range(k + 1)]
    others = [pool.submit(fn, bounds[i], bounds[i + 1], *args) for i in range(1, k)]
    try:
        fn(bounds[0], bounds[1], *args)
    finally:
        concurrent.futures.wait(others)
    for f in others:
        f.result()  # a part's error is raised here


def _pool() -> concurrent.futures.ThreadPoolExecutor:
    global _POOL, _POOL_PID
    with _POOL_LOCK:
        if _POOL is None or _POOL_PID != os.getpid():
            workers = max(1, max_threads() - 1)
            _POOL = concurrent.futures.ThreadPoolExecutor(max_workers=workers, thread_name_prefix="actsense-rows")
            # every thread started now (each waits at the barrier until all are), not at a
            # split's first submits, which would be timed as the split's
            started = threading.Barrier(workers + 1, timeout=5.0)
            for _ in range(workers):
                _POOL.submit(started.wait)
            try:
                started.wait()
            except threading.BrokenBarrierError:  # slow to start: the rest start at the submits
                pass
            _POOL_PID = os.getpid()
        return _POOL


@contextlib.contextmanager
def threads(n: int):
    """The compiled loops on at most ``n`` threads when called from this thread, inside the
    block. A process that shares the cores with others (a bench's own process beside its
    workers) uses 1: the kernels' results do not depend on it."""
    before = getattr(_LOCAL, "threads", None)
    _LOCAL.threads = max(1, min(int(n), max_threads()))
    try:
        yield
    finally:
        _LOCAL.threads = before


def yaw_object_frame(points: np.ndarray, t: np.ndarray, c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """points (M, 3) into N yaw-only object frames: translation t (N, 3), cos / sin of the yaw
    (N,) -> (N, M, 3), the same arithmetic as ``transforms.to_object_frame``'s numpy path."""
    points, t, c, s = (_rows(a) for a in (points, t, c, s))
    out = np.empty((t.shape[0], points.shape[0], 3))
    _run("yaw_frame", t.shape[0], points, t, c, s, out, work=t.shape[0] * points.shape[0])
    return out


def chord(z: np.ndarray, n: np.ndarray) -> np.ndarray:
    """(N,) ||z - n|| of (N, 3) rows, as ``np.linalg.norm(z - n, axis=1)`` computes it."""
    z, n = _rows(z), _rows(n)
    out = np.empty(z.shape[0])
    _loops()._chord(z, n, out)
    return out


def arc_residual(z: np.ndarray, n: np.ndarray, d: np.ndarray, phi_max: float) -> np.ndarray:
    """``MeasurementModel.normal_residual``'s arc model, bit for bit: (N,) ||z - n~||, n~ the
    normal friction of angle up to phi_max tilts n toward -d. z, n, d : (N, 3) unit vectors.

    Two compiled passes (the dot products and the tangent direction u; cos, sin and the final
    norm) around numpy's arctan2 on (N,) arrays, which numba's own would not reproduce."""
    z, n, d = _rows(z), _rows(n), _rows(d)
    rows = z.shape[0]
    cos_zn, c, st, zu = np.empty(rows), np.empty(rows), np.empty(rows), np.empty(rows)
    u = np.empty((rows, 3))
    _loops()._arc_prepare(z, n, d, cos_zn, c, st, u, zu)
    limit = np.minimum(phi_max, np.arctan2(st, c))  # never tilted past the reversed motion
    phi = np.clip(np.arctan2(zu, cos_zn), 0.0, limit)
    out = np.empty(rows)
    _loops()._arc_finish(z, n, u, np.ascontiguousarray(phi), float(phi_max), out)
    return out


def touch_rows(geo, t, cos, sin, local_w, m_idx, stops, points, normals, dirs, cpen, chit, radius, phi_max):
    """The decision's contact-outcome terms for P particles x U outcomes, one compiled pass per
    (particle, outcome) row (``numba_loops._touch_rows``), bit for bit what
    ``InformationGain.outcome_log_likelihoods`` computes with the separate kernels.

    geo : GridGeometry; t, cos, sin : (P, 3), (P,), (P,) the particles' yaw-only frames
    (``transforms.ObjectFrames``' translations and the cos and sin of their yaws);
    local_w : (P, K+1, 3) the move's waypoints in every frame; m_idx : (U,) int, the stop lies
    on segment m-1 -> m; stops, points, normals, dirs : (U, 3) world (dirs: the unit motion);
    cpen, chit : (P, K+1) penetration and hit count of the full segments before each waypoint;
    phi_max : atan(mu) of the arc model, or None (no friction).
    -> pen, hit, d, dn : (P * U,) rows, particle-major: penetration of the executed path, any
    hit on it, distance of the contact point to its nearest face, ||z_n - n~||.
    """
    r = float(radius)
    pad = r + 1e-9
    lo = np.ascontiguousarray(geo.bounds[0] - pad, dtype=np.float64)
    hi = np.ascontiguousarray(geo.bounds[1] + pad, dtype=np.float64)
    rows = len(t) * len(stops)
    pen, d, dn = np.empty(rows), np.empty(rows), np.empty(rows)
    hit, face = np.empty(rows, dtype=np.bool_), np.empty(rows, dtype=np.int64)
    arc = phi_max is not None
    cz, c, st, zu = (np.empty(rows if arc else 0) for _ in range(4))
    cs, sn = _rows(cos), _rows(sin)
    normals, dirs = _rows(normals), _rows(dirs)
    _run(
        "touch_rows",
        rows,
        _rows(t),
        cs,
        sn,
        _rows(local_w),
        np.ascontiguousarray(m_idx, dtype=np.int64),
        _rows(stops),
        _rows(points),
        normals,
        dirs,
        _rows(cpen),
        np.ascontiguousarray(chit, dtype=np.int64),
        r,
        lo,
        hi,
        float(geo._min_step(r)),
        *_grid_args(geo.grid),
        not geo._traces_in_box(r),
        geo._flat_face,
        geo.face_normals,
        arc,
        pen,
        hit,
        d,
        face,
        dn,
        cz,
        c,
        st,
        zu,
    )
    if arc:
        limit = np.minimum(phi_max, np.arctan2(st, c))  # as arc_residual
        phi = np.clip(np.arctan2(zu, cz), 0.0, limit)
        _loops()._touch_finish(cs, sn, normals, dirs, face, geo.face_normals, np.ascontiguousarray(phi), phi_max, dn)
    return pen, hit, d, dn


def weighted_sum(w: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``belief.weighted_sum`` compiled, bit for bit: w (N,) float64, x (N, D) C-contiguous
    float64 with D >= 2 -> (D,), numpy's order (the rows in turn), no (N, D) product."""
    out = np.empty(x.shape[1])
    _loops()._weighted_sum(_rows(w), _rows(x), out)
    return out


def touch_terms(
    log_free: np.ndarray,
    d: np.ndarray,
    dn: np.ndarray,
    sigma_p: float,
    sigma_n: float,
    outlier: float,
    m2: bool,
):
    """``MeasurementModel.touch_log_likelihood`` in one pass, bit for bit: (N,) log_free, point
    distances d (m) and normal residuals dn -> (loglik, m2 or None), each (N,).

    The normal term's outlier component (``log_normal_term``) takes numpy's ``logaddexp``
    arithmetic (the C library's exp and log1p, as numpy's loop calls them)."""
    log_free, d, dn = _rows(log_free), _rows(d), _rows(dn)
    n = d.shape[0]
    loglik = np.empty(n)
    m2_out = np.empty(n if m2 else 0)
    mix = outlier > 0
    log_keep = float(np.log1p(-outlier)) if mix else 0.0
    floor = float(np.log(outlier)) if mix else 0.0
    cut = min(-40.0, float(np.log(np.spacing(abs(floor)) / 4.0))) if mix else 0.0
    _loops()._touch_terms(
        log_free, d, dn, float(sigma_p), float(sigma_n), log_keep, floor, cut, bool(mix), loglik, m2_out
    )
    return loglik, (m2_out if m2 else None)


def path_terms(pen: np.ndarray, hit: np.ndarray):
    """(N, K) penetrations and hits of N paths' K < 8 segments -> (pen.sum(axis=1),
    hit.any(axis=1) & (sum > 0)), bit for bit numpy's (one pass, no (N, K) temporaries)."""
    pen = _rows(pen)
    hit = np.ascontiguousarray(hit, dtype=np.bool_)
    n = pen.shape[0]
    pen_sum, penetrated = np.empty(n), np.empty(n, dtype=np.bool_)
    _loops()._path_terms(pen, hit, pen_sum, penetrated)
    return pen_sum, penetrated


def systematic_indices(w: np.ndarray, u0: float, n: int) -> np.ndarray:
    """``inference.systematic_resample``'s (n,) int64 indices from normalised weights w (N,)
    and the one uniform draw u0, bit for bit (the same cumulative sum, points and search)."""
    idx = np.empty(int(n), dtype=np.int64)
    _loops()._systematic_indices(_rows(w), float(u0), idx)
    return idx


def spread_means(x: np.ndarray, w: np.ndarray, fold_j: int, period: float, ang: np.ndarray):
    """``ParticleFilter.jitter_sigma``'s first pass: x (N, D) float64, folded in place (column
    fold_j, -1: none, mod period then scaled to a full turn); -> (mean (D,), weighted sums of
    the angular columns' sin (K,) and cos (K,)), as numpy sums them. ang : (K,) int64."""
    n, d = x.shape
    k = ang.shape[0]
    w = _rows(w)
    mean, sv, cv = np.empty(d), np.empty((k, n)), np.empty((k, n))
    mul = 2.0 * np.pi / period if fold_j >= 0 else 1.0
    _loops()._spread_means(x, w, int(fold_j), float(period), float(mul), ang, mean, sv, cv)
    if d < 2:
        mean = (w[:, None] * x).sum(axis=0)  # one column: numpy's pairwise sum
    return mean, sv.sum(axis=1), cv.sum(axis=1)


def spread_second(x: np.ndarray, w: np.ndarray, mean: np.ndarray, ang: np.ndarray, circ: np.ndarray) -> np.ndarray:
    """``jitter_sigma``'s second pass: (D,) weighted sum of dev^2, dev = x - mean with the
    angular columns ang wrapped to (-pi, pi] about their circular means circ (K,)."""
    n, d = x.shape
    out, prod = np.empty(d), np.empty(n if d < 2 else 0)
    _loops()._spread_second(x, _rows(w), _rows(mean), ang, _rows(circ), out, prod)
    return out if d >= 2 else prod.sum(keepdims=True)


def clip_space(x: np.ndarray, low: np.ndarray, high: np.ndarray, periodic: np.ndarray) -> np.ndarray:
    """``ConfigurationSpace.clip`` of (N, D) particles without a face DOF in one pass, bit for
    bit: the periodic columns (D,) bool wrapped into [low, low + 2 pi), the others clipped."""
    x = _rows(x)
    out = np.empty_like(x)
    _loops()._clip_space(x, _rows(low), _rows(high), np.ascontiguousarray(periodic, dtype=np.bool_), out)
    return out


def jitter_clip(
    x: np.ndarray, z: np.ndarray, sig: np.ndarray, low: np.ndarray, high: np.ndarray, periodic: np.ndarray
) -> np.ndarray:
    """``clip_space(x + z * sig, ...)`` in one pass, bit for bit: (N, D) particles x, (N, D)
    noise z, (D,) scales sig; no (N, D) temporaries."""
    x, z = _rows(x), _rows(z)
    out = np.empty_like(x)
    per = np.ascontiguousarray(periodic, dtype=np.bool_)
    _loops()._jitter_clip(x, z, _rows(np.asarray(sig, dtype=np.float64)), _rows(low), _rows(high), per, out)
    return out


def rotation_fill(c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """``transforms.rotation_matrices`` from the cosines c and sines s (N, 3) of roll, pitch,
    yaw (numpy's, so that they are its on every CPU): (N, 3, 3) Rz Ry Rx, each entry's products
    in numpy's order, bit for bit."""
    c, s = _rows(c), _rows(s)
    out = np.empty((c.shape[0], 3, 3))
    _loops()._rotation_fill(c, s, out)
    return out


#: for each (M, layout), which order of ``numba_loops._frame_rotate`` gives numpy's matmul to
#: the bit on this machine: True (the fused one), False, or None (neither: numpy's stays)
_FRAME_ORDER: dict[tuple[int, str], bool | None] = {}


def frame_order(m: int, layout: str) -> bool | None:
    """The order of ``_frame_rotate`` that reproduces ``np.matmul`` for M rows per frame, found
    once per process on fixed rows: layout "points", (p - t) row by row, or "vectors", the same
    (M, 3) vectors broadcast to every frame, as ``transforms._rotate_into`` passes them."""
    key = (int(m), layout)
    if key not in _FRAME_ORDER:
        rng = np.random.default_rng(20261224)
        n = 256
        p, R = rng.normal(size=(m, 3)), rng.normal(size=(n, 3, 3))
        t = rng.normal(size=(n, 3)) if layout == "points" else np.zeros((n, 3))
        d = p[None, :, :] - t[:, None, :] if layout == "points" else np.broadcast_to(p[None, :, :], (n, m, 3))
        want = np.matmul(d, R).tobytes()
        found = None
        for fused in (True, False):
            got = np.empty((n, m, 3))
            _loops()._frame_rotate(p, t, R, fused, got)
            if got.tobytes() == want:
                found = fused
                break
        _FRAME_ORDER[key] = found
    return _FRAME_ORDER[key]


def frame_rotate(p: np.ndarray, t: np.ndarray, R: np.ndarray, layout: str) -> np.ndarray | None:
    """``transforms._rotate_into``'s general path in one compiled pass: (M, 3) p less each
    frame's t (N, 3) (zeros for "vectors"), times its R (N, 3, 3) -> (N, M, 3); None when no
    order of the pass reproduces numpy's matmul here (``frame_order``)."""
    p, t, R = _rows(p), _rows(t), _rows(R)
    fused = frame_order(p.shape[0], layout)
    if fused is None:
        return None
    out = np.empty((t.shape[0], p.shape[0], 3))
    _loops()._frame_rotate(p, t, R, fused, out)
    return out


def _rows(a: np.ndarray) -> np.ndarray:
    """a as a C-contiguous, writable float64 array (a copy only when it is not one already):
    one argument type per kernel, so no call compiles a second version (``warm_up``)."""
    a = np.ascontiguousarray(a, dtype=np.float64)
    return a if a.flags.writeable else a.copy()


def _grid_args(grid):
    nx, ny, nz = (int(v) for v in grid.shape)
    return grid._flat, nx, ny, nz, grid.origin, float(grid.cell), grid.box, float(grid._boundary_min)


def grid_signed(grid, p: np.ndarray) -> np.ndarray:
    """``DistanceGrid.signed`` compiled: (N, 3) float64 -> (N,) metres."""
    p = _rows(p)
    out = np.empty(len(p))
    _run("signed", len(p), p, *_grid_args(grid), out)
    return out


def grid_nearest(grid, p: np.ndarray, face_flat: np.ndarray, face_normals: np.ndarray):
    """``GridGeometry.nearest``'s arrays compiled: (N, 3) -> signed (N,), face (N,) int64,
    point (N, 3), normal (N, 3). face_normals : (F, 3) float64, read-only (as trimesh hands
    them out and ``GridGeometry`` keeps them)."""
    p = _rows(p)
    n = len(p)
    s, face = np.empty(n), np.empty(n, dtype=np.int64)
    point, normal = np.empty((n, 3)), np.empty((n, 3))
    _run("nearest", n, p, *_grid_args(grid), face_flat, face_normals, s, face, point, normal)
    return s, face, point, normal


def grid_sweep(grid, seg: np.ndarray, radius: float, bounds: np.ndarray, min_step: float, extrapolate: bool):
    """``sweep_segments`` with the grid tracer, compiled: (N, 2, 3) -> hit, t_first, distance,
    penetration (see the module docstring). extrapolate: outside the grid box use
    ``DistanceGrid.outside`` (else the clamped trilinear value). The segments are N paths of
    one segment each (``grid_sweep_path``: one kernel, compiled once, serves both)."""
    return grid_sweep_path(grid, seg, radius, bounds, min_step, extrapolate)


def grid_sweep_path(grid, pts: np.ndarray, radius: float, bounds: np.ndarray, min_step: float, extrapolate: bool):
    """``grid_sweep`` of the segments of (N, K+1, 3) paths, read in place: -> hit, t_first,
    distance, penetration, each (N * K,), row n * K + k for pts[n, k] -> pts[n, k + 1]."""
    pts = _rows(pts)
    n = pts.shape[0] * (pts.shape[1] - 1)
    pad = float(radius) + 1e-9
    lo = np.ascontiguousarray(bounds[0] - pad, dtype=np.float64)
    hi = np.ascontiguousarray(bounds[1] + pad, dtype=np.float64)
    hit = np.empty(n, dtype=np.bool_)
    t, dist, pen = np.empty(n), np.empty(n), np.empty(n)
    _run(
        "sweep",
        n,
        pts,
        float(radius),
        lo,
        hi,
        float(min_step),
        *_grid_args(grid),
        bool(extrapolate),
        hit,
        t,
        dist,
        pen,
    )
    return hit, t, dist, pen


#: the kernels by what uses them: "geometry" every filter and selector on a grid or with
#: yaw-only frames; "tilted" the rotations and frames of poses with roll or pitch (a space with
#: those DOFs or a face DOF; a part resting flat never has them); "decision" the information
#: gain's fused contact-outcome pass alone (it takes longer to compile than all the others
#: together, and a task whose selectors compute no information gain never calls it). Each group
#: lists its kernels by the names ``warm_up`` compiles them under (``_WARM_CALLS``), one a line.
GROUP_KERNELS = {
    "geometry": (
        "signed",
        "nearest",
        "sweep",
        "yaw_frame",
        "arc",
        "chord",
        "filter",
    ),
    "tilted": ("tilted",),
    "decision": ("touch_rows",),
}
GROUPS = tuple(GROUP_KERNELS)

#: each kernel's own first compile, s, in a process after numba's set-up, empty cache, its row
#: helpers (``SHARED_HELPERS``) already compiled (docs/performance.md): with ``HELPER_COST``,
#: what ``partition`` balances the compiling processes by; only the ratios matter; a kernel
#: missing here counts as 1
COMPILE_COST = {
    "signed": 0.15,
    "nearest": 0.60,
    "sweep": 0.20,
    "yaw_frame": 0.12,
    "arc": 0.29,
    "chord": 0.09,
    "filter": 1.19,
    "tilted": 0.26,
    "touch_rows": 0.69,
}
#: the row helpers several kernels inline, by family, and their first compile, s: "grid" the
#: trilinear lookup and signed distance, "trace" the swept-sphere tracer, "nearest" the
#: nearest face
HELPER_COST = {"grid": 0.44, "trace": 0.31, "nearest": 0.10}
#: the helper families each kernel inlines
SHARED_HELPERS = {
    "signed": ("grid",),
    "nearest": ("grid",),
    "sweep": ("grid", "trace"),
    "touch_rows": ("grid", "trace", "nearest"),
}


def group_kernels(groups: tuple[str, ...]) -> tuple[str, ...]:
    """The kernels of ``groups``, each once, in ``GROUP_KERNELS``' order."""
    unknown = set(groups) - set(GROUPS)
    if unknown:
        raise ValueError(f"unknown kernel groups {sorted(unknown)}: {GROUPS}")
    return tuple(dict.fromkeys(k for g in GROUPS if g in groups for k in GROUP_KERNELS[g]))


def warm_up(groups: tuple[str, ...] = GROUPS, kernels: tuple[str, ...] | None = None) -> float:
    """Compile (or load from the cache) the kernels of ``groups`` (or the named ``kernels``) on a
    tiny grid; returns the seconds spent.

    numba compiles one machine-code version per argument type, and an array's layout and
    writability are part of its type: the arrays here are typed as the real calls' are (face
    normals read-only, as trimesh hands them out; contiguous frames and angles), so a run
    compiles nothing more after this.
    """
    import time

    names = group_kernels(groups) if kernels is None else tuple(kernels)
    unknown = set(names) - set(_WARM_CALLS)
    if unknown:
        raise ValueError(f"unknown kernels {sorted(unknown)}: {sorted(_WARM_CALLS)}")
    t0 = time.perf_counter()
    if not enabled():
        return 0.0
    w = _WarmInputs()
    for name in names:
        _WARM_CALLS[name](w)
    return time.perf_counter() - t0


class _WarmInputs:
    """warm_up's tiny grid and inputs, typed as the real calls' are."""

    def __init__(self):
        from actsense.primitives.geometry.distance_grid import DistanceGrid

        sdf = np.linspace(-1.0, 1.0, 8 * 8 * 8, dtype=np.float32).reshape(8, 8, 8)
        self.grid = DistanceGrid(np.zeros(3), 0.1, sdf)
        self.faces = np.zeros((8, 8, 8), dtype=np.int32).ravel()
        self.normals = np.array([[0.0, 0.0, 1.0]])
        self.normals.setflags(write=False)
        self.bounds = np.array([[0.1, 0.1, 0.1], [0.6, 0.6, 0.6]])
        self.p = np.random.default_rng(0).random((4, 3))


def _warm_filter(w: _WarmInputs) -> None:
    """Compile the filter's weight-arithmetic kernels with the argument types the filter and
    the decision pass (D = 1 and D = 3 share one version)."""
    p, w = w.p, np.full(4, 0.25)
    weighted_sum(w, p)
    touch_terms(p[:, 0], p[:, 1], p[:, 2], 0.005, 0.1, 0.01, True)
    touch_terms(p[:, 0], p[:, 1], p[:, 2], 0.005, 0.1, 0.0, False)
    systematic_indices(w, 0.5, 4)
    path_terms(p[:, :2], p[:, :2] > 0.5)
    ang = np.array([2], dtype=np.int64)
    x = p.copy()
    mean, s, c = spread_means(x, w, 2, np.pi, ang)
    spread_second(x, w, mean, ang, np.arctan2(s, c))
    clip_space(p, p[0], p[1], np.array([False, False, True]))
    jitter_clip(p, p, p[2], p[0], p[1], np.array([False, False, True]))


def _warm_tilted(w: _WarmInputs) -> None:
    """Compile the rotations and frames of poses with roll or pitch."""
    p = w.p
    R = rotation_fill(np.cos(p), np.sin(p))
    frame_rotate(p, p, R, "points")


class _WarmGeometry:
    """What ``touch_rows`` reads of a GridGeometry, over warm_up's tiny grid."""

    def __init__(self, grid, faces, normals, bounds):
        self.grid, self._flat_face, self.face_normals, self.bounds = grid, faces, normals, bounds

    def _min_step(self, r: float) -> float:
        return 0.05

    def _traces_in_box(self, r: float) -> bool:
        return False


def _warm_touch_rows(w: _WarmInputs) -> None:
    """Compile ``touch_rows``' kernels with the argument types the decision passes."""
    p = w.p
    geo = _WarmGeometry(w.grid, w.faces, w.normals, w.bounds)
    local_w = np.ascontiguousarray(np.stack([p[:3], p[1:4]]))
    m = np.array([1, 2])
    cpen = np.zeros((2, 3))
    chit = np.zeros((2, 3), dtype=np.int64)
    for phi_max in (0.3, None):
        touch_rows(geo, p[:2], p[:2, 0], p[:2, 1], local_w, m, p[:2], p[1:3], p[2:4], p[:2], cpen, chit, 0.01, phi_max)


#: how ``warm_up`` compiles each kernel of ``GROUP_KERNELS``: one call with the real calls' types
_WARM_CALLS = {
    "signed": lambda w: grid_signed(w.grid, w.p),
    "nearest": lambda w: grid_nearest(w.grid, w.p, w.faces, w.normals),
    "sweep": lambda w: grid_sweep(w.grid, np.stack([w.p, w.p[::-1]], axis=1), 0.01, w.bounds, 0.05, True),
    "yaw_frame": lambda w: yaw_object_frame(
        w.p[:2], w.p, np.ascontiguousarray(w.p[:, 0]), np.ascontiguousarray(w.p[:, 1])
    ),
    "arc": lambda w: arc_residual(w.p, w.p[::-1], w.p, 0.3),
    "chord": lambda w: chord(w.p, w.p[::-1]),
    "filter": _warm_filter,
    "tilted": _warm_tilted,
    "touch_rows": _warm_touch_rows,
}


def compile_processes() -> int:
    """How many processes compile a missing kernel group: ``ACTSENSE_COMPILE_PROCESSES`` when
    set, else 2 when this machine has two cores or more and half a core to spare (its core
    count minus the one-minute load average), else 1 (this process). Two is enough:
    ``partition`` of either group into three subsets ends no sooner (the longest kernel alone
    sets the time). On busy cores, more processes only add their own start-up
    (docs/performance.md)."""
    env = os.environ.get("ACTSENSE_COMPILE_PROCESSES", "").strip()
    if env.isdigit():
        return max(1, int(env))
    cores = os.cpu_count() or 1
    try:
        load = os.getloadavg()[0]
    except (AttributeError, OSError):  # not on this platform: assume idle
        load = 0.0
    return 2 if cores >= 2 and cores - load >= 0.5 else 1


def alone_cost(kernel: str) -> float:
    """A kernel's first compile in a process that compiled nothing before it, s (``COMPILE_COST``
    and its ``SHARED_HELPERS``)."""
    return COMPILE_COST.get(kernel, 1.0) + sum(HELPER_COST[h] for h in SHARED_HELPERS.get(kernel, ()))


def partition(kernels: tuple[str, ...], processes: int) -> list[tuple[str, ...]]:
    """``kernels`` split into at most ``processes`` disjoint subsets of about equal compile time,
    none empty, each in the order its process compiles it: the longest alone first
    (``alone_cost``), each to the least loaded subset.

    A helper family is counted once, in the subset of the first kernel that inlines it: the other
    processes load those helpers from numba's disk cache, where that kernel's compile writes
    them first (the longest kernels lead their subsets), and compile only their own loops
    (``partition_costs``)."""
    loads: list[list] = [[0.0, []] for _ in range(max(1, min(int(processes), len(kernels))))]
    for k, cost in _placed(kernels):
        least = min(loads, key=lambda s: s[0])
        least[0] += cost
        least[1].append(k)
    return [tuple(s[1]) for s in loads if s[1]]


def _placed(kernels) -> list[tuple[str, float]]:
    """``kernels`` the longest alone first, each with its compile given the helper families the
    kernels before it compiled (its own loop, and the families it is the first to inline)."""
    claimed: set[str] = set()
    out = []
    for k in sorted(kernels, key=lambda k: -alone_cost(k)):
        new = [h for h in SHARED_HELPERS.get(k, ()) if h not in claimed]
        claimed.update(new)
        out.append((k, COMPILE_COST.get(k, 1.0) + sum(HELPER_COST[h] for h in new)))
    return out


def partition_costs(parts: list[tuple[str, ...]]) -> list[float]:
    """The compile time ``partition``'s model gives each subset, s, its kernels taken in the
    order ``partition`` placed them (the longest alone first, across subsets)."""
    cost = dict(_placed(k for p in parts for k in p))
    return [sum(cost[k] for k in p) for p in parts]


#: the loops Python calls that each ``warm_up`` kernel compiles (their helpers are compiled into
#: them); ``cached`` looks them up in numba's disk cache
CACHED_LOOPS = {
    "signed": ("_signed_rows",),
    "nearest": ("_nearest_rows",),
    "sweep": ("_sweep_path_rows",),
    "yaw_frame": ("_yaw_frame_rows",),
    "arc": ("_arc_prepare", "_arc_finish"),
    "chord": ("_chord",),
    "filter": (
        "_weighted_sum",
        "_touch_terms",
        "_path_terms",
        "_systematic_indices",
        "_spread_means",
        "_spread_second",
        "_clip_space",
        "_jitter_clip",
    ),
    "tilted": ("_rotation_fill", "_frame_rotate"),
    "touch_rows": ("_touch_rows", "_touch_finish"),
}


def cached(kernels: tuple[str, ...]) -> bool:
    """True when numba's disk cache holds machine code for this CPU and this source of every
    loop of ``kernels`` (``CACHED_LOOPS``), so that ``warm_up`` loads them rather than compiles;
    True without numba too (nothing compiles). A cache written on another machine (a home
    directory shared between computers) or emptied since is not.

    numba offers no public query of its cache: this reads each loop's index as numba's own
    ``load_overload`` does, and counts any failure to read it as "cached" (``warm_up`` then
    compiles what is missing, as it would anyway)."""
    loops = _loops()
    if not (ENABLED and loops):
        return True
    try:
        from numba.core.registry import cpu_target

        machine = cpu_target.target_context.codegen().magic_tuple()
        for kernel in kernels:
            for name in CACHED_LOOPS[kernel]:
                cache = getattr(loops, name)._cache
                index = cache._cache_file._load_index()
                folder = cache._cache_path
                if not any(
                    key[1] == machine and os.path.exists(os.path.join(folder, data)) for key, data in index.items()
                ):
                    return False
    except (AttributeError, OSError, TypeError, ValueError, IndexError, EOFError, ImportError):
        return True
    return True


def compiled_here() -> int:
    """How many kernel versions this process has compiled rather than loaded from numba's disk
    cache (numba's per-dispatcher cache misses); 0 before the loops are imported."""
    if not _LOOPS:  # not imported yet, or numba missing
        return 0
    count = 0
    for value in vars(_LOOPS).values():
        stats = getattr(value, "stats", None)
        misses = getattr(stats, "cache_misses", None)
        if misses is not None:
            count += sum(misses.values())
    return count


#: what a compiling process runs: ``warm_up`` of the kernels named on its command line, after
#: checking it imported this very file (another copy of the package would fill another cache),
#: then prints how many kernel versions it compiled (``compiled_here``) and ends at once
#: (``os._exit``: numba has renamed every file it wrote into place before ``warm_up`` returns;
#: the interpreter's teardown, numba's and LLVM's, would only keep the waiting caller waiting)
_WORKER = (
    "import os, sys; from actsense.primitives.geometry import compiled; "
    "sys.exit(3) if compiled.__file__ != sys.argv[1] else compiled.warm_up(kernels=tuple(sys.argv[2:])); "
    "print(compiled.compiled_here(), flush=True); os._exit(0)"
)


class Compiling:
    """Kernels compiling in other processes into numba's on-disk cache (``compile_in_processes``).

    numba writes each function's cache index and machine code to files of their own, each
    through a temporary file renamed into place, so processes compiling different functions do
    not meet, and a process killed half way leaves at worst an index naming a missing file,
    which numba reads as not cached. ``wait`` waits (with ``load``, loading each process's
    kernels as it ends): the caller's ``warm_up`` then loads what the processes stored and
    compiles, in its own process, whatever one of them failed to.
    """

    def __init__(self, procs: list, subsets: list[tuple[str, ...]]):
        self._procs, self.subsets = procs, subsets
        #: kernel versions the processes compiled (after ``wait``; one that did not say counts
        #: as having compiled)
        self.compiled = 0

    @property
    def processes(self) -> int:
        """How many compiling processes were started."""
        return len(self._procs)

    def stop(self) -> None:
        """End every process still compiling (the caller gave up: an error, Ctrl-C)."""
        for proc in self._procs:
            proc.kill()
        for proc in self._procs:
            proc.wait()

    def wait(self, timeout: float = 900.0, load: bool = False) -> list[str]:
        """Wait for every process (a process still running after ``timeout`` seconds is ended);
        -> the kernels of the processes that failed (for the caller to compile itself). With
        ``load``, this process loads a subset's kernels from the disk cache (``warm_up``) as
        soon as its process has ended, while the others still compile."""
        import queue
        import threading
        import time

        end = time.monotonic() + timeout
        ended: queue.Queue = queue.Queue()
        for proc, subset in zip(self._procs, self.subsets):
            threading.Thread(target=lambda p=proc, s=subset: ended.put((s, *_ended(p, end))), daemon=True).start()
        failed: list[str] = []
        for _ in self._procs:
            subset, code, out = ended.get()
            if code != 0:
                failed.extend(subset)
                continue
            said = (out or "").strip().splitlines()
            self.compiled += int(said[-1]) if said and said[-1].isdigit() else 1
            if load:
                warm_up(kernels=subset)
        return failed


def _ended(proc, end: float) -> tuple[int | None, str]:
    """A compiling process's exit code and output once it ends, or (None, "") when it is
    still running at the monotonic time ``end`` (then it is killed)."""
    import subprocess
    import time

    try:
        out, _ = proc.communicate(timeout=max(0.0, end - time.monotonic()))
        return proc.returncode, out or ""
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        return None, ""


def compile_in_processes(kernels: tuple[str, ...], processes: int = 2) -> Compiling:
    """Start up to ``processes`` processes, each compiling a disjoint subset of ``kernels``
    (``partition``) into numba's on-disk cache, and return without waiting (``Compiling.wait``).

    The processes import this package from where this process did and inherit its environment
    (``NUMBA_CACHE_DIR`` included), so they store the machine code this process's ``warm_up``
    loads. A process that cannot be started counts as failed."""
    import subprocess
    import sys
    from pathlib import Path

    env = dict(os.environ)
    package = Path(__file__).parents[2]
    if package.name == "actsense":  # imported from a folder on sys.path (else an installed finder)
        env["PYTHONPATH"] = os.pathsep.join(
            [str(package.parent)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else [])
        )
    procs, started = [], []
    for subset in partition(tuple(kernels), processes):
        try:
            proc = subprocess.Popen(
                [sys.executable, "-c", _WORKER, __file__, *subset],
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=subprocess.DEVNULL,
                text=True,
            )
        except OSError:
            proc = _NotStarted()
        procs.append(proc)
        started.append(subset)
    return Compiling(procs, started)


class _NotStarted:
    """A compiling process that could not be started: it failed at once."""

    returncode = 1

    def wait(self, timeout=None) -> int:
        return 1

    def communicate(self, timeout=None) -> tuple[str, str]:
        return "", ""

    def kill(self) -> None:
        pass
