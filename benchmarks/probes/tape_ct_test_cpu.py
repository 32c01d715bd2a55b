"""Tape CT on the test split with the action the H200 grid search chose (the GPU call ran out before its test).

One-off (2026-12-13). Run from the repository root:

    python -m benchmarks.probes.tape_ct_test_cpu OUT.json [--num N] [--preset paper]

It made results/baselines/gpu-2026-12-13-h200/tape_ct_test_cpu.json (2-core CPU, 587 s; at the 2 ms physics step
of that date). Public APIs only (mjx_grasp.baselines, mjx_grasp.pregrasps).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax

from mjx_grasp import baselines, pregrasps
from mjx_grasp.scene import SceneConfig

ACTION = (1.0, 1.0, 1.0, 0.0)   # grid (flex 1.0, spread 0.0): best on train, 194/350 (the H200 baselines_tape.log)


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("out", type=Path)
    p.add_argument("--num", type=int, default=None, help="first N test pre-grasps only (a smoke run)")
    p.add_argument("--preset", default="paper")
    p.add_argument("--jax-cache", default=".jax_cache", help="persistent compilation cache ('' for none)")
    a = p.parse_args(argv)
    if a.out.exists():
        raise SystemExit(f"error: {a.out} exists: pick a new file (a stored record is never overwritten)")
    if a.jax_cache:
        jax.config.update("jax_compilation_cache_dir", str(Path(a.jax_cache).resolve()))
    pset = pregrasps.load("tape")
    ids = pset.split("test")[: a.num]
    t0 = time.perf_counter()
    # The scene of that date: twelve wedge mesh assets (shared since the fourth session) and every pair collided
    # (the tape is culled to 48 pairs since 2026-12-14); the tape's 2 ms step is still today's.
    roll = baselines.ConstantTorqueRollout("tape", pset, len(ids), a.preset,
                                           scene=SceneConfig(share_meshes=False, max_pairs=0))
    out = roll(ids, ACTION)
    k, n = int(out["success"].sum()), len(ids)
    lo, hi = baselines.wilson_interval(k, n)
    res = {"object": "tape", "split": "test", "preset": a.preset, "action": ACTION, "k": k, "n": n,
           "pct": 100 * k / n, "ci95": [100 * lo, 100 * hi], "device": str(jax.devices()[0]),
           "wall_s": round(time.perf_counter() - t0, 1),
           "note": "CT action chosen on the train split by the grid search on an H200 (baselines_tape.log); "
                   "its test rollout run here (MJX, same code) because the GPU call ended first"}
    a.out.write_text(json.dumps(res, indent=1))
    print(res)
    return res


if __name__ == "__main__":
    main()
