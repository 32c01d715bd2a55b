"""Issue 18, "a learner that learns": truncation vs termination, the asymmetric critic, the value fit, new options.

All on the toy point mass (train/toy_env.py) but the one grasp-env check (slow). The value-fit test and the
checkpoint test share one env and config (one compile of the iteration).
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import pytest
from flax import serialization

from train import checkpoint as ckpt
from train import networks as nets
from train import trpo
from train.normalize import init_normaliser, init_value_scale, normalise, update_value_scale
from train.toy_env import PointMassEnv


@dataclasses.dataclass(frozen=True)
class WithoutTruncation:
    """The wrapped env with its info emptied: its time-limit end then reads as a termination."""

    env: PointMassEnv

    def __getattr__(self, name):
        if name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)

    def reset(self, rng):
        return self.env.reset(rng).replace(info={})

    def step(self, state, action):
        return self.env.step(state, action).replace(info={})


# ------------------------------------------------------------------------------------ (1) truncation


def test_gae_bootstraps_a_truncation_and_not_a_termination():
    """3 steps, 2 envs ending at the last step: env 0 by a time limit (truncation), env 1 in a terminal state."""
    rewards = jnp.asarray([[1.0, 1.0], [2.0, 2.0], [3.0, 3.0]])
    values = jnp.asarray([[0.5, 0.5], [1.0, 1.0], [2.0, 2.0]])
    last_value = jnp.asarray([10.0, 10.0])          # V(s_T)
    dones = jnp.asarray([[0.0, 0.0], [0.0, 0.0], [1.0, 1.0]])
    truncations = jnp.asarray([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0]])
    f = jax.jit(trpo.gae, static_argnums=(4, 5))
    # By hand, gamma 0.9, lam 1: truncated: G2 = 3 + 0.9 * 10 = 12, G1 = 2 + 0.9 * 12 = 12.8, G0 = 1 + 0.9 * 12.8
    # = 12.52; terminal: G2 = 3, G1 = 2 + 2.7 = 4.7, G0 = 1 + 0.9 * 4.7 = 5.23.
    adv, ret = f(rewards, values, last_value, dones, 0.9, 1.0, truncations)
    np.testing.assert_allclose(ret, [[12.52, 5.23], [12.8, 4.7], [12.0, 3.0]], rtol=1e-6)
    np.testing.assert_allclose(adv, np.asarray(ret) - np.asarray(values), rtol=1e-6)
    # lam 0.5: deltas truncated (1.4, 2.8, 3 + 9 - 2 = 10), terminal (1.4, 2.8, 3 - 2 = 1); A_t = d_t + 0.45 A_t+1:
    # truncated A = (1.4 + 0.45 * 7.3, 2.8 + 0.45 * 10, 10) = (4.685, 7.3, 10); terminal (2.8625, 3.25, 1).
    adv, ret = f(rewards, values, last_value, dones, 0.9, 0.5, truncations)
    np.testing.assert_allclose(adv, [[4.685, 2.8625], [7.3, 3.25], [10.0, 1.0]], rtol=1e-6)
    # No truncations given: every end is terminal (both envs as env 1).
    adv, _ = f(rewards, values, last_value, dones, 0.9, 0.5)
    np.testing.assert_allclose(adv, [[2.8625, 2.8625], [3.25, 3.25], [1.0, 1.0]], rtol=1e-6)


def test_the_env_protocol_carries_truncation_into_the_returns():
    """Through rollout and prepare_batch: the time-limited toy env's last step is bootstrapped with V(s_T); the
    same env without info["truncation"] (and the original task, which has none) is not."""
    config = trpo.TRPOConfig(gamma=0.9)
    limited = PointMassEnv(num_envs=8, episode_length=5, time_limit=True)
    for env, truncated in ((limited, True), (WithoutTruncation(limited), False),
                           (PointMassEnv(num_envs=8, episode_length=5), False)):
        state = trpo.init_state(env, config, seed=1)
        keys = jax.random.split(jax.random.PRNGKey(2), 2)[:, None]
        traj, _ = trpo.rollout(env, state.policy, state.value, state.normaliser, *keys)
        np.testing.assert_array_equal(traj.truncations[0, -1], 1.0 if truncated else 0.0)
        np.testing.assert_array_equal(traj.truncations[0, :-1], 0.0)
        _, batch, _ = trpo.prepare_batch(config, state.normaliser, traj)
        last = batch.returns[0].reshape(5, 8)[-1]
        expected = traj.rewards[0, -1] + (0.9 * traj.last_value[0] if truncated else 0.0)
        np.testing.assert_allclose(last, expected, rtol=1e-6)
        assert np.abs(traj.last_value[0]).min() > 1e-4   # a zero V(s_T) would make the check vacuous


# ---------------------------------------------------------------------------------- (2) asymmetric critic


@dataclasses.dataclass(frozen=True)
class ShiftedCriticObs:
    """The toy env with `delta` added to info["critic_obs"] and `eps` to the observation (traced inputs)."""

    env: PointMassEnv
    delta: jax.Array
    eps: jax.Array

    def __getattr__(self, name):
        if name in ("env", "delta", "eps"):
            raise AttributeError(name)
        return getattr(self.env, name)

    def _shift(self, s):
        return s.replace(obs=s.obs + self.eps, info={**s.info, "critic_obs": s.info["critic_obs"] + self.delta})

    def reset(self, rng):
        return self._shift(self.env.reset(rng))

    def step(self, state, action):
        return self._shift(self.env.step(state, action))


def test_asymmetric_critic_inputs_never_reach_the_policy():
    env = PointMassEnv(num_envs=4, episode_length=6, goal_noise=0.3, critic_obs=True)
    config = trpo.TRPOConfig(asymmetric_critic=True)
    state = trpo.init_state(env, config, seed=0)
    # The policy's input is the observation alone; the critic's the privileged observation + time left.
    assert state.policy.mean[0].kernel.shape[1] == env.observation_size
    assert state.value.mlp[0].kernel.shape[1] == env.observation_size + 1
    assert state.critic_normaliser.mean.shape == (1, env.observation_size + 1)
    keys = jax.random.split(jax.random.PRNGKey(3), 2)[:, None]
    zeros = jnp.zeros((env.num_envs, env.observation_size))

    def outputs(delta, eps):
        traj, _ = trpo.rollout(ShiftedCriticObs(env, delta, eps), state.policy, state.value, state.normaliser, *keys,
                               critic_normaliser=state.critic_normaliser)
        return jnp.sum(traj.actions), jnp.sum(traj.values) + jnp.sum(traj.last_value)

    # the three gradients as one program (one compile, not three op-by-op traces)
    d_actions, d_values, e_actions = jax.jit(lambda z: (jax.grad(lambda d: outputs(d, z)[0])(z),
                                                        jax.grad(lambda d: outputs(d, z)[1])(z),
                                                        jax.grad(lambda e: outputs(z, e)[0])(z)))(zeros)
    np.testing.assert_array_equal(d_actions, 0.0)       # no action depends on the critic's inputs
    assert np.abs(d_values).max() > 1e-3                 # while the values do (the check is not vacuous)
    assert np.abs(e_actions).max() > 1e-3                # and the actions on the policy's observation
    # The policy update reads no critic input: the same batch with other critic inputs gives the same step.
    traj, _ = trpo.rollout(env, state.policy, state.value, state.normaliser, *keys,
                           critic_normaliser=state.critic_normaliser)
    norm, batch, _ = trpo.prepare_batch(config, state.normaliser, traj)
    update = jax.jit(trpo.policy_update, static_argnums=0)
    p1, _ = update(config, state.policy, norm, batch)
    p2, _ = update(config, state.policy, norm, batch.replace(critic_obs=batch.critic_obs + 100.0))
    for a, b in zip(jax.tree_util.tree_leaves(p1), jax.tree_util.tree_leaves(p2)):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("time_limit, left", [(False, [1.0, 0.75, 0.5, 0.25]), (True, [1.0] * 4)])
def test_asymmetric_critic_sees_the_time_left_and_unmasked_inputs(time_limit, left):
    """Without info["critic_obs"] the critic's input is the unmasked observation + (T - t) / T; where the end is a
    truncation (a time limit that is not part of the task), a constant 1 instead of the time left."""
    env = PointMassEnv(num_envs=4, episode_length=4, time_limit=time_limit)
    config = trpo.TRPOConfig(asymmetric_critic=True)
    seen = np.ones((1, env.observation_size), np.float32)
    seen[0, 4:6] = 0.0                                   # the policy does not see the goal; the critic does
    state = trpo.init_state(env, config, seed=0, obs_seen=seen)
    np.testing.assert_array_equal(state.critic_normaliser.seen, 1.0)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)[:, None]
    traj, _ = trpo.rollout(env, state.policy, state.value, state.normaliser, *keys,
                           critic_normaliser=state.critic_normaliser)
    np.testing.assert_array_equal(traj.critic_obs[0, :, :, :-1], traj.obs[0])
    np.testing.assert_allclose(traj.critic_obs[0, :, 0, -1], left)


# -------------------------------------------------------------------------------------- (3) value fit


FIT_ENV = PointMassEnv(num_envs=128, episode_length=50, time_limit=True)
# Value-target normalisation, a 10-epoch value fit at Adam 1e-3 (baselines' MuJoCo vf_stepsize), lam 0.95 and a
# quieter initial policy (std e^-1.5): the fit's targets then carry little action noise, and what is left is
# whether the fit follows them. Measured (seeds 0-2): EV 0.83-0.89 from iteration 6 on; without the truncation
# bootstrap 0.58 at iteration 8; with baselines' raw-target fit (3 epochs at 3e-4) about 0 throughout.
FIT_CONFIG = dataclasses.replace(trpo.PRESETS["baselines"], normalize_value_targets=True, vf_epochs=10, vf_lr=1e-3,
                                 lam=0.95, init_log_std=-1.5)


def test_value_fit_reaches_a_high_explained_variance_on_a_time_limited_task():
    _, history = trpo.train(FIT_ENV, FIT_CONFIG, seed=0, iterations=10)
    ev = history["explained_variance"][:, 0]              # of each batch, by the values fitted before it
    assert ev[-3:].mean() > 0.8, ev
    assert np.isfinite(history["explained_variance_fit"]).all()
    assert history["value_target_std"][-1, 0] > 5.0        # the returns' scale (about -60 +- 15) is tracked
    # The same learner, the time limit read as a termination: the targets then depend on the time left, which
    # the observation does not hold.
    _, cut = trpo.train(WithoutTruncation(FIT_ENV), FIT_CONFIG, seed=0, iterations=10)
    assert cut["explained_variance"][-3:, 0].mean() < ev[-3:].mean() - 0.1


# ----------------------------------------------------------------------------------------- new options


def test_new_config_fields_reject_bad_values():
    bad = {
        "line_search_shrink": [0.0, 1.0, -0.5, 1.5, float("nan"), "0.5"],
        "normalize_observations": [1, "yes", None],
        "normalize_value_targets": [0, "no"],
        "value_target_rate": [0.0, -0.1, 1.5, float("inf")],
        "asymmetric_critic": [1, None],
        "mean_last_action": ["true", 0],
        "init_log_std": [float("nan"), float("inf"), "0"],
        "vf_epochs": [0, -1, 2.5],
        "vf_num_minibatches": [0, 1.0],
        "vf_lr": [0.0, -1e-3],
        "max_kl": [0.0, -0.01],
        "gamma": [0.0, 1.01, float("nan"), "0.99"],
        "lam": [-0.1, 1.5, None],
    }
    for name, values in bad.items():
        for v in values:
            with pytest.raises(ValueError, match=f"TRPOConfig.{name} must be"):
                trpo.TRPOConfig(**{name: v})
    for name, good in (("line_search_shrink", 0.8), ("value_target_rate", 1.0), ("init_log_std", -1.0),
                       ("mean_last_action", True), ("normalize_observations", False), ("gamma", 1.0), ("lam", 0.0)):
        assert getattr(trpo.TRPOConfig(**{name: good}), name) == good
    with pytest.raises(ValueError, match="mean_last_action needs episodes"):
        trpo.init_state(PointMassEnv(num_envs=4, episode_length=1), trpo.TRPOConfig(mean_last_action=True))
    state = trpo.init_state(PointMassEnv(num_envs=4, episode_length=3), trpo.TRPOConfig())
    with pytest.raises(ValueError, match="asymmetric_critic is True but the train state lacks"):
        trpo.iteration(PointMassEnv(num_envs=4, episode_length=3), trpo.TRPOConfig(asymmetric_critic=True), state)


def test_baselines_preset_is_trpo_mpi_defaults():
    """`trpo_mpi.learn()`'s defaults (baselines/trpo_mpi/trpo_mpi.py): any drift of the preset fails here."""
    b = trpo.PRESETS["baselines"]
    expected = dict(max_kl=0.001, cg_iters=10, cg_damping=1e-2, gamma=0.99, lam=1.0, ent_coef=0.0, vf_lr=3e-4,
                    vf_epochs=3, line_search_steps=10, line_search_shrink=0.5, fvp_subsample=5, init_log_std=0.0,
                    normalize_observations=True, obs_clip=5.0, obs_var_floor=1e-2, normalize_advantages=True,
                    normalize_value_targets=False, asymmetric_critic=False, mean_last_action=False)
    assert {k: getattr(b, k) for k in expected} == expected
    # The dataclass defaults are baselines' too (what tests and stored checkpoints rely on).
    assert trpo.TRPOConfig() == b


