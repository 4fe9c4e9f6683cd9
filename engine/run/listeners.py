"""Listeners observe a run: every record it makes, in order, and its end.

``TaskRun.attach(listener)`` adds one; they are called in the order attached (the run plan
attaches the log writer first, so a record is on disk before anyone else sees it). A listener
never changes the run: the same seed gives the same run with any listeners attached.
"""

from __future__ import annotations

from typing import Callable


class Listener:
    """Override what you need: ``on_record(run, record)`` for every record the run makes,
    ``on_move(run, move)`` just before a checked move goes to the backend (called on the run's
    thread, as the others: what it does delays the move), ``on_end(run)`` once when the run is
    over (after its last record, also after a crash)."""

    def on_record(self, run, record) -> None:
        pass

    def on_move(self, run, move) -> None:
        pass

    def on_end(self, run) -> None:
        pass


class LogWriter(Listener):
    """Writes every record to a run log (``runlog.jsonl.RunLog``) and closes it at the end."""

    def __init__(self, log) -> None:
        self.log = log

    def on_record(self, run, record) -> None:
        self.log.write(record)

    def on_end(self, run) -> None:
        self.log.close()


class OnAction(Listener):
    """Calls ``fn(run, record)`` after every action (the record of its belief update)."""

    def __init__(self, fn: Callable) -> None:
        self.fn = fn

    def on_record(self, run, record) -> None:
        if _kind(record) == "action":
            self.fn(run, record)


class FaultWatch(Listener):
    """Notes the reason of a ``fault`` record: the backend stopped the run (the run loop ends it
    in ``failed`` and logs why), so the run's exit status is a fault's, not "not localized"."""

    def __init__(self) -> None:
        self.fault: str | None = None

    def on_record(self, run, record) -> None:
        if _kind(record) == "fault":
            reason = record.get("reason") if isinstance(record, dict) else getattr(record, "reason", None)
            self.fault = str(reason or "backend fault")


class Closes(Listener):
    """Closes what the run plan built for the run (its backend) when the run is over."""

    def __init__(self, resource) -> None:
        self.resource = resource

    def on_end(self, run) -> None:
        self.resource.close()


def _kind(record) -> str | None:
    return record.get("type") if isinstance(record, dict) else getattr(record, "type", None)
