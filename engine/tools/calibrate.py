"""Calibrate the measurement model from run logs whose true pose is known (pure functions).

Every touch of a run (its log's ``executed`` records) is replayed against the part in its true
pose (the log's ``start`` record) with the exact geometry kernel:

* mu : Coulomb friction, by profile likelihood (``friction_estimate``). A force probe's normal
  is the contact force's direction, tilted from the face normal n* toward the reversed motion by
  min(atan mu, incidence): on the friction cone when the touch slides, along the push when it
  sticks. For each atan mu on a grid, sigma_n and a flat outlier share (edge and vertex contacts)
  take their maximum-likelihood values; the 95 % interval is where twice the log-likelihood lies
  within chi-square(1)'s quantile of its maximum (Wilks). A profile, not a bootstrap: mu shows
  only in the touches that slid, so its likelihood is flat above the steepest sticking touch and
  the interval then says "at least" instead of giving a number; a bootstrap of a few sliding
  touches neither sees that nor covers (tests/test_calibrate_friction.py checks the coverage).
* sigma_n : the Coulomb model's normal noise, its interval from the same table (profiled over mu);
  and per normal model of the filter, the clipped RMS of its residual (Eq. 13's ||z_n - n*||):
  ``gaussian`` (Eq. 13), ``cone`` (free within atan mu) and ``arc`` (free on the arc from n*
  toward the reversed motion); the models are compared by their mean log-density at the true
  pose, each normalised on the sphere (Monte Carlo), so a wider allowed set pays for itself
* sigma_p : the half-normal scale of the measured point's distance to the nearest face (Eq. 12's
  residual) beside a flat outlier share, by maximum likelihood, its interval by profile likelihood
* beta : false contacts / moves that would not touch the part in its true pose (Eq. 6)
* alpha : misses / moves that would; alpha_length fitted by maximum likelihood on
  alpha(l) = alpha_min + (1 - alpha_min) exp(-l / lambda) over the penetration l of each move

The cone and arc models take the estimated mu's upper end (a filter allowing too little friction
is the overconfident one), its lower bound when nothing bounds it above, or ``friction`` given.
The mu a simulated run's backend was set to (its ``start`` record) is reported beside the
estimate, as a check, never used.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from actsense.primitives.geometry import ExactGeometry
from actsense.primitives.inference import MeasurementModel
from actsense.primitives.transforms import to_object_frame, vectors_to_object_frame

from actsense.engine.errors import ActsenseError
from actsense.engine.runlog.recording import Recording, read_recording
from actsense.engine.runlog.records import StartRecord

MODELS = ("gaussian", "cone", "arc")


@dataclass
class Touches:
    """Every move of the logs, replayed at the true pose.

    contact (M,) bool; d (C,) point residual (m); z_n, n_true, direction (C, 3) object frame;
    angle (C,) rad between z_n and n*; hit (M,) bool would hit at the true pose; pen (M,) m
    """

    contact: np.ndarray
    d: np.ndarray
    z_n: np.ndarray
    n_true: np.ndarray
    direction: np.ndarray
    angle: np.ndarray
    hit: np.ndarray
    pen: np.ndarray
    runs: list


def _load_runs(paths: list[str], task_override: str | None):
    from actsense.engine.build.loader import load_task

    tasks: dict[str, object] = {}
    out: list[tuple[str, object, Recording]] = []
    for path in paths:
        rec = read_recording(path)
        if rec.start.true_pose is None:
            raise ActsenseError(f"{path}: the run's true pose is unknown (a real run needs a measured pose)")
        file = task_override or rec.start.file
        if not file or not Path(file).is_file():
            raise ActsenseError(f"{path}: task file '{file}' not found; give it with --task")
        if file not in tasks:
            tasks[file] = load_task(file)[0]
        out.append((path, tasks[file], rec))
    return out


def replay(paths: list[str], task_override: str | None = None) -> Touches:
    """Replay every executed move of the logs at its run's true pose."""
    contact, d, zn, nt, dirs, hit, pen, runs = [], [], [], [], [], [], [], []
    geos: dict[int, ExactGeometry] = {}
    for path, task, rec in _load_runs(paths, task_override):
        pose, end = np.asarray(rec.start.true_pose, dtype=float), rec.end
        model = task.object_model
        geo = geos.setdefault(id(model), ExactGeometry(model.mesh))
        r = task.probe.radius
        poses = pose[None, :]
        tol = task.spec.tolerance
        runs.append(
            {
                "log": path,
                "task": task.name,
                "localized": bool(end and end.localized),
                "error_m": None if end is None else end.target_error_m,
                "tolerance_m": tol.radius,
            }
        )
        for step in rec.steps:
            move, obs = step.move, step.obs
            w = move.waypoints
            local = to_object_frame(w, poses)[0]
            sweep = geo.sweep(np.stack([local[:-1], local[1:]], axis=1), r)
            hit.append(bool(sweep.hit.any()))
            pen.append(float(sweep.penetration.sum()))
            contact.append(bool(obs.contact))
            if not obs.contact:
                continue
            k = len(obs.executed_path(move)) - 1
            seg = w[k] - w[k - 1]
            p_local = to_object_frame(obs.point[None], poses)[0]
            near = geo.nearest(p_local)
            d.append(float(near.distance[0]))
            zn.append(vectors_to_object_frame(obs.normal[None], poses)[0, 0])
            nt.append(near.normal[0])
            dirs.append(vectors_to_object_frame((seg / np.linalg.norm(seg))[None], poses)[0, 0])
    if not contact:
        raise ActsenseError("the logs hold no actions")
    zn_a, nt_a = np.reshape(zn, (-1, 3)), np.reshape(nt, (-1, 3))
    angle = np.arccos(np.clip(np.einsum("ij,ij->i", zn_a, nt_a), -1.0, 1.0))
    return Touches(
        np.array(contact), np.array(d), zn_a, nt_a, np.reshape(dirs, (-1, 3)), angle, np.array(hit), np.array(pen), runs
    )


