"""The batched grasp environment: drop test, observations, reward signs, noise, failure isolation, forces.

One small env (donut, the hand-made pre-grasps, 40 policy steps + the full 1 s drop test) and one jitted
rollout serve every test here, so the module pays for one XLA compile (docs/paper.md, "Fast tests").
"""

import dataclasses
import json

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_grasp import broadphase, contacts, env as env_lib, hand, noise, objects
from mjx_grasp.gen.pregrasp_generator import handmade

T = 40
CT = jnp.array([0.6, 0.6, 0.6, 0.0])


@pytest.fixture(scope="module")
def setup():
    obj = objects.load("donut")
    grasps = handmade(obj)
    cfg = env_lib.make_config("tiny", num_envs=len(grasps), episode_steps=T, drop_duration=0.5)
    env = env_lib.GraspEnv([obj], [grasps], cfg)

    @jax.jit
    def rollout(rng, ids, action, poison):
        """Constant ``action [B, 4]``; scenes with ``poison [B]`` start with NaN velocities, and marked as if an
        inexact physics step had come before (info["inexact"], which must stay set to the episode's end)."""
        s = env.reset_to(rng, ids)
        d = s.pipeline_state[0]
        qvel = jnp.where(poison[:, None], jnp.nan, d.qvel)
        s = s.replace(pipeline_state=(d.replace(qvel=qvel),), info={**s.info, "inexact": s.info["inexact"] | poison})

        def body(s, _):
            s = env.step(s, action)
            return s, (s.reward, s.metrics, s.obs)

        return jax.lax.scan(body, s, None, length=T)

    ids = jnp.arange(len(grasps))
    no_poison = jnp.zeros(len(grasps), bool)
    ct = jnp.tile(CT, (len(grasps), 1))
    runs = {
        "ct": rollout(jax.random.PRNGKey(0), ids, ct, no_poison),
        "zero": rollout(jax.random.PRNGKey(0), ids, jnp.zeros_like(ct), no_poison),
    }
    return env, obj, grasps, rollout, runs


def test_ct_grasp_holds_and_free_object_fails(setup):
    env, _, _, _, runs = setup
    final, (rewards, metrics, _) = runs["ct"]
    success = np.asarray(final.metrics["success"])
    # the donut approached from the side (+-x, +-y) at the first roll is wrapped by the fingers
    assert success.sum() >= 3
    held = success > 0
    assert np.all(np.asarray(final.metrics["drop_displacement"])[held] <= env.cfg.drop_radius)
    zero_final, _ = runs["zero"]
    # an object the fingers never close on is pushed off (or into the palm and back out) by 12 N
    assert np.all(np.asarray(zero_final.metrics["success"]) == 0)
    # (well past the radius: at the 5 ms step the closest of the ten moves 4.98 cm, at 2 ms all moved > 5 cm)
    assert np.all(np.asarray(zero_final.metrics["drop_displacement"]) > 1.5 * env.cfg.drop_radius)
    # success only reported at the last step, and done only there
    assert np.all(np.asarray(metrics["success"])[:-1] == 0)
    assert np.asarray(final.done).all() and int(final.info["t"]) == T
    # the drop term is the reward's largest part for a held object
    total = np.asarray(rewards).sum(0)
    assert np.all(total[held] > 0.5 * env.cfg.reward.drop)


def test_reward_terms_have_the_papers_signs(setup):
    env, _, _, _, runs = setup
    final, (_, metrics, _) = runs["ct"]
    held = np.asarray(final.metrics["success"]) > 0
    episode = {k: np.asarray(v).sum(0) for k, v in metrics.items()}
    # closing onto the object: links come into contact (+) and fingertips approach it (+)
    assert np.all(episode["reward/contact"][held] > 0)
    # (a wrapping grasp can end with a tip slightly past the surface: ask it of the typical held grasp)
    assert np.mean(episode["reward/tip_distance"][held] > 0) >= 0.75 and episode["reward/tip_distance"][held].mean() > 0
    # torque and object motion are penalised
    assert np.all(episode["reward/action"] < 0) and np.all(episode["reward/object_speed"] <= 0)
    _, (_, zero_metrics, _) = runs["zero"]
    zero = {k: np.asarray(v).sum(0) for k, v in zero_metrics.items()}
    assert np.all(zero["reward/action"] == 0)
    assert set(env_lib.GraspEnv.metric_names()) == set(metrics)


