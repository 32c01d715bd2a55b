"""Shared test setup: XLA's fast-compile mode and JAX's persistent compilation cache (docs/paper.md, "Fast tests").

Nearly all of the suite's time is tracing and compiling tiny programs, so the tests compile with most XLA
optimisations off (``JAX_DISABLE_MOST_OPTIMIZATIONS``, about a third less compile time a program, measured in
benchmarks/RESULTS.md) and XLA:CPU's fast-compile preset; both are set in the environment so that the CLIs the
tests start in subprocesses compile the same way (and hit the same cache entries). Numerics may differ from an
optimised build in the last bits, so tests compare floats with tolerances, never bit for bit across two
differently built programs.
"""

import os
from pathlib import Path

os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")
# XLA:CPU's own fast-compile preset on top (about a fifth less compile time a program, measured in
# benchmarks/RESULTS.md), in XLA_FLAGS so that the subprocesses get it too; not where the caller chose a preset.
_FLAGS = os.environ.get("XLA_FLAGS", "")
if os.environ["JAX_DISABLE_MOST_OPTIMIZATIONS"] not in ("0", "") and "xla_cpu_opt_preset" not in _FLAGS:
    os.environ["XLA_FLAGS"] = f"{_FLAGS} --xla_cpu_opt_preset=CPU_OPT_PRESET_FAST_COMPILE".strip()

import jax  # noqa: E402  (after the environment variable, which jax reads at import)

_REPO = Path(__file__).resolve().parents[1]

jax.config.update("jax_disable_most_optimizations", os.environ["JAX_DISABLE_MOST_OPTIMIZATIONS"] not in ("0", ""))
jax.config.update("jax_compilation_cache_dir", str(_REPO / ".jax_cache"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


# CPU seconds (user + sys, subprocesses included) each heavy file takes alone on the 2-core CPU with a cold cache
# and both fast-compile settings above, measured one file at a time on 2026-12-17 (thirteenth session, after its
# cuts; the machine shared with other jobs, so good to about 10 %; test_trpo and test_env scaled from the day's
# earlier figures).
# pytest-xdist hands out whole files (`--dist loadfile`) in collection order when run with
# `--no-loadscope-reorder` (.ci/run): the heaviest first, so that no long file starts last on one worker while
# the other idles (its default orders files by their number of tests, which put these last).
_FILE_SECONDS = {"test_benchmarks.py": 285, "test_reliability.py": 280, "test_ppo.py": 252,
                 "test_experiments.py": 206, "test_learner.py": 165, "test_sharding.py": 160, "test_baselines.py": 140,
                 "test_broadphase.py": 136, "test_warp.py": 134, "test_trpo.py": 110, "test_env.py": 103,
                 "test_render.py": 96, "test_driver.py": 65}


def pytest_collection_modifyitems(config, items):
    """Heaviest test files first (stable: a file's tests keep their order and stay together)."""
    first = {}
    for i, item in enumerate(items):
        first.setdefault(item.path.name, i)
    items.sort(key=lambda item: (-_FILE_SECONDS.get(item.path.name, 0), first[item.path.name]))
