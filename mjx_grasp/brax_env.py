"""The grasp env as a brax ``Env``: one scene a call, for brax's ``VmapWrapper`` / ``EpisodeWrapper`` /
``AutoResetWrapper`` (``brax.envs.training.wrap``) and so for ``brax.training.agents.ppo.train`` unchanged.

``BraxGraspEnv`` wraps a natively batched ``GraspEnv`` of one scene (``num_envs=1``, one object, MJX's JAX
physics) and removes its batch axis; physics, drop test, reward and observation stay the native env's code.
``State.pipeline_state`` is a ``SceneState`` (the MJX data and the episode's bookkeeping, step counter included),
because brax's auto-reset restores ``pipeline_state`` but not ``info``. The drop test's end is a termination
(``info["truncation"]`` 0). ``reset_to`` / ``make_evaluator``: fixed pre-grasps (every test pre-grasp).
``privileged=True``: the observation as brax's dict ``{"state": [17 or 44], "privileged_state": [45]}`` for an
asymmetric critic. Why each choice, and what vmapping costs: docs/ppo.md.
"""

from __future__ import annotations

from mjx_grasp import mjx_import  # noqa: F401, I001  (first: imports mujoco.mjx without its warp lines)
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State
from brax.envs.wrappers import training as brax_wrappers
from flax import struct

from mjx_grasp import acting
from mjx_grasp import env as env_lib
from mjx_grasp import objects as objects_lib
from mjx_grasp import pregrasps as pregrasps_lib

# Native info entries that belong to the episode (restored by brax's AutoResetWrapper with pipeline_state).
_EPISODE_KEYS = ("t", "pregrasp", "up", "unstable", "inexact", "last_action", "link_forces", "grasp", "critic_obs")
PRIVILEGED_SIZE = env_lib.STATE_SIZE + env_lib.CONTACT_SIZE + 1


# The axis name of brax's pmapped learners (``_PMAP_AXIS_NAME`` of its PPO, SAC and APG; tests/test_ppo.py checks).
BRAX_PMAP_AXIS = "i"


def _device_put_replicated(x: Any, devices: Sequence[jax.Device]) -> Any:
    """jax's documented drop-in for the removed ``jax.device_put_replicated``: a leading axis, one copy a device."""
    # jax's pmap returns arrays sharded over a mesh named after its axis. The replicated learner state gets the
    # same sharding, so the pmapped training epoch sees one input sharding from its first call on. With another
    # axis name, the second call missed jit's cache and brax's PPO compiled its epoch twice (docs/ppo.md).
    sharding = jax.sharding.NamedSharding(jax.sharding.Mesh(np.array(devices), (BRAX_PMAP_AXIS,)),
                                          jax.sharding.PartitionSpec(BRAX_PMAP_AXIS))
    return jax.tree.map(lambda v: jax.device_put(jnp.stack([jnp.asarray(v)] * len(devices)), sharding), x)


def install_jax_compat() -> None:
    """brax 0.14.2 (the newest release) still calls ``jax.device_put_replicated`` (its PPO and SAC), which jax
    removed in 0.10: give it back where it is missing, so that brax's learners run unchanged on this jax."""
    try:
        jax.device_put_replicated  # noqa: B018
    except AttributeError:
        jax.device_put_replicated = _device_put_replicated


install_jax_compat()


@struct.dataclass
class SceneState:
    """The adapter's ``pipeline_state``: one scene's native physics state and its per-episode bookkeeping.

    ``data``: the native env's pipeline_state without its batch axis (a tuple of one ``mjx.Data``);
    ``episode``: the native ``info`` entries of ``_EPISODE_KEYS`` without their batch axis (``t``: control steps
    taken this episode, int32 scalar)."""

    data: Any
    episode: dict[str, Any]


def _squeeze(tree: Any) -> Any:
    return jax.tree.map(lambda x: x[0], tree)


def _expand(tree: Any) -> Any:
    return jax.tree.map(lambda x: x[None], tree)


