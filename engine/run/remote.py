"""A run against a robot behind `actsense serve`: connect, choose the clock, build the TaskRun.

The clock fits the driver: a simulated driver (capability ``simulated``) runs on the simulated
clock, advanced by each move's reported ``duration_s`` exactly as the in-process simulator's
runs are; a real robot runs on wall time. A sim driver that reports its ground truth (capability
``sim_truth``) lets the run report its target error.

A link that cannot be opened (refused, wrong version or token, workspace outside the robot's
envelope) still makes a run: it ends in ``failed`` before any move, with the reason, and leaves a
complete log.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from actsense.primitives.actions import GuardedMove, Observation

from actsense.engine.backends.base import BackendFault, ProbeBackend
from actsense.engine.backends.remote import RemoteBackend, RemoteTimeouts
from actsense.engine.run.clock import WallClock
from actsense.engine.run.compose import default_clock
from actsense.engine.errors import BackendError, ConfigError

DOFS = ("x", "y", "z", "roll", "pitch", "yaw")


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


def remote_settings(task):
    """The task's `backend: {remote: ...}` settings, or the defaults."""
    from actsense.engine.spec.models import RemoteBackendSpec

    spec = task.spec.backend
    return spec.body if spec.kind == "remote" else RemoteBackendSpec()


def read_token(path: str | Path, base: Path | None = None) -> str:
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


def make_remote_run(
    task,
    seed: int,
    address: str | None = None,
    *,
    token_file: str | None = None,
    log_path=None,
    compute_slowdown: float = 1.0,
    on_action=None,
    policy: str | None = None,
    signals=None,
    timeouts: RemoteTimeouts | None = None,
):
    """A TaskRun against the robot at ``address`` (a run that fails at once when the link does not open)."""
    try:
        backend = connect_for_task(task, address, token_file, session=str(log_path or ""), timeouts=timeouts)
    except ConfigError:
        raise
    except BackendError as exc:
        backend = None
        unavailable = UnavailableBackend(str(exc))
    if backend is not None:
        clock = default_clock(compute_slowdown) if backend.simulated else WallClock()
        pose = backend.true_pose
        run = _task_run(task, seed, backend, clock, pose, log_path, on_action, policy, signals)
    else:
        run = _task_run(
            task, seed, unavailable, default_clock(compute_slowdown), None, log_path, on_action, policy, signals
        )
    return run


def _task_run(task, seed, backend, clock, pose: np.ndarray | None, log_path, on_action, policy, signals):
    """The run, built as the in-process simulator's runs are (the same seeded streams)."""
    from actsense.engine.run.compose import make_run

    # the backend reports the ground truth (None for a real robot) and where the probe is
    # (``ProbeBackend.reported_true_pose``, ``start_position``): make_run takes them
    return make_run(
        task,
        seed,
        backend_factory=lambda _task, _pose, _rng: backend,
        clock=clock,
        true_pose=pose,
        log_path=log_path,
        on_action=on_action,
        policy=policy,
        signals=signals,
    )
