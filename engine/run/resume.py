"""`actsense run TASK --resume RUN.jsonl`: rebuild a run from its log and carry on live.

How it works. The run plan names the log to resume (``RunPlan.resume``); the run is composed
again with the logged seed, true pose and policy, so its streams start where the original's
did. Its moves come from a ``ResumeSource``: for the first k moves (the k ``executed`` records
of the log) the selector still runs (so its stream and memory advance as they did) but the
logged move is the one executed, and the logged observation is handed back without touching the
robot (``executed`` records are full precision). The filter and the arcs run exactly as they
did (same seed => same selection and inference draws), so after k moves the belief, the
selector memories, the subtask and the clock are those of the original run at its last executed
touch. Where a selection depends on wall time (act-reason on a wall clock) the engine may choose
otherwise while replaying: the logged move is executed all the same, the action record says
``selection_differed``, and the belief is still the original's. From move k + 1 on, the moves go
to the live backend: no touch is repeated, none is lost.

Simulators: the simulator's own state (its sensor-noise stream, the probe position) must
advance too, or the continued run would draw other noise than the uninterrupted run. A backend
that declares the ``fast_forward`` capability (the in-process simulator; a remote simulator
without ``move_results``, whose world restarts from its seed every session) is fast-forwarded by
executing the logged move in the simulator (it costs no touch), and its observation must equal
the logged one. A backend with ``move_results`` (a link to `actsense serve`, which keeps every
move's result by id, and a simulated driver the world of the run) is not: the logged prefix is
never sent again, the backend goes on with the logged run id (``continue_run``: a simulated
server keeps or rebuilds that run's world) and move count; only a simulated server that has no
result for the last logged move (restarted without its journal: its world is the seed's) is
fast-forwarded after all. A real robot is never asked to move during the replay.

The move in flight. When the log ends in a ``fault`` for the action after the logged prefix (the
link broke with that move sent, or about to be), a backend with ``move_results`` is asked for it
(``recover``: the server's ``result_of``) before it is sent; the logged fault's move is that
action, whatever the selector chooses now (marked ``selection_differed`` when it differs). A
stored result is its observation (checked like any result); ``unknown`` means it never ran, and
it is sent.

Guards: the task's fingerprint (validated spec with overrides, and the mesh) and the seed must
equal the logged ones; every replayed belief estimate and arc must be the logged one, and a
fast-forwarded simulator must observe what the log says, or the resume stops with the first
difference. The new log starts with the replayed records, each marked
``replayed: true``, and its ``start`` record names the log it resumes.
"""

from __future__ import annotations

from pathlib import Path


from actsense.primitives.actions import GuardedMove, Observation
from actsense.primitives.selection import Selection

from actsense.engine.run.sources import SelectorSource
from actsense.engine.runlog.equality import same_move, same_observation
from actsense.engine.errors import ActsenseError
from actsense.engine.runlog.recording import Recording, read_recording, task_fingerprint
from actsense.engine.runlog.records import ActionRecord, ArcRecord, ExecutedRecord, Record, StartRecord

ESTIMATE_TOL = 1e-6  # m / rad: a replayed belief estimate against the logged one (exact in the simulator)


class ResumeError(ActsenseError):
    """A log cannot be resumed with this task and seed, or the replay diverged from it."""


class MarkingLog:
    """Wraps the new run's log: marks records ``replayed: true`` while the prefix replays, adds
    the resume facts to ``start``, and compares replayed beliefs and arcs with the recording."""

    def __init__(self, inner, recording: Recording) -> None:
        self.inner = inner
        self.recording = recording
        self.replaying = bool(recording.steps)
        self.arcs: list[ArcRecord] = []

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def write(self, record: Record) -> None:
        rec = record
        if isinstance(rec, StartRecord):
            update = {"resumed_from": str(self.recording.path), "replayed_actions": len(self.recording.steps)}
            logged = self.recording.start.backend.settings.get("run_id")
            if logged and "run_id" in rec.backend.settings:  # the link goes on with the logged run id
                backend = rec.backend.model_copy(update={"settings": {**rec.backend.settings, "run_id": logged}})
                update["backend"] = backend
            rec = rec.model_copy(update=update)
        elif self.replaying and isinstance(rec, (ExecutedRecord, ActionRecord, ArcRecord)):
            rec = rec.model_copy(update={"replayed": True})
            if isinstance(rec, ActionRecord):
                self._check_action(rec)
            elif isinstance(rec, ArcRecord):
                self.arcs.append(rec)
        self.inner.write(rec)

    def _check_action(self, rec: ActionRecord) -> None:
        old = self.recording.actions.get(rec.i)
        if old is None:  # the original died between `executed` and `action`
            return
        a, b = rec.belief.estimate, old.belief.estimate
        if set(a) != set(b) or any(abs(a[k] - b[k]) > ESTIMATE_TOL for k in a):
            raise ResumeError(
                f"resume diverged at action {rec.i}: the replayed estimate {a} differs from the "
                f"logged {b} ({self.recording.path})"
            )

    def end_replay(self) -> None:
        """The first live move: the replayed arcs must be the logged ones up to here."""
        if not self.replaying:
            return
        self.replaying = False
        last = len(self.recording.steps)
        n = len(self.arcs)
        logged = [(r.from_, r.to) for r in self.recording.arcs][:n]
        mine = [(r.from_, r.to) for r in self.arcs]
        if mine != logged:
            raise ResumeError(f"resume diverged by action {last}: arcs {mine} replayed where the log has {logged}")


