"""Where the view's records come from: a running run (a listener) or a run log (read, then tailed).

Both only put records on the view's queue; the view renders on its own thread. The listener's
``on_record`` is one ``SimpleQueue.put`` (no lock held, never blocks), so the run never waits for
the page however slow the browser or the rendering is.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

from pydantic import ValidationError

from actsense.engine.errors import ConfigError
from actsense.engine.run.listeners import Listener
from actsense.engine.runlog.records import RECORDS

#: put on the queue when no more records will come (the run is over, the log is complete)
DONE = object()


class ViewFeed(Listener):
    """A run's records into ``queue`` (a ``queue.SimpleQueue``) as they are made; ``DONE`` at the end."""

    def __init__(self, queue) -> None:
        self.queue = queue

    def on_record(self, run, record) -> None:
        self.queue.put(record)

    def on_end(self, run) -> None:
        self.queue.put(DONE)


class LogFollower:
    """Reads a run log's whole lines as they are written, from its start (``follow`` keeps
    reading while the file grows, until its ``end`` record or ``stop``)."""

    def __init__(self, path: str | Path, poll_s: float = 0.2) -> None:
        self.path = Path(path)
        self.poll_s = poll_s
        self._offset = 0
        self._line = 0
        self._stop = threading.Event()

    def read_new(self) -> list:
        """The records of the lines completed since the last call (a line still being written
        waits for its newline); a line that is not a record is a ConfigError naming file:line."""
        try:
            with open(self.path, "rb") as f:
                f.seek(self._offset)
                data = f.read()
        except FileNotFoundError:
            raise ConfigError(f"{self.path}: no such run log") from None
        except OSError as e:
            raise ConfigError(f"{self.path}: cannot read the run log ({e.strerror or e})") from None
        whole = data[: data.rfind(b"\n") + 1]
        self._offset += len(whole)
        records = []
        for line in whole.split(b"\n")[:-1]:
            self._line += 1
            if not line.strip():
                continue
            try:
                records.append(RECORDS.validate_json(line))
            except ValidationError as e:
                first = e.errors()[0]
                where = ".".join(str(x) for x in first["loc"])
                raise ConfigError(f"{self.path}:{self._line}: not a run-log record ({where}: {first['msg']})") from None
        return records

    def follow(self, queue, first: list | None = None) -> None:
        """Put ``first`` and then every new record on ``queue`` until the ``end`` record (then
        ``DONE``) or ``stop()``; polls every ``poll_s`` s."""
        pending = list(first or [])
        while True:
            for r in pending:
                queue.put(r)
                if r.type == "end":
                    queue.put(DONE)
                    return
            if self._stop.wait(self.poll_s):
                return
            pending = self.read_new()

    def stop(self) -> None:
        self._stop.set()


def wait_for_start(follower: LogFollower, timeout_s: float) -> list:
    """The log's first records, once its ``start`` record is there (a run just started may not
    have written it yet); a ConfigError after ``timeout_s`` without one."""
    deadline = time.monotonic() + timeout_s
    records: list = []
    while True:
        records += follower.read_new()
        if records and records[0].type == "start":
            return records
        if records:
            raise ConfigError(f"{follower.path}:1:1: not a run log: no 'start' record")
        if time.monotonic() > deadline:
            raise ConfigError(f"{follower.path}: no 'start' record after {timeout_s:g} s: not a run log")
        time.sleep(follower.poll_s)


__all__ = ["DONE", "LogFollower", "ViewFeed", "wait_for_start"]
