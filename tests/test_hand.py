"""The BarrettHand model: dimensions, masses, ranges, coupling, actuation (C MuJoCo; fast)."""

from pathlib import Path

import mujoco
import numpy as np
import pytest

from mjx_grasp import hand

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(hand.standalone_xml())


def _name(m, kind, i):
    return mujoco.mj_id2name(m, kind, i)


def test_committed_mjcf_is_current():
    path = REPO / "assets" / "hand" / "barrett_hand.xml"
    assert path.read_text() == hand.standalone_xml(), "run `python -m mjx_grasp.hand` to refresh assets/hand"


def test_structure_and_masses(model):
    s = hand.DEFAULT_HAND
    assert model.nu == 4 and model.neq == 4 and model.nq == 8
    for link in hand.SENSING_LINKS:
        b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, link)
        g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, link)
        assert b >= 0 and g >= 0, link
        assert model.geom_bodyid[g] == b
        expected = {"knuckle": s.knuckle_mass, "medial": s.medial_mass, "distal": s.distal_mass}[link.split("_")[1]]
        assert model.body_mass[b] == pytest.approx(expected, rel=1e-6)
    # the hand's base has no joint: it is welded to the world
    assert model.body_jntnum[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "hand")] == 0
    assert model.body_jntnum[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "f3_knuckle")] == 0
    # no hand geom collides on its own: contacts come only from the scene's explicit pairs
    assert np.all(model.geom_contype == 0) and np.all(model.geom_conaffinity == 0)


def test_geometry_matches_real_dimensions(model):
    d = mujoco.MjData(model)
    mujoco.mj_forward(model, d)
    s = hand.DEFAULT_HAND
    pos = lambda b: d.xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b)]
    np.testing.assert_allclose(pos("f1_knuckle"), [-0.025, 0, 0.0415], atol=1e-9)
    np.testing.assert_allclose(pos("f2_knuckle"), [0.025, 0, 0.0415], atol=1e-9)
    np.testing.assert_allclose(pos("f3_medial"), [0, -0.05, 0.0754], atol=1e-9)
    np.testing.assert_allclose(pos("f1_medial"), [-0.025, 0.05, 0.0754], atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(pos("f1_distal") - pos("f1_medial")), s.medial_length, atol=1e-9)
    # fingers point along the approach axis (+z) when open
    tip = d.site_xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "f3_tip")]
    assert tip[2] == pytest.approx(0.0754 + s.medial_length + s.distal_length - s.distal_radius, abs=1e-9)


def test_ranges(model):
    deg = lambda j: np.rad2deg(model.jnt_range[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j)])
    for f in hand.FINGERS:
        np.testing.assert_allclose(deg(f"{f}_medial"), [0, 140], atol=1e-3)
        np.testing.assert_allclose(deg(f"{f}_distal"), [0, 48], atol=1e-3)
    np.testing.assert_allclose(deg("f1_spread"), [0, 180], atol=1e-3)
    np.testing.assert_allclose(model.actuator_gear[:, 0], [2.0, 2.0, 2.0, 1.0])
    np.testing.assert_allclose(model.actuator_ctrlrange, [[-1, 1]] * 4)


def _qpos(m, d, j):
    return d.qpos[m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)]]


def test_closing_coupling_and_mirrored_spread(model):
    """Full flexion torque closes every finger within about a second, the tip at 1/3 of the medial angle."""
    d = mujoco.MjData(model)
    d.ctrl[:] = [1.0, 1.0, 1.0, 0.5]
    angles = []
    for _ in range(500):  # 1 s
        mujoco.mj_step(model, d)
        angles.append(_qpos(model, d, "f3_medial"))
    for f in hand.FINGERS:
        med, dist = _qpos(model, d, f"{f}_medial"), _qpos(model, d, f"{f}_distal")
        assert med == pytest.approx(np.deg2rad(140), abs=np.deg2rad(3)), f
        assert dist == pytest.approx(med / 3, abs=np.deg2rad(1.5)), f
    assert _qpos(model, d, "f2_spread") == pytest.approx(_qpos(model, d, "f1_spread"), abs=np.deg2rad(1))
    assert _qpos(model, d, "f1_spread") > np.deg2rad(20)
    # closing takes a realistic fraction of a second, not a single step
    assert angles[25] < np.deg2rad(100)
    # spread symmetric: fingers 1 and 2 stay mirror images about x = 0
    tips = [d.site_xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"{f}_tip")] for f in ("f1", "f2")]
    np.testing.assert_allclose(tips[0] * [-1, 1, 1], tips[1], atol=2e-3)
