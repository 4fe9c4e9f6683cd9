"""Built-in action selection (``subtasks.NAME.selection``): random, sequential, entropy
minimization and act-reason (Algorithm 1)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from actsense.engine.build.entry import BuildContext, CheckContext, Entry, Problem
from actsense.engine.spec.models import NonNegative, Positive, Spec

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


class RecheckSpec(Spec):
    """The global re-check of a verification (primitives/recheck.py): poses anywhere in the
    subtask's space that explain every logged contact and miss about as well as the estimate."""

    proposals: Annotated[int, Field(ge=1, le=1_000_000)] = Field(
        2000,
        description="Candidate poses of the first pass: half drawn uniformly over the space, half each "
        "putting a random surface point of the part on a logged contact",
    )
    rounds: Annotated[int, Field(ge=0, le=100)] = Field(
        4, description="Refinement rounds: the best candidates' Gaussian copies, at a spread halved every round"
    )
    keep: Annotated[int, Field(ge=1, le=100_000)] = Field(64, description="Candidates kept and refined per round")
    copies: Annotated[int, Field(ge=1, le=1000)] = Field(8, description="Copies of each kept candidate per round")
    spread: Positive = Field(
        0.01, description="The first round's spread (m; angles: m over the object's bounding radius)"
    )
    margin: NonNegative = Field(
        6.0,
        description="Nats: a pose whose log-likelihood of the run's evidence lies within this of the "
        "best of the estimate and the belief's poses within tolerance is an alternative",
    )
    beyond: Positive | None = Field(
        None,
        description="An alternative's target lies farther than this from the estimate's (m); default twice "
        "the tolerance radius",
    )
    alternatives: Annotated[int, Field(ge=1, le=100)] = Field(
        8, description="At most this many distinct alternatives (targets a tolerance radius apart), best first"
    )
    kernel: Literal["grid", "exact"] = Field(
        "grid",
        description="Geometry kernel of the search (the survivors are rescored on the filter's own kernel)",
    )


class ConfirmSpec(Spec):
    """Confirming touches: the candidate that best tells the estimate from its alternatives.

    The most powerful acceptance test among those within the false-alarm bound; the estimate's prediction
    goes to the events ``confirmed`` / ``refuted`` (primitives/verification.py)."""

    candidates: Annotated[int, Field(ge=1, le=100_000)] = Field(
        30, description="Candidate moves drawn from the action space and scored per decision"
    )
    hypotheses: Annotated[int, Field(ge=1, le=100_000)] = Field(
        32,
        description="At most this many particles drawn by weight from the belief's outer tail (target beyond "
        "the tolerance radius), and as many from within it (for the false-alarm rate)",
    )
    k: Annotated[float, Field(gt=0, le=100)] = Field(
        2.0,
        description="The test's bound in the filter's sigmas: the contact point within k sigma_p of the "
        "predicted face along its normal, the normal within k sigma_n (with the friction allowance of friction)",
    )
    shift: Annotated[float, Field(gt=0)] | None = Field(
        None,
        description="Offset (m; angles: m over the object's bounding radius) of the synthetic alternatives, "
        "the estimate shifted both ways along each DOF by it, 2, 4 and 8 times it; default 2 k sigma_p",
    )
    touches: Annotated[int, Field(ge=1, le=100)] = Field(
        2,
        description="Confirming touches that must pass in a row (in one entry of the subtask) before "
        "confirmed fires; each aimed at the alternatives the passed ones do not rule out",
    )
    false_alarm: Annotated[float, Field(ge=0, le=1)] = Field(
        0.05,
        description="Largest share of the belief's poses within tolerance (drawn by weight) whose outcome may "
        "fail the chosen touch's test: a touch near an edge would refute a right estimate",
    )
    recheck: RecheckSpec | None = Field(
        default_factory=RecheckSpec,
        description="Search the whole space for poses that explain the run's touches about as well as the "
        "estimate, with the filter's measurement model; the touches must tell those apart too (null: only "
        "the belief's tail and the shifted estimates)",
    )
    aimed: Annotated[int, Field(ge=0, le=100_000)] = Field(
        10, description="Candidate moves aimed at each alternative the re-check found, besides the others"
    )
    min_power: Annotated[float, Field(ge=0, le=1)] = Field(
        0.5,
        description="While an alternative of the re-check stands, a passed touch counts towards touches only if "
        "at least this share of those alternatives would have failed it; otherwise only if one of the belief's "
        "tail draws or shifted estimates at least would have (a touch that could not fail never counts); 0: every "
        "passed touch counts",
    )
    friction: Literal["any", "filter"] = Field(
        "any",
        description="The normal test's friction allowance where the filter models friction (arc model): any, "
        "the whole arc from the face normal toward the reversed motion (a probe with more friction than the "
        "filter assumes passes; a wrong face does not); filter, only up to the filter's own mu",
    )
    patience: Annotated[int, Field(ge=1, le=100)] = Field(
        2,
        description="Decisions in a row finding no touch with min_power after which the next touch fails "
        "whatever it observes: refuted, with the reason in the run's end",
    )


def build_confirm(s: ConfirmSpec, ctx: BuildContext):
    from actsense.primitives.recheck import Recheck
    from actsense.primitives.verification import ConfirmSelector

    if ctx.target is None:
        raise ValueError("confirm needs the object's target point (object.target)")
    tol = ctx.tolerance
    return ConfirmSelector(
        _gain(GainSettings(hypotheses=1, particles=1), ctx),
        ctx.target,
        0.005 if tol is None else tol.radius,
        s.candidates,
        s.hypotheses,
        s.k,
        s.shift,
        s.touches,
        s.false_alarm,
        pf=ctx.inference,
        recheck=None if s.recheck is None else Recheck(**s.recheck.model_dump()),
        aimed=s.aimed,
        min_power=s.min_power,
        patience=s.patience,
        friction=s.friction,
    )


def check_confirm(s: ConfirmSpec, ctx: CheckContext) -> list[Problem]:
    if ctx.task.object.target is None:
        return [Problem("confirm needs the object's target point (object.target)")]
    return []


ENTRIES = {
    "random": Entry(build_random, None, BASE),
    "sequential": Entry(build_sequential, None, BASE),
    "entropy_min": Entry(build_entropy_min, EntropyMinSpec, BASE),
    "act_reason": Entry(build_act_reason, ActReasonSpec, BASE),
    "confirm": Entry(build_confirm, ConfirmSpec, BASE, check=check_confirm),
}