def test_line_search_shrink_and_unnormalised_observations():
    # 1-D: surrogate -(x - 1)^2, KL x^2, a step of 100 from 0, max_kl 1 (accept x <= sqrt(1.5)): the first step
    # size that fits is 100 * 0.5^7 = 0.78 with baselines' halving, 100 * 0.1^2 = 1 with a shrink of 0.1.
    losses = lambda th: (-((th[0] - 1.0) ** 2), th[0] ** 2)  # noqa: E731
    theta, step = jnp.zeros(1), jnp.full(1, 100.0)
    half = trpo.line_search(losses, theta, step, jnp.asarray(-1.0), 1.0)
    tenth = trpo.line_search(losses, theta, step, jnp.asarray(-1.0), 1.0, shrink=0.1)
    assert int(half.halvings) == 7 and int(tenth.halvings) == 2
    np.testing.assert_allclose(tenth.theta, [1.0], rtol=1e-6)
    x = jnp.asarray([[10.0, -20.0, 3.0]])
    raw = init_normaliser(3, seen=jnp.asarray([1.0, 0.0, 1.0]), enabled=False)
    np.testing.assert_array_equal(normalise(raw, x), [[10.0, 0.0, 3.0]])
    assert float(normalise(init_normaliser(3), x)[0, 0]) == 5.0        # enabled: clipped at +-5
    state = trpo.init_state(PointMassEnv(num_envs=4), trpo.TRPOConfig(normalize_observations=False))
    assert not state.normaliser.enabled


