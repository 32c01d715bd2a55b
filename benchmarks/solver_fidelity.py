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
    python benchmarks/solver_fidelity.py --score kappler --split test --num 150 --trials 2 --steps 1000 --ref 2/4 --settings --mjx

With ``--score kappler|drop`` the episodes are the physics score's (`mjx_grasp.baselines`): ``--trials`` noisy
trials a pre-grasp after the guarded approach, and for ``kappler`` the object held until the release rule lets
go (the C twin of the env's ``hold_object``: the held object's DOFs get ``env.HOLD_ARMATURE`` and it is put back
after every ``mj_step``); success is the score's.
``--mjx`` also runs the env's MJX rollout of the same trials and prints its trial-by-trial agreement with C
MuJoCo at the env's own solver setting (a GPU job at full size).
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
from mjx_grasp import baselines as B, c_episode as C
from mjx_grasp.c_episode import c_trial, held_model  # noqa: F401  (this benchmark's C episode, re-exported)


def episode_outcomes(name: str, cfg: scene_lib.SceneConfig, ids: np.ndarray, steps: int,
                     action: np.ndarray, env_cfg: env_lib.EnvConfig) -> tuple[np.ndarray, np.ndarray]:
    """(held [n] bool, max COM excursion during the drop test [n] m) of pre-grasps ``ids`` in C MuJoCo."""
    grasps = pregrasps_lib.load(name)
    pos, quat = grasps.object_pose_in_hand()
    ids = np.asarray(ids, np.int64)
    res = pose_outcomes(name, cfg, pos[ids], quat[ids], np.asarray(grasps.spread)[ids], steps, action, env_cfg)
    return res["held"], res["worst"]


def pose_outcomes(name: str, cfg: scene_lib.SceneConfig, pos: np.ndarray, quat: np.ndarray, spread: np.ndarray,
                  steps: int, action: np.ndarray, env_cfg: env_lib.EnvConfig,
                  release: B.ReleaseRule | None = None) -> dict[str, np.ndarray]:
    """`c_episode.c_trial` of every start pose (``pos [n, 3]``, ``quat [n, 4]``, ``spread [n]``): arrays ``[n]``."""
    return C.run_trials(name, cfg, pos, quat, spread, steps, action, env_cfg, release)


def score_success(res: dict[str, np.ndarray], score: str, env_cfg: env_lib.EnvConfig) -> np.ndarray:
    """A trial's outcome as this benchmark counts it: the drop test, and for ``kappler`` also no slip (the
    ``+noslip`` reading of `baselines.physics_scores`)."""
    return C.trial_success(res, score, env_cfg, no_slip=score == "kappler")