class ResumeSource:
    """The moves of a resumed run (see the module docstring): the logged prefix, then the
    selectors'. ``inner`` chooses every move (so its streams and memories advance as in the
    original run); during the prefix the logged move is the one executed."""

    def __init__(self, recording: Recording, log: MarkingLog | None, inner=None) -> None:
        self.recording = recording
        self.log = log
        self.inner = inner if inner is not None else SelectorSource()
        self.cursor = 0
        self.differed: list[int] = []  # replayed actions whose selection differed from the log
        k = len(recording.steps)
        faults = [f for f in recording.faults if f.i == k + 1]
        #: the logged move that was in flight when the log was cut (None: the log ends otherwise)
        self.in_flight: GuardedMove | None = faults[-1].move.to_move() if faults else None
        self._begun = False
        self.fast_forward = False  # the logged moves go through the backend (decided by _begin)

    def _begin(self, run) -> None:
        """Before the first move: a backend with ``move_results`` goes on with the logged run id,
        after the logged moves (none when it is fast-forwarded: the prefix is sent again then)."""
        self._begun = True
        backend = run.backend
        caps = backend.capabilities
        self.fast_forward = "fast_forward" in caps
        logged = self.recording.start.backend.settings.get("run_id")
        if logged and hasattr(backend, "continue_run"):
            k = len(self.recording.steps)
            backend.continue_run(str(logged), 0 if self.fast_forward else k)
            if k and {"simulated", "move_results"} <= caps and not backend.knows_move(k):
                # a simulated server that lost the run (restarted without its journal): its world is
                # the seed's, so the logged moves are fast-forwarded through it, under ids it never ran
                self.fast_forward = True
                backend.continue_run(str(logged), 0)

    @property
    def replaying(self) -> bool:
        return self.cursor < len(self.recording.steps)

    def select(self, run, sub) -> tuple[Selection, dict]:
        """The selector's choice; during the replayed prefix the logged move (it is what the
        robot did). When the choice differs (a selection that depends on wall time), the logged
        move is taken and the action record says ``selection_differed``."""
        sel, timing = self.inner.select(run, sub)
        if not self.replaying:
            return self._select_in_flight(run, sel), timing
        step = self.recording.steps[self.cursor]
        if sel.action is not None and same_move(sel.action, step.move):
            return sel, timing
        self.differed.append(step.i)
        info = {**sel.info, "selection_differed": True, "chose": None if sel.action is None else sel.action.label}
        return Selection(step.move, sel.candidates_evaluated, info), timing

    def _select_in_flight(self, run, sel: Selection) -> Selection:
        """At the move in flight when the log was cut, on a backend with ``move_results``: that move
        is the action (the robot may have run it; ``execute`` asks), as in the replay."""
        move = self.in_flight
        if move is None or "move_results" not in run.backend.capabilities:
            self.in_flight = None
            return sel
        if sel.action is not None and same_move(sel.action, move):
            return sel
        info = {**sel.info, "selection_differed": True, "chose": None if sel.action is None else sel.action.label}
        return Selection(move, sel.candidates_evaluated, info)

    def execute(self, run, move: GuardedMove) -> Observation:
        """The live backend's observation after the prefix. During it: a backend that declares
        ``fast_forward`` (a simulator) executes the logged move, which must observe what the log
        says; any other (a robot) is never moved, and the logged observation is returned."""
        if not self._begun:
            self._begin(run)
        if not self.replaying:
            if self.log is not None:
                self.log.end_replay()
            if self.in_flight is not None:  # asked for before it is sent: the robot may have run it
                self.in_flight = None
                obs = run.backend.recover(move)
                if obs is not None:
                    return obs
            return self.inner.execute(run, move)
        step = self.recording.steps[self.cursor]
        logged = step.move
        if not same_move(move, logged):  # select makes them equal; a bug otherwise
            raise ResumeError(
                f"resume: action {step.i} would send '{move.label}' where the log has '{logged.label}' "
                f"({self.recording.path}:{step.line})"
            )
        self.cursor += 1
        if self.fast_forward:
            obs = self.inner.execute(run, move)
            if not same_observation(obs, step.obs):
                raise ResumeError(
                    f"resume diverged at action {step.i}: the simulator observes {obs.to_dict()}, "
                    f"the log has {step.obs.to_dict()} (another true pose or sensor settings?)"
                )
            return obs
        return step.obs


def check_resumable(recording: Recording, task, seed: int | None) -> int:
    """The seed to resume with; ResumeError when the log does not belong to this task and seed."""
    start = recording.start
    logged_seed = start.seed
    if logged_seed is None:
        raise ResumeError(f"{recording.path}: the log records no seed; cannot resume")
    if seed is not None and int(seed) != int(logged_seed):
        raise ResumeError(
            f"{recording.path}: recorded with --seed {logged_seed}, not {seed}; resume needs the same "
            "seed (leave --seed out to use the logged one)"
        )
    fp = start.task_fingerprint
    mine = task_fingerprint(task)
    if fp != mine:
        raise ResumeError(
            f"{recording.path}: recorded with another task (fingerprint {fp[:12]}, "
            f"{start.file}) than {task.file} ({mine[:12]}); resume needs the same task file "
            "and --set overrides"
        )
    if recording.end is not None and recording.end.localized:
        raise ResumeError(f"{recording.path}: the recorded run already localized; nothing to resume")
    return int(logged_seed)


def load_for_resume(path: str | Path, task, seed: int | None) -> tuple[Recording, int, dict | None]:
    """-> (recording, seed, the logged true pose as a DOF dict or None)."""
    recording = read_recording(path)
    seed = check_resumable(recording, task, seed)
    true = recording.start.true_pose
    names = ("x", "y", "z", "roll", "pitch", "yaw")
    return recording, seed, None if true is None else dict(zip(names, map(float, true)))


__all__ = ["MarkingLog", "ResumeError", "ResumeSource", "check_resumable", "load_for_resume"]
