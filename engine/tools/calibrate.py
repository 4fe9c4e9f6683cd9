"""Calibrate the measurement model from run logs whose true pose is known (pure functions).

Every touch of a run (its log's ``executed`` records) is replayed against the part in its true
pose (the log's ``start`` record) with the exact geometry kernel:

* sigma_p : RMS distance of the measured contact point to the nearest face (Eq. 12's residual),
  within 3 sigma (iterated clipping; the share beyond is reported as outliers)
* sigma_n : the same clipped RMS of the normal residual (Eq. 13's ||z_n - n*||) under each normal model:
  ``gaussian`` (Eq. 13), ``cone`` (free within atan mu) and ``arc`` (free on the arc from n*
  toward the reversed motion); the models are compared by their mean log-density at the true
  pose, each normalised on the sphere (Monte Carlo), so a wider allowed set pays for itself
* beta : false contacts / moves that would not touch the part in its true pose (Eq. 6)
* alpha : misses / moves that would; alpha_length fitted by maximum likelihood on
  alpha(l) = alpha_min + (1 - alpha_min) exp(-l / lambda) over the penetration l of each move

mu (the cone and arc models' friction) is the one the logs' ``start`` records name for the
backend that made them (the physics probe's ``friction``; 0 for the exact simulator), unless
given explicitly.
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
    ``friction``: mu for the cone and arc models; None takes the one the logs record."""
    t = replay(paths, task_override)
    if friction is None:
        friction, friction_source = logged_friction([read_recording(p).start for p in paths], paths)
    else:
        friction_source = "given with --friction"
    rng = np.random.default_rng(seed)
    n_contact = int(t.contact.sum())
    free = ~t.hit
    false_contacts = int((t.contact & free).sum())
    would = t.hit & (t.pen > 0)
    misses = int((~t.contact & would).sum())
    # a false contact's point residual is not the sensor's noise: leave those out of sigma_p
    contact_hit = t.hit[t.contact]
    d_ok = t.d[contact_hit] if contact_hit.any() else t.d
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
        "sigma_p": clipped_rms(d_ok)[0] if d_ok.size else None,
        "point_outliers": clipped_rms(d_ok)[1] if d_ok.size else None,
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


def logged_friction(starts: list[StartRecord], paths: list[str]) -> tuple[float, str]:
    """-> (mu, where it came from) from the logs' start records; logs that disagree are an
    error (give --friction); a backend that does not say gives 0."""
    found = [(backend_friction(s), p) for s, p in zip(starts, paths)]
    known = {mu for (mu, _), _ in found if mu is not None}
    if len(known) > 1:
        each = ", ".join(f"{p}: {mu:g}" for (mu, _), p in found if mu is not None)
        raise ActsenseError(f"the logs were made with different friction ({each}); give one with --friction")
    if not known:
        what = sorted({what for (_, what), _ in found})
        return 0.0, f"by default: the logs' backend ({', '.join(what)}) does not record it; give --friction"
    mu = known.pop()
    what = sorted({what for (m, what), _ in found if m is not None})
    return mu, f"from the logs' start records ({', '.join(what)})"


def suggested_settings(cal: dict, floor_p: float = 5e-4, floor_n: float = 0.02) -> dict:
    """The particle_filter settings to paste (rounded up, with floors for tiny samples)."""
    best = cal["best_normal_model"]
    fit = cal["normal_models"].get(best, {})
    out = {
        "sigma_p": round(max(cal["sigma_p"] or floor_p, floor_p), 4),
        "sigma_n": round(max(fit.get("sigma_n", 0.1), floor_n), 3),
    }
    if best != "gaussian":
        out["friction"] = round(cal["friction"], 3)
        out["normal_model"] = best
    out["beta"] = float(f"{min(max(cal['beta'], 1e-3), 0.5):.2g}")
    if cal["alpha_length"] is not None and cal["misses"] >= 3:  # no misses: nothing to fit lambda on
        out["alpha_length"] = round(max(cal["alpha_length"], 1e-3), 4)
    out["normal_outlier"] = float(f"{min(max(fit.get('outliers', 0.01), 0.01), 0.2):.2g}")
    return out


def format_report(cal: dict) -> str:
    mm = lambda v: "-" if v is None else f"{v * 1000:.2f} mm"  # noqa: E731
    lines = [
        (
            f"{cal['logs']} logs, {cal['moves']} moves, {cal['contacts']} contacts (mu = {cal['friction']:g} "
            f"{cal['friction_source']}; atan mu = {cal['atan_mu_deg']:.1f} deg)"
        ),
        (
            f"  contact point   sigma_p = {mm(cal['sigma_p'])} (RMS within 3 sigma; "
            f"{(cal['point_outliers'] or 0) * 100:.1f} % beyond)   median {mm(cal['point_residual_p50_m'])}   "
            f"p99 {mm(cal['point_residual_p99_m'])}"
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
    lines.append("inference: {particle_filter: {" + ", ".join(f"{k}: {v}" for k, v in s.items()) + "}}")
    return "\n".join(lines)
