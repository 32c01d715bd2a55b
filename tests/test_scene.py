"""Hand + object scenes: loading, grasp physics in C MuJoCo vs MJX, free-body motion under 12 N."""

import jax
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjx_grasp import broadphase, OBJECTS, hand, make_env, objects, scene


@pytest.mark.parametrize("name", OBJECTS)
def test_scene_loads_in_mujoco_and_mjx(name):
    obj = objects.load(name)
    m = scene.build(obj)
    assert m.opt.gravity.tolist() == [0, 0, 0]
    assert m.npair == len(obj.pieces) * len(hand.HAND_GEOMS)
    idx = scene.index(m)
    assert m.body_mass[idx.object_body] == pytest.approx(obj.mass, rel=1e-6)
    mx = mjx.put_model(m)
    assert mx.nq == m.nq == 15


def test_palm_plane_variant_moves_the_palm_pairs_and_blocks_at_the_palm_surface():
    """SceneConfig(palm_collision="plane"): a speed-lever candidate (benchmarks/physics_ablation.py)."""
    import dataclasses

    obj = objects.load("drill")
    box, plane = scene.build(obj), scene.build(obj, dataclasses.replace(scene.SceneConfig(), palm_collision="plane"))
    pid = mujoco.mj_name2id(plane, mujoco.mjtObj.mjOBJ_GEOM, scene.PALM_PLANE)
    palm = mujoco.mj_name2id(plane, mujoco.mjtObj.mjOBJ_GEOM, hand.PALM_GEOM)
    assert pid >= 0 and plane.geom_type[pid] == mujoco.mjtGeom.mjGEOM_PLANE
    assert plane.npair == box.npair and plane.nq == box.nq
    ends = np.concatenate([plane.pair_geom1, plane.pair_geom2])        # MuJoCo may order a pair's geoms
    assert np.sum(ends == pid) == len(obj.pieces) and not np.any(ends == palm)
    # The half-space's boundary is the palm box's top face, normal along the hand's +z (the approach axis).
    d = mujoco.MjData(plane)
    mujoco.mj_forward(plane, d)
    top = d.geom_xpos[palm][2] + plane.geom_size[palm][2]
    assert d.geom_xpos[pid][2] == pytest.approx(top, abs=1e-9) == hand.DEFAULT_HAND.palm_top
    np.testing.assert_allclose(d.geom_xmat[pid].reshape(3, 3)[:, 2], [0.0, 0.0, 1.0], atol=1e-12)
    with pytest.raises(ValueError, match="palm_collision"):
        scene.scene_xml(obj, dataclasses.replace(scene.SceneConfig(), palm_collision="sphere"))


def test_unknown_object_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown object 'spoon'"):
        make_env(("spoon",), preset="tiny")


def _grasp_setup(name="donut"):
    """The donut held between the fingers: the palm faces its rim from the side."""
    obj = objects.load(name)
    m = scene.build(obj)
    idx = scene.index(m)
    d = mujoco.MjData(m)
    # donut axis along the hand's y, so that finger 3 and fingers 1/2 close on its two faces (its 2 cm tube lies
    # between them); the rim's lower edge 1 cm above the palm surface
    d.qpos[idx.object_qpos:idx.object_qpos + 3] = [0.0, 0.0, hand.DEFAULT_HAND.palm_top + 0.01 + 0.05]
    d.qpos[idx.object_qpos + 3:idx.object_qpos + 7] = [np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0]
    d.ctrl[:] = [1.0, 1.0, 1.0, 0.0]
    mujoco.mj_forward(m, d)
    return obj, m, idx, d


def _touching_fingers(m, d) -> set[str]:
    fingers = set()
    for c in d.contact[:d.ncon]:
        for g in c.geom:
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)
            if name in hand.SENSING_LINKS and c.dist < 1e-4:
                fingers.add(name.split("_")[0])
    return fingers


