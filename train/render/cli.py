"""``python -m train.render``: a video of one grasp episode, policy steps and drop test, with the link forces drawn.

The command line over the library in train/render/ (docs/render.md says what each step does).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from train.render.draw import MAX_FRAMES, frame_indices, render_frames, write_video
from train.render.drop_c import simulate_drop
from train.render.gl import ensure_gl
from train.render.policy import checkpoint_path, load_policy
from train.render.replay import drop_stash, make_rollout, policy_frames


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m train.render", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default=None, help="training folder, checkpoints/ folder or checkpoint file")
    p.add_argument("--run", type=int, default=0, help="which run of the checkpoint (default 0)")
    p.add_argument("--policy", choices=("trpo", "ct"), default=None,
                   help="trpo (default with --checkpoint) or ct (constant torque, no checkpoint needed)")
    p.add_argument("--ct-action", type=float, nargs=4, default=(1.0, 1.0, 1.0, 0.0),
                   help="CT: the constant action (3 flexions, spread) in [-1, 1]")
    p.add_argument("--object", default=None, help="object (default: the training's first; ct: drill)")
    p.add_argument("--pregrasp", type=int, default=None, help="index into --split (default 0, or the Table I run's)")
    p.add_argument("--split", choices=("test", "train", "all"), default="test",
                   help="what --pregrasp indexes: the test split (default), the train split, or all (absolute)")
    p.add_argument("--preset", default=None, help="env preset (default: the training's; ct: paper)")
    p.add_argument("--contacts", action=argparse.BooleanOptionalAction, default=None,
                   help="observe link forces (default: as trained, from the checkpoint)")
    p.add_argument("--noise", action=argparse.BooleanOptionalAction, default=None,
                   help="noisy pose observations (default: as trained)")
    p.add_argument("--seed", type=int, default=0, help="reset key (feeds only the observation noise)")
    p.add_argument("--out", default="video.gif", help="output .gif or .mp4 (default video.gif)")
    p.add_argument("--width", type=int, default=480)
    p.add_argument("--height", type=int, default=360)
    p.add_argument("--stride", type=int, default=None, help=f"keep every N-th frame (default: <= {MAX_FRAMES} frames)")
    p.add_argument("--fps", type=float, default=None, help="frames a second (default real time, at most 50)")
    p.add_argument("--force-scale", type=float, default=0.005, help="arrow length per newton (m/N)")
    p.add_argument("--distance", type=float, default=0.45, help="camera distance (m)")
    p.add_argument("--azimuth", type=float, default=135.0)
    p.add_argument("--elevation", type=float, default=-25.0)
    p.add_argument("--jax-cache", default=str(Path(__file__).resolve().parents[2] / ".jax_cache"),
                   help="persistent XLA compilation cache ('' to disable)")
    return p


def main(argv: Sequence[str] | None = None) -> dict:
    a = parser().parse_args(argv)
    backend = ensure_gl()
    t0 = time.perf_counter()
    import jax
    import jax.numpy as jnp

    if a.jax_cache:
        jax.config.update("jax_compilation_cache_dir", a.jax_cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    from mjx_grasp import make_env, pregrasps
    from train import trpo

    policy = a.policy or ("trpo" if a.checkpoint else "ct")
    saved: dict = {}
    meta: dict = {}
    if policy == "trpo":
        if not a.checkpoint:
            raise SystemExit("error: --policy trpo needs --checkpoint (or use --policy ct)")
        path, run_dir = checkpoint_path(a.checkpoint)
        if run_dir is not None:
            saved = json.loads((run_dir / "args.json").read_text())
        params_policy, norm, meta = load_policy(path, a.run)
        trained_contacts = int(meta["observation_size"]) == 44
        contacts = trained_contacts if a.contacts is None else a.contacts
        if contacts != trained_contacts:
            raise SystemExit(f"error: the policy observes {meta['observation_size']} values "
                             f"({'with' if trained_contacts else 'without'} contacts); --contacts disagrees")
        params = (params_policy, norm)
        policy_fn = lambda p, obs: trpo.act(p[0], p[1], obs)  # noqa: E731
        source = str(path)
        if "paired" in saved:   # train.experiments' -C / C pair: a -C run's normaliser zeroes the contact inputs
            source += f" run {a.run} ({saved['paired'][a.run]})"
    else:
        contacts = bool(a.contacts) if a.contacts is not None else False
        params = jnp.asarray(a.ct_action, jnp.float32)
        policy_fn = lambda p, obs: jnp.broadcast_to(p, (obs.shape[0], 4))  # noqa: E731
        source = f"constant action {tuple(a.ct_action)}"
    obj = a.object or (saved.get("objects") or ["drill"])[0]
    preset = a.preset or saved.get("preset") or "paper"
    noise = a.noise if a.noise is not None else bool(saved.get("noise", False))
    pset = pregrasps.load(obj)
    if a.pregrasp is None and "run_pregrasp" in saved:
        pid = int(saved["run_pregrasp"][a.run])
        index_text = f"run {a.run}'s own pre-grasp (absolute {pid})"
    else:
        pool = np.arange(len(pset)) if a.split == "all" else pset.split(a.split)
        n = 0 if a.pregrasp is None else a.pregrasp
        if not 0 <= n < len(pool):
            raise SystemExit(f"error: --pregrasp {n}: the {a.split} split of {obj} has {len(pool)} pre-grasps")
        pid = int(pool[n])
        index_text = f"{a.split} #{n} (absolute {pid})"

    env = make_env((obj,), contacts=contacts, pose_noise=noise, preset=preset, pregrasps=[pset],
                   pregrasp_ids=[np.array([pid])], num_envs=1)
    cfg = env.cfg
    print(f"render {obj} pre-grasp {index_text} | {policy}: {source} | preset {preset} (T={cfg.episode_steps}, "
          f"drop 2 x {cfg.drop_steps} steps) | contacts={contacts} noise={noise} | GL {backend}", flush=True)
    t1 = time.perf_counter()
    out = jax.device_get(make_rollout(env, policy_fn)(params, jax.random.PRNGKey(a.seed)))
    t_roll = time.perf_counter() - t1
    t_steps = cfg.episode_steps
    drop_frames, c_outcome = simulate_drop(env, drop_stash(out), np.asarray(out["action"][-1]), np.asarray(out["up"]))
    frames = policy_frames(out, env.scenes[0].mj_model.nbody) + drop_frames
    total = len(frames)
    assert total == 1 + t_steps + 2 * cfg.drop_steps
    mjx_success = bool(out["success"] > 0.5)
    for i, fr in enumerate(frames):
        fr["t"] = i * cfg.ctrl_dt
        fr["progress"] = i / max(1, total - 1)
        if i == total - 1:
            fr["suffix"] = f"   |  {'HELD' if mjx_success else 'DROPPED'} (env's drop test)"
    stride = a.stride or max(1, math.ceil(total / MAX_FRAMES))
    keep = frame_indices(total, stride)
    fps = a.fps or min(50.0, 1.0 / (cfg.ctrl_dt * stride))
    t2 = time.perf_counter()
    images = render_frames(env, [frames[i] for i in keep], a.width, a.height, a.force_scale,
                           {"lookat": None, "distance": a.distance, "azimuth": a.azimuth, "elevation": a.elevation},
                           caption_suffix=f"   [{obj} #{pid}, {policy}]")
    t_render = time.perf_counter() - t2
    out_path = Path(a.out)
    write_video(images, out_path, fps)
    info = {
        "out": str(out_path), "frames": len(images), "states": total, "stride": stride, "fps": fps,
        "width": a.width, "height": a.height, "object": obj, "pregrasp": pid, "pregrasp_index": index_text,
        "policy": policy, "source": source, "run": a.run if policy == "trpo" else None,
        "checkpoint_step": meta.get("step"), "preset": preset, "contacts": contacts, "noise": noise,
        "episode_steps": t_steps, "drop_steps": cfg.drop_steps,
        "env_success": mjx_success, "env_drop_displacement_m": float(out["displacement"]),
        "env_unstable": bool(out["unstable"] > 0.5),
        "c_resim_success": c_outcome["success"], "c_resim_drop_displacement_m": c_outcome["displacement"],
        "force_scale_m_per_n": a.force_scale, "gl": backend,
        "seconds": {"rollout_incl_compile": round(t_roll, 2), "render": round(t_render, 2),
                    "total": round(time.perf_counter() - t0, 2)},
    }
    out_path.with_name(out_path.name + ".json").write_text(json.dumps(info, indent=1) + "\n")
    print(f"env drop test: {'held' if mjx_success else 'dropped'} (max excursion "
          f"{100 * info['env_drop_displacement_m']:.2f} cm); C MuJoCo re-simulation: "
          f"{'held' if c_outcome['success'] else 'dropped'} ({100 * c_outcome['displacement']:.2f} cm)", flush=True)
    print(f"wrote {out_path}: {len(images)} frames at {fps:g} fps ({info['seconds']['total']:.0f} s)", flush=True)
    return info
