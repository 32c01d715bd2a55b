"""Do MJX's backends hold the same pre-grasps as C MuJoCo? (issue 17: warp stays opt-in until measured green.)

For each object, the first ``--num`` pre-grasps of ``--split`` run the full-torque CT episode (``--action`` for
``--steps`` control steps of 10 ms, then the env's drop test) three ways at the env's own physics settings (Newton
2 / 4, the object's ``VALIDATED_TIMESTEP`` and cull): in C MuJoCo (float64, the reference of every fidelity
record) and in the env's jitted rollout on each ``--impls`` backend (float32). "agrees" = share of pre-grasps
whose held / not-held outcome equals C MuJoCo's. ``--jitter`` also reruns each backend with every object started
that far (m) along x: the backend's own noise floor, the agreement a change as small as rounding allows.

    python benchmarks/backend_fidelity.py --objects all --split test --num 150 --impls jax warp --jitter 1e-6
    python benchmarks/backend_fidelity.py --tiny      # CPU smoke test
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from throughput import device_description  # benchmarks/ is on sys.path (script dir or tests)

from mjx_grasp import OBJECTS, acting, backend, c_episode, env as env_lib, pregrasps as pregrasps_lib
from mjx_grasp.io import write_json
from mjx_grasp.scene import SceneConfig


def c_outcomes(name: str, ids: np.ndarray, steps: int, action: np.ndarray) -> dict[str, np.ndarray]:
    """C MuJoCo at the env's settings: ``held``, ``unstable`` ``[len(ids)]`` bool and ``worst`` (m)."""
    pset = pregrasps_lib.load(name)
    pos, quat = pset.object_pose_in_hand()
    res = c_episode.run_trials(name, SceneConfig(), pos[ids], quat[ids], np.asarray(pset.spread)[ids], steps,
                               action, env_lib.make_config("paper"))
    return {"held": np.asarray(res["held"], bool), "unstable": np.asarray(res["unstable"], bool),
            "worst": np.asarray(res["worst"])}


