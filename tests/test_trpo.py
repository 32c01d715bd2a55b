"""TRPO learner: CG, Fisher-vector products, the trust-region line search, learning, K-run vmapping, checkpoints.

All on the toy point-mass env. Few distinct jitted shapes (each costs seconds of XLA compile on 2 cores):
the K=1 / 16-env training shape is shared by the K-run, line-search and checkpoint tests.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from train import checkpoint as ckpt
from train import networks as nets
from train.cg import conjugate_gradient, fisher_vector_product
from train.normalize import init_normaliser, normalise
from train.toy_env import PointMassEnv
from train.trpo import (
    TRPOConfig,
    evaluate,
    gae,
    init_state,
    line_search,
    policy_update,
    prepare_batch,
    rollout,
    run_iterations,
    select_run,
    train,
)

CONFIG = TRPOConfig()  # baselines' defaults throughout: nothing here is tuned for the toy task
SMALL = PointMassEnv(num_envs=16, episode_length=50)


def _assert_trees_close(a, b, tol: float) -> None:
    """Leafwise |a - b| <= tol * max(1, max |b|): round-off is relative to a leaf's scale, not to each entry."""
    la, ta = jax.tree_util.tree_flatten_with_path(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    assert ta == tb
    for (path, x), y in zip(la, lb):
        x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
        scale = max(1.0, float(np.abs(y).max(initial=0.0)))
        np.testing.assert_allclose(x, y, rtol=0, atol=tol * scale, err_msg=jax.tree_util.keystr(path))


def _assert_trees_equal(a, b) -> None:
    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    assert ta == tb
    for x, y in zip(la, lb):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


# ------------------------------------------------------------------------------------------- numerics


def test_conjugate_gradient_solves_spd_system():
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.normal(size=(20, 20)))
    a = (q * np.linspace(1.0, 10.0, 20)) @ q.T  # SPD, condition number 10
    b = rng.normal(size=20)
    x = conjugate_gradient(lambda v: jnp.asarray(a, jnp.float32) @ v, jnp.asarray(b, jnp.float32), iters=20)
    residual = np.linalg.norm(a @ np.asarray(x, np.float64) - b) / np.linalg.norm(b)
    assert residual < 1e-4
    # Ten iterations (baselines' budget) already reduce the residual well below the start, not to zero.
    x10 = conjugate_gradient(lambda v: jnp.asarray(a, jnp.float32) @ v, jnp.asarray(b, jnp.float32), iters=10)
    assert 1e-4 < np.linalg.norm(a @ np.asarray(x10, np.float64) - b) / np.linalg.norm(b) < 0.1


def test_fisher_vector_product_equals_kl_hessian():
    kp, ko, kv, kn = jax.random.split(jax.random.PRNGKey(1), 4)
    policy = nets.init_policy(kp, 3, 2, hidden=(4,))
    # Move the parameters off the initialisation so that every block of the Hessian is non-trivial.
    policy = jax.tree_util.tree_map(lambda x: x + 0.3 * jax.random.normal(kn, x.shape), policy)
    obs = jax.random.normal(ko, (16, 3))
    theta0, unravel = ravel_pytree(policy)
    old_mean = nets.policy_mean(policy, obs)

    def mean_kl(theta):
        p = unravel(theta)
        return jnp.mean(nets.gaussian_kl(old_mean, policy.log_std, nets.policy_mean(p, obs), p.log_std))

    v = jax.random.normal(kv, theta0.shape)
    damping = 0.1
    hessian = jax.jit(jax.hessian(mean_kl))(theta0)
    expected = hessian @ v + damping * v
    got = jax.jit(lambda t, u: fisher_vector_product(mean_kl, t, u, damping))(theta0, v)
    np.testing.assert_allclose(np.asarray(got), np.asarray(expected), rtol=1e-4, atol=1e-5)
    # The KL Hessian at the old parameters is a Fisher matrix: symmetric positive semi-definite.
    assert np.linalg.eigvalsh(np.asarray(hessian, np.float64)).min() > -1e-5