def test_value_scale_and_its_output_preservation():
    scale = update_value_scale(init_value_scale(), jnp.asarray([-70.0, -50.0]), rate=0.1)   # first batch: as is
    np.testing.assert_allclose([scale.mean, scale.std], [-60.0, 10.0], rtol=1e-5)
    moved = update_value_scale(scale, jnp.asarray([0.0, 2.0]), rate=0.1)
    np.testing.assert_allclose(moved.mean, 0.9 * -60.0 + 0.1 * 1.0, rtol=1e-6)
    params = nets.init_value(jax.random.PRNGKey(0), 3, (8, 8))
    x = jax.random.normal(jax.random.PRNGKey(1), (16, 3))
    new = nets.rescale_value_head(params, scale.mean, scale.std, moved.mean, moved.std)
    np.testing.assert_allclose(nets.value(new, x) * moved.std + moved.mean,
                               nets.value(params, x) * scale.std + scale.mean, rtol=1e-5, atol=1e-4)
    assert not np.allclose(nets.value(new, x), nets.value(params, x))


def test_mean_last_action_sends_the_mean_and_leaves_that_step_out_of_the_surrogate():
    env = PointMassEnv(num_envs=8, episode_length=4)
    config = trpo.TRPOConfig(mean_last_action=True)
    state = trpo.init_state(env, config, seed=0)
    keys = jax.random.split(jax.random.PRNGKey(5), 2)[:, None]
    traj, _ = trpo.rollout(env, state.policy, state.value, state.normaliser, *keys, mean_last_action=True)
    policy0, norm0 = trpo.policy_of(state)
    mean = trpo.act(policy0, norm0, traj.obs[0])                          # [T, M, A]
    np.testing.assert_allclose(traj.actions[0, -1], mean[-1], rtol=1e-6, atol=1e-8)  # the last step: the mean
    assert np.abs(traj.actions[0, :-1] - mean[:-1]).min() > 1e-4           # the others: samples
    norm, batch, _ = trpo.prepare_batch(config, state.normaliser, traj)
    w = np.asarray(batch.weights[0]).reshape(4, 8)
    np.testing.assert_array_equal(w, np.r_[np.ones((3, 8)), np.zeros((1, 8))])
    adv = np.asarray(batch.advantages[0]).reshape(4, 8)
    np.testing.assert_allclose([adv[:3].mean(), adv[:3].std()], [0.0, 1.0], atol=1e-5)
    # Whatever action (and advantage) the last step holds, the policy step is the same: it is not in the
    # surrogate. With the weights dropped the same change moves the step (the check has power).
    update = jax.jit(trpo.policy_update, static_argnums=0)
    adv_in = batch.advantages.reshape(1, 4, 8).at[:, -1].set(1.0).reshape(batch.advantages.shape)
    moved = batch.actions.reshape(1, 4, 8, -1).at[:, -1].add(1.0).reshape(batch.actions.shape)
    flat = lambda p: np.asarray(jax.flatten_util.ravel_pytree(p)[0], np.float64)  # noqa: E731
    p1, _ = update(config, state.policy, norm, batch)
    p2, _ = update(config, state.policy, norm, batch.replace(actions=moved, advantages=adv_in))
    np.testing.assert_array_equal(flat(p1), flat(p2))
    q1, _ = update(config, state.policy, norm, batch.replace(weights=None, advantages=adv_in))
    q2, _ = update(config, state.policy, norm, batch.replace(weights=None, advantages=adv_in, actions=moved))
    assert np.linalg.norm(flat(q2) - flat(q1)) > 0.05 * np.linalg.norm(flat(q1) - flat(state.policy))


