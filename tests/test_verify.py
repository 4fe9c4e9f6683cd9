"""Verified localization (primitives/verification.py, selection ``confirm``, events
``confirmed`` / ``refuted``): the confirming touch is the most discriminating candidate (against
a looped reference), a right estimate is confirmed, a wrong mode on a part with two look-alike
faces is refuted and the run goes back to localizing, and bad settings are placed at their line."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import numpy as np
import pytest

from actsense.engine.build.events import RunState
from actsense.engine.build.loader import check_file, load_task
from actsense.engine.run.compose import make_run
from actsense.primitives.belief import ParticleBelief
from actsense.primitives.context import NullClock, RunContext
from actsense.primitives.verification import ConfirmMemory, ConfirmSelector, mode_belief, verdict

sys.path.insert(0, str(Path(__file__).resolve().parent))
from procedural_parts import TARGETS, write_parts  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TABLE2 = ROOT / "tasks" / "table2" / "v_block_verified.yaml"

# A T-slot block (0.25 x 0.1 x 0.07 m): its outer side face y = +0.05 and the channel wall
# y = -0.03 both face +y, 80 mm apart: the look-alike pair of docs/trust.md's seed 66.
LOOK_ALIKE_SHIFT = np.array([0.0, -0.08, 0.0])
TRUE_POSE = {"x": 0.5, "y": 0.0, "yaw": 0.05}

T_SLOT_TASK = """\
version: 1
name: t_slot_verify
object: {{mesh: {mesh}, target: {target}}}
scene: {{table_height: 0.0, workspace: {{x: [0.1, 0.9], y: [-0.4, 0.4], z: [0.0, 0.4]}}}}
probe: {{radius: 0.005, touch_speed: 0.05, transit_speed: 0.25, overhead: 0.5}}
tolerance: {{radius: 0.005, at_least: 0.8}}
limits: {{max_actions: 120, max_time: 900}}
spaces:
  C: {{x: [0.4, 0.6], y: [-0.15, 0.15], yaw: [-0.3, 0.3]}}
subtasks:
  S:
    space: C
    particles: 2000
    actions: {{face_touches: {{faces: 8, standoff: 0.03, overshoot: 0.04}}}}
    inference: {{particle_filter: {{sigma_p: 0.005, sigma_n: 0.1, alpha_length: 0.005}}}}
    selection: random
  V:
    space: C
    particles: 2000
    actions: {{face_touches: {{faces: 8, standoff: 0.03, overshoot: 0.04}}}}
    inference: {{particle_filter: {{sigma_p: 0.005, sigma_n: 0.1, alpha_length: 0.005}}}}
    selection: {{confirm: {{touches: 2}}}}
arcs:
  - {{from: S, to: V, when: {{mass_within: {{radius: 0.005, at_least: 0.8}}}}}}
  - {{from: V, to: localized, when: confirmed}}
  - {{from: V, to: S, when: refuted}}
start: V
backend:
  sim: {{point_noise: 0.001, normal_noise: 0.03, false_negative_rate: 0.1, grazing_angle: 75,
         true_pose: {{x: {x}, y: {y}, yaw: {yaw}}}}}
