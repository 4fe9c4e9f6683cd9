"""act-reason (Algorithm 1) on a FakeClock: fake evaluations advance the clock by tick()."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from actsense.engine.run.clock import FakeClock
from actsense.engine.build.loader import load_task
from actsense.primitives.actions import ActionSpace, GuardedMove, Probe, Workspace
from actsense.primitives.belief import ParticleBelief
from actsense.primitives.context import RunContext
from actsense.primitives.selection import ActReasonSelector, EntropyMinSelector
from actsense.primitives.spaces import ConfigurationSpace

from conftest import TASKS

SPACE = ConfigurationSpace("C", ("x", "y"), np.array([0.0, 0.0]), np.array([0.1, 0.1]))


def move(label: str) -> GuardedMove:
    return GuardedMove(np.array([[0.5, 0.0, 0.2], [0.5, 0.0, 0.1]]), np.array([0.1]), label=label)


class FakeSpace(ActionSpace):
    """Candidates with given execution times and gains, drawn at random from a table."""

    def __init__(self, table: dict[str, tuple[float, float]], open_loop: tuple[float, float] | None = None):
        super().__init__(Probe(), Workspace(np.zeros(3), np.ones(3)))
        self.table = dict(table)
        self.ol = None
        if open_loop is not None:
            self.table["OL"] = open_loop
            self.ol = move("OL")
        self.pools = 0

    def t_exec(self, m: GuardedMove, position=None) -> float:
        return self.table[m.label][0]

    def candidates(self, belief, rng, n):
        self.pools += 1
        names = [k for k in self.table if k != "OL"]
        return [move(names[int(i)]) for i in rng.integers(len(names), size=n)]

    def open_loop(self, belief, rng):
        return self.ol


class FakeGain:
    """prepare and gain tick the clock by t_prep and t_eval; the gain comes from the table."""

    def __init__(self, clock: FakeClock, space: FakeSpace, t_eval: float = 0.2, t_prep: float = 0.1):
        self.clock, self.space, self.t_eval, self.t_prep = clock, space, t_eval, t_prep
        self.evaluated: list[tuple[str, float, float]] = []  # (label, start, end) clock times

    def prepare(self, belief, rng):
        self.clock.tick(self.t_prep)
        return SimpleNamespace(h_prior=0.0, work={"call": 1.0})

    def gain(self, sample, m):
        t0 = self.clock.now()
        self.clock.tick(self.t_eval)
        self.evaluated.append((m.label, t0, self.clock.now()))
        return SimpleNamespace(
            gain=self.space.table[m.label][1], p_contact=1.0, work={"call": 1.0}, travelled=None, counts=None
        )


def belief(rng, n=50, concentrated=False):
    parts = np.full((n, 2), 0.05) if concentrated else SPACE.sample_uniform(n, rng)
    return ParticleBelief(SPACE, parts, np.zeros(n))


class Bound:
    """A selector with one run's context and memory: ``select(belief, space, clock, rng)``."""

    def __init__(self, sel):
        self.sel, self.memory, self.ctx = sel, sel.start_run(), None

    def select(self, b, space, clock, rng):
        if self.ctx is None or self.ctx.clock is not clock:  # a new clock is a new run
            self.ctx, self.memory = RunContext(clock), self.sel.start_run()
        return self.sel.select(b, space, self.ctx, rng, self.memory)


def make(table, t_alloc, open_loop=None, t_eval=0.2, t_prep=0.1, objective="gain", stop="budget", **kw):
    """Algorithm 1 as written (a* by gain, thinking until t_alloc) unless told otherwise."""
    kw["objective"] = objective
    kw["stop"] = stop
    kw.setdefault("screen", False)
    clock = FakeClock(100.0)
    space = FakeSpace(table, open_loop)
    gain = FakeGain(clock, space, t_eval, t_prep)
    sel = ActReasonSelector(gain, t_alloc=t_alloc, t_eval_prior=t_eval, t_prep_prior=t_prep, **kw)
    return clock, space, gain, Bound(sel)