# ---------------------------------------------------------------------------------------- checkpoints


def test_new_state_fields_round_trip_and_old_checkpoints_still_resume(tmp_path):
    env = FIT_ENV
    config = dataclasses.replace(FIT_CONFIG, asymmetric_critic=True)
    full, _ = trpo.train(env, config, seed=1, iterations=2)
    trpo.train(env, config, seed=1, iterations=1, checkpoint_dir=tmp_path / "a")
    resumed, _ = trpo.train(env, config, seed=1, iterations=2, checkpoint_dir=tmp_path / "a", resume=True)
    for x, y in zip(jax.tree_util.tree_leaves(resumed), jax.tree_util.tree_leaves(full)):
        np.testing.assert_array_equal(x, y)
    assert resumed.critic_normaliser is not None and resumed.value_scale is not None
    # A shape-only template from the checkpoint's meta alone (as train/render.py builds one) fits it.
    (_, path), = ckpt.list_checkpoints(tmp_path / "a")[-1:]
    _, meta, _, _ = ckpt.read(path)
    assert meta["critic_observation_size"] == env.observation_size
    shape = SimpleNamespace(num_envs=1, observation_size=meta["observation_size"], action_size=meta["action_size"],
                            critic_observation_size=meta["critic_observation_size"])
    restored, *_ = ckpt.load(path, trpo.init_state(shape, config, 1, 1))
    np.testing.assert_array_equal(restored.value.mlp[0].kernel, resumed.value.mlp[0].kernel)

    # A checkpoint written before the new fields (no critic_normaliser / value_scale in the state, none of the new
    # options in the saved config) restores into a default-config run; a run that turns one on is refused, by name.
    small = PointMassEnv(num_envs=16, episode_length=50)
    base = trpo.TRPOConfig()
    state = trpo.init_state(small, base, seed=0)
    old_sd = serialization.to_state_dict(jax.device_get(state))
    del old_sd["critic_normaliser"], old_sd["value_scale"]          # as written before 2026-12-15
    meta = trpo._meta(small, base, 1, 0)
    for name in trpo.ADDED_CONFIG_FIELDS:
        del meta["config"][name]
    ckpt.save(tmp_path / "old", 0, old_sd, meta, {})
    restored, _ = trpo._resume(tmp_path / "old", trpo.init_state(small, base, seed=5), trpo._meta(small, base, 1, 0))
    for x, y in zip(jax.tree_util.tree_leaves(restored), jax.tree_util.tree_leaves(state)):
        np.testing.assert_array_equal(x, y)
    assert restored.critic_normaliser is None and restored.value_scale is None
    on = trpo.TRPOConfig(normalize_value_targets=True)
    with pytest.raises(ckpt.CheckpointError, match=r"config.normalize_value_targets.: \(False, True\)"):
        trpo._resume(tmp_path / "old", trpo.init_state(small, on), trpo._meta(small, on, 1, 0))


