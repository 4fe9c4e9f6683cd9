"""Run logs: one JSON object per line (start, executed, action, arc, end), nothing lost on a kill.

Writing: each record is serialised first, then handed to the kernel as ONE `os.write` of the
whole line, newline included, on an unbuffered `O_APPEND` descriptor. There is no Python-side
buffer, so a record the writer returned from is in the kernel's page cache: a SIGKILL at any
later moment cannot lose it, and a SIGKILL during the write leaves at most the tail of that
one line torn (a regular-file write is not split by a signal in practice; a short write is
finished by a loop). `fsync` makes the file survive a power cut or a kernel crash too; it costs
a disk round trip (ms), so it is done at the points where losing the tail would lose a
decision rather than one more touch: on `start`, every `arc`, the `end` and `close`
(`FSYNC_TYPES`). A killed process loses nothing either way; a power cut can lose the records
after the last arc, which the next run repeats.

Values: numpy arrays and scalars are written as lists and numbers; NaN and +-inf (a broken
backend's observation) are written as `null`, so every line is strict JSON (RFC 8259).

Reading: `read_log` returns the records of the whole lines; a torn last line (a kill during its
write) is ignored. A broken line anywhere else is an error naming the file and line.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from actsense.primitives.errors import ActsenseError

#: record types after which the log is fsync'ed (see the module docstring)
FSYNC_TYPES = frozenset({"start", "arc", "end"})


def _default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")


def _finite(o):
    """`o` with every non-finite float replaced by None (containers rebuilt, others kept)."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    if isinstance(o, np.ndarray):
        return _finite(o.tolist())
    if isinstance(o, np.floating):
        return _finite(float(o))
    return o


def encode_record(record: dict) -> bytes:
    """One record as one strict-JSON line (UTF-8, ending in a newline)."""
    try:
        text = json.dumps(record, default=_default, allow_nan=False)
    except ValueError:  # a NaN or an infinity somewhere: write it as null
        text = json.dumps(_finite(record), default=_default, allow_nan=False)
    return (text + "\n").encode("utf-8")


class RunLog:
    """Appends records to a JSONL file, each in one write of its whole line (see the module)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fd: int | None = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_APPEND, 0o644)

    def write(self, record: dict) -> None:
        if self._fd is None:
            raise ActsenseError(f"{self.path}: the run log is closed")
        data = memoryview(encode_record(record))
        while data:  # one write in practice; a short write is finished, never dropped
            n = os.write(self._fd, data)
            data = data[n:]
        if record.get("type") in FSYNC_TYPES:
            os.fsync(self._fd)

    def close(self) -> None:
        if self._fd is not None:
            try:
                os.fsync(self._fd)
            finally:
                os.close(self._fd)
                self._fd = None

    def __enter__(self) -> "RunLog":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_log(path: str | Path) -> list[dict]:
    """The records of a run log, in order. A torn last line (the process was killed while
    writing it) is ignored; any other line that is not a JSON object is an ActsenseError."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise ActsenseError(f"{path}: cannot read the run log ({e.strerror or e})") from None
    lines = raw.split(b"\n")
    tail = lines.pop()  # after the last newline: b"" for a whole file, else a torn line
    records: list[dict] = []
    for i, line in enumerate(lines, 1):
        if not line.strip():
            continue
        records.append(_parse(path, i, line))
    if tail.strip():
        try:
            records.append(_parse(path, len(lines) + 1, tail))  # whole record, newline lost
        except ActsenseError:
            pass  # torn by a kill: ignored
    return records


def _parse(path: Path, lineno: int, line: bytes) -> dict:
    try:
        record = json.loads(line.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as e:
        raise ActsenseError(f"{path}:{lineno}: not a JSON record ({e})") from None
    if not isinstance(record, dict):
        raise ActsenseError(f"{path}:{lineno}: not a JSON object")
    return record
