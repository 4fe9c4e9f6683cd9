"""Clocks: the run's notion of time, injected into selectors, events and logs.

SimClock: execution advances it by the motion time; computation advances it by the wall time it
really took, times ``compute_slowdown`` (to model a slower robot controller). WallClock: real
time, for real robots.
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

    @contextmanager
    def computing(self):
        """Charge the wall time of the block (scaled) to the task time."""
        start = time.perf_counter()
        self._busy_since = start
        try:
            yield
        finally:
            dt = (time.perf_counter() - start) * self.compute_slowdown
            self._busy_since = None
            self._t += dt
            self.compute_s += dt


class WallClock:
    """Real elapsed time since the clock was made; motions take the time they take."""

    def __init__(self) -> None:
        self._t0 = time.perf_counter()
        self.execution_s = 0.0
        self.compute_s = 0.0

    def now(self) -> float:
        return time.perf_counter() - self._t0

    def advance(self, seconds: float) -> None:
        self.execution_s += seconds

    @contextmanager
    def computing(self):
        start = time.perf_counter()
        try:
            yield
        finally:
            self.compute_s += time.perf_counter() - start


class FakeClock:
    """A clock for tests: time moves only when told (``tick``) or on ``advance``."""

    def __init__(self, t: float = 0.0) -> None:
        self._t = t
        self.execution_s = 0.0
        self.compute_s = 0.0

    def now(self) -> float:
        return self._t

    def tick(self, seconds: float) -> None:
        self._t += seconds
        self.compute_s += seconds

    def advance(self, seconds: float) -> None:
        self._t += seconds
        self.execution_s += seconds

    @contextmanager
    def computing(self):
        yield
