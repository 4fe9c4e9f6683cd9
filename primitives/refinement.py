"""Least-squares refinement of a pose over a run's contacts, its covariance and the Cramér-Rao
bound of the touches taken; and a test of the noise model on the residuals.

After the particle filter has found the mode, every accepted contact constrains the pose: its
point lies on the nearest face of the model (point-to-plane: the distance from the face's plane
along the face's normal, Eq. 12 with f* of Eq. 16), and where the measurement model trusts the
normals (no friction tilt) its normal is that face's normal (Eq. 13). Gauss-Newton /
Levenberg-Marquardt over the space's DOFs (``scipy.optimize.least_squares`` with the analytic
Jacobian) minimises the residuals in units of sigma_p and sigma_n, re-associating each contact
with its nearest face at every evaluation (as ICP does).

With residuals r(x) / sigma, the Fisher information of the touches is J^T J, so the covariance
of the refined estimate is (J^T J)^-1 at the optimum and the Cramér-Rao bound is the same
expression at the true pose (when it is known; at the estimate otherwise). Both are in DOF
units (m, rad); ``target_covariance`` carries them to the task's target point.

The noise test (``noise_test``): with a correct noise model the squared normalized point
residuals at the optimum sum to chi^2 with (contacts - D) degrees of freedom, and a normal lies
beyond ``gate`` sigma_n only as an outlier (rate ``normal_outlier``) or in the Gaussian's tail;
a sum beyond the chi^2 quantile, or too many normals beyond the gate (a binomial test), says
the model is too confident. Each test takes half the stated false-alarm rate (Bonferroni).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from actsense.primitives.object_model import ObjectModel
from actsense.primitives.spaces import DOF_NAMES, ConfigurationSpace
from actsense.primitives.transforms import rotation_matrices, to_world_frame

#: a contact's normal takes part in the fit when it lies within this many sigma_n of its face's
#: normal at the starting pose (edge and vertex contacts give normals that match no face)
NORMAL_GATE = 3.0
#: fewest contacts a refinement needs beyond the number of DOFs
MIN_EXTRA_CONTACTS = 1


@dataclass(frozen=True)
class Contacts:
    """Accepted contacts, world frame.

    points     : (M, 3) m, measured contact points z_P
    normals    : (M, 3) unit measured normals z_n
    directions : (M, 3) unit motion directions at the contact (for the friction model), or None
    """

    points: np.ndarray
    normals: np.ndarray
    directions: np.ndarray | None = None

    @property
    def m(self) -> int:
        return int(self.points.shape[0])


@dataclass(frozen=True)
class Refinement:
    """A refined estimate.

    estimate     : (D,) over ``space.dofs`` (m, rad)
    covariance   : (D, D) (J^T J)^-1 at the optimum, or None when the touches leave a DOF free
    chi2         : sum of squared normalized residuals at the optimum (points and fitted normals)
    residual_dof : residual components minus D
    normals_used : (M,) bool, contacts whose normal took part in the fit
    point_residuals : (M,) m, signed point-to-plane residuals at the optimum
    """

    estimate: np.ndarray
    covariance: np.ndarray | None
    chi2: float
    residual_dof: int
    normals_used: np.ndarray
    point_residuals: np.ndarray
    iterations: int
    converged: bool


def _rotation_derivatives(rpy: np.ndarray) -> dict[str, np.ndarray]:
    """d R / d angle for R = Rz(yaw) Ry(pitch) Rx(roll), each (3, 3), keyed by DOF name."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    drx = np.array([[0, 0, 0], [0, -sr, -cr], [0, cr, -sr]])
    dry = np.array([[-sp, 0, cp], [0, 0, 0], [-cp, 0, -sp]])
    drz = np.array([[-sy, -cy, 0], [cy, -sy, 0], [0, 0, 0]])
    return {"roll": rz @ ry @ drx, "pitch": rz @ dry @ rx, "yaw": drz @ ry @ rx}


def _faces(model: ObjectModel, kind: str, local: np.ndarray):
    """Nearest faces of (M, 3) object-frame points -> (closest points (M, 3), unit normals (M, 3))."""
    near = model.geometry(kind).nearest(np.ascontiguousarray(local))
    return near.point, near.normal


