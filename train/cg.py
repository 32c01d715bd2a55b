"""Conjugate gradient and the Fisher-vector product TRPO solves with, on flat parameter vectors."""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp


def conjugate_gradient(
    matvec: Callable[[jax.Array], jax.Array], b: jax.Array, iters: int, residual_tol: float = 1e-10
) -> jax.Array:
    """Approximately solve A x = b for SPD A given as `matvec`, from x = 0. b: [n] -> x: [n].

    Same recurrence and stopping rule as baselines' `common/cg.py`: at most `iters` matvecs, stop early once
    the squared residual norm drops below `residual_tol`. A `while_loop` keeps the early exit inside jit;
    under vmap it runs until every member has stopped and freezes the finished ones, so a batched solve
    equals the separate ones.
    """

    def cond(carry: tuple) -> jax.Array:
        i, _, _, _, rdotr = carry
        return (i < iters) & (rdotr >= residual_tol)

    def body(carry: tuple) -> tuple:
        i, x, r, p, rdotr = carry
        z = matvec(p)
        alpha = rdotr / jnp.dot(p, z)
        x = x + alpha * p
        r = r - alpha * z
        new_rdotr = jnp.dot(r, r)
        p = r + (new_rdotr / rdotr) * p
        return i + 1, x, r, p, new_rdotr

    init = (jnp.asarray(0), jnp.zeros_like(b), b, b, jnp.dot(b, b))
    return jax.lax.while_loop(cond, body, init)[1]


def fisher_vector_product(
    kl_fn: Callable[[jax.Array], jax.Array], theta: jax.Array, v: jax.Array, damping: float
) -> jax.Array:
    """(H + damping I) v, H the Hessian at `theta` of the mean KL `kl_fn` (flat params [n] -> []).

    At theta = theta_old the Hessian of KL(pi_old || pi_theta) is the Fisher information matrix. Forward-over-
    reverse (jvp of grad) costs about two backward passes and never forms H. v: [n] -> [n].
    """
    return jax.jvp(jax.grad(kl_fn), (theta,), (v,))[1] + damping * v
