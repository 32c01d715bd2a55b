"""The TRPO algorithm: state containers, rollout, advantages, the policy step and the value fit, one jitted
iteration (train/trpo/__init__.py says what the package holds)."""

from __future__ import annotations

import functools
import logging
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from jax.flatten_util import ravel_pytree

from train import acting
from train import networks as nets
from train import sharding
from train.cg import conjugate_gradient, fisher_vector_product
from train.normalize import Normaliser, ValueScale, init_normaliser, init_value_scale, normalise, update_value_scale
from train.normalize import update as update_normaliser
from train.protocol import BatchedEnv, EnvState
from train.trpo.config import TRPOConfig

log = logging.getLogger(__name__)

Metrics = dict[str, jax.Array]


@struct.dataclass
class TrainState:
    """Everything a training run needs to continue; every field but `iteration` has a leading run axis K."""

    policy: nets.PolicyParams
    value: nets.ValueParams
    vf_opt_state: optax.OptState
    normaliser: Normaliser
    key: jax.Array  # [K, 2] uint32 PRNG keys, one stream per run
    iteration: jax.Array  # [] int32, completed iterations
    # The value network's own input statistics (TRPOConfig.asymmetric_critic; None: it shares `normaliser`).
    critic_normaliser: Normaliser | None = None
    # Running scale of the value targets (TRPOConfig.normalize_value_targets; None: raw targets).
    value_scale: ValueScale | None = None


@struct.dataclass
class Trajectory:
    """One batch of episodes, per run. obs: [K, T, M, D]; actions: [K, T, M, A]; others [K, T, M];
    last_value: [K, M] (value of the state after the last step, used only if it is not terminal);
    truncations: [K, T, M] (1: the episode ended by a time limit there; None: never); critic_obs: [K, T, M, C],
    the asymmetric critic's raw inputs (None without one)."""

    obs: jax.Array
    actions: jax.Array
    rewards: jax.Array
    dones: jax.Array
    values: jax.Array
    last_value: jax.Array
    truncations: jax.Array | None = None
    critic_obs: jax.Array | None = None


@struct.dataclass
class Batch:
    """Flattened samples, N = T * M per run. obs: [K, N, D]; actions: [K, N, A]; others [K, N]."""

    obs: jax.Array
    actions: jax.Array
    advantages: jax.Array  # standardised if config.normalize_advantages
    returns: jax.Array  # GAE(lam) returns: value-function targets
    values: jax.Array  # values predicted during the rollout
    critic_obs: jax.Array | None = None  # [K, N, C] the asymmetric critic's raw inputs, if any
    weights: jax.Array | None = None  # [K, N] 1 / 0: sample in / out of the surrogate (None: all in)


@struct.dataclass
class LineSearchResult:
    """Outcome of the backtracking line search (scalars per run)."""

    theta: jax.Array  # [n] accepted parameters, or exactly the old ones
    accepted: jax.Array  # bool
    halvings: jax.Array  # step halvings before acceptance; line_search_steps if none was accepted
    kl: jax.Array  # mean KL of the accepted step (0 if rejected)
    improvement: jax.Array  # surrogate improvement of the accepted step (0 if rejected)


# ----------------------------------------------------------------------------------------------- setup


def _vf_optimizer(config: TRPOConfig) -> optax.GradientTransformation:
    return optax.adam(config.vf_lr)


def envs_per_run(env: BatchedEnv, num_runs: int) -> int:
    """Envs per run M = B / K; raises unless B is a multiple of K."""
    if env.num_envs % num_runs:
        raise ValueError(f"num_envs {env.num_envs} is not a multiple of num_runs {num_runs}")
    return env.num_envs // num_runs


@functools.partial(jax.jit, static_argnums=(0, 1, 2, 5))
def _init_run(obs_size: int, action_size: int, config: TRPOConfig, seed: jax.Array, seen: jax.Array,
              critic_size: int = 0) -> tuple:
    """Learner state of one run (no run axis), everything but the iteration counter. seen: [obs_size];
    critic_size: the asymmetric critic's input size (0: the value network sees the policy's input)."""
    k_pi, k_v, k_loop = jax.random.split(jax.random.PRNGKey(seed), 3)
    policy = nets.init_policy(k_pi, obs_size, action_size, config.policy_hidden, config.init_log_std)
    value = nets.init_value(k_v, critic_size or obs_size, config.value_hidden)
    norm = init_normaliser(obs_size, config.obs_clip, config.obs_var_floor, seen=seen,
                           enabled=config.normalize_observations)
    critic_norm = None
    if critic_size:
        critic_norm = init_normaliser(critic_size, config.obs_clip, config.obs_var_floor,
                                      enabled=config.normalize_observations)
    scale = init_value_scale() if config.normalize_value_targets else None
    return policy, value, _vf_optimizer(config).init(value), norm, k_loop, critic_norm, scale


