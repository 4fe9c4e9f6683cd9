"""Belief transfer between configuration spaces on a task-graph arc.

lift    : DOFs the new space adds are drawn over their range; shared DOFs are kept
project : DOFs the new space lacks are marginalised (dropped after resampling by weight)
reset   : a fresh uniform belief over the new space
``auto`` does lift and project at once: keep what is shared, draw what is new.
carry   : as ``auto``, and what was estimated stays estimated (a decoupled graph: a subtask
          over a few DOFs takes the others from an earlier subtask's estimate):
          - a DOF the new space leaves out is fixed at the old belief's estimate of it (its
            weighted mean; angles by circular mean), with its weighted std as the spread; a DOF
            the old belief itself held fixed at a carried estimate passes on that value and
            spread; any other keeps the new space's own fixed value;
          - a DOF only the new space holds, which the old belief held fixed at a carried
            estimate, is drawn from a normal about that value with that spread (clipped into
            the range), not uniformly over its range.
          Spaces with a face DOF are not carried (the face sets z, roll and pitch).

The face DOF: kept when both spaces have it (particles on a face the new space does not keep
are dropped before resampling; if every one is, the faces are drawn from the new prior),
drawn from its prior when only the new space has it, marginalised when only the old one has.
"""

from __future__ import annotations

import numpy as np

from actsense.primitives.belief import ParticleBelief
from actsense.primitives.inference import systematic_resample
from actsense.primitives.errors import ActsenseError
from actsense.primitives.spaces import ConfigurationSpace
from actsense.primitives.transforms import wrap_angle


def carried(belief: ParticleBelief, space: ConfigurationSpace) -> tuple[dict[str, float], dict[str, float]]:
    """What ``carry`` fixes in ``space``: ({dof: value}, {dof: std}) over the DOFs ``space``
    leaves out that the old belief estimates or carries (m, rad)."""
    old = belief.space
    if old.faces is not None or space.faces is not None:
        raise ActsenseError(f"carry from space {old.name} to {space.name}: a face DOF cannot be carried")
    left_out = [d for d in space.fixed if d in old.dofs or d in old.spread]
    est = belief.estimate()
    w = belief.weights
    values, spread = {}, {}
    for d in left_out:
        if d in old.dofs:
            j = old.dofs.index(d)
            dev = belief.particles[:, j] - est[j]
            if old.angular_mask[j]:
                dev = wrap_angle(dev)
            values[d] = float(est[j])
            spread[d] = float(np.sqrt(np.sum(w * dev * dev)))
        else:
            values[d], spread[d] = old.fixed[d], old.spread[d]
    return values, spread


def transfer(
    belief: ParticleBelief, space: ConfigurationSpace, n: int, rng: np.random.Generator, mode: str = "auto"
) -> ParticleBelief:
    """The belief over ``space`` with ``n`` equally weighted particles (``space`` with the
    carried values fixed, under ``carry``)."""
    if mode == "carry":
        return _carry(belief, space, n, rng)
    if mode == "reset" or not set(belief.space.dofs) & set(space.dofs):
        return ParticleBelief.uniform(space, n, rng)
    log_w = belief.log_w
    keep_face = space.faces is not None and belief.space.faces is not None
    if keep_face:
        allowed = np.isin(belief.particles[:, -1], space.faces.numbers)
        if allowed.any():
            log_w = np.where(allowed, log_w, -np.inf)
        else:
            keep_face = False
    idx = systematic_resample(log_w, n, rng)
    rng.shuffle(idx)
    old = belief.particles[idx]
    new = space.sample_uniform(n, rng)
    for j, dof in enumerate(space.dofs):
        if dof in belief.space.dofs and (dof != "face" or keep_face):
            new[:, j] = old[:, belief.space.dofs.index(dof)]
    if mode == "lift" and not set(belief.space.dofs) <= set(space.dofs):
        raise ValueError("lift needs the new space to hold every DOF of the old one")
    if mode == "project" and not set(space.dofs) <= set(belief.space.dofs):
        raise ValueError("project needs the new space to be a subset of the old one")
    return ParticleBelief(space, space.clip(new), np.full(n, -np.log(n)))


def _carry(belief: ParticleBelief, space: ConfigurationSpace, n: int, rng: np.random.Generator) -> ParticleBelief:
    """``carry`` (the module docstring): shared DOFs kept, carried ones drawn about their
    estimate, the rest uniform; the new space's left-out DOFs fixed at the old estimate."""
    old = belief.space
    values, spread = carried(belief, space)
    target = space.carrying(values, spread)
    idx = systematic_resample(belief.log_w, n, rng)
    rng.shuffle(idx)
    new = space.sample_uniform(n, rng)
    for j, dof in enumerate(space.dofs):
        if dof in old.dofs:
            new[:, j] = belief.particles[idx, old.dofs.index(dof)]
        elif dof in old.spread:
            new[:, j] = old.fixed[dof] + old.spread[dof] * rng.standard_normal(n)
    return ParticleBelief(target, target.clip(new), np.full(n, -np.log(n)))
