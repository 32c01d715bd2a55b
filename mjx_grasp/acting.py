"""Acting in a batched env: one fixed-horizon episode as one `lax.scan` over time (as brax's
`training/acting.py` `generate_unroll`), for the learner (`train.acting` re-exports it), `brax_env.make_evaluator`,
`train.render` and the benchmarks. jax and flax only: the learner imports it without loading MuJoCo."""

from __future__ import annotations

from typing import Any, Callable, Mapping, Protocol

import jax
import jax.numpy as jnp
from flax import struct


class Steppable(Protocol):
    """What an unroll needs of an env: `step(state, action [B, A]) -> state`, the state with `obs`, `reward [B]`,
    `done [B]`, `metrics {name: [B]}` (and optionally `info["truncation"] [B]`). A batch of brax ``Env``s
    (``VmapWrapper``) is one."""

    def step(self, state: Any, action: jax.Array) -> Any: ...


# act(state, t) -> (action [B, A], extra): the policy at step t (int32 scalar, 0-based) of the state before it;
# `extra` (a tuple of arrays, e.g. the value of that state) is recorded next to the step when the unroll records.
ActFn = Callable[[Any, jax.Array], tuple[jax.Array, tuple]]


@struct.dataclass
class Unroll:
    """An episode of the batch. final: the state after the last step; sums: {"return", every metric} [B], summed
    over the episode (float32); steps: None, or (obs [T, B, D] before each step, action [T, B, A], reward [T, B],
    done [T, B], truncation [T, B], *extra [T, B, ...])."""

    final: Any
    sums: dict[str, jax.Array]
    steps: tuple | None = None


def truncation(state: Any) -> jax.Array:
    """info["truncation"] as float [B]; zeros when the env reports none (every end is then a termination)."""
    info: Mapping[str, Any] = getattr(state, "info", None) or {}
    if "truncation" in info:
        return info["truncation"].astype(jnp.float32)
    return jnp.zeros(state.done.shape, jnp.float32)


def generate_unroll(env: Steppable, state: Any, act: ActFn, length: int, record: bool = True) -> Unroll:
    """Step `env` `length` times from `state` with `act`, summing reward and metrics in the loop's carry (no
    [T, B] metric arrays) and, with `record`, stacking every step's transition. Trace it under jit."""

    def step(carry: tuple, t: jax.Array) -> tuple:
        s, sums = carry
        action, extra = act(s, t)
        ns = env.step(s, action)
        sums = {"return": sums["return"] + ns.reward} | {
            name: sums[name] + ns.metrics[name].astype(jnp.float32) for name in ns.metrics
        }
        out = (s.obs, action, ns.reward, ns.done, truncation(ns), *extra) if record else None
        return (ns, sums), out

    # The batch size from the state, not the env: a brax VmapWrapper does not know its own.
    zeros = jnp.zeros(jnp.shape(state.reward), jnp.float32)
    sums0 = {"return": zeros} | {name: zeros for name in state.metrics}
    (final, sums), steps = jax.lax.scan(step, (state, sums0), jnp.arange(length))
    return Unroll(final, sums, steps)
