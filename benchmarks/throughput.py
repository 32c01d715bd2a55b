"""Environment throughput: MJX (batched, jitted) vs C MuJoCo's ``mujoco.rollout`` on all host cores.

One env step = one 10 ms control step: all physics substeps + contact-force extraction + reward + observation.
Reported per object, batch size and observation variant: env-steps/s, physics steps/s, compile time of the
stepping function, device memory: the compiled program's own (arguments + outputs + temporaries) and the
process's peak so far (GPU only; it never resets, so a row can inherit an earlier row's peak). In the same run, the same scene (same model and solver
settings, the same pre-grasp starts, constant closing torques) in C MuJoCo's multi-threaded ``rollout``: physics
only (no force extraction or observation), so the ratio flatters C slightly.

    python benchmarks/throughput.py --objects all --batch-sizes 1024 4096 16384 65536
    python benchmarks/throughput.py --objects all --impls jax warp --batch-sizes 65536   # MJX-JAX vs MJX-warp
    python benchmarks/throughput.py --tiny          # CPU smoke test (used by tests/test_benchmarks.py)

Prints a Markdown table and writes JSON (``--out``). Measured steps never reach the drop test (the episode is
configured longer than the measurement), so every step costs the same.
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
import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from mjx_grasp import (OBJECTS, acting, backend, broadphase, env as env_lib, objects as objects_lib,
                       pregrasps as pregrasps_lib)
from mjx_grasp.backend import WarpSizes
from mjx_grasp.scene import SceneConfig


def device_description() -> str:
    d = jax.devices()[0]
    return f"{d.platform}:{getattr(d, 'device_kind', d)} x{jax.device_count()}"


def _grasps(name: str) -> pregrasps_lib.PregraspSet:
    try:
        return pregrasps_lib.load(name)
    except FileNotFoundError:
        return pregrasps_lib.handmade(objects_lib.load(name))


def peak_memory_bytes() -> int | None:
    """The process's peak device memory so far (never reset: later rows of a run inherit earlier peaks)."""
    stats = jax.devices()[0].memory_stats() or {}
    return stats.get("peak_bytes_in_use")


def program_memory_bytes(compiled) -> int | None:
    """What one compiled program needs: arguments + outputs + temporaries, less donated (aliased) buffers."""
    try:
        m = compiled.memory_analysis()
        return int(m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes
                   - m.alias_size_in_bytes)
    except Exception:  # not every backend reports it
        return None


def bench_mjx(name: str, batch: int, contacts: bool, steps: int, repeats: int, overrides: dict) -> dict:
    env = env_lib.make_env((name,), contacts=contacts, preset="paper", num_envs=batch,
                           episode_steps=10**9, pregrasps=[_grasps(name)], **overrides)

    def run(state, key):
        keys = jax.random.split(key, steps)
        act = lambda s, t: (jax.random.uniform(keys[t], (batch, env.action_size), minval=-1.0, maxval=1.0), ())
        u = acting.generate_unroll(env, state, act, steps, record=False)
        # per scene: the episode's return; the share of its steps in which the cull was not exact
        return u.final, (u.sums["return"], u.sums["broadphase_overflow"] / steps)

    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    jax.block_until_ready(state)
    t0 = time.perf_counter()
    compiled = jax.jit(run, donate_argnums=0).lower(state, jax.random.PRNGKey(1)).compile()
    compile_s = time.perf_counter() - t0
    state, (r, over) = compiled(state, jax.random.PRNGKey(1))  # warm-up
    jax.block_until_ready(r)
    times, overflow = [], [float(np.mean(over))]
    for i in range(repeats):
        t0 = time.perf_counter()
        state, (r, over) = compiled(state, jax.random.PRNGKey(2 + i))
        jax.block_until_ready(r)
        times.append(time.perf_counter() - t0)
        overflow.append(float(np.mean(over)))
    if not np.all(np.isfinite(np.asarray(r))):
        raise RuntimeError(f"non-finite rewards in the benchmark of {name} at batch {batch}")
    t = statistics.median(times)
    sps = batch * steps / t
    k = broadphase.max_pairs(env.scenes[0].mj_model) if env.cfg.impl == "jax" else -1
    engine = "mjx-warp" if env.cfg.impl == "warp" else "mjx" if k < 1 else f"mjx, max_pairs {k}"
    return {
        "engine": engine, "impl": env.cfg.impl, "object": name, "batch": batch, "contacts": contacts,
        "env_steps_per_s": sps, "physics_steps_per_s": sps * env.scenes[0].substeps,
        "compile_s": compile_s, "peak_mem_bytes": peak_memory_bytes(),
        "program_mem_bytes": program_memory_bytes(compiled),
        "unstable_frac": float(np.asarray(state.metrics["unstable"]).mean()),
        # scene-control-steps of every timed call in which the broad-phase cull was not exact
        "broadphase_overflow_frac": float(np.mean(overflow)),
        "max_pairs": k,
        "warp_rows": env.scenes[0].backend.njmax if env.cfg.impl == "warp" else None,
        "substeps": env.scenes[0].substeps, "solver_iterations": env.cfg.scene.solver_iterations,
        "ls_iterations": env.cfg.scene.ls_iterations,
    }