"""


@pytest.fixture(scope="module")
def t_slot_task(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("verify")
    mesh = write_parts(tmp)["t_slot_block"]
    path = tmp / "t_slot_verify.yaml"
    path.write_text(T_SLOT_TASK.format(mesh=mesh, target=TARGETS["t_slot_block"], **TRUE_POSE))
    return load_task(path)[0]


def _belief_at(space, centre: np.ndarray, n: int, spread: np.ndarray, rng) -> ParticleBelief:
    """n particles drawn about ``centre`` ((D,) m, rad) with ``spread`` ((D,) sd), equal weights."""
    parts = space.clip(centre[None, :] + rng.normal(size=(n, len(centre))) * spread[None, :])
    return ParticleBelief(space, parts, np.full(n, -np.log(n)))


# ------------------------------------------------------------------ the most discriminating touch


def _reference_fails(pred, out, bound_p: float, bound_n: float) -> bool:
    """The acceptance test written out for one outcome (frictionless filter)."""
    if bool(pred.contact[0]) != bool(out.contact[0]):
        return True
    if not pred.contact[0]:
        return False
    off = abs(float((out.point[0] - pred.point[0]) @ pred.normal[0]))
    dn = float(np.linalg.norm(out.normal[0] - pred.normal[0]))
    return off > bound_p or dn > bound_n


def _reference_scores(sel: ConfirmSelector, moves, poses, is_alt, caught=None) -> np.ndarray:
    """The power of the test among moves within the false-alarm bound (else -1 - the false alarm),
    one move and one hypothesis at a time (slow, plain); ``caught`` alternatives do not count in
    the power (the inside draws always count in the false alarm), unless no move within the bound
    could fail under one of those left: then all of them count again."""
    inside = ~is_alt
    alive = is_alt if caught is None else is_alt & ~caught
    rows = []
    for m in moves:
        pred = sel.gain.simulate_outcomes(m, poses[:1])
        bad = np.array(
            [
                _reference_fails(
                    pred, sel.gain.simulate_outcomes(m, poses[h : h + 1]), sel.bounds.point, sel.bounds.normal
                )
                for h in range(1, poses.shape[0])
            ]
        )
        rows.append((bad[alive].mean(), bad[is_alt].mean(), bad[inside].mean()))
    power, again, false = np.array(rows).T
    ok = false <= sel.false_alarm
    if sel.min_power > 0 and alive.sum() < is_alt.sum() and not (ok & (power > 0)).any():
        power = again  # no touch could fail under one of those left: all of them count again
    return np.where(ok, power, -1.0 - false)


@pytest.mark.parametrize("seed", [3, 11])
def test_confirming_touch_is_the_most_discriminating(seed):
    """On a small two-mode belief (80 % on the true pose, 20 % 30 mm off), the selector's scores
    equal the looped reference's to 1e-12 and it takes their best candidate."""
    task = load_task(TABLE2)[0]
    sub = task.subtasks["V"]
    sel = sub.selector
    space = sub.space
    rng = np.random.default_rng(seed)
    truth = np.array([0.5, 0.01, 0.1])
    main = _belief_at(space, truth, 160, np.array([0.001, 0.001, 0.005]), rng)
    wrong = _belief_at(space, truth + np.array([0.03, 0.0, 0.0]), 40, np.array([0.001, 0.001, 0.005]), rng)
    belief = ParticleBelief(space, np.concatenate([main.particles, wrong.particles]), np.full(200, -np.log(200)))

    draw = np.random.default_rng(100 + seed)
    moves = sub.actions.candidates(mode_belief(belief), draw, sel.n)
    poses, is_alt, n_tail, is_global = sel.hypotheses(belief, draw)
    assert not is_global.any()  # the global re-check's alternatives come in select, from the evidence
    assert n_tail > 0 and is_alt.sum() > n_tail  # tail draws and the shifted estimates
    fast, _ = sel.scores(moves, poses, is_alt)
    slow = _reference_scores(sel, moves, poses, is_alt)
    np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-12)
    assert slow.max() > slow.min()  # the candidates differ: the choice means something
    # after passed touches: the alternatives they ruled out leave the power, not the false alarm
    caught = is_alt & (np.arange(len(is_alt)) % 2 == 0)
    np.testing.assert_allclose(
        sel.scores(moves, poses, is_alt, caught)[0], _reference_scores(sel, moves, poses, is_alt, caught), atol=1e-12
    )

    ctx = RunContext(NullClock(), task.workspace.home_position(), [])
    chosen = sel.select(belief, sub.actions, ctx, np.random.default_rng(100 + seed), ConfirmMemory())
    best = moves[int(np.argmax(slow))]
    np.testing.assert_array_equal(chosen.action.waypoints, best.waypoints)
    assert chosen.info["power"] == pytest.approx(slow.max(), abs=1e-12)
    assert chosen.info["false_alarm"] <= sel.false_alarm
    pred = chosen.info["confirm"]
    assert pred["index"] == 1 and pred["of"] == 2


