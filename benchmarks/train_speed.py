"""One TRPO iteration on the grasp env, timed piece by piece: rollout, batch preparation (returns, advantages,
observation statistics), policy update (gradient + conjugate gradient + line search), value fit; plus the
fused iteration, compile times, and time to a target train success rate.

    python benchmarks/train_speed.py --objects drill --num-envs 4096 --preset paper --iterations 20 --target 0.5
    python benchmarks/train_speed.py --impl warp --iterations 100 --time-limit 400   # a paper-preset run's wall-clock
    python benchmarks/train_speed.py --tiny         # CPU smoke test

Each piece is jitted on its own for the split (so the split sums to a little more than the fused iteration).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import jax
import numpy as np

from mjx_grasp import make_env
from train import sharding, trpo

from throughput import device_description, peak_memory_bytes  # noqa: E402  (same folder)


def _timed(fn, *args, repeats: int):
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return out, first - statistics.median(times), statistics.median(times)


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--objects", nargs="+", default=["drill"])
    p.add_argument("--num-envs", type=int, default=4096)
    p.add_argument("--preset", default="paper")
    p.add_argument("--contacts", action=argparse.BooleanOptionalAction, default=True)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--iterations", type=int, default=0, help="train this long to measure time to --target")
    p.add_argument("--target", type=float, default=0.5, help="train success rate to reach")
    p.add_argument("--impl", default="jax", help="physics: jax or warp (env.EnvConfig.impl)")
    p.add_argument("--time-limit", type=float, default=None, help="stop the --iterations training after this many s")
    p.add_argument("--tiny", action="store_true")
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    if a.tiny:
        a.num_envs, a.preset, a.repeats, a.objects = 4, "tiny", 1, ["donut"]
    env = make_env(tuple(a.objects), contacts=a.contacts, preset=a.preset, num_envs=a.num_envs, impl=a.impl)
    config = trpo.PRESETS["baselines"]
    state = jax.device_put(trpo.init_state(env, config), jax.devices()[0])
    keys = jax.random.split(jax.random.PRNGKey(0), 3)[None]

    # The fused iteration as trpo.train runs it: run_iterations(..., 1) on the env placed on a 1-device mesh, and
    # first, as a training does (the same program as a training's, so that a training of the same env and config
    # hits its compile cache entry: traced after the pieces below, it compiled to another program).
    mesh = sharding.make_mesh(1)
    _, c_it, t_it = _timed(trpo.run_iterations, sharding.shard_env(env, mesh), config, sharding.replicate(state, mesh),
                           1, repeats=a.repeats)
    roll = jax.jit(trpo.rollout, static_argnums=0)
    prep = jax.jit(trpo.prepare_batch, static_argnums=0)
    upd = jax.jit(trpo.policy_update, static_argnums=0)
    fit = jax.jit(trpo.fit_value, static_argnums=0)
    (traj, _), c_roll, t_roll = _timed(roll, env, state.policy, state.value, state.normaliser, keys[:, 0], keys[:, 1],
                                       repeats=a.repeats)
    (norm, batch, _), c_prep, t_prep = _timed(prep, config, state.normaliser, traj, repeats=a.repeats)
    _, c_upd, t_upd = _timed(upd, config, state.policy, norm, batch, repeats=a.repeats)
    _, c_fit, t_fit = _timed(fit, config, state.value, state.vf_opt_state, norm, batch, keys[:, 2], repeats=a.repeats)
    steps = env.num_envs * (env.episode_length + 2 * env.cfg.drop_steps)
    parts = {"rollout": t_roll, "prepare": t_prep, "policy_update (grad+CG+line search)": t_upd, "value_fit": t_fit}
    total = sum(parts.values())
    header = (f"device: {device_description()} | jax {jax.__version__} | impl {a.impl} | {'+'.join(a.objects)} "
              f"{a.preset} B={env.num_envs} T={env.episode_length} substeps {[s.substeps for s in env.scenes]}")
    print(header)
    print("| piece | s | share | compile s |\n| --- | ---: | ---: | ---: |")
    for (name, t), c in zip(parts.items(), (c_roll, c_prep, c_upd, c_fit)):
        print(f"| {name} | {t:.3f} | {100 * t / total:.1f} % | {c:.1f} |")
    print(f"| fused iteration | {t_it:.3f} | | {c_it:.1f} |")
    print(f"rollout: {steps / t_roll:,.0f} env-steps/s (drop test included); update share of the fused iteration "
          f"{100 * (t_it - t_roll) / t_it:.1f} %; peak memory {peak_memory_bytes()}")
    result = {"header": header, "parts_s": parts, "compile_s": {"rollout": c_roll, "iteration": c_it},
              "iteration_s": t_it, "rollout_env_steps_per_s": steps / t_roll, "peak_mem_bytes": peak_memory_bytes()}
    if a.iterations:
        t0 = time.perf_counter()
        reached = [None]

        def log_fn(i, m):
            if reached[0] is None and float(np.mean(m["success"])) >= a.target:
                reached[0] = (i, time.perf_counter() - t0)
            print(f"iter {i} success {float(np.mean(m['success'])):.3f} return {float(np.mean(m['episode_return'])):.2f}")

        _, history = trpo.train(env, config, iterations=a.iterations, log_fn=log_fn, time_limit_s=a.time_limit)
        done = len(next(iter(history.values()))) if history else 0
        result["time_to_target"] = {"target": a.target, "iteration": reached[0] and reached[0][0],
                                    "wall_s": reached[0] and reached[0][1], "budget_iterations": a.iterations}
        result["training"] = {"iterations_done": done, "wall_s": time.perf_counter() - t0,
                              "success": [float(np.mean(x)) for x in history.get("success", [])]}
        print(f"training: {done} iterations in {result['training']['wall_s']:.1f} s (compile included)")
        print(f"time to train success {a.target}: {result['time_to_target']}")
    if a.out:
        Path(a.out).write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