def bench_c(name: str, batch: int, steps: int, nthread: int, overrides: dict) -> dict:
    """The same scene stepped by C MuJoCo's thread-pooled rollout (physics only), constant closing torques."""
    env = env_lib.make_env((name,), contacts=True, preset="paper", num_envs=1, episode_steps=10**9,
                           pregrasps=[_grasps(name)], **overrides)
    s = env.scenes[0]
    m, substeps = s.mj_model, s.substeps
    grasps = s.grasps
    pos, quat = grasps.object_pose_in_hand()
    d = mujoco.MjData(m)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    states = []
    for i in range(batch):
        j = i % len(grasps)
        mujoco.mj_resetData(m, d)
        d.qpos[s.idx.spread_qpos] = grasps.spread[j]
        d.qpos[s.idx.object_qpos:s.idx.object_qpos + 3] = pos[j]
        d.qpos[s.idx.object_qpos + 3:s.idx.object_qpos + 7] = quat[j]
        st = np.empty(mujoco.mj_stateSize(m, spec))
        mujoco.mj_getState(m, d, st, spec)
        states.append(st)
    initial = np.stack(states)
    nstep = steps * substeps
    control = np.tile(np.array([0.6, 0.6, 0.6, 0.0]), (batch, nstep, 1))
    datas = [mujoco.MjData(m) for _ in range(nthread)]
    with mj_rollout.Rollout(nthread=nthread) as r:
        r.rollout(m, datas, initial[:1], control[:1, :10])  # warm-up
        t0 = time.perf_counter()
        r.rollout(m, datas, initial, control)
        t = time.perf_counter() - t0
    pps = batch * nstep / t
    return {"engine": f"c-rollout-{nthread}t", "object": name, "batch": batch, "contacts": False,
            "env_steps_per_s": pps / substeps, "physics_steps_per_s": pps, "compile_s": 0.0, "peak_mem_bytes": None,
            "program_mem_bytes": None, "unstable_frac": float("nan"), "substeps": substeps,
            "solver_iterations": env.cfg.scene.solver_iterations, "ls_iterations": env.cfg.scene.ls_iterations}