def test_mode_belief_keeps_one_of_two_antipodal_yaw_modes():
    """Two yaw modes nearly a half turn apart (0.4 and 0.4 - pi + 0.1 rad), 55 % and 45 %: their
    circular mean is more than 0.2 rad off both; the mode's estimate is the heavier mode's yaw
    (within 0.01 rad) and the belief's x and y (within 0.5 mm)."""
    from actsense.primitives.spaces import ConfigurationSpace

    space = ConfigurationSpace("C", ("x", "y", "yaw"), np.array([0.3, -0.2, -np.pi]), np.array([0.7, 0.2, np.pi]))
    rng = np.random.default_rng(5)
    n = 2000
    parts = np.column_stack([rng.normal(0.5, 1e-3, n), rng.normal(0.0, 1e-3, n), rng.normal(0.4, 0.01, n)])
    parts[: int(0.45 * n), 2] += 0.1 - np.pi
    belief = ParticleBelief(space, parts, np.full(n, -np.log(n)))
    assert abs(belief.estimate()[2] - 0.4) > 0.2
    est = mode_belief(belief).estimate()
    assert abs(est[2] - 0.4) < 0.01
    np.testing.assert_allclose(est[:2], [0.5, 0.0], atol=5e-4)


def test_verdict_bounds():
    """Within k sigma_p along the predicted normal passes, beyond fails; contact vs miss counts."""
    from actsense.primitives.actions import Observation

    pred = {
        "contact": True,
        "point": [0.5, 0.0, 0.02],
        "normal": [1.0, 0.0, 0.0],
        "direction": [-1.0, 0.0, 0.0],
        "point_bound": 0.01,
        "normal_bound": 0.2,
        "friction": 0.0,
        "model": "arc",
    }
    stop = np.array([0.5, 0.0, 0.02])

    def at(dx, dy=0.0, n=(1.0, 0.0, 0.0)):
        return Observation(True, stop, point=np.array([0.5 + dx, dy, 0.02]), normal=np.array(n))

    assert verdict(pred, at(0.009))[0]
    assert verdict(pred, at(0.0, dy=0.05))[0]  # sliding along the face tells nothing
    assert not verdict(pred, at(0.011))[0]
    assert not verdict(pred, at(0.0, n=(np.cos(0.3), np.sin(0.3), 0.0)))[0]  # 0.3 rad: chord 0.30 > 0.2
    assert not verdict(pred, Observation(False, stop))[0]
    assert not verdict(pred, at(float("nan")))[0]
    assert verdict({**pred, "contact": False, "point": None, "normal": None}, Observation(False, stop))[0]


def test_friction_any_passes_a_normal_tilted_farther_along_the_arc():
    """A probe with more friction than the filter assumes tilts the normal farther toward the
    reversed motion: ``friction: any`` passes it, the filter's own mu refutes it, and a normal off
    that arc (another face) fails either way; the reason names the normal."""
    from actsense.primitives.actions import Observation
    from actsense.primitives.inference import MeasurementModel
    from actsense.primitives.verification import Thresholds

    mm = MeasurementModel(sigma_p=0.0005, sigma_n=0.021, friction=0.3, normal_model="arc")
    base = {"contact": True, "point": [0.5, 0.0, 0.02], "normal": [1.0, 0.0, 0.0], "model": "arc"}
    # the probe moved in -x and along +y: the reversed motion leans toward -y, 45 deg off the normal
    d = np.array([-1.0, 1.0, 0.0]) / np.sqrt(2.0)
    stop = np.array([0.5, 0.0, 0.02])

    def prediction(friction: str) -> dict:
        t = Thresholds.of(mm, 2.0, friction)
        return {**base, "direction": list(d), "point_bound": t.point, "normal_bound": t.normal, "friction": t.friction}

    def tilted(angle: float, axis=(0.0, -1.0, 0.0)):
        n = np.cos(angle) * np.array([1.0, 0.0, 0.0]) + np.sin(angle) * np.asarray(axis)
        return Observation(True, stop, point=stop.copy(), normal=n)

    mu06 = tilted(np.arctan(0.6))  # 31 deg along the arc: mu 0.6 sliding
    assert verdict(prediction("any"), mu06)[0]
    ok, why = verdict(prediction("filter"), mu06)
    assert not ok and "normal" in why and "friction allows" in why
    assert verdict(prediction("filter"), tilted(np.arctan(0.3)))[0]  # within the filter's own mu
    for friction in ("any", "filter"):
        assert not verdict(prediction(friction), tilted(0.5, axis=(0.0, 1.0, 0.0)))[0]  # away from the motion
        assert not verdict(prediction(friction), tilted(np.radians(60)))[0]  # past the reversed motion
    # a filter without friction keeps its bound: "any" changes nothing there
    plain = MeasurementModel(sigma_p=0.001, sigma_n=0.03)
    assert Thresholds.of(plain, 2.0, "any") == Thresholds.of(plain, 2.0, "filter")


