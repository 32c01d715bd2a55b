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
import copy
import dataclasses
import json
import time
from pathlib import Path

import mujoco
import numpy as np

from mjx_grasp import OBJECTS, env as env_lib, objects as objects_lib, pregrasps as pregrasps_lib, scene as scene_lib
from mjx_grasp import baselines as B, contacts as contacts_lib


def c_trial(m: mujoco.MjModel, d: mujoco.MjData, idx, pos: np.ndarray, quat: np.ndarray, spread: float,
            steps: int, action: np.ndarray, env_cfg: env_lib.EnvConfig, substeps: int,
            release: B.ReleaseRule | None = None, m_held: mujoco.MjModel | None = None) -> dict:
    """One episode in C MuJoCo: the object at ``pos``/``quat`` (hand frame), ``steps`` control steps holding
    ``action``, then the env's drop test. With ``release``, the C twin of the Kappler score's closing
    (`baselines.ConstantTorqueRollout`): the object gets ``env.HOLD_ARMATURE`` and is put back at its start at
    rest after every ``mj_step`` until the rule releases it. Returns the drop test's ``held`` and ``worst`` (m), ``unstable``, and with
    ``release`` also ``release_step``, ``capped``, ``hold_drift`` and ``slip`` (m) as the MJX rollout does."""
    a, v = idx.object_qpos, idx.object_qvel
    m_held = held_model(m, idx) if release is not None and m_held is None else m_held
    mujoco.mj_resetData(m, d)
    d.qpos[idx.spread_qpos] = spread
    d.qpos[a:a + 3] = pos
    d.qpos[a + 3:a + 7] = quat
    hold_pose = d.qpos[a:a + 7].copy()
    up = np.zeros(3)
    mujoco.mju_rotVecQuat(up, np.array([0.0, 0.0, 1.0]), np.asarray(quat, np.float64))
    d.ctrl[:] = action
    held = release is not None
    if held:
        medial_q, medial_v = B.medial_indices(m)
        cap, settle = release.cap_steps(env_cfg.ctrl_dt, steps), release.settle_steps(env_cfg.ctrl_dt)
    out = {"release_step": 0, "capped": False, "hold_drift": 0.0, "slip": 0.0}
    ref_pos, since = hold_pose[:3], 0
    bad = False
    for t in range(steps):
        for _ in range(substeps):
            mujoco.mj_step(m_held if held else m, d)
            if held:
                d.qpos[a:a + 7] = hold_pose
                d.qvel[v:v + 6] = 0.0
        if not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))) or np.any(
                np.abs(d.qvel) > env_cfg.max_speed):
            bad = True   # the env rolls such a scene back and freezes it: it fails
            break
        p = d.qpos[a:a + 3].copy()      # the palm is fixed: distances in the world are those in the palm frame
        if held:
            out["hold_drift"] = max(out["hold_drift"], float(np.linalg.norm(p - hold_pose[:3])))
            f = contacts_lib.link_forces_c(m, d, idx.geom_link, d.site_xmat[idx.palm_site])
            touching = np.any(np.linalg.norm(f.reshape(3, 3, 3), axis=-1) > env_cfg.contact_threshold, axis=-1)
            done = B.fingers_done(touching, d.qpos[medial_q], d.qvel[medial_v], (t + 1) * env_cfg.ctrl_dt, release)
            by_fingers = bool(np.all(done)) and t + 1 < steps
            if by_fingers or t + 1 >= cap:
                held = False
                out.update(release_step=t + 1, capped=not by_fingers)
                since = 0
                if settle == 0:
                    ref_pos = p
        elif release is not None:
            since += 1
            if since == settle:
                ref_pos = p
            elif since > settle:
                out["slip"] = max(out["slip"], float(np.linalg.norm(p - ref_pos)))
    start = d.qpos[a:a + 3].copy()
    drop = env_cfg.drop_steps * substeps
    worst = 0.0
    for k in range(0 if bad else 2 * drop):
        d.xfrc_applied[idx.object_body, :3] = (1.0 if k < drop else -1.0) * env_cfg.drop_force * up
        mujoco.mj_step(m, d)
        if not np.all(np.isfinite(d.qpos)):
            bad = True
            break
        worst = max(worst, float(np.linalg.norm(d.qpos[a:a + 3] - start)))
    d.xfrc_applied[:] = 0.0
    out.update(held=not bad and worst <= env_cfg.drop_radius, worst=worst if not bad else np.inf, unstable=bad)
    return out


def held_model(m: mujoco.MjModel, idx) -> mujoco.MjModel:
    """The env's model of a held object (``EnvConfig.hold_object``): its six DOFs with ``env.HOLD_ARMATURE``."""
    m_held = copy.deepcopy(m)
    m_held.dof_armature[idx.object_qvel:idx.object_qvel + 6] = env_lib.HOLD_ARMATURE
    return m_held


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
    """`c_trial` of every start pose (``pos [n, 3]``, ``quat [n, 4]``, ``spread [n]``): arrays ``[n]`` by key."""
    m = scene_lib.build(objects_lib.load(name), cfg)
    idx = scene_lib.index(m)
    d = mujoco.MjData(m)
    substeps = round(env_cfg.ctrl_dt / scene_lib.resolved_timestep(name, cfg))
    m_held = held_model(m, idx) if release is not None else None
    rows = [c_trial(m, d, idx, pos[j], quat[j], float(spread[j]), steps, np.asarray(action, np.float64), env_cfg,
                    substeps, release, m_held) for j in range(len(pos))]
    return {k: np.array([r[k] for r in rows]) for k in rows[0]} if rows else {}


def score_success(res: dict[str, np.ndarray], score: str, env_cfg: env_lib.EnvConfig) -> np.ndarray:
    """A trial's outcome under ``score`` (`baselines.physics_scores`): the drop test, and for ``kappler`` no slip."""
    if score == "drop":
        return res["held"]
    return res["held"] & (res["slip"] <= env_cfg.drop_radius) & ~res["unstable"]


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
