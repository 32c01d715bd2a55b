"""The paper's episode and drop test in C MuJoCo: the CPU twin of the env's constant-action rollout.

One trial (`c_trial`): the object at a start pose in the fixed hand, one constant action for the episode's
control steps (10 ms each, ``EnvConfig.substeps`` physics steps), then the env's drop test (``drop_force`` along
the object's canonical up for ``drop_duration``, then down; held if the COM stays within ``drop_radius``). With a
`baselines.ReleaseRule`, the physics score's closing as the env's ``hold_object`` does it: the object's DOFs get
``env.HOLD_ARMATURE`` (`held_model`) and it is put back at rest after every ``mj_step`` until the rule lets go.

`run_trials` runs many trials, optionally over worker processes; every trial starts from ``mj_resetData``, so
the outcomes do not depend on the number of workers or on the order. `CRollout` has the interface of
`baselines.ConstantTorqueRollout` (the CT baseline), and ``baselines.physics_scores(engine="c")`` scores with it.
How it relates to the MJX rollout (same definition; measured agreement): docs/assets.md, "Physics scores and the
CT baseline".
"""

from __future__ import annotations

import copy
import multiprocessing
import time
from typing import Sequence

import mujoco
import numpy as np

from mjx_grasp import contacts as contacts_lib
from mjx_grasp import env as env_lib
from mjx_grasp import objects as objects_lib
from mjx_grasp import pregrasps as pregrasps_lib
from mjx_grasp import release as release_lib
from mjx_grasp import scene as scene_lib

ENGINE = "c-mujoco"   # what meta["score"]["engine"] says for scores computed here


def held_model(m: mujoco.MjModel, idx: scene_lib.SceneIndex) -> mujoco.MjModel:
    """The env's model of a held object (``EnvConfig.hold_object``): its six DOFs with ``env.HOLD_ARMATURE``."""
    m_held = copy.deepcopy(m)
    m_held.dof_armature[idx.object_qvel:idx.object_qvel + 6] = env_lib.HOLD_ARMATURE
    return m_held


def c_trial(m: mujoco.MjModel, d: mujoco.MjData, idx: scene_lib.SceneIndex, pos: np.ndarray, quat: np.ndarray,
            spread: float, steps: int, action: np.ndarray, env_cfg: env_lib.EnvConfig, substeps: int,
            release: release_lib.ReleaseRule | None = None, m_held: mujoco.MjModel | None = None) -> dict:
    """One episode in C MuJoCo: the object at ``pos``/``quat`` (hand frame), ``steps`` control steps holding
    ``action``, then the env's drop test. With ``release``, the C twin of the Kappler score's closing
    (`baselines.ConstantTorqueRollout`): the object gets ``env.HOLD_ARMATURE`` and is put back at its start at
    rest after every ``mj_step`` until the rule releases it. Returns the drop test's ``held`` and ``worst`` (m),
    ``unstable``, and ``release_step``, ``capped``, ``hold_drift`` and ``slip`` (m) as the MJX rollout does
    (zeros without ``release``)."""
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
        medial_q, medial_v = release_lib.medial_indices(m)
        cap, settle = release.cap_steps(env_cfg.ctrl_dt, steps), release.settle_steps(env_cfg.ctrl_dt)
    out = {"release_step": 0, "capped": False, "hold_drift": 0.0, "slip": 0.0}
    ref_pos = hold_pose[:3]
    bad, t = False, 0
    while held and t < steps:                 # the held closing, control step by control step
        for _ in range(substeps):
            mujoco.mj_step(m_held, d)
            d.qpos[a:a + 7] = hold_pose
            d.qvel[v:v + 6] = 0.0
        t += 1
        if _unstable(d.qpos, d.qvel, env_cfg.max_speed):
            bad = True   # the env rolls such a scene back and freezes it: it fails
            break
        p = d.qpos[a:a + 3].copy()      # the palm is fixed: distances in the world are those in the palm frame
        out["hold_drift"] = max(out["hold_drift"], float(np.linalg.norm(p - hold_pose[:3])))
        f = contacts_lib.link_forces_c(m, d, idx.geom_link, d.site_xmat[idx.palm_site])
        touching = np.any(np.linalg.norm(f.reshape(3, 3, 3), axis=-1) > env_cfg.contact_threshold, axis=-1)
        done = release_lib.fingers_done(touching, d.qpos[medial_q], d.qvel[medial_v], t * env_cfg.ctrl_dt, release)
        by_fingers = bool(np.all(done)) and t < steps
        if by_fingers or t >= cap:
            held = False
            out.update(release_step=t, capped=not by_fingers)
            ref_pos = p
    if not bad and t < steps:                 # the free rest of the episode in one C rollout
        qpos, qvel = _free_steps(m, d, (steps - t) * substeps)
        qpos, qvel = qpos[substeps - 1::substeps], qvel[substeps - 1::substeps]    # at the control steps' ends
        unstable = (~np.all(np.isfinite(qpos), axis=1) | ~np.all(np.isfinite(qvel), axis=1)
                    | np.any(np.abs(qvel) > env_cfg.max_speed, axis=1))
        n_ok = int(np.argmax(unstable)) if unstable.any() else len(unstable)
        bad = n_ok < len(unstable)
        if release is not None and n_ok:
            since = np.arange(1, n_ok + 1)        # control steps since the release
            p = qpos[:n_ok, a:a + 3]
            if settle > 0 and settle <= n_ok:
                ref_pos = p[settle - 1]
            after = since > settle
            if after.any():
                out["slip"] = float(np.max(np.linalg.norm(p[after] - ref_pos, axis=-1)))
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