def critic_input_size(env: BatchedEnv, config: TRPOConfig) -> int:
    """Input size of the asymmetric critic: its source + 1 for the time left; 0 without an asymmetric critic.

    The source's size is `env.critic_observation_size` where the env (or a shape-only stand-in, e.g. one built
    from a checkpoint's meta, which records it) has that attribute, else read off the shapes of a traced reset:
    the size of info["critic_obs"], or the observation's when there is none."""
    if not config.asymmetric_critic:
        return 0
    source = getattr(env, "critic_observation_size", None)
    if source is None:
        shapes = jax.eval_shape(lambda keys: _reset(env, keys), jax.ShapeDtypeStruct((1, 2), jnp.uint32))
        info = getattr(shapes, "info", None) or {}
        source = info["critic_obs"].shape[-1] if "critic_obs" in info else env.observation_size
    return int(source) + 1


def check_obs_seen(obs_seen: Any, num_runs: int, obs_size: int) -> np.ndarray:
    """obs_seen as a [K, D] float32 array of 0 / 1 (None: every run sees every dimension)."""
    if obs_seen is None:
        return np.ones((num_runs, obs_size), np.float32)
    seen = np.asarray(obs_seen, np.float32)
    if seen.shape != (num_runs, obs_size) or not np.isin(seen, (0.0, 1.0)).all():
        raise ValueError(f"obs_seen must be a [{num_runs}, {obs_size}] array of 0 / 1, got shape {seen.shape}")
    return seen


def init_state(env: BatchedEnv, config: TRPOConfig, num_runs: int = 1, seed: int = 0, obs_seen: Any = None) -> TrainState:
    """Fresh learner state for `num_runs` runs; run k is seeded with seed + k.

    obs_seen: [K, D] of 0 / 1, the observation dimensions run k's policy and value function see (the others are
    zeroed after normalisation, `normalize.Normaliser.seen`); None: all of them.
    """
    envs_per_run(env, num_runs)
    if config.mean_last_action and getattr(env, "episode_length", 2) < 2:
        raise ValueError("mean_last_action needs episodes of >= 2 steps (the others are the policy's samples)")
    seen = check_obs_seen(obs_seen, num_runs, env.observation_size)
    # An asymmetric critic has its own, unmasked input: only the policy's width matters then.
    narrow = config.policy_hidden[0] if config.asymmetric_critic else min(config.policy_hidden[0],
                                                                          config.value_hidden[0])
    if (seen == 0).any() and narrow < env.observation_size:
        # A [D, H] orthogonal kernel has orthonormal rows only if H >= D; then any subset of rows is distributed as
        # a smaller network's, which is what makes a run that sees less equal a network built without the inputs.
        raise ValueError(f"obs_seen with unseen inputs needs first hidden layers >= {env.observation_size} wide, "
                         f"got {narrow}")
    # One compiled init called K times, not a vmapped one: the orthogonal init's QR compiles for seconds, and a
    # vmapped version would compile again for every K.
    critic_size = critic_input_size(env, config)
    runs = [_init_run(env.observation_size, env.action_size, config, jnp.uint32(seed + k), jnp.asarray(seen[k]),
                      critic_size) for k in range(num_runs)]
    policy, value, opt_state, norm, keys, critic_norm, scale = jax.tree_util.tree_map(
        lambda *xs: jnp.stack(xs), *runs)
    return TrainState(policy, value, opt_state, norm, keys, jnp.asarray(0, jnp.int32), critic_norm, scale)


def select_run(state: TrainState, k: int) -> TrainState:
    """The state of run k alone, keeping a run axis of 1 (e.g. to `evaluate` one run on an env of M envs)."""
    return jax.tree_util.tree_map(lambda x: x[k : k + 1] if x.ndim else x, state)


def policy_of(state: TrainState, k: int = 0) -> tuple[nets.PolicyParams, Normaliser]:
    """Policy and observation statistics of run k without the run axis, as `act` takes them."""
    return jax.tree_util.tree_map(lambda x: x[k], (state.policy, state.normaliser))


