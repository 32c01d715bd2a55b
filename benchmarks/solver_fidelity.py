"""Does a cheaper solver setting change grasp outcomes? (issue 7: keep a speed lever only if physics holds.)

For each object, the first ``--num`` stored pre-grasps of ``--split`` (default: both splits, in file order) run the CT episode in C MuJoCo (same
scene XML and settings as the env): constant closing action for ``--steps`` control steps of 10 ms, then the
env's drop test (12 N along the object's canonical up for 0.5 s, then down; success = COM within 2.5 cm).
This runs once per solver setting; the reference is a converged Newton solve (``--ref`` iterations). Printed:
success rate per setting and the share of pre-grasps whose outcome (held / not) agrees with the reference.
C MuJoCo is used because the setting's effect on the solve is the same in MJX (same algorithm, same
iteration caps) and a CPU can afford hundreds of full episodes in seconds.

    python benchmarks/solver_fidelity.py --objects all --num 100 --settings 1/4 2/4 4/8
    python benchmarks/solver_fidelity.py --split test --num 1000 --steps 1000 --ref 2/4 --settings   # CT, C MuJoCo
    python benchmarks/solver_fidelity.py --split test --num 150 --steps 1000 --ref 2/4 --settings 2/4:plane
    python benchmarks/solver_fidelity.py --split test --num 150 --steps 1000 --ref 2/4:sub5 --settings 2/4:sub4 2/4:sub3 2/4:sub2
    python benchmarks/solver_fidelity.py --tiny
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import mujoco
import numpy as np

from mjx_grasp import OBJECTS, env as env_lib, objects as objects_lib, pregrasps as pregrasps_lib, scene as scene_lib


def episode_outcomes(name: str, cfg: scene_lib.SceneConfig, ids: np.ndarray, steps: int,
                     action: np.ndarray, env_cfg: env_lib.EnvConfig) -> tuple[np.ndarray, np.ndarray]:
    """(held [n] bool, max COM excursion during the drop test [n] m) of pre-grasps ``ids`` in C MuJoCo."""
    obj = objects_lib.load(name)
    m = scene_lib.build(obj, cfg)
    idx = scene_lib.index(m)
    grasps = pregrasps_lib.load(name)
    pos, quat = grasps.object_pose_in_hand()
    d = mujoco.MjData(m)
    substeps = round(env_cfg.ctrl_dt / scene_lib.resolved_timestep(name, cfg))
    drop = env_cfg.drop_steps * substeps
    held, worst_all = [], []
    for j in ids:
        mujoco.mj_resetData(m, d)
        d.qpos[idx.spread_qpos] = grasps.spread[j]
        d.qpos[idx.object_qpos:idx.object_qpos + 3] = pos[j]
        d.qpos[idx.object_qpos + 3:idx.object_qpos + 7] = quat[j]
        up = np.zeros(3)
        mujoco.mju_rotVecQuat(up, np.array([0.0, 0.0, 1.0]), quat[j])
        d.ctrl[:] = action
        bad = False
        for _ in range(steps * substeps):
            mujoco.mj_step(m, d)
        start = d.qpos[idx.object_qpos:idx.object_qpos + 3].copy()
        worst = 0.0
        for k in range(2 * drop):
            d.xfrc_applied[idx.object_body, :3] = (1.0 if k < drop else -1.0) * env_cfg.drop_force * up
            mujoco.mj_step(m, d)
            if not np.all(np.isfinite(d.qpos)):
                bad = True
                break
            worst = max(worst, float(np.linalg.norm(d.qpos[idx.object_qpos:idx.object_qpos + 3] - start)))
        d.xfrc_applied[:] = 0.0
        held.append(not bad and worst <= env_cfg.drop_radius)
        worst_all.append(worst if not bad else np.inf)
    return np.array(held), np.array(worst_all)


def setting_config(setting: str, base: scene_lib.SceneConfig) -> scene_lib.SceneConfig:
    """``"IT/LS"`` (Newton iterations / line-search iterations), optionally ``:plane`` (the palm's pairs on a
    plane, ``SceneConfig.palm_collision``), ``:copies`` (one mesh asset per piece,
    ``SceneConfig(share_meshes=False)``), ``:subN`` (N physics steps a 10 ms control step, i.e. a timestep of
    10/N ms) and/or ``:implicitfast`` (that integrator), e.g. ``"2/4:plane:copies"``, as a scene config."""
    solver, *flags = setting.split(":")
    try:
        it, ls = (int(x) for x in solver.split("/"))
    except ValueError:
        raise ValueError(f"setting {setting!r}: expected IT/LS[:plane][:copies][:subN][:implicitfast]") from None
    subs = [f for f in flags if f.startswith("sub") and f[3:].isdigit() and int(f[3:]) > 0]
    unknown = set(flags) - {"plane", "copies", "implicitfast"} - set(subs)
    if unknown or len(subs) > 1:
        raise ValueError(f"setting {setting!r}: unknown flag(s) {sorted(unknown)} "
                         "(expected plane, copies, implicitfast, one subN)")
    timestep = env_lib.EnvConfig().ctrl_dt / int(subs[0][3:]) if subs else base.timestep
    return dataclasses.replace(base, solver_iterations=it, ls_iterations=ls,
                               palm_collision="plane" if "plane" in flags else "box",
                               share_meshes="copies" not in flags, timestep=timestep,
                               integrator="implicitfast" if "implicitfast" in flags else base.integrator)


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--objects", nargs="+", default=["all"])
    p.add_argument("--num", type=int, default=100, help="pre-grasps per object")
    p.add_argument("--steps", type=int, default=100, help="closing control steps (10 ms) before the drop test")
    p.add_argument("--settings", nargs="*", default=["1/4", "2/4", "4/8"],
                   help="iterations/ls_iterations, optionally ':plane' (the palm's pairs on a plane) and/or "
                        "':copies' (a mesh asset per piece)")
    p.add_argument("--split", default="all", choices=["train", "test", "all"], help="pre-grasps to run")
    p.add_argument("--ref", default="100/50", help="reference (converged) setting")
    p.add_argument("--action", nargs=4, type=float, default=[1.0, 1.0, 1.0, 0.0])
    p.add_argument("--tiny", action="store_true")
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    if a.tiny:
        a.num, a.steps = 2, 5
    names = list(OBJECTS) if a.objects == ["all"] else a.objects
    env_cfg = env_lib.make_config("paper")
    base = scene_lib.SceneConfig()
    print(f"mujoco {mujoco.__version__} | C MuJoCo, one thread | {a.num} pre-grasps an object | "
          f"{a.steps} closing steps at action {a.action} | reference {a.ref}")
    print("| object | setting | success % | agrees with reference % | flipped ids | s |")
    print("| --- | --- | ---: | ---: | --- | ---: |")
    out = {}
    for name in names:
        ids = pregrasps_lib.load(name).split(a.split)[:a.num]
        res = {}
        for s in [a.ref] + a.settings:
            cfg = setting_config(s, base)
            t0 = time.perf_counter()
            res[s] = episode_outcomes(name, cfg, ids, a.steps, np.array(a.action), env_cfg)
            dt = time.perf_counter() - t0
            held = res[s][0]
            agree = held == res[a.ref][0]
            flipped = ids[~agree].tolist()
            print(f"| {name} | {s} | {100 * held.mean():.1f} | {100 * agree.mean():.1f} | "
                  f"{flipped[:8]}{' ...' if len(flipped) > 8 else ''} | {dt:.1f} |", flush=True)
            out.setdefault(name, {})[s] = {"success": float(held.mean()), "agree": float(agree.mean()),
                                          "flipped": flipped}
    if a.out:
        Path(a.out).write_text(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
