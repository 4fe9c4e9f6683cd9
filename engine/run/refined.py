"""The run's side of ``primitives/refinement.py``: which contacts a subtask's refinement uses,
the refined estimate beside the filter's, and the noise check before a subtask declares
localized.

A subtask's contacts are the run's accepted contacts (observations its inference did not
refuse) taken in any subtask on the same configuration space. The refinement never draws from
the run's random streams and never changes the belief, so a run's moves, estimates and decisions
are the same with it as without it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from actsense.primitives.actions import GuardedMove, Observation
from actsense.primitives.belief import ParticleBelief
from actsense.primitives.object_model import ObjectModel
from actsense.primitives.refinement import (
    Contacts,
    NoiseTest,
    cramer_rao,
    local_normals,
    mode_start,
    noise_test,
    pose_error,
    refine,
    target_covariance,
    target_position,
)
from actsense.primitives.spaces import ConfigurationSpace

from actsense.engine.build.task import Subtask
from actsense.engine.runlog.records import Refined


@dataclass(frozen=True)
class AcceptedContact:
    """A contact the inference took in: where (subtask), the world point, unit normal and motion direction."""

    subtask: str
    point: np.ndarray
    normal: np.ndarray
    direction: np.ndarray


def accepted_contact(subtask: str, move: GuardedMove, obs: Observation) -> AcceptedContact | None:
    """The contact of an accepted observation, or None (a miss, or a point or normal not finite)."""
    if not obs.contact or obs.point is None or obs.normal is None:
        return None
    p, n = np.asarray(obs.point, dtype=float), np.asarray(obs.normal, dtype=float)
    norm = float(np.linalg.norm(n)) if np.all(np.isfinite(n)) else 0.0
    if not np.all(np.isfinite(p)) or norm <= 0.0:
        return None
    k = len(obs.executed_path(move)) - 1  # the stop lies on segment k-1 -> k, as the filter takes it
    seg = move.waypoints[k] - move.waypoints[max(k - 1, 0)]
    length = float(np.linalg.norm(seg))
    d = seg / length if length > 1e-12 else -n / norm
    return AcceptedContact(subtask, p, n / norm, d)


def _measurement(sub: Subtask):
    """The subtask's measurement model (sigma_p, sigma_n, friction...), or None for a scheme without one."""
    return getattr(sub.inference, "measurement", None)


def subtask_contacts(task, sub: Subtask, accepted: list[AcceptedContact]) -> Contacts:
    """The accepted contacts of every subtask on ``sub``'s configuration space."""
    mine = [c for c in accepted if task.subtasks[c.subtask].space is sub.space]
    if not mine:
        return Contacts(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)))
    return Contacts(
        np.stack([c.point for c in mine]), np.stack([c.normal for c in mine]), np.stack([c.direction for c in mine])
    )


#: (mesh id, face) -> the object model set down on that face (its kernels are built once)
_ON_FACE: dict[tuple[int, int], ObjectModel] = {}


def given_face(model: ObjectModel, belief, target: np.ndarray | None):
    """A belief with a face DOF, seen with its estimated face given -> (model, belief, target,
    face): the model set down on that face (S_f applied to its mesh), the belief over the other
    DOFs (particles on other faces weigh nothing), the target in that frame. Without a face DOF
    the arguments come back as they are, face None. The least-squares refinement is continuous:
    it refines the pose given the face, never the face."""
    space = belief.space
    if space.faces is None:
        return model, belief, target, None
    face = int(round(float(belief.estimate()[-1])))
    tf = space.faces.transforms[int(space.faces.index(np.array([face]))[0])]
    key = (id(model.surface), face)
    if key not in _ON_FACE:
        mesh = model.mesh.copy()
        mesh.apply_transform(tf)
        _ON_FACE[key] = ObjectModel(f"{model.name}@face{face}", mesh, source=model.source)
    plain = ConfigurationSpace(
        space.name, space.dofs[:-1], space.low[:-1], space.high[:-1], {"z": space.fixed["z"]}, space.resolution[:-1]
    )
    on = belief.particles[:, -1] == face
    sub = ParticleBelief(plain, belief.particles[:, :-1], np.where(on, belief.log_w, -np.inf))
    t = None if target is None else tf[:3, :3] @ target + tf[:3, 3]
    return _ON_FACE[key], sub, t, face