def score_mode(a, names: list[str], env_cfg: env_lib.EnvConfig, base: scene_lib.SceneConfig) -> dict:
    """``--score``: the physics score's noisy trials (guarded approach included) in C MuJoCo per setting, and
    with ``--mjx`` the env's MJX rollout of the same trials against C MuJoCo at the env's own setting."""
    release = B.ReleaseRule(cap=a.release_cap, settle=a.settle) if a.score == "kappler" else None
    print(f"mujoco {mujoco.__version__} | C MuJoCo, one thread | score {a.score!r} | {a.num} pre-grasps x "
          f"{a.trials} noisy trials an object | {a.steps} control steps | reference {a.ref}")
    print("| object | setting | trials held % | drop test alone % | agrees with reference % | released by the cap % | "
          "median release s | s |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    out = {}
    for name in names:
        obj = objects_lib.load(name)
        pset = pregrasps_lib.load(name)
        ids = pset.split(a.split)[:a.num]
        trials, _ = B.perturbed_pregrasps(obj, pset, ids, a.trials, a.seed, env_cfg.noise_pos_radius,
                                          env_cfg.noise_max_angle)
        pos, quat = trials.object_pose_in_hand()
        spread = np.asarray(trials.spread)
        settings = [a.ref] + [s for s in a.settings if s != a.ref]
        env_setting = next((s for s in settings if setting_config(s, base) == base), None)
        if a.mjx and env_setting is None:
            env_setting = "env"
            settings.append(env_setting)
        res, ok = {}, {}
        for s in settings:
            cfg = base if s == "env" else setting_config(s, base)
            t0 = time.perf_counter()
            res[s] = pose_outcomes(name, cfg, pos, quat, spread, a.steps, np.array(a.action), env_cfg, release)
            ok[s] = score_success(res[s], a.score, env_cfg)
            agree = ok[s] == ok[a.ref]
            capped = 100 * res[s]["capped"].mean() if release else float("nan")
            rel = np.median(res[s]["release_step"]) * env_cfg.ctrl_dt if release else float("nan")
            print(f"| {name} | {s} | {100 * ok[s].mean():.1f} | {100 * res[s]['held'].mean():.1f} | "
                  f"{100 * agree.mean():.1f} | {capped:.1f} | {rel:.2f} | {time.perf_counter() - t0:.1f} |", flush=True)
            out.setdefault(name, {})[s] = {"success": float(ok[s].mean()), "agree": float(agree.mean()),
                                          "capped": float(np.mean(res[s]["capped"])) if release else None,
                                          "release_step": res[s]["release_step"].tolist() if release else None}
        if a.mjx:
            t0 = time.perf_counter()
            roll = B.ConstantTorqueRollout(name, trials, B._batch_for(len(trials), a.batch), "paper",
                                           release=release, episode_steps=a.steps)
            mj = roll(np.arange(len(trials)), a.action)
            mj_ok = score_success({**mj, "held": mj["success"]}, a.score, env_cfg)
            c = res[env_setting]
            agree = mj_ok == ok[env_setting]
            row = {"success": float(mj_ok.mean()), "agree": float(agree.mean()),
                   "flipped_trials": np.flatnonzero(~agree).tolist()}
            if release:
                row.update(release_agree=float(np.mean(np.abs(mj["release_step"] - c["release_step"]) <= 1)),
                           capped=float(np.mean(mj["capped"])), max_hold_drift=float(np.max(mj["hold_drift"])))
            capped = 100 * row.get("capped", float("nan"))
            rel = np.median(mj["release_step"]) * env_cfg.ctrl_dt if release else float("nan")
            print(f"| {name} | MJX vs C {env_setting} | {100 * mj_ok.mean():.1f} | {100 * mj['success'].mean():.1f} | "
                  f"{100 * row['agree']:.1f} | "
                  f"{capped:.1f} | {rel:.2f} | {time.perf_counter() - t0:.1f} |"
                  + (f" release step within 1 of C's: {100 * row['release_agree']:.1f} %" if release else ""),
                  flush=True)
            out[name]["mjx"] = row
    return out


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
    p.add_argument("--score", default=None, choices=B.SCORES,
                   help="run the physics score's noisy trials under this score instead of the stored pre-grasps")
    p.add_argument("--trials", type=int, default=2, help="--score: noisy trials a pre-grasp")
    p.add_argument("--seed", type=int, default=0, help="--score: seed of the pose noise")
    p.add_argument("--release-cap", type=float, default=B.ReleaseRule().cap, help="--score kappler: s")
    p.add_argument("--settle", type=float, default=B.ReleaseRule().settle,
                   help="--score kappler: s after the release before slip is measured")
    p.add_argument("--mjx", action="store_true", help="--score: also the env's MJX rollout of the same trials")
    p.add_argument("--batch", type=int, default=4096, help="--mjx: most scenes a jitted rollout")
    p.add_argument("--tiny", action="store_true")
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    if a.tiny:
        a.num, a.steps = 2, 5
    names = list(OBJECTS) if a.objects == ["all"] else a.objects
    env_cfg = env_lib.make_config("paper")
    base = scene_lib.SceneConfig()
    if a.mjx and not a.score:
        p.error("--mjx needs --score")
    if a.score:
        out = score_mode(a, names, env_cfg, base)
        if a.out:
            Path(a.out).write_text(json.dumps(out, indent=1))
        return out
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
