"""Run logs: one JSON record per line (``records.py``), nothing lost on a kill.

Writing: each record is serialised first, then handed to the kernel as ONE `os.write` of the
whole line, newline included, on an unbuffered `O_APPEND` descriptor. There is no Python-side
buffer, so a record the writer returned from is in the kernel's page cache: a SIGKILL at any
later moment cannot lose it, and a SIGKILL during the write leaves at most the tail of that
one line torn (a regular-file write is not split by a signal in practice; a short write is
finished by a loop). `fsync` makes the file survive a power cut or a kernel crash too; it costs
a disk round trip (ms), so it is done at the points where losing the tail would lose a
decision rather than one more touch: on `start`, every `arc`, the `end` and `close`
(`FSYNC_TYPES`). A killed process loses nothing either way; a power cut can lose the records
after the last arc, which the next run repeats. Only a regular file is fsynced: a log sent to a
character device or a pipe (`--log /dev/null`) has no disk to reach, and fsync refuses it.

Values: NaN and +-inf (a broken backend's observation) are written as `null`, so every line is
strict JSON (RFC 8259); the models read them back as NaN.

Reading: `read_records` returns the records of the whole lines, validated against the models;
a torn last line (a kill during its write) is ignored. A broken line anywhere else (not JSON,
not a record) is a `ConfigError` (an `ActsenseError`) naming the file and line.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pydantic_core
from pydantic import ValidationError

from actsense.engine.errors import ActsenseError, ConfigError
from actsense.engine.runlog.records import FSYNC_TYPES, RECORDS, Record, encode_record


class RunLog:
    """Appends records to a JSONL file, each in one write of its whole line (see the module)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fd: int | None = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_APPEND, 0o644)
        self._sync = stat.S_ISREG(os.fstat(self._fd).st_mode)  # fsync: regular files only (module)

    def write(self, record: Record) -> None:
        if self._fd is None:
            raise ActsenseError(f"{self.path}: the run log is closed")
        data = memoryview(encode_record(record))
        while data:  # one write in practice; a short write is finished, never dropped
            n = os.write(self._fd, data)
            data = data[n:]
        if self._sync and record.type in FSYNC_TYPES:
            os.fsync(self._fd)

    def close(self) -> None:
        if self._fd is not None:
            try:
                if self._sync:
                    os.fsync(self._fd)
            finally:
                os.close(self._fd)
                self._fd = None

    def __enter__(self) -> "RunLog":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_numbered(path: str | Path) -> tuple[list[tuple[int, Record]], bool]:
    """-> ([(line number, record)], torn): the records of a run log in order, and whether its last
    line was torn (the process was killed while writing it; that line is ignored). Any other
    line that is not a record is a ConfigError naming file:line."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such run log") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read the run log ({e.strerror or e})") from None
    lines = raw.split(b"\n")
    tail = lines.pop()  # after the last newline: b"" for a whole file, else a torn line
    records: list[tuple[int, Record]] = []
    for i, line in enumerate(lines, 1):
        if line.strip():
            records.append((i, _parse(path, i, line)))
    torn = False
    if tail.strip():
        try:
            records.append((len(lines) + 1, _parse(path, len(lines) + 1, tail)))  # whole record, newline lost
        except ActsenseError:
            torn = True  # cut by a kill: ignored
    return records, torn


def read_records(path: str | Path) -> list[Record]:
    """The records of a run log, in order (a torn last line ignored; see ``read_numbered``)."""
    return [r for _, r in read_numbered(path)[0]]


def _parse(path: Path, lineno: int, line: bytes) -> Record:
    try:
        raw = pydantic_core.from_json(line)
    except ValueError as e:
        raise ConfigError(f"{path}:{lineno}: not a JSON record ({e})") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}:{lineno}: not a JSON object")
    try:
        return RECORDS.validate_python(raw)
    except ValidationError as e:
        first = e.errors()[0]
        where = ".".join(str(x) for x in first["loc"])
        raise ConfigError(
            f"{path}:{lineno}: not a run-log record ({e.error_count()} problem(s); {where}: {first['msg']})"
        ) from None


__all__ = ["RunLog", "encode_record", "read_numbered", "read_records"]