def _sphere(n: int, rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def clipped_rms(res: np.ndarray, floor: float = 1e-4) -> tuple[float, float]:
    """(sigma, outlier share): the RMS of the residuals within 3 sigma, iterated from the median
    (1.4826 x median for a half-normal); edge and vertex contacts and false contacts are the
    outliers the filter's outlier term takes (normal_outlier), not noise to widen sigma for."""
    res = np.asarray(res, dtype=float)
    if res.size == 0:
        return floor, 0.0
    sigma = max(1.4826 * float(np.median(res)), floor)
    for _ in range(20):
        keep = res <= 3.0 * sigma
        new = max(float(np.sqrt(np.mean(res[keep] ** 2))), floor)
        if abs(new - sigma) < 1e-9:
            break
        sigma = new
    return sigma, float(np.mean(res > 3.0 * sigma))


def normal_model_fit(t: Touches, friction: float, rng: np.random.Generator, samples: int = 4000) -> dict:
    """For each normal model: sigma_n (clipped RMS residual), the outlier share and the mean
    log-density of the measured normals (nats) under the normalised mixture
    (1 - e) exp(-r^2 / 2 sigma^2) / Z + e / 4 pi on the unit sphere."""
    out = {}
    u = _sphere(samples, rng)
    for name in MODELS:
        mm = MeasurementModel(friction=0.0 if name == "gaussian" else friction, normal_model=name)
        res = mm.normal_residual(t.z_n, t.n_true, t.direction)
        sigma, share = clipped_rms(res, 1e-3)
        e = max(share, 0.01)
        # Z per touch: exp(-r^2 / 2 s^2) over the unit sphere, by Monte Carlo on uniform
        # directions with each touch's (n*, motion)
        z = np.empty(len(res))
        for i in range(len(res)):
            r = mm.normal_residual(u, np.broadcast_to(t.n_true[i], u.shape), np.broadcast_to(t.direction[i], u.shape))
            z[i] = 4.0 * np.pi * np.mean(np.exp(-0.5 * (r / sigma) ** 2))
        dens = (1 - e) * np.exp(-0.5 * (res / sigma) ** 2) / z + e / (4 * np.pi)
        out[name] = {"sigma_n": sigma, "mean_log_density": float(np.mean(np.log(dens))), "outliers": share}
    return out


def fit_alpha_length(t: Touches, alpha_min: float) -> float | None:
    """Maximum-likelihood lambda of alpha(l) over the moves that would hit at the true pose."""
    h = t.hit & (t.pen > 0)
    if not h.any():
        return None
    miss = ~t.contact[h]
    pen = t.pen[h]
    grid = np.geomspace(2e-4, 0.05, 200)
    a = alpha_min + (1 - alpha_min) * np.exp(-pen[None, :] / grid[:, None])
    ll = np.where(miss[None, :], np.log(a), np.log1p(-np.clip(a, 0, 1 - 1e-12))).sum(axis=1)
    return float(grid[int(np.argmax(ll))])


def calibrate(paths: list[str], friction: float | None = None, task_override: str | None = None, seed: int = 0) -> dict:
    """The measurement model's parameters from the logs -> a dict (see ``format_report``).
    ``friction``: mu for the cone and arc models; None estimates it from the touches
    (``friction_estimate``): the interval's upper end, else (mu not bounded above) its lower bound."""
    t = replay(paths, task_override)
    contact_hit = t.hit[t.contact]
    # a false contact's residuals are not the sensor's noise: leave those out of the estimates
    keep = contact_hit if contact_hit.any() else np.ones(len(t.d), bool)
    sigma_p_est = sigma_p_estimate(t.d[keep])
    # a push within 5 deg of parallel to the nearest face (or away from it) cannot press on that
    # face: the probe met an edge or a vertex, whose normal is no face's and says nothing of mu
    mu_est, sigma_n_est = friction_estimate(t, keep & (incidence(t)[0] < np.radians(EDGE_INCIDENCE_DEG)))
    backend_mu, backend_what = recorded_friction([read_recording(p).start for p in paths])
    if friction is not None:
        friction_source = "given with --friction"
    elif mu_est["interval"][1] is not None:
        friction, friction_source = mu_est["interval"][1], "estimated: the upper end of its interval"
    elif len(t.d):
        friction, friction_source = mu_est["interval"][0], "estimated: its lower bound (no upper bound)"
    else:
        friction, friction_source = 0.0, "no contacts to estimate it from"
    rng = np.random.default_rng(seed)
    n_contact = int(t.contact.sum())
    free = ~t.hit
    false_contacts = int((t.contact & free).sum())
    would = t.hit & (t.pen > 0)
    misses = int((~t.contact & would).sum())
    d_ok = t.d[keep]
    fits = normal_model_fit(t, friction, rng) if n_contact >= 3 else {}
    best = max(fits, key=lambda k: fits[k]["mean_log_density"]) if fits else "gaussian"
    atan_mu = float(np.arctan(friction))
    deg = np.degrees(t.angle)
    runs = t.runs
    loc = [r for r in runs if r["localized"]]
    within = [r for r in loc if r["error_m"] is not None and r["error_m"] <= r["tolerance_m"]]
    return {
        "logs": len(paths),
        "moves": len(t.contact),
        "contacts": n_contact,
        "friction": friction,
        "friction_source": friction_source,
        "friction_estimate": mu_est,
        "backend_friction": backend_mu,
        "backend_friction_source": backend_what,
        "sigma_p": sigma_p_est["value"],
        "sigma_p_estimate": sigma_p_est,
        "sigma_n_estimate": sigma_n_est,
        "point_outliers": sigma_p_est.get("outliers"),
        "point_residual_p50_m": float(np.median(d_ok)) if d_ok.size else None,
        "point_residual_p99_m": float(np.quantile(d_ok, 0.99)) if d_ok.size else None,
        "normal_angle_deg": {
            "median": float(np.median(deg)),
            "p90": float(np.quantile(deg, 0.9)),
            "p99": float(np.quantile(deg, 0.99)),
            "max": float(deg.max()),
        }
        if deg.size
        else None,
        "within_cone": float(np.mean(t.angle <= atan_mu + 1e-9)) if deg.size else None,
        "atan_mu_deg": float(np.degrees(atan_mu)),
        "normal_models": fits,
        "best_normal_model": best,
        "beta": false_contacts / max(int(free.sum()), 1),
        "false_contacts": false_contacts,
        "free_moves": int(free.sum()),
        "miss_rate": misses / max(int(would.sum()), 1),
        "misses": misses,
        "hitting_moves": int(would.sum()),
        "alpha_length": fit_alpha_length(t, 1e-3),
        "runs_localized": len(loc),
        "runs_within_tolerance": len(within),
        "runs": len(runs),
    }


def backend_friction(start: StartRecord) -> tuple[float | None, str]:
    """-> (mu of the backend that made the run, or None when its log does not say, what it is):
    the physics probe's ``friction``, 0 for the exact simulator (no friction), a replay's
    recorded backend's."""
    kind, settings = start.backend.kind, start.backend.settings
    if kind == "replay" and isinstance(settings.get("recorded_backend"), dict):
        kind = settings["recorded_backend"].get("kind", kind)
        settings = settings["recorded_backend"].get("settings") or {}
    if kind == "physics" and isinstance(settings.get("friction"), (int, float)):
        return float(settings["friction"]), "physics backend"
    if kind == "sim":
        return 0.0, "exact simulator, no friction"
    return None, f"{kind} backend"


def recorded_friction(starts: list[StartRecord]) -> tuple[float | None, str]:
    """-> (the mu the logs' backend was set to, or None when they do not say or disagree, what
    they say): a check on the estimate for simulated runs, never an input to it."""
    found = [backend_friction(s) for s in starts]
    known = sorted({mu for mu, _ in found if mu is not None})
    what = ", ".join(sorted({w for _, w in found}))
    if len(known) == 1 and all(mu is not None for mu, _ in found):
        return known[0], f"the logs' backend ({what}) was set to mu = {known[0]:g}"
    if len(known) > 1:
        return None, f"the logs' backends were set to different mu ({', '.join(f'{m:g}' for m in known)})"
    return None, f"the logs' backend ({what}) does not record mu"


def suggested_settings(cal: dict, floor_p: float = 5e-4, floor_n: float = 0.02) -> dict:
    """The particle_filter settings to paste (rounded up, with floors for tiny samples)."""
    best = cal["best_normal_model"]
    fit = cal["normal_models"].get(best, {})
    out = {
        "sigma_p": round(max(cal["sigma_p"] or floor_p, floor_p), 4),
        "sigma_n": round(max(fit.get("sigma_n", 0.1), floor_n), 3),
    }
    if best != "gaussian":
        out["friction"] = float(f"{cal['friction']:.2g}") if cal["friction"] >= 0.01 else 0.01
        out["normal_model"] = best
    out["beta"] = float(f"{min(max(cal['beta'], 1e-3), 0.5):.2g}")
    if cal["alpha_length"] is not None and cal["misses"] >= 3:  # no misses: nothing to fit lambda on
        out["alpha_length"] = round(max(cal["alpha_length"], 1e-3), 4)
    out["normal_outlier"] = float(f"{min(max(fit.get('outliers', 0.01), 0.01), 0.2):.2g}")
    return out


def format_report(cal: dict) -> str:
    mm = lambda v: "-" if v is None else f"{v * 1000:.2f} mm"  # noqa: E731
    sp, sn, mu = cal["sigma_p_estimate"], cal["sigma_n_estimate"], cal["friction_estimate"]
    lines = [
        f"{cal['logs']} logs, {cal['moves']} moves, {cal['contacts']} contacts",
        (
            f"  friction        mu = {mu['text']} (95 % profile likelihood, Coulomb tilt); "
            f"{cal['backend_friction_source']}"
        ),
        (
            f"  models take     mu = {cal['friction']:.3g} ({cal['friction_source']}; "
            f"atan mu = {cal['atan_mu_deg']:.1f} deg)"
        ),
        (
            f"  contact point   sigma_p = {sp['text']} (95 %; half-normal with "
            f"{(cal['point_outliers'] or 0) * 100:.1f} % flat outliers)   median {mm(cal['point_residual_p50_m'])}   "
            f"p99 {mm(cal['point_residual_p99_m'])}"
        ),
        (
            f"  normal noise    sigma_n = {sn['text']} (95 %) about the Coulomb normal "
            f"({(sn.get('outliers') or 0) * 100:.1f} % flat outliers)"
        ),
    ]
    a = cal["normal_angle_deg"]
    if a:
        lines.append(
            f"  normal angle    median {a['median']:.1f} deg   p90 {a['p90']:.1f}   p99 {a['p99']:.1f}   "
            f"max {a['max']:.1f}; {cal['within_cone'] * 100:.0f} % within atan mu"
        )
    for name, f in cal["normal_models"].items():
        mark = "  <- best" if name == cal["best_normal_model"] else ""
        lines.append(
            f"  normal model {name:8s} sigma_n = {f['sigma_n']:.3f}   mean log-density {f['mean_log_density']:+.2f} "
            f"nats   outliers (beyond 3 sigma) {f['outliers'] * 100:.1f} %{mark}"
        )
    lines += [
        (
            f"  false contacts  {cal['false_contacts']} of {cal['free_moves']} moves that miss the true pose "
            f"(beta = {cal['beta']:.3g})"
        ),
        (
            f"  misses          {cal['misses']} of {cal['hitting_moves']} moves that hit the true pose "
            f"(rate {cal['miss_rate']:.3g}; alpha_length {mm(cal['alpha_length'])})"
        ),
        (
            f"  runs            {cal['runs_localized']}/{cal['runs']} localized, {cal['runs_within_tolerance']} of them "
            "within the tolerance"
        ),
        "",
        "# paste into each subtask's inference (the object model's subtasks):",
    ]
    s = suggested_settings(cal)
    if cal["friction_source"].startswith("estimated: its lower bound"):
        lines.append("# friction: the runs bound mu from below only; give --friction if the materials say more")
    lines.append("inference: {particle_filter: {" + ", ".join(f"{k}: {v}" for k, v in s.items()) + "}}")
    return "\n".join(lines)


# ---------------------------------------------------------------- friction and noise, estimated

# atan mu on a 0.25 deg grid up to 60 deg (mu up to 1.73): the profile likelihood's support
FRICTION_GRID_DEG = np.round(np.arange(0.0, 240.5) / 4.0, 2)
SIGMA_N_GRID = np.geomspace(2e-3, 0.5, 160)
SIGMA_P_GRID = np.geomspace(1e-5, 0.02, 220)
EDGE_INCIDENCE_DEG = 85.0
OUTLIER_MAX = 0.5  # the flat component never takes more than half the touches
LEVEL = 0.95


def incidence(t: Touches) -> tuple[np.ndarray, np.ndarray]:
    """-> (inc (C,) rad: the angle of the reversed motion -d from the face normal n*, u (C, 3):
    the unit tangent of the face toward -d (zero for a head-on touch)), at the true pose."""
    w = -t.direction
    c = np.einsum("ij,ij->i", w, t.n_true)
    tang = w - c[:, None] * t.n_true
    st = np.linalg.norm(tang, axis=1)
    u = np.where(st[:, None] > 1e-9, tang / np.maximum(st, 1e-12)[:, None], 0.0)
    return np.arctan2(st, c), u


def coulomb_residual2(t: Touches, phi: np.ndarray) -> np.ndarray:
    """(G, C) ||z_n - n^(phi)||^2 for each atan mu of ``phi`` (G,) rad: Coulomb friction tilts the
    contact force from n* toward the reversed motion by min(atan mu, inc), on the friction cone for
    a sliding touch (inc > atan mu) and along the push itself for a sticking one."""
    inc, u = incidence(t)
    a = np.einsum("ij,ij->i", t.z_n, t.n_true)
    b = np.einsum("ij,ij->i", t.z_n, u)
    tilt = np.minimum(phi[:, None], inc[None, :])
    return np.clip(2.0 - 2.0 * (np.cos(tilt) * a + np.sin(tilt) * b), 0.0, None)


def _log_normal_2d(r2, s):
    """log density of a 2-D Gaussian of std s per axis on the sphere's tangent plane (small s)."""
    return -0.5 * r2 / s**2 - np.log(2.0 * np.pi * s**2)


def _log_half_normal(r2, s):
    return -0.5 * r2 / s**2 + np.log(np.sqrt(2.0 / np.pi) / s)


def mixture_fit(r2: np.ndarray, log_g, dims: int, log_out: float, floor: float, iters: int = 200):
    """Maximum likelihood of (1 - e) g(r; s) + e out per row of r2 (G, C), by EM on (s, e)
    -> (loglik (G,), s (G,), e (G,)). ``dims``: the Gaussian's dimension (2 for a normal's
    tangent plane, 1 for a point's distance); started from each row's clipped RMS."""
    s = np.maximum(1.4826 * np.median(np.sqrt(r2 / dims), axis=1, keepdims=True), floor)
    e = np.full_like(s, 0.05)
    for _ in range(iters):
        a = np.log1p(-e) + log_g(r2, s)
        b = np.log(e) + log_out
        w = np.exp(a - np.logaddexp(a, b))  # the Gaussian's share of each touch
        s_new = np.sqrt(np.maximum((w * r2).sum(axis=1, keepdims=True) / (dims * w.sum(axis=1, keepdims=True)), 0))
        s_new = np.maximum(s_new, floor)
        e = np.clip(1.0 - w.mean(axis=1, keepdims=True), 1e-4, OUTLIER_MAX)
        if np.max(np.abs(s_new - s) / s) < 1e-7:
            s = s_new
            break
        s = s_new
    ll = np.logaddexp(np.log1p(-e) + log_g(r2, s), np.log(e) + log_out).sum(axis=1)
    return ll, s[:, 0], e[:, 0]


def fixed_sigma_loglik(r2: np.ndarray, sigmas: np.ndarray, log_g, log_out: float, iters: int = 100) -> np.ndarray:
    """(G, S) log-likelihood of each row of r2 (G, C) at each sigma (S,), maximised over the
    outlier share e alone (EM)."""
    lg = log_g(r2[:, None, :], sigmas[None, :, None])
    e = np.full(lg.shape[:2] + (1,), 0.05)
    for _ in range(iters):
        a = np.log1p(-e) + lg
        w_out = np.exp(np.log(e) + log_out - np.logaddexp(a, np.log(e) + log_out))
        e = np.clip(w_out.mean(axis=2, keepdims=True), 1e-4, OUTLIER_MAX)
    return np.logaddexp(np.log1p(-e) + lg, np.log(e) + log_out).sum(axis=2)


def likelihood_interval(grid: np.ndarray, profile: np.ndarray, level: float = LEVEL, log_scale: bool = False):
    """The profile likelihood's interval on ``grid`` (G,) ascending: every value whose
    2 (max - profile) is within the chi-square(1) quantile (Wilks), its ends interpolated
    linearly (in log ``grid`` with ``log_scale``) between the last grid point inside and the first
    outside; a set in pieces is taken whole. -> (argmax, lo, hi, lo at the grid's first point,
    hi at its last: the data do not bound that side)."""
    from scipy.stats import chi2

    x = np.log(grid) if log_scale else np.asarray(grid, dtype=float)
    best = int(np.argmax(profile))
    f = 2.0 * (profile[best] - profile) - chi2.ppf(level, 1)  # <= 0 inside
    inside = np.flatnonzero(f <= 0)
    i, j = int(inside[0]), int(inside[-1])

    def cross(a: int, b: int) -> float:  # a outside, b inside
        return float(x[a] + (x[b] - x[a]) * f[a] / (f[a] - f[b]))

    lo = x[i] if i == 0 else cross(i - 1, i)
    hi = x[j] if j == len(x) - 1 else cross(j + 1, j)
    lo, hi = (float(np.exp(lo)), float(np.exp(hi))) if log_scale else (float(lo), float(hi))
    return best, lo, hi, i == 0, j == len(x) - 1


def _estimate(value, lo, hi, text: str, **extra) -> dict:
    return {"value": value, "interval": [lo, hi], "level": LEVEL, "text": text, **extra}


def friction_estimate(t: Touches, keep: np.ndarray | None = None) -> tuple[dict, dict]:
    """mu and sigma_n of the Coulomb normal model (``coulomb_residual2``) with a flat outlier
    share, by profile likelihood: for each atan mu on FRICTION_GRID_DEG, sigma_n and the outlier
    share at their maximum; the 95 % interval is where twice the log-likelihood is within
    chi-square(1)'s quantile of its maximum. The interval reaching the grid's top means no touch
    bounds mu from above (a touch slides, and shows atan mu, only when its incidence exceeds
    atan mu): then no value is given. -> (mu's estimate, sigma_n's), each a dict: value (None
    when not identifiable), interval [lo, hi] (hi None: unbounded), text, and the evidence."""
    sub = t if keep is None else _subset(t, keep)
    phi = np.radians(FRICTION_GRID_DEG)
    if len(sub.angle) < 3:
        none = _estimate(None, 0.0, None, f"not identifiable: {len(sub.angle)} contacts")
        return none, dict(none)
    r2 = coulomb_residual2(sub, phi)
    log_out = -np.log(4.0 * np.pi)
    ll, s, e = mixture_fit(r2, _log_normal_2d, 2, log_out, SIGMA_N_GRID[0])
    best, lo, hi, _, open_top = likelihood_interval(phi, ll)
    inc = incidence(sub)[0]
    sliding = 0 if open_top else int(np.sum(inc > hi + 2.0 * s[best]))
    steepest = float(np.degrees(inc.max()))
    evidence = {"contacts": len(inc), "sliding_contacts": sliding, "steepest_incidence_deg": steepest}
    mu_lo, mu_hi = float(np.tan(lo)), float(np.tan(hi))
    if open_top:
        mu = _estimate(
            None,
            mu_lo,
            None,
            f"not identifiable: at least {mu_lo:.2g}, no upper bound (no touch slid: the steepest incidence "
            f"at the true pose is {steepest:.1f} deg; a touch shows atan mu only beyond it)",
            **evidence,
        )
    else:
        mu = _estimate(
            float(np.tan(phi[best])),
            mu_lo,
            mu_hi,
            f"{np.tan(phi[best]):.3g} [{mu_lo:.3g}, {mu_hi:.3g}] ({sliding} sliding contacts of {len(inc)})",
            **evidence,
        )
    # sigma_n's profile: the 2-D table over sigma and the atan mu inside mu's interval (at most 24)
    i, j = int(np.searchsorted(phi, lo, "right")) - 1, int(np.searchsorted(phi, hi, "left"))
    rows = np.unique(np.linspace(max(i, 0), min(j, len(phi) - 1), min(j - i + 1, 24)).round().astype(int))
    rows = np.union1d(rows, [best])
    prof = fixed_sigma_loglik(r2[rows], SIGMA_N_GRID, _log_normal_2d, log_out).max(axis=0)
    _, slo, shi, _, s_open = likelihood_interval(SIGMA_N_GRID, prof, log_scale=True)
    sig = _estimate(
        float(s[best]),
        slo,
        None if s_open else shi,
        f"{s[best]:.3g} [{slo:.3g}, {shi:.3g}]",
        outliers=float(e[best]),
    )
    return mu, sig


def sigma_p_estimate(d: np.ndarray) -> dict:
    """sigma_p as the half-normal scale of the point residuals d (C,) m with a flat outlier share
    on [0, max(d, 5 mm)] (edge, vertex and false contacts), by maximum likelihood; its 95 %
    interval by profile likelihood over SIGMA_P_GRID."""
    d = np.asarray(d, dtype=float)
    if d.size < 3:
        return _estimate(None, 0.0, None, f"not identifiable: {d.size} contacts")
    log_out = -np.log(_outlier_span(d))
    ll, s, e = mixture_fit((d * d)[None], _log_half_normal, 1, log_out, SIGMA_P_GRID[0])
    prof = fixed_sigma_loglik((d * d)[None], SIGMA_P_GRID, _log_half_normal, log_out)[0]
    _, lo, hi, _, open_top = likelihood_interval(SIGMA_P_GRID, prof, log_scale=True)
    return _estimate(
        float(s[0]),
        lo,
        None if open_top else hi,
        f"{s[0] * 1000:.3g} mm [{lo * 1000:.3g}, {hi * 1000:.3g}]",
        outliers=float(e[0]),
        outlier_span_m=_outlier_span(d),
    )


def _outlier_span(d: np.ndarray) -> float:
    """m, the range [0, span] of the point residuals' flat outlier component."""
    return max(float(np.max(d)), 5e-3)


def _subset(t: Touches, keep: np.ndarray) -> Touches:
    """The contacts ``keep`` (C,) bool of t (the per-move arrays stay whole)."""
    return Touches(
        t.contact, t.d[keep], t.z_n[keep], t.n_true[keep], t.direction[keep], t.angle[keep], t.hit, t.pen, t.runs
    )
