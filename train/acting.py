"""The learner's rollout helper: `mjx_grasp.acting` (jax and flax only, no MuJoCo), re-exported under its
former names so that `train.acting.generate_unroll` keeps working. One helper for the learner, its evaluation,
`brax_env.make_evaluator`, `train.render` and the benchmarks (docs/architecture.md, rule 7)."""

from __future__ import annotations

from mjx_grasp.acting import ActFn, Steppable, Unroll, generate_unroll, truncation

__all__ = ["ActFn", "Steppable", "Unroll", "generate_unroll", "truncation"]