def env_outcomes(name: str, ids: np.ndarray, action: np.ndarray, jitters: tuple[float, ...] = (0.0,),
                 **env_kwargs) -> list[dict[str, np.ndarray]]:
    """The env's constant-action episode, one scene a pre-grasp ``ids`` of object ``name``, once a ``jitters``
    entry (m: every object's start moved that far along x; one compile for all). ``env_kwargs`` go to
    ``make_env`` (``impl``, ``preset``, ``episode_steps``, ``scene``, ``warp``, ``contacts``). Returns ``held``,
    ``unstable``, ``overflow`` (some step was inexact: the cull's or warp's buffers) ``[len(ids)]`` bool,
    ``worst`` (m) and ``seconds`` (the run alone)."""
    env = env_lib.make_env((name,), pose_noise=False, num_envs=len(ids), pregrasp_ids=[ids], **env_kwargs)
    a = jnp.broadcast_to(jnp.asarray(action, jnp.float32), (len(ids), 4))
    qpos_object = env.scenes[0].idx.object_qpos

    def run(key, jitter):
        s = env.reset(key)
        d = s.pipeline_state[0]
        s = s.replace(pipeline_state=(d.replace(qpos=d.qpos.at[:, qpos_object].add(jitter)),))
        u = acting.generate_unroll(env, s, lambda s, t: (a, ()), env.episode_length, record=False)
        m = u.final.metrics
        # overflow is 0 or 1 a step: its episode sum is > 0 where some step was not exact
        return m["success"], m["unstable"], m["drop_displacement"], u.sums["broadphase_overflow"]

    key = jax.random.PRNGKey(0)   # feeds only observation noise, which is off
    compiled = jax.jit(run).lower(key, jnp.float32(0.0)).compile()
    out = []
    for jitter in jitters:
        t0 = time.perf_counter()
        held, unstable, worst, over = jax.device_get(jax.block_until_ready(compiled(key, jnp.float32(jitter))))
        out.append({"held": held > 0.5, "unstable": unstable > 0.5, "worst": np.asarray(worst),
                    "overflow": over > 0.5, "seconds": time.perf_counter() - t0})
    return out


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--objects", nargs="+", default=["all"], choices=["all", *OBJECTS])
    p.add_argument("--split", default="test", choices=["train", "test", "all"])
    p.add_argument("--num", type=int, default=150, help="first N pre-grasps of the split")
    p.add_argument("--steps", type=int, default=1000, help="closing control steps (10 ms) before the drop test")
    p.add_argument("--action", nargs=4, type=float, default=[1.0, 1.0, 1.0, 0.0])
    p.add_argument("--impls", nargs="+", default=["jax", "warp"], choices=list(backend.IMPLS))
    p.add_argument("--jitter", type=float, default=0.0, help="m; 0: no noise-floor pass")
    p.add_argument("--warp-rows", type=int, default=0,
                   help="warp's constraint rows a scene (backend.WarpSizes.rows; 0: each object's validated count)")
    p.add_argument("--tiny", action="store_true")
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    if a.num < 1 or a.steps < 1 or a.warp_rows < 0:
        p.error("--num and --steps must be >= 1 and --warp-rows >= 0")
    if "all" in a.objects and len(a.objects) > 1:
        p.error("--objects: 'all' or object names, not both")
    if a.tiny:
        a.objects, a.num, a.steps = ["drill"], 2, 5
    if "warp" in a.impls and not backend.warp_available():
        p.error("--impls warp needs warp-lang (pip install -e '.[warp]')")
    names = list(OBJECTS) if a.objects == ["all"] else a.objects
    action = np.asarray(a.action, np.float64)
    print(f"device: {device_description()} | jax {jax.__version__} | split {a.split}, first {a.num} | "
          f"{a.steps} control steps at action {a.action} | jitter {a.jitter:g} m | "
          f"warp rows {a.warp_rows or 'per object'}")
    print("| object | backend | n | C held % | held % | agrees with C % | noise floor % | inexact % | unstable % | "
          "flipped ids | s |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- | ---: |")
    out = {"device": device_description(), "jax": jax.__version__, "split": a.split, "steps": a.steps,
           "action": a.action, "jitter": a.jitter, "warp_rows": a.warp_rows, "rows": []}
    splits = {name: pregrasps_lib.load(name).split(a.split) for name in names}
    short = [f"{n} has {len(s)}" for n, s in splits.items() if len(s) < a.num]
    if short:
        p.error(f"--num {a.num}: fewer {a.split} pre-grasps ({', '.join(short)})")
    for name in names:
        ids = np.asarray(splits[name][:a.num], np.int64)
        t0 = time.perf_counter()
        c = c_outcomes(name, ids, a.steps, action)
        c_s = time.perf_counter() - t0
        sizes = backend.WarpSizes(rows=a.warp_rows)
        for impl in a.impls:
            t0 = time.perf_counter()
            r, *moved = env_outcomes(name, ids, action, (0.0, a.jitter) if a.jitter else (0.0,), contacts=False,
                                     preset="paper", impl=impl, episode_steps=a.steps, warp=sizes)
            wall = time.perf_counter() - t0
            agree = r["held"] == c["held"]
            row = {"object": name, "impl": impl, "n": len(ids), "c_held": float(c["held"].mean()),
                   "held": float(r["held"].mean()), "agree": float(agree.mean()),
                   "c_unstable": float(c["unstable"].mean()),
                   "warp_rows": sizes.for_object(name).rows if impl == "warp" else None,
                   "inexact": float(r["overflow"].mean()), "unstable": float(r["unstable"].mean()),
                   "flipped": ids[~agree].tolist(), "run_s": r["seconds"], "wall_s": wall, "c_s": c_s,
                   "per_scene": {"ids": ids.tolist(), "c_held": c["held"].tolist(), "held": r["held"].tolist(),
                                 "inexact": r["overflow"].tolist(), "c_unstable": c["unstable"].tolist(),
                                 "unstable": r["unstable"].tolist(), "c_worst": c["worst"].tolist(),
                                 "worst": r["worst"].tolist()}}
            floor = "-"
            if moved:
                row["noise_floor_agree"] = float((moved[0]["held"] == r["held"]).mean())
                row["per_scene"]["held_jittered"] = moved[0]["held"].tolist()
                floor = f"{100 * row['noise_floor_agree']:.1f}"
            out["rows"].append(row)
            flipped = row["flipped"]
            print(f"| {name} | {impl} | {len(ids)} | {100 * row['c_held']:.1f} | {100 * row['held']:.1f} | "
                  f"{100 * row['agree']:.1f} | {floor} | {100 * row['inexact']:.1f} | {100 * row['unstable']:.1f} | "
                  f"{', '.join(map(str, flipped[:8])) or 'none'}{' ...' if len(flipped) > 8 else ''} | "
                  f"{wall:.0f} |", flush=True)
    if a.out:
        write_json(a.out, out, indent=1)
    return out


if __name__ == "__main__":
    main()