# --------------------------------------------------------------------------------------------- rollout


def _reset(env: BatchedEnv, reset_keys: jax.Array) -> EnvState:
    """Reset the whole batch. reset_keys: [K, 2], one per run."""
    if getattr(env, "per_env_reset_keys", False):
        m = env.num_envs // reset_keys.shape[0]
        keys = jax.vmap(lambda key: jax.random.split(key, m))(reset_keys)
        return env.reset(keys.reshape(env.num_envs, *keys.shape[2:]))
    return env.reset(reset_keys[0])


def _scaled_value(value: nets.ValueParams, scale: ValueScale | None, nobs: jax.Array) -> jax.Array:
    """V of normalised inputs for one run: the network's output, unnormalised by the value-target scale if any."""
    v = nets.value(value, nobs)
    return v if scale is None else v * scale.std + scale.mean


def _critic_input(state: EnvState, t: jax.Array, horizon: int) -> jax.Array:
    """The asymmetric critic's raw input [B, C]: info["critic_obs"] (else the observation) and the fraction of
    the episode left, (T - t) / T for the state before step t (0 for the state after the last step); a constant 1
    for an env whose end is a truncation (info["truncation"])."""
    info = getattr(state, "info", None) or {}
    source = info["critic_obs"] if "critic_obs" in info else state.obs
    # A time limit that truncates is not part of the task: the value bootstrapped past it must not depend on the
    # time left (Pardo et al. 2018, "Time limits in RL"), and V(s_T) at 0 left would be read off inputs never
    # trained on. The column stays (one input size for every env), uninformative.
    frac = 1.0 if "truncation" in info else (horizon - t) / horizon
    left = jnp.full((source.shape[0], 1), frac, jnp.float32)
    return jnp.concatenate([source.astype(jnp.float32), left], axis=-1)


def _episode(
    env: BatchedEnv,
    policy: nets.PolicyParams,
    value: nets.ValueParams | None,
    normaliser: Normaliser,
    reset_keys: jax.Array,
    action_keys: jax.Array,
    deterministic: bool,
    critic_normaliser: Normaliser | None = None,
    value_scale: ValueScale | None = None,
    mean_last_action: bool = False,
) -> tuple[EnvState, dict[str, jax.Array], tuple | None]:
    """Run one fixed-horizon episode on the whole batch (`acting.generate_unroll`).

    Returns (final env state, per-env episode sums {"return", metric names} [B], stacked per-step records
    (obs [T, B, D], actions [T, B, A], rewards, dones, truncations, values [T, B], and with a critic normaliser
    the critic's raw inputs [T, B, C]) or None when `value` is None). `critic_normaliser` not None: the value
    network is an asymmetric critic (its input `_critic_input`, its own statistics); `value_scale`: its output is
    in normalised units. `mean_last_action`: the last step sends the mean action, not a sample.
    """
    k = reset_keys.shape[0]
    b, d, a = env.num_envs, env.observation_size, env.action_size
    m = b // k
    horizon = env.episode_length

    def act(state: EnvState, t: jax.Array) -> tuple[jax.Array, tuple]:
        obs = state.obs.reshape(k, m, d)
        nobs = jax.vmap(normalise)(normaliser, obs)
        mean = jax.vmap(nets.policy_mean)(policy, nobs)
        if deterministic:
            action = mean
        else:
            noise = jax.vmap(lambda key: jax.random.normal(jax.random.fold_in(key, t), (m, a)))(action_keys)
            action = mean + jnp.exp(policy.log_std)[:, None, :] * noise
            if mean_last_action:
                action = jnp.where(t == horizon - 1, mean, action)
        action = action.reshape(b, a)
        if value is None:
            return action, ()
        if critic_normaliser is None:
            return action, (jax.vmap(_scaled_value)(value, value_scale, nobs).reshape(b),)
        cin = _critic_input(state, t, horizon)
        ncin = jax.vmap(normalise)(critic_normaliser, cin.reshape(k, m, -1))
        return action, (jax.vmap(_scaled_value)(value, value_scale, ncin).reshape(b), cin)

    unroll = acting.generate_unroll(env, _reset(env, reset_keys), act, horizon, record=value is not None)
    return unroll.final, unroll.sums, unroll.steps


