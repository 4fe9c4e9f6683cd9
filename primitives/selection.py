"""Action selection: which move to execute next.

Selectors read time only from the clock of the ``RunContext`` they are given (simulated, cost
model, wall or fake), never from the time module, and draw only from the ``rng`` they are given
(the run's "selection" stream). Under a fake or cost-model clock they are deterministic.

A selector is set up once per task and never changes while it runs; what it learns or tracks
during a run (a cursor, online time estimates) is its **memory**, created by ``start_run()``,
adjusted by ``enter_subtask(memory)`` and handed back on every ``select`` (see
``primitives/context.py``).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.special import ndtr  # the normal CDF

from actsense.primitives.actions import ActionSpace, GuardedMove
from actsense.primitives.belief import ParticleBelief
from actsense.primitives.context import Clock, RunContext
from actsense.primitives.information import InformationGain

__all__ = [
    "ActionSelector",
    "Selection",
    "RandomSelector",
    "SequentialSelector",
    "SequentialMemory",
    "EntropyMinSelector",
    "ActReasonSelector",
    "ActReasonMemory",
    "Clock",
    "charge",
    "t_exec_fits",
    "value_of_evaluation",
]


@dataclass
class Selection:
    """A selector's answer: the move (None = nothing left to do) and what choosing cost.

    action               : the move to execute, or None when the action space offers none
    candidates_evaluated : how many candidate moves were scored (for logs and cost accounting)
    info                 : JSON-able details for the run log's ``selection`` record
    """

    action: GuardedMove | None
    candidates_evaluated: int = 0
    info: dict = field(default_factory=dict)


class ActionSelector(ABC):
    """Chooses the next action from an action space given the belief.

    Must provide ``select``. May override ``start_run`` (per-run memory; default None: the
    selector is stateless) and ``enter_subtask`` (called on every entry of the subtask, the
    first one included; default: the memory as it is). Must not keep per-run state on ``self``.
    """

    def start_run(self) -> Any:
        """A new run starts: -> this selector's memory for the run (None when stateless)."""
        return None

    def enter_subtask(self, memory: Any) -> Any:
        """The run enters (or re-enters) the subtask: -> the memory to use from now on."""
        return memory

    @abstractmethod
    def select(
        self,
        belief: ParticleBelief,
        actions: ActionSpace,
        ctx: RunContext,
        rng: np.random.Generator,
        memory: Any = None,
    ) -> Selection:
        """-> the next move. ``ctx``: the run's clock, probe position and evidence (read-only);
        ``rng``: the run's selection stream; ``memory``: what ``start_run`` / ``enter_subtask``
        returned (update it in place)."""


class RandomSelector(ActionSelector):
    """A move drawn uniformly from the action space (Section 7.1)."""

    def select(self, belief, actions, ctx, rng, memory=None) -> Selection:
        return Selection(actions.sample(belief, rng), 1)


@dataclass
class SequentialMemory:
    """SequentialSelector's cursor: the index of the next move (reset on subtask entry)."""

    index: int = 0


class SequentialSelector(ActionSelector):
    """The action space's moves in their fixed order (e.g. zig-zag sweeps), cycling; the order
    starts over on every entry of the subtask."""

    def start_run(self) -> SequentialMemory:
        return SequentialMemory()

    def enter_subtask(self, memory: SequentialMemory) -> SequentialMemory:
        return SequentialMemory()

    def select(self, belief, actions, ctx, rng, memory: SequentialMemory | None = None) -> Selection:
        if memory is None:
            raise ValueError("SequentialSelector.select needs the memory from start_run()")
        moves = actions.candidates(belief, rng, 10**6)
        if not moves:
            return Selection(None, 0)
        i = memory.index
        memory.index += 1
        return Selection(moves[i % len(moves)], 1, {"index": i, "of": len(moves)})


# ---------------------------------------------------------------- information-driven selection


