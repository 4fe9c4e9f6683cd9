"""`--backend TEXT` -> a backend factory: `sim`, `physics`, `tcp://HOST:PORT`, `replay:RUN.jsonl`.

A backend factory is ``factory(task, true_pose, rng) -> ProbeBackend``: ``true_pose`` (6,) is the
simulated ground truth drawn by the run's seed (None for a real robot), ``rng`` the run's
sensor stream. Each backend kind registers a builder here; the run loop never knows which one
it talks to.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from actsense.engine.errors import ConfigError


@dataclass(frozen=True)
class BackendChoice:
    kind: str  # sim | physics | tcp | replay
    target: str = ""  # HOST:PORT for tcp, the log path for replay


# kind -> builder(choice, task) -> backend_factory (or None: the task's own sim backend)
BUILDERS: dict[str, Callable] = {}


def parse_backend(text: str) -> BackendChoice:
    """'sim' | 'physics' | 'tcp://HOST:PORT' | 'replay:RUN.jsonl' -> BackendChoice; else a clear error."""
    t = (text or "").strip()
    if t in ("sim", "physics"):
        return BackendChoice(t)
    if t.startswith("tcp://"):
        addr = t[len("tcp://") :]
        host, sep, port = addr.rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ConfigError(f"--backend {text}: expected tcp://HOST:PORT, e.g. tcp://127.0.0.1:7870")
        return BackendChoice("tcp", addr)
    if t.startswith("replay:"):
        path = t[len("replay:") :]
        if not path:
            raise ConfigError(f"--backend {text}: expected replay:RUN.jsonl (a run log)")
        return BackendChoice("replay", path)
    raise ConfigError(f"--backend {text}: unknown backend; use sim, physics, tcp://HOST:PORT or replay:RUN.jsonl")


def _physics(choice: BackendChoice, task) -> Callable:
    from actsense.engine.backends.physics import physics_factory

    return physics_factory(task)


BUILDERS["physics"] = _physics


def sim_factory(task) -> Callable:
    """The exact simulator with the task's ``sim`` settings (their defaults for a physics task), so
    a physics task can run beside the simulator on the same seeds."""
    from actsense.engine.run.compose import sim_backend

    return sim_backend


def task_backend_factory(task) -> Callable | None:
    """The factory of the task file's own ``backend:`` setting (None = its sim settings)."""
    if task.spec.backend.kind == "physics":
        return backend_factory(BackendChoice("physics"), task)
    return None


def backend_factory(choice: BackendChoice, task) -> Callable | None:
    """The factory for ``choice`` (None = the in-process simulator configured by the task)."""
    if choice.kind == "sim":
        # a physics task run on the simulator: its sim defaults (make_run's None is its physics probe)
        return sim_factory(task) if task.spec.backend.kind == "physics" else None
    builder = BUILDERS.get(choice.kind)
    if builder is None:
        raise ConfigError(f"--backend {choice.kind}: this backend is not available in this installation")
    return builder(choice, task)


def _tcp(choice: BackendChoice, task) -> Callable:
    """`tcp://HOST:PORT`: a RemoteBackend to `actsense serve` (engine/backends/remote.py)."""
    from actsense.engine.run.remote import connect_for_task

    return lambda task_, true_pose, rng: connect_for_task(task_, choice.target)


BUILDERS["tcp"] = _tcp


def task_backend_choice(text: str | None, task) -> BackendChoice:
    """`--backend TEXT` when given, else the task's own backend (sim, or remote at its address)."""
    if text:
        return parse_backend(text)
    spec = task.spec.backend
    if spec.kind == "remote":
        if not spec.body.address:
            raise ConfigError(
                "the task's backend is remote without an address: give --backend tcp://HOST:PORT "
                "or backend.remote.address"
            )
        return BackendChoice("tcp", spec.body.address)
    if spec.kind == "physics":
        return BackendChoice("physics")
    return BackendChoice("sim")


def _replay(choice: BackendChoice, task):
    from actsense.engine.backends.replay import build

    return build(choice, task)


BUILDERS["replay"] = _replay  # `replay:RUN.jsonl` (engine/backends/replay.py)
