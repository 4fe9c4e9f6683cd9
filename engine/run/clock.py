"""Clocks: the run's notion of time, injected into selectors, events and logs.

Every clock has ``now()``, ``advance(seconds)`` (a motion took that long), ``computing()`` (a
context manager around computation) and ``charge(kind, units)`` (counted work, reported by
primitives as they do it); it keeps ``execution_s`` and ``compute_s``.

``computing()`` nests: a block entered inside another (an arc's belief transfer inside the
arc check) is part of the outer block and is charged once.

ModelClock (the default of simulated runs): execution advances it by the motion time;
computation by a cost model of the counted work primitives report (``charge``), with
coefficients fitted on a machine by ``actsense benchmark clock``, times ``compute_slowdown``: the
same seed gives the same run on any machine and under any load. SimClock: computation advances
it by the wall time it really took, times ``compute_slowdown`` (measuring; ``--clock wall``).
WallClock: real time, for real robots. FakeClock: time moves only when a test says so.
"""

from __future__ import annotations

import time
from contextlib import contextmanager

#: Seconds of computation per unit of counted work, by kind (units: swept segments, nearest
#: queries, rows of particles or outcome x particle terms, kernel-density pair terms x DOFs,
#: primitive calls, filter updates, computing blocks). Fitted by non-negative least squares
#: against wall time, with numba's kernels on every core as `actsense run` runs them, over
#: the computing blocks of the bundled tasks (grid and exact kernels), each block cut at the
#: primitives' charges (``RecordingClock``): ``actsense benchmark clock``. A new kind can be
#: fitted alone with every other coefficient held (``--new-kinds-only``), so adding it leaves
#: the rest of the table, and the figures measured with it, unchanged. A 0 means the kind
#: always comes with another that carries its cost on these tasks. docs/performance.md gives
#: the command, the machine and the fit's error of each coefficient.
COEFFICIENTS: dict[str, float] = {
    "belief_rows": 1.257e-07,
    "block": 4.949e-04,
    "call": 9.123e-04,
    "density": 1.252e-07,
    "ess_rows": 2.643e-08,
    "filter_rows": 0.0,
    "nearest_exact": 0.0,
    "nearest_grid": 0.0,
    "pair_rows": 7.248e-08,
    "particles": 0.0,
    "resample_rows": 1.666e-07,
    "sweep_exact": 2.251e-06,
    "sweep_grid": 3.133e-07,
    "update": 1.930e-05,
}


class ModelClock:
    """Simulated task time (s): motion time plus the modelled cost of the counted work.

    coefficients : kind -> seconds per unit (default ``COEFFICIENTS``); a kind not in it is
                   charged nothing and listed in ``unknown``
    ``work`` keeps the units charged per kind (for logs and the benchmark).
    """

    def __init__(self, compute_slowdown: float = 1.0, coefficients: dict[str, float] | None = None) -> None:
        self.compute_slowdown = float(compute_slowdown)
        self.coefficients = dict(COEFFICIENTS if coefficients is None else coefficients)
        self._t = 0.0
        self.execution_s = 0.0
        self.compute_s = 0.0
        self.work: dict[str, float] = {}
        self.unknown: set[str] = set()
        self._depth = 0

    def now(self) -> float:
        return self._t

    def advance(self, seconds: float) -> None:
        """A motion took ``seconds`` of task time."""
        self._t += seconds
        self.execution_s += seconds

    def charge(self, kind: str, units: float = 1.0) -> None:
        """``units`` of work of ``kind`` were done: the clock advances by their modelled cost."""
        self.work[kind] = self.work.get(kind, 0.0) + units
        c = self.coefficients.get(kind)
        if c is None:
            self.unknown.add(kind)
            return
        dt = c * units * self.compute_slowdown
        self._t += dt
        self.compute_s += dt

    @contextmanager
    def computing(self):
        """Computation is charged by ``charge``; an outermost block costs one unit of ``block``
        (the runner's bookkeeping around the primitives' work)."""
        self._depth += 1
        try:
            if self._depth == 1:
                self.charge("block", 1.0)
            yield
        finally:
            self._depth -= 1


class SimClock:
    """Simulated task time (s): motion time plus measured (scaled) compute time.

    timer : what measures compute (default wall time, ``time.perf_counter``; ``time.process_time``
    measures this process's CPU time, which other processes on the cores do not inflate)."""

    def __init__(self, compute_slowdown: float = 1.0, timer=None) -> None:
        self.compute_slowdown = compute_slowdown
        self._timer = timer
        self._t = 0.0
        self._busy_since: float | None = None
        self._depth = 0
        self.execution_s = 0.0
        self.compute_s = 0.0

    def _clock(self) -> float:
        return (self._timer or time.perf_counter)()  # looked up at each call: tests may patch it

    def now(self) -> float:
        """Current task time; inside ``computing()`` it includes the compute time so far."""
        if self._busy_since is not None:
            return self._t + (self._clock() - self._busy_since) * self.compute_slowdown
        return self._t

    def advance(self, seconds: float) -> None:
        """A motion took ``seconds`` of task time."""
        self._t += seconds
        self.execution_s += seconds

    def charge(self, kind: str, units: float = 1.0) -> None:
        """Counted work: the wall time it takes is already measured by ``computing()``."""

    @contextmanager
    def computing(self):
        """Charge the wall time of the block (scaled) to the task time; a nested block is part
        of the outermost one."""
        if self._depth:
            self._depth += 1
            try:
                yield
            finally:
                self._depth -= 1
            return
        start = self._clock()
        self._busy_since = start
        self._depth = 1
        try:
            yield
        finally:
            dt = (self._clock() - start) * self.compute_slowdown
            self._busy_since = None
            self._depth = 0
            self._t += dt
            self.compute_s += dt