class EntropyMinSelector(ActionSelector):
    """Full entropy minimization (Eq. 2 with Eq. 26's reward): score ``candidates`` moves drawn
    from ``actions.candidates`` by expected information gain and take the best.

    gain       : an ``InformationGain`` built on the subtask's filter (same measurement model)
    candidates : n, the size of the full candidate set (the paper's "full resolution")
    Compute per decision: one ``gain.prepare`` plus n ``gain.gain`` calls; their counted work
    is reported to ``ctx.clock.charge`` as each is done (a cost-model clock charges it; a
    measuring clock times the runner's ``clock.computing()`` block instead).
    """

    def __init__(self, gain: InformationGain, candidates: int = 50) -> None:
        self.gain = gain
        self.n = int(candidates)

    def select(self, belief, actions, ctx, rng, memory=None) -> Selection:
        clock = ctx.clock
        moves = actions.candidates(belief, rng, self.n)
        if not moves:
            return Selection(None, 0)
        t0 = clock.now()
        sample = self.gain.prepare(belief, rng)
        charge(clock, sample.work)
        t1 = clock.now()
        results = []
        for m in moves:
            results.append(self.gain.gain(sample, m))
            charge(clock, results[-1].work)
        t2 = clock.now()
        gains = np.array([r.gain for r in results])
        best = int(np.argmax(gains))
        return Selection(
            moves[best],
            len(moves),
            {
                "gain": float(gains[best]),
                "gain_mean": float(gains.mean()),
                "h_prior": float(sample.h_prior),
                "p_contact": results[best].p_contact,
                "t_exec": float(actions.t_exec(moves[best], ctx.position)),
                "t_prep": float(t1 - t0),
                "t_eval_mean": float((t2 - t1) / len(moves)),
            },
        )


