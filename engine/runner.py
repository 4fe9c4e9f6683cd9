"""The run loop: a `transitions` statechart whose states are subtasks and terminal states.

Per action: select -> execute -> update -> events fire arcs (checked in order; '*' is any
subtask). On an arc into another subtask the belief moves to that subtask's space.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from transitions import Machine

from actsense.primitives.belief import ParticleBelief
from actsense.primitives.errors import ActsenseError, WorkspaceError
from actsense.primitives.transfer import transfer
from actsense.primitives.transforms import to_world_frame

from .backends.base import ProbeBackend
from .build import Arc, TaskGraph
from .events import RunState
from .runlog import RunLog


@dataclass
class RunResult:
    localized: bool
    final_state: str
    estimate: dict
    true_pose: dict | None
    target_estimate: list
    target_error_m: float | None
    mass_within: float
    actions: int
    contacts: int
    time: dict
    path: list[str]
    log: str | None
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
    ) -> None:
        self.task = task
        self.backend = backend
        self.clock = clock
        self.rng = rng
        self.log = log
        self.true_pose = true_pose
        self.on_action = on_action
        self.path: list[str] = [task.start]
        self.actions = 0
        self.contacts = 0
        self.recoveries = 0
        self.second_contact_s: float | None = None
        self.reason = ""
        self.probe_position = getattr(backend, "position", None)
        first = task.subtasks[task.start]
        self.belief = ParticleBelief.uniform(first.space, first.particles, rng)
        self.run_state = RunState(self.belief, task.target)
        self.machine = Machine(
            model=self,
            states=list(task.subtasks) + task.terminals,
            initial=task.start,
            auto_transitions=False,
            ignore_invalid_triggers=True,
            send_event=True,
        )
        for i, arc in enumerate(task.arcs):
            sources = list(task.subtasks) if arc.source == "*" else [arc.source]
            for src in sources:
                self.machine.add_transition(
                    "check_arcs", src, arc.dest, conditions=[self._condition(arc)], after=[self._after(arc, i)]
                )

    # ------------------------------------------------------------ statechart callbacks

    def _condition(self, arc: Arc):
        return lambda event: bool(arc.predicate(self.run_state))

    def _after(self, arc: Arc, index: int):
        def after(event) -> None:
            src = event.transition.source
            self._log({"type": "arc", "index": index, "from": src, "to": arc.dest, "event": arc.describe(),
                       "t": self.clock.now()})
            self.path.append(arc.dest)
            if arc.dest in self.task.subtasks:
                self._enter(src, arc.dest)

        return after

    def _enter(self, src: str, dest: str) -> None:
        """Move the belief into the destination subtask's space (lift / project)."""
        old, new = self.task.subtasks[src], self.task.subtasks[dest]
        with self.clock.computing():
            if new.space is not old.space or new.particles != self.belief.n:
                self.belief = transfer(self.belief, new.space, new.particles, self.rng)
            hist = list(getattr(old.inference, "history", []))
            new.inference.reset()
            if hasattr(new.inference, "history"):
                new.inference.history = hist
            new.selector.reset()
        self.run_state = RunState(self.belief, self.task.target, now=self.clock.now())

    # ------------------------------------------------------------ the loop

    def _log(self, record: dict) -> None:
        if self.log is not None:
            self.log.write(record)

    @property
    def done(self) -> bool:
        return self.state in self.task.terminals

    def step(self) -> None:
        """One action: select, execute, update, fire arcs."""
        sub = self.task.subtasks[self.state]
        sub.actions.position = self.probe_position
        t0 = time.perf_counter()
        with self.clock.computing():
            sel = sub.selector.select(self.belief, sub.actions, self.clock, self.rng)
        select_s = time.perf_counter() - t0
        if sel.action is None:
            self.reason = f"subtask {sub.name}: the action space offers no move inside the workspace"
            self.to_failed_state()
            return
        move = sel.action
        self.task.workspace.check(move)  # never send the robot outside the workspace
        obs = self.backend.execute(move)
        self.clock.advance(obs.exec_time)
        self.probe_position = move.waypoints[0].copy()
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
            signals=self.backend.signals(),
        )
        tol = self.task.spec.tolerance
        mass = self.run_state.mass_within(tol.radius)
        record = {
            "type": "action",
            "i": self.actions,
            "subtask": sub.name,
            "action": move.to_dict(),
            "observation": obs.to_dict(),
            "belief": {
                "estimate": self.belief.space.as_dict(self.belief.estimate()),
                "mass_within": mass,
                "entropy": self.run_state.entropy(),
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
        self.check_arcs()
        if not self.done:
            lim = self.task.spec.limits
            if self.actions >= lim.max_actions:
                self.reason = f"action budget of {lim.max_actions} used up"
                self.to_failed_state()
            elif self.clock.now() >= lim.max_time:
                self.reason = f"time budget of {lim.max_time} s used up"
                self.to_failed_state()

    def to_failed_state(self) -> None:
        self.machine.set_state("failed")
        self.path.append("failed")
        self._log({"type": "arc", "from": self.path[-2], "to": "failed", "event": self.reason, "t": self.clock.now()})

    def run(self) -> RunResult:
        self._log({"type": "start", "task": self.task.name, "file": str(self.task.file), "start": self.task.start,
                   "true_pose": None if self.true_pose is None else self.true_pose.tolist()})
        try:
            while not self.done:
                self.step()
        finally:
            self.clock.advance(self.backend.home())
        result = self.result()
        self._log({"type": "end", **result.to_dict()})
        return result

    def result(self) -> RunResult:
        tol = self.task.spec.tolerance
        target_est = self.belief.target_estimate(self.task.target)
        err = None
        true = None
        if self.true_pose is not None:
            true_target = to_world_frame(self.task.target[None], self.true_pose[None])[0, 0]
            err = float(np.linalg.norm(target_est - true_target))
            true = dict(zip(("x", "y", "z", "roll", "pitch", "yaw"), map(float, self.true_pose)))
        return RunResult(
            localized=self.state == "localized",
            final_state=self.state,
            estimate=self.belief.space.as_dict(self.belief.estimate()),
            true_pose=true,
            target_estimate=[float(v) for v in target_est],
            target_error_m=err,
            mass_within=self.belief.mass_within(self.task.target, tol.radius),
            actions=self.actions,
            contacts=self.contacts,
            time={"total_s": self.clock.now(), "execution_s": self.clock.execution_s, "compute_s": self.clock.compute_s},
            path=self.path,
            log=None if self.log is None else str(self.log.path),
            recoveries=self.recoveries,
            reason=self.reason,
            second_contact_s=self.second_contact_s,
            particles={name: s.particles for name, s in self.task.subtasks.items()},
        )


__all__ = ["TaskRun", "RunResult", "ActsenseError", "WorkspaceError"]
