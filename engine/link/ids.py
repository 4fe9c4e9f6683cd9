"""A set of move ids that stays small over a long session.

A server remembers every id a run has used (a move is never run twice), for as long as it runs:
a set of strings grows by a hundred bytes or more per move. Clients number their moves (the
engine's ``m1``, ``m2``, ...; retries ``m7.r1``; homes ``h3.<session tag>``), so an id is split
at its first run of digits into a pattern (the text around the number) and the number, and each
pattern keeps the numbers it has seen as a run ``[1, high]`` without gaps plus the numbers above
it: a session numbered from 1 upwards costs one integer per pattern. Any other id (no digits, a
number with a leading zero, which would not read back as the same text) is kept as it is.

No library we know of keeps a set of strings this way; the class is a few lines over ``set``.
"""

from __future__ import annotations

import re

_NUMBERED = re.compile(r"^(\D*)([1-9]\d{0,17})(.*)$")


class _Numbers:
    """Positive integers as ``1..high`` (every one of them) plus the ones beyond ``high + 1``."""

    __slots__ = ("high", "beyond")

    def __init__(self) -> None:
        self.high = 0
        self.beyond: set[int] = set()

    def __contains__(self, n: int) -> bool:
        return n <= self.high or n in self.beyond

    def add(self, n: int) -> None:
        if n <= self.high:
            return
        if n != self.high + 1:
            self.beyond.add(n)
            return
        self.high = n
        while self.high + 1 in self.beyond:  # the gap closed: fold the numbers above into the run
            self.high += 1
            self.beyond.discard(self.high)

    def __len__(self) -> int:
        return self.high + len(self.beyond)


class IdSet:
    """A set of id strings (``add``, ``in``, ``len``), numbered ones kept by pattern."""

    __slots__ = ("_numbered", "_other")

    def __init__(self) -> None:
        self._numbered: dict[tuple[str, str], _Numbers] = {}
        self._other: set[str] = set()

    @staticmethod
    def _split(mid: str) -> tuple[tuple[str, str], int] | None:
        m = _NUMBERED.match(mid)
        return None if m is None else ((m.group(1), m.group(3)), int(m.group(2)))

    def add(self, mid: str) -> None:
        parts = self._split(mid)
        if parts is None:
            self._other.add(mid)
            return
        pattern, n = parts
        numbers = self._numbered.get(pattern)
        if numbers is None:
            numbers = self._numbered[pattern] = _Numbers()
        numbers.add(n)

    def __contains__(self, mid: str) -> bool:
        parts = self._split(mid)
        if parts is None:
            return mid in self._other
        pattern, n = parts
        numbers = self._numbered.get(pattern)
        return numbers is not None and n in numbers

    def __len__(self) -> int:
        return len(self._other) + sum(len(v) for v in self._numbered.values())
