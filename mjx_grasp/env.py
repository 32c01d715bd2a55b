"""The batched grasp env: `EnvConfig` / `PRESETS` / `make_config`, `GraspEnv`, `make_env`.

brax-style, natively batched: `reset(rng [2]) -> State` and `step(state, action [B, 4]) -> State` act on all
B = `num_envs` scenes at once. `obs [B, 17 or 44]` (palm frame, SI units: 4 joint angles, object position and
quaternion, twist, then with `contacts` the 9 x 3 link forces in N), `reward [B]`, `done [B]` (1 on step T),
`metrics {name: [B]}`, `info` (`t`: one int32 scalar for the batch, `link_forces [B, 9, 3]`, `critic_obs [B, 44]`,
...). Actions in [-1, 1] (clipped) are fractions of the motors' torque limits. The drop test runs inside the last
step; a scene whose physics blows up is rolled back, frozen and flagged in `metrics["unstable"]`, and an episode
with a physics step that was not exact (a culled broad phase, a full warp buffer) in `metrics["inexact"]`.

The episode: docs/paper.md, "Simulation and episode" and "Observations and reward". Why one time counter, the
drop test behind a `lax.cond`, per-object sub-batches and what the last step returns: docs/physics.md, "The
episode in the env".
"""

from __future__ import annotations

from mjx_grasp import mjx_import  # noqa: F401, I001  (first: imports mujoco.mjx without its warp lines)
import dataclasses
import hashlib
import json
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State
from mujoco import mjx