def test_the_chosen_action_always_fits_t_alloc(rng):
    table = {
        f"a{i}": (float(t), float(g)) for i, (t, g) in enumerate(zip(rng.uniform(0.5, 6.0, 30), rng.uniform(0, 3, 30)))
    }
    for t_alloc in (1.5, 3.0, 4.0, 7.0):
        clock, space, gain, sel = make(table, t_alloc, candidates_max=40)
        for _ in range(10):
            t0 = clock.now()
            s = sel.select(belief(rng), space, clock, rng)
            t_exec = space.t_exec(s.action)
            assert not s.info["fallback"]
            # reasoning plus the chosen move's execution fits the final allocation
            assert (clock.now() - t0) + t_exec <= s.info["t_alloc"] + 1e-9
            # every evaluation started only when the candidate plus its evaluation fitted
            t_start = clock.now() - s.info["elapsed"]
            mine = [e for e in gain.evaluated if e[1] >= t_start - 1e-12]
            for label, start, end in mine:
                assert (end - t_start) + space.table[label][0] < s.info["t_alloc"] + 1e-9
            assert s.candidates_evaluated == len(mine)
            gain.evaluated.clear()
            # the chosen move is the best evaluated one
            if mine:
                assert space.table[s.action.label][1] == max(space.table[lab][1] for lab, _, _ in mine)


def test_doubling_happens_exactly_on_stay_still(rng):
    # every move takes 3 s: t_alloc 1 -> 2 -> 4, where 3 + 0.1 + 0.2 fits
    clock, space, gain, sel = make({"a": (3.0, 1.0), "b": (3.0, 2.0)}, 1.0, candidates_max=5)
    s = sel.select(belief(rng), space, clock, rng)
    assert s.info["doublings"] == 2 and s.info["t_alloc"] == 4.0
    assert space.pools == 3  # one pool per round: rounds 1 and 2 ended in "stay still"
    assert s.action is not None and not s.info["fallback"]
    # something fits from the start: no doubling
    clock, space, gain, sel = make({"a": (0.5, 1.0), "b": (3.0, 2.0)}, 1.0, candidates_max=5)
    s = sel.select(belief(rng), space, clock, rng)
    assert s.info["doublings"] == 0 and s.info["t_alloc"] == 1.0 and s.action.label == "a"
    # candidates fit but none beats staying still (gain 0): doubling until the cap, then a random move
    clock, space, gain, sel = make({"a": (0.5, 0.0), "b": (0.6, 0.0)}, 2.0, candidates_max=4, max_doublings=3)
    s = sel.select(belief(rng), space, clock, rng)
    assert s.info["doublings"] == 3 and s.info["fallback"] and s.action is not None
    assert space.pools == 4 + 1  # four rounds, plus the fallback's draw
    assert s.candidates_evaluated > 0


def test_open_loop_action_is_kept_when_nothing_beats_it(rng):
    table = {"a": (1.0, 0.5), "b": (1.5, 0.8)}
    clock, space, gain, sel = make(table, 5.0, open_loop=(2.0, 1.0), candidates_max=10)
    s = sel.select(belief(rng), space, clock, rng)
    assert s.action.label == "OL" and s.info["open_loop"] and s.info["doublings"] == 0
    assert s.candidates_evaluated > 1  # the open-loop action and some candidates were scored
    # a better candidate replaces it
    table["c"] = (1.0, 3.0)
    clock, space, gain, sel = make(table, 5.0, open_loop=(2.0, 1.0), candidates_max=30)
    s = sel.select(belief(rng), space, clock, rng)
    assert s.action.label == "c" and not s.info["open_loop"]
    # an open-loop action too long for the budget is executed without reasoning (never doubled)
    clock, space, gain, sel = make(table, 1.0, open_loop=(2.0, 1.0), candidates_max=10)
    s = sel.select(belief(rng), space, clock, rng)
    assert s.action.label == "OL" and s.info["doublings"] == 0