class ActReasonSelector(ActionSelector):
    """act-reason (Algorithm 1): an anytime search whose reasoning plus execution fits t_alloc.

    Per decision (line numbers of Algorithm 1):
      pool   a batch of ``candidates_max`` moves from ``actions.candidates`` ("generateCandidate-
             Action" takes the next one; the batch bounds the work of one round).
      1      t_alloc = ``t_alloc`` seconds when it is a number; for "eq27"
             t_alloc = t_rand + Pi (t_ent - t_rand)                               (Eq. 27)
             Pi = clip(mass_within(target, radius) / at_least, 0, 1)               (Eq. 28)
             (Pi = 0 when the task has no target point): little thought while the belief is
             wide, up to a full entropy minimization's worth as it converges.
      2-8    a* = actions.open_loop(...) with E[r*] = its expected gain, when the space offers one;
             else a* = "stay still", E[r*] = 0.
      9      the timer starts: elapsed = clock.now() - t_start on the run's clock.
      11-19  while t_exec(a*) < t_alloc - elapsed: take the next candidate a_i; when
             t_exec(a_i) + t_eval < t_alloc - elapsed compute E[r(a_i)] (Eq. 26, nats) and keep
             it if it beats a* (see ``objective``); else skip it. A round also ends when the
             pool is used up, and when t_exec(a*) + t_eval >= t_alloc - elapsed: an evaluation
             never pushes the current best past its deadline.
      21-24  a* still "stay still": t_alloc := 2 t_alloc and back to line 2 (a fresh pool, the
             timer restarted, as written). After ``max_doublings`` doublings (a zero budget
             never grows) the selector gives up reasoning and returns a random candidate
             (``actions.sample``), flagged ``fallback`` in the info: selection always ends.

    What it exploits beyond the paper's pseudo-code:
      t_exec  contact-aware: a touch stops at contact, so its expected time is that of the
              predicted stop (``actions.t_exec_expected``): before evaluation, the aimed contact
              point with the run's mean contact probability; after, the belief's own predicted
              stops (the gain's simulated outcomes). A touch aimed where the part should be takes
              ~2.3 s where running its full length would take ~3.3 s.
      objective "rate" (default): a* is the candidate with the largest expected information
              per second of execution, E[r] / E[t_exec], so a short touch that tells nearly as
              much as a long one wins; "gain": the largest E[r], as in Algorithm 1.
      t_eval, t_prep  the median of the run's measured times (a warm-up outlier cannot inflate
              t_ent, and so t_alloc, for the rest of the run).
      stop    "value" (default): a candidate is evaluated only while further thinking is
              expected to raise the decision's rate, E[r*] / (thinking so far + E[t_exec(a*)]):
              new candidates' gains are modelled as normal with the mean and spread of the gains
              evaluated in this decision, looking ahead 1 to 32 evaluations
              (``value_of_evaluation``); the first ``min_evaluations`` are always made (within
              t_alloc). Thinking is then bought while it pays: little
              when computing is slow against moving, up to the budget when it is fast.
              "budget": Algorithm 1 as written, thinking until t_alloc says stop.
      screen  (default on) "generateCandidateAction" hands out the pool best first: the whole
              pool is ranked at once by ``gain.screen`` (Eq. 26's information estimated in the
              observation's space from the hypotheses alone, per expected second of each move's
              predicted stops), and only the best ``screen_top`` get the full evaluation
              (lines 11-19 as above, t_alloc still the cap, the round's timer started before
              the screen so its time counts as reasoning; the value stop is not used, the
              screen's order already says what is worth evaluating). The predicted stops also
              make every candidate's t_exec contact-aware before its full evaluation.

    Estimates, in seconds of the run's clock, learnt online from the run itself: they live in
    the run's ``ActReasonMemory`` (``start_run``), kept across the subtask's re-entries within
    the run, so a seed's run never depends on another run:
      t_rand  mean expected t_exec of every candidate sampled so far (a random action's time).
      t_ent   t_rand + t_prep + n_full * t_eval (full entropy minimization over n_full moves).

    Info logged per action: t_alloc (final) and t_alloc_0 (line 1), pi, candidates_evaluated,
    skipped, doublings, t_rand, t_ent, t_eval, t_exec (expected) and t_exec_full of a*, elapsed
    (last round and total), gain of a*, open_loop, fallback.
    """

    def __init__(
        self,
        gain: InformationGain,
        t_alloc: float | str = "eq27",
        candidates_max: int = 100,
        n_full: int = 50,
        t_eval_prior: float = 0.05,
        t_prep_prior: float = 0.05,
        max_doublings: int = 6,
        target: np.ndarray | None = None,
        radius: float = 0.005,
        at_least: float = 0.8,
        objective: str = "rate",
        stop: str = "value",
        min_evaluations: int = 3,
        refine: int = 0,
        refine_hypotheses: int = 100,
        screen: bool = True,
        screen_top: int = 5,
    ) -> None:
        if not (t_alloc == "eq27" or (isinstance(t_alloc, (int, float)) and t_alloc >= 0)):
            raise ValueError(f"t_alloc must be 'eq27' or seconds >= 0, got {t_alloc!r}")
        if objective not in ("rate", "gain"):
            raise ValueError(f"objective must be 'rate' or 'gain', got {objective!r}")
        if stop not in ("value", "budget"):
            raise ValueError(f"stop must be 'value' or 'budget', got {stop!r}")
        self.gain = gain
        self.t_alloc_setting = t_alloc
        self.candidates_max = int(candidates_max)
        self.n_full = int(n_full)
        self.t_eval_prior = float(t_eval_prior)
        self.t_prep_prior = float(t_prep_prior)
        self.max_doublings = int(max_doublings)
        self.target = None if target is None else np.asarray(target, dtype=float)
        self.radius = float(radius)
        self.at_least = float(at_least)
        self.objective = objective
        self.stop = stop
        self.min_evaluations = max(2, int(min_evaluations))
        self.refine = int(refine)
        self.refine_hypotheses = int(refine_hypotheses)
        self.screen = bool(screen)
        self.screen_top = max(1, int(screen_top))

    def start_run(self) -> "ActReasonMemory":
        return ActReasonMemory(self.t_eval_prior, self.t_prep_prior, self.n_full)

    def progress(self, belief: ParticleBelief) -> float:
        """Pi of Eq. 28 in [0, 1]."""
        if self.target is None:
            return 0.0
        return float(np.clip(belief.mass_within(self.target, self.radius) / self.at_least, 0.0, 1.0))

    def allocated(self, belief: ParticleBelief, memory: "ActReasonMemory") -> tuple[float, float]:
        """(t_alloc, Pi): the fixed budget, or Eq. 27 from the run's estimates."""
        if self.t_alloc_setting != "eq27":
            return float(self.t_alloc_setting), float("nan")
        pi = self.progress(belief)
        return memory.t_rand + pi * (memory.t_ent - memory.t_rand), pi

    def score(self, gain: float, t_exec: float) -> float:
        """What a* maximises: E[r] / E[t_exec] (nats/s) for "rate", E[r] for "gain"."""
        if self.objective == "gain":
            return gain
        return gain / max(t_exec, 1e-3)

    # ------------------------------------------------------------ Algorithm 1, in pieces
    def _pool(self, belief, actions, ctx, rng, mem) -> tuple[list, list[float]]:
        """A batch of candidates and their expected (contact-aware) execution times; every one
        counts toward t_rand."""
        pool = actions.candidates(belief, rng, self.candidates_max)
        execs = [actions.t_exec_expected(m, ctx.position, p_contact=mem.p_contact) for m in pool]
        mem.exec_sum += float(np.sum(execs))
        mem.exec_n += len(execs)
        return pool, execs

    def _round(self, pool, execs, t_alloc, decision, actions, ctx, mem, t_start: float | None = None) -> tuple:
        """Lines 9-19: evaluate candidates while they (and the current best) fit the budget.
        t_start : when the round's timer started (default: line 9, after lines 2-8); a screened
        round's starts before its screen, so the screening's time is reasoning within t_alloc.
        -> (best, its score, its gain, its expected t_exec, evaluated, skipped, round start)."""
        clock = ctx.clock
        best, s_best, r_best, t_best, evaluated = decision.open_loop(actions)  # lines 2-8
        skipped = 0
        t_start = clock.now() if t_start is None else t_start  # line 9
        shortest = np.minimum.accumulate(np.asarray(execs, dtype=float)[::-1])[::-1]  # min t_exec from i on
        for i, (move, t_exec) in enumerate(zip(pool, execs)):
            if decision.screened and len(decision.gains) >= self.screen_top:
                break  # the screening's best have had their full evaluation
            elapsed = clock.now() - t_start
            if not t_exec_fits(t_best, t_alloc, elapsed):  # line 11
                break
            t_eval = mem.t_eval + (mem.t_prep if decision.sample is None else 0.0)
            if not t_exec_fits(t_best + t_eval, t_alloc, elapsed):
                break  # evaluating anything now would make a* miss its deadline
            if not t_exec_fits(t_exec + t_eval, t_alloc, elapsed):  # line 14
                skipped += 1
                continue
            if (
                self.stop == "value"
                and not decision.screened
                and best is not None
                and len(decision.gains) >= self.min_evaluations
            ):
                # worth going on? judged for the shortest move left (the most a new one can be worth)
                thought = clock.now() - decision.t_begin
                clock.charge("call", 1.0)
                if value_of_evaluation(decision.gains, r_best, t_best, float(shortest[i]), thought, t_eval) <= 0.0:
                    decision.stopped = True
                    break
            r, t_exp = decision.evaluate(move, actions)  # line 15
            evaluated += 1
            sc = self.score(r, t_exp)
            if sc > s_best:  # lines 16-18
                best, s_best, r_best, t_best = move, sc, r, t_exp
        return best, s_best, r_best, t_best, evaluated, skipped, t_start

    def _refine(self, decision, actions, ctx, rng, t_alloc, best, r_best, t_best) -> tuple:
        """Re-score the ``refine`` best-scoring candidates of the decision on a fresh sample of
        ``refine_hypotheses`` hypotheses (``InformationGain.rehypothesize``) and take the best
        of them by the re-scored value: the screening's maximum is biased upward by its own
        sampling noise (the winner's curse), a fresh larger sample is not. The first re-scoring
        is always made, each further one only while a* still fits t_alloc after it (line 14's
        test, with the run's median re-scoring time); all charged to the clock.
        -> (a*, E[r*], its expected t_exec, re-scored)."""
        clock, mem = ctx.clock, decision.mem
        top, seen = [], set()
        for sc, move in sorted(decision.scored, key=lambda e: -e[0]):  # the best distinct moves
            key = (move.label, move.waypoints.tobytes())
            if key not in seen:
                seen.add(key)
                top.append((sc, move))
            if len(top) == self.refine:
                break
        sample = self.gain.rehypothesize(decision.sample, decision.belief, rng, self.refine_hypotheses)
        charge(clock, sample.work)
        out, done, s_best = None, 0, -np.inf
        for _, move in top:
            t_eval = (
                float(np.median(mem.refine_times))
                if mem.refine_times
                else mem.t_eval * self.refine_hypotheses / max(self.gain.hypotheses, 1)
            )
            if done and not t_exec_fits(t_best + t_eval, t_alloc, clock.now() - decision.t_begin):
                break
            t0 = clock.now()
            res = self.gain.gain(sample, move)
            charge(clock, res.work)
            mem.refine_times.append(clock.now() - t0)
            done += 1
            t_exp = actions.t_exec_expected(move, ctx.position, res.travelled, res.counts)
            sc = self.score(float(res.gain), t_exp)
            if sc > s_best:
                out, s_best = (move, float(res.gain), float(t_exp)), sc
        return (*out, done) if out is not None else (best, r_best, t_best, 0)

    def select(self, belief, actions, ctx, rng, memory: "ActReasonMemory | None" = None) -> Selection:
        if memory is None:
            raise ValueError("ActReasonSelector.select needs the memory from start_run()")
        clock, mem = ctx.clock, memory
        t_begin = clock.now()
        pool, execs = self._pool(belief, actions, ctx, rng, mem)
        if not pool:
            return Selection(None, 0)
        decision = _Decision(self, belief, ctx, rng, mem)
        t_round = None
        if self.screen:
            t_round = clock.now()
            pool, execs = decision.screen(pool, actions)
        t_alloc, pi = self.allocated(belief, mem)  # line 1
        info = {"t_alloc_0": t_alloc, "pi": pi, "t_rand": mem.t_rand, "t_ent": mem.t_ent}
        evaluated = skipped = doublings = 0
        fallback = False
        while True:
            best, _, r_best, t_best, n_eval, n_skip, t_start = self._round(
                pool, execs, t_alloc, decision, actions, ctx, mem, t_round
            )
            evaluated += n_eval
            skipped += n_skip
            if best is not None:
                break
            if doublings >= self.max_doublings:  # the cap: reasoning gives up
                best = actions.sample(belief, rng)
                t_best = None if best is None else actions.t_exec_expected(best, ctx.position, p_contact=mem.p_contact)
                fallback = True
                break
            t_alloc *= 2.0  # lines 21-23
            doublings += 1
            t_round = clock.now() if self.screen else None
            pool, execs = self._pool(belief, actions, ctx, rng, mem)
            if self.screen:
                pool, execs = decision.screen(pool, actions)
        refined = 0
        if self.refine > 0 and not fallback and len(decision.scored) > 1:
            best, r_best, t_best, refined = self._refine(decision, actions, ctx, rng, t_alloc, best, r_best, t_best)
        info.update(
            {
                "t_alloc": t_alloc,
                "candidates_evaluated": evaluated,
                "skipped": skipped,
                "doublings": doublings,
                "t_eval": mem.t_eval,
                "t_prep": mem.t_prep,
                "t_exec": None if t_best is None else float(t_best),
                "t_exec_full": None if best is None else float(actions.t_exec(best, ctx.position)),
                "elapsed": float(clock.now() - t_start),
                "elapsed_total": float(clock.now() - t_begin),
                "gain": float(r_best),
                "objective": self.objective,
                "stop": self.stop,
                "value_stop": decision.stopped,
                "refined": refined,
                "screened": decision.screened,
                "open_loop": bool(decision.a_ol is not None and best is decision.a_ol),
                "fallback": fallback,
            }
        )
        return Selection(best, evaluated, info)


