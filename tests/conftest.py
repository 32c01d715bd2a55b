"""Shared test setup: XLA's fast-compile mode and JAX's persistent compilation cache (docs/paper.md, "Fast tests").

Nearly all of the suite's time is tracing and compiling tiny programs, so the tests compile with most XLA
optimisations off (``JAX_DISABLE_MOST_OPTIMIZATIONS``, about a third less compile time a program, measured in
benchmarks/RESULTS.md); the variable is set in the environment so that the CLIs the tests start in subprocesses
compile the same way (and hit the same cache entries). Numerics may differ from an optimised build in the last
bits, so tests compare floats with tolerances, never bit for bit across two differently built programs.
"""

import os
from pathlib import Path

os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")

import jax  # noqa: E402  (after the environment variable, which jax reads at import)

_REPO = Path(__file__).resolve().parents[1]

jax.config.update("jax_disable_most_optimizations", os.environ["JAX_DISABLE_MOST_OPTIMIZATIONS"] not in ("0", ""))
jax.config.update("jax_compilation_cache_dir", str(_REPO / ".jax_cache"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
