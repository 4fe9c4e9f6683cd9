"""`actsense benchmark geometry`'s second half: the filter update and the entropy decision as a run
does them, timed on the real primitives (feature_part, Table 2's 3-DOF set-up).

- update: one ParticleFilter.update with N particles drawn over (0.1 m, 0.1 m, 1 rad), after a
  touch that made contact and after one that missed, exact and grid kernels; median of repeats,
  each from the same prior (so tempering stages, when they happen, are counted).
- decision: one EntropyMinSelector.select over 50 candidate moves with 100 hypotheses and
  1,000 particles each.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from actsense.primitives.actions import FaceTouches, Probe, Workspace
from actsense.primitives.belief import ParticleBelief
from actsense.primitives.context import Evidence, NullClock, RunContext
from actsense.primitives.inference import MeasurementModel, ParticleFilter
from actsense.primitives.object_model import ObjectModel
from actsense.primitives.spaces import ConfigurationSpace

from actsense.engine.backends.sim import SimBackend
from actsense.engine.tools.benchmarks.base import median_seconds
from actsense.engine.run.clock import SimClock


def _setup(mesh: Path, rng: np.random.Generator):
    model = ObjectModel.from_file(mesh)
    space = ConfigurationSpace("C", ("x", "y", "yaw"), np.array([0.45, -0.05, -0.5]), np.array([0.55, 0.05, 0.5]))
    probe = Probe()
    ws = Workspace(np.array([0.1, -0.4, probe.radius]), np.array([0.9, 0.4, 0.4]), 0.0)
    actions = FaceTouches(probe, ws, model, faces=8)
    truth = np.array([0.51, 0.02, 0.0, 0.0, 0.0, 0.2])
    sim = SimBackend(model, truth, probe, ws, rng, point_noise=0.001, normal_noise=0.03, false_negative_rate=0.0)
    return model, space, probe, ws, actions, sim


def _observations(actions, sim, belief, rng):
    """One touch that hits and one that misses, executed against the true pose."""
    hit = miss = None
    for _ in range(200):
        move = actions.sample(belief, rng)
        obs = sim.execute(move)
        if obs.contact and hit is None:
            hit = (move, obs)
        if not obs.contact and miss is None:
            miss = (move, obs)
        if hit and miss:
            return hit, miss
    raise RuntimeError("could not produce both a contact and a miss")


def run_pipeline_benchmark(mesh: Path, rng: np.random.Generator, particles: int = 20_000, repeats: int = 7) -> dict:
    model, space, probe, ws, actions, sim = _setup(mesh, rng)
    prior = ParticleBelief.uniform(space, particles, rng)
    hit, miss = _observations(actions, sim, prior, rng)
    out: dict = {"mesh": str(mesh), "faces": int(len(model.mesh.faces)), "particles": particles, "update": {}}
    for kind in ("exact", "grid"):
        model.geometry(kind)  # build (or load) outside the timing
        pf = ParticleFilter(model, probe.radius, MeasurementModel(), geometry=kind)
        for label, (move, obs) in (("contact", hit), ("miss", miss)):

            def once():
                pf.update(
                    prior, move, obs, RunContext(NullClock(), evidence=[Evidence(move, obs)]), np.random.default_rng(1)
                )

            once()
            out["update"][f"{kind}/{label}"] = median_seconds(once, repeats)
            # the likelihood alone (no tempering, no resampling)
            out["update"][f"{kind}/{label}/likelihood"] = median_seconds(
                lambda: pf.log_likelihood(prior, move, obs), repeats
            )
    try:
        from actsense.primitives.information import InformationGain
        from actsense.primitives.selection import EntropyMinSelector
    except ImportError:
        out["decision"] = None
        return out
    out["decision"] = {}
    for kind in ("exact", "grid"):
        pf = ParticleFilter(model, probe.radius, MeasurementModel(), geometry=kind)
        sel = EntropyMinSelector(InformationGain.from_filter(pf, hypotheses=100, particles=1000), candidates=50)
        ctx = RunContext(SimClock(), position=np.array([0.5, 0.0, 0.3]))
        sel.select(prior, actions, ctx, np.random.default_rng(2))
        out["decision"][kind] = median_seconds(
            lambda: sel.select(prior, actions, ctx, np.random.default_rng(2)), max(3, repeats // 2)
        )
    return out


def format_pipeline_table(r: dict) -> str:
    lines = [
        f"pipeline on {Path(r['mesh']).name} ({r['faces']} faces), {r['particles']} particles, (0.1 m, 0.1 m, 1 rad) prior"
    ]
    for key, t in r["update"].items():
        lines.append(f"  particle-filter update {key:28s} median {t * 1000:8.1f} ms")
    if r.get("decision"):
        for kind, t in r["decision"].items():
            lines.append(
                f"  entropy-min decision, 50 candidates x 100 hypotheses x 1000 particles, {kind:5s}: median {t:6.2f} s"
            )
    return "\n".join(lines)