class BraxGraspEnv(Env):
    """One grasp scene as a brax ``Env`` (see the module docstring). Build with ``make_brax_env``."""

    def __init__(self, native: env_lib.GraspEnv, privileged: bool = False):
        if native.num_envs != 1 or len(native.scenes) != 1:
            raise ValueError("BraxGraspEnv wraps a GraspEnv of one scene of one object (num_envs=1); "
                             f"got num_envs={native.num_envs}, objects={native.objects}")
        if native.cfg.impl != "jax":
            # The warp backend sizes one contact buffer for its whole batch at build time: it cannot be vmapped.
            raise ValueError(f"BraxGraspEnv needs MJX's JAX physics (impl='jax'), got impl={native.cfg.impl!r}")
        self.native = native
        self.privileged = privileged

    # -- brax Env interface --------------------------------------------------------------------------------
    @property
    def observation_size(self) -> int | dict[str, tuple[int, ...]]:
        if self.privileged:
            return {"state": (self.native.observation_size,), "privileged_state": (PRIVILEGED_SIZE,)}
        return self.native.observation_size

    @property
    def action_size(self) -> int:
        return self.native.action_size

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def episode_length(self) -> int:
        """Control steps an episode (T); the drop test runs inside the last one. Pass it to brax's training."""
        return self.native.episode_length

    @property
    def object(self) -> str:
        return self.native.objects[0]

    @property
    def grasps(self) -> pregrasps_lib.PregraspSet:
        return self.native.scenes[0].grasps

    def reset(self, rng: jax.Array) -> State:
        """One scene at a pre-grasp drawn uniformly from ``cfg.split`` (or the native env's fixed one)."""
        return self._from_native(self.native.reset(rng), {}, {})

    def reset_to(self, rng: jax.Array, pregrasp_id: jax.Array) -> State:
        """One scene at pre-grasp ``pregrasp_id`` (int scalar, an index into the object's pre-grasp set)."""
        ids = jnp.asarray(pregrasp_id, jnp.int32).reshape(1)
        return self._from_native(self.native.reset_to(rng, ids), {}, {})

    def step(self, state: State, action: jax.Array) -> State:
        """One control step ``action [4]`` in [-1, 1] (clipped); the episode's last one runs the drop test."""
        ps: SceneState = state.pipeline_state
        info = {**_expand({k: v for k, v in ps.episode.items() if k != "t"}), "t": ps.episode["t"],
                "rng": state.info["rng"]}
        obs = state.obs["state"] if self.privileged else state.obs
        native = State(pipeline_state=_expand(ps.data), obs=obs[None], reward=state.reward[None],
                       done=state.done[None], metrics=_expand(state.metrics), info=info)
        return self._from_native(self.native.step(native, action[None]), state.info, state.metrics)

    # -- internals ---------------------------------------------------------------------------------------------
    def _from_native(self, s: State, outer_info: dict, outer_metrics: dict) -> State:
        episode = {k: s.info[k] for k in _EPISODE_KEYS}
        episode = {**_squeeze({k: v for k, v in episode.items() if k != "t"}), "t": episode["t"]}
        obs = s.obs[0]
        if self.privileged:
            left = (self.episode_length - episode["t"]) / self.episode_length
            obs = {"state": obs, "privileged_state": jnp.concatenate([episode["critic_obs"], left[None]])}
        # Keys that brax's wrappers add to info (steps, truncation, episode_metrics, first_*) or to metrics
        # (EvalWrapper's "reward") pass through: a scan over steps needs one pytree structure.
        info = {**outer_info, "rng": s.info["rng"], "pregrasp": episode["pregrasp"]}
        metrics = {**outer_metrics, **_squeeze(s.metrics)}
        return State(pipeline_state=SceneState(data=_squeeze(s.pipeline_state), episode=episode), obs=obs,
                     reward=s.reward[0], done=s.done[0], metrics=metrics, info=info)


def make_brax_env(obj: str | objects_lib.ObjectModel = "drill", contacts: bool = True, pose_noise: bool = False,
                  preset: str = "paper", pregrasps: pregrasps_lib.PregraspSet | None = None,
                  privileged: bool = False, **overrides) -> BraxGraspEnv:
    """The adapter for one object; ``overrides`` as ``mjx_grasp.make_env``'s (``num_envs`` is fixed at 1:
    brax's ``num_envs`` sets the batch). ``impl`` must be ``"jax"``."""
    if "num_envs" in overrides:
        raise ValueError("make_brax_env: the batch is brax's num_envs (the adapter is one scene)")
    if "pregrasp_ids" in overrides:
        raise ValueError("make_brax_env: use reset_to(rng, id) / make_evaluator for fixed pre-grasps")
    native = env_lib.make_env((obj,), contacts=contacts, pose_noise=pose_noise, preset=preset,
                              pregrasps=None if pregrasps is None else [pregrasps], num_envs=1, **overrides)
    return BraxGraspEnv(native, privileged=privileged)


def make_evaluator(env: BraxGraspEnv, make_policy: Callable, pregrasp_ids: Sequence[int] | np.ndarray,
                   deterministic: bool = True) -> Callable[[Any, jax.Array], dict[str, np.ndarray]]:
    """``evaluate(params, key) -> {metric: [N]}``: one episode from each of ``pregrasp_ids`` (N) with brax's
    policy ``make_policy(params, deterministic)``, every env metric of the last step (``success``: 1 held
    through the drop test) and ``episode_return``, from one ``acting.generate_unroll`` over the episode.
    Compiled once for the ids; reuse it for every evaluation."""
    ids = jnp.asarray(np.asarray(pregrasp_ids, np.int32))
    if ids.ndim != 1 or ids.size == 0:
        raise ValueError("pregrasp_ids: need a non-empty 1-D array")
    batch = brax_wrappers.VmapWrapper(env)   # step: jax.vmap(env.step)

    @jax.jit
    def run(params, key):
        k_reset, k_act = jax.random.split(key)
        state = jax.vmap(env.reset_to)(jax.random.split(k_reset, ids.size), ids)
        policy = make_policy(params, deterministic=deterministic)
        keys = jax.random.split(k_act, env.episode_length)
        unroll = acting.generate_unroll(batch, state, lambda s, t: (policy(s.obs, keys[t])[0], ()),
                                        env.episode_length, record=False)
        final = unroll.final
        return {**final.metrics, "episode_return": unroll.sums["return"], "pregrasp": final.info["pregrasp"]}

    def evaluate(params, key):
        # brax hands out params with weak-typed scalars and replicated shardings before training and strong,
        # pmap-sliced ones after: host arrays give both one signature (one trace, one compile; a trace of this
        # program is ~40 s on a 2-core CPU).
        params = jax.tree.map(np.asarray, params)
        return jax.device_get(run(params, key))

    return evaluate
