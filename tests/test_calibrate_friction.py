"""`actsense calibrate` learns the friction mu (and sigma_p, sigma_n) from touches at a known pose:
the profile-likelihood intervals cover the true values on synthetic touches drawn from the
Coulomb model, say "not identifiable" when no touch could slide, and report on physics runs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from actsense.engine.tools.calibrate import Touches, friction_estimate, sigma_p_estimate

TASKS = Path(__file__).resolve().parent.parent / "tasks"


def synthetic_touches(rng, mu, n, incidence_max_deg, sigma_n=0.02, sigma_p=5e-4, outliers=0.05) -> Touches:
    """n contacts on a face of normal +z, pushed at incidences uniform in [0, incidence_max_deg]:
    the measured normal tilted toward the reversed motion by min(atan mu, incidence) (Coulomb:
    on the cone when sliding, along the push when sticking), N(0, sigma_n^2) per axis; the
    point residual half-normal in sigma_p; a share ``outliers`` of edge contacts (any normal,
    any residual up to 5 mm)."""
    n_true = np.tile([0.0, 0.0, 1.0], (n, 1))
    inc = np.radians(rng.uniform(0.0, incidence_max_deg, n))
    az = rng.uniform(0.0, 2.0 * np.pi, n)
    back = np.column_stack([np.sin(inc) * np.cos(az), np.sin(inc) * np.sin(az), np.cos(inc)])  # -d
    u = np.column_stack([np.cos(az), np.sin(az), np.zeros(n)])
    tilt = np.minimum(np.arctan(mu), inc)
    z = np.cos(tilt)[:, None] * n_true + np.sin(tilt)[:, None] * u + rng.normal(0.0, sigma_n, (n, 3))
    d = np.abs(rng.normal(0.0, sigma_p, n))
    edge = rng.random(n) < outliers
    z[edge] = rng.normal(size=(int(edge.sum()), 3))
    d[edge] = rng.uniform(0.0, 5e-3, int(edge.sum()))
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    angle = np.arccos(np.clip(z[:, 2], -1.0, 1.0))
    return Touches(np.ones(n, bool), d, z, n_true, -back, angle, np.ones(n, bool), np.zeros(n), [])


def _covers(est: dict, true: float) -> bool:
    lo, hi = est["interval"]
    return lo <= true and (hi is None or true <= hi)


@pytest.mark.parametrize("mu, incidence_max", [(0.15, 20.0), (0.6, 45.0)])
def test_the_intervals_cover_the_true_friction_and_noise(mu, incidence_max):
    """50 data sets of 40 touches each: the 95 % intervals of mu, sigma_n and sigma_p hold the true
    values in about 95 % of them (a binomial 50 at 0.95 is below 43 with probability 0.4 %), and
    are narrow enough to say something (an interval of every mu would cover too)."""
    rng = np.random.default_rng(21)
    hits = {"mu": 0, "sigma_n": 0, "sigma_p": 0}
    widths = []
    reps = 50
    for _ in range(reps):
        t = synthetic_touches(rng, mu, 40, incidence_max)
        m, s = friction_estimate(t)
        p = sigma_p_estimate(t.d)
        assert m["value"] is not None, m["text"]  # touches steeper than atan mu slide: identifiable
        hits["mu"] += _covers(m, mu)
        hits["sigma_n"] += _covers(s, 0.02)
        hits["sigma_p"] += _covers(p, 5e-4)
        widths.append(m["interval"][1] - m["interval"][0])
    assert all(k >= 43 for k in hits.values()), hits
    assert np.median(widths) < 0.15 * mu, np.median(widths)


def test_a_wrong_model_is_caught_by_the_coverage_check():
    """The check above can fail: touches whose tilt is the push itself at every incidence (no
    friction cone, mu 'infinite') against a true mu of 0.3 give intervals away from 0.3."""
    rng = np.random.default_rng(5)
    covered = sum(_covers(friction_estimate(synthetic_touches(rng, 0.7, 40, 40.0))[0], 0.3) for _ in range(10))
    assert covered == 0


def test_near_normal_touches_leave_mu_unidentifiable():
    """Every touch within 3 deg of its face's normal sticks, whatever mu above tan 3 deg: the
    estimate says so, with the lower bound the data support, instead of a number."""
    rng = np.random.default_rng(3)
    m, s = friction_estimate(synthetic_touches(rng, 0.3, 60, 3.0))
    assert m["value"] is None and m["interval"][1] is None
    assert m["interval"][0] <= np.tan(np.radians(3.0))
    assert m["text"].startswith("not identifiable") and m["sliding_contacts"] == 0
    assert m["steepest_incidence_deg"] < 3.0
    assert s["value"] == pytest.approx(0.02, rel=0.25)  # the noise is still measured


def test_frictionless_touches_bound_mu_near_zero():
    """The exact simulator's normals (no tilt at any incidence): mu's interval starts at 0."""
    rng = np.random.default_rng(4)
    m, _ = friction_estimate(synthetic_touches(rng, 0.0, 60, 30.0))
    assert m["interval"][0] == 0.0 and m["interval"][1] < 0.05


def test_calibrate_learns_mu_on_the_physics_probe_and_says_how_sure(tmp_path, capsys):
    """One physics run at mu = 0.6 where the filter assumes 0.3, not told mu: the report gives the
    estimate and its interval (holding 0.6), the backend's mu beside it as a check, and the JSON
    the same; --friction overrides the models' mu."""
    pytest.importorskip("pybullet")
    from actsense.engine.cli.main import main

    log = tmp_path / "run.jsonl"
    task = TASKS / "physics" / "cylinder_box.yaml"
    words = ["run", str(task), "--seed", "1", "--quiet", "--log", str(log), "--set", "backend.physics.friction=0.6"]
    assert main(words) in (0, 1)
    capsys.readouterr()
    assert main(["calibrate", str(log), "--json"]) == 0
    cal = json.loads(capsys.readouterr().out)
    est = cal["friction_estimate"]
    assert est["value"] is not None and _covers(est, 0.6), est
    assert cal["backend_friction"] == 0.6 and cal["friction"] == est["interval"][1]
    assert cal["suggested"]["friction"] == pytest.approx(est["interval"][1], abs=0.01)
    for key in ("sigma_p_estimate", "sigma_n_estimate"):
        lo, hi = cal[key]["interval"]
        assert hi is not None and lo <= cal[key]["value"] <= hi
    assert main(["calibrate", str(log), "--friction", "0.5"]) == 0
    out = capsys.readouterr().out
    assert "friction        mu = " in out and "was set to mu = 0.6" in out
    assert "models take     mu = 0.5 (given with --friction" in out