class _Decision:
    """One act-reason decision's shared state: the gain sample (drawn at the first evaluation),
    the open-loop action, and the timing bookkeeping of every evaluation."""

    def __init__(self, selector: ActReasonSelector, belief, ctx, rng, mem: "ActReasonMemory") -> None:
        self.sel, self.belief, self.ctx, self.rng, self.mem = selector, belief, ctx, rng, mem
        self.t_begin = ctx.clock.now()
        self.gains: list[float] = []  # E[r] of every move evaluated in this decision
        self.scored: list[tuple[float, object]] = []  # (score, move) of every move evaluated
        self.stopped = False  # the value stop ended the thinking
        self.sample = None
        self.a_ol = None
        self._ol_done = False
        self.screened = 0  # moves screened in this decision (``screen``)

    def _prepare(self) -> None:
        """The decision's gain sample, drawn once (charged, its time learnt)."""
        if self.sample is None:
            clock = self.ctx.clock
            t = clock.now()
            self.sample = self.sel.gain.prepare(self.belief, self.rng)
            charge(clock, self.sample.work)  # the cost-model clock sees the work before it is read
            self.mem.prep_times.append(clock.now() - t)

    def screen(self, pool, actions) -> tuple[list, list[float]]:
        """Rank the pool by the cheap measurement-space information (``InformationGain.screen``)
        per expected second, best first -> (the pool in that order, each move's expected t_exec
        from the hypotheses' predicted stops)."""
        self._prepare()
        res = self.sel.gain.screen(self.sample, pool)
        charge(self.ctx.clock, res.work)
        execs = [
            actions.t_exec_expected(m, self.ctx.position, res.travelled[i], res.counts) for i, m in enumerate(pool)
        ]
        scores = [self.sel.score(float(r), t) for r, t in zip(res.mi, execs)]
        order = sorted(range(len(pool)), key=lambda i: -scores[i])
        self.screened += len(pool)
        return [pool[i] for i in order], [execs[i] for i in order]

    def evaluate(self, move, actions) -> tuple[float, float]:
        """-> (E[r] in nats, expected t_exec in s from the predicted stops) of ``move``."""
        clock, mem = self.ctx.clock, self.mem
        self._prepare()
        t = clock.now()
        res = self.sel.gain.gain(self.sample, move)
        charge(clock, res.work)
        mem.eval_times.append(clock.now() - t)
        mem.p_contact_sum += res.p_contact
        mem.p_contact_n += 1
        self.gains.append(float(res.gain))
        t_exp = actions.t_exec_expected(move, self.ctx.position, res.travelled, res.counts)
        self.scored.append((self.sel.score(float(res.gain), float(t_exp)), move))
        return float(res.gain), float(t_exp)

    def open_loop(self, actions) -> tuple:
        """Lines 2-8 -> (a*, its score, E[r*], its expected t_exec, evaluations made)."""
        if not self._ol_done:
            self.a_ol = actions.open_loop(self.belief, self.rng)
            self._ol_done = True
        if self.a_ol is None:
            return None, 0.0, 0.0, 0.0, 0
        r, t_exp = self.evaluate(self.a_ol, actions)
        return self.a_ol, self.sel.score(r, t_exp), r, t_exp, 1