# ---------------------------------------------------------------------------------------------- grasp env


@pytest.mark.slow
def test_grasp_env_exposes_the_noise_free_44d_critic_observation():
    """-C with pose noise: the policy sees 17-D with a noisy pose; info["critic_obs"] is the 44-D observation
    with the true pose and the link forces."""
    from mjx_grasp import make_env

    env = make_env("donut", contacts=False, pose_noise=True, preset="tiny", num_envs=4)
    assert env.observation_size == 17
    # reset and one step as one program (one compile)
    s0, s1 = jax.jit(lambda k, a: (lambda s: (s, env.step(s, a)))(env.reset(k)))(jax.random.PRNGKey(0),
                                                                                jnp.full((4, 4), 0.5))
    for s in (s0, s1):
        obs, crit = np.asarray(s.obs), np.asarray(s.info["critic_obs"])
        assert obs.shape == (4, 17) and crit.shape == (4, 44)
        np.testing.assert_array_equal(crit[:, :4], obs[:, :4])            # joints
        np.testing.assert_array_equal(crit[:, 11:17], obs[:, 11:17])      # twist
        np.testing.assert_allclose(crit[:, 17:], np.asarray(s.info["link_forces"]).reshape(4, 27), rtol=1e-6)
        shift = np.linalg.norm(crit[:, 4:7] - obs[:, 4:7], axis=-1)          # the pose noise: <= 1.5 cm
        assert np.all(shift <= env.cfg.noise_pos_radius + 1e-6) and shift.max() > 1e-4
    assert np.abs(np.asarray(s1.info["critic_obs"])[:, 17:]).max() > 0   # some contact force after closing
    assert "truncation" not in s1.info                                   # the drop-test end is a termination
    state = trpo.init_state(env, trpo.TRPOConfig(asymmetric_critic=True))
    assert state.value.mlp[0].kernel.shape[1] == 45 and state.policy.mean[0].kernel.shape[1] == 17
