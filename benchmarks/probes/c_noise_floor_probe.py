# One-off (2026-12-17, issue 21 section 5): the C MuJoCo noise floor of the physics-step comparison. The same
# full-torque CT episode and drop test as `benchmarks/solver_fidelity.py` (its `setting_config` and
# `pose_outcomes`), on each object's first --num test pre-grasps, once as stored and once with every object
# started --jitter m further along x (hand frame = world frame):
#   python -m benchmarks.probes.c_noise_floor_probe --objects all --num 150 --steps 1000 --setting 2/4:sub5 \
#     --out OUT.json
# It made results/fidelity/substeps_noise_floor_test_T1000.json. Smoke run: --objects drill --num 2 --steps 5.
# Imports benchmarks/solver_fidelity.py (a benchmark, not the library): if its C episode moves into mjx_grasp,
# point the two names below at it. Writes only --out, which must not exist.
"""Noise floor of C MuJoCo CT outcomes: how many flip when every object starts 1 um further along x."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from benchmarks.solver_fidelity import pose_outcomes, setting_config
from mjx_grasp import OBJECTS, env as env_lib, pregrasps, scene


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--objects", nargs="+", default=["all"])
    p.add_argument("--num", type=int, default=150, help="first N test pre-grasps an object")
    p.add_argument("--steps", type=int, default=1000, help="closing control steps (10 ms) before the drop test")
    p.add_argument("--setting", default="2/4:sub5", help="solver_fidelity.py setting (default: the 2 ms step)")
    p.add_argument("--jitter", type=float, default=1e-6, help="m along x")
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args(argv)
    if a.out.exists():
        raise SystemExit(f"error: {a.out} exists: pick a new file (a stored record is never overwritten)")
    names = list(OBJECTS) if a.objects == ["all"] else a.objects
    env_cfg = env_lib.make_config("paper")
    cfg = setting_config(a.setting, scene.SceneConfig())
    action = np.array([1.0, 1.0, 1.0, 0.0])
    out = {"setting": a.setting, "jitter_m": a.jitter, "steps": a.steps, "split": "test", "objects": {}}
    print("| object | pre-grasps | held % | held, moved % | agree % | flipped ids | s |")
    print("| --- | ---: | ---: | ---: | ---: | --- | ---: |")
    for name in names:
        grasps = pregrasps.load(name)
        ids = np.asarray(grasps.split("test")[: a.num], np.int64)
        pos, quat = grasps.object_pose_in_hand()
        pos, quat, spread = pos[ids], quat[ids], np.asarray(grasps.spread)[ids]
        t0 = time.perf_counter()
        held = pose_outcomes(name, cfg, pos, quat, spread, a.steps, action, env_cfg)["held"]
        moved = pose_outcomes(name, cfg, pos + np.array([a.jitter, 0.0, 0.0]), quat, spread, a.steps, action,
                              env_cfg)["held"]
        agree = held == moved
        row = {"n": len(ids), "held": float(held.mean()), "held_moved": float(moved.mean()),
               "agree": float(agree.mean()), "flipped": ids[~agree].tolist(), "seconds": time.perf_counter() - t0,
               "held_per_scene": held.tolist(), "held_moved_per_scene": moved.tolist()}
        out["objects"][name] = row
        print(f"| {name} | {row['n']} | {100 * row['held']:.1f} | {100 * row['held_moved']:.1f} | "
              f"{100 * row['agree']:.1f} | {row['flipped']} | {row['seconds']:.1f} |", flush=True)
    a.out.write_text(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