from mjx_grasp import backend as backend_lib
from mjx_grasp import contacts as contacts_lib
from mjx_grasp import math
from mjx_grasp import noise as noise_lib
from mjx_grasp import objects as objects_lib
from mjx_grasp import pregrasps as pregrasps_lib
from mjx_grasp import reward as reward_lib
from mjx_grasp import scene as scene_lib


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Everything that defines an episode. Presets: ``PRESETS``; override fields with ``dataclasses.replace``."""

    num_envs: int = 4096
    ctrl_dt: float = 0.01              # s, one policy step
    episode_steps: int = 1000          # T, policy steps before the drop test
    drop_force: float = 12.0           # N
    drop_duration: float = 0.5         # s, each direction
    drop_radius: float = 0.025         # m, max centre-of-mass excursion that still counts as held
    contacts: bool = True              # 44-D observation with link forces, else 17-D
    pose_noise: bool = False
    noise_pos_radius: float = 0.015    # m
    noise_max_angle: float = 0.3       # rad
    contact_threshold: float = 0.01    # N, a link "is in contact" above this force
    max_speed: float = 200.0           # m/s or rad/s, above this a scene counts as exploded (a free 0.1 kg
                                       # object pushed by 12 N for 0.5 s reaches 60 m/s: stay above that)
    split: str = "train"               # pre-grasps that reset() samples from
    # Kappler's physics score (baselines.py): reset_to sets info["hold"] [B] True and info["hold_pose"] [B, 7] to
    # the object's start; while info["hold"], the object's six DOFs get HOLD_ARMATURE (so the contact solve treats
    # it as immovable) and it is put back there at rest after every physics step of the policy's control step
    # (never in the drop test). The caller releases a scene by setting info["hold"] False. impl "jax" only.
    hold_object: bool = False
    impl: str = "jax"                  # physics: "jax" (MJX's JAX implementation) or "warp" (MuJoCo Warp, backend.py)
    warp: backend_lib.WarpSizes = backend_lib.WarpSizes()   # warp's contact / constraint buffers a scene
    scene: scene_lib.SceneConfig = scene_lib.SceneConfig()
    reward: reward_lib.RewardConfig = reward_lib.RewardConfig()

    def substeps(self, name: str) -> int:
        """Physics steps a control step for object ``name`` (its physics step: ``scene.resolved_timestep``)."""
        dt = scene_lib.resolved_timestep(name, self.scene)
        n = round(self.ctrl_dt / dt)
        if n < 1 or abs(n * dt - self.ctrl_dt) > 1e-9:
            raise ValueError(f"ctrl_dt {self.ctrl_dt} is not a multiple of the physics step {dt} s ({name or 'set'})")
        return n

    @property
    def drop_steps(self) -> int:
        """Control steps of each drop-test phase (up, then down)."""
        return max(1, round(self.drop_duration / self.ctrl_dt))

    def validate(self) -> None:
        if self.num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {self.num_envs}")
        if self.episode_steps < 1:
            raise ValueError(f"episode_steps must be >= 1, got {self.episode_steps}")
        if self.drop_radius <= 0 or self.drop_force < 0:
            raise ValueError("drop_radius must be > 0 and drop_force >= 0")
        backend_lib.check_impl(self.impl)
        if self.hold_object and self.impl != "jax":
            raise ValueError("hold_object (the Kappler score's held object) needs impl='jax'")
        self.warp.validate()
        if self.scene.timestep < 0:
            raise ValueError(f"scene timestep must be 0 (validated per object) or > 0 s, got {self.scene.timestep}")
        # An explicit step, or else every built-in object's validated one (and the 2 ms of any other object),
        # must divide the control step.
        for name in ("",) if self.scene.timestep > 0 else ("", *scene_lib.VALIDATED_TIMESTEP):
            _ = self.substeps(name)


PRESETS: dict[str, EnvConfig] = {
    # The paper's episode: 1000 steps of 10 ms, then the 1 s drop test.
    "paper": EnvConfig(),
    # CPU-sized: 1 s of policy control, the same drop test, a small batch.
    "short": EnvConfig(num_envs=64, episode_steps=100),
    # Tests: a few steps, a tiny batch.
    "tiny": EnvConfig(num_envs=4, episode_steps=8, drop_duration=0.1),
}


# EnvConfig's sub-configs, by field: what a caller passes instead of the former `scene_*` / `reward_*` / `warp_*`
# keyword prefixes (which hid the sub-configs from signatures and type checkers).
_SUB_CONFIGS = {"scene": scene_lib.SceneConfig, "reward": reward_lib.RewardConfig, "warp": backend_lib.WarpSizes}


def make_config(preset: str = "paper", *, scene: scene_lib.SceneConfig | None = None,
                reward: reward_lib.RewardConfig | None = None, warp: backend_lib.WarpSizes | None = None,
                **overrides) -> EnvConfig:
    """The preset's ``EnvConfig`` with ``overrides`` (``EnvConfig`` fields), validated. ``scene`` / ``reward`` /
    ``warp``: replace the preset's sub-config whole (None: keep it), e.g. ``scene=SceneConfig(max_pairs=0)``."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}: expected one of {sorted(PRESETS)}")
    fields = {f.name for f in dataclasses.fields(EnvConfig)}
    for key, value in overrides.items():
        sub, _, field = key.partition("_")
        if key not in fields and field and sub in _SUB_CONFIGS:
            cls = _SUB_CONFIGS[sub]
            if field not in {f.name for f in dataclasses.fields(cls)}:
                raise ValueError(f"unknown environment option {key!r}: {cls.__name__} has no field {field!r}")
            raise ValueError(f"environment option {key}={value!r} is gone: pass {sub}={cls.__name__}({field}="
                             f"{value!r}) (from mjx_grasp import {cls.__name__})")
    unknown = set(overrides) - fields
    if unknown:
        raise ValueError(f"unknown environment option(s) {sorted(unknown)}")
    subs = {"scene": scene, "reward": reward, "warp": warp}
    for name, value in subs.items():
        if value is not None and not isinstance(value, _SUB_CONFIGS[name]):
            raise TypeError(f"{name}: expected a {_SUB_CONFIGS[name].__name__}, got {type(value).__name__}")
    cfg = dataclasses.replace(PRESETS[preset], **overrides, **{k: v for k, v in subs.items() if v is not None})
    cfg.validate()
    return cfg


# kg and kg m^2 on each DOF of a held object (EnvConfig.hold_object): 1e4 times the heaviest object, so that the
# fingers, not the object, take the contact solve's correction. Without it the held object's reset discards the
# motion the solver gave it and the fingers sink in by 1-2 cm (C MuJoCo, docs/assets.md).
HOLD_ARMATURE = 1e4

