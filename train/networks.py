"""Policy and value networks as pure functions over explicit parameter pytrees.

The MLPs are plain pytrees of arrays (no module objects), so a parameter tree fully describes its network:
`act`, `evaluate` and checkpoints need no architecture config, and `jax.vmap` over a leading run axis works
on the parameters directly. Initialisation follows OpenAI baselines (`common/models.py`, `common/distributions.py`):
orthogonal weights with gain sqrt(2) in the hidden layers, gain 0.01 on the policy mean head (the initial
policy is close to zero-mean with unit std), gain 1.0 on the value head, zero biases, log-std zeros.
"""

from __future__ import annotations

import math
from typing import Sequence

import jax
import jax.numpy as jnp
from flax import struct

# TRPO's conjugate gradient and its KL line search work at max_kl = 1e-3; TF32 matmuls (JAX's default
# for float32 on recent GPUs) carry about 1e-3 relative error, enough to make the Fisher-vector products
# and the KL check noise. The networks are tiny and memory-bound, so full precision costs little.
PRECISION = jax.lax.Precision.HIGHEST

_HALF_LOG_2PI_E = 0.5 * math.log(2.0 * math.pi * math.e)
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


@struct.dataclass
class Dense:
    """One affine layer. kernel: [in, out], bias: [out]."""

    kernel: jax.Array
    bias: jax.Array


@struct.dataclass
class PolicyParams:
    """Diagonal Gaussian policy: mean from an MLP, state-independent log-std. log_std: [A]."""

    mean: tuple[Dense, ...]
    log_std: jax.Array


@struct.dataclass
class ValueParams:
    """State-value MLP with a scalar output."""

    mlp: tuple[Dense, ...]


def init_mlp(key: jax.Array, sizes: Sequence[int], out_gain: float) -> tuple[Dense, ...]:
    """Orthogonal init; sizes = (in, hidden..., out); hidden gain sqrt(2), last layer `out_gain`."""
    layers = []
    keys = jax.random.split(key, len(sizes) - 1)
    for i, (k, n_in, n_out) in enumerate(zip(keys, sizes[:-1], sizes[1:])):
        gain = out_gain if i == len(sizes) - 2 else math.sqrt(2.0)
        kernel = jax.nn.initializers.orthogonal(scale=gain)(k, (n_in, n_out), jnp.float32)
        layers.append(Dense(kernel=kernel, bias=jnp.zeros((n_out,), jnp.float32)))
    return tuple(layers)


def mlp(layers: tuple[Dense, ...], x: jax.Array) -> jax.Array:
    """tanh MLP with a linear output layer. x: [..., in] -> [..., out]."""
    for layer in layers[:-1]:
        x = jnp.tanh(jnp.dot(x, layer.kernel, precision=PRECISION) + layer.bias)
    last = layers[-1]
    return jnp.dot(x, last.kernel, precision=PRECISION) + last.bias


def init_policy(
    key: jax.Array, obs_size: int, action_size: int, hidden: Sequence[int], init_log_std: float = 0.0
) -> PolicyParams:
    """Policy parameters for obs [.., obs_size] -> actions [.., action_size]."""
    layers = init_mlp(key, (obs_size, *hidden, action_size), out_gain=0.01)
    return PolicyParams(mean=layers, log_std=jnp.full((action_size,), init_log_std, jnp.float32))


def init_value(key: jax.Array, obs_size: int, hidden: Sequence[int]) -> ValueParams:
    """Value parameters for obs [.., obs_size] -> [..]."""
    return ValueParams(mlp=init_mlp(key, (obs_size, *hidden, 1), out_gain=1.0))


def policy_mean(params: PolicyParams, obs: jax.Array) -> jax.Array:
    """Action mean. obs: [..., D] (already normalised) -> [..., A]."""
    return mlp(params.mean, obs)


def value(params: ValueParams, obs: jax.Array) -> jax.Array:
    """State value. obs: [..., D] (already normalised) -> [...]."""
    return mlp(params.mlp, obs)[..., 0]


def gaussian_log_prob(mean: jax.Array, log_std: jax.Array, action: jax.Array) -> jax.Array:
    """log N(action; mean, diag exp(log_std)^2). mean, action: [..., A]; log_std: [A] -> [...]."""
    z = (action - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z**2 - log_std - _HALF_LOG_2PI, axis=-1)


def gaussian_kl(mean0: jax.Array, log_std0: jax.Array, mean1: jax.Array, log_std1: jax.Array) -> jax.Array:
    """KL(N0 || N1) of diagonal Gaussians (baselines' DiagGaussianPd.kl). means: [..., A] -> [...].

    Per dimension 0.5 (r - 1 - log r) + (m0 - m1)^2 / (2 var1) with r = var0 / var1, written with expm1: the
    textbook form log s1 - log s0 + (var0 + dm^2) / (2 var1) - 0.5 cancels O(1) terms down to the O(1e-3)
    KL of a trust-region step, leaving float32 round-off of about 1e-4 relative.
    """
    x = 2.0 * (log_std0 - log_std1)
    return jnp.sum(0.5 * (jnp.expm1(x) - x) + 0.5 * (mean0 - mean1) ** 2 * jnp.exp(-2.0 * log_std1), axis=-1)


def gaussian_entropy(log_std: jax.Array) -> jax.Array:
    """Entropy of a diagonal Gaussian. log_std: [A] -> []."""
    return jnp.sum(log_std + _HALF_LOG_2PI_E)


def rescale_value_head(params: ValueParams, old_mean: jax.Array, old_std: jax.Array, new_mean: jax.Array,
                       new_std: jax.Array) -> ValueParams:
    """PopArt's output preservation: the value net predicts (V - mean) / std; when the statistics move from
    (old_mean, old_std) to (new_mean, new_std), rescale the linear output layer so that new_std * net + new_mean
    equals old_std * net + old_mean for every input: W' = W old_std / new_std, b' = (old_std b + old_mean -
    new_mean) / new_std. Scalars (one run)."""
    *hidden, last = params.mlp
    ratio = old_std / new_std
    head = Dense(kernel=last.kernel * ratio, bias=(old_std * last.bias + old_mean - new_mean) / new_std)
    return ValueParams(mlp=(*hidden, head))
