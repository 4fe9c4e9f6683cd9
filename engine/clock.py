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
#: queries, particle rows, kernel-density pair terms x DOFs, primitive calls). Fitted on the
#: 2-core development machine, shared with 7 other sessions (load average ~24), against the
#: process's CPU time (wall time was inflated 3-5x by the load) by
#:     actsense benchmark clock --seeds 2 --holdout 1 --timer cpu
#: (non-negative least squares over the 600 computing blocks of 14 runs of the bundled tasks,
#: grid and exact kernels): R^2 0.988 per block; a run's total compute within 7 % (median,
#: max 36 %) of measured, and within 5 % (median, max 33 %) on 7 held-out runs.
#: ``nearest_exact`` came out 0: on these tasks it always comes with ``sweep_exact``, which
#: carries both.
COEFFICIENTS: dict[str, float] = {
    "call": 2.581e-02,
    "density": 2.772e-07,
    "nearest_exact": 0.0,
    "nearest_grid": 1.787e-07,
    "particles": 2.078e-07,
    "sweep_exact": 2.802e-06,
    "sweep_grid": 3.700e-07,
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
        """Computation is charged by ``charge``; the block itself costs nothing."""
        yield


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
    """A SimClock that also records, per outermost ``computing()`` block, its wall time, the
    process's CPU time and the work charged inside it: the data ``actsense benchmark clock``
    fits the cost model to.

    blocks : list of (wall seconds, {kind: units}); cpu_blocks : CPU seconds of the same blocks
    (all threads of the process: less sensitive to other processes' load than wall time)
    """

    def __init__(self, compute_slowdown: float = 1.0) -> None:
        super().__init__(compute_slowdown)
        self.blocks: list[tuple[float, dict[str, float]]] = []
        self.cpu_blocks: list[float] = []
        self._current: dict[str, float] | None = None

    def charge(self, kind: str, units: float = 1.0) -> None:
        if self._current is not None:
            self._current[kind] = self._current.get(kind, 0.0) + units

    @contextmanager
    def computing(self):
        if self._depth:
            with super().computing():
                yield
            return
        self._current = {}
        start, cpu = time.perf_counter(), time.process_time()
        try:
            with super().computing():
                yield
        finally:
            self.blocks.append((time.perf_counter() - start, self._current))
            self.cpu_blocks.append(time.process_time() - cpu)
            self._current = None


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
