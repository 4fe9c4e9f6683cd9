"""A robot behind `actsense serve`, for a task: address, token and timeouts from the task's
``backend: {remote: ...}`` settings (or the command line).

A link that cannot be opened (refused, wrong version or token, workspace outside the robot's
envelope) still makes a run: an ``UnavailableBackend`` fails the first move with the reason, so
the run ends in ``failed`` before any motion and leaves a complete log.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from actsense.primitives.actions import GuardedMove, Observation

from actsense.engine.backends.base import BackendFault, ProbeBackend
from actsense.engine.backends.remote import RemoteBackend, RemoteTimeouts
from actsense.engine.errors import BackendError, ConfigError
from actsense.engine.spec.models import RemoteBackendSpec


class UnavailableBackend(ProbeBackend):
    """The link never opened: the first move fails the run with ``reason``; nothing moves."""

    def __init__(self, reason: str) -> None:
        self.reason = reason

    def reported_true_pose(self, drawn: np.ndarray) -> None:
        return None  # no robot, no ground truth

    def execute(self, move: GuardedMove) -> Observation:
        raise BackendFault(self.reason)

    def home(self) -> float:
        return 0.0

    def close(self) -> None:
        pass


def remote_settings(task) -> RemoteBackendSpec:
    """The task's `backend: {remote: ...}` settings, or the defaults. A task written for the
    physics probe keeps its guard: its ``force_threshold`` is the guard of every move sent to a
    robot, so the file tuned against the physics probe stops the robot at the force it declared
    (and a served physics probe runs it as the in-process one does)."""
    spec = task.spec.backend
    if spec.kind == "remote":
        return spec.body
    if spec.kind == "physics":
        return RemoteBackendSpec(force_threshold=spec.body.force_threshold)
    return RemoteBackendSpec()


def read_token(path: str | Path, base: Path | None = None) -> str:
    """The shared secret in the file at ``path`` (relative to ``base`` when given)."""
    p = Path(path)
    if not p.is_absolute() and base is not None:
        p = base / p
    try:
        token = p.read_text(encoding="utf-8").strip()
    except OSError as exc:
        raise ConfigError(f"token file {p}: cannot read it: {exc.strerror}") from None
    if not token:
        raise ConfigError(f"token file {p}: it is empty")
    return token


def connect_for_task(
    task,
    address: str | None = None,
    token_file: str | None = None,
    session: str = "",
    timeouts: RemoteTimeouts | None = None,
) -> RemoteBackend:
    """A RemoteBackend for ``task`` (its probe, workspace and backend.remote settings)."""
    s = remote_settings(task)
    address = address or s.address
    if not address:
        raise ConfigError("no robot address: give --backend tcp://HOST:PORT or backend.remote.address in the task")
    token = None
    if token_file:
        token = read_token(token_file)
    elif s.token_file:
        token = read_token(s.token_file, Path(task.file).parent if task.file else None)
    t = s.timeouts
    if timeouts is None:
        timeouts = RemoteTimeouts(t.connect, t.handshake, t.ack, t.move_slack, t.move_margin, t.close)
    return RemoteBackend(
        address,
        task.probe,
        task.workspace,
        token=token,
        force_threshold=s.force_threshold,
        timeouts=timeouts,
        session=session,
    )


def connect_or_unavailable(
    task, address: str, token_file: str | None, session: str = "", timeouts: RemoteTimeouts | None = None
) -> ProbeBackend:
    """``connect_for_task``, or an UnavailableBackend with the reason when the link does not open
    (a bad setting, e.g. an unreadable token file, is still a ConfigError)."""
    try:
        return connect_for_task(task, address, token_file, session=session, timeouts=timeouts)
    except ConfigError:
        raise
    except BackendError as exc:
        return UnavailableBackend(str(exc))