def test_observation_shapes_and_contact_switch(setup):
    env, obj, grasps, _, runs = setup
    final, (_, _, obs) = runs["ct"]
    assert env.observation_size == 44 and obs.shape == (T, env.num_envs, 44) and obs.dtype == jnp.float32
    assert np.all(np.isfinite(np.asarray(obs)))
    np.testing.assert_allclose(np.asarray(obs[-1, :, 17:]).reshape(-1, 9, 3), np.asarray(final.info["link_forces"]))
    no_contacts = env_lib.GraspEnv([obj], [grasps], dataclasses.replace(env.cfg, contacts=False))
    q = env._quantities(final.pipeline_state)
    assert no_contacts.observation_size == 17
    o17 = no_contacts._observe(q, jax.random.PRNGKey(0))
    assert o17.shape == (env.num_envs, 17)
    np.testing.assert_allclose(np.asarray(o17), np.asarray(env._observe(q, jax.random.PRNGKey(0))[:, :17]))
    assert final.info["link_forces"].shape == (env.num_envs, 9, 3)
    # quaternion part is a unit quaternion with w >= 0
    quat = np.asarray(o17[:, 7:11])
    np.testing.assert_allclose(np.linalg.norm(quat, axis=-1), 1.0, atol=1e-5)
    assert np.all(quat[:, 0] >= 0)


def test_same_seed_same_rollout_and_scenes_are_independent(setup):
    env, _, grasps, rollout, runs = setup
    n = len(grasps)
    final, (rewards, _, _) = runs["ct"]
    again, (rewards2, _, _) = rollout(jax.random.PRNGKey(0), jnp.arange(n), jnp.tile(CT, (n, 1)), jnp.zeros(n, bool))
    np.testing.assert_array_equal(np.asarray(rewards), np.asarray(rewards2))
    # permuting the batch permutes the results exactly: no scene sees another
    perm = np.random.default_rng(0).permutation(n)
    shuffled, (rewards3, _, _) = rollout(jax.random.PRNGKey(0), jnp.asarray(perm), jnp.tile(CT, (n, 1)),
                                         jnp.zeros(n, bool))
    np.testing.assert_allclose(np.asarray(rewards3), np.asarray(rewards)[:, perm], atol=1e-5)
    np.testing.assert_array_equal(np.asarray(shuffled.metrics["success"]),
                                  np.asarray(final.metrics["success"])[perm])


def test_nan_physics_is_flagged_and_isolated(setup):
    env, _, grasps, rollout, runs = setup
    n = len(grasps)
    poison = jnp.zeros(n, bool).at[2].set(True)
    final, (rewards, metrics, obs) = rollout(jax.random.PRNGKey(0), jnp.arange(n), jnp.tile(CT, (n, 1)), poison)
    clean, (clean_rewards, _, _) = runs["ct"]
    others = np.arange(n) != 2
    unstable = np.asarray(final.metrics["unstable"])
    assert unstable[2] == 1 and unstable.sum() == 1
    # The inexact flag is sticky (set before the episode, still set after the drop test); the donut's cull
    # (32 pairs a group) is exact on these closings, so no step of a clean scene is inexact.
    assert np.asarray(metrics["inexact"])[:, 2].all() and not np.asarray(metrics["inexact"])[:, others].any()
    assert not np.asarray(runs["ct"][1][1]["inexact"]).any()
    assert final.metrics["success"][2] == 0 and np.all(np.asarray(rewards)[:, 2] == 0)
    assert np.all(np.isfinite(np.asarray(obs)))
    np.testing.assert_array_equal(np.asarray(rewards)[:, others], np.asarray(clean_rewards)[:, others])


def _settled_grasp(env):
    """C MuJoCo: the donut side-on between the fingers (its axis along the hand's y, so that finger 3 and fingers
    1/2 close on its two faces), closed at 0.6 torque for 0.6 s."""
    s = env.scenes[0]
    m = s.mj_model
    d = mujoco.MjData(m)
    d.qpos[s.idx.object_qpos:s.idx.object_qpos + 3] = [0.0, 0.0, hand.DEFAULT_HAND.palm_top + 0.06]
    d.qpos[s.idx.object_qpos + 3:s.idx.object_qpos + 7] = [np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0]
    d.ctrl[:] = np.asarray(CT)
    for _ in range(round(0.6 / m.opt.timestep)):
        mujoco.mj_step(m, d)
    mujoco.mj_forward(m, d)
    return s, m, d


def test_identity_names_the_episodes_not_the_scores(setup):
    """GraspEnv.identity (what a checkpoint must match to resume): a score pass leaves it, a moved pose, another
    backend setting or other fixed ids change it."""
    env, obj, grasps, _, _ = setup
    same = env_lib.GraspEnv([obj], [dataclasses.replace(grasps, score=np.full(len(grasps), 0.5))], env.cfg)
    assert same.identity() == env.identity()
    moved = dataclasses.replace(grasps, palm_pos=grasps.palm_pos + 1e-4)
    moved_identity = env_lib.GraspEnv([obj], [moved], env.cfg).identity()
    assert moved_identity["pregrasps_sha256"] != env.identity()["pregrasps_sha256"]
    other = env_lib.GraspEnv([obj], [grasps], dataclasses.replace(env.cfg, drop_force=10.0)).identity()
    assert other["config_sha256"] != env.identity()["config_sha256"] and other["scene_xml_sha256"] == \
        env.identity()["scene_xml_sha256"]
    fixed = env_lib.GraspEnv([obj], [grasps], env.cfg, pregrasp_ids=np.zeros(env.num_envs, int)).identity()
    assert env.identity()["fixed_ids_sha256"] is None and fixed["fixed_ids_sha256"] is not None
    json.dumps(env.identity())   # json-able: it goes into the checkpoint's metadata