def test_gae_lam1_is_discounted_return_minus_value():
    rng = np.random.default_rng(5)
    t, m, gamma = 7, 3, 0.9
    rewards, values, last = rng.normal(size=(t, m)), rng.normal(size=(t, m)), rng.normal(size=m)
    dones = np.zeros((t, m))
    dones[3, 0] = dones[-1, 1] = 1.0  # env 0 ends mid-batch, env 1 at the end, env 2 is bootstrapped
    returns = np.zeros((t, m))
    future = last.copy()
    for i in reversed(range(t)):
        future = rewards[i] + gamma * (1.0 - dones[i]) * future
        returns[i] = future
    f = jax.jit(gae, static_argnums=(4, 5))
    adv, ret = f(*(jnp.asarray(x, jnp.float32) for x in (rewards, values, last, dones)), gamma, 1.0)
    np.testing.assert_allclose(adv, returns - values, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(ret, returns, rtol=1e-5, atol=1e-5)
    # lam = 0: one-step TD residuals.
    adv0, _ = f(*(jnp.asarray(x, jnp.float32) for x in (rewards, values, last, dones)), gamma, 0.0)
    next_v = np.concatenate([values[1:], last[None]])
    np.testing.assert_allclose(adv0, rewards + gamma * (1 - dones) * next_v - values, rtol=1e-5, atol=1e-5)


def test_normaliser_matches_numpy_and_clips():
    from train.normalize import update

    rng = np.random.default_rng(2)
    x1, x2 = rng.normal(3.0, 2.0, size=(500, 4)), rng.normal(-1.0, 0.5, size=(300, 4))
    stats = update(update(init_normaliser(4, count=1e-8), jnp.asarray(x1)), jnp.asarray(x2))
    both = np.concatenate([x1, x2])
    np.testing.assert_allclose(stats.mean, both.mean(0), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(stats.var, both.var(0), rtol=1e-4)
    z = normalise(stats, jnp.asarray([[1e6, -1e6, 0.0, 0.0]]))
    assert float(z[0, 0]) == 5.0 and float(z[0, 1]) == -5.0


# ------------------------------------------------------------------------------------- trust region


@pytest.fixture(scope="module")
def batch_and_state():
    """A real batch from the toy env with the initial policy, with its updated normaliser."""
    state = init_state(SMALL, CONFIG, num_runs=1, seed=3)
    keys = jax.random.split(jax.random.PRNGKey(4), 2)[:, None]
    traj, _ = jax.jit(rollout, static_argnums=0)(SMALL, state.policy, state.value, state.normaliser, *keys)
    normaliser, batch, _ = jax.jit(prepare_batch, static_argnums=0)(CONFIG, state.normaliser, traj)
    return state, normaliser, batch


def _losses_of(policy, normaliser, batch):
    """Independent surrogate and mean KL (old || new) on run 0's batch, for flat parameters of run 0."""
    policy0 = jax.tree_util.tree_map(lambda x: x[0], policy)
    norm0 = jax.tree_util.tree_map(lambda x: x[0], normaliser)
    obs, actions, adv = normalise(norm0, batch.obs[0]), batch.actions[0], batch.advantages[0]
    theta0, unravel = ravel_pytree(policy0)
    old_mean = nets.policy_mean(policy0, obs)
    old_logp = nets.gaussian_log_prob(old_mean, policy0.log_std, actions)

    def losses(theta):
        p = unravel(theta)
        mean = nets.policy_mean(p, obs)
        surr = jnp.mean(jnp.exp(nets.gaussian_log_prob(mean, p.log_std, actions) - old_logp) * adv)
        return surr, jnp.mean(nets.gaussian_kl(old_mean, policy0.log_std, mean, p.log_std))

    return theta0, losses


def test_accepted_step_respects_trust_region(batch_and_state):
    state, normaliser, batch = batch_and_state
    new_policy, info = jax.jit(policy_update, static_argnums=0)(CONFIG, state.policy, normaliser, batch)
    assert float(info["accepted"][0]) == 1.0
    theta0, losses = _losses_of(state.policy, normaliser, batch)
    theta1 = ravel_pytree(jax.tree_util.tree_map(lambda x: x[0], new_policy))[0]
    surr0, _ = losses(theta0)
    surr1, kl = losses(theta1)
    assert 0.0 < float(kl) <= 1.5 * CONFIG.max_kl
    assert float(surr1) > float(surr0)
    np.testing.assert_allclose(float(info["kl"][0]), float(kl), rtol=1e-3)
    np.testing.assert_allclose(float(info["surrogate_improvement"][0]), float(surr1 - surr0), rtol=1e-3)


def test_bad_steps_are_rejected_and_parameters_kept_exactly(batch_and_state):
    state, normaliser, batch = batch_and_state
    new_policy, _ = jax.jit(policy_update, static_argnums=0)(CONFIG, state.policy, normaliser, batch)
    theta0, losses = _losses_of(state.policy, normaliser, batch)
    step = ravel_pytree(jax.tree_util.tree_map(lambda x: x[0], new_policy))[0] - theta0
    surr0, _ = losses(theta0)
    search = jax.jit(lambda d: line_search(losses, theta0, d, surr0, CONFIG.max_kl))

    good = search(step)
    assert bool(good.accepted) and int(good.halvings) == 0
    # Downhill: the surrogate falls at every step size. Too long: KL stays > 1.5 max_kl after 9 halvings.
    # Not finite: NaN losses.
    for bad in (-step, 1e4 * step, jnp.full_like(step, jnp.nan)):
        result = search(bad)
        assert not bool(result.accepted)
        assert int(result.halvings) == CONFIG.line_search_steps
        np.testing.assert_array_equal(np.asarray(result.theta), np.asarray(theta0))
        assert float(result.kl) == 0.0 and float(result.improvement) == 0.0

    # Through the whole update: a damping that makes the curvature negative leaves no trust-region step.
    broken = dataclasses.replace(CONFIG, cg_damping=-1e3)
    kept, info = jax.jit(policy_update, static_argnums=0)(broken, state.policy, normaliser, batch)
    assert float(info["accepted"][0]) == 0.0
    _assert_trees_equal(kept, state.policy)


# -------------------------------------------------------------------------------------------- learning


@pytest.mark.slow
def test_trpo_learns_toy_task():
    env = PointMassEnv(num_envs=128, episode_length=50)
    state, history = train(env, CONFIG, seed=0, iterations=60)
    ret, success = history["episode_return"][:, 0], history["success"][:, 0]
    first, last = ret[:5].mean(), ret[-5:].mean()
    # Observed: about -63 -> -13 and success 0.01 -> 0.3; the margins are a fraction of those gaps.
    assert last > first + 10.0, (first, last)
    assert success[-5:].mean() > success[:5].mean() + 0.1
    accepted = history["accepted"][:, 0] == 1.0
    assert accepted.mean() > 0.9
    assert np.all(history["kl"][accepted, 0] <= 1.5 * CONFIG.max_kl)
    assert np.all(history["surrogate_improvement"][accepted, 0] > 0)
    assert history["explained_variance"][-5:, 0].mean() > 0.3

    # The learned closed-loop policy (mean action) beats doing nothing on the same episodes.
    learned = evaluate(env, state)
    zero_policy = state.replace(policy=jax.tree_util.tree_map(jnp.zeros_like, state.policy))
    idle = evaluate(env, zero_policy)
    assert learned["episode_return"].mean() > idle["episode_return"].mean() + 10.0
    assert learned["success"].mean() > idle["success"].mean() + 0.1


# ------------------------------------------------------------------------------------------- K runs


def test_vmapped_runs_equal_separate_runs():
    # train()'s own jitted step, so that the K=1 compile is shared with the checkpoint tests.
    def steps(env, config, state):
        state, metrics = run_iterations(env, config, state, 1)
        return state, {name: v[0] for name, v in metrics.items()}

    big = dataclasses.replace(SMALL, num_envs=48)
    batched = init_state(big, CONFIG, num_runs=3, seed=5)
    single = [init_state(SMALL, CONFIG, num_runs=1, seed=5 + k) for k in range(3)]
    for i in range(2):
        batched, metrics = steps(big, CONFIG, batched)
        out = [steps(SMALL, CONFIG, s) for s in single]
        single = [s for s, _ in out]
        if i == 0:
            # Same envs, keys and networks: the first batch of each run and everything computed from it before
            # the conjugate gradient agree to round-off.
            for k in range(3):
                for name in ("episode_return", "env/distance/mean", "value_loss", "explained_variance", "grad_norm"):
                    np.testing.assert_allclose(metrics[name][k], out[k][1][name][0], rtol=1e-6, err_msg=name)
    for k in range(3):
        # Measured: 1e-4 of a leaf's scale after two iterations. Batched and unbatched reductions sum in different
        # orders (float32 round-off ~1e-7) and ten CG iterations on a Fisher matrix damped at 1e-2 amplify that
        # (with cg_iters=1 the states agree to 1e-6). Any mix-up of envs, keys or runs shows at order 1.
        _assert_trees_close(select_run(batched, k), single[k], tol=1e-3)
        for name, v in metrics.items():
            np.testing.assert_allclose(v[k], out[k][1][name][0], rtol=1e-3, atol=1e-7, err_msg=name)
    # The runs differ from each other (independent seeds), so the comparison above is not vacuous.
    assert not np.allclose(batched.policy.mean[0].kernel[0], batched.policy.mean[0].kernel[1], atol=1e-2)


# ------------------------------------------------------------------------------------------ checkpoints


def test_checkpoint_round_trip(tmp_path):
    state = init_state(SMALL, CONFIG, num_runs=2, seed=0)
    state = state.replace(iteration=jnp.asarray(7, jnp.int32))
    history = {"episode_return": np.arange(14.0).reshape(7, 2)}
    path = ckpt.save(tmp_path, 7, state, {"note": [1, 2]}, history)
    template = init_state(SMALL, CONFIG, num_runs=2, seed=99)
    restored, step, meta, extra = ckpt.load(path, template)
    _assert_trees_equal(restored, state)
    assert step == 7 and meta == {"note": [1, 2]}
    np.testing.assert_array_equal(extra["episode_return"], history["episode_return"])
    with pytest.raises(ckpt.CheckpointError, match="expected"):
        ckpt.load(path, init_state(SMALL, CONFIG, num_runs=4, seed=0))


def test_resume_equals_uninterrupted(tmp_path):
    full, full_history = train(SMALL, CONFIG, seed=1, iterations=4, checkpoint_dir=tmp_path / "a", checkpoint_every=2)
    train(SMALL, CONFIG, seed=1, iterations=2, checkpoint_dir=tmp_path / "b", checkpoint_every=2)
    resumed, resumed_history = train(
        SMALL, CONFIG, seed=1, iterations=4, checkpoint_dir=tmp_path / "b", checkpoint_every=2, resume=True
    )
    _assert_trees_equal(resumed, full)
    assert int(resumed.iteration) == 4
    assert resumed_history.keys() == full_history.keys()
    for name in full_history:
        np.testing.assert_array_equal(resumed_history[name], full_history[name], err_msg=name)
    assert [s for s, _ in ckpt.list_checkpoints(tmp_path / "b")] == [2, 4]
    # A wall-clock limit stops after the first call past it, checkpoints there (off the every-2 grid), and a
    # resumed run continues to the uninterrupted result.
    cut, cut_history = train(SMALL, CONFIG, seed=1, iterations=4, checkpoint_dir=tmp_path / "c",
                             checkpoint_every=2, time_limit_s=1e-6)
    assert int(cut.iteration) == 1 and len(cut_history["episode_return"]) == 1
    assert [s for s, _ in ckpt.list_checkpoints(tmp_path / "c")] == [1]
    timed, _ = train(SMALL, CONFIG, seed=1, iterations=4, checkpoint_dir=tmp_path / "c", checkpoint_every=2,
                     resume=True)
    _assert_trees_equal(timed, full)
    # Two iterations fused in one jitted scan: the same computation, up to XLA's fusion choices.
    fused, fused_history = train(SMALL, CONFIG, seed=1, iterations=4, iterations_per_call=2)
    _assert_trees_close(fused, full, tol=1e-5)
    np.testing.assert_allclose(fused_history["episode_return"], full_history["episode_return"], rtol=1e-5)


def test_damaged_or_foreign_checkpoints_are_refused(tmp_path):
    train(SMALL, CONFIG, seed=1, iterations=2, checkpoint_dir=tmp_path, checkpoint_every=2)
    good = ckpt.latest(tmp_path)
    # A crashed write leaves only a temporary, which is never taken for a checkpoint.
    (tmp_path / ".tmp-ckpt_00000004-123").write_bytes(good.read_bytes()[:100])
    assert ckpt.latest(tmp_path) == good

    # Other settings than the ones it was written with: refused, not silently reinterpreted.
    with pytest.raises(ckpt.CheckpointError, match="other settings"):
        train(SMALL, dataclasses.replace(CONFIG, max_kl=0.01), seed=1, iterations=3, checkpoint_dir=tmp_path,
              resume=True)

    data = good.read_bytes()
    truncated = tmp_path / "ckpt_00000006.msgpack"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(ckpt.CheckpointError, match="incomplete|checksum"):
        train(SMALL, CONFIG, seed=1, iterations=8, checkpoint_dir=tmp_path, resume=True)

    flipped = bytearray(data)
    flipped[len(flipped) // 2] ^= 0xFF  # inside the payload: only the checksum can tell
    truncated.write_bytes(bytes(flipped))
    with pytest.raises(ckpt.CheckpointError):
        train(SMALL, CONFIG, seed=1, iterations=8, checkpoint_dir=tmp_path, resume=True)

    # Resuming from an empty directory starts from scratch.
    fresh, _ = train(SMALL, CONFIG, seed=1, iterations=1, checkpoint_dir=tmp_path / "empty", resume=True)
    assert int(fresh.iteration) == 1



# ------------------------------------------------------------------------------ runs that see less


def test_unseen_inputs_get_no_weight_and_leave_the_policy_unchanged(tmp_path):
    """Runs of one program that observe different dimensions (train.experiments' -C / C pairs).

    Run 0 does not see the goal (dims 4, 5): its first-layer weights on them keep their initial values (no
    gradient ever reaches them), and its actions do not depend on the goal. Run 1 sees everything and learns
    to use it. Resuming with another mask is refused.
    """
    from train.trpo import act, policy_of

    env = dataclasses.replace(SMALL, num_envs=32)
    seen = np.ones((2, env.observation_size), np.float32)
    seen[0, 4:6] = 0.0
    init = init_state(env, CONFIG, num_runs=2, seed=3, obs_seen=seen)
    state, _ = train(env, CONFIG, num_runs=2, seed=3, iterations=2, obs_seen=seen, checkpoint_dir=tmp_path)
    np.testing.assert_array_equal(state.normaliser.seen, seen)
    for params0, params in ((init.policy.mean[0], state.policy.mean[0]), (init.value.mlp[0], state.value.mlp[0])):
        np.testing.assert_array_equal(params.kernel[0, 4:6], params0.kernel[0, 4:6])
        assert not np.allclose(params.kernel[0, :4], params0.kernel[0, :4])    # the seen inputs did train
        assert not np.allclose(params.kernel[1, 4:6], params0.kernel[1, 4:6])  # and run 1's goal weights
    obs = jnp.asarray(np.random.default_rng(0).normal(size=(5, env.observation_size)), jnp.float32)
    moved = obs.at[:, 4:6].add(3.0)
    a0 = [act(*policy_of(state, 0), o, deterministic=True) for o in (obs, moved)]
    a1 = [act(*policy_of(state, 1), o, deterministic=True) for o in (obs, moved)]
    np.testing.assert_array_equal(a0[0], a0[1])
    assert not np.allclose(a1[0], a1[1])
    with pytest.raises(ckpt.CheckpointError, match="other settings"):
        train(env, CONFIG, num_runs=2, seed=3, iterations=3, checkpoint_dir=tmp_path, resume=True)
    with pytest.raises(ValueError, match="obs_seen"):
        init_state(env, CONFIG, num_runs=2, obs_seen=seen[:1])


def test_checkpoint_from_before_the_seen_field_loads_as_seeing_everything(tmp_path):
    from flax import serialization

    state = init_state(SMALL, CONFIG, num_runs=1, seed=0)
    old = serialization.to_state_dict(jax.device_get(state))
    del old["normaliser"]["seen"]                                   # as written before 2026-12-13
    path = ckpt.save(tmp_path, 1, old, {}, {})
    restored, *_ = ckpt.load(path, init_state(SMALL, CONFIG, num_runs=1, seed=9))
    _assert_trees_equal(restored, state)
    np.testing.assert_array_equal(restored.normaliser.seen, np.ones((1, SMALL.observation_size)))
    del old["normaliser"]["var"]                                    # any other missing leaf is still refused
    path = ckpt.save(tmp_path, 2, old, {}, {})
    with pytest.raises(ckpt.CheckpointError, match="structure"):
        ckpt.load(path, state)


def test_resume_across_a_new_metric_pads_its_history_with_nan(tmp_path):
    """A checkpoint whose history lacks a metric (written before the metric existed) resumes; the metric's
    earlier rows are NaN, so every history column keeps one row an iteration."""
    train(SMALL, CONFIG, seed=1, iterations=2, checkpoint_dir=tmp_path, checkpoint_every=2)
    (_, path), = ckpt.list_checkpoints(tmp_path)
    state, step, meta, history = ckpt.load(path, init_state(SMALL, CONFIG, seed=1))
    del history["kl"]
    path.unlink()
    ckpt.save(tmp_path, step, state, meta, history)
    _, resumed = train(SMALL, CONFIG, seed=1, iterations=4, checkpoint_dir=tmp_path, checkpoint_every=2, resume=True)
    assert resumed["kl"].shape[0] == resumed["episode_return"].shape[0] == 4
    assert np.isnan(resumed["kl"][:2]).all() and np.isfinite(resumed["kl"][2:]).all()


def test_envs_satisfy_the_protocol_and_unroll_matches_stepping():
    """protocol.BatchedEnv is what the learner relies on; acting.generate_unroll (the env side's one rollout
    helper, mjx_grasp.acting, re-exported) is env.step in a lax.scan."""
    import mjx_grasp.acting

    from train import acting
    from train.protocol import BatchedEnv, EnvState

    assert acting.generate_unroll is mjx_grasp.acting.generate_unroll

    env = PointMassEnv(num_envs=4, episode_length=5)
    assert isinstance(env, BatchedEnv)
    state = env.reset(jax.random.split(jax.random.PRNGKey(0), 4))
    assert isinstance(state, EnvState)
    act = lambda s, t: (jnp.full((4, env.action_size), 0.5) * jnp.cos(t), (s.obs.sum(-1),))  # noqa: E731
    unroll = acting.generate_unroll(env, state, act, env.episode_length)
    s, ret, obs_sums = state, jnp.zeros(4), []
    for t in range(env.episode_length):
        action, (o,) = act(s, jnp.asarray(t))
        obs_sums.append(o)
        s = env.step(s, action)
        ret = ret + s.reward
    np.testing.assert_allclose(unroll.sums["return"], ret, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(unroll.final.obs, s.obs, rtol=1e-5, atol=1e-6)
    obs, actions, rewards, dones, truncations, extra = unroll.steps
    assert obs.shape == (5, 4, env.observation_size) and actions.shape == (5, 4, env.action_size)
    np.testing.assert_allclose(extra, np.stack(obs_sums), rtol=1e-5, atol=1e-6)
    assert bool(dones[-1].all()) and not bool(dones[:-1].any())
    quiet = acting.generate_unroll(env, state, act, env.episode_length, record=False)
    assert quiet.steps is None
    np.testing.assert_allclose(quiet.sums["return"], unroll.sums["return"], rtol=1e-6)