@dataclass
class ActReasonMemory:
    """act-reason's online estimates for one run (seconds of the run's clock).

    t_eval_prior, t_prep_prior : used until the first measurement; n_full : for t_ent
    exec_sum / exec_n : expected t_exec of every candidate sampled; eval_times, prep_times :
    measured ``gain.gain`` / ``gain.prepare`` times (their medians are the estimates);
    p_contact_* : the predicted contact probability of every evaluated move (its mean, 0.8
    before any, makes the contact-aware t_exec of unevaluated candidates).
    """

    t_eval_prior: float
    t_prep_prior: float
    n_full: int
    exec_sum: float = 0.0
    exec_n: int = 0
    eval_times: list = field(default_factory=list)
    prep_times: list = field(default_factory=list)
    refine_times: list = field(default_factory=list)  # measured re-scoring times (``refine``)
    p_contact_sum: float = 0.0
    p_contact_n: int = 0

    @property
    def t_eval(self) -> float:
        return float(np.median(self.eval_times)) if self.eval_times else self.t_eval_prior

    @property
    def t_prep(self) -> float:
        return float(np.median(self.prep_times)) if self.prep_times else self.t_prep_prior

    @property
    def p_contact(self) -> float:
        return self.p_contact_sum / self.p_contact_n if self.p_contact_n else 0.8

    @property
    def t_rand(self) -> float:
        return self.exec_sum / self.exec_n if self.exec_n else 0.0

    @property
    def t_ent(self) -> float:
        return self.t_rand + self.t_prep + self.n_full * self.t_eval


