# One-off analysis (2026-12-14), not a benchmark:
#   python -m benchmarks.probes.contact_obs_probe OBJECT RUN_DIR [--run 1] [--num-envs 64] [--steps 100]
# e.g. RUN_DIR = results/table2/gpu-2026-12-14-h100/runs/donut/runs/multi/donut-pair-short-E1024-S1-seed0 (run 1 of
# a paired -C / C training is the C policy). Public APIs only: mjx_grasp.make_env, train.render's checkpoint loading,
# train.trpo.act, train.normalize.normalise. Its result: results/table2/gpu-2026-12-14-h100/README.md.
"""Distribution of a C policy's normalised contact-force inputs over test episodes (why C trails -C?)."""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import mjx_grasp
from mjx_grasp import acting
from mjx_grasp.scene import SceneConfig
from train import render, trpo
from train.normalize import normalise

STATE = 17   # the first 17 observation entries are the nominal state, the last 27 the link forces


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("object")
    p.add_argument("run_dir", type=Path, help="a training folder with checkpoints/ (or one checkpoint file)")
    p.add_argument("--run", type=int, default=1, help="run of the checkpoint (1: the C run of a -C / C pair)")
    p.add_argument("--num-envs", type=int, default=64, help="test episodes (the first test pre-grasps drawn)")
    p.add_argument("--steps", type=int, default=100, help="policy steps looked at (the short preset's 100)")
    a = p.parse_args(argv)
    policy, norm, _ = render.load_policy(render.checkpoint_path(a.run_dir)[0], a.run)
    # The scene the policies were trained and probed in (2026-12-14): every pair collided, the 2 ms physics step
    # (today's defaults cull the donut and the tape and step four objects at 5 ms).
    env = mjx_grasp.make_env((a.object,), contacts=True, preset="short", num_envs=a.num_envs, split="test",
                             scene=SceneConfig(max_pairs=0, timestep=0.002))

    def run(rng):
        act = lambda s, t: (trpo.act(policy, norm, s.obs), ())
        return acting.generate_unroll(env, env.reset(rng), act, a.steps).steps[0]   # obs before each policy step

    obs = np.asarray(jax.jit(run)(jax.random.PRNGKey(0)))  # [T, B, 44]
    z = np.asarray(normalise(norm, jnp.asarray(obs)))
    c, zc, std = obs[..., STATE:], z[..., STATE:], np.sqrt(np.asarray(norm.var)[STATE:])
    out = {
        "raw_force_N_p50_p90_p99_max": np.percentile(np.abs(c), [50, 90, 99, 100]).tolist(),
        "normaliser_std_min_median_max": [float(std.min()), float(np.median(std)), float(std.max())],
        "contact_inputs_zero": float((c == 0).mean()),
        "contact_inputs_clipped": float((np.abs(zc) >= 4.999).mean()),
        "state_inputs_clipped": float((np.abs(z[..., :STATE]) >= 4.999).mean()),
    }
    print("raw contact |f| N: p50 %.3g p90 %.3g p99 %.3g max %.3g" % tuple(out["raw_force_N_p50_p90_p99_max"]))
    print("normaliser std of contact inputs: min %.3g median %.3g max %.3g"
          % tuple(out["normaliser_std_min_median_max"]))
    print("fraction of contact inputs exactly 0 raw: %.3f" % out["contact_inputs_zero"])
    print("normalised contact |z|: p50 %.3g p90 %.3g p99 %.3g; clipped at 5: %.4f"
          % (*np.percentile(np.abs(zc), [50, 90, 99]), out["contact_inputs_clipped"]))
    print("normalised state |z| (first 17): clipped %.4f" % out["state_inputs_clipped"])
    return out


if __name__ == "__main__":
    main()