def _episode_metrics(env: BatchedEnv, k: int, final: EnvState, sums: dict[str, jax.Array]) -> Metrics:
    """Per-run batch means [K]: episode return, success, every env metric at the last step and over the episode."""
    per_run = lambda x: x.reshape(k, -1).mean(axis=1)  # noqa: E731
    out = {"episode_return": per_run(sums["return"])}
    for name, last in final.metrics.items():
        out[f"env/{name}/last"] = per_run(last.astype(jnp.float32))
        out[f"env/{name}/mean"] = per_run(sums[name]) / env.episode_length
    if "success" in final.metrics:
        out["success"] = out["env/success/last"]
    return out


def rollout(
    env: BatchedEnv,
    policy: nets.PolicyParams,
    value: nets.ValueParams,
    normaliser: Normaliser,
    reset_keys: jax.Array,
    action_keys: jax.Array,
    critic_normaliser: Normaliser | None = None,
    value_scale: ValueScale | None = None,
    mean_last_action: bool = False,
) -> tuple[Trajectory, Metrics]:
    """Sample one batch of episodes with the stochastic policy (jit with static_argnums=0; `mean_last_action`
    is a Python bool, static under the iteration's jit).

    reset_keys, action_keys: [K, 2]; critic_normaliser, value_scale: [K] (see `_episode`). Returns the trajectory
    (layout in `Trajectory`) and per-run metrics [K].
    """
    k = reset_keys.shape[0]
    b, d = env.num_envs, env.observation_size
    final, sums, records = _episode(env, policy, value, normaliser, reset_keys, action_keys, deterministic=False,
                                    critic_normaliser=critic_normaliser, value_scale=value_scale,
                                    mean_last_action=mean_last_action)
    records = sharding.shard_records(env, records)  # [T, B, ...] on the mesh, if any
    obs, actions, rewards, dones, truncations, values = records[:6]
    t = env.episode_length
    # [T, B, ...] -> [K, T, M, ...]: run k owns the contiguous env block k*M .. (k+1)*M - 1.
    per_run = lambda x: jnp.moveaxis(x.reshape(t, k, b // k, *x.shape[2:]), 1, 0)  # noqa: E731
    if critic_normaliser is None:
        last_in, last_norm, critic_obs = final.obs.reshape(k, b // k, d), normaliser, None
    else:
        last_in = _critic_input(final, jnp.asarray(t), t).reshape(k, b // k, -1)
        last_norm, critic_obs = critic_normaliser, per_run(records[6])
    last_value = jax.vmap(_scaled_value)(value, value_scale, jax.vmap(normalise)(last_norm, last_in))
    traj = Trajectory(
        obs=per_run(obs),
        actions=per_run(actions),
        rewards=per_run(rewards.astype(jnp.float32)),
        dones=per_run(dones.astype(jnp.float32)),
        values=per_run(values),
        last_value=last_value,
        truncations=per_run(truncations),
        critic_obs=critic_obs,
    )
    return traj, _episode_metrics(env, k, final, sums)


# ---------------------------------------------------------------------------------------- advantages


def gae(
    rewards: jax.Array, values: jax.Array, last_value: jax.Array, dones: jax.Array, gamma: float, lam: float,
    truncations: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array]:
    """Generalised advantage estimation. rewards, values, dones, truncations: [T, M]; last_value: [M]
    -> (adv, returns) [T, M].

    With lam = 1 (baselines' TRPO default) the advantage is the discounted return minus V. `done` ends an
    episode: the lam-trace is cut there. A terminal end (done, not truncated) gets no bootstrap; a truncated one
    (done and `truncations` 1: a time limit, brax's convention) is bootstrapped with the value of the state after
    it: V(s_T) = last_value at the last step, values[t + 1] inside the batch (right for this module's envs,
    which never reset within a rollout; an auto-resetting env would need the pre-reset state's value there).
    truncations None: every end is terminal.
    """
    trunc = jnp.zeros_like(dones) if truncations is None else truncations
    terminal = dones * (1.0 - trunc)
    next_values = jnp.concatenate([values[1:], last_value[None]], axis=0)
    deltas = rewards + gamma * (1.0 - terminal) * next_values - values

    def back(acc: jax.Array, x: tuple) -> tuple:
        delta, continues = x
        acc = delta + gamma * lam * continues * acc
        return acc, acc

    _, adv = jax.lax.scan(back, jnp.zeros_like(last_value), (deltas, 1.0 - dones), reverse=True)
    return adv, adv + values


def _explained_variance(pred: jax.Array, target: jax.Array) -> jax.Array:
    """1 - Var[target - pred] / Var[target]; 1 is perfect, 0 is no better than a constant. [N] -> []."""
    return 1.0 - jnp.var(target - pred) / jnp.var(target)


def prepare_batch(config: TRPOConfig, normaliser: Normaliser, traj: Trajectory) -> tuple[Normaliser, Batch, Metrics]:
    """Update the observation statistics with the batch (before the update, as baselines) and build samples.

    Returns (new normaliser [K], flattened batch, {"explained_variance": [K]}): the explained variance of the
    returns by the rollout-time values, i.e. by the value function fitted on earlier batches (baselines'
    `ev_tdlam_before`).

    With `config.mean_last_action` the last step of every episode sent the mean action, which is not a sample of
    the Gaussian policy: its likelihood ratio would be a density ratio at the mean, whose gradient pushes the
    mean towards nothing in particular (the action equals the mean whatever the mean is). So that step gets
    weight 0 in the surrogate and in the advantage standardisation (its reward still reaches the earlier
    steps' returns and advantages, so the policy is credited for the held outcome through the actions that led
    to it); its state stays in the KL constraint (the mean there is executed) and in the value fit.
    """
    normaliser = jax.vmap(update_normaliser)(normaliser, traj.obs)
    adv, ret = jax.vmap(functools.partial(gae, gamma=config.gamma, lam=config.lam))(
        traj.rewards, traj.values, traj.last_value, traj.dones, truncations=traj.truncations
    )
    k = adv.shape[0]
    flat = lambda x: x.reshape(k, -1, *x.shape[3:])  # noqa: E731
    adv, ret, values = flat(adv), flat(ret), flat(traj.values)
    ev = jax.vmap(_explained_variance)(values, ret)
    weights = None
    if config.mean_last_action:
        weights = flat(jnp.ones_like(traj.rewards).at[:, -1].set(0.0))
    if config.normalize_advantages:
        if weights is None:
            adv = (adv - adv.mean(axis=1, keepdims=True)) / (adv.std(axis=1, keepdims=True) + 1e-8)
        else:
            total = weights.sum(axis=1, keepdims=True)
            mu = (weights * adv).sum(axis=1, keepdims=True) / total
            sd = jnp.sqrt((weights * (adv - mu) ** 2).sum(axis=1, keepdims=True) / total)
            adv = weights * (adv - mu) / (sd + 1e-8)
    elif weights is not None:
        adv = weights * adv
    batch = Batch(obs=flat(traj.obs), actions=flat(traj.actions), advantages=adv, returns=ret, values=values,
                  critic_obs=None if traj.critic_obs is None else flat(traj.critic_obs), weights=weights)
    return normaliser, batch, {"explained_variance": ev}


# ---------------------------------------------------------------------------------------- policy step


def line_search(
    losses: Callable[[jax.Array], tuple[jax.Array, jax.Array]],
    theta: jax.Array,
    fullstep: jax.Array,
    surr_before: jax.Array,
    max_kl: float,
    kl_tolerance: float = 1.5,
    max_steps: int = 10,
    shrink: float = 0.5,
) -> LineSearchResult:
    """Backtracking line search along `fullstep` from `theta` ([n]); losses(theta) -> (surrogate, mean KL).

    Tries theta + fullstep * shrink^i for i = 0 .. max_steps - 1 and takes the first with finite losses,
    KL <= kl_tolerance * max_kl and surrogate > surr_before; if none qualifies, returns `theta` unchanged.
    """

    def cond(carry: tuple) -> jax.Array:
        i, accepted = carry[0], carry[1]
        return (i < max_steps) & ~accepted

    def body(carry: tuple) -> tuple:
        i = carry[0]
        candidate = theta + fullstep * (shrink**i)
        surr, kl = losses(candidate)
        improvement = surr - surr_before
        ok = jnp.isfinite(surr) & jnp.isfinite(kl) & (kl <= kl_tolerance * max_kl) & (improvement > 0)
        return i + 1, ok, candidate, kl, improvement

    zero = jnp.zeros((), theta.dtype)
    i, accepted, candidate, kl, improvement = jax.lax.while_loop(
        cond, body, (jnp.asarray(0), jnp.asarray(False), theta, zero, zero)
    )
    return LineSearchResult(
        theta=jnp.where(accepted, candidate, theta),
        accepted=accepted,
        halvings=i - accepted.astype(i.dtype),
        kl=jnp.where(accepted, kl, 0.0),
        improvement=jnp.where(accepted, improvement, 0.0),
    )


def _policy_update_one(
    config: TRPOConfig, policy: nets.PolicyParams, normaliser: Normaliser, obs: jax.Array, actions: jax.Array,
    advantages: jax.Array, weights: jax.Array | None = None,
) -> tuple[nets.PolicyParams, Metrics]:
    """TRPO step for one run. obs: [N, D]; actions: [N, A]; advantages: [N]; weights: [N] of 1 / 0, the samples
    in the surrogate (None: all; the KL always averages over every sample)."""
    nobs = normalise(normaliser, obs)
    theta0, unravel = ravel_pytree(policy)
    old_mean = jax.lax.stop_gradient(nets.policy_mean(policy, nobs))
    old_log_std = jax.lax.stop_gradient(policy.log_std)
    old_logp = nets.gaussian_log_prob(old_mean, old_log_std, actions)
    sub = slice(None, None, config.fvp_subsample)
    fvp_obs, fvp_old_mean = nobs[sub], old_mean[sub]

    def surrogate(theta: jax.Array) -> jax.Array:
        p = unravel(theta)
        logp = nets.gaussian_log_prob(nets.policy_mean(p, nobs), p.log_std, actions)
        if weights is None:
            gain = jnp.mean(jnp.exp(logp - old_logp) * advantages)
        else:
            # where, not a product: a left-out sample's ratio may overflow on a long trial step (inf * 0 = NaN)
            gain = jnp.sum(jnp.where(weights > 0, jnp.exp(logp - old_logp) * advantages, 0.0)) / jnp.sum(weights)
        return gain + config.ent_coef * nets.gaussian_entropy(p.log_std)

    def mean_kl(theta: jax.Array, o: jax.Array, m_old: jax.Array) -> jax.Array:
        p = unravel(theta)
        return jnp.mean(nets.gaussian_kl(m_old, old_log_std, nets.policy_mean(p, o), p.log_std))

    def losses(theta: jax.Array) -> tuple[jax.Array, jax.Array]:
        return surrogate(theta), mean_kl(theta, nobs, old_mean)

    surr_before, g = jax.value_and_grad(surrogate)(theta0)
    kl_fisher = lambda th: mean_kl(th, fvp_obs, fvp_old_mean)  # noqa: E731
    fvp = lambda v: fisher_vector_product(kl_fisher, theta0, v, config.cg_damping)  # noqa: E731
    stepdir = conjugate_gradient(fvp, g, config.cg_iters, config.cg_residual_tol)
    shs = 0.5 * jnp.dot(stepdir, fvp(stepdir))
    # A null gradient or a non-positive curvature leaves no trust-region step: take a null step, which the
    # line search rejects (no improvement), instead of dividing by zero.
    usable = jnp.isfinite(shs) & (shs > 0)
    lagrange = jnp.sqrt(jnp.where(usable, shs, 1.0) / config.max_kl)
    fullstep = jnp.where(usable, stepdir / lagrange, 0.0)
    result = line_search(
        losses, theta0, fullstep, surr_before, config.max_kl, config.kl_tolerance, config.line_search_steps,
        config.line_search_shrink,
    )
    info = {
        "kl": result.kl,
        "surrogate_improvement": result.improvement,
        "expected_improvement": jnp.dot(g, fullstep),
        "accepted": result.accepted.astype(jnp.float32),
        "halvings": result.halvings.astype(jnp.float32),
        "entropy": nets.gaussian_entropy(policy.log_std),
        "grad_norm": jnp.linalg.norm(g),
    }
    return unravel(result.theta), info


def policy_update(
    config: TRPOConfig, policy: nets.PolicyParams, normaliser: Normaliser, batch: Batch
) -> tuple[nets.PolicyParams, Metrics]:
    """One TRPO policy step per run, vmapped over K (jit with static_argnums=0). Metrics: [K] each."""
    return jax.vmap(functools.partial(_policy_update_one, config))(
        policy, normaliser, batch.obs, batch.actions, batch.advantages, batch.weights
    )


# ------------------------------------------------------------------------------------------ value fit


def _vf_minibatches(config: TRPOConfig, n: int) -> tuple[int, int]:
    """(number, size) of value-function minibatches an epoch for n samples."""
    num = config.vf_num_minibatches
    size = config.vf_minibatch_size or n // num
    if size < 1 or num * size > n:
        raise ValueError(f"{num} value minibatches of {size} do not fit a batch of {n} samples")
    return num, size


def _fit_value_one(
    config: TRPOConfig, value: nets.ValueParams, opt_state: optax.OptState, normaliser: Normaliser,
    obs: jax.Array, returns: jax.Array, key: jax.Array,
) -> tuple[nets.ValueParams, optax.OptState, Metrics]:
    """Adam regression of V onto the returns for one run. obs: [N, D]; returns: [N]."""
    opt = _vf_optimizer(config)
    nobs = normalise(normaliser, obs)
    num, size = _vf_minibatches(config, obs.shape[0])

    def loss_fn(p: nets.ValueParams, o: jax.Array, r: jax.Array) -> jax.Array:
        return jnp.mean((nets.value(p, o) - r) ** 2)

    def minibatch(carry: tuple, idx: jax.Array) -> tuple:
        p, s = carry
        loss, grad = jax.value_and_grad(loss_fn)(p, nobs[idx], returns[idx])
        updates, s = opt.update(grad, s, p)
        return (optax.apply_updates(p, updates), s), loss

    def epoch(carry: tuple, k: jax.Array) -> tuple:
        idx = jax.random.permutation(k, obs.shape[0])[: num * size].reshape(num, size)
        carry, losses = jax.lax.scan(minibatch, carry, idx)
        return carry, losses.mean()

    (value, opt_state), epoch_losses = jax.lax.scan(
        epoch, (value, opt_state), jax.random.split(key, config.vf_epochs)
    )
    return value, opt_state, {"value_loss": epoch_losses[-1], "value_loss_first_epoch": epoch_losses[0]}


def fit_value(
    config: TRPOConfig, value: nets.ValueParams, opt_state: optax.OptState, normaliser: Normaliser,
    batch: Batch, keys: jax.Array,
) -> tuple[nets.ValueParams, optax.OptState, Metrics]:
    """Fit the value function of every run (vmapped over K; jit with static_argnums=0). keys: [K, 2]."""
    return jax.vmap(functools.partial(_fit_value_one, config))(
        value, opt_state, normaliser, batch.obs, batch.returns, keys
    )


# ------------------------------------------------------------------------------------------ iteration


def _check_state(config: TRPOConfig, state: TrainState) -> None:
    """The state's optional parts must match the config's options (a state made by `init_state` with it)."""
    for name, field in (("asymmetric_critic", "critic_normaliser"), ("normalize_value_targets", "value_scale")):
        if getattr(config, name) != (getattr(state, field) is not None):
            raise ValueError(f"TRPOConfig.{name} is {getattr(config, name)} but the train state "
                             f"{'lacks' if getattr(config, name) else 'has'} a {field}: make it with "
                             f"init_state(env, config)")


def iteration(env: BatchedEnv, config: TRPOConfig, state: TrainState) -> tuple[TrainState, Metrics]:
    """One full TRPO iteration for all K runs (jit with static_argnums=(0, 1)). Metrics: [K] each."""
    _check_state(config, state)
    keys = jax.vmap(lambda k: jax.random.split(k, 4))(state.key)
    next_key, reset_keys, action_keys, vf_keys = keys[:, 0], keys[:, 1], keys[:, 2], keys[:, 3]
    traj, metrics = rollout(env, state.policy, state.value, state.normaliser, reset_keys, action_keys,
                            critic_normaliser=state.critic_normaliser, value_scale=state.value_scale,
                            mean_last_action=config.mean_last_action)
    normaliser, batch, batch_info = prepare_batch(config, state.normaliser, traj)
    batch = sharding.shard_samples(env, batch)  # [K, N, ...] split over the mesh, if any
    policy, policy_info = policy_update(config, state.policy, normaliser, batch)
    # The value targets and the advantages come from the rollout-time value function, so fitting after the
    # policy step (as baselines does) changes nothing for this iteration's update.
    value, scale = state.value, state.value_scale
    if state.critic_normaliser is None:
        critic_norm, critic_obs = normaliser, batch.obs
    else:  # the critic's own statistics, updated with its inputs before the fit as the policy's are
        critic_norm = jax.vmap(update_normaliser)(state.critic_normaliser, traj.critic_obs)
        critic_obs = batch.critic_obs
    targets, scale_info = batch.returns, {}
    if scale is not None:
        new_scale = jax.vmap(functools.partial(update_value_scale, rate=config.value_target_rate))(scale, batch.returns)
        value = jax.vmap(nets.rescale_value_head)(value, scale.mean, scale.std, new_scale.mean, new_scale.std)
        scale = new_scale
        targets = (batch.returns - scale.mean[:, None]) / scale.std[:, None]
        scale_info = {"value_target_mean": scale.mean, "value_target_std": scale.std}
    value, opt_state, value_info = fit_value(config, value, state.vf_opt_state, critic_norm,
                                             batch.replace(obs=critic_obs, returns=targets), vf_keys)
    # In-sample explained variance after the fit (the one in batch_info is the value function's before it, on
    # samples it has not been fitted to): a fit that cannot follow its targets shows here.
    fitted = jax.vmap(_scaled_value)(value, scale, jax.vmap(normalise)(critic_norm, critic_obs))
    value_info["explained_variance_fit"] = jax.vmap(_explained_variance)(fitted, batch.returns)
    new_state = TrainState(policy, value, opt_state, normaliser, next_key, state.iteration + 1,
                           None if state.critic_normaliser is None else critic_norm, scale)
    new_state = sharding.keep_replicated(env, new_state)  # as it came in, so that no later call recompiles
    return new_state, metrics | batch_info | policy_info | value_info | scale_info


@functools.partial(jax.jit, static_argnums=(0, 1, 3))
def run_iterations(env: BatchedEnv, config: TRPOConfig, state: TrainState, n: int) -> tuple[TrainState, Metrics]:
    """`n` fused iterations in one call. Metrics: [n, K] each."""
    if n == 1:
        state, metrics = iteration(env, config, state)
        return state, jax.tree_util.tree_map(lambda x: x[None], metrics)
    return jax.lax.scan(lambda s, _: iteration(env, config, s), state, None, length=n)


# ------------------------------------------------------------------------------------ using a policy


def act(
    policy: nets.PolicyParams,
    normaliser: Normaliser,
    obs: jax.Array,
    key: jax.Array | None = None,
    deterministic: bool = True,
) -> jax.Array:
    """Action of one run's policy (no run axis; see `policy_of`). obs: [..., D] -> [..., A].

    The mean action if deterministic, else a sample (needs `key`). The env clips to [-1, 1] itself.
    """
    mean = nets.policy_mean(policy, normalise(normaliser, obs))
    if deterministic:
        return mean
    if key is None:
        raise ValueError("a stochastic action needs a key")
    return mean + jnp.exp(policy.log_std) * jax.random.normal(key, mean.shape)


@functools.partial(jax.jit, static_argnums=(0, 4))
def _evaluate(env: BatchedEnv, policy: nets.PolicyParams, normaliser: Normaliser, key: jax.Array,
              deterministic: bool) -> dict[str, jax.Array]:
    # Only the policy's parts of the state: one compile serves states whose critics differ.
    k = policy.log_std.shape[0]
    reset_keys, action_keys = jax.vmap(lambda kk: jax.random.split(kk, 2))(jax.random.split(key, k)).swapaxes(0, 1)
    final, sums, _ = _episode(env, policy, None, normaliser, reset_keys, action_keys, deterministic)
    per_env = lambda x: x.reshape(k, -1)  # noqa: E731
    out = {"episode_return": per_env(sums["return"])}
    out |= {name: per_env(v.astype(jnp.float32)) for name, v in final.metrics.items()}
    if "broadphase_overflow" in sums:   # control steps of the episode the broad-phase cull was not exact in
        out["broadphase_overflow_steps"] = per_env(sums["broadphase_overflow"])
    return out


def evaluate(
    env: BatchedEnv, state: TrainState, key: jax.Array | None = None, deterministic: bool = True
) -> dict[str, np.ndarray]:
    """One episode on every env with each run's policy (mean action by default).

    Returns per-env values [K, M]: "episode_return" and every env metric at the last step (e.g. "success"),
    and with a broad-phase cull "broadphase_overflow_steps", the control steps in which it was not exact (a
    warning is logged when any episode has one: its outcome is then approximate).
    """
    key = jax.random.PRNGKey(0) if key is None else key
    out = jax.device_get(_evaluate(env, state.policy, state.normaliser, key, deterministic))
    over = np.asarray(out.get("broadphase_overflow_steps", 0.0))
    if np.any(over > 0):
        log.warning(
            "the broad-phase cull left out a pair that may touch in %d of %d evaluation episodes "
            "(SceneConfig.max_pairs too small for them): their outcomes are approximate", int(np.sum(over > 0)),
            over.size)
    return out