# ------------------------------------------------------------------ right and wrong estimates


def _run_from(task, centre: np.ndarray, seed: int):
    """A run of the T-slot task that starts in V with its belief put about ``centre``; it steps
    until it leaves V (at most 6 actions) -> the run (``run.records``: its action records)."""
    records = []
    run = make_run(task, seed, on_action=lambda r, rec: records.append(rec))
    run.records = records
    space = task.subtasks["V"].space
    run.belief = _belief_at(space, centre, 2000, np.array([0.0007, 0.0007, 0.003]), np.random.default_rng(seed))
    run.run_state = RunState(run.belief, task.target)
    run.start_belief = run.belief.copy()
    for _ in range(6):
        run.step()
        if run.state != "V":
            break
    return run


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_right_estimate_is_confirmed(t_slot_task, seed):
    """A belief within 1 mm of the true pose: two touches pass, localized (seeds 0-3, all)."""
    truth = np.array([TRUE_POSE["x"], TRUE_POSE["y"], TRUE_POSE["yaw"]])
    run = _run_from(t_slot_task, truth, seed)
    assert run.path == ["V", "localized"], run.path
    assert run.actions == 2
    assert run.result().target_error_m < 0.005


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_wrong_mode_is_refuted_and_the_run_goes_back(t_slot_task, seed):
    """A belief 80 mm across the block (the outer side face taken for the channel wall, which
    faces the same way) holds all its mass within 1 mm, so the stop rule would take it. A
    confirming touch fails before two pass (seeds 0-3, all: two at the first touch, two at the
    second), the run goes back to S, and the failed touch is evidence: it is in the run's evidence
    and went through the filter (the belief moved)."""
    truth = np.array([TRUE_POSE["x"], TRUE_POSE["y"], TRUE_POSE["yaw"]])
    wrong = truth + LOOK_ALIKE_SHIFT
    run = _run_from(t_slot_task, wrong, seed)
    assert run.path == ["V", "S"], run.path
    assert run.actions <= 2 and len(run.ctx.evidence) == run.actions
    confirm = run.records[-1].selection.info["confirm"]
    assert confirm["index"] == run.actions and confirm["contact"]
    start = run.start_belief
    assert not (np.array_equal(run.belief.particles, start.particles) and np.allclose(run.belief.log_w, start.log_w))


def test_the_whole_graph_finds_the_t_slot_block(t_slot_task):
    """From the wrong mode, the run goes back, localizes again, passes two confirming touches in a
    row and ends within tolerance (seed 0)."""
    truth = np.array([TRUE_POSE["x"], TRUE_POSE["y"], TRUE_POSE["yaw"]])
    run = make_run(t_slot_task, 0)
    run.belief = _belief_at(
        run.task.subtasks["V"].space,
        truth + LOOK_ALIKE_SHIFT,
        2000,
        np.array([7e-4, 7e-4, 3e-3]),
        np.random.default_rng(0),
    )
    run.run_state = RunState(run.belief, t_slot_task.target)
    res = run.run()
    assert res.path[:2] == ["V", "S"] and res.path[-2:] == ["V", "localized"], res.path
    assert res.target_error_m < 0.005