def _starts(belief) -> list[np.ndarray]:
    """The heaviest mode's neighbourhood mean first, then the filter's estimate."""
    return [mode_start(belief.space, belief.particles, belief.weights), belief.estimate()]


def refine_subtask(task, sub: Subtask, belief, accepted: list[AcceptedContact], true_pose: np.ndarray | None):
    """-> the ``Refined`` record part for the belief of ``sub``, or None (too few contacts, or
    an inference scheme without a measurement model)."""
    mm = _measurement(sub)
    if mm is None:
        return None
    w0 = time.perf_counter()
    contacts = subtask_contacts(task, sub, accepted)
    face_space = belief.space
    model, belief, target, face = given_face(sub.model, belief, task.target)
    space = belief.space
    if face is not None and true_pose is not None:
        truth = face_space.from_full_poses(np.asarray(true_pose, dtype=float)[None])[0]
        true_pose = None if int(truth[-1]) != face else space.full_poses(truth[None, :-1])[0]
    ref = refine(model, space, _starts(belief), contacts, mm.sigma_p, mm.sigma_n, mm.friction <= 0.0)
    if ref is None:
        return None
    x = ref.estimate
    dofs = space.dofs
    cov = ref.covariance
    truth = None if true_pose is None else space.from_full_poses(np.asarray(true_pose, dtype=float)[None])[0]
    crb = cramer_rao(model, space, x if truth is None else truth, contacts, mm.sigma_p, mm.sigma_n, ref.normals_used)
    t_est = None if target is None else target_position(space, x, target)
    t_err = None
    if target is not None and truth is not None:
        t_err = float(np.linalg.norm(t_est - target_position(space, truth, target)))
    nees = None
    if cov is not None and truth is not None:
        e = pose_error(space, x, truth, model.yaw_symmetries)
        nees = float(e @ np.linalg.solve(cov, e))

    def target_rms(c):
        if c is None or target is None:
            return None
        return float(np.sqrt(np.trace(target_covariance(space, x if truth is None else truth, target, c))))

    return Refined(
        subtask=sub.name,
        contacts=contacts.m,
        normals_used=int(ref.normals_used.sum()),
        estimate={**space.as_dict(x), **({} if face is None else {"face": face})},
        std=None if cov is None else dict(zip(dofs, np.sqrt(np.diag(cov)).tolist())),
        covariance=None if cov is None else cov.tolist(),
        target_estimate=None if t_est is None else t_est.tolist(),
        target_std_m=None
        if cov is None or target is None
        else float(np.sqrt(np.trace(target_covariance(space, x, target, cov)))),
        target_error_m=t_err,
        crb_std=None if crb is None else dict(zip(dofs, np.sqrt(np.diag(crb)).tolist())),
        crb_target_m=target_rms(crb),
        crb_at="estimate" if truth is None else "true_pose",
        chi2=ref.chi2,
        residual_dof=ref.residual_dof,
        nees=nees,
        iterations=ref.iterations,
        converged=ref.converged,
        wall_s=time.perf_counter() - w0,
    )


def check_noise(task, sub: Subtask, belief, accepted: list[AcceptedContact]) -> tuple[NoiseTest, int] | None:
    """-> (the noise test of ``sub``'s contacts at the refined estimate, contacts tested), or None
    when the subtask's filter does not check (``noise_check`` 0) or there are too few contacts."""
    alpha = float(getattr(sub.inference, "noise_check", 0.0) or 0.0)
    mm = _measurement(sub)
    if alpha <= 0.0 or mm is None:
        return None
    contacts = subtask_contacts(task, sub, accepted)
    model, belief, _, face = given_face(sub.model, belief, None)
    geometry = sub.geometry if face is None else "exact"  # a face's own model has no grid built
    ref = refine(
        model, belief.space, _starts(belief), contacts, mm.sigma_p, mm.sigma_n, mm.friction <= 0.0, geometry
    )  # on the filter's own kernel: what the filter sees, and no other kernel to build mid-run
    if ref is None:
        return None
    z_local, n_face, d_local = local_normals(model, geometry, belief.space, ref.estimate, contacts)
    dn = mm.normal_residual(z_local, n_face, d_local if mm.normal_model == "arc" else None)
    test = noise_test(ref.point_residuals, dn, belief.space.dim, mm.sigma_p, mm.sigma_n, mm.normal_outlier, alpha)
    return test, contacts.m


__all__ = ["AcceptedContact", "accepted_contact", "check_noise", "refine_subtask", "subtask_contacts"]
