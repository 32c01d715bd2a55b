"""A small natively batched control task with the grasp env's interface, for tests and demos.

A 2-D point mass must reach a random goal and stay there. obs (7): position, velocity, goal, fraction of the
episode left; action (2): force. Same contract as the grasp env: `reset(rng)`,
`step(state, action)` on a batch of B envs, fixed horizon T (all envs reset together, `done` True on the last
step only), actions clipped to [-1, 1] by the env, a scalar time counter shared by the batch, and a `success`
metric that is only meaningful at the last step. A zero policy never moves (return about -T); a learned
closed-loop policy must steer with the goal it observes.

Variants (all off by default, which is the original task):
- ``time_limit``: the same dynamics as an endless task cut off at T: the end is a truncation (brax's convention,
  ``info["truncation"]`` 1.0 on the last step, next to ``done``), and the observation drops the time left (6-D),
  so that the task is stationary and its value function is the infinite-horizon one. A learner must bootstrap
  with V(s_T) there; treating the cut as terminal makes the return depend on the time left, which the
  observation does not hold.
- ``goal_noise``: the observed goal carries fresh Gaussian noise of that std (m) every step (the reward uses the
  true goal), as the grasp env's pose noise.
- ``critic_obs``: ``info["critic_obs"]`` holds the noise-free observation, a privileged input for an asymmetric
  critic (the grasp env's convention).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class State:
    """brax.envs.base.State-like batch state. obs: [B, D]; reward, done: [B]; metrics: dict of [B]."""

    pipeline_state: Any
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    metrics: dict[str, jax.Array]
    info: dict[str, Any]


@struct.dataclass
class PointMass:
    """Physical state of the batch. pos, vel, goal: [B, 2]; t: [] (policy steps taken, shared)."""

    pos: jax.Array
    vel: jax.Array
    goal: jax.Array
    t: jax.Array


@dataclasses.dataclass(frozen=True)
class PointMassEnv:
    """Batched 2-D reaching task. Hashable by value, so equal envs share jit caches."""

    num_envs: int = 64
    episode_length: int = 50
    dt: float = 0.1
    max_accel: float = 2.0
    damping: float = 0.5
    action_cost: float = 0.01
    success_radius: float = 0.1
    # reset() also accepts per-env keys [B, 2]; the trainer then hands run k its own keys, so that K runs
    # batched in one env reproduce K separate runs exactly.
    per_env_reset_keys: bool = True
    time_limit: bool = False
    goal_noise: float = 0.0
    critic_obs: bool = False

    @property
    def observation_size(self) -> int:
        return 6 if self.time_limit else 7

    @property
    def action_size(self) -> int:
        return 2

    def reset(self, rng: jax.Array) -> State:
        """rng: one key [2] (split over the batch) or per-env keys [B, 2]."""
        keys = jax.random.split(rng, self.num_envs) if rng.ndim == 1 else rng
        start_goal = jax.vmap(lambda k: jax.random.uniform(k, (2, 2), minval=-1.0, maxval=1.0))(keys)
        ps = PointMass(
            pos=start_goal[:, 0], vel=jnp.zeros((self.num_envs, 2)), goal=start_goal[:, 1], t=jnp.asarray(0)
        )
        zeros = jnp.zeros((self.num_envs,))
        metrics = {"distance": self._distance(ps), "success": zeros}
        info = {}
        if self.goal_noise > 0:
            info["rng"] = jax.vmap(lambda k: jax.random.fold_in(k, 1))(keys)
        obs, info = self._observe(ps, info)
        if self.time_limit:
            info["truncation"] = zeros
        return State(ps, obs, zeros, jnp.zeros((self.num_envs,), bool), metrics, info)

    def step(self, state: State, action: jax.Array) -> State:
        """action: [B, 2], unbounded (clipped here)."""
        a = jnp.clip(action, -1.0, 1.0)
        ps = state.pipeline_state
        vel = ps.vel * (1.0 - self.damping * self.dt) + self.max_accel * self.dt * a
        ps = ps.replace(pos=ps.pos + self.dt * vel, vel=vel, t=ps.t + 1)
        dist = self._distance(ps)
        reward = -dist - self.action_cost * jnp.sum(a**2, axis=-1)
        done = jnp.broadcast_to(ps.t >= self.episode_length, dist.shape)
        success = (done & (dist < self.success_radius)).astype(jnp.float32)
        metrics = {"distance": dist, "success": success}
        obs, info = self._observe(ps, dict(state.info))
        if self.time_limit:
            info["truncation"] = done.astype(jnp.float32)   # the end is a time limit, not a terminal state
        return state.replace(pipeline_state=ps, obs=obs, reward=reward, done=done, metrics=metrics, info=info)

    def _observe(self, ps: PointMass, info: dict) -> tuple[jax.Array, dict]:
        """(policy observation, info with the next noise keys and the privileged observation, if any)."""
        obs = self._obs(ps, ps.goal)
        if self.critic_obs:
            info["critic_obs"] = obs
        if self.goal_noise > 0:
            keys = jax.vmap(jax.random.split)(info["rng"])              # [B, 2, 2]
            noise = jax.vmap(lambda k: jax.random.normal(k, (2,)))(keys[:, 1])
            info["rng"] = keys[:, 0]
            obs = self._obs(ps, ps.goal + self.goal_noise * noise)
        return obs, info

    def _obs(self, ps: PointMass, goal: jax.Array) -> jax.Array:
        if self.time_limit:
            return jnp.concatenate([ps.pos, ps.vel, goal], axis=-1)
        # The fraction of the episode left makes the state Markov for the value function: the return-to-go
        # of a fixed-horizon episode depends on the steps remaining.
        left = jnp.broadcast_to(1.0 - ps.t / self.episode_length, ps.pos.shape[:1])[:, None]
        return jnp.concatenate([ps.pos, ps.vel, goal, left], axis=-1)

    @staticmethod
    def _distance(ps: PointMass) -> jax.Array:
        return jnp.linalg.norm(ps.pos - ps.goal, axis=-1)