class _Problem:
    """Residuals and Jacobian of the contacts over one space's DOFs (residuals in sigma units)."""

    def __init__(self, model, kind, space, contacts, sigma_p, sigma_n, normals_used):
        self.model, self.kind, self.space = model, kind, space
        self.p, self.z = contacts.points, contacts.normals
        self.sigma_p, self.sigma_n = sigma_p, sigma_n
        self.used = normals_used
        self.cols = [DOF_NAMES.index(d) for d in space.dofs]

    def pose(self, x: np.ndarray) -> np.ndarray:
        return self.space.full_poses(np.asarray(x, dtype=float)[None, :])[0]

    def parts(self, x: np.ndarray):
        """-> (R (3, 3), t (3,), object-frame points (M, 3), face points (M, 3), face normals (M, 3))."""
        pose = self.pose(x)
        R = rotation_matrices(pose[None, 3:])[0]
        t = pose[:3]
        local = (self.p - t) @ R  # rows R^T (p - t)
        q, n = _faces(self.model, self.kind, local)
        return R, t, local, q, n

    def point_residuals(self, x: np.ndarray) -> np.ndarray:
        """(M,) m, signed distance of each point from its nearest face's plane."""
        _, _, local, q, n = self.parts(x)
        return np.einsum("ij,ij->i", local - q, n)

    def residuals(self, x: np.ndarray) -> np.ndarray:
        _, _, local, q, n = self.parts(x)
        R = rotation_matrices(self.pose(x)[None, 3:])[0]
        rp = np.einsum("ij,ij->i", local - q, n) / self.sigma_p
        zl = self.z[self.used] @ R  # measured normals in the object frame
        rn = ((zl - n[self.used]) / self.sigma_n).ravel()
        return np.concatenate([rp, rn])

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """d residuals / d x with each contact's face held fixed: (M + 3 M_n, D)."""
        pose = self.pose(x)
        R, t, local, q, n = self.parts(x)
        dR = _rotation_derivatives(pose[3:])
        m, mn = self.p.shape[0], int(self.used.sum())
        J = np.zeros((m + 3 * mn, self.space.dim))
        nw = n @ R.T  # face normals in the world frame
        zu = self.z[self.used]
        for j, name in enumerate(self.space.dofs):
            k = DOF_NAMES.index(name)
            if k < 3:
                J[:m, j] = -nw[:, k] / self.sigma_p
            else:
                d_local = (self.p - t) @ dR[name]  # rows dR^T (p - t)
                J[:m, j] = np.einsum("ij,ij->i", d_local, n) / self.sigma_p
                J[m:, j] = (zu @ dR[name]).ravel() / self.sigma_n
        return J


def _covariance(J: np.ndarray) -> np.ndarray | None:
    """(J^T J)^-1, or None when J^T J is singular (a DOF the touches leave free)."""
    info = J.T @ J
    if np.linalg.matrix_rank(info, tol=1e-9 * max(float(np.max(np.abs(info))), 1e-300)) < info.shape[0]:
        return None
    return np.linalg.inv(info)


def normals_within_gate(
    model: ObjectModel, kind: str, space: ConfigurationSpace, x: np.ndarray, contacts: Contacts, sigma_n: float
) -> np.ndarray:
    """(M,) bool: the measured normal lies within NORMAL_GATE sigma_n of its face's normal at x."""
    prob = _Problem(model, kind, space, contacts, 1.0, 1.0, np.zeros(contacts.m, dtype=bool))
    R, _, _, _, n = prob.parts(x)
    dn = np.linalg.norm(contacts.normals @ R - n, axis=1)
    return dn <= NORMAL_GATE * sigma_n