def _unstable(qpos: np.ndarray, qvel: np.ndarray, max_speed: float) -> bool:
    return not (np.all(np.isfinite(qpos)) and np.all(np.isfinite(qvel))) or bool(np.any(np.abs(qvel) > max_speed))


_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS


def _free_steps(m: mujoco.MjModel, d: mujoco.MjData, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` physics steps of ``d`` in one `mujoco.rollout` call (the same ``mj_step`` sequence as a loop, warm start
    and controls included, without Python between the steps); ``d`` ends at the last state. Returns ``qpos [n, nq]``
    and ``qvel [n, nv]`` after each step."""
    from mujoco import rollout

    state = np.empty(mujoco.mj_stateSize(m, _STATE))
    mujoco.mj_getState(m, d, state, _STATE)
    traj, _ = rollout.rollout(m, d, state[None], np.asarray(d.ctrl, np.float64)[None, None], nstep=n,
                              initial_warmstart=np.asarray(d.qacc_warmstart)[None])
    traj = traj[0]
    mujoco.mj_setState(m, d, traj[-1], _STATE)
    return traj[:, 1:1 + m.nq], traj[:, 1 + m.nq:1 + m.nq + m.nv]


# ----------------------------------------------------------------------------------------------------------------
# Many trials, over worker processes
# ----------------------------------------------------------------------------------------------------------------

_SCENES: dict = {}   # per process: (object, scene config) -> (model, held model, data, index)


def _scene(name: str, cfg: scene_lib.SceneConfig):
    key = (name, cfg)
    if key not in _SCENES:
        m = scene_lib.build(objects_lib.load(name), cfg)
        # MJX has no auto-reset: a blown-up scene stays non-finite, and the instability rule below fails it. C
        # MuJoCo's default would reset the data to the model's rest pose instead and carry on from there.
        m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
        idx = scene_lib.index(m)
        _SCENES[key] = (m, held_model(m, idx), mujoco.MjData(m), idx)
    return _SCENES[key]


def _run_chunk(job: tuple) -> list[dict]:
    """Trials ``job = (name, scene cfg, env cfg, pos [n, 3], quat [n, 4], spread [n], action [n, 4], steps,
    substeps, release)`` in this process."""
    name, cfg, env_cfg, pos, quat, spread, action, steps, substeps, release = job
    m, m_held, d, idx = _scene(name, cfg)
    return [c_trial(m, d, idx, pos[j], quat[j], float(spread[j]), steps, action[j], env_cfg, substeps, release,
                    m_held) for j in range(len(pos))]


def run_trials(name: str, cfg: scene_lib.SceneConfig, pos: np.ndarray, quat: np.ndarray, spread: np.ndarray,
               steps: int, action: Sequence[float] | np.ndarray, env_cfg: env_lib.EnvConfig,
               release: release_lib.ReleaseRule | None = None, workers: int = 1, chunk: int = 31,
               verbose: bool = False) -> dict[str, np.ndarray]:
    """`c_trial` of every start pose (``pos [n, 3]``, ``quat [n, 4]`` hand frame, ``spread [n]`` rad) under
    ``action`` (``[4]`` or ``[n, 4]``) in object ``name``'s scene built with ``cfg``: arrays ``[n]`` by key.

    ``workers > 1`` spreads chunks of ``chunk`` trials over that many spawned processes (one C MuJoCo thread
    each); the result is the same for any ``workers`` and ``chunk``."""
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    n = len(pos)
    action = np.asarray(action, np.float64)
    action = np.broadcast_to(action.reshape(4), (n, 4)) if action.size == 4 else action
    if action.shape != (n, 4):
        raise ValueError(f"action must be [4] or [{n}, 4], got {action.shape}")
    substeps = round(env_cfg.ctrl_dt / scene_lib.resolved_timestep(name, cfg))
    pos, quat, spread = (np.asarray(x, np.float64) for x in (pos, quat, spread))
    jobs = [(name, cfg, env_cfg, pos[s:s + chunk], quat[s:s + chunk], spread[s:s + chunk], action[s:s + chunk],
             int(steps), substeps, release) for s in range(0, n, chunk)]
    rows: list[dict] = []
    t0, report = time.perf_counter(), max(1, len(jobs) // 20)

    def progress(done: int):
        if verbose and (done % report == 0 or done == len(jobs)):
            dt = time.perf_counter() - t0
            print(f"    C MuJoCo: {len(rows)}/{n} trials, {dt:.0f} s, about {dt * (len(jobs) - done) / done:.0f} s "
                  "left", flush=True)

    if workers == 1 or len(jobs) == 1:
        for k, job in enumerate(jobs):
            rows += _run_chunk(job)
            progress(k + 1)
    else:
        # spawn, not fork: the parent may hold JAX's threads
        with multiprocessing.get_context("spawn").Pool(min(workers, len(jobs))) as pool:
            for k, part in enumerate(pool.imap(_run_chunk, jobs)):     # in order: results do not depend on timing
                rows += part
                progress(k + 1)
    return {k: np.array([r[k] for r in rows]) for k in rows[0]} if rows else {}


def trial_success(res: dict[str, np.ndarray], score: str, env_cfg: env_lib.EnvConfig,
                  no_slip: bool = False) -> np.ndarray:
    """A trial's outcome under ``score`` (`baselines.physics_scores`): the drop test, with ``no_slip`` (kappler
    only) also no slip after the release and a stable scene."""
    if score == "drop" or not no_slip:
        return res["held"]
    return res["held"] & (res["slip"] <= env_cfg.drop_radius) & ~res["unstable"]


class CRollout:
    """`baselines.ConstantTorqueRollout`'s interface in C MuJoCo: ``__call__(ids, action)`` runs pre-grasps ``ids``
    of ``pset`` (no pose noise) for the episode and returns ``success``, ``unstable``, ``displacement`` (m), and
    with ``release`` also ``release_step``, ``capped``, ``hold_drift`` and ``slip``, arrays ``[len(ids)]``."""

    def __init__(self, name: str, pset: pregrasps_lib.PregraspSet, preset: str = "paper",
                 release: release_lib.ReleaseRule | None = None, workers: int = 1, verbose: bool = False, **overrides):
        self.name, self.release, self.workers, self.verbose = name, release, int(workers), verbose
        self.env_cfg = env_lib.make_config(preset, **overrides)
        if self.env_cfg.impl != "jax":
            raise ValueError(f"the C MuJoCo engine runs C MuJoCo; impl {self.env_cfg.impl!r} does not apply")
        self.env_cfg.substeps(name)            # the control step is a multiple of the physics step
        self.pos, self.quat = pset.object_pose_in_hand()
        self.spread = np.asarray(pset.spread, np.float64)

    def __call__(self, ids: np.ndarray, action: Sequence[float] | np.ndarray) -> dict[str, np.ndarray]:
        ids = np.asarray(ids, np.int64)
        if ids.ndim != 1 or len(ids) == 0 or ids.min() < 0 or ids.max() >= len(self.pos):
            raise ValueError(f"pre-grasp ids must be a non-empty 1-D array of indices into {len(self.pos)} "
                             "pre-grasps")
        res = run_trials(self.name, self.env_cfg.scene, self.pos[ids], self.quat[ids], self.spread[ids],
                         self.env_cfg.episode_steps, action, self.env_cfg, self.release, self.workers,
                         verbose=self.verbose)
        out = {"success": res.pop("held"), "unstable": res.pop("unstable"), "displacement": res.pop("worst")}
        return {**out, **(res if self.release is not None else {})}

    def settings(self) -> dict:
        """What a stored result must say about this engine (``meta["score"]``, the baselines record)."""
        cfg = self.env_cfg.scene
        return {"engine": ENGINE, "mujoco": mujoco.__version__, "threads_per_worker": 1,
                "timestep": scene_lib.resolved_timestep(self.name, cfg), "substeps": self.env_cfg.substeps(self.name),
                "solver": cfg.solver, "solver_iterations": cfg.solver_iterations,
                "ls_iterations": cfg.ls_iterations, "integrator": cfg.integrator, "cone": cfg.cone}
