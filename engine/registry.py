"""Registries: YAML names -> builders of primitive objects, resolved when a file loads.

Third-party primitives plug in through the ``actsense.<kind>`` entry-point groups; each entry
point names a builder ``f(settings, context) -> object``.
"""
from __future__ import annotations

from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Any, Callable

import numpy as np

from actsense.primitives.actions import FaceTouches, ZigzagSweeps, sweep_heights
from actsense.primitives.inference import MeasurementModel, ParticleFilter
from actsense.primitives.object_model import DERIVED_MODELS
from actsense.primitives.information import InformationGain
from actsense.primitives.selection import ActReasonSelector, EntropyMinSelector, RandomSelector, SequentialSelector

from .events import EVENTS

Builder = Callable[[Any, "BuildContext"], Any]


@dataclass
class BuildContext:
    """What builders may use: the probe, workspace, the subtask's object model and space."""

    probe: Any
    workspace: Any
    model: Any = None
    space: Any = None
    geometry: str = "exact"
    inference: Any = None  # the subtask's inference scheme, built before its selector
    target: Any = None  # (3,) object-frame target point
    tolerance: Any = None  # ToleranceSpec: the stop rule (radius, at_least), for progress Pi (Eq. 28)
    object: Any = None  # the task's object (the mesh itself, whatever model the subtask uses)


class Registry:
    """Named builders of one primitive kind."""

    def __init__(self, kind: str, builders: dict[str, Builder]) -> None:
        self.kind = kind
        self._builders = dict(builders)
        self._loaded_plugins = False

    def _plugins(self) -> None:
        if self._loaded_plugins:
            return
        self._loaded_plugins = True
        for ep in entry_points(group=f"actsense.{self.kind}"):
            self._builders.setdefault(ep.name, ep.load())

    def names(self) -> list[str]:
        self._plugins()
        return sorted(self._builders)

    def build(self, name: str, settings: Any, ctx: BuildContext) -> Any:
        self._plugins()
        if name not in self._builders:
            raise KeyError(f"unknown {self.kind} '{name}'; known: {', '.join(self.names())}")
        return self._builders[name](settings, ctx)

    def register(self, name: str, builder: Builder) -> None:
        self._builders[name] = builder


def _face_touches(s, ctx: BuildContext):
    return FaceTouches(
        ctx.probe, ctx.workspace, ctx.model, faces=s.faces, standoff=s.standoff, overshoot=s.overshoot,
        sides_only=s.sides_only,
    )


def _zigzag(s, ctx: BuildContext):
    space, model, probe = ctx.space, ctx.model, ctx.probe
    lo, hi = [], []
    for axis in ("x", "y"):
        if axis in space.dofs:
            i = space.dofs.index(axis)
            lo.append(space.low[i])
            hi.append(space.high[i])
        else:
            lo.append(space.fixed[axis])
            hi.append(space.fixed[axis])
    radius = model.radius_xy
    heights, width = sweep_heights(ctx.object or model, probe.radius, s.height)
    # lines closer than the part's narrowest solid width at the sweep height (the probe's
    # diameter included) cannot pass it by, at any yaw
    spacing = 0.9 * width if s.spacing == "auto" else s.spacing
    return ZigzagSweeps(probe, ctx.workspace, np.array([lo, hi]), radius, spacing, heights, model.height,
                        axis=s.axis, margin=s.margin, speed=s.speed)


def _particle_filter(s, ctx: BuildContext):
    mm = MeasurementModel(s.sigma_p, s.sigma_n, s.alpha_length, s.alpha_min, s.beta, s.normal_outlier)
    return ParticleFilter(
        ctx.model, ctx.probe.radius, mm, (s.sigma_contact, s.sigma_contact_angle), s.resample_threshold,
        s.roughening, s.recovery_sigmas, ctx.geometry, s.min_ess, s.max_stages,
    )


ACTION_SPACES = Registry("action_spaces", {"face_touches": _face_touches, "zigzag": _zigzag})
INFERENCE = Registry("inference", {"particle_filter": _particle_filter})
def _gain(s, ctx: BuildContext) -> InformationGain:
    """The expected gain on the subtask's own particle filter (same measurement model, kernel)."""
    if not isinstance(ctx.inference, ParticleFilter):
        raise ValueError("information-driven selection needs a particle_filter inference scheme")
    return InformationGain.from_filter(ctx.inference, s.hypotheses, s.particles)


def _entropy_min(s, ctx: BuildContext):
    return EntropyMinSelector(_gain(s, ctx), s.candidates)


def _act_reason(s, ctx: BuildContext):
    tol = ctx.tolerance
    return ActReasonSelector(
        _gain(s, ctx), s.t_alloc, s.candidates_max, s.n_full, s.t_eval_prior, s.t_prep_prior, s.max_doublings,
        target=ctx.target, radius=0.005 if tol is None else tol.radius, at_least=0.8 if tol is None else tol.at_least,
    )


SELECTORS = Registry("selection", {
    "random": lambda s, c: RandomSelector(), "sequential": lambda s, c: SequentialSelector(),
    "entropy_min": _entropy_min, "act_reason": _act_reason,
})
MODELS = Registry("models", {name: (lambda f: (lambda base, c: f(base)))(f) for name, f in DERIVED_MODELS.items()})
EVENT_REGISTRY = Registry("events", {name: (lambda f: (lambda s, c: f(s)))(f) for name, f in EVENTS.items()})
