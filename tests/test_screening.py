"""act-reason's screening: the measurement-space information estimate of many moves at once
(``InformationGain.screen``) and the selector that gives only the best-screened the full Eq. 26."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.stats import spearmanr

from actsense.engine.run.clock import FakeClock
from actsense.primitives.actions import GuardedMove
from actsense.primitives.belief import ParticleBelief
from actsense.primitives.information import InformationGain
from actsense.primitives.screening import pairwise_information
from actsense.primitives.selection import ActReasonSelector

from test_act_reason import Bound, FakeGain, FakeSpace, belief
from test_information import RADIUS, setup, small_belief  # noqa: F401  (setup is a fixture)


def test_pairwise_information_is_zero_for_identical_and_the_weights_entropy_for_distinct():
    w = np.array([0.5, 0.25, 0.25])
    same = np.zeros((1, 3, 3))
    apart = np.full((1, 3, 3), 1e6)
    apart[0][np.diag_indices(3)] = 0.0
    assert pairwise_information(same, w)[0] == pytest.approx(0.0, abs=1e-12)
    assert pairwise_information(apart, w)[0] == pytest.approx(-(w * np.log(w)).sum(), rel=1e-9)
    # two groups of equal weight that cannot be told apart within, fully apart across: log 2
    groups = np.full((1, 4, 4), 1e6)
    groups[0, :2, :2] = groups[0, 2:, 2:] = 0.0
    assert pairwise_information(groups, np.full(4, 0.25))[0] == pytest.approx(math.log(2.0), rel=1e-9)


def _exact_sample(setup, rng, hypotheses: int, particles: int, n: int):  # noqa: F811
    """(gain on the exact kernel, a broad belief of n particles, the decision's sample, actions)."""
    model, space, actions, mm = setup
    ig = InformationGain(model, "exact", mm, RADIUS, hypotheses=hypotheses, particles=particles)
    b = small_belief(space, rng, n=n)
    return ig, b, ig.prepare(b, rng), actions


def test_screen_predicts_the_stops_the_full_gain_predicts(setup, rng):  # noqa: F811
    ig, b, sample, actions = _exact_sample(setup, rng, 25, 40, 400)
    moves = actions.candidates(b, rng, 12)
    res = ig.screen(sample, moves)
    assert res.mi.shape == (12,) and res.travelled.shape == (12, len(sample.hyp_counts))
    for i, m in enumerate(moves):
        out = ig.simulate_outcomes(m, sample.hyp_poses, sample.hyp_counts)
        assert res.travelled[i] == pytest.approx(out.travelled, abs=1e-9)
        assert res.p_contact[i] == pytest.approx(out.counts[out.contact].sum() / out.counts.sum())
    assert np.isfinite(res.mi).all() and (res.mi >= -1e-12).all()
    assert res.work["call"] == 1.0 and res.work["pair_rows"] == 12 * len(sample.hyp_counts) ** 2


def test_screen_gives_nothing_to_a_move_that_touches_no_hypothesis(setup, rng):  # noqa: F811
    model, space, actions, mm = setup
    ig = InformationGain(model, "exact", mm, RADIUS, hypotheses=30, particles=50)
    sample = ig.prepare(small_belief(space, rng, n=300), rng)
    far = GuardedMove(np.array([[0.15, 0.35, 0.3], [0.15, 0.35, 0.05], [0.2, 0.35, 0.05]]), np.array([0.25, 0.05]))
    res = ig.screen(sample, [far])
    assert res.p_contact[0] == 0.0 and res.mi[0] == pytest.approx(0.0, abs=1e-12)


def test_screen_ranks_moves_as_the_full_gain_does(setup):  # noqa: F811
    """Over beliefs of several widths, the screen's order agrees with Eq. 26's (Spearman), and its
    best five hold a move within 10 % of the best full gain far more often than five at random."""
    model, space, actions, mm = setup
    ig = InformationGain(model, "grid", mm, RADIUS, hypotheses=30, particles=300)
    rng = np.random.default_rng(7)
    rhos, top5, rand5 = [], [], []
    for width in (1.0, 0.3, 0.1):
        for _ in range(3):
            centre = space.sample_uniform(1, rng)[0]
            parts = centre + width * (space.sample_uniform(3000, rng) - centre)
            b = ParticleBelief(space, parts, np.zeros(len(parts)))
            sample = ig.prepare(b, rng)
            moves = actions.candidates(b, rng, 40)
            full = np.array([ig.gain(sample, m).gain for m in moves])
            mi = ig.screen(sample, moves).mi
            rhos.append(spearmanr(full, mi)[0])
            best = full.max()
            top5.append(full[np.argsort(-mi)[:5]].max() >= 0.9 * best)
            rand5.append(np.mean([full[rng.choice(40, 5, replace=False)].max() >= 0.9 * best for _ in range(200)]))
    assert np.median(rhos) > 0.4
    assert np.mean(top5) > np.mean(rand5) + 0.2


class ScreeningGain(FakeGain):
    """FakeGain with a screen whose estimate is the table's gain plus a known error."""

    def __init__(self, clock, space, t_eval=0.2, t_prep=0.1, t_screen=0.05, error=None):
        super().__init__(clock, space, t_eval, t_prep)
        self.t_screen, self.error, self.screened = t_screen, error or {}, 0

    def screen(self, sample, moves):
        self.clock.tick(self.t_screen)
        self.screened += len(moves)
        mi = np.array([self.space.table[m.label][1] + self.error.get(m.label, 0.0) for m in moves])
        return SimpleNamespace(mi=mi, travelled=[None] * len(moves), counts=None, work={"call": 1.0})


def _screening(table, top, error=None, t_alloc=100.0):
    clock = FakeClock(100.0)
    space = FakeSpace(table)
    gain = ScreeningGain(clock, space, error=error)
    sel = ActReasonSelector(gain, t_alloc=t_alloc, objective="gain", screen=True, screen_top=top, candidates_max=20)
    return clock, space, gain, Bound(sel)


def test_screening_gives_the_full_evaluation_to_the_best_screened_only(rng):
    table = {f"a{i}": (1.0, float(g)) for i, g in enumerate(np.linspace(0.1, 2.0, 12))}
    # the screen overrates a3 and underrates the best (a11) a little: a11 is still in its top 3
    clock, space, gain, sel = _screening(table, top=3, error={"a3": 5.0, "a11": -0.3})
    for _ in range(5):
        gain.evaluated.clear()
        s = sel.select(belief(rng), space, clock, rng)
        labels = [e[0] for e in gain.evaluated]
        assert s.candidates_evaluated == len(labels) <= 3
        assert s.info["screened"] == 20
        pool_best = sorted({lab for lab in labels}, key=lambda lab: -space.table[lab][1])
        # the full evaluation, not the screen, picks: a3's inflated screen score does not win
        assert s.action.label == pool_best[0]
        if "a11" in labels:
            assert s.action.label == "a11"


def test_screening_respects_t_alloc(rng):
    table = {"short": (1.0, 0.5), "long": (9.0, 3.0)}
    clock, space, gain, sel = _screening(table, top=5, t_alloc=3.0)
    for _ in range(5):
        t0 = clock.now()
        s = sel.select(belief(rng), space, clock, rng)
        assert s.action.label == "short"
        assert (clock.now() - t0) + space.t_exec(s.action) <= s.info["t_alloc"] + 1e-9


def test_screen_of_moves_of_different_lengths_equals_each_alone(setup, rng):  # noqa: F811
    """Moves are batched by their number of waypoints; the answer does not depend on the batch."""
    ig, b, sample, actions = _exact_sample(setup, rng, 20, 30, 300)
    touches = actions.candidates(b, rng, 3)
    straight = GuardedMove(touches[0].waypoints[[0, 2]], np.array([0.05]), label="straight")
    moves = [touches[0], straight, touches[1], touches[2]]
    together = ig.screen(sample, moves)
    for i, m in enumerate(moves):
        alone = ig.screen(sample, [m])
        assert together.mi[i] == pytest.approx(alone.mi[0], rel=1e-12, abs=1e-12)
        assert together.travelled[i] == pytest.approx(alone.travelled[0], abs=1e-12)


def looped_information(ig: InformationGain, sample, move: GuardedMove) -> float:
    """The screen's estimate for one move with loops: ``simulate_outcomes`` (itself checked
    against the simulator's looped outcome), then every pair of hypotheses one by one."""
    mm = ig.measurement
    out = ig.simulate_outcomes(move, sample.hyp_poses, sample.hyp_counts)
    w = out.counts / out.counts.sum()
    total = 0.0
    for i in range(len(w)):
        inner = 0.0
        for j in range(len(w)):
            if out.contact[i] and out.contact[j]:
                to_j = abs(float((out.point[i] - out.point[j]) @ out.normal[j]))
                to_i = abs(float((out.point[j] - out.point[i]) @ out.normal[i]))
                d_p = 0.5 * (to_i + to_j)
                d_n = float(np.linalg.norm(out.normal[i] - out.normal[j]))
                d = ((d_p / mm.sigma_p) ** 2 + (d_n / mm.sigma_n) ** 2) / 2.0
            elif out.contact[i] != out.contact[j]:
                d = -math.log(mm.alpha_min)
            else:
                d = 0.0
            inner += w[j] * math.exp(-d)
        total -= w[i] * math.log(inner)
    return total


def test_screen_equals_the_looped_reference(setup, rng):  # noqa: F811
    ig, b, sample, actions = _exact_sample(setup, rng, 30, 20, 500)
    moves = actions.candidates(b, rng, 10)
    res = ig.screen(sample, moves)
    ref = np.array([looped_information(ig, sample, m) for m in moves])
    assert res.mi == pytest.approx(ref, rel=1e-9, abs=1e-12)
    assert (ref > 0).any()


def test_screening_time_counts_within_t_alloc(rng):
    """The screen is reasoning: a move that fits t_alloc only if the screen were free is skipped."""
    table = {"long": (2.0, 3.0), "short": (0.5, 0.5)}
    clock = FakeClock(100.0)
    space = FakeSpace(table)
    gain = ScreeningGain(clock, space, t_eval=0.2, t_prep=0.1, t_screen=1.0)
    sel = Bound(ActReasonSelector(gain, t_alloc=3.0, objective="gain", screen=True, candidates_max=10))
    for _ in range(3):
        t0 = clock.now()
        s = sel.select(belief(rng), space, clock, rng)
        # without counting the 1 s screen, "long" (2 s + 0.3 s of evaluation) would fit in 3 s
        assert s.action.label == "short" and s.info["doublings"] == 0
        assert (clock.now() - t0) + space.t_exec(s.action) <= 3.0 + 1e-9