# ------------------------------------------------------------------ the global re-check and the power bound


def _prediction(sel: ConfirmSelector, point, normal, direction) -> dict:
    """A passed contact touch's logged prediction (the fields ``verdict`` and ``caught`` read)."""
    return {
        "contact": True,
        "point": np.asarray(point).tolist(),
        "normal": np.asarray(normal).tolist(),
        "direction": np.asarray(direction).tolist(),
        "point_bound": sel.bounds.point,
        "normal_bound": sel.bounds.normal,
        "friction": sel.bounds.friction,
        "model": sel.bounds.normal_model,
    }


def _outcome(sel: ConfirmSelector, move, pose: np.ndarray):
    """The noise-free observation of ``move`` under the (6,) pose, as the simulator reports it."""
    from actsense.primitives.actions import Observation

    c, stop, p, n, tr, _ = sel.gain.simulate_moves(move.waypoints[None], pose[None])
    hit = bool(c[0, 0])
    return Observation(hit, stop[0, 0], p[0, 0] if hit else None, n[0, 0] if hit else None, float(tr[0, 0]))


def test_global_recheck_finds_the_mode_the_belief_lost(t_slot_task):
    """A belief on the wrong mode (80 mm across the T-slot block, 2000 particles within 1 mm), six
    touches that both it and the truth explain (on the look-alike faces, observed under the truth),
    and a streak of passes that rules out every stand-in alternative (its shifted estimates, 0.1 m
    a step): the stand-ins cannot stand for the truth. The global re-check finds an alternative
    within 5 mm of the true target, and the confirming touch it chooses fails under the truth in
    each of seeds 0-3 (the run would be refuted). Without the re-check, at least one of those seeds
    chooses a touch the truth passes: the hole the re-check closes."""
    from actsense.primitives import recheck
    from actsense.primitives.context import Evidence
    from actsense.primitives.transforms import to_world_frame
    from actsense.primitives.verification import fails

    sub = t_slot_task.subtasks["V"]
    sel, space, target = sub.selector, sub.space, t_slot_task.target
    assert sel.recheck is not None and sel.min_power == 0.5  # the defaults of confirm
    truth = np.array([TRUE_POSE["x"], TRUE_POSE["y"], TRUE_POSE["yaw"]])
    true_pose = space.full_poses(truth[None])[0]
    true_target = to_world_frame(target[None], true_pose[None])[0, 0]
    without = []
    for seed in range(4):
        rng = np.random.default_rng(seed)
        belief = _belief_at(space, truth + LOOK_ALIKE_SHIFT, 2000, np.array([7e-4, 7e-4, 3e-3]), rng)
        est = mode_belief(belief).estimate()
        moves = sub.actions.candidates(mode_belief(belief), rng, 200)
        wps = np.stack([m.waypoints for m in moves])
        c, _, p, n, _, _ = sel.gain.simulate_moves(wps, space.full_poses(np.stack([est, truth])))
        d = np.diff(wps, axis=1)[:, -1]
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        agree = np.flatnonzero(c[:, 0] & ~fails(sel.bounds, c[:, 0], p[:, 0], n[:, 0], c[:, 1], p[:, 1], n[:, 1], d))
        assert len(agree) >= 6
        streak = [(moves[i], _prediction(sel, p[i, 0], n[i, 0], d[i])) for i in agree[:6]]
        evidence = [Evidence(moves[i], _outcome(sel, moves[i], true_pose)) for i in agree[:6]]
        for rc in (sel.recheck, None):
            s = ConfirmSelector(
                sel.gain, target, sel.radius, shift=0.1, touches=2, pf=sel.pf, recheck=rc, min_power=sel.min_power
            )
            poses, is_alt, _, _ = s.hypotheses(belief, np.random.default_rng(seed))
            assert s.caught(streak, poses)[0][is_alt].all()  # every stand-in ruled out
            ctx = RunContext(NullClock(), t_slot_task.workspace.home_position(), list(evidence))
            chosen = s.select(belief, sub.actions, ctx, np.random.default_rng(100 + seed), ConfirmMemory(list(streak)))
            passed, why = verdict(chosen.info["confirm"], _outcome(sel, chosen.action, true_pose))
            if rc is None:
                without.append(passed)
                continue
            assert chosen.info["global"] >= 1 and chosen.info["power"] >= s.min_power
            assert not passed, (seed, why)
            ref = space.from_full_poses(poses[:1])
            alts, ll, l_ref, _ = recheck.alternatives(
                s.pf, space, evidence, ref, target, s.radius, s.recheck, np.random.default_rng(seed)
            )
            found = to_world_frame(target[None], space.full_poses(alts))[:, 0]
            assert np.min(np.linalg.norm(found - true_target, axis=1)) < 0.005
            assert np.all(ll >= l_ref - s.recheck.margin)
    assert any(without), without


