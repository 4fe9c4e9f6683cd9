"""Clocks: the run's notion of time, injected into selectors, events and logs.

Every clock has ``now()``, ``advance(seconds)`` (a motion took that long), ``computing()`` (a
context manager around computation) and ``charge(kind, units)`` (counted work, reported by
primitives as they do it); it keeps ``execution_s`` and ``compute_s``.

``computing()`` nests: a block entered inside another (an arc's belief transfer inside the
arc check) is part of the outer block and is charged once.

SimClock: execution advances it by the motion time; computation by the wall time it really
took, times ``compute_slowdown`` (to model a slower robot controller). WallClock: real time, for
real robots. FakeClock: time moves only when a test says so.
"""
from __future__ import annotations

import time
from contextlib import contextmanager


class SimClock:
    """Simulated task time (s): motion time plus measured (scaled) compute time."""

    def __init__(self, compute_slowdown: float = 1.0) -> None:
        self.compute_slowdown = compute_slowdown
        self._t = 0.0
        self._busy_since: float | None = None
        self._depth = 0
        self.execution_s = 0.0
        self.compute_s = 0.0

    def now(self) -> float:
        """Current task time; inside ``computing()`` it includes the compute time so far."""
        if self._busy_since is not None:
            return self._t + (time.perf_counter() - self._busy_since) * self.compute_slowdown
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
        start = time.perf_counter()
        self._busy_since = start
        self._depth = 1
        try:
            yield
        finally:
            dt = (time.perf_counter() - start) * self.compute_slowdown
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
