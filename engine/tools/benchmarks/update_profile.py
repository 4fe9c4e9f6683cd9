"""`actsense benchmark update-profile`: where the particle-filter update and the entropy decision
spend their time, stage by stage.

The set-up is `benchmark geometry`'s pipeline (feature_part, Table 2's 3-DOF space, a
(0.1 m, 0.1 m, 1 rad) uniform prior of 20,000 particles, one touch that made contact and one
that missed), with the friction model on (``--friction``, the arc model by default) so that
the normal term is the one the physics tasks use. The primitives are timed from outside
(``stages.StageTimer``): each stage is the exclusive time of the named functions below, the
rest is the update's (or decision's) own code. The profiled total is also compared with the
same call timed without the wrappers, so the profiler's own overhead shows.
"""

from __future__ import annotations

import json
import statistics
import time
from pathlib import Path

from actsense.engine.tools.benchmarks.base import Benchmark, add_json_arguments, wants_json


def update_stages():
    """(label, owner, attribute) of every timed name of ``ParticleFilter.update``, in order."""
    from actsense.primitives import belief, inference
    from actsense.primitives.geometry.exact import ExactGeometry
    from actsense.primitives.geometry.grid import GridGeometry
    from actsense.primitives.inference import MeasurementModel, ParticleFilter

    from actsense.engine.tools.benchmarks.stages import Stage

    return [
        Stage("observation checks", inference, "check_observation"),
        Stage("predict (transition noise)", ParticleFilter, "predict"),
        Stage("transforms (world -> object frames)", inference, "to_object_frame"),
        Stage("transforms (world -> object frames)", inference, "vectors_to_object_frame"),
        Stage("transforms (world -> object frames)", inference, "object_frames"),
        Stage("free-space term: swept-sphere kernel", GridGeometry, "sweep"),
        Stage("free-space term: swept-sphere kernel", GridGeometry, "sweep_path"),
        Stage("free-space term: swept-sphere kernel", ExactGeometry, "sweep"),
        Stage("free-space term: penetration, alpha(l)", MeasurementModel, "log_free"),
        Stage("free-space term: penetration, alpha(l)", MeasurementModel, "log_alpha"),
        Stage("free-space term: penetration, alpha(l)", MeasurementModel, "path_log_free"),
        Stage("contact point term: nearest kernel", GridGeometry, "nearest"),
        Stage("contact point term: nearest kernel", ExactGeometry, "nearest"),
        Stage("contact point term: residuals", MeasurementModel, "touch_residuals"),
        Stage("normal term (friction arc model)", MeasurementModel, "normal_residual"),
        Stage("outlier mixture (normal term)", MeasurementModel, "log_normal_term"),
        Stage("outlier mixture and touch terms (one pass)", MeasurementModel, "touch_log_likelihood"),
        Stage("likelihood assembly", MeasurementModel, "log_likelihood"),
        Stage("ESS and tempering exponent", inference, "_ess"),
        Stage("ESS and tempering exponent", inference, "_tempering_exponent"),
        Stage("ESS and tempering exponent", belief.ParticleBelief, "ess"),
        Stage("resampling (systematic)", inference, "systematic_resample"),
        Stage("resampling (systematic)", ParticleFilter, "resample"),
        Stage("resampling bandwidth (jitter_sigma)", ParticleFilter, "jitter_sigma"),
        Stage("weighted sums", belief, "weighted_sum"),
        Stage("log-weight normalisation", inference, "normalize_log_weights"),
        Stage("log-weight normalisation", belief, "normalize_log_weights"),
    ]