#: how many more evaluations the value stop looks ahead to (a single one alone undervalues
#: thinking: one more draw rarely beats the best of several, a few more often do)
LOOKAHEAD = (1, 2, 4, 8, 16, 32)


def value_of_evaluation(
    gains: list[float],
    g_best: float,
    t_best: float,
    t_exec: float,
    thought: float,
    t_eval: float,
    lookahead: tuple[int, ...] = LOOKAHEAD,
) -> float:
    """Expected change of a decision's rate (nats/s) from evaluating more candidates.

    The decision's rate is E[r*] / (thought + t_exec(a*)): what the chosen move is expected to
    tell per second of the time it costs, thinking included. Evaluating n more candidates
    (expected execution ``t_exec`` s each) costs n ``t_eval`` s of thinking whatever they show;
    one becomes a* when its rate beats the current best's. Their gains are modelled as
    independent normals with the mean and spread of ``gains`` (this decision's evaluated
    gains, nats). -> max over n in ``lookahead`` of E[rate after n] - rate now: positive when
    some amount of further thinking is expected to pay for itself (a myopic n = 1 alone stops
    too early: the best of several new draws is worth more than n times one).
    """
    now = g_best / max(thought + t_best, 1e-9)
    g = np.asarray(gains, dtype=float)
    mu = float(g.mean())
    sd = float(g.std(ddof=1)) if g.size > 1 else 0.0
    sd = max(sd, 1e-3 * max(abs(mu), 1e-9))
    best = -np.inf
    for n in lookahead:
        cost = thought + n * t_eval
        keep = g_best / max(cost + t_best, 1e-9)  # a* kept, the evaluations paid for
        c = max(cost + t_exec, 1e-9)
        m, sc = mu / c, sd / c  # a new candidate's rate if chosen: normal
        hi = max(keep, m) + 8.0 * sc
        if hi <= keep:
            best = max(best, keep - now)
            continue
        x = np.linspace(keep, hi, 257)
        tail = 1.0 - ndtr((x - m) / sc) ** n  # P(the best of n new rates > x)
        after = keep + float(np.sum(0.5 * (tail[1:] + tail[:-1]) * np.diff(x)))  # E[max(keep, best new)]
        best = max(best, after - now)
    return float(best)


def charge(clock: Clock, work: dict) -> None:
    """Report counted work (kind -> units) to the clock as it is done: a cost-model clock
    advances by it, so the anytime loop sees its time pass (``Clock.charge``)."""
    for kind, units in work.items():
        clock.charge(kind, units)


def t_exec_fits(t_needed: float, t_alloc: float, elapsed: float) -> bool:
    """Algorithm 1's test (lines 11 and 14): t_needed < t_alloc - elapsed (seconds)."""
    return t_needed < t_alloc - elapsed
