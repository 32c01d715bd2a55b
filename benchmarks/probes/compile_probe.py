"""How XLA's CPU compiler flags trade compile time against run time for the CPU demo's two programs.

    python -m benchmarks.probes.compile_probe --flags "" xla_llvm_disable_expensive_passes=true --repeats 2 \
        --out OUT.json

The demo (`python -m train.trpo --objects drill`: the drill, `short` preset, 32 envs, the `demo` TRPO preset)
compiles two programs from an empty cache: the fused TRPO iteration and the deterministic evaluation (16
scenes). Each `--flags` value (XLA flags without their leading "--", space-separated; "" for none) runs in a
fresh process with no persistent compilation cache, in turn, `--repeats` times (interleaved, so that a slow
spell of a shared machine hits every setting alike). A process reports: import, env build, the iteration's
compile (its first call minus the median of three more) and run, the evaluation's compile and run. Printed: a
table of medians over repeats with the machine; written: every process's figures to `--out` (which must not
exist).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path


def child() -> dict:
    """One process's figures (the caller sets XLA_FLAGS)."""
    t0 = time.perf_counter()
    import jax

    from mjx_grasp import make_env
    from train import sharding, trpo

    out = {"import_s": time.perf_counter() - t0}
    t0 = time.perf_counter()
    env = make_env(("drill",), contacts=True, preset="short", num_envs=32)
    eval_env = make_env(("drill",), contacts=True, preset="short", num_envs=16)
    out["env_s"] = time.perf_counter() - t0
    config = trpo.PRESETS["demo"]
    state = jax.device_put(trpo.init_state(env, config), jax.devices()[0])
    mesh = sharding.make_mesh(1)
    senv, sstate = sharding.shard_env(env, mesh), sharding.replicate(state, mesh)

    def timed(fn) -> float:
        t = time.perf_counter()
        jax.block_until_ready(fn())
        return time.perf_counter() - t

    def iteration():
        return trpo.run_iterations(senv, config, sstate, 1)

    def evaluation():
        return trpo.evaluate(eval_env, trpo.select_run(state, 0), key=jax.random.PRNGKey(0), deterministic=True)

    first = timed(iteration)
    out["iteration_s"] = statistics.median(timed(iteration) for _ in range(3))
    out["iteration_compile_s"] = first - out["iteration_s"]
    first = timed(evaluation)
    out["eval_s"] = timed(evaluation)
    out["eval_compile_s"] = first - out["eval_s"]
    return out


def xla_flags(setting: str) -> str:
    """The XLA_FLAGS string of a `--flags` value: each flag with its leading "--"."""
    return " ".join("--" + f.lstrip("-") for f in setting.split())


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--flags", nargs="+", default=[""],
                   help='settings to compare: XLA flags without their leading "--", space-separated ("" for none)')
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--out", default=None, help="JSON of every process's figures (must not exist)")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.child:
        print(json.dumps(child()), flush=True)
        return []
    if a.repeats < 1:
        p.error("--repeats must be >= 1")
    if a.out and Path(a.out).exists():
        p.error(f"--out {a.out} exists: choose another file")
    runs = []
    for r in range(a.repeats):
        for flags in a.flags:
            env = {**os.environ, "XLA_FLAGS": xla_flags(flags), "JAX_PLATFORMS": "cpu"}
            env.pop("JAX_COMPILATION_CACHE_DIR", None)
            proc = subprocess.run([sys.executable, "-m", "benchmarks.probes.compile_probe", "--child"], env=env,
                                  capture_output=True, text=True)
            if proc.returncode:
                sys.exit(f"error: the process with XLA_FLAGS={flags!r} failed:\n{proc.stderr[-2000:]}")
            runs.append({"flags": flags, "repeat": r, **json.loads(proc.stdout.strip().splitlines()[-1])})
            print(f"repeat {r} flags {flags!r}: {runs[-1]}", flush=True)
    keys = ("iteration_compile_s", "iteration_s", "eval_compile_s", "eval_s")
    print(f"\nmachine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores | medians of "
          f"{a.repeats} process(es)\n| XLA_FLAGS | " + " | ".join(keys) + " |\n| --- |" + " ---: |" * len(keys))
    for flags in a.flags:
        mine = [x for x in runs if x["flags"] == flags]
        print(f"| {flags or '(none)'} | " + " | ".join(f"{statistics.median(x[k] for x in mine):.2f}" for k in keys)
              + " |")
    if a.out:
        Path(a.out).write_text(json.dumps({"machine": platform.processor() or platform.machine(),
                                           "cores": os.cpu_count(), "runs": runs}, indent=1))
    return runs


if __name__ == "__main__":
    main()