def decision_stages(actions_type):
    """(label, owner, attribute) of every timed name of ``EntropyMinSelector.select``."""
    from actsense.primitives import belief, information
    from actsense.primitives.geometry.exact import ExactGeometry
    from actsense.primitives.geometry.grid import GridGeometry
    from actsense.primitives.inference import MeasurementModel
    from actsense.primitives.information import InformationGain

    from actsense.engine.tools.benchmarks.stages import Stage

    return [
        Stage("candidate moves", actions_type, "candidates"),
        Stage("prepare: resampling", information, "systematic_resample"),
        Stage("prepare: bandwidth", InformationGain, "bandwidth"),
        Stage("prepare: kernel density (P x P)", information, "kernel_log_density"),
        Stage("prepare: the rest", InformationGain, "prepare"),
        Stage("transforms (world -> object frames)", information, "to_object_frame"),
        Stage("transforms (world -> object frames)", information, "vectors_to_object_frame"),
        Stage("transforms (world -> object frames)", information, "object_frames"),
        Stage("swept-sphere kernel", GridGeometry, "sweep"),
        Stage("swept-sphere kernel", GridGeometry, "sweep_path"),
        Stage("swept-sphere kernel", ExactGeometry, "sweep"),
        Stage("nearest kernel", GridGeometry, "nearest"),
        Stage("nearest kernel", ExactGeometry, "nearest"),
        Stage("outcome simulation: the rest", InformationGain, "simulate_outcomes"),
        Stage("outcome simulation: the rest", InformationGain, "simulate_moves"),
        Stage("contact terms, fused (partial sweep, nearest, normal term)", InformationGain, "_fused_contact_terms"),
        Stage("normal term (friction arc model)", MeasurementModel, "normal_residual"),
        Stage("outlier mixture (normal term)", MeasurementModel, "log_normal_term"),
        Stage("outlier mixture and touch terms (one pass)", MeasurementModel, "touch_log_likelihood"),
        Stage("free-space term: alpha(l)", MeasurementModel, "log_alpha"),
        Stage("free-space term: alpha(l)", MeasurementModel, "path_log_free"),
        Stage("outcome likelihoods: the rest", InformationGain, "outcome_log_likelihoods"),
        Stage("entropy (Boers et al.)", information, "boers_entropy"),
        Stage("gain: the rest", InformationGain, "gain"),
        Stage("weighted sums", information, "weighted_sum"),
        Stage("weighted sums", belief, "weighted_sum"),
    ]


def _labels(stages) -> list[str]:
    return list(dict.fromkeys(s.label for s in stages))


def _profile(fn, stages, repeats: int, rest: str) -> dict:
    """fn() timed ``repeats`` times bare (median) and ``repeats`` times under the stage timer."""
    from actsense.engine.tools.benchmarks.stages import StageTimer, breakdown

    fn()  # compile and cache outside the timing
    bare = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        bare.append(time.perf_counter() - t0)
    timer = StageTimer(stages)
    total = 0.0
    with timer:
        fn()  # the wrappers' first call outside the timing too
        timer.reset()
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            total += time.perf_counter() - t0
    out = breakdown(timer, total, repeats, _labels(stages), rest)
    out["unprofiled_median_ms"] = statistics.median(bare) * 1000.0
    out["unprofiled_runs_ms"] = [t * 1000.0 for t in bare]
    out["missing"] = timer.missing
    return out


