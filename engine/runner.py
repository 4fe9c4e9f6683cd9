"""The run loop: a `transitions` statechart whose states are subtasks and terminal states.

Per action: select -> execute -> update -> events fire arcs (checked in order, the innermost
graph's first; '*' is any subtask of its graph). On an arc into another subtask the belief
moves to that subtask's space; a nested graph that reaches a terminal state fires its parent's
`finished` arcs, or else ends the parent graph in the terminal of the same name.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from transitions.extensions import HierarchicalMachine
from transitions.extensions.nesting import NestedState

from actsense.primitives.belief import ParticleBelief
from actsense.primitives.errors import ActsenseError
from actsense.primitives.transfer import transfer
from actsense.primitives.transforms import to_world_frame

from .backends.base import BackendFault, ProbeBackend
from .build import SEP, Arc, TaskGraph
from .events import RunState
from .runlog import RunLog


class _DotState(NestedState):
    separator = SEP


class _Statechart(HierarchicalMachine):
    state_cls = _DotState


@dataclass
class RunResult:
    localized: bool
    final_state: str
    estimate: dict
    true_pose: dict | None
    target_estimate: list | None
    target_error_m: float | None
    mass_within: float
    actions: int
    contacts: int
    time: dict
    path: list[str]
    log: str | None
    policy: str | None = None
    recoveries: int = 0
    reason: str = ""
    second_contact_s: float | None = None
    particles: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return dict(self.__dict__)


class TaskRun:
    """One run of a task graph against a backend; the `transitions` model."""

    def __init__(
        self,
        task: TaskGraph,
        backend: ProbeBackend,
        clock,
        rng: np.random.Generator,
        log: RunLog | None = None,
        true_pose: np.ndarray | None = None,
        on_action=None,
        policy: str | None = None,
        signals: list[tuple[float, str]] | None = None,
    ) -> None:
        self.task = task
        self.backend = backend
        self.clock = clock
        self.rng = rng
        self.log = log
        self.true_pose = true_pose
        self.on_action = on_action
        self.policy = policy
        self.allowed = None if policy is None else set(task.policies[policy])
        self.scheduled = sorted(signals or [])
        self.pending: set[str] = set()  # operator signals raised and not yet consumed by an arc
        start = task.leaf_start(task.start)
        self.path: list[str] = [start]
        self.actions = 0
        self.contacts = 0
        self.recoveries = 0
        self.second_contact_s: float | None = None
        self.reason = ""
        self.probe_position = getattr(backend, "position", None)
        self._subtask = self._leaf = start
        first = task.subtasks[start]
        self.belief = ParticleBelief.uniform(first.space, first.particles, rng)
        self.run_state = RunState(self.belief, task.target)
        self.machine = _Statechart(
            model=self, states=task.states, initial=start, auto_transitions=False,
            ignore_invalid_triggers=True, send_event=True,
        )
        for arc in task.arcs:
            self.machine.add_transition("check_arcs", arc.source, arc.dest, conditions=[self._condition(arc)],
                                        after=[self._after(arc)])

    # ------------------------------------------------------------ statechart callbacks

    def _enabled(self, dest: str) -> bool:
        """A policy restricts the subtasks arcs may enter; terminals are always open."""
        if self.allowed is None or self.task.is_terminal(dest):
            return True
        parts = dest.split(SEP)
        if any(SEP.join(parts[: i + 1]) in self.allowed for i in range(len(parts))):
            return True
        return any(a.startswith(dest + SEP) for a in self.allowed)  # a nested graph the policy enters

    def _condition(self, arc: Arc):
        return lambda event: self._enabled(arc.dest) and bool(arc.predicate(self.run_state))

    def _after(self, arc: Arc):
        def after(event) -> None:
            src = self._subtask  # the last subtask the belief belongs to (not a nested terminal)
            if arc.event == "signal":
                self.pending.discard(arc.settings)
            self._log({"type": "arc", "from": self._leaf, "to": self.state, "arc": f"{arc.source} -> {arc.dest}",
                       "scope": arc.scope, "index": arc.index, "event": arc.describe(), "t": self.clock.now()})
            self.path.append(self.state)
            if self.state in self.task.subtasks:
                self._enter(src, self.state, arc.transfer)
                self._subtask = self.state

        return after

    def _enter(self, src: str, dest: str, mode: str) -> None:
        """Move the belief into the destination subtask's space (lift / project / reset)."""
        old, new = self.task.subtasks[src], self.task.subtasks[dest]
        with self.clock.computing():
            if mode == "reset" or new.space is not old.space or new.particles != self.belief.n:
                self.belief = transfer(self.belief, new.space, new.particles, self.rng, mode)
            hist = [] if mode == "reset" else list(getattr(old.inference, "history", []))
            new.inference.reset()
            if hasattr(new.inference, "history"):
                new.inference.history = hist
            new.selector.reset()
        self.run_state = RunState(self.belief, self.task.target, now=self.clock.now())

    def _fire(self) -> None:
        """Check arcs; then settle nested graphs that reached a terminal state."""
        self._leaf = self.state
        self.check_arcs()
        while SEP in self.state and self.task.is_terminal(self.state):
            graph, terminal = self.state.rsplit(SEP, 1)
            self.run_state.finished = terminal
            self._leaf = self.state
            self.check_arcs()
            self.run_state.finished = None
            if self.state == self._leaf:  # no `finished` arc: the parent graph ends the same way
                outer = graph.rsplit(SEP, 1)[0] + SEP + terminal if SEP in graph else terminal
                self._log({"type": "arc", "from": self.state, "to": outer, "event": f"finished={terminal}",
                           "t": self.clock.now()})
                self.machine.set_state(outer)
                self.path.append(outer)

    # ------------------------------------------------------------ the loop

    def _log(self, record: dict) -> None:
        if self.log is not None:
            self.log.write(record)

    @property
    def done(self) -> bool:
        return self.state in self.task.terminals

    def _signals(self) -> set[str]:
        """Signals pending: raised by the backend or the schedule, kept until an arc takes them."""
        self.pending |= set(self.backend.signals())
        now = self.clock.now()
        while self.scheduled and self.scheduled[0][0] <= now:
            self.pending.add(self.scheduled.pop(0)[1])
        return self.pending

    def step(self) -> None:
        """One action: select, execute, update, fire arcs."""
        sub = self.task.subtasks[self.state]
        sub.actions.position = self.probe_position
        t0 = time.perf_counter()
        with self.clock.computing():
            sel = sub.selector.select(self.belief, sub.actions, self.clock, self.rng)
        select_s = time.perf_counter() - t0
        if sel.action is None:
            self.fail(f"subtask {sub.name}: the action space offers no move inside the workspace")
            return
        move = sel.action
        self.task.workspace.check(move)  # never send the robot outside the workspace
        try:
            obs = self.backend.execute(move)
        except BackendFault as exc:  # the probe was stopped; end the run with the reason (link engineer)
            self._log({"type": "fault", "i": self.actions + 1, "subtask": sub.name, "action": move.to_dict(),
                       "reason": str(exc), "t": self.clock.now()})
            self.fail(str(exc))
            return
        self.clock.advance(obs.exec_time)
        self.probe_position = move.rest_position(obs.travelled if obs.contact else None)
        t1 = time.perf_counter()
        with self.clock.computing():
            self.belief, diag = sub.inference.update(self.belief, move, obs, self.rng)
        update_s = time.perf_counter() - t1
        self.actions += 1
        if obs.contact:
            self.contacts += 1
            if self.contacts == 2:
                self.second_contact_s = self.clock.now()
        self.recoveries += int(diag.get("recovered", False))
        rs = self.run_state
        self.run_state = RunState(
            self.belief,
            self.task.target,
            last=obs,
            now=self.clock.now(),
            actions_in_subtask=rs.actions_in_subtask + 1,
            misses_in_a_row=0 if obs.contact else rs.misses_in_a_row + 1,
            signals=self._signals(),
        )
        tol = self.task.spec.tolerance
        with self.clock.computing():
            mass, entropy = self.run_state.mass_within(tol.radius), self.run_state.entropy()
        record = {
            "type": "action",
            "i": self.actions,
            "subtask": sub.name,
            "action": move.to_dict(),
            "observation": obs.to_dict(),
            "belief": {
                "estimate": self.belief.space.as_dict(self.belief.estimate()),
                "mass_within": mass,
                "entropy": entropy,
                "ess": diag.get("ess_before_resample", self.belief.ess()),
                "resampled": diag.get("resampled", False),
                "recovered": diag.get("recovered", False),
            },
            "selection": {"candidates_evaluated": sel.candidates_evaluated, **sel.info},
            "timing": {"select_s": select_s, "update_s": update_s, "exec_s": obs.exec_time, "t": self.clock.now()},
        }
        self._log(record)
        if self.on_action is not None:
            self.on_action(self, record)
        with self.clock.computing():
            self._fire()
        if not self.done:
            lim = self.task.spec.limits
            if self.actions >= lim.max_actions:
                self.fail(f"action budget of {lim.max_actions} used up")
            elif self.clock.now() >= lim.max_time:
                self.fail(f"time budget of {lim.max_time} s used up")

    def fail(self, reason: str) -> None:
        self.reason = reason
        src = self.state
        self.machine.set_state("failed")
        self.path.append("failed")
        self._log({"type": "arc", "from": src, "to": "failed", "event": reason, "t": self.clock.now()})

    def run(self) -> RunResult:
        self._log({"type": "start", "task": self.task.name, "file": str(self.task.file), "start": self.path[0],
                   "policy": self.policy, "true_pose": None if self.true_pose is None else self.true_pose.tolist()})
        try:
            while not self.done:
                self.step()
        finally:
            self.clock.advance(self.backend.home())
            self.backend.close()
        result = self.result()
        self._log({"type": "end", **result.to_dict()})
        return result

    def result(self) -> RunResult:
        tol = self.task.spec.tolerance
        target = self.task.target
        target_est = None if target is None else self.belief.target_estimate(target)
        err = None
        true = None
        if self.true_pose is not None:
            true = dict(zip(("x", "y", "z", "roll", "pitch", "yaw"), map(float, self.true_pose)))
            if target is not None:
                true_target = to_world_frame(target[None], self.true_pose[None])[0, 0]
                err = float(np.linalg.norm(target_est - true_target))
        return RunResult(
            localized=self.state == "localized",
            final_state=self.state,
            estimate=self.belief.space.as_dict(self.belief.estimate()),
            true_pose=true,
            target_estimate=None if target_est is None else [float(v) for v in target_est],
            target_error_m=err,
            mass_within=0.0 if target is None else self.belief.mass_within(target, tol.radius),
            actions=self.actions,
            contacts=self.contacts,
            time={"total_s": self.clock.now(), "execution_s": self.clock.execution_s, "compute_s": self.clock.compute_s},
            path=self.path,
            log=None if self.log is None else str(self.log.path),
            policy=self.policy,
            recoveries=self.recoveries,
            reason=self.reason,
            second_contact_s=self.second_contact_s,
            particles={name: s.particles for name, s in self.task.subtasks.items()},
        )


__all__ = ["TaskRun", "RunResult", "ActsenseError"]
