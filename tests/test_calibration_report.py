"""Calibration in `actsense bench`: summarize's fields and column (pure functions), the Wilson
interval, and the regularised resampling that keeps the stop rule honest."""

from __future__ import annotations

import numpy as np
import pytest

from actsense.engine.experiments.summary import format_table, summarize
from actsense.engine.experiments.stats import wilson as wilson_interval
from actsense.primitives.belief import ParticleBelief
from actsense.primitives.inference import ParticleFilter
from actsense.primitives.spaces import ConfigurationSpace


def _run(seed, localized, err):
    return {
        "seed": seed,
        "localized": localized,
        "target_error_m": err,
        "actions": 5,
        "contacts": 4,
        "time": {"total_s": 30.0, "execution_s": 25.0, "compute_s": 5.0},
        "second_contact_s": 10.0,
        "compute_per_action_s": [0.1],
        "recoveries": 0,
    }


def test_wilson_interval_matches_the_textbook_values():
    lo, hi = wilson_interval(8, 10)
    assert (lo, hi) == pytest.approx((0.4902, 0.9433), abs=1e-4)
    assert wilson_interval(20, 20)[1] == 1.0 and wilson_interval(20, 20)[0] == pytest.approx(0.8389, abs=1e-4)


def test_summarize_reports_calibration_and_runs_beyond_twice_the_tolerance():
    errs = [0.001, 0.002, 0.004, 0.0049, 0.006, 0.011, None]
    runs = [_run(i, e is not None, e) for i, e in enumerate(errs)] + [_run(9, False, 0.03)]
    s = summarize({"task": "t", "file": "f", "runs": runs, "tolerance": {"radius": 0.005, "at_least": 0.8}})
    assert s["calibration"] == pytest.approx(4 / 6)
    assert s["calibration_ci95"] == pytest.approx(list(wilson_interval(4, 6)))
    assert s["beyond_2x_tolerance"] == 1 and s["at_least"] == 0.8
    table = format_table([s])
    assert "0.67 (" in table and "/ 0.8" in table.splitlines()[2]
    s = summarize({"task": "t", "file": "f", "runs": runs})  # no tolerance known: no calibration
    assert s["calibration"] is None and "-" in format_table([s])


def test_resampling_spreads_copies_over_the_posteriors_own_scale(v_block, rng):
    space = ConfigurationSpace("C", ("x", "y", "yaw"), np.array([0.3, -0.2, -np.pi]), np.array([0.7, 0.2, np.pi]))
    pf = ParticleFilter(v_block, 0.005)
    n = 20000
    # a posterior of two half-turn modes, each 2 mm / 0.02 rad wide, held by 50 distinct particles
    base = np.column_stack([rng.normal(0.5, 0.002, 50), rng.normal(0.0, 0.002, 50), rng.normal(0.0, 0.02, 50)])
    base[25:, 2] += np.pi
    parts = base[rng.integers(50, size=n)]
    b = ParticleBelief(space, space.clip(parts), np.zeros(n))
    sig = pf.jitter_sigma(b, b.particles)
    h = pf.regularization * (4.0 / (n * 5.0)) ** (1.0 / 7.0)  # the kernel's scale x h_opt
    assert 0 < pf.regularization <= 1
    # the yaw spread is measured modulo the half turn: the two modes are not spread
    assert sig[2] == pytest.approx(h * np.std(np.mod(b.particles[:, 2] + 0.5, np.pi) - 0.5), rel=0.05)
    assert sig[:2] == pytest.approx(h * b.particles[:, :2].std(axis=0), rel=0.05)
    out = pf.resample(b, rng)
    assert len(np.unique(out.particles[:, 0])) == n  # no two copies left identical
    assert out.particles[:, 0].std() == pytest.approx(b.particles[:, 0].std() * np.sqrt(1 + h * h), rel=0.05)


def test_bench_rows_carry_the_stop_rule_so_the_dask_bench_reports_calibration():
    from actsense.engine.experiments.summary import summarize
    from actsense.engine.experiments.results import group

    def row(seed, err):
        return {
            "task": "t",
            "file": "t.yaml",
            "settings": "{}",
            "seed": seed,
            "tolerance_m": 0.005,
            "at_least": 0.8,
            "localized": True,
            "target_error_m": err,
            "actions": 3,
            "contacts": 2,
            "total_s": 1.0,
            "execution_s": 1.0,
            "compute_s": 0.0,
            "recoveries": 0,
            "path": "S -> localized",
            "second_contact_s": 0.5,
        }

    (g,) = group([row(0, 0.001), row(1, 0.004), row(2, 0.012)])
    assert g["tolerance"] == {"radius": 0.005, "at_least": 0.8}
    s = summarize(g)
    assert s["calibration"] == 2 / 3 and s["beyond_2x_tolerance"] == 1
