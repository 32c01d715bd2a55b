"""Data-parallel scaling of a TRPO iteration over 1, 2, 4, 8 devices (train/sharding.py).

For each mesh size n (up to `jax.device_count()`): the fused iteration (rollout + update) with the env batch
split over n devices and the learner state replicated; compile time, median iteration time, env-steps/s (drop
test included, as benchmarks/train_speed.py counts them), speed-up and parallel efficiency against 1 device,
and the largest difference of the first iteration's episode return from the 1-device one (same seed: round-off
only). Strong scaling (`--mode strong`, the default) keeps the total batch B; weak scaling keeps B / n.

    python benchmarks/scaling.py --objects drill --preset paper --num-envs 8192          # one 8-GPU host
    python benchmarks/scaling.py --mode weak --num-envs 4096                              # 4096 envs a GPU
    XLA_FLAGS=--xla_force_host_platform_device_count=4 python benchmarks/scaling.py --tiny   # CPU smoke test

On a CPU the forced host devices share the same cores: the table then checks the code path and the agreement
of the results, not a speed-up. Prints a Markdown table and writes JSON (``--out``).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

from train import sharding, trpo


def make_env(kind: str, objects: list[str], preset: str, contacts: bool, num_envs: int) -> Any:
    """The grasp env (MJX) or the toy point-mass env, with `num_envs` envs in all."""
    if kind == "toy":
        from train.toy_env import PointMassEnv

        return PointMassEnv(num_envs=num_envs, episode_length=50)
    from mjx_grasp import make_env as make_grasp_env

    return make_grasp_env(tuple(objects), contacts=contacts, preset=preset, num_envs=num_envs)


def env_steps(env: Any) -> int:
    """Env steps an iteration: B x (T + both drop-test phases, if the env has them)."""
    cfg = getattr(env, "cfg", None)
    return env.num_envs * (env.episode_length + 2 * getattr(cfg, "drop_steps", 0))


def peak_memory_bytes(mesh: jax.sharding.Mesh) -> int | None:
    """Largest peak memory of the mesh's devices (None where the backend does not say, e.g. CPU)."""
    peaks = [(d.memory_stats() or {}).get("peak_bytes_in_use") for d in mesh.devices.flat]
    return max(peaks) if all(p is not None for p in peaks) else None


def bench(env: Any, config: trpo.TRPOConfig, n: int, repeats: int, seed: int) -> dict:
    """Compile and time `run_iterations(..., 1)` on a mesh of n devices."""
    mesh = sharding.make_mesh(n)
    senv = sharding.shard_env(env, mesh)
    state = sharding.replicate(trpo.init_state(env, config, 1, seed), mesh)
    t0 = time.perf_counter()
    compiled = trpo.run_iterations.lower(senv, config, state, 1).compile()
    compile_s = time.perf_counter() - t0
    # First call from the fresh state: its metrics are compared across mesh sizes.
    state, metrics = compiled(state)
    first_return = np.asarray(jax.device_get(metrics["episode_return"]))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        state, metrics = compiled(state)
        jax.block_until_ready((state, metrics))
        times.append(time.perf_counter() - t0)
    t = statistics.median(times)
    return {"devices": n, "num_envs": env.num_envs, "envs_per_device": env.num_envs // n, "compile_s": compile_s,
            "iteration_s": t, "env_steps_per_s": env_steps(env) / t, "first_return": float(first_return.mean()),
            "peak_mem_bytes": peak_memory_bytes(mesh)}


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", choices=("grasp", "toy"), default="grasp")
    p.add_argument("--objects", nargs="+", default=["drill"])
    p.add_argument("--preset", default="paper")
    p.add_argument("--contacts", action=argparse.BooleanOptionalAction, default=True)
    p.add_argument("--num-envs", type=int, default=4096, help="total batch (strong) or batch a device (weak)")
    p.add_argument("--mode", choices=("strong", "weak"), default="strong")
    p.add_argument("--devices", type=int, nargs="+", default=None, help="mesh sizes (default 1 2 4 8, <= count)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tiny", action="store_true", help="CPU smoke test: tiny preset, a few envs a device")
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    if a.tiny:
        a.preset, a.objects, a.repeats, a.num_envs = "tiny", ["donut"], 1, 8 if a.mode == "strong" else 2
    sizes = a.devices or [n for n in (1, 2, 4, 8) if n <= jax.device_count()]
    config = trpo.PRESETS["baselines"]
    d = jax.devices()[0]
    what = f"grasp env {'+'.join(a.objects)} {a.preset}" if a.env == "grasp" else "toy env"
    header = (f"devices: {jax.device_count()} x {d.platform}:{getattr(d, 'device_kind', d)} | jax {jax.__version__} "
              f"| {what} | {a.mode} scaling, B = {a.num_envs}{' a device' if a.mode == 'weak' else ''}")
    print(header, flush=True)
    rows, envs = [], {}
    for n in sizes:
        batch = a.num_envs * (n if a.mode == "weak" else 1)
        try:
            sharding.check_layout(batch, n, parts=len(a.objects) if a.env == "grasp" else 1)
        except ValueError as e:
            print(f"skipping {n} devices: {e}", flush=True)
            continue
        if batch not in envs:  # strong scaling: one env (one set of device arrays) for every mesh size
            envs[batch] = make_env(a.env, a.objects, a.preset, a.contacts, batch)
        rows.append(bench(envs[batch], config, n, a.repeats, a.seed))
        print(f"  {n} device(s): {rows[-1]['iteration_s']:.3f} s an iteration", flush=True)
    base = next((r for r in rows if r["devices"] == 1), None)
    print("| devices | B | B a device | iteration s | env-steps/s | speed-up | efficiency | compile s "
          "| max abs diff of return vs 1 device | peak mem MiB a device |")
    print("| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for r in rows:
        if base is not None:
            # Strong: time ratio; weak: throughput ratio (more work an iteration). Efficiency = speed-up / n.
            r["speedup"] = (base["iteration_s"] / r["iteration_s"] if a.mode == "strong"
                            else r["env_steps_per_s"] / base["env_steps_per_s"])
            r["efficiency"] = r["speedup"] / r["devices"]
            r["return_diff"] = abs(r["first_return"] - base["first_return"]) if a.mode == "strong" else None
        fmt = lambda v, f: "-" if v is None else format(v, f)  # noqa: E731
        mem = None if r["peak_mem_bytes"] is None else r["peak_mem_bytes"] / 2**20
        print(f"| {r['devices']} | {r['num_envs']:,} | {r['envs_per_device']:,} | {r['iteration_s']:.3f} "
              f"| {r['env_steps_per_s']:,.0f} | {fmt(r.get('speedup'), '.2f')} | {fmt(r.get('efficiency'), '.2f')} "
              f"| {r['compile_s']:.1f} | {fmt(r.get('return_diff'), '.1e')} | {fmt(mem, ',.0f')} |")
    if a.out:
        Path(a.out).write_text(json.dumps({"header": header, "rows": rows}, indent=1))
    return rows


if __name__ == "__main__":
    main()
