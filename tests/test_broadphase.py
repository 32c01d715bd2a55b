"""The tight broad phase (mjx_grasp/broadphase.py): MJX's driver reproduced, a true lower bound, exact culls."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx
from mujoco.mjx._src import collision_driver as cd

from mjx_grasp import broadphase, env as env_lib, scene as scene_lib

CLOSE = jnp.array([1.0, 1.0, 1.0, 0.0])


def _closing_states(m: mjx.Model, qpos: jax.Array, n: int, step) -> mjx.Data:
    """Batched data after ``n`` physics steps of full closing torque from ``qpos: [B, nq]``."""
    def one(q):
        d = broadphase.forward(m, mjx.make_data(m).replace(qpos=q, ctrl=CLOSE))
        return jax.lax.fori_loop(0, n, lambda _, x: step(m, x), d)
    return jax.jit(jax.vmap(one))(qpos)


def _reset_qpos(env: env_lib.GraspEnv, key: jax.Array) -> jax.Array:
    """``[B, nq]``: the qpos ``env.reset(key)`` starts from, from the env's own draw and pose (``reset_pregrasps``,
    ``start_qpos``) without compiling the reset program, which this module needs only for the poses."""
    s = env.scenes[0]
    return jax.vmap(lambda i: env.start_qpos(s, i))(env.reset_pregrasps(key)[1][0])


@pytest.fixture(scope="module")
def donut():
    env = env_lib.make_env("donut", preset="tiny", num_envs=6)
    qpos = _reset_qpos(env, jax.random.PRNGKey(3))
    full = mjx.put_model(scene_lib.build("donut", scene_lib.SceneConfig(max_pairs=0)))   # every pair
    states = _closing_states(full, qpos, 40, mjx.step)   # fingers on the object: many pairs near or in contact
    return full, qpos, states


def test_segment_distance_matches_brute_force():
    rng = np.random.default_rng(0)
    p1, q1, p2, q2 = (jnp.asarray(rng.normal(size=(200, 3)), jnp.float32) for _ in range(4))
    q2 = q2.at[:20].set(p2[:20] + 1e-3 * (q1[:20] - p1[:20]))   # parallel pairs
    q2 = q2.at[20:30].set(p2[20:30])                                # the second segment a point
    q1 = q1.at[30:40].set(p1[30:40])                                # the first segment a point
    got = np.asarray(broadphase._segment_segment(p1, q1, p2, q2))
    # 401 points along the first segment, each one's exact distance to the second (a clamped projection): an
    # upper bound of the minimum, above it by at most half a sample step (no 401 x 401 grid of point pairs)
    t = np.linspace(0, 1, 401)
    a = np.asarray(p1, np.float64)[:, None] + t[None, :, None] * np.asarray(q1 - p1, np.float64)[:, None]
    p2_, d2 = np.asarray(p2, np.float64)[:, None], np.asarray(q2 - p2, np.float64)[:, None]
    u = np.clip(np.sum((a - p2_) * d2, -1) / np.maximum(np.sum(d2 * d2, -1), 1e-30), 0.0, 1.0)
    brute = np.linalg.norm(a - (p2_ + u[..., None] * d2), axis=-1).min(axis=1)
    assert np.all(got <= brute + 1e-5)                     # never above the sampled minimum
    assert np.allclose(got, brute, atol=2e-2 * 2 / 400 + 1e-4)


def test_uncalled_cull_is_mjx_driver(donut):
    """Without max_geom_pairs the module's driver is MJX's own, bit for bit (pins the private API it uses)."""
    full, _, states = donut
    d = jax.tree.map(lambda x: x[0], states)
    ours, theirs = jax.jit(broadphase.collision)(full, d), jax.jit(cd.collision)(full, d)
    for field in ("dist", "pos", "frame", "geom", "friction", "solref", "solimp", "includemargin"):
        np.testing.assert_array_equal(getattr(ours._impl.contact, field), getattr(theirs._impl.contact, field))


def test_bound_never_exceeds_true_distance(donut):
    full, _, states = donut
    c = jax.jit(jax.vmap(lambda d: cd.collision(full, d)._impl.contact))(states)
    dist, geom = np.asarray(c.dist), np.asarray(c.geom[0])           # [B, C], [C, 2]
    for key, contact in cd._contact_groups(full, jax.tree.map(lambda x: x[0], states)).items():
        lb = np.asarray(jax.vmap(lambda d: broadphase.pair_lower_bound(full, d, key.types, contact.geom))(states))
        for j, pair in enumerate(np.asarray(contact.geom)):
            slots = np.all(geom == pair, axis=1)
            assert np.all(lb[:, j] <= dist[:, slots].min(axis=1) + 1e-6), (key.types, pair)
    assert (dist < 0).any(), "the sample should hold touching pairs"


def test_cull_is_exact_without_overflow(donut):
    """A cull of 24 pairs on closings that touch: no overflow, the same states as every pair. (A cull too small
    is flagged: test_env_physics_reports_overflow, through the same broadphase.step / overflow in the env's loop.)"""
    full, qpos, ref = donut
    cull = mjx.put_model(scene_lib.build("donut", scene_lib.SceneConfig(max_pairs=24)))
    assert mjx.make_data(cull)._impl.contact.dist.shape[0] < mjx.make_data(full)._impl.contact.dist.shape[0]
    got = _closing_states(cull, qpos, 40, broadphase.step)
    assert int(jax.vmap(lambda d: broadphase.overflow(cull, d))(got).max()) == 0
    np.testing.assert_allclose(got.qpos, ref.qpos, atol=1e-4)


def test_env_physics_reports_overflow():
    """The env's physics loop flags a scene whose cull left out a pair that may touch (metrics["broadphase_overflow"])."""
    assert "broadphase_overflow" in env_lib.GraspEnv.metric_names()
    small = env_lib.make_env("donut", preset="tiny", num_envs=3, scene=scene_lib.SceneConfig(max_pairs=1))
    s = small.scenes[0]
    # reset and physics as one program (one compile)
    physics = jax.jit(lambda k: small._physics(s, small.reset(k).pipeline_state[0], jnp.ones((3, 4)),
                                               jnp.zeros((3, 3)), 40))
    _, over = physics(jax.random.PRNGKey(0))
    assert over.dtype == jnp.bool_ and bool(over.all())


def test_default_cull_only_where_validated():
    assert broadphase.max_pairs(scene_lib.build("donut")) == scene_lib.VALIDATED_MAX_PAIRS["donut"]
    assert broadphase.max_pairs(scene_lib.build("drill")) == -1                     # not culled: MJX's driver
    assert broadphase.max_pairs(scene_lib.build("donut", scene_lib.SceneConfig(max_pairs=0))) == -1
    assert broadphase.max_pairs(scene_lib.build("drill", scene_lib.SceneConfig(max_pairs=7))) == 7
    with pytest.raises(ValueError, match="max_pairs"):
        scene_lib.build("donut", dataclasses.replace(scene_lib.SceneConfig(), max_pairs=-3))