def table(rows: list[dict]) -> str:
    lines = ["| engine | object | batch | contacts obs | env-steps/s | physics steps/s | compile s | program MiB "
             "| process peak MiB | broad-phase overflow % |", "| --- | --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: |"]

    def pct(x: float | None) -> str:
        return "-" if x is None else f"{100 * x:.2f}"

    def mib(b: int | None) -> str:
        return "-" if b is None else f"{b / 2**20:,.1f}" if b < 10 * 2**20 else f"{b / 2**20:,.0f}"

    for r in rows:
        lines.append(f"| {r['engine']} | {r['object']} | {r['batch']:,} | {'yes' if r['contacts'] else 'no'} | "
                     f"{r['env_steps_per_s']:,.0f} | {r['physics_steps_per_s']:,.0f} | {r['compile_s']:.1f} | "
                     f"{mib(r.get('program_mem_bytes'))} | {mib(r['peak_mem_bytes'])} | "
                     f"{pct(r.get('broadphase_overflow_frac'))} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--objects", nargs="+", default=["drill"], help="names or 'all'")
    p.add_argument("--batch-sizes", nargs="+", type=int, default=[1024, 4096, 16384])
    p.add_argument("--steps", type=int, default=100, help="control steps per timed call")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--contacts", choices=["yes", "no", "both"], default="yes")
    p.add_argument("--c-batch", type=int, default=None, help="C rollout batch (default: 4 x threads x 16)")
    p.add_argument("--c-steps", type=int, default=None, help="C rollout control steps (default: --steps)")
    p.add_argument("--threads", type=int, default=os.cpu_count())
    p.add_argument("--no-c", action="store_true")
    p.add_argument("--solver-iterations", type=int, default=None)
    p.add_argument("--ls-iterations", type=int, default=None)
    p.add_argument("--timestep", type=float, default=None, help="physics step, s (substeps = 10 ms / timestep)")
    p.add_argument("--max-pairs", type=int, default=None,
                   help="SceneConfig.max_pairs: MJX broad-phase cull (mjx_grasp/broadphase.py): 0 every pair, "
                        "-1 (default) the object's validated value")
    p.add_argument("--impls", nargs="+", default=["jax"], choices=backend.IMPLS,
                   help="MJX implementations to time (warp: MuJoCo Warp, needs warp-lang)")
    p.add_argument("--warp-contacts", type=int, default=None, help="WarpSizes.contacts (0: the scene's pairs)")
    p.add_argument("--warp-rows", type=int, default=None,
                   help="WarpSizes.rows (0 or unset: the object's validated count, backend.VALIDATED_WARP_ROWS)")
    p.add_argument("--tiny", action="store_true", help="CPU smoke size")
    p.add_argument("--out", default=None, help="JSON output path")
    a = p.parse_args(argv)
    names = list(OBJECTS) if a.objects == ["all"] else a.objects
    if a.tiny:
        a.batch_sizes, a.steps, a.repeats, a.c_batch, a.c_steps = [2], 2, 1, 2, 2
    # The scene and warp-buffer flags as typed sub-configs (make_env's scene= / warp=), defaults where not given.
    scene = {k: v for k, v in (("solver_iterations", a.solver_iterations), ("ls_iterations", a.ls_iterations),
                               ("timestep", a.timestep), ("max_pairs", a.max_pairs)) if v is not None}
    warp = {k: v for k, v in (("contacts", a.warp_contacts), ("rows", a.warp_rows)) if v is not None}
    overrides = {"scene": SceneConfig(**scene), "warp": WarpSizes(**warp)}
    variants = {"yes": [True], "no": [False], "both": [True, False]}[a.contacts]
    header = (f"device: {device_description()} | host: {platform.node()} {os.cpu_count()} cores | "
              f"jax {jax.__version__} | mujoco {mujoco.__version__} | python {sys.version.split()[0]}")
    print(header, flush=True)
    rows = []
    for name in names:
        for impl in a.impls:
            for b in a.batch_sizes:
                for c in variants:
                    try:
                        rows.append(bench_mjx(name, b, c, a.steps, a.repeats, {**overrides, "impl": impl}))
                    except Exception as e:  # out of memory at the largest batch: record and go on
                        print(f"mjx-{impl} {name} batch {b}: failed: {type(e).__name__}: {str(e)[:200]}", flush=True)
                        continue
                    print(table(rows[-1:]).splitlines()[-1], flush=True)
        if not a.no_c:
            cb = a.c_batch or 4 * a.threads * 16
            rows.append(bench_c(name, cb, a.c_steps or a.steps, a.threads, overrides))
            print(table(rows[-1:]).splitlines()[-1], flush=True)
    print()
    print(header)
    print(table(rows))
    for name in names:
        c = next((r for r in rows if r["object"] == name and r["engine"].startswith("c-")), None)
        for impl in a.impls:
            best = max((r for r in rows if r["object"] == name and r.get("impl") == impl and r["contacts"]),
                       key=lambda r: r["env_steps_per_s"], default=None)
            if best and c:
                print(f"{name}: best MJX-{impl} {best['env_steps_per_s']:,.0f} env-steps/s at batch {best['batch']:,}"
                      f" = {best['physics_steps_per_s'] / c['physics_steps_per_s']:.1f}x C rollout ({c['engine']})")
    if a.out:
        write_results(a.out, header, rows)
    return rows


def write_results(path: str | os.PathLike, header: str, rows: list[dict]) -> None:
    """A benchmark's JSON: the machine header and the table's rows."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps({"header": header, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
