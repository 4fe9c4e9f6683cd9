"""The backend table: every kind of world a run can talk to, in one place.

    kind     text on the command line      builds                         default clock
    sim      sim                           the exact simulator            model
    physics  physics                       the PyBullet force probe       model
    tcp      tcp://HOST:PORT               a robot behind `actsense serve` model if it says `simulated`, else real time
    replay   replay:RUN.jsonl              a recorded run's observations  model

A builder takes the choice, the task and the seed's ``World`` and returns a ``ProbeBackend``;
what a backend can do beyond executing moves it declares in ``capabilities``
(``backends/base.py``). `actsense run`, the bench's trials, `actsense serve`'s simulated
drivers and resume all build their backends here.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

from actsense.engine.errors import ConfigError


@dataclass(frozen=True)
class BackendChoice:
    """What ``--backend`` (or the task's ``backend:``) chose.

    kind       : sim | physics | tcp | replay
    target     : HOST:PORT for tcp, the log path for replay
    token_file : tcp: the file holding the server's shared secret (else the task's)
    timeouts   : tcp: ``RemoteTimeouts`` (else the task's)
    session    : tcp: a name for the server's log (the run log's path)
    """

    kind: str
    target: str = ""
    token_file: str | None = None
    timeouts: object = field(default=None, compare=False)
    session: str = ""


@dataclass(frozen=True)
class BackendKind:
    """One row of the table: ``build(choice, task, world) -> ProbeBackend`` and the clock a run
    on it uses when the plan names none (``default_clock(backend) -> "model" | "real"``: the cost-model clock, or real time for a robot)."""

    name: str
    usage: str
    build: Callable
    default_clock: Callable = lambda backend: "model"


def _sim(choice: BackendChoice, task, world):
    from actsense.engine.backends.sim import sim_backend

    return sim_backend(task, world.true_pose, world.streams["sensor"])


def _physics(choice: BackendChoice, task, world):
    from actsense.engine.backends.physics import physics_factory

    return physics_factory(task)(task, world.true_pose, world.streams["sensor"])


def _tcp(choice: BackendChoice, task, world):
    from actsense.engine.backends.connect import connect_or_unavailable

    return connect_or_unavailable(task, choice.target, choice.token_file, choice.session, choice.timeouts)


def _replay(choice: BackendChoice, task, world):
    from actsense.engine.backends.replay import ReplayBackend
    from actsense.engine.runlog.recording import read_recording

    return ReplayBackend(read_recording(choice.target))


def _robot_clock(backend) -> str:
    return "model" if "simulated" in backend.capabilities else "real"


BACKENDS: dict[str, BackendKind] = {
    k.name: k
    for k in (
        BackendKind("sim", "sim", _sim),
        BackendKind("physics", "physics", _physics),
        BackendKind("tcp", "tcp://HOST:PORT", _tcp, _robot_clock),
        BackendKind("replay", "replay:RUN.jsonl", _replay),
    )
}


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
    usages = ", ".join(k.usage for k in BACKENDS.values())
    raise ConfigError(f"--backend {text}: unknown backend; use one of: {usages}")


def task_backend_choice(task) -> BackendChoice:
    """The task file's own ``backend:``: sim, physics, or remote at its address."""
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


def build_backend(choice: BackendChoice, task, world):
    """The backend ``choice`` names, for ``task`` in ``world`` (a tcp backend ignores the world)."""
    kind = BACKENDS.get(choice.kind)
    if kind is None:
        raise ConfigError(f"backend '{choice.kind}': unknown; known: {', '.join(BACKENDS)}")
    return kind.build(choice, task, world)


def default_clock(choice: BackendChoice, backend) -> str:
    """The clock kind a run on ``backend`` uses when its plan names none."""
    return BACKENDS[choice.kind].default_clock(backend)
