"""The decision's fused contact terms (one compiled pass per (particle, outcome) row) against
``InformationGain.contact_terms`` (kernel call by kernel call, the reference), bit for bit: the
golden runs' decisions depend on every bit of the gains."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from actsense.primitives.actions import FaceTouches, Probe, Workspace
from actsense.primitives.belief import ParticleBelief
from actsense.primitives.geometry import compiled
from actsense.primitives.inference import MeasurementModel, ParticleFilter
from actsense.primitives.information import InformationGain
from actsense.primitives.object_model import ObjectModel
from actsense.primitives.spaces import ConfigurationSpace
from actsense.primitives.transforms import object_frames, to_object_frame

MESHES = Path(__file__).resolve().parents[1] / "tasks" / "meshes"

pytestmark = pytest.mark.skipif(
    not compiled.enabled(), reason="compiled loops disabled (ACTSENSE_NUMBA=0) or numba not importable"
)


@pytest.fixture(scope="module")
def setup():
    model = ObjectModel.from_file(MESHES / "feature_part.stl")
    space = ConfigurationSpace("C", ("x", "y", "yaw"), np.array([0.45, -0.05, -0.5]), np.array([0.55, 0.05, 0.5]))
    probe = Probe()
    ws = Workspace(np.array([0.1, -0.4, probe.radius]), np.array([0.9, 0.4, 0.4]), 0.0)
    actions = FaceTouches(probe, ws, model, faces=8)
    prior = ParticleBelief.uniform(space, 4000, np.random.default_rng(0))
    return model, probe, actions, prior


@pytest.mark.parametrize("friction", [0.0, 0.3])
def test_fused_contact_terms_equal_the_separate_kernels(setup, friction, monkeypatch):
    model, probe, actions, prior = setup
    pf = ParticleFilter(model, probe.radius, MeasurementModel(friction=friction), geometry="grid")
    gain = InformationGain.from_filter(pf, hypotheses=60, particles=300)
    sample = gain.prepare(prior, np.random.default_rng(1))
    frames = object_frames(sample.poses)
    assert gain._fuses(frames)
    touched = 0
    for i in range(12):
        move = actions.sample(prior, np.random.default_rng(10 + i))
        out = gain.simulate_outcomes(move, sample.hyp_poses, sample.hyp_counts)
        c = np.flatnonzero(out.contact)
        if not c.size:
            continue
        touched += int(c.size)
        w = move.waypoints
        k = len(w) - 1
        local_w = to_object_frame(w, frames)
        full = gain.geometry.sweep(np.stack([local_w[:, :-1], local_w[:, 1:]], axis=2).reshape(-1, 2, 3), gain.radius)
        pen_full = full.penetration.reshape(len(frames), k)
        hit_full = full.hit.reshape(len(frames), k)
        cpen = np.concatenate([np.zeros((len(frames), 1)), np.cumsum(pen_full, axis=1)], axis=1)
        chit = np.concatenate([np.zeros((len(frames), 1), dtype=np.int64), np.cumsum(hit_full, axis=1)], axis=1)
        cum = np.concatenate([[0.0], np.cumsum(move.lengths)])
        m = np.clip(np.searchsorted(cum, out.travelled[c], side="right"), 1, k)
        dirs = w[m] - w[m - 1]
        dirs = dirs / np.maximum(np.linalg.norm(dirs, axis=1, keepdims=True), 1e-12)
        args = (frames, local_w, m, out.stop[c], out.point[c], out.normal[c], dirs, cpen, chit)
        fused = gain._fused_contact_terms(*args)
        separate = gain.contact_terms(*args)
        for a, b in zip(fused, separate):
            np.testing.assert_array_equal(a, b)
        with monkeypatch.context() as m:  # the fused pass split between 3 threads: the same bits
            m.setattr(compiled, "PARALLEL_ROWS", dict.fromkeys(compiled.PARALLEL_ROWS, 1))
            m.setattr(compiled, "max_threads", lambda: 3)
            for a, b in zip(gain._fused_contact_terms(*args), fused):
                np.testing.assert_array_equal(a, b)
        # and so the whole outcome likelihoods
        ll_fused, counts = gain.outcome_log_likelihoods(move, out, sample.poses)
        gain._fuses = lambda frames: False
        try:
            ll_separate, counts_separate = gain.outcome_log_likelihoods(move, out, sample.poses)
        finally:
            del gain._fuses
        np.testing.assert_array_equal(ll_fused, ll_separate)
        np.testing.assert_array_equal(counts, counts_separate)
    assert touched > 50  # the moves made contact outcomes to compare


def test_not_fused_where_it_does_not_apply(setup):
    model, probe, actions, prior = setup
    frames = object_frames(np.zeros((3, 6)) + [0.5, 0.0, 0.0, 0.1, 0.0, 0.2])  # a roll: not yaw-only
    grid = InformationGain.from_filter(ParticleFilter(model, probe.radius, geometry="grid"))
    exact = InformationGain.from_filter(ParticleFilter(model, probe.radius, geometry="exact"))
    cone = InformationGain.from_filter(
        ParticleFilter(model, probe.radius, MeasurementModel(friction=0.3, normal_model="cone"), geometry="grid")
    )
    yaw = object_frames(np.zeros((3, 6)))
    assert grid._fuses(yaw) and not grid._fuses(frames)
    assert not exact._fuses(yaw) and not cone._fuses(yaw)


def test_touch_kernels_add_no_version_after_warm_up(setup):
    model, probe, actions, prior = setup
    compiled.warm_up()
    loops = compiled._loops()
    names = ("_touch_rows", "_touch_finish")
    before = {k: len(getattr(loops, k).signatures) for k in names}
    assert all(v == 1 for v in before.values()), before
    for friction in (0.0, 0.3):
        pf = ParticleFilter(model, probe.radius, MeasurementModel(friction=friction), geometry="grid")
        gain = InformationGain.from_filter(pf, hypotheses=20, particles=50)
        sample = gain.prepare(prior, np.random.default_rng(2))
        for i in range(4):
            gain.gain(sample, actions.sample(prior, np.random.default_rng(i)))
    assert {k: len(getattr(loops, k).signatures) for k in names} == before
