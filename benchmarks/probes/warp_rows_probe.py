"""How many constraint rows do warp's scenes need while the fingers close? (fidelity/backend_outcomes_test_T1000.md)

The env's full-torque CT episode on the warp backend (paper preset, the object's own physics step), stepped one
control step at a time with a large row buffer (``--rows``), reading after each step every scene's constraint-row
count (``nefc``), its contact count and MuJoCo Warp's overflow bits. Written per scene: the largest row count and
the control step where it occurred, the first step above ``--limit`` rows, and the overflow bits seen.

Reads warp's private data (``mjx.Data._impl``: ``nefc``, ``nacon``, ``overflow``) and MuJoCo Warp's
``OverflowType`` through mujoco-mjx's vendored copy, as `mjx_grasp/backend.py` does.

    python -m benchmarks.probes.warp_rows_probe --object tape --num 150 --rows 320 --limit 160 --out OUT.json
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mjx_grasp import backend, env as env_lib, pregrasps
from mjx_grasp.io import write_json


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--object", default="tape")
    p.add_argument("--num", type=int, default=150, help="first N test pre-grasps")
    p.add_argument("--rows", type=int, default=320, help="the probe's row buffer (large enough not to overflow)")
    p.add_argument("--limit", type=int, default=160, help="the row count whose first excess is reported")
    p.add_argument("--steps", type=int, default=None, help="closing control steps (default: the paper's)")
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    if Path(a.out).exists():
        p.error(f"{a.out} exists: a probe never overwrites a record")
    from mujoco.mjx.third_party.mujoco_warp._src.types import OverflowType
    ids = np.asarray(pregrasps.load(a.object).split("test")[:a.num], np.int64)
    extra = {} if a.steps is None else {"episode_steps": a.steps}
    env = env_lib.make_env((a.object,), contacts=False, pose_noise=False, preset="paper", num_envs=len(ids),
                           pregrasp_ids=[ids], impl="warp", warp=backend.WarpSizes(rows=a.rows), **extra)
    action = jnp.broadcast_to(jnp.array([1.0, 1.0, 1.0, 0.0], jnp.float32), (len(ids), 4))

    @jax.jit
    def step(s):
        s = env.step(s, action)
        w = s.pipeline_state[0]._impl
        return s, (w.nefc, w.overflow)

    s = jax.jit(env.reset)(jax.random.PRNGKey(0))
    n = len(ids)
    peak, peak_step = np.zeros(n, int), np.full(n, -1)
    first_over = np.full(n, -1)
    bits = np.zeros(n, np.int64)
    for t in range(env.episode_length):
        s, (nefc, over) = step(s)
        nefc, over = np.asarray(nefc), np.asarray(over)
        grew = nefc > peak
        peak, peak_step = np.where(grew, nefc, peak), np.where(grew, t, peak_step)
        first_over = np.where((first_over < 0) & (nefc > a.limit), t, first_over)
        bits |= over.astype(np.int64)
    names = [k for k in dir(OverflowType) if k.isupper()]
    decode = lambda b: [k for k in names if int(b) & int(getattr(OverflowType, k))]  # noqa: E731
    out = {"object": a.object, "rows": a.rows, "limit": a.limit, "episode_steps": env.episode_length,
           "max_rows": int(peak.max()), "scenes_over_limit": int((first_over >= 0).sum()),
           "per_scene": [{"id": int(i), "max_rows": int(pk), "at_step": int(ps), "first_step_over_limit": int(fo),
                          "overflow_bits": decode(b)}
                         for i, pk, ps, fo, b in zip(ids, peak, peak_step, first_over, bits)]}
    over_ids = [r["id"] for r in out["per_scene"] if r["first_step_over_limit"] >= 0]
    print(f"{a.object}: {n} scenes, largest row count {out['max_rows']} (buffer {a.rows}); above {a.limit} rows: "
          f"{len(over_ids)} scenes {over_ids}, first at control steps "
          f"{sorted(r['first_step_over_limit'] for r in out['per_scene'] if r['first_step_over_limit'] >= 0)}")
    write_json(a.out, out)
    return out


if __name__ == "__main__":
    main()