def test_zero_budget_still_ends(rng):
    clock, space, gain, sel = make({"a": (1.0, 1.0)}, 0.0, candidates_max=10, max_doublings=5)
    t0 = clock.now()
    s = sel.select(belief(rng), space, clock, rng)
    assert s.action is not None and s.info["fallback"] and s.info["doublings"] == 5
    assert s.candidates_evaluated == 0 and clock.now() == t0  # no time was spent reasoning


def test_eq27_allocation_from_online_estimates(rng):
    table = {"a": (2.0, 1.0), "b": (4.0, 2.0)}
    target = np.zeros(3)
    # uncertain belief: Pi ~ 0 -> t_alloc = t_rand (mean t_exec of the sampled candidates)
    clock, space, gain, sel = make(table, "eq27", candidates_max=20, n_full=10, target=target)
    s = sel.select(belief(rng), space, clock, rng)
    assert s.info["pi"] < 0.2
    assert s.info["t_rand"] == pytest.approx(np.mean([space.t_exec(m) for m in [move(k) for k in table]]), abs=1.0)
    assert s.info["t_alloc_0"] == pytest.approx(s.info["t_rand"] + s.info["pi"] * (s.info["t_ent"] - s.info["t_rand"]))
    # localized belief: Pi = 1 -> t_alloc = t_ent = t_rand + t_prep + n_full t_eval, measured
    s = sel.select(belief(rng, concentrated=True), space, clock, rng)
    assert s.info["pi"] == 1.0
    assert s.info["t_eval"] == pytest.approx(0.2) and s.info["t_prep"] == pytest.approx(0.1)
    assert s.info["t_alloc_0"] == pytest.approx(s.info["t_rand"] + 0.1 + 10 * 0.2)
    # a new clock is a new run: estimates start over (priors again)
    s2 = sel.select(belief(rng, concentrated=True), space, FakeClock(), rng)
    assert s2.info["t_ent"] == pytest.approx(s2.info["t_rand"] + 0.1 + 10 * 0.2)
    assert (
        sel.memory.exec_n == 20 * (s2.info["doublings"] + 1) and len(sel.memory.eval_times) == s2.candidates_evaluated
    )


def test_entropy_min_takes_the_best_of_the_full_set(rng):
    clock = FakeClock()
    space = FakeSpace({"a": (1.0, 0.5), "b": (5.0, 2.0), "c": (2.0, 1.0)})
    sel = EntropyMinSelector(FakeGain(clock, space), candidates=20)
    s = sel.select(belief(rng), space, RunContext(clock), rng)
    assert s.action.label == "b" and s.candidates_evaluated == 20
    assert clock.now() == pytest.approx(0.1 + 20 * 0.2)


def test_table3_tasks_build_their_selectors():
    kinds = {}
    for name in ("random", "entropy", "act_reason"):
        task, _ = load_task(TASKS / "table3" / f"v_block_{name}.yaml")
        kinds[name] = type(task.subtasks["S"].selector).__name__
    assert kinds == {"random": "RandomSelector", "entropy": "EntropyMinSelector", "act_reason": "ActReasonSelector"}
    sub = load_task(TASKS / "table3" / "v_block_act_reason.yaml")[0].subtasks["S"]
    sel = sub.selector
    assert sel.t_alloc_setting == "eq27" and sel.at_least == 0.8 and sel.radius == 0.005
    # the gain scores moves with the filter's own measurement model and kernel
    assert sel.gain.measurement is sub.inference.measurement and sel.gain.kind == sub.inference.geometry


# ---------------------------------------------------------------- beyond Algorithm 1