def test_non_finite_actions_read_as_zero_and_the_rest_are_clipped():
    a = jnp.array([[jnp.nan, jnp.inf, -jnp.inf, 0.3], [2.0, -3.0, -0.5, 1.0]])
    np.testing.assert_array_equal(np.asarray(env_lib.read_action(a)),
                                  np.array([[0, 0, 0, 0.3], [1, -1, -0.5, 1]], np.float32))


def test_link_forces_match_c_mujoco_and_point_away_from_the_object(setup):
    env = setup[0]
    s, m, d = _settled_grasp(env)
    palm_rot = d.site_xmat[s.idx.palm_site].reshape(3, 3)
    forces_c = contacts.link_forces_c(m, d, s.idx.geom_link, palm_rot)

    d_mjx = jax.jit(broadphase.forward)(s.model, mujoco.mjx.put_data(m, d))   # the env's driver
    forces_mjx = np.asarray(jax.jit(contacts.link_forces)(s.model, d_mjx, s.geom_link,
                                                          d_mjx.site_xmat[s.idx.palm_site]))
    scale = np.abs(forces_c).max()
    assert scale > 1.0 and np.sum(np.linalg.norm(forces_c, axis=-1) > 0.5) >= 3  # really gripping
    np.testing.assert_allclose(forces_mjx, forces_c, atol=0.02 * scale)
    # each loaded link is pushed away from the object's centre (a contact force is repulsive)
    obj_pos = d.xpos[s.idx.object_body]
    for link, name in enumerate(hand.SENSING_LINKS):
        f = forces_c[link]
        if np.linalg.norm(f) > 0.5:
            b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
            assert (palm_rot @ f) @ (d.xipos[b] - obj_pos) > 0, name


def test_drop_hold_balances_the_applied_force(setup):
    """Quasi-static hold under 12 N: the hand's contact forces on the object sum to -12 N."""
    env, _, _, _, runs = setup
    final, _ = runs["ct"]
    i = int(np.argmax(np.asarray(final.metrics["success"])))
    s = env.scenes[0]
    m = s.mj_model
    d = mujoco.MjData(m)
    dx = jax.tree.map(lambda x: np.asarray(x[i]), final.pipeline_state[0])
    d.qpos[:], d.ctrl[:] = dx.qpos, dx.ctrl
    up = np.asarray(final.info["up"][i])
    d.xfrc_applied[s.idx.object_body, :3] = env.cfg.drop_force * up
    for _ in range(round(0.5 / m.opt.timestep)):  # 0.5 s: settles into a static hold
        mujoco.mj_step(m, d)
    total = np.zeros(3)
    f6 = np.zeros(6)
    for k, c in enumerate(d.contact[:d.ncon]):
        mujoco.mj_contactForce(m, d, k, f6)
        f_world = c.frame.reshape(3, 3).T @ f6[:3]
        total += f_world if m.geom_bodyid[c.geom[1]] == s.idx.object_body else -f_world  # on the object
    np.testing.assert_allclose(total, -env.cfg.drop_force * up, atol=0.1 * env.cfg.drop_force)


def test_pose_noise_statistics():
    rng = jax.random.PRNGKey(3)
    n = 20000
    offsets = np.asarray(noise.uniform_ball(rng, (n,), 0.015))
    r = np.linalg.norm(offsets, axis=-1)
    assert r.max() <= 0.015 + 1e-7
    # uniform in the ball: P(r < R/2) = 1/8, and the ball is filled out to its edge
    assert np.mean(r < 0.0075) == pytest.approx(1 / 8, abs=0.01)
    assert np.mean(r > 0.014) == pytest.approx(1 - (14 / 15) ** 3, abs=0.01)
    np.testing.assert_allclose(offsets.mean(0), 0, atol=3e-4)
    q, angle = noise.rotation_noise(jax.random.PRNGKey(4), (n,), 0.3)
    q, angle = np.asarray(q), np.asarray(angle)
    assert np.abs(angle).max() <= 0.3 and np.abs(angle).max() > 0.29
    geodesic = 2 * np.arccos(np.clip(np.abs(q[:, 0]), 0, 1))
    np.testing.assert_allclose(geodesic, np.abs(angle), atol=1e-3)
    axes = q[:, 1:] / np.maximum(np.linalg.norm(q[:, 1:], axis=-1, keepdims=True), 1e-9) * np.sign(angle)[:, None]
    np.testing.assert_allclose(axes.mean(0), 0, atol=0.03)          # spread over the sphere
    np.testing.assert_allclose(np.cov(axes.T), np.eye(3) / 3, atol=0.02)
    # noisy_pose keeps the true pose's rotation within 0.3 rad and the position within 1.5 cm
    pos = jnp.zeros((n, 3))
    quat = jnp.tile(jnp.array([1.0, 0, 0, 0]), (n, 1))
    p2, q2 = noise.noisy_pose(jax.random.PRNGKey(5), pos, quat, 0.015, 0.3)
    assert np.linalg.norm(np.asarray(p2), axis=-1).max() <= 0.015 + 1e-7
    assert (2 * np.arccos(np.clip(np.abs(np.asarray(q2)[:, 0]), 0, 1))).max() <= 0.3 + 1e-4