# Observation layout: obs[:, :STATE_SIZE] the nominal state (module docstring), then with contacts the 9 x 3
# link forces (N, palm frame).
STATE_SIZE = 17
CONTACT_SIZE = 27


class _ObjectScene:
    """Static, host-side pieces of one object's scene: the physics backend and the pre-grasp table as device
    arrays. ``batch``: the object's sub-batch (the warp backend sizes its shared contact buffer by it)."""

    def __init__(self, obj: objects_lib.ObjectModel, grasps: pregrasps_lib.PregraspSet, cfg: EnvConfig,
                 batch: int):
        self.name = obj.name
        xml = scene_lib.scene_xml(obj, cfg.scene)
        self.xml_sha256 = hashlib.sha256(xml.encode()).hexdigest()     # hand and object geometry, contact pairs
        self.mj_model = scene_lib.compile_xml(xml)
        self.substeps = cfg.substeps(obj.name)
        self.backend = backend_lib.make(self.mj_model, batch, cfg.impl, cfg.warp.for_object(obj.name))
        self.model = self.backend.model
        self.idx = scene_lib.index(self.mj_model)
        self.grasps = grasps
        pos, quat = grasps.object_pose_in_hand()
        self.obj_pos = jnp.asarray(pos, jnp.float32)          # [N, 3]
        self.obj_quat = jnp.asarray(quat, jnp.float32)        # [N, 4]
        self.spread = jnp.asarray(grasps.spread, jnp.float32)  # [N]
        self.surface = jnp.asarray(obj.surface_points, jnp.float32)  # [S, 3] object frame
        self.geom_link = jnp.asarray(self.idx.geom_link)
        self.template = self.backend.template
        self.reset_pool = jnp.asarray(grasps.split(cfg.split))
        if self.reset_pool.size == 0:
            raise ValueError(f"object {obj.name!r} has no pre-grasps in split {cfg.split!r}")


