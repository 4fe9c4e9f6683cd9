"""Where a call's time goes, stage by stage, without editing the code it times.

``StageTimer`` replaces named functions and methods (a module's attribute or a class's) by
timing wrappers for the length of a ``with`` block and puts them back after. Each stage's time
is exclusive: a wrapped call inside another wrapped call is charged to its own stage and taken
off its caller's, so the stages add up to the time spent in wrapped code and "the rest" is the
timed total minus that sum. A name that no longer exists (the code it profiles was
restructured) is reported as missing instead of failing, so the profile keeps running while
the code it measures changes.
"""

from __future__ import annotations

import functools
import time
from collections import defaultdict
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Stage:
    """One timed name: ``owner.attribute`` (a module or a class), charged to ``label``."""

    label: str
    owner: object
    attribute: str


@dataclass
class StageTimer:
    """Exclusive seconds and call counts per stage label while active (a context manager)."""

    stages: list[Stage]
    seconds: dict = field(default_factory=lambda: defaultdict(float))
    calls: dict = field(default_factory=lambda: defaultdict(int))
    missing: list[str] = field(default_factory=list)
    _saved: list = field(default_factory=list)
    _stack: list = field(default_factory=list)

    def _wrapper(self, label: str, fn):
        stack, seconds, calls = self._stack, self.seconds, self.calls

        @functools.wraps(fn)
        def timed(*args, **kwargs):
            frame = [0.0]  # time spent in wrapped calls made from this one
            stack.append(frame)
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                elapsed = time.perf_counter() - t0
                stack.pop()
                seconds[label] += elapsed - frame[0]
                calls[label] += 1
                if stack:
                    stack[-1][0] += elapsed

        return timed

    def __enter__(self) -> "StageTimer":
        for s in self.stages:
            # the class's own attribute (a method), not an inherited or bound one
            fn = vars(s.owner).get(s.attribute) if isinstance(s.owner, type) else getattr(s.owner, s.attribute, None)
            if fn is None or not callable(fn):
                self.missing.append(f"{getattr(s.owner, '__name__', type(s.owner).__name__)}.{s.attribute}")
                continue
            self._saved.append((s.owner, s.attribute, fn))
            setattr(s.owner, s.attribute, self._wrapper(s.label, fn))
        return self

    def __exit__(self, *exc) -> None:
        for owner, attribute, fn in reversed(self._saved):
            setattr(owner, attribute, fn)
        self._saved.clear()

    def reset(self) -> None:
        self.seconds.clear()
        self.calls.clear()


def breakdown(timer: StageTimer, total_s: float, repeats: int, labels: list[str], rest: str) -> dict:
    """Per-call milliseconds and share of the total for each label (in ``labels``' order), the
    remainder as ``rest``: {"total_ms", "stages": [{"stage", "ms", "share", "calls"}]}."""
    per = 1000.0 / repeats
    rows = []
    for label in labels:
        ms = timer.seconds.get(label, 0.0) * per
        rows.append({"stage": label, "ms": ms, "calls": timer.calls.get(label, 0) / repeats})
    total_ms = total_s * per
    rows.append({"stage": rest, "ms": total_ms - sum(r["ms"] for r in rows), "calls": None})
    for r in rows:
        r["share"] = r["ms"] / total_ms if total_ms > 0 else 0.0
    return {"total_ms": total_ms, "stages": rows}


def format_breakdown(title: str, b: dict) -> str:
    """A text table of ``breakdown``'s result."""
    lines = [f"{title}: {b['total_ms']:.2f} ms per call (profiled)"]
    for r in b["stages"]:
        calls = "" if r["calls"] is None else f"{r['calls']:8.1f} calls"
        lines.append(f"  {r['stage']:<44s} {r['ms']:9.3f} ms {100.0 * r['share']:6.1f} %  {calls}")
    return "\n".join(lines)
