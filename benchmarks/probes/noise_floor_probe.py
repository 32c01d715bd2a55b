# One-off (2026-12-14): the tape's paper-episode noise floor. Every pair collided, each object started JITTER m
# further along x, against the per-scene outcomes of an earlier
# `python benchmarks/cull_fidelity.py --objects tape --max-pairs 48 --preset paper --torques 1 --out REF.json`:
#   python -m benchmarks.probes.noise_floor_probe --reference results/ablation/2026-12-14-cpu-cull48-tape-paper.json \
#     --out OUT.json
# It made results/ablation/2026-12-14-cpu-tape-paper-noise-floor.json (2-core CPU, 519 s). Today
# `cull_fidelity.py --jitter 1e-6` measures the same floor inside one run; this probe compares against a stored run.
# Public APIs only (mjx_grasp.make_env, mjx_grasp.pregrasps); it writes only --out (never the stored record).
"""Noise floor of drop-test outcomes: how many flip when every object starts 1 um further along x."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import mjx_grasp
from mjx_grasp import acting, pregrasps
from mjx_grasp.scene import SceneConfig


def moved_outcomes(name: str, preset: str, ids: np.ndarray, action: tuple, jitter: float) -> tuple[np.ndarray, float]:
    """Held (bool ``[len(ids)]``) of one constant-action episode from each pre-grasp ``ids``, every pair collided
    (``SceneConfig(max_pairs=0)``), each object moved ``jitter`` m along x at reset; and the seconds it took."""
    env = mjx_grasp.make_env((name,), contacts=True, preset=preset, num_envs=len(ids), pregrasp_ids=[ids],
                             scene=SceneConfig(max_pairs=0))
    a = jnp.broadcast_to(jnp.asarray(action, jnp.float32), (len(ids), 4))
    x = env.scenes[0].idx.object_qpos                      # the object's free-joint x in qpos

    def run(key):
        s = env.reset(key)
        d = s.pipeline_state[0]
        s = s.replace(pipeline_state=(d.replace(qpos=d.qpos.at[:, x].add(jitter)),))
        return acting.generate_unroll(env, s, lambda s, t: (a, ()), env.episode_length, record=False
                                      ).final.metrics["success"]

    compiled = jax.jit(run).lower(jax.random.PRNGKey(0)).compile()
    t0 = time.perf_counter()
    held = np.asarray(jax.block_until_ready(compiled(jax.random.PRNGKey(0)))) > 0.5
    return held, time.perf_counter() - t0


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--reference", type=Path, required=True, help="a cull_fidelity.py JSON with per-scene outcomes")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--object", default="tape")
    p.add_argument("--preset", default="paper")
    p.add_argument("--torque", type=float, default=1.0, help="closing torque of the three fingers (spread 0)")
    p.add_argument("--jitter", type=float, default=1e-6, help="m along x")
    p.add_argument("--num", type=int, default=None, help="first N test pre-grasps only (a smoke run)")
    a = p.parse_args(argv)
    if a.out.exists():
        raise SystemExit(f"error: {a.out} exists: pick a new file (a stored record is never overwritten)")
    ref = json.loads(a.reference.read_text())["rows"][0]["per_scene"]
    ids = pregrasps.load(a.object).split("test")[: a.num]
    full, cull = np.array(ref["held_full"])[: len(ids)], np.array(ref["held_cull"])[: len(ids)]
    moved, seconds = moved_outcomes(a.object, a.preset, ids, (a.torque, a.torque, a.torque, 0.0), a.jitter)
    out = {"jitter_m": a.jitter, "held_moved": float(moved.mean()),
           "agree_full_vs_moved": float((full == moved).mean()),
           "agree_cull_vs_moved": float((cull == moved).mean()), "seconds": seconds,
           "reference": str(a.reference), "preset": a.preset, "n": len(ids),
           "held_full_jittered": moved.tolist()}
    print({k: v for k, v in out.items() if k != "held_full_jittered"})
    a.out.write_text(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
