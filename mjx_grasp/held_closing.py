"""Kappler's held closing as an env wrapper: the object is held while the fingers close, let go by `ReleaseRule`.

`HeldClosing(env, rule)` wraps a `GraspEnv` built with ``hold_object=True`` (the env holds a scene's object while
``info["hold"]``); its ``step`` runs the env's step, then decides which scenes to let go and tracks what the
score reports. It has the env's ``step(state, action) -> state`` shape, so the score's episode is one
`acting.generate_unroll` like every other rollout. The C MuJoCo twin of the same rule is `c_episode`.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from mjx_grasp.release import ReleaseRule, fingers_done, medial_indices

# The object's position in the palm frame inside the env's observation (env.py's module doc: 4 joint angles,
# then the position). The score turns pose noise off, so it is the true position.
OBS_OBJ_POS = slice(4, 7)


class HeldClosing:
    """The score's closing over a hold-capable env (module doc); ``num_envs`` and ``cfg`` are the env's."""

    def __init__(self, env: Any, rule: ReleaseRule):
        if not env.cfg.hold_object:
            raise ValueError("HeldClosing needs an env built with hold_object=True")
        self.env, self.rule = env, rule
        self.num_envs, self.cfg = env.num_envs, env.cfg
        self._medial_q, self._medial_v = medial_indices(env.scenes[0].mj_model)

    def init(self, state: Any) -> Any:
        """``state`` (from ``env.reset_to``: every object held, ``info["t"]`` 0) with the closing's trackers in its
        info: ``release_step``, ``capped``, ``since``, ``drift``, ``slip`` [B], ``start``, ``ref_pos`` [B, 3]."""
        b = self.num_envs
        zeros, izeros = jnp.zeros(b), jnp.zeros(b, jnp.int32)
        start = state.obs[:, OBS_OBJ_POS]
        return state.replace(info={**state.info, "release_step": izeros,
                                   "capped": jnp.zeros(b, bool), "since": izeros, "ref_pos": start,
                                   "start": start, "drift": zeros, "slip": zeros})

    def step(self, state: Any, action: jax.Array) -> Any:
        """One control step of the env, then the release decision for the scenes still held."""
        cfg, rule, b = self.cfg, self.rule, self.num_envs
        steps = cfg.episode_steps
        cap, settle = rule.cap_steps(cfg.ctrl_dt, steps), rule.settle_steps(cfg.ctrl_dt)
        info = state.info
        t, held = info["t"], info["hold"]          # t: the env's control steps done before this one (scalar)
        st = self.env.step(state, action)
        pos = st.obs[:, OBS_OBJ_POS]         # after the policy's part of the step, before any drop test
        d = st.pipeline_state[0]
        touching = jnp.any(jnp.linalg.norm(st.info["link_forces"].reshape(b, 3, 3, 3), axis=-1)
                           > cfg.contact_threshold, axis=-1)                      # [b, 3] fingers
        done = fingers_done(touching, d.qpos[:, self._medial_q], d.qvel[:, self._medial_v],
                            (t + 1) * cfg.ctrl_dt, rule)
        # On the last step the joints above are the drop test's end: there only the cap can release.
        by_fingers = jnp.all(done, axis=-1) & (t + 1 < steps)
        release = held & (by_fingers | (t + 1 >= cap))
        dist = lambda x, y: jnp.linalg.norm(x - y, axis=-1)
        drift = jnp.where(held, jnp.maximum(info["drift"], dist(pos, info["start"])), info["drift"])
        since = jnp.where(held, 0, info["since"] + 1)     # control steps since the release (0: released now)
        set_ref = (release if settle == 0 else ~held) & (since == settle)
        ref_pos = jnp.where(set_ref[:, None], pos, info["ref_pos"])
        slip = jnp.where(~held & (since > settle), jnp.maximum(info["slip"], dist(pos, ref_pos)), info["slip"])
        return st.replace(info={
            **st.info, "hold": held & ~release, "since": since, "ref_pos": ref_pos,
            "drift": drift, "slip": slip, "release_step": jnp.where(release, t + 1, info["release_step"]),
            "capped": jnp.where(release, ~by_fingers, info["capped"])})

    @staticmethod
    def outputs(state: Any) -> dict[str, jax.Array]:
        """``release_step`` (1-based control step after which the object was let go), ``capped`` (let go by the
        cap, not because every finger was done), ``hold_drift`` (m, largest COM offset from the start while held)
        and ``slip`` (m, largest COM offset from the release reference up to the drop test), all ``[B]``."""
        i = state.info
        return {"release_step": i["release_step"], "capped": i["capped"], "hold_drift": i["drift"],
                "slip": i["slip"]}