def local_normals(
    model: ObjectModel, kind: str, space: ConfigurationSpace, x: np.ndarray, contacts: Contacts
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """At pose x: (measured normals (M, 3), their nearest faces' normals (M, 3), motion
    directions (M, 3) or None), all in the object frame."""
    prob = _Problem(model, kind, space, contacts, 1.0, 1.0, np.zeros(contacts.m, dtype=bool))
    R, _, _, _, n = prob.parts(x)
    d = None if contacts.directions is None else contacts.directions @ R
    return contacts.normals @ R, n, d


def refine(
    model: ObjectModel,
    space: ConfigurationSpace,
    starts: list[np.ndarray],
    contacts: Contacts,
    sigma_p: float,
    sigma_n: float,
    use_normals: bool,
    kind: str = "exact",
) -> Refinement | None:
    """Least squares over the contacts from each start (D,); the lowest cost wins.

    use_normals : the measurement model trusts the normals (then those within NORMAL_GATE sigma_n
    of their face's normal at the first start take part). None when there are fewer than
    D + MIN_EXTRA_CONTACTS contacts.
    """
    from scipy.optimize import least_squares

    if contacts.m < space.dim + MIN_EXTRA_CONTACTS:
        return None
    x0 = np.asarray(starts[0], dtype=float)
    used = (
        normals_within_gate(model, kind, space, x0, contacts, sigma_n)
        if use_normals
        else np.zeros(contacts.m, dtype=bool)
    )
    prob = _Problem(model, kind, space, contacts, sigma_p, sigma_n, used)
    best = None
    for start in starts:
        sol = least_squares(prob.residuals, np.asarray(start, dtype=float), jac=prob.jacobian, method="lm")
        if best is None or sol.cost < best.cost:
            best = sol
    x = np.asarray(best.x, dtype=float)
    per = space.periodic_mask
    x[per] = space.low[per] + (x[per] - space.low[per]) % (2.0 * np.pi)
    J = prob.jacobian(x)
    r = prob.residuals(x)
    return Refinement(
        estimate=x,
        covariance=_covariance(J),
        chi2=float(r @ r),
        residual_dof=int(r.size - space.dim),
        normals_used=used,
        point_residuals=prob.point_residuals(x),
        iterations=int(best.nfev),
        converged=bool(best.status > 0),
    )


def cramer_rao(
    model: ObjectModel,
    space: ConfigurationSpace,
    x: np.ndarray,
    contacts: Contacts,
    sigma_p: float,
    sigma_n: float,
    normals_used: np.ndarray,
    kind: str = "exact",
) -> np.ndarray | None:
    """(D, D) the Cramér-Rao bound (J^T J)^-1 of the contacts' point-to-plane (and fitted normal)
    measurements at pose x (D,), each contact on its nearest face at x; None when singular."""
    prob = _Problem(model, kind, space, contacts, sigma_p, sigma_n, normals_used)
    return _covariance(prob.jacobian(np.asarray(x, dtype=float)))


def target_jacobian(space: ConfigurationSpace, x: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(3, D) d target_world / d x: how the target point moves with each DOF at x."""
    pose = space.full_poses(np.asarray(x, dtype=float)[None, :])[0]
    dR = _rotation_derivatives(pose[3:])
    G = np.zeros((3, space.dim))
    for j, name in enumerate(space.dofs):
        k = DOF_NAMES.index(name)
        G[:, j] = np.eye(3)[k] if k < 3 else dR[name] @ np.asarray(target, dtype=float)
    return G


def target_covariance(space: ConfigurationSpace, x: np.ndarray, target: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """(3, 3) covariance of the target's world position for a (D, D) covariance at x (linearised)."""
    G = target_jacobian(space, x, target)
    return G @ cov @ G.T


def target_position(space: ConfigurationSpace, x: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(3,) world position of the object-frame target under x (D,)."""
    pose = space.full_poses(np.asarray(x, dtype=float)[None, :])
    return to_world_frame(np.asarray(target, dtype=float)[None, :], pose)[0, 0]


def pose_error(space: ConfigurationSpace, a: np.ndarray, b: np.ndarray, yaw_turns: list[float]) -> np.ndarray:
    """(D,) a - b per DOF, angles wrapped; the yaw folded to the nearest of the part's symmetry
    turns (a pose a half turn off on a half-turn-symmetric part is the same pose)."""
    e = space.difference(a, b)
    if "yaw" in space.dofs and yaw_turns:
        j = space.dofs.index("yaw")
        period = min(t for t in yaw_turns if t > 0)
        e[j] = (e[j] + 0.5 * period) % period - 0.5 * period
    return e


def mode_start(space: ConfigurationSpace, particles: np.ndarray, weights: np.ndarray, sample: int = 400) -> np.ndarray:
    """(D,) a start inside the belief's heaviest mode: among ``sample`` particles taken evenly by
    cumulative weight, the one with most others within a neighbourhood (a tenth of each DOF's
    range), then the weighted mean of every particle in that neighbourhood (angles about it).
    A mean over two modes (a part's mirror poses) lies between them; this start does not."""
    c = np.cumsum(weights)
    c[-1] = 1.0
    idx = np.searchsorted(c, (np.arange(sample) + 0.5) / sample, side="right").clip(0, len(weights) - 1)
    sub = particles[idx]
    scale = 0.1 * (space.high - space.low)
    d = space.difference(sub[:, None, :], sub[None, :, :]) / scale
    centre = sub[int(np.argmax(np.sum(np.all(np.abs(d) <= 1.0, axis=2), axis=1)))]
    dev = space.difference(particles, centre[None, :])
    near = np.all(np.abs(dev / scale) <= 1.0, axis=1)
    w = weights * near
    return centre + (w[:, None] * dev).sum(axis=0) / w.sum()


@dataclass(frozen=True)
class NoiseTest:
    """The noise model against the residuals of the contacts at the refined estimate.

    points_chi2, points_dof : sum of (d / sigma_p)^2 and its degrees of freedom (contacts - D)
    points_p     : P(chi^2_dof >= points_chi2) under the model
    normals_beyond, normals : normals beyond NORMAL_GATE sigma_n (friction allowed for), of all
    normals_p    : binomial P(that many or more) at the model's rate
    sigma_p_fit  : m, the point noise the residuals suggest, sqrt(points_chi2 / dof) * sigma_p
    too_confident: a p-value below half the false-alarm rate
    """

    points_chi2: float
    points_dof: int
    points_p: float
    normals_beyond: int
    normals: int
    normals_p: float
    sigma_p_fit: float
    false_alarm: float
    too_confident: bool

    def describe(self) -> str:
        return (
            f"point residuals chi2 {self.points_chi2:.1f} on {self.points_dof} dof (p = {self.points_p:.2g}, "
            f"sigma_p fits {self.sigma_p_fit * 1000:.2f} mm); {self.normals_beyond} of {self.normals} normals "
            f"beyond {NORMAL_GATE:g} sigma_n (p = {self.normals_p:.2g}); false-alarm rate {self.false_alarm:g}"
        )


def noise_test(
    point_residuals: np.ndarray,
    normal_residuals: np.ndarray,
    dim: int,
    sigma_p: float,
    sigma_n: float,
    normal_outlier: float,
    false_alarm: float,
) -> NoiseTest:
    """Test the noise model on (M,) point residuals (m) and (M,) normal residuals ||z_n - n~||.

    Under the model (d / sigma_p)^2 sums to chi^2 with M - dim dof at the least-squares optimum;
    a normal lies beyond NORMAL_GATE sigma_n with probability normal_outlier + (1 - normal_outlier)
    exp(-gate^2 / 2) (the tail of a 2-D Gaussian's radius; a residual friction already reduced
    lies there less often, so the test stays within its rate)."""
    from scipy.stats import binom, chi2

    s = float(np.sum((np.asarray(point_residuals) / sigma_p) ** 2))
    dof = max(int(len(point_residuals)) - dim, 1)
    p_points = float(chi2.sf(s, dof))
    dn = np.asarray(normal_residuals, dtype=float)
    dn = dn[np.isfinite(dn)]
    k = int(np.sum(dn > NORMAL_GATE * sigma_n))
    rate = normal_outlier + (1.0 - normal_outlier) * float(np.exp(-0.5 * NORMAL_GATE**2))
    p_normals = float(binom.sf(k - 1, dn.size, rate)) if k > 0 else 1.0
    half = 0.5 * false_alarm
    return NoiseTest(
        points_chi2=s,
        points_dof=dof,
        points_p=p_points,
        normals_beyond=k,
        normals=int(dn.size),
        normals_p=p_normals,
        sigma_p_fit=float(np.sqrt(s / dof) * sigma_p),
        false_alarm=float(false_alarm),
        too_confident=bool(p_points < half or p_normals < half),
    )


__all__ = [
    "Contacts",
    "NoiseTest",
    "Refinement",
    "cramer_rao",
    "local_normals",
    "mode_start",
    "noise_test",
    "normals_within_gate",
    "pose_error",
    "refine",
    "target_covariance",
    "target_jacobian",
    "target_position",
]