def test_noisy_observations_differ_from_true_pose(setup):
    env, obj, grasps, _, runs = setup
    final, _ = runs["ct"]
    noisy = env_lib.GraspEnv([obj], [grasps], dataclasses.replace(env.cfg, pose_noise=True))
    q = env._quantities(final.pipeline_state)
    clean = np.asarray(env._observe(q, jax.random.PRNGKey(0)))
    o = np.asarray(noisy._observe(q, jax.random.PRNGKey(0)))
    d = np.linalg.norm(o[:, 4:7] - clean[:, 4:7], axis=-1)
    assert np.all(d <= 0.015 + 1e-6) and np.all(d > 0)
    np.testing.assert_array_equal(o[:, :4], clean[:, :4])      # joints are not noisy
    np.testing.assert_array_equal(o[:, 11:], clean[:, 11:])    # nor twist and forces


def test_bad_config_is_refused():
    with pytest.raises(ValueError, match="unknown preset"):
        env_lib.make_config("huge")
    with pytest.raises(ValueError, match="num_envs"):
        env_lib.make_config("tiny", num_envs=0)
    with pytest.raises(ValueError, match="unknown environment option"):
        env_lib.make_config("tiny", num_env=3)
    with pytest.raises(ValueError, match="multiple of the physics step"):
        env_lib.make_config("tiny", ctrl_dt=0.003)


def test_sub_configs_are_typed_and_the_old_prefixes_say_what_to_pass():
    """make_config / make_env take `scene=SceneConfig(...)`, `reward=RewardConfig(...)`, `warp=WarpSizes(...)`;
    the former `scene_<field>=` string prefixes are refused with the call to make instead (no env is built)."""
    from mjx_grasp import RewardConfig, SceneConfig, WarpSizes
    from mjx_grasp import backend as backend_lib

    cfg = env_lib.make_config("tiny", num_envs=2, scene=SceneConfig(max_pairs=0, timestep=0.002),
                              reward=RewardConfig(drop=5.0), warp=WarpSizes(rows=40))
    assert (cfg.num_envs, cfg.scene.max_pairs, cfg.scene.timestep, cfg.reward.drop, cfg.warp.rows) == (
        2, 0, 0.002, 5.0, 40)
    assert cfg.episode_steps == env_lib.PRESETS["tiny"].episode_steps          # the rest stays the preset's
    assert env_lib.make_config("tiny", scene=None) == env_lib.PRESETS["tiny"]  # None keeps the preset's
    # warp's constraint rows: 0 (the default) takes the object's validated count, an explicit count is kept
    tape_rows = backend_lib.VALIDATED_WARP_ROWS["tape"]
    assert WarpSizes().for_object("tape").rows == tape_rows > backend_lib.DEFAULT_WARP_ROWS
    assert WarpSizes().for_object("drill").rows == backend_lib.DEFAULT_WARP_ROWS
    assert WarpSizes(rows=40).for_object("tape").rows == 40
    with pytest.raises(ValueError, match=r"scene_max_pairs=0 is gone: pass scene=SceneConfig\(max_pairs=0\)"):
        env_lib.make_config("tiny", scene_max_pairs=0)
    with pytest.raises(ValueError, match=r"pass reward=RewardConfig\(drop=5.0\)"):
        env_lib.make_env("donut", preset="tiny", reward_drop=5.0)             # refused before anything loads
    with pytest.raises(ValueError, match=r"pass warp=WarpSizes\(rows=0\)"):
        env_lib.make_config("tiny", warp_rows=0)
    with pytest.raises(ValueError, match="SceneConfig has no field 'bogus'"):
        env_lib.make_config("tiny", scene_bogus=1)
    with pytest.raises(TypeError, match="scene: expected a SceneConfig"):
        env_lib.make_config("tiny", scene={"max_pairs": 0})
