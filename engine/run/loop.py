"""The run loop: a `transitions` statechart whose states are subtasks and terminal states.

Per action: select -> execute -> update -> events fire arcs (checked in order, the innermost
graph's first; '*' is any subtask of its graph). On an arc into another subtask the belief
moves to that subtask's space; a nested graph that reaches a terminal state fires its parent's
`finished` arcs, or else ends the parent graph in the terminal of the same name.

The task graph is never changed by a run. Everything a run changes is created here: the belief,
the ``RunContext`` handed to primitives (clock, probe position, evidence), every primitive's
per-run memory (``start_run`` / ``enter_subtask``), pending signals and the counters.
Randomness: ``streams["inference"]`` for updates and belief transfers, ``streams["selection"]``
for selectors, ``streams["log"]`` for the run log's particle samples only.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
from transitions.extensions import HierarchicalMachine
from transitions.extensions.nesting import NestedState

from actsense.primitives.actions import GuardedMove, Observation
from actsense.primitives.belief import ParticleBelief
from actsense.primitives.context import Evidence, RunContext
from actsense.primitives.errors import ActsenseError
from actsense.primitives.inference import UpdateResult, systematic_resample
from actsense.primitives.observation_checks import MAX_REFUSED_IN_A_ROW, motion_time, rest_position
from actsense.primitives.selection import Selection
from actsense.primitives.transfer import carried, transfer
from actsense.primitives.transforms import to_world_frame
from actsense.primitives.verification import mode_belief

from actsense.engine.backends.base import BackendFault, ProbeBackend
from actsense.engine.build.task import SEP, Arc, Subtask, TaskGraph
from actsense.engine.build.events import RunState
from actsense.engine.runlog.recording import task_fingerprint
from actsense.engine.runlog.records import (
    ActionRecord,
    ArcRecord,
    BackendInfo,
    Belief,
    EndRecord,
    ExecutedRecord,
    FaultRecord,
    Move,
    NoiseCheckRecord,
    ObservationRecord,
    SelectionInfo,
    StartRecord,
    Timing,
    WallTiming,
)
from actsense.engine.run.listeners import Listener, LogWriter
from actsense.engine.run.refined import AcceptedContact, accepted_contact, check_noise, refine_subtask
from actsense.engine.run.sources import SelectorSource

#: arcs into `localized` the noise check refuses in a row before the run ends `failed`: each
#: refusal already says the residuals do not fit the model at the stated false-alarm rate; more
#: touches of the same probe add evidence for the same verdict, not a chance to pass it
NOISE_REFUSALS_TO_FAIL = 3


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
    refined: dict | None = None  # the least-squares refinement beside ``estimate`` (run/refined.py)
    noise_alarms: int = 0  # arcs into `localized` the noise check refused
    face: dict | None = None  # the resting face, when the last subtask's space has a face DOF

    def to_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass
class SubtaskMemory:
    """A subtask's per-run memory: what its selector's and inference scheme's ``start_run`` /
    ``enter_subtask`` returned (opaque to the run loop)."""

    selector: Any = None
    inference: Any = None


def particle_sample(belief: ParticleBelief, k: int, rng: np.random.Generator) -> dict | None:
    """At most k distinct particles drawn by weight (systematic), each with the share of the
    draw it got -> {"dofs": [...], "x": [[...], ...] (k', D), "w": [...] (k',), summing to 1}."""
    if k <= 0:
        return None
    idx = systematic_resample(belief.log_w, min(k, belief.n), rng)
    uniq, counts = np.unique(idx, return_counts=True)
    return {
        "dofs": list(belief.space.dofs),
        "x": np.round(belief.particles[uniq], 6).tolist(),
        "w": np.round(counts / counts.sum(), 6).tolist(),
    }


class TaskRun:
    """One run of a task graph against a backend; the `transitions` model.

    streams        : {"inference", "selection"[, "log"]} generators (``backends.world.seeded_streams``)
    start_position : (3,) world m, where the probe waits at the start (default: the workspace's
                     home, centre of its top face, where the simulator starts and homes)
    source         : where the moves come from (``sources.py``; default the subtasks' selectors)
    Listeners (``attach``) see every record and the end; ``run/compose.py`` builds a run from a
    ``RunPlan`` and attaches its log writer and whatever the plan lists.
    """

    def __init__(
        self,
        task: TaskGraph,
        backend: ProbeBackend,
        clock,
        streams: Mapping[str, np.random.Generator],
        *,
        true_pose: np.ndarray | None = None,
        policy: str | None = None,
        signals: list[tuple[float, str]] | None = None,
        start_position: np.ndarray | None = None,
        seed: int | None = None,
        source=None,
    ) -> None:
        self.task = task
        self.seed = seed  # for the log's start record (resume checks it)
        self.backend = backend
        self.clock = clock
        self.rng_inference = streams["inference"]
        self.rng_selection = streams["selection"]
        self.rng_log = streams["log"] if "log" in streams else np.random.default_rng(0)
        self.listeners: list[Listener] = []
        self.source = source if source is not None else SelectorSource()
        self.true_pose = true_pose
        self.policy = policy
        self.allowed = None if policy is None else set(task.policies[policy])
        self.scheduled = sorted(signals or [])
        self.pending: set[str] = set()  # operator signals raised and not yet consumed by an arc
        start = task.leaf_start(task.start)
        self.path: list[str] = [start]
        self.actions = 0
        self.contacts = 0
        self.recoveries = 0
        self.refused_in_a_row = 0  # observations the inference refused, in a row (observation_checks)
        self.last_refusal = ""
        self.second_contact_s: float | None = None
        self.reason = ""
        self.accepted: list[AcceptedContact] = []  # contacts the inference took in, for the refinement
        self.noise_alarms = 0
        self.noise_alarm = ""  # the last refusal's reason
        self.refutations = 0  # confirming touches that failed (selection confirm)
        self.refutation = ""  # the last one's reason
        self.noise_refused_in_a_row = 0
        self.refined = None
        if start_position is None:
            start_position = task.workspace.home_position()
        self.ctx = RunContext(clock, np.asarray(start_position, dtype=float), [])
        self.memory = {
            name: SubtaskMemory(s.selector.start_run(), s.inference.start_run()) for name, s in task.subtasks.items()
        }
        self._subtask = self._leaf = start
        first = task.subtasks[start]
        self._enter_memory(first)
        self.belief = ParticleBelief.uniform(first.space, first.particles, self.rng_inference)
        self.run_state = RunState(self.belief, task.target)
        self.machine = _Statechart(
            model=self,
            states=task.states,
            initial=start,
            auto_transitions=False,
            ignore_invalid_triggers=True,
            send_event=True,
        )
        for arc in task.arcs:
            self.machine.add_transition(
                "check_arcs", arc.source, arc.dest, conditions=[self._condition(arc)], after=[self._after(arc)]
            )

    def attach(self, listener: Listener) -> "TaskRun":
        """Add a listener (``listeners.py``): it sees every record from now on, and the end."""
        self.listeners.append(listener)
        return self

    @property
    def log(self):
        """The run log the run writes (its first ``LogWriter``'s), or None."""
        return next((x.log for x in self.listeners if isinstance(x, LogWriter)), None)

    @property
    def probe_position(self) -> np.ndarray | None:
        return self.ctx.position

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
        def condition(event) -> bool:
            if not (self._enabled(arc.dest) and bool(arc.predicate(self.run_state))):
                return False
            return arc.dest != "localized" or self._noise_consistent(arc)

        return condition

    def _noise_consistent(self, arc: Arc) -> bool:
        """A subtask whose filter checks its noise model (``noise_check``) declares localized only
        when the residuals of its accepted contacts fit the model (run/refined.py); logged."""
        sub = self.task.subtasks[self._subtask]
        w0 = time.perf_counter()
        checked = check_noise(self.task, sub, self.belief, self.accepted)
        if checked is None:
            return True
        test, contacts = checked
        self._log(
            NoiseCheckRecord(
                subtask=sub.name,
                arc=f"{arc.source} -> {arc.dest}",
                contacts=contacts,
                points_chi2=test.points_chi2,
                points_dof=test.points_dof,
                points_p=test.points_p,
                sigma_p_fit=test.sigma_p_fit,
                normals_beyond=test.normals_beyond,
                normals=test.normals,
                normals_p=test.normals_p,
                false_alarm=test.false_alarm,
                refused=test.too_confident,
                t=self.clock.now(),
                wall_s=time.perf_counter() - w0,
            )
        )
        if test.too_confident:
            self.noise_alarms += 1
            self.noise_refused_in_a_row += 1
            self.noise_alarm = f"subtask {sub.name}: the noise model looks too confident ({test.describe()})"
        else:
            self.noise_refused_in_a_row = 0
        return not test.too_confident

    def _after(self, arc: Arc):
        def after(event) -> None:
            src = self._subtask  # the last subtask the belief belongs to (not a nested terminal)
            self.pending -= getattr(arc.predicate, "consumes", frozenset())
            carry = None
            if arc.transfer == "carry" and self.state in self.task.subtasks:
                values, spread = carried(self.belief, self.task.subtasks[self.state].space)
                carry = {d: (values[d], spread[d]) for d in values}
            self._log(
                ArcRecord(
                    from_=self._leaf,
                    to=self.state,
                    arc=f"{arc.source} -> {arc.dest}",
                    scope=arc.scope,
                    index=arc.index,
                    event=arc.describe(),
                    carried=carry,
                    t=self.clock.now(),
                )
            )
            self.path.append(self.state)
            if self.state in self.task.terminals and self.state != "localized" and not self.reason:
                self.reason = f"subtask {src}: {arc.describe()} (arc {arc.source} -> {arc.dest})"
            if self.state in self.task.subtasks:
                self._enter(src, self.state, arc.transfer)
                self._subtask = self.state

        return after

    def _enter_memory(self, sub: Subtask) -> None:
        mem = self.memory[sub.name]
        mem.selector = sub.selector.enter_subtask(mem.selector)
        mem.inference = sub.inference.enter_subtask(mem.inference)

    def _enter(self, src: str, dest: str, mode: str) -> None:
        """Move the belief into the destination subtask's space (lift / project / reset / carry);
        the evidence carries over unless the belief starts afresh."""
        old, new = self.task.subtasks[src], self.task.subtasks[dest]
        with self.clock.computing():
            if mode in ("reset", "carry") or new.space is not old.space or new.particles != self.belief.n:
                self.belief = transfer(self.belief, new.space, new.particles, self.rng_inference, mode)
                self.clock.charge("belief_rows", float(new.particles))
            if mode == "reset":
                self.ctx.evidence = []
            self._enter_memory(new)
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
                self._log(ArcRecord(from_=self.state, to=outer, event=f"finished={terminal}", t=self.clock.now()))
                self.machine.set_state(outer)
                self.path.append(outer)

    # ------------------------------------------------------------ the loop

    def _log(self, record) -> None:
        for listener in self.listeners:
            listener.on_record(self, record)

    @property
    def done(self) -> bool:
        return self.state in self.task.terminals

    def _signals(self) -> set[str]:
        """Signals pending: raised by the backend or the schedule, kept until an arc takes them."""
        if not self.source.replaying:  # a replayed prefix's signals were the original run's
            self.pending |= set(self.backend.signals())
        now = self.clock.now()
        while self.scheduled and self.scheduled[0][0] <= now:
            self.pending.add(self.scheduled.pop(0)[1])
        return self.pending

    def _execute(self, sub: Subtask, move: GuardedMove) -> Observation:
        """Check the move, send it, advance the clock; the `executed` record is written at once."""
        self.task.workspace.check(move)  # never send the robot outside the workspace
        for listener in self.listeners:
            listener.on_move(self, move)
        obs = self.source.execute(self, move)
        self.clock.advance(motion_time(move, obs, self.task.probe))  # a NaN exec_time never reaches the clock
        self.actions += 1
        self.ctx.position = rest_position(move, obs)
        self.ctx.evidence.append(Evidence(move, obs))
        self._log(
            ExecutedRecord(
                i=self.actions,
                subtask=sub.name,
                move=Move.of(move),
                observation=ObservationRecord.of(obs),
                t=self.clock.now(),
            )
        )  # resume / replay hook
        if obs.contact:
            self.contacts += 1
            if self.contacts == 2:
                self.second_contact_s = self.clock.now()
        return obs

    def _update(self, sub: Subtask, move: GuardedMove, obs: Observation) -> tuple[UpdateResult, dict]:
        """The inference scheme's posterior, charged to the clock -> (result, timing)."""
        t0, w0 = self.clock.now(), time.perf_counter()
        with self.clock.computing():
            res = sub.inference.update(
                self.belief, move, obs, self.ctx, self.rng_inference, self.memory[sub.name].inference
            )
        self.belief = res.belief
        if not res.refused:
            contact = accepted_contact(sub.name, move, obs)
            if contact is not None:
                self.accepted.append(contact)
        self.recoveries += int(res.recovered)
        self.refused_in_a_row = self.refused_in_a_row + 1 if res.refused else 0
        self.last_refusal = res.refused or ""
        return res, {"update_s": self.clock.now() - t0, "update_wall_s": time.perf_counter() - w0}

    def _observe(self, obs: Observation, selection: dict | None = None) -> None:
        """The state events see after this action (``selection``: the info of the move's selection)."""
        rs = self.run_state
        self.run_state = RunState(
            self.belief,
            self.task.target,
            last=obs,
            now=self.clock.now(),
            actions_in_subtask=rs.actions_in_subtask + 1,
            misses_in_a_row=0 if obs.contact else rs.misses_in_a_row + 1,
            signals=self._signals(),
            selection=selection,
        )

    def _action_record(self, sub: Subtask, move, obs, sel: Selection, res: UpdateResult, timing: dict) -> ActionRecord:
        tol = self.task.spec.tolerance
        with self.clock.computing():
            mass, entropy = self.run_state.mass_within(tol.radius), self.run_state.entropy()
            self.clock.charge("belief_rows", 2.0 * self.belief.n)
        wall = {"select_s": timing.pop("select_wall_s"), "update_s": timing.pop("update_wall_s")}
        return ActionRecord(
            i=self.actions,
            subtask=sub.name,
            belief=Belief(
                estimate=self.belief.space.as_dict(self.belief.estimate()),
                mass_within=mass,
                entropy=entropy,
                ess=res.ess,
                resampled=res.resampled,
                recovered=res.recovered,
                refused=res.refused,
                details=res.details,
            ),
            selection=SelectionInfo(candidates_evaluated=sel.candidates_evaluated, info=sel.info),
            timing=Timing(**timing, exec_s=obs.exec_time, t=self.clock.now(), wall=WallTiming(**wall)),
            particles=particle_sample(self.belief, self.task.spec.log.particles, self.rng_log),
        )

    def _check_budgets(self) -> None:
        lim = self.task.spec.limits
        if self.refused_in_a_row >= MAX_REFUSED_IN_A_ROW:
            self.fail(
                f"the backend's last {self.refused_in_a_row} observations were refused (the last: "
                f"{self.last_refusal}); stopping: the backend looks broken"
            )
        elif self.noise_refused_in_a_row >= NOISE_REFUSALS_TO_FAIL:
            self.fail(
                f"the noise check refused localized {self.noise_refused_in_a_row} times in a row: the filter's "
                "noise model is too confident for this probe (calibrate it: actsense calibrate)"
            )
        elif self.actions >= lim.max_actions:
            self.fail(f"action budget of {lim.max_actions} used up")
        elif self.clock.now() >= lim.max_time:
            self.fail(f"time budget of {lim.max_time} s used up")

    def step(self) -> None:
        """One action: select, execute, update, fire arcs."""
        sub = self.task.subtasks[self.state]
        sel, timing = self.source.select(self, sub)
        if sel.action is None:
            self.fail(
                sel.info.get("end") or f"subtask {sub.name}: the action space offers no move inside the workspace"
            )
            return
        try:
            obs = self._execute(sub, sel.action)
        except BackendFault as exc:  # the backend stopped the probe: end the run with the reason
            self._log(
                FaultRecord(
                    i=self.actions + 1, subtask=sub.name, move=Move.of(sel.action), reason=str(exc), t=self.clock.now()
                )
            )
            self.fail(str(exc))
            return
        res, t_update = self._update(sub, sel.action, obs)
        self._observe(obs, sel.info)
        verified = self.run_state.verification()  # a confirming touch's verdict (confirm selection)
        if verified is not None and not verified[0]:
            self.refutations += 1
            self.refutation = f"subtask {sub.name}: {verified[1]}"
        record = self._action_record(sub, sel.action, obs, sel, res, {**timing, **t_update})
        self._log(record)
        with self.clock.computing():
            self._fire()
        if not self.done:
            self._check_budgets()

    def fail(self, reason: str) -> None:
        self.reason = reason
        src = self.state
        self.machine.set_state("failed")
        self.path.append("failed")
        self._log(ArcRecord(from_=src, to="failed", event=reason, t=self.clock.now()))

    def run(self) -> RunResult:
        """Run to a terminal state; the probe goes home at the end (also after a fault), then
        every listener's ``on_end`` (the log is closed, what the plan built is released)."""
        self._log(
            StartRecord(
                task=self.task.name,
                file=str(self.task.file),
                start=self.path[0],
                policy=self.policy,
                true_pose=None if self.true_pose is None else self.true_pose.tolist(),
                seed=self.seed,
                task_fingerprint=task_fingerprint(self.task),
                backend=BackendInfo(**self.backend.describe()),
            )
        )  # resume hook
        try:
            try:
                while not self.done:
                    self.step()
            finally:
                self.clock.advance(self.backend.home())
            self.refine()
            result = self.result()
            self._log(EndRecord(**result.to_dict()))
            return result
        finally:
            for listener in self.listeners:
                listener.on_end(self)

    def refine(self) -> None:
        """The least-squares refinement of the last subtask's belief over its accepted contacts,
        beside the filter's estimate (run/refined.py); after the run's time is taken, so it is
        never charged to the run clock and never changes what the run did."""
        sub = self.task.subtasks[self._subtask]
        found = refine_subtask(self.task, sub, self.belief, self.accepted, self.true_pose)
        self.refined = None if found is None else found.model_dump()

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
            # the pose of the belief's heaviest mode in its angles: of a part symmetric under a
            # half turn the belief keeps both yaw modes, and their circular mean is neither pose
            estimate=self.belief.space.as_dict(mode_belief(self.belief).estimate()),
            true_pose=true,
            target_estimate=None if target_est is None else [float(v) for v in target_est],
            target_error_m=err,
            mass_within=0.0 if target is None else self.belief.mass_within(target, tol.radius),
            actions=self.actions,
            contacts=self.contacts,
            time={
                "total_s": self.clock.now(),
                "execution_s": self.clock.execution_s,
                "compute_s": self.clock.compute_s,
            },
            path=self.path,
            log=None if self.log is None else str(self.log.path),
            policy=self.policy,
            recoveries=self.recoveries,
            reason=self._reason(),
            second_contact_s=self.second_contact_s,
            particles={name: s.particles for name, s in self.task.subtasks.items()},
            refined=self.refined,
            noise_alarms=self.noise_alarms,
            face=self._face_outcome(),
        )

    def _face_outcome(self) -> dict | None:
        """The face estimate (the weighted mode), its mass, every face's mass and, in a
        simulated run, the true face and whether the estimate is right; None without a face DOF."""
        space = self.belief.space
        if space.faces is None:
            return None
        probs = self.belief.face_probabilities()
        est, group_mass = self.belief.face_estimate()
        true = true_dofs = None
        if self.true_pose is not None:
            truth = space.from_full_poses(np.asarray(self.true_pose, dtype=float)[None])[0]
            true_dofs = space.as_dict(truth)
            true = true_dofs["face"]
        alike = [int(n) for n, g in zip(space.faces.numbers, space.faces.groups) if g == space.faces.group_of(est)]
        return {
            "estimate": est,
            "probability": group_mass,
            "alike": alike,
            "probabilities": {str(k): v for k, v in probs.items()},
            "true": true,
            "right": None if true is None else space.faces.group_of(true) == space.faces.group_of(est),
            "true_dofs": true_dofs,
        }

    def _reason(self) -> str:
        """Why the run failed; a run the noise check kept from declaring localized says so, and so
        does one whose confirming touches were refuted."""
        if self.state == "localized":
            return self.reason
        parts = [self.reason] if self.reason else []
        if self.noise_alarm:
            parts.append(f"localized refused {self.noise_alarms}x: {self.noise_alarm}")
        if self.refutations:
            parts.append(f"confirming touches refuted {self.refutations}x, the last: {self.refutation}")
        return "; ".join(parts)


__all__ = ["TaskRun", "RunResult", "ActsenseError"]
