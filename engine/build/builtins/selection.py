"""Built-in action selection (``subtasks.NAME.selection``): random, sequential, entropy
minimization and act-reason (Algorithm 1)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from actsense.engine.build.entry import BuildContext, Entry
from actsense.engine.spec.models import NonNegative, Spec

BASE = "actsense.primitives.selection:ActionSelector"


def build_random(s, ctx: BuildContext):
    from actsense.primitives.selection import RandomSelector

    return RandomSelector()


def build_sequential(s, ctx: BuildContext):
    from actsense.primitives.selection import SequentialSelector

    return SequentialSelector()


class GainSettings(Spec):
    """Expected information gain (Eqs. 2, 26) with the subtask's filter's measurement model."""

    hypotheses: Annotated[int, Field(ge=1, le=100_000)] = Field(
        100, description="M: outcomes simulated per candidate, hypotheses drawn from the belief by weight"
    )
    particles: Annotated[int, Field(ge=1, le=100_000)] = Field(
        1000, description="P: particles the posterior entropy is computed on (subsample by weight)"
    )


class EntropyMinSpec(GainSettings):
    """Entropy minimization: the best expected gain over a full candidate set (Eq. 2)."""

    candidates: Annotated[int, Field(ge=1, le=100_000)] = Field(
        50, description="n: candidate moves scored per decision"
    )


def _gain(s: GainSettings, ctx: BuildContext):
    """The expected gain on the subtask's own particle filter (same measurement model, kernel)."""
    from actsense.primitives.inference import ParticleFilter
    from actsense.primitives.information import InformationGain

    if not isinstance(ctx.inference, ParticleFilter):
        raise ValueError("information-driven selection needs a particle_filter inference scheme")
    return InformationGain.from_filter(ctx.inference, s.hypotheses, s.particles)


def build_entropy_min(s: EntropyMinSpec, ctx: BuildContext):
    from actsense.primitives.selection import EntropyMinSelector

    return EntropyMinSelector(_gain(s, ctx), s.candidates)


class ActReasonSpec(GainSettings):
    """act-reason (Algorithm 1): evaluate candidates while the best one still fits t_alloc."""

    t_alloc: Literal["eq27"] | NonNegative = Field(
        "eq27",
        description="Time allowed per action, reasoning + execution (s): a number, or eq27: "
        "t_rand + Pi (t_ent - t_rand), Pi = mass within tolerance / at_least (Eqs. 27, 28)",
    )
    candidates_max: Annotated[int, Field(ge=1, le=100_000)] = Field(
        100, description="Candidate moves sampled per round of Algorithm 1 (bounds one round's work)"
    )
    n_full: Annotated[int, Field(ge=1, le=100_000)] = Field(
        50, description="Candidates of a full entropy minimization, for t_ent = t_rand + t_prep + n_full t_eval"
    )
    t_eval_prior: NonNegative = Field(0.05, description="Evaluation time of one candidate before any is measured (s)")
    t_prep_prior: NonNegative = Field(
        0.05, description="Per-decision set-up time of the gain before any is measured (s)"
    )
    max_doublings: Annotated[int, Field(ge=0, le=64)] = Field(
        6, description="Doublings of t_alloc on 'stay still' before a random candidate is taken"
    )
    objective: Literal["rate", "gain"] = Field(
        "rate",
        description="What the chosen move maximises: rate, expected information per second of its "
        "(contact-aware) execution; gain, expected information (Algorithm 1 as written)",
    )
    stop: Literal["value", "budget"] = Field(
        "value",
        description="When a decision stops thinking: value, as soon as one more evaluation is expected "
        "to lower the decision's information per second (thinking included), within t_alloc; budget, "
        "only when t_alloc is used up (Algorithm 1 as written)",
    )
    min_evaluations: Annotated[int, Field(ge=2, le=100_000)] = Field(
        3, description="Evaluations a decision always makes (within t_alloc) before the value stop may end it"
    )
    refine: Annotated[int, Field(ge=0, le=1000)] = Field(
        0,
        description="Re-score this many of a decision's best candidates on a fresh, larger hypothesis "
        "sample and choose among them by it (0: no re-scoring)",
    )
    refine_hypotheses: Annotated[int, Field(ge=1, le=100_000)] = Field(
        100, description="Hypotheses of the re-scoring sample"
    )
    screen: bool = Field(
        True,
        description="Rank each round's candidates first by a cheap estimate of their information (the "
        "hypotheses' predicted observations, all candidates in one batch) per expected second, and give "
        "only the best screen_top the full evaluation",
    )
    screen_top: Annotated[int, Field(ge=1, le=100_000)] = Field(
        5, description="With screen: full evaluations per decision, best-screened first (within t_alloc)"
    )


def build_act_reason(s: ActReasonSpec, ctx: BuildContext):
    from actsense.primitives.selection import ActReasonSelector

    tol = ctx.tolerance
    return ActReasonSelector(
        _gain(s, ctx),
        s.t_alloc,
        s.candidates_max,
        s.n_full,
        s.t_eval_prior,
        s.t_prep_prior,
        s.max_doublings,
        target=ctx.target,
        radius=0.005 if tol is None else tol.radius,
        at_least=0.8 if tol is None else tol.at_least,
        objective=s.objective,
        stop=s.stop,
        min_evaluations=s.min_evaluations,
        refine=s.refine,
        refine_hypotheses=s.refine_hypotheses,
        screen=s.screen,
        screen_top=s.screen_top,
    )


ENTRIES = {
    "random": Entry(build_random, None, BASE),
    "sequential": Entry(build_sequential, None, BASE),
    "entropy_min": Entry(build_entropy_min, EntropyMinSpec, BASE),
    "act_reason": Entry(build_act_reason, ActReasonSpec, BASE),
}
