"""Does the tight broad phase (``SceneConfig.max_pairs``, mjx_grasp/broadphase.py) change any outcome?

Every test pre-grasp of an object, closed with constant torques and put through the drop test in the env, once
with every pair collided and once culled to K pairs a group; per pre-grasp outcome (held or not), how often the
two agree, how often the cull left out a pair that may touch (the env's ``broadphase_overflow``), and the
wall-clock of each.

    python benchmarks/cull_fidelity.py --objects tape donut --max-pairs 32 --preset short
    python benchmarks/cull_fidelity.py --tiny      # CPU smoke test
"""

from __future__ import annotations

import argparse

import jax
import numpy as np

from backend_fidelity import env_outcomes  # benchmarks/ is on sys.path (script dir or tests)
from throughput import device_description

from mjx_grasp import pregrasps as pregrasps_lib
from mjx_grasp.io import write_json
from mjx_grasp.scene import SceneConfig


def episode(name: str, preset: str, max_pairs: int, ids: np.ndarray, action: tuple,
            jitters: tuple[float, ...] = (0.0,)) -> list[dict]:
    """One constant-torque episode of every scene ``ids`` a ``jitters`` entry (m: every object's start moved along
    x, the noise floor: how many outcomes flip under a change as small as float rounding), one compile for all;
    outcome arrays ``[len(ids)]`` and seconds (`backend_fidelity.env_outcomes`)."""
    runs = env_outcomes(name, ids, action, jitters, contacts=True, preset=preset,
                        scene=SceneConfig(max_pairs=max_pairs))
    return [{"success": r["held"], "unstable": r["unstable"], "overflow": r["overflow"], "seconds": r["seconds"]}
            for r in runs]


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--objects", nargs="+", default=["tape", "donut"])
    p.add_argument("--max-pairs", type=int, default=32)
    p.add_argument("--preset", default="short")
    p.add_argument("--num", type=int, default=None, help="first N test pre-grasps (default: all)")
    p.add_argument("--torques", nargs="+", type=float, default=[1.0, 0.5],
                   help="constant closing torques (fraction of the maximum, all three fingers; spread 0)")
    p.add_argument("--jitter", type=float, default=0.0,
                   help="also run every pair with the objects moved by this much (m): the outcomes' noise floor")
    p.add_argument("--tiny", action="store_true")
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    torques = [(f, f, f, 0.0) for f in (a.torques[:1] if a.tiny else a.torques)]
    if a.tiny:
        a.objects, a.preset, a.num = ["donut"], "tiny", 2
    print(f"device: {device_description()} | jax {jax.__version__} | preset {a.preset} | max_pairs {a.max_pairs}")
    print("| object | closing torque | pre-grasps | held, every pair % | held, culled % | agree % | "
          "scenes with overflow % | agree where exact % | s every pair | s culled |\n"
          "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    rows = []
    for name in a.objects:
        ids = pregrasps_lib.load(name).split("test")[: a.num]
        for torque in torques:
            full, *moved = episode(name, a.preset, 0, ids, torque,      # 0: every pair
                                   (0.0, a.jitter) if a.jitter else (0.0,))
            (cull,) = episode(name, a.preset, a.max_pairs, ids, torque)
            r = {"object": name, "torque": torque, "n": len(ids), "held_full": float(full["success"].mean()),
                 "held_cull": float(cull["success"].mean()),
                 "agree": float((full["success"] == cull["success"]).mean()),
                 "overflow": float(cull["overflow"].mean()), "s_full": full["seconds"], "s_cull": cull["seconds"],
                 # flips where the cull was exact come from the contact rows' order alone (float rounding)
                 "agree_without_overflow": float((full["success"] == cull["success"])[~cull["overflow"]].mean()),
                 "per_scene": {"held_full": full["success"].tolist(), "held_cull": cull["success"].tolist(),
                               "overflow": cull["overflow"].tolist()}}
            if moved:
                r["noise_floor_agree"] = float((full["success"] == moved[0]["success"]).mean())
                r["per_scene"]["held_full_jittered"] = moved[0]["success"].tolist()
                print(f"  every pair vs every pair with the objects moved {a.jitter:g} m: "
                      f"{100 * r['noise_floor_agree']:.1f} % agree", flush=True)
            rows.append(r)
            print(f"| {name} | {torque[0]:g} | {r['n']} | {100 * r['held_full']:.1f} | {100 * r['held_cull']:.1f} | "
                  f"{100 * r['agree']:.1f} | {100 * r['overflow']:.1f} | {100 * r['agree_without_overflow']:.1f} | "
                  f"{r['s_full']:.1f} | {r['s_cull']:.1f} |",
                  flush=True)
    if a.out:
        write_json(a.out, {"device": device_description(), "rows": rows}, indent=1)
    return rows


if __name__ == "__main__":
    main()