class _OneMove:
    """An action space offering one fixed move (duck-typed: candidates and t_exec)."""

    def __init__(self, actions, move) -> None:
        self.inner, self.move = actions, move

    def candidates(self, belief, rng, n):
        return [self.move]

    def t_exec(self, move, position=None):
        return self.inner.t_exec(move, position)


def test_a_touch_that_could_not_fail_does_not_count(t_slot_task):
    """The only candidate passes 0.17 m clear of every pose the belief or its alternatives hold:
    it is predicted to miss and misses, a pass that could not have failed. It does not count
    (``confirmed`` does not fire, the streak stays empty); after ``patience`` (2) such decisions
    the touch fails whatever it observes and ``refuted`` fires with the reason. With the power
    bound off and no re-check (the earlier verification) the same touch confirms."""
    from actsense.engine.build.builtins.events import build_confirmed, build_refuted
    from actsense.primitives.actions import GuardedMove
    from actsense.primitives.context import Evidence

    sub = t_slot_task.subtasks["V"]
    sel, space = sub.selector, sub.space
    truth = np.array([TRUE_POSE["x"], TRUE_POSE["y"], TRUE_POSE["yaw"]])
    belief = _belief_at(space, truth, 2000, np.array([7e-4, 7e-4, 3e-3]), np.random.default_rng(0))
    move = GuardedMove(np.array([[0.2, 0.37, 0.03], [0.3, 0.37, 0.03]]), np.array([0.05]))
    actions = _OneMove(sub.actions, move)
    confirmed, refuted = build_confirmed(None, None), build_refuted(None, None)
    miss = _outcome(sel, move, space.full_poses(truth[None])[0])
    assert not miss.contact

    def decide(s, ctx, memory, rng):
        chosen = s.select(belief, actions, ctx, rng, memory)
        ctx.evidence.append(Evidence(move, miss))
        state = RunState(belief, t_slot_task.target, last=miss, selection=chosen.info)
        return chosen, confirmed(state), refuted(state), state.verification()

    ctx = RunContext(NullClock(), t_slot_task.workspace.home_position(), [])
    memory, rng = ConfirmMemory(), np.random.default_rng(1)
    first, c1, r1, v1 = decide(sel, ctx, memory, rng)
    assert first.info["power"] == 0.0 and first.info["confirm"]["counts"] is False
    assert v1[0] and not c1 and not r1  # passed, as predicted, and not counted
    second, c2, r2, v2 = decide(sel, ctx, memory, rng)
    assert memory.streak == [] and second.info["confirm"]["index"] == 1
    assert not c2 and r2 and v2[1].startswith("no confirming touch could fail"), v2

    old = ConfirmSelector(sel.gain, t_slot_task.target, sel.radius, touches=1)
    ctx = RunContext(NullClock(), t_slot_task.workspace.home_position(), [])
    chosen, c, r, v = decide(old, ctx, ConfirmMemory(), np.random.default_rng(1))
    assert chosen.info["power"] == 0.0 and v[0] and c and not r