def run_update_profile(
    mesh: Path,
    seed: int = 0,
    *,
    particles: int = 20_000,
    repeats: int = 7,
    kind: str = "grid",
    friction: float = 0.3,
    decision: bool = True,
    candidates: int = 50,
    hypotheses: int = 100,
    outcomes: int = 1000,
) -> dict:
    """The update's (contact and miss) and the decision's stage breakdown -> a plain dict."""
    import numpy as np

    from actsense.primitives.belief import ParticleBelief
    from actsense.primitives.context import Evidence, NullClock, RunContext
    from actsense.primitives.inference import MeasurementModel, ParticleFilter

    from actsense.engine.run.clock import SimClock
    from actsense.engine.tools.benchmarks.pipeline import _observations, _setup

    rng = np.random.default_rng(seed)
    model, space, probe, _, actions, sim = _setup(mesh, rng)
    prior = ParticleBelief.uniform(space, particles, rng)
    hit, miss = _observations(actions, sim, prior, rng)
    model.geometry(kind)  # build (or load) outside the timing
    measurement = MeasurementModel(friction=friction)
    pf = ParticleFilter(model, probe.radius, measurement, geometry=kind)
    out: dict = {
        "mesh": str(mesh),
        "faces": int(len(model.mesh.faces)),
        "particles": particles,
        "kind": kind,
        "friction": friction,
        "normal_model": measurement.normal_model,
        "repeats": repeats,
        "update": {},
    }
    for label, (move, obs) in (("contact", hit), ("miss", miss)):

        def once(move=move, obs=obs):
            ctx = RunContext(NullClock(), evidence=[Evidence(move, obs)])
            return pf.update(prior, move, obs, ctx, np.random.default_rng(seed + 1))

        res = _profile(once, update_stages(), repeats, "the update's own code")
        diag = once()
        res["tempering_stages"] = diag.details.get("tempering_stages")
        res["resampled"] = bool(diag.resampled)
        out["update"][label] = res
    if decision:
        from actsense.primitives.information import InformationGain
        from actsense.primitives.selection import EntropyMinSelector

        gain = InformationGain.from_filter(pf, hypotheses=hypotheses, particles=outcomes)
        sel = EntropyMinSelector(gain, candidates=candidates)
        ctx = RunContext(SimClock(), position=np.array([0.5, 0.0, 0.3]))
        res = _profile(
            lambda: sel.select(prior, actions, ctx, np.random.default_rng(seed + 2)),
            decision_stages(type(actions)),
            max(3, repeats // 2),
            "the selector's own code",
        )
        res.update(candidates=candidates, hypotheses=hypotheses, particles=outcomes)
        out["decision"] = res
    return out


def format_update_profile(r: dict) -> str:
    from actsense.engine.tools.benchmarks.stages import format_breakdown

    head = (
        f"update profile on {Path(r['mesh']).name} ({r['faces']} faces), {r['particles']} particles, "
        f"{r['kind']} kernel, friction {r['friction']:g} ({r['normal_model']} model), {r['repeats']} repeats"
    )
    parts = [head]
    for label, b in r["update"].items():
        title = (
            f"particle-filter update after a {label} (tempering stages {b['tempering_stages']}, "
            f"resampled {b['resampled']}); unprofiled median {b['unprofiled_median_ms']:.2f} ms"
        )
        parts.append(format_breakdown(title, b))
    d = r.get("decision")
    if d:
        title = (
            f"entropy-min decision, {d['candidates']} candidates x {d['hypotheses']} hypotheses x "
            f"{d['particles']} outcome particles; unprofiled median {d['unprofiled_median_ms']:.1f} ms"
        )
        parts.append(format_breakdown(title, d))
    missing = sorted({m for b in list(r["update"].values()) + ([d] if d else []) for m in b["missing"]})
    if missing:
        parts.append("not found (not timed): " + ", ".join(missing))
    return "\n\n".join(parts)


def _arguments(p) -> None:
    p.add_argument("--mesh", default=None, help="mesh file (default tasks/meshes/feature_part.stl)")
    p.add_argument("--particles", type=int, default=20_000, help="particles of the update (default 20,000)")
    p.add_argument("--repeats", type=int, default=7, help="timed updates per case (default 7)")
    p.add_argument("--kind", choices=["grid", "exact"], default="grid", help="geometry kernel (default grid)")
    p.add_argument("--friction", type=float, default=0.3, help="Coulomb mu of the normal term (default 0.3)")
    p.add_argument("--candidates", type=int, default=50, help="decision's candidate moves (default 50)")
    p.add_argument("--hypotheses", type=int, default=100, help="decision's hypotheses (default 100)")
    p.add_argument("--outcome-particles", type=int, default=1000, help="decision's particles (default 1,000)")
    p.add_argument("--no-decision", action="store_true", help="profile the update only")
    p.add_argument("--seed", type=int, default=0)
    add_json_arguments(p)


def _run(args) -> int:
    from actsense.engine.tools.benchmarks.geometry import bundled_meshes

    mesh = Path(args.mesh) if args.mesh else next((m for m in bundled_meshes() if m.stem == "feature_part"), None)
    if mesh is None or not mesh.is_file():
        from actsense.engine.errors import ActsenseError

        raise ActsenseError(f"{mesh or 'feature_part.stl'}: mesh file not found (give one with --mesh)")
    r = run_update_profile(
        mesh,
        args.seed,
        particles=args.particles,
        repeats=max(1, args.repeats),
        kind=args.kind,
        friction=args.friction,
        decision=not args.no_decision,
        candidates=args.candidates,
        hypotheses=args.hypotheses,
        outcomes=args.outcome_particles,
    )
    print(json.dumps(r, indent=2, default=float) if wants_json(args) else format_update_profile(r))
    return 0


BENCHMARK = Benchmark(
    "update-profile",
    "the particle-filter update and the entropy decision, ms per stage and share of the total",
    _arguments,
    _run,
)
