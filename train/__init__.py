"""Learner: pure-JAX TRPO for natively batched brax-style envs (SPEC S7); never imports mjx_grasp (S12)."""