def test_contact_proposals_explain_their_contact():
    """Every proposal of the re-check puts a surface point of the part on the logged contact (its
    distance to the surface, in the proposal's frame, 0 to 1e-9 m) with the face normal along the
    measured one in the horizontal plane, on a space free in x, y, z and yaw."""
    from actsense.primitives.object_model import ObjectModel
    from actsense.primitives.recheck import contact_proposals
    from actsense.primitives.spaces import ConfigurationSpace
    from actsense.primitives.transforms import to_object_frame, vectors_to_object_frame

    model = ObjectModel.from_file(ROOT / "tasks" / "meshes" / "v_block.stl")
    space = ConfigurationSpace(
        "C", ("x", "y", "z", "yaw"), np.array([-1.0, -1.0, -1.0, -np.pi]), np.array([1.0, 1.0, 1.0, np.pi])
    )
    point, normal = np.array([[0.5, 0.1, 0.02]]), np.array([[np.cos(0.7), np.sin(0.7), 0.0]])
    props = contact_proposals(model, space, point, normal, 500, np.random.default_rng(4))
    poses = space.full_poses(props)
    local = to_object_frame(point, poses)[:, 0]
    near = model.geometry("exact").nearest(local)
    assert np.max(near.distance) < 1e-9
    n_local = vectors_to_object_frame(normal, poses)[:, 0]
    side = np.hypot(near.normal[:, 0], near.normal[:, 1]) > 0.3  # faces yaw can turn to the normal
    assert side.sum() > 100
    cos = np.einsum("ij,ij->i", n_local[side, :2], near.normal[side, :2]) / np.hypot(*near.normal[side, :2].T)
    assert np.min(cos) > 1.0 - 1e-9


# ------------------------------------------------------------------ diagnostics


def _lines(text: str, needle: str) -> tuple[int, int]:
    """1-based (line, column) of the first ``needle`` in ``text``."""
    for i, line in enumerate(text.splitlines(), 1):
        if needle in line:
            return i, line.index(needle) + 1
    raise AssertionError(needle)


def _table2_text() -> str:
    """The verified Table 2 task, its mesh named by absolute path (the copy lives elsewhere)."""
    return TABLE2.read_text().replace("../meshes/v_block.stl", str(ROOT / "tasks" / "meshes" / "v_block.stl"))


def test_bad_setting_name_is_placed_at_its_line(tmp_path):
    text = _table2_text().replace("{confirm: {touches: 2}}", "{confirm: {touchez: 2}}")
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    spec, diags = check_file(path)
    assert spec is None
    errors = [d for d in diags if d.severity == "error"]
    assert len(errors) == 1
    line, _ = _lines(text, "touchez")
    assert errors[0].line == line
    assert re.fullmatch(
        rf".*bad\.yaml:{line}:\d+: error: .*unknown key 'touchez' \(did you mean 'touches'\?\)", errors[0].format()
    ), errors[0].format()


def test_confirmed_from_a_subtask_that_makes_no_confirming_touch(tmp_path):
    text = _table2_text().replace(
        "{from: V, to: localized, when: confirmed}", "{from: S, to: localized, when: confirmed}"
    )
    path = tmp_path / "never.yaml"
    path.write_text(text)
    _, diags = check_file(path)
    errors = [d for d in diags if d.severity == "error"]
    assert len(errors) == 1, [d.format() for d in diags]
    line, col = _lines(text, "when: confirmed")
    assert errors[0].line == line
    assert "never fires" in errors[0].message and "random" in errors[0].message


def test_bad_k_value(tmp_path):
    text = _table2_text().replace("{confirm: {touches: 2}}", "{confirm: {touches: 2, k: -1}}")
    path = tmp_path / "k.yaml"
    path.write_text(text)
    _, diags = check_file(path)
    errors = [d for d in diags if d.severity == "error"]
    assert len(errors) == 1 and errors[0].line == _lines(text, "k: -1")[0]
