"""What the brax adapter (mjx_grasp/brax_env.py) costs: env-steps/s of the natively batched env against the
one-scene adapter vmapped by brax's training wrappers, same object, batch and physics, side by side.

    python benchmarks/adapter_throughput.py --objects drill --batch-sizes 1024 4096 --out runs/adapter.json
    python benchmarks/adapter_throughput.py --tiny          # CPU smoke size

Rows per object and batch:
- ``native``: ``GraspEnv.step`` on the whole batch (a scalar time counter; the drop test behind a real branch);
- ``adapter-vmap``: ``jax.vmap(BraxGraspEnv.step)``;
- ``adapter-brax``: ``brax.envs.training.wrap(adapter)`` (VmapWrapper + EpisodeWrapper + AutoResetWrapper), what
  brax's PPO steps.
Two modes: ``steady`` times control steps that never reach the drop test (the episode is set longer than the
measurement), ``episode`` times whole episodes of ``--episode-preset`` (the drop test included, once an episode).
Random actions in [-1, 1]; the median of ``--repeats`` timed calls after a warm-up. Prints a Markdown table
naming the device; ``--out`` writes JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import jax
import numpy as np

_ROOT = Path(__file__).resolve().parents[1]
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))

from brax.envs.wrappers import training as brax_wrappers  # noqa: E402

from mjx_grasp import acting, brax_env, env as env_lib  # noqa: E402

VARIANTS = ("native", "adapter-vmap", "adapter-brax")


def device_description() -> str:
    d = jax.devices()[0]
    return f"{d.platform}:{getattr(d, 'device_kind', d)} x{jax.device_count()}"


def _stepper(variant: str, name: str, batch: int, preset: str, overrides: dict):
    """(reset(key) -> state, the batched env (its ``step(state, action [B, 4])``), episode length) of a variant."""
    if variant == "native":
        env = env_lib.make_env((name,), preset=preset, num_envs=batch, **overrides)
        return env.reset, env, env.episode_length
    adapter = brax_env.make_brax_env(name, preset=preset, **overrides)
    if variant == "adapter-vmap":
        return (lambda key: jax.vmap(adapter.reset)(jax.random.split(key, batch)),
                brax_wrappers.VmapWrapper(adapter), adapter.episode_length)
    wrapped = brax_wrappers.wrap(adapter, episode_length=adapter.episode_length)
    return lambda key: wrapped.reset(jax.random.split(key, batch)), wrapped, adapter.episode_length


def bench(variant: str, name: str, batch: int, mode: str, steps: int, repeats: int, preset: str,
          overrides: dict) -> dict:
    if mode == "steady":
        overrides = {**overrides, "episode_steps": 10**9}
    reset, env, T = _stepper(variant, name, batch, preset, overrides)
    n = steps if mode == "steady" else T

    def run(state, key):
        keys = jax.random.split(key, n)
        act = lambda s, t: (jax.random.uniform(keys[t], (batch, 4), minval=-1.0, maxval=1.0), ())
        u = acting.generate_unroll(env, state, act, n, record=False)
        return u.final, (u.sums["return"], u.sums["success"].sum())   # held: scene-steps with success 1

    state = jax.jit(reset)(jax.random.PRNGKey(0))
    jax.block_until_ready(state)
    t0 = time.perf_counter()
    compiled = jax.jit(run).lower(state, jax.random.PRNGKey(1)).compile()
    compile_s = time.perf_counter() - t0
    fresh = state   # episode mode restarts from the reset state each call (the native env does not auto-reset)
    state, (r, _) = compiled(fresh if mode == "episode" else state, jax.random.PRNGKey(1))   # warm-up
    jax.block_until_ready(r)
    times = []
    for i in range(repeats):
        t0 = time.perf_counter()
        state, (r, held) = compiled(fresh if mode == "episode" else state, jax.random.PRNGKey(2 + i))
        jax.block_until_ready(r)
        times.append(time.perf_counter() - t0)
    if not np.all(np.isfinite(np.asarray(r))):
        raise RuntimeError(f"non-finite rewards: {variant} {name} batch {batch}")
    t = statistics.median(times)
    return {"variant": variant, "object": name, "batch": batch, "mode": mode, "steps_a_call": n,
            "episode_length": T if mode == "episode" else None, "env_steps_per_s": batch * n / t,
            "call_s": t, "compile_s": compile_s, "held": float(np.asarray(held).sum())}


def table(rows: list[dict]) -> str:
    lines = ["| variant | object | batch | mode | steps a call | env-steps/s | vs native | compile s |",
             "| --- | --- | ---: | --- | ---: | ---: | ---: | ---: |"]
    for r in rows:
        base = next((x for x in rows if x["variant"] == "native" and x["object"] == r["object"]
                     and x["batch"] == r["batch"] and x["mode"] == r["mode"]), None)
        ratio = f"{r['env_steps_per_s'] / base['env_steps_per_s']:.2f}x" if base else "-"
        lines.append(f"| {r['variant']} | {r['object']} | {r['batch']:,} | {r['mode']} | {r['steps_a_call']} | "
                     f"{r['env_steps_per_s']:,.0f} | {ratio} | {r['compile_s']:.1f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--objects", nargs="+", default=["drill"])
    p.add_argument("--batch-sizes", nargs="+", type=int, default=[1024, 4096])
    p.add_argument("--steps", type=int, default=50, help="control steps a timed call (steady mode)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--modes", nargs="+", default=["steady", "episode"], choices=("steady", "episode"))
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    p.add_argument("--preset", default="paper", help="env preset of the steady mode (solver, physics step)")
    p.add_argument("--episode-preset", default="short", help="env preset of the episode mode (its T)")
    p.add_argument("--tiny", action="store_true", help="CPU smoke size")
    p.add_argument("--out", default=None, help="JSON output path")
    a = p.parse_args(argv)
    if a.tiny:
        a.batch_sizes, a.steps, a.repeats, a.episode_preset = [4], 4, 1, "tiny"
    header = (f"device: {device_description()} | host: {platform.node()} {os.cpu_count()} cores | "
              f"jax {jax.__version__} | python {sys.version.split()[0]}")
    print(header, flush=True)
    rows = []
    for name in a.objects:
        for b in a.batch_sizes:
            for mode in a.modes:
                for v in a.variants:
                    preset = a.preset if mode == "steady" else a.episode_preset
                    try:
                        rows.append(bench(v, name, b, mode, a.steps, a.repeats, preset, {}))
                    except Exception as e:  # out of memory at the largest batch: record and go on
                        print(f"{v} {name} batch {b} {mode}: failed: {type(e).__name__}: {str(e)[:200]}", flush=True)
                        continue
                    print(table(rows).splitlines()[-1], flush=True)
    print()
    print(header)
    print(table(rows))
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(json.dumps({"header": header, "rows": rows}, indent=1))
    return rows


if __name__ == "__main__":
    main()
