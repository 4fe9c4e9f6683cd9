"""Belief transfer between configuration spaces on a task-graph arc.

lift    : DOFs the new space adds are drawn over their range; shared DOFs are kept
project : DOFs the new space lacks are marginalised (dropped after resampling by weight)
reset   : a fresh uniform belief over the new space
``auto`` does lift and project at once: keep what is shared, draw what is new.

The face DOF: kept when both spaces have it (particles on a face the new space does not keep
are dropped before resampling; if every one is, the faces are drawn from the new prior),
drawn from its prior when only the new space has it, marginalised when only the old one has.
"""

from __future__ import annotations

import numpy as np

from actsense.primitives.belief import ParticleBelief
from actsense.primitives.inference import systematic_resample
from actsense.primitives.spaces import ConfigurationSpace


def transfer(
    belief: ParticleBelief, space: ConfigurationSpace, n: int, rng: np.random.Generator, mode: str = "auto"
) -> ParticleBelief:
    """The belief over ``space`` with ``n`` equally weighted particles."""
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