class WallClock:
    """Real elapsed time since the clock was made; motions take the time they take."""

    def __init__(self) -> None:
        self._t0 = time.perf_counter()
        self._depth = 0
        self.execution_s = 0.0
        self.compute_s = 0.0

    def now(self) -> float:
        return time.perf_counter() - self._t0

    def advance(self, seconds: float) -> None:
        self.execution_s += seconds

    def charge(self, kind: str, units: float = 1.0) -> None:
        """Counted work: real time passes by itself."""

    @contextmanager
    def computing(self):
        if self._depth:
            self._depth += 1
            try:
                yield
            finally:
                self._depth -= 1
            return
        start = time.perf_counter()
        self._depth = 1
        try:
            yield
        finally:
            self._depth = 0
            self.compute_s += time.perf_counter() - start


class RecordingClock(SimClock):
    """A SimClock that also records what ``actsense benchmark clock`` fits the cost model to.

    Each outermost ``computing()`` block is cut at the primitives' ``charge`` calls: a
    *segment* runs from the previous charge (or the block's start) to a charge and carries the
    work charged there (charges less than 50 us apart are one segment: a primitive reporting
    several kinds at once); the block's tail after its last charge is a segment of one unit
    of ``block`` (the runner's own bookkeeping per block). A decision of one preparation and
    50 evaluations is then 51 segments, so the fit can tell what a preparation costs from what
    an evaluation costs, which one block of a fixed mix cannot.

    segments : list of (wall s, CPU s, {kind: units}, block index); blocks : per block (wall s,
    {kind: units}) and cpu_blocks its CPU seconds (all threads of the process)
    """

    MERGE_S = 50e-6

    def __init__(self, compute_slowdown: float = 1.0) -> None:
        super().__init__(compute_slowdown)
        self.segments: list[tuple[float, float, dict[str, float], int]] = []
        self.blocks: list[tuple[float, dict[str, float]]] = []
        self.cpu_blocks: list[float] = []
        self._work: dict[str, float] | None = None  # the open segment's work
        self._mark = self._cpu_mark = self._last = self._cpu_last = 0.0

    def _close(self) -> None:
        """End the open segment at the last charge."""
        if self._work:
            self.segments.append(
                (self._last - self._mark, self._cpu_last - self._cpu_mark, self._work, len(self.blocks))
            )
            self._mark, self._cpu_mark = self._last, self._cpu_last
        self._work = {}

    def charge(self, kind: str, units: float = 1.0) -> None:
        if self._work is None:
            return
        t, c = time.perf_counter(), time.process_time()
        if self._work and t - self._last > self.MERGE_S:
            self._close()
        self._work[kind] = self._work.get(kind, 0.0) + units
        self._last, self._cpu_last = t, c

    @contextmanager
    def computing(self):
        if self._depth:
            with super().computing():
                yield
            return
        self._work = {}
        first = len(self.segments)  # this block's segments start here
        start, cpu = time.perf_counter(), time.process_time()
        self._mark = self._last = start
        self._cpu_mark = self._cpu_last = cpu
        try:
            with super().computing():
                yield
        finally:
            end, cpu_end = time.perf_counter(), time.process_time()
            self._close()
            self.segments.append((end - self._mark, cpu_end - self._cpu_mark, {"block": 1.0}, len(self.blocks)))
            total: dict[str, float] = {}
            for _, _, w, _ in self.segments[first:]:
                for k, u in w.items():
                    total[k] = total.get(k, 0.0) + u
            self.blocks.append((end - start, total))
            self.cpu_blocks.append(cpu_end - cpu)
            self._work = None


CLOCKS = ("model", "wall")


def make_clock(kind: str = "model", compute_slowdown: float = 1.0):
    """The clock of a simulated run: "model" (ModelClock: deterministic, the default) or "wall"
    (SimClock: measured wall time of computation)."""
    if kind == "model":
        return ModelClock(compute_slowdown)
    if kind == "wall":
        return SimClock(compute_slowdown)
    raise ValueError(f"unknown clock '{kind}'; use one of: {', '.join(CLOCKS)}")


class FakeClock:
    """A clock for tests: time moves only when told (``tick``) or on ``advance``."""

    def __init__(self, t: float = 0.0) -> None:
        self._t = t
        self.execution_s = 0.0
        self.compute_s = 0.0
        self.charged: dict[str, float] = {}

    def now(self) -> float:
        return self._t

    def tick(self, seconds: float) -> None:
        self._t += seconds
        self.compute_s += seconds

    def advance(self, seconds: float) -> None:
        self._t += seconds
        self.execution_s += seconds

    def charge(self, kind: str, units: float = 1.0) -> None:
        """Counted, never timed: tests read ``charged``."""
        self.charged[kind] = self.charged.get(kind, 0.0) + units

    @contextmanager
    def computing(self):
        yield
