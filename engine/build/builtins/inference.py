"""Built-in inference schemes (``subtasks.NAME.inference``): the particle filter."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from actsense.engine.build.entry import BuildContext, Entry
from actsense.engine.spec.models import NonNegative, Positive, Spec

BASE = "actsense.primitives.inference:InferenceScheme"


class ParticleFilterSpec(Spec):
    sigma_p: Positive = Field(0.005, description="Contact point noise (m), Eq. 12")
    sigma_n: Positive = Field(0.1, description="Contact normal noise, Eq. 13")
    alpha_length: Positive = Field(0.005, description="lambda of alpha(l) = exp(-l / lambda) (m), Eq. 6")
    alpha_min: Annotated[float, Field(gt=0, lt=1)] = Field(1e-3, description="Floor of alpha(l)")
    beta: Annotated[float, Field(gt=0, lt=1)] = Field(1e-3, description="False-contact rate, Eq. 6")
    normal_outlier: Annotated[float, Field(ge=0, lt=1)] = Field(
        0.01, description="Flat outlier weight in the normal likelihood (edge and vertex contacts); 0 = Eq. 13"
    )
    friction: NonNegative = Field(
        0.0,
        description="Coulomb mu the normal term allows for: a force probe's measured normal is tilted up to "
        "atan mu off the face, opposite to the sliding; 0 = Eq. 13",
    )
    normal_model: Literal["arc", "cone"] = Field(
        "arc",
        description="With friction: the measured normal may lie on the arc from the face normal toward the "
        "reversed motion (arc), or anywhere within atan mu of it (cone); the distance beyond is Gaussian in sigma_n",
    )
    sigma_contact: NonNegative = Field(0.001, description="Transition noise on contact, linear DOFs (m), Eq. 24")
    sigma_contact_angle: NonNegative = Field(0.005, description="Transition noise on contact, angles (rad), Eq. 24")
    resample_threshold: Annotated[float, Field(gt=0, le=1)] = Field(0.5, description="Resample when ESS < this * N")
    roughening: NonNegative = Field(0.2, description="Gordon roughening constant K after resampling")
    recovery_sigmas: Positive = Field(5.0, description="Recover when every particle misses a touch by this many sigmas")
    min_ess: Annotated[float, Field(ge=0, le=1)] = Field(
        0.05,
        description="Temper the update (progressive correction) when it would leave fewer than this * N effective particles",
    )
    max_stages: Annotated[int, Field(ge=1, le=50)] = Field(
        8, description="At most this many tempered stages per update"
    )
    regularization: NonNegative = Field(
        0.75,
        description="Scale of the regularised filter's kernel after resampling (x the Gaussian-optimal "
        "bandwidth x the posterior's spread per DOF); 0: Gordon roughening instead",
    )
    noise_check: Annotated[float, Field(ge=0, lt=0.5)] = Field(
        0.0,
        description="Before a stop rule declares localized, test the noise model on the accepted contacts' "
        "residuals at the least-squares estimate, with this false-alarm rate; refuse the arc when sigma_p or "
        "sigma_n look too confident (docs/refinement.md); 0 = no check",
    )


def build_particle_filter(s: ParticleFilterSpec, ctx: BuildContext):
    from actsense.primitives.inference import MeasurementModel, ParticleFilter

    mm = MeasurementModel(
        s.sigma_p, s.sigma_n, s.alpha_length, s.alpha_min, s.beta, s.normal_outlier, s.friction, s.normal_model
    )
    return ParticleFilter(
        ctx.model,
        ctx.probe.radius,
        mm,
        (s.sigma_contact, s.sigma_contact_angle),
        s.resample_threshold,
        s.roughening,
        s.recovery_sigmas,
        ctx.geometry,
        s.min_ess,
        s.max_stages,
        s.regularization,
        noise_check=s.noise_check,
    )


ENTRIES = {"particle_filter": Entry(build_particle_filter, ParticleFilterSpec, BASE)}