def test_closing_grasp_touches_with_two_fingers_and_mjx_matches_c():
    _, m, idx, d = _grasp_setup()
    mx = mjx.put_model(m)
    dx = mjx.put_data(m, d)
    n = round(0.4 / m.opt.timestep)  # 40 control steps of 10 ms (the object's physics step: scene.VALIDATED_TIMESTEP)

    @jax.jit
    def rollout(dx):
        return jax.lax.fori_loop(0, n, lambda _, x: broadphase.step(mx, x), dx)   # the env's driver (culled)

    dx = rollout(dx)
    for _ in range(n):
        mujoco.mj_step(m, d)
    assert len(_touching_fingers(m, d)) >= 2
    obj_c = d.qpos[idx.object_qpos:idx.object_qpos + 3]
    obj_x = np.asarray(dx.qpos[idx.object_qpos:idx.object_qpos + 3])
    assert np.all(np.isfinite(obj_x))
    # MJX and C MuJoCo generate slightly different contacts, so a millimetre, not bit equality
    np.testing.assert_allclose(obj_x, obj_c, atol=1e-3)
    np.testing.assert_allclose(np.asarray(dx.qpos[idx.actuated_qpos]), d.qpos[idx.actuated_qpos], atol=2e-2)


@pytest.mark.parametrize("name", ["drill", "tape"])
def test_free_object_under_12N_moves_analytically(name):
    """No contact, no gravity: x = 0.5 F/m t^2 after 0.5 s of 12 N (semi-implicit Euler: within 1 %)."""
    obj = objects.load(name)
    m = scene.build(obj)
    idx = scene.index(m)
    d = mujoco.MjData(m)
    start = np.array([0.0, 0.0, 2.0])  # far from the hand
    d.qpos[idx.object_qpos:idx.object_qpos + 3] = start
    up = np.array([0.0, 0.6, 0.8])
    d.xfrc_applied[idx.object_body, :3] = 12.0 * up
    steps = round(0.5 / m.opt.timestep)
    for _ in range(steps):
        mujoco.mj_step(m, d)
    moved = d.qpos[idx.object_qpos:idx.object_qpos + 3] - start
    expected = 0.5 * 12.0 / obj.mass * 0.5**2
    assert np.linalg.norm(moved) == pytest.approx(expected, rel=0.01)
    np.testing.assert_allclose(moved / np.linalg.norm(moved), up, atol=1e-6)


def test_shared_meshes_are_the_same_surfaces_and_the_same_grasp():
    """SceneConfig.share_meshes (default): the tape's twelve congruent wedges use one mesh asset. The surfaces
    in the world are the ones of twelve separate meshes (to round-off), C MuJoCo steps a closing grasp the same
    way, and MJX gets 2 collision groups instead of 24 (the point of the lever)."""
    from mujoco.mjx._src import collision_driver  # private: the grouping is what the lever changes

    from mjx_grasp import pregrasps

    shared, copies = scene.build("tape"), scene.build("tape", scene.SceneConfig(share_meshes=False))
    assert (shared.nmesh, copies.nmesh) == (2, 13)          # + the visual mesh
    assert (len(collision_driver._geom_groups(shared)), len(collision_driver._geom_groups(copies))) == (2, 24)
    g = scene.build("drill"), scene.build("drill", scene.SceneConfig(share_meshes=False))
    assert g[0].nmesh == g[1].nmesh                          # nothing congruent: nothing changes

    grasps = pregrasps.load("tape")
    pos, quat = grasps.object_pose_in_hand()
    traj = []
    for m in (shared, copies):
        idx = scene.index(m)
        d = mujoco.MjData(m)
        d.qpos[idx.spread_qpos] = grasps.spread[0]
        d.qpos[idx.object_qpos:idx.object_qpos + 3] = pos[0]
        d.qpos[idx.object_qpos + 3:idx.object_qpos + 7] = quat[0]
        mujoco.mj_forward(m, d)
        world = []
        for gid in range(m.ngeom):
            if m.geom_type[gid] == mujoco.mjtGeom.mjGEOM_MESH and m.geom_group[gid] == 3:
                a = m.mesh_vertadr[m.geom_dataid[gid]]
                v = m.mesh_vert[a:a + m.mesh_vertnum[m.geom_dataid[gid]]]
                world.append(np.sort((v @ d.geom_xmat[gid].reshape(3, 3).T + d.geom_xpos[gid]).round(7), axis=0))
        d.ctrl[:] = 1.0 * m.actuator_ctrlrange[:, 1]
        for _ in range(500):                                 # 1 s of closing at full torque
            mujoco.mj_step(m, d)
        traj.append((np.array(world), d.qpos.copy(), d.ncon))
    (w0, q0, n0), (w1, q1, n1) = traj
    np.testing.assert_allclose(w0, w1, atol=2e-7)
    assert n0 == n1 > 0
    np.testing.assert_allclose(q0, q1, atol=1e-5)
