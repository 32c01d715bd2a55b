"""Running mean / variance of observations and the clipped normalisation baselines' TRPO applies.

Baselines (`ppo1/mlp_policy.py` with `common/mpi_running_mean_std.py`) starts from a pseudo-count of 1e-2
with mean 0 and variance 1, floors the variance at 1e-2 (std >= 0.1) and clips normalised observations to
+-5. We keep the same numbers but merge batches with the parallel (Chan et al.) mean/variance update instead
of raw sums and sums of squares: with millions of samples an iteration, float32 sums of squares lose the
variance to cancellation.

``seen`` zeroes chosen dimensions after normalisation: a policy (and its value function) whose ``seen`` is 0 on
the contact forces is a no-contacts policy. Its first-layer weights on those inputs get no gradient and, under
the orthogonal init of a first layer at least as wide as the observation (its rows orthonormal; train.trpo
checks the width), the rest are distributed as a network built without them, so K policies that differ in what
they observe can be trained as runs of one compiled program (train.experiments pairs -C with C this way).

``enabled`` (static, ``TRPOConfig.normalize_observations``): False makes ``normalise`` the identity (still zeroing
the unseen dimensions); the statistics are kept up to date all the same, so they can be inspected.

``ValueScale`` is the running scale of the value targets (``TRPOConfig.normalize_value_targets``): PopArt's
"ART" half (van Hasselt et al. 2016, "Learning values across many orders of magnitude"): exponential moving
averages of the targets' first and second moments, the value network predicting (target - mean) / std, and its
output layer rescaled whenever the statistics move so that its unnormalised predictions stay exactly as they
were (``networks.rescale_value_head``). No "Pop" adaptive step sizes beyond that.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Normaliser:
    """Running statistics of observations. mean, var: [D]; count: []; seen: [D], 1 = observed, 0 = zeroed."""

    mean: jax.Array
    var: jax.Array
    count: jax.Array
    seen: jax.Array
    clip: float = struct.field(pytree_node=False, default=5.0)
    var_floor: float = struct.field(pytree_node=False, default=1e-2)
    enabled: bool = struct.field(pytree_node=False, default=True)


def init_normaliser(size: int, clip: float = 5.0, var_floor: float = 1e-2, count: float = 1e-2,
                    seen: jax.Array | None = None, enabled: bool = True) -> Normaliser:
    """Identity-like statistics (mean 0, var 1) with a small pseudo-count, for observations of `size`.

    seen: [size] of 0 / 1 (default all 1): the dimensions the policy observes. enabled: False, no normalisation.
    """
    seen = jnp.ones((size,), jnp.float32) if seen is None else jnp.asarray(seen, jnp.float32)
    if seen.shape != (size,):
        raise ValueError(f"seen must have shape ({size},), got {seen.shape}")
    return Normaliser(
        mean=jnp.zeros((size,), jnp.float32),
        var=jnp.ones((size,), jnp.float32),
        count=jnp.asarray(count, jnp.float32),
        seen=seen,
        clip=clip,
        var_floor=var_floor,
        enabled=bool(enabled),
    )


def update(stats: Normaliser, x: jax.Array) -> Normaliser:
    """Merge a batch into the statistics. x: [..., D] (all leading axes are samples)."""
    x = x.reshape(-1, x.shape[-1]).astype(jnp.float32)
    n = jnp.asarray(x.shape[0], jnp.float32)
    batch_mean = jnp.mean(x, axis=0)
    batch_var = jnp.mean((x - batch_mean) ** 2, axis=0)
    total = stats.count + n
    delta = batch_mean - stats.mean
    mean = stats.mean + delta * (n / total)
    m2 = stats.var * stats.count + batch_var * n + delta**2 * (stats.count * n / total)
    return stats.replace(mean=mean, var=m2 / total, count=total)


def normalise(stats: Normaliser, x: jax.Array) -> jax.Array:
    """(x - mean) / std, clipped to +-clip, the unseen dimensions zeroed. x: [..., D] -> [..., D].

    With ``enabled`` False: x itself, the unseen dimensions zeroed."""
    if not stats.enabled:
        return jnp.where(stats.seen > 0, x, 0.0)
    std = jnp.sqrt(jnp.maximum(stats.var, stats.var_floor))
    z = jnp.clip((x - stats.mean) / std, -stats.clip, stats.clip)
    # where, not a product: an unseen input's statistics may overflow (inf - inf) or be NaN, and NaN * 0 is NaN.
    return jnp.where(stats.seen > 0, z, 0.0)


# ------------------------------------------------------------------------------------ value-target scale


@struct.dataclass
class ValueScale:
    """Running first and second moment of the value targets (one run). mean, second, count: []."""

    mean: jax.Array
    second: jax.Array  # E[target^2]
    count: jax.Array   # updates merged so far (0: fresh, the first batch sets the moments outright)
    var_floor: float = struct.field(pytree_node=False, default=1e-6)

    @property
    def std(self) -> jax.Array:
        return jnp.sqrt(jnp.maximum(self.second - self.mean**2, self.var_floor))


def init_value_scale(var_floor: float = 1e-6) -> ValueScale:
    """Mean 0, std 1 (the identity) until the first batch of targets arrives."""
    return ValueScale(mean=jnp.zeros((), jnp.float32), second=jnp.ones((), jnp.float32),
                      count=jnp.zeros((), jnp.float32), var_floor=var_floor)


def update_value_scale(scale: ValueScale, targets: jax.Array, rate: float) -> ValueScale:
    """Exponential moving average of the targets' moments with step `rate` per batch (PopArt's beta, applied once
    an iteration to the whole batch); the first batch replaces the initial identity. targets: [N]."""
    targets = targets.astype(jnp.float32)
    m1 = jnp.mean(targets)
    m2 = jnp.mean(targets**2)
    beta = jnp.where(scale.count > 0, rate, 1.0)
    return scale.replace(mean=(1.0 - beta) * scale.mean + beta * m1,
                         second=(1.0 - beta) * scale.second + beta * m2, count=scale.count + 1.0)