def test_value_of_evaluation_pays_for_cheap_thinking_only():
    from actsense.primitives.selection import value_of_evaluation

    gains = [0.2, 0.5, 0.3, 0.9, 0.4]
    # cheap evaluations against a 2.3 s move: worth going on; dear ones: not
    assert value_of_evaluation(gains, 0.9, 2.3, 2.3, 0.05, 0.001) > 0
    assert value_of_evaluation(gains, 0.9, 2.3, 2.3, 0.05, 1.0) < 0
    values = [value_of_evaluation(gains, 0.9, 2.3, 2.3, 0.05, t) for t in (0.001, 0.01, 0.1, 1.0)]
    assert values == sorted(values, reverse=True)  # dearer thinking is worth less
    # a best far above every other gain leaves nothing to find
    assert value_of_evaluation(gains, 5.0, 2.3, 2.3, 0.05, 0.01) < 0
    # looking ahead values several more draws above the myopic one
    one = value_of_evaluation(gains, 0.9, 2.3, 2.3, 0.05, 0.004, lookahead=(1,))
    assert value_of_evaluation(gains, 0.9, 2.3, 2.3, 0.05, 0.004) >= one


def test_the_value_stop_thinks_less_when_evaluations_are_dear(rng):
    table = {f"a{i}": (2.0 + 0.01 * i, float(g)) for i, g in enumerate(rng.uniform(0, 1, 40))}
    counts = {}
    for t_eval in (0.001, 0.05, 0.5):
        clock, space, gain, sel = make(table, 1000.0, t_eval=t_eval, t_prep=0.0, stop="value", candidates_max=40)
        s = sel.select(belief(rng), space, clock, rng)
        counts[t_eval] = s.candidates_evaluated
        assert s.action is not None and s.candidates_evaluated >= 3  # min_evaluations
        # a* is the best of what was evaluated
        evaluated = [lab for lab, _, _ in gain.evaluated]
        assert space.table[s.action.label][1] == max(space.table[lab][1] for lab in evaluated)
    assert counts[0.001] > counts[0.05] >= counts[0.5] == 3
    # the budget stop, with the same budget, evaluates the whole pool
    clock, space, gain, sel = make(table, 1000.0, t_eval=0.05, t_prep=0.0, stop="budget", candidates_max=40)
    assert sel.select(belief(rng), space, clock, rng).candidates_evaluated == 40


class NoisyGain(FakeGain):
    """Screening gains are the table's plus large noise; a re-hypothesized sample gives the
    table's gain exactly: re-scoring must pick the truly best of the screened top."""

    def __init__(self, *a, noise=None, **kw):
        super().__init__(*a, **kw)
        self.noise = noise or {}

    def prepare(self, belief, rng):
        self.clock.tick(self.t_prep)
        return SimpleNamespace(h_prior=0.0, work={"call": 1.0}, fresh=False)

    def rehypothesize(self, sample, belief, rng, m):
        return SimpleNamespace(h_prior=0.0, work={"call": 1.0}, fresh=True)

    def gain(self, sample, m):
        res = super().gain(sample, m)
        if not sample.fresh:
            res.gain += self.noise.get(m.label, 0.0)
        return res

    hypotheses = 30


def test_refine_rescores_the_screened_best_on_a_fresh_sample(rng):
    table = {"lucky": (2.0, 0.2), "good": (2.0, 1.0), "fair": (2.0, 0.8), "poor": (2.0, 0.1)}
    noise = {"lucky": 2.0}  # the screening overrates "lucky"
    for refine, expected in ((0, "lucky"), (2, "good")):
        clock = FakeClock(100.0)
        space = FakeSpace(table)
        gain = NoisyGain(clock, space, 0.01, 0.0, noise=noise)
        sel = Bound(
            ActReasonSelector(
                gain, t_alloc=1000.0, objective="gain", stop="budget", refine=refine, candidates_max=30, screen=False
            )
        )
        s = sel.select(belief(rng), space, clock, rng)
        assert s.action.label == expected
        assert s.info["refined"] == refine