class GraspEnv:
    """Hand + object scenes stepped as one batch. See the module docstring."""

    def __init__(self, objects: Sequence[objects_lib.ObjectModel], grasps: Sequence[pregrasps_lib.PregraspSet],
                 cfg: EnvConfig, pregrasp_ids: Sequence[np.ndarray] | np.ndarray | None = None):
        """``pregrasp_ids``: if given, ``reset`` always starts scene i of object o at ``pregrasp_ids[o][i]``
        (Table I's one policy per pre-grasp, evaluation on every test pre-grasp) instead of sampling ``cfg.split``."""
        cfg.validate()
        if len(objects) != len(grasps) or not objects:
            raise ValueError("need one pre-grasp set per object, and at least one object")
        if cfg.num_envs % len(objects):
            raise ValueError(f"num_envs {cfg.num_envs} must be a multiple of the number of objects ({len(objects)})")
        self.cfg = cfg
        self.sub_batch = cfg.num_envs // len(objects)
        self.scenes = tuple(_ObjectScene(o, g, cfg, self.sub_batch) for o, g in zip(objects, grasps))
        self.fixed_ids = None
        if pregrasp_ids is not None:
            ids = pregrasp_ids if isinstance(pregrasp_ids, (tuple, list)) else [pregrasp_ids]
            if len(ids) != len(self.scenes):
                raise ValueError(f"need one pre-grasp id array per object ({len(self.scenes)})")
            for s, i in zip(self.scenes, ids):
                i = np.asarray(i)
                if i.shape != (self.sub_batch,) or i.min() < 0 or i.max() >= len(s.grasps):
                    raise ValueError(f"pre-grasp ids of {s.name!r}: need {self.sub_batch} indices in "
                                     f"[0, {len(s.grasps)}), got shape {i.shape}")
            self.fixed_ids = tuple(jnp.asarray(i, jnp.int32) for i in ids)

    # -- brax-style interface -------------------------------------------------------------------------------
    @property
    def num_envs(self) -> int:
        return self.cfg.num_envs

    @property
    def episode_length(self) -> int:
        return self.cfg.episode_steps

    @property
    def observation_size(self) -> int:
        return STATE_SIZE + (CONTACT_SIZE if self.cfg.contacts else 0)

    @property
    def action_size(self) -> int:
        return 4

    @property
    def objects(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.scenes)

    def identity(self) -> dict:
        """What defines these episodes, json-able: the objects, the physics backend, sha256 of the whole
        `EnvConfig`, of each scene's MJCF and pre-grasp poses, and of the fixed pre-grasp ids. A checkpoint keeps it
        so that a training never resumes on other episodes (train.trpo)."""
        def sha(x) -> str:
            return hashlib.sha256(json.dumps(x, sort_keys=True, default=str).encode()).hexdigest()

        return {"objects": list(self.objects), "impl": self.cfg.impl,
                "config_sha256": sha(dataclasses.asdict(self.cfg)),
                "scene_xml_sha256": [s.xml_sha256 for s in self.scenes],
                # poses, spreads, split and regions; not the physics scores (a score pass changes no episode; the
                # fixed ids they chose are hashed below)
                "pregrasps_sha256": [s.grasps.pose_hash() for s in self.scenes],
                "fixed_ids_sha256": (None if self.fixed_ids is None
                                     else sha([np.asarray(i).tolist() for i in self.fixed_ids]))}

    def reset(self, rng: jax.Array) -> State:
        """Start every scene at a pre-grasp drawn uniformly from ``cfg.split`` (per object), or at the fixed ones."""
        return self.reset_to(*self.reset_pregrasps(rng))

    def reset_pregrasps(self, rng: jax.Array) -> tuple[jax.Array, tuple[jax.Array, ...]]:
        """What ``reset(rng)`` draws: ``(key for reset_to, ids)``, ``ids[o]`` ``[b]`` pre-grasp indices of object o."""
        keys = jax.random.split(rng, len(self.scenes) + 1)
        if self.fixed_ids is not None:
            return keys[0], self.fixed_ids
        return keys[0], tuple(s.reset_pool[jax.random.randint(k, (self.sub_batch,), 0, s.reset_pool.shape[0])]
                              for s, k in zip(self.scenes, keys[1:]))

    def reset_to(self, rng: jax.Array, pregrasp_ids: Sequence[jax.Array] | jax.Array) -> State:
        """Start scene i of object o at pre-grasp ``pregrasp_ids[o][i]`` (indices into that object's set).

        For one object, ``pregrasp_ids`` may be a single ``[B]`` array.
        """
        if not isinstance(pregrasp_ids, (tuple, list)):
            pregrasp_ids = (pregrasp_ids,)
        if len(pregrasp_ids) != len(self.scenes):
            raise ValueError(f"need one id array per object ({len(self.scenes)})")
        datas, ups = [], []
        for s, ids in zip(self.scenes, pregrasp_ids):
            ids = jnp.asarray(ids)
            if ids.shape != (self.sub_batch,):
                raise ValueError(f"pre-grasp ids of {s.name!r} must have shape ({self.sub_batch},), got {ids.shape}")
            datas.append(jax.vmap(lambda i, s=s: self._initial_data(s, i))(ids))
            ups.append(math.quat_rotate(s.obj_quat[ids], jnp.array([0.0, 0.0, 1.0])))
        datas = tuple(datas)
        info = {
            "t": jnp.zeros((), jnp.int32),
            "rng": rng,
            "pregrasp": jnp.concatenate([jnp.asarray(i, jnp.int32) for i in pregrasp_ids]),
            "up": jnp.concatenate(ups),
            "unstable": jnp.zeros(self.num_envs, bool),
            "inexact": jnp.zeros(self.num_envs, bool),
            "last_action": jnp.zeros((self.num_envs, 4)),
        }
        q = self._quantities(datas)
        info["link_forces"] = q["link_forces"]
        info["grasp"] = q["grasp"]
        if self.cfg.hold_object:
            info["hold"] = jnp.ones(self.num_envs, bool)
            info["hold_pose"] = jnp.concatenate(
                [d.qpos[:, s.idx.object_qpos:s.idx.object_qpos + 7] for s, d in zip(self.scenes, datas)])
        rng, k_obs = jax.random.split(rng)
        info["rng"] = rng
        obs = self._observe(q, k_obs)
        # The asymmetric critic's input (train.trpo): the noise-free 44-D observation; the policy never sees it.
        info["critic_obs"] = self._observe(q, None, privileged=True)
        zeros = jnp.zeros(self.num_envs)
        metrics = {k: zeros for k in self.metric_names()}
        return State(pipeline_state=datas, obs=obs, reward=zeros, done=jnp.zeros(self.num_envs), metrics=metrics,
                     info=info)

    def step(self, state: State, action: jax.Array) -> State:
        """One control step of every scene; the last one of the episode also runs the drop test."""
        cfg = self.cfg
        a = read_action(action)
        t = state.info["t"] + 1
        last = t >= cfg.episode_steps
        # Control steps to simulate: the policy's, plus on the last step both drop-test phases. One loop
        # with a scalar trip count keeps a single copy of the physics in the compiled program.
        n_ctrl = jnp.where(last, 1 + 2 * cfg.drop_steps, 1)
        holds = (zip(self._split(state.info["hold"]), self._split(state.info["hold_pose"])) if cfg.hold_object
                 else [None] * len(self.scenes))
        results = [
            self._advance(s, d, a_s, u_s, up_s, n_ctrl, h_s)
            for s, d, a_s, u_s, up_s, h_s in zip(self.scenes, state.pipeline_state, self._split(a),
                                                 self._split(state.info["unstable"]), self._split(state.info["up"]),
                                                 holds)
        ]
        datas = tuple(r[0] for r in results)
        unstable, worst, q, over = jax.tree.map(lambda *xs: jnp.concatenate(xs), *[r[1:] for r in results])
        inexact = state.info["inexact"] | over
        drop_success = last & (worst <= cfg.drop_radius) & ~unstable

        rng, k_obs = jax.random.split(state.info["rng"])
        obs = self._observe(q, k_obs)
        terms = reward_lib.terms(state.info["grasp"], q["grasp"], a, q["obj_vel"], drop_success)
        reward, parts = reward_lib.weighted(cfg.reward, terms)
        reward = jnp.where(unstable, 0.0, reward)
        parts = {k: jnp.where(unstable, 0.0, v) for k, v in parts.items()}  # logged terms add up to the reward
        metrics = {
            **parts,
            "success": drop_success.astype(jnp.float32),
            "drop_displacement": jnp.where(last, worst, 0.0),
            "unstable": unstable.astype(jnp.float32),
            "n_contact": q["grasp"].n_contact.astype(jnp.float32),
            "tip_distance": q["grasp"].tip_distance,
            # 1: some physics step of this control step (drop test included) left out a pair that may touch
            # (SceneConfig.max_pairs too small for the scene's state); always 0 without a cull.
            "broadphase_overflow": over.astype(jnp.float32),
            # 1: some control step since the reset was inexact as above, i.e. the episode's outcome is approximate.
            "inexact": inexact.astype(jnp.float32),
        }
        info = {
            **state.info,
            "t": t,
            "rng": rng,
            "unstable": unstable,
            "inexact": inexact,
            "last_action": a,
            "link_forces": q["link_forces"],
            "grasp": q["grasp"],
            "critic_obs": self._observe(q, None, privileged=True),
        }
        # The episode's end (the drop test) is a termination: no info["truncation"], so learners read zeros.
        done = jnp.full(self.num_envs, last, dtype=jnp.float32)
        return state.replace(pipeline_state=datas, obs=obs, reward=reward, done=done, metrics=metrics, info=info)

    def _advance(self, s: _ObjectScene, d: mjx.Data, ctrl: jax.Array, unstable: jax.Array, up: jax.Array,
                 n_ctrl: jax.Array, hold: tuple[jax.Array, jax.Array] | None = None):
        """Simulate ``n_ctrl`` control steps of one object's sub-batch holding ``ctrl [b, 4]``.

        Control step 0 is the policy's (no external force); steps 1..D push the object up, D+1..2D down
        (``drop_force`` N along ``up [b, 3]``). A scene that explodes is rolled back and frozen.
        Returns ``(data, unstable [b], worst [b] m: max COM excursion during the drop test, quantities after
        step 0, broad-phase overflow [b] bool)``.
        """
        cfg = self.cfg
        q0 = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), jax.eval_shape(lambda x: self._scene_quantities(s, x), d))

        def body(i, carry):
            d, bad, worst, q, over = carry
            sign = jnp.where(i <= cfg.drop_steps, 1.0, -1.0)
            force = jnp.where(i == 0, 0.0, sign * cfg.drop_force) * up
            held = None if hold is None else (hold[0] & (i == 0), hold[1])   # (EnvConfig.hold_object)
            d1, over1 = self._physics(s, d, ctrl, force, s.substeps, held)
            over = over | (over1 & ~bad)
            bad = bad | self._exploded(d1)
            d = s.backend.select(bad, d, d1)
            q = jax.lax.cond(i == 0, lambda: self._scene_quantities(s, d), lambda: q)
            dist = jnp.linalg.norm(self._object_pos(s, d) - q["obj_pos"], axis=-1)
            worst = jnp.where(i > 0, jnp.maximum(worst, dist), worst)
            return d, bad, worst, q, over

        carry = (d, unstable, jnp.zeros(self.sub_batch), q0, jnp.zeros(self.sub_batch, bool))
        return jax.lax.fori_loop(0, n_ctrl, body, carry)

    @staticmethod
    def metric_names() -> tuple[str, ...]:
        return tuple(f"reward/{k}" for k in reward_lib.TERMS) + (
            "success", "drop_displacement", "unstable", "n_contact", "tip_distance", "broadphase_overflow", "inexact")

    # -- internals --------------------------------------------------------------------------------------------
    def _split(self, x: jax.Array) -> list[jax.Array]:
        n = self.sub_batch
        return [x[i * n:(i + 1) * n] for i in range(len(self.scenes))]

    @staticmethod
    def start_qpos(s: _ObjectScene, i: jax.Array) -> jax.Array:
        """``[nq]``: scene ``s`` at its pre-grasp ``i`` (the spread, the object's pose in the hand), before ``forward``."""
        qpos = s.template.qpos
        qpos = qpos.at[s.idx.spread_qpos].set(s.spread[i])
        qpos = qpos.at[s.idx.object_qpos:s.idx.object_qpos + 3].set(s.obj_pos[i])
        return qpos.at[s.idx.object_qpos + 3:s.idx.object_qpos + 7].set(s.obj_quat[i])

    def _initial_data(self, s: _ObjectScene, i: jax.Array) -> mjx.Data:
        d = s.template.replace(qpos=self.start_qpos(s, i), qvel=jnp.zeros_like(s.template.qvel))
        return s.backend.forward(d)

    def _physics(self, s: _ObjectScene, d: mjx.Data, ctrl: jax.Array, force: jax.Array,
                 n: int, hold: tuple[jax.Array, jax.Array] | None = None) -> tuple[mjx.Data, jax.Array]:
        """``n`` physics steps of a sub-batch with ``ctrl [b, 4]`` and a force ``[b, 3]`` N on the object's COM.

        Returns the data and ``[b]`` bool: some step was not exact (JAX: the broad phase left out a pair that
        may touch, never without ``SceneConfig.max_pairs``; warp: a contact or constraint buffer overflowed)."""
        xfrc = jnp.zeros_like(d.xfrc_applied).at[:, s.idx.object_body, :3].set(force)
        d = d.replace(ctrl=ctrl, xfrc_applied=xfrc)
        if hold is None:
            return s.backend.steps(d, n)
        mask, pose = hold                    # [b] bool, [b, 7]: EnvConfig.hold_object
        a, v = s.idx.object_qpos, s.idx.object_qvel
        free = jnp.asarray(s.model.dof_armature)
        armature = jnp.where(mask[:, None], free.at[v:v + 6].set(HOLD_ARMATURE), free)

        def one(_, carry):
            d, over = carry
            d, o = s.backend.steps(d, 1, armature)
            qpos = d.qpos.at[:, a:a + 7].set(jnp.where(mask[:, None], pose, d.qpos[:, a:a + 7]))
            qvel = d.qvel.at[:, v:v + 6].set(jnp.where(mask[:, None], 0.0, d.qvel[:, v:v + 6]))
            return d.replace(qpos=qpos, qvel=qvel), over | o
        return jax.lax.fori_loop(0, n, one, (d, jnp.zeros(d.qpos.shape[0], bool)))

    def _exploded(self, d: mjx.Data) -> jax.Array:
        finite = jnp.all(jnp.isfinite(d.qpos), axis=-1) & jnp.all(jnp.isfinite(d.qvel), axis=-1)
        fast = jnp.any(jnp.abs(d.qvel) > self.cfg.max_speed, axis=-1)
        return ~finite | fast

    def _object_pos(self, s: _ObjectScene, d: mjx.Data) -> jax.Array:
        return d.qpos[:, s.idx.object_qpos:s.idx.object_qpos + 3]

    def _quantities(self, datas: tuple[mjx.Data, ...]) -> dict:
        """Observation and reward ingredients of every scene, concatenated over objects."""
        parts = [self._scene_quantities(s, d) for s, d in zip(self.scenes, datas)]
        return jax.tree.map(lambda *xs: jnp.concatenate(xs), *parts)

    def _scene_quantities(self, s: _ObjectScene, d: mjx.Data) -> dict:
        """Observation and reward ingredients of one object's sub-batch (world = hand frame, SI units)."""
        palm_pos = d.site_xpos[:, s.idx.palm_site]                 # [b, 3]
        palm_rot = d.site_xmat[:, s.idx.palm_site].reshape(-1, 3, 3)
        obj_pos = self._object_pos(s, d)
        obj_quat = d.qpos[:, s.idx.object_qpos + 3:s.idx.object_qpos + 7]
        obj_rot = d.xmat[:, s.idx.object_body].reshape(-1, 3, 3)
        v_lin = d.qvel[:, s.idx.object_qvel:s.idx.object_qvel + 3]           # world frame
        w_body = d.qvel[:, s.idx.object_qvel + 3:s.idx.object_qvel + 6]      # object frame
        w_world = jnp.einsum("bij,bj->bi", obj_rot, w_body)
        forces = s.backend.link_forces(d, s.geom_link, palm_rot)              # [b, 9, 3]
        surface = obj_pos[:, None, :] + jnp.einsum("bij,sj->bsi", obj_rot, s.surface)  # [b, S, 3]
        tips = d.site_xpos[:, s.idx.tip_sites]                                  # [b, 3, 3]
        tip_dist = jnp.min(jnp.linalg.norm(tips[:, :, None] - surface[:, None], axis=-1), axis=-1)
        to_palm = lambda v: jnp.einsum("bji,bj->bi", palm_rot, v)              # R^T v
        palm_quat = math.mat_to_quat(palm_rot)
        return {
            "joints": d.qpos[:, s.idx.actuated_qpos],
            "obj_pos": obj_pos,
            "obj_pos_palm": to_palm(obj_pos - palm_pos),
            "obj_quat_palm": math.quat_mul(math.quat_conj(palm_quat), obj_quat),
            "obj_vel": v_lin,
            "twist_palm": jnp.concatenate([to_palm(v_lin), to_palm(w_world)], axis=-1),
            "link_forces": forces,
            "grasp": reward_lib.GraspQuantities(
                n_contact=contacts_lib.links_in_contact(forces, self.cfg.contact_threshold),
                hand_distance=jnp.linalg.norm(obj_pos - palm_pos, axis=-1),
                tip_distance=jnp.mean(tip_dist, axis=-1),
            ),
        }

    def _observe(self, q: dict, rng: jax.Array | None, privileged: bool = False) -> jax.Array:
        """The policy's observation ``[B, 17 or 44]``; with ``privileged``, the critic's ``[B, 44]`` instead:
        the true pose (no noise, ``rng`` unused) and the link forces whatever ``cfg.contacts`` says."""
        cfg = self.cfg
        pos, quat = q["obj_pos_palm"], q["obj_quat_palm"]
        if cfg.pose_noise and not privileged:
            pos, quat = noise_lib.noisy_pose(rng, pos, quat, cfg.noise_pos_radius, cfg.noise_max_angle)
        # A quaternion and its negative are one rotation: fix the sign so the observation is continuous.
        quat = quat * jnp.where(quat[:, :1] < 0, -1.0, 1.0)
        parts = [q["joints"], pos, quat, q["twist_palm"]]
        if cfg.contacts or privileged:
            parts.append(q["link_forces"].reshape(self.num_envs, CONTACT_SIZE))
        obs = jnp.concatenate(parts, axis=-1)
        return jnp.where(jnp.isfinite(obs), obs, 0.0)


def read_action(action: jax.Array) -> jax.Array:
    """The policy's action [B, 4] as the motors take it: NaN and +-inf read as 0, the rest clipped to [-1, 1]."""
    return jnp.clip(jnp.where(jnp.isfinite(action), action, 0.0), -1.0, 1.0)


def make_env(objects: Sequence[str | objects_lib.ObjectModel] | str | objects_lib.ObjectModel = ("drill",),
             contacts: bool = True, pose_noise: bool = False,
             preset: str = "paper", pregrasps: Sequence[pregrasps_lib.PregraspSet] | None = None,
             pregrasp_ids: Sequence[np.ndarray] | np.ndarray | None = None, *,
             scene: scene_lib.SceneConfig | None = None, reward: reward_lib.RewardConfig | None = None,
             warp: backend_lib.WarpSizes | None = None, **overrides) -> GraspEnv:
    """Build the batched grasp environment (docs/paper.md, "Public interface").

    ``objects``: names from ``mjx_grasp.OBJECTS`` and/or ``objects.ObjectModel``s (a user's mesh:
    ``objects.from_mesh(path, mass)``), or one of either. ``pregrasps``: one set per object; by default the
    stored database (``pregrasps.load``) of named objects; an ``ObjectModel`` has none, so pass them
    (``pregrasps.generate(model)``; the command ``python -m train.trpo --mesh FILE`` does all of it).
    ``scene`` / ``reward`` / ``warp``: the physics, reward weights and warp buffers as typed sub-configs (None: the
    preset's), e.g. ``make_env("drill", scene=SceneConfig(max_pairs=0), reward=RewardConfig(drop=5.0))``;
    ``overrides``: any other ``EnvConfig`` field (``make_config``).
    ``pregrasp_ids``: fixed start pre-grasps (see ``GraspEnv``).
    """
    if isinstance(objects, (str, objects_lib.ObjectModel)):
        objects = (objects,)
    objects = tuple(objects)
    for o in objects:
        if isinstance(o, objects_lib.ObjectModel):
            continue
        if not isinstance(o, str):
            raise TypeError(f"objects: expected names or objects.ObjectModel, got {type(o).__name__}")
        if o not in objects_lib.OBJECTS:
            raise ValueError(f"unknown object {o!r}: expected one of {objects_lib.OBJECTS}, or an "
                             f"objects.ObjectModel (a mesh file's: objects.from_mesh(path, mass))")
    names = tuple(o.name if isinstance(o, objects_lib.ObjectModel) else o for o in objects)
    if len(set(names)) != len(names):
        raise ValueError(f"objects listed twice: {names}")
    cfg = make_config(preset, contacts=contacts, pose_noise=pose_noise, scene=scene, reward=reward, warp=warp,
                      **overrides)
    if pregrasps is None:
        own = [o.name for o in objects if isinstance(o, objects_lib.ObjectModel)]
        if own:
            raise ValueError(f"object {own[0]!r} is an ObjectModel and has no stored pre-grasps: pass "
                             f"pregrasps=[...], one set per object (mjx_grasp.pregrasps.generate(model) makes them)")
        pregrasps = [pregrasps_lib.load(n) for n in names]
    models = [o if isinstance(o, objects_lib.ObjectModel) else objects_lib.load(o) for o in objects]
    return GraspEnv(models, list(pregrasps), cfg, pregrasp_ids=pregrasp_ids)
