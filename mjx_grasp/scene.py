"""One MuJoCo model of the BarrettHand and one object: `SceneConfig`, `scene_xml`, `build`, and its static ids
(`index`). SI units; world frame = hand frame (the hand is welded at the origin; the object's free joint starts
there and reset places it).

The settings (gravity off, explicit hand-object pairs only, Newton 2 / 4, pyramidal cones, `eulerdamp` off), the
per-object physics step (`VALIDATED_TIMESTEP`) and broad-phase cull (`VALIDATED_MAX_PAIRS`), and the
measurements that chose them: docs/physics.md, "The scene".
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from mjx_grasp import hand as hand_lib
from mjx_grasp import objects as objects_lib

OBJECT_BODY = "object"
PALM_PLANE = "palm_plane"   # the plane geom of SceneConfig(palm_collision="plane")


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """Physics settings of the scene (SI units)."""

    timestep: float = 0.0              # s, physics step; 0 takes the object's VALIDATED_TIMESTEP (2 ms if none)
    solver_iterations: int = 2
    ls_iterations: int = 4
    solver: str = "Newton"             # "Newton" | "CG"
    integrator: str = "Euler"          # MJX: Euler | RK4 | implicitfast
    cone: str = "pyramidal"
    eulerdamp: bool = False
    margin: float = 0.0                # m, contact margin of every pair
    torsional_friction: float = 0.005  # condim 3 ignores these two; kept for a condim 4/6 variant
    rolling_friction: float = 0.0001
    # What the object collides with at the palm: "box" (the palm box, as shipped) or "plane" (a half-space at
    # the palm's contact surface: MJX's cheapest collisions, but it also stops what would pass beside the palm;
    # a speed-lever candidate measured by benchmarks/physics_ablation.py and benchmarks/solver_fidelity.py).
    palm_collision: str = "box"
    # Congruent mesh pieces share one mesh asset (`objects.mjcf`): same surfaces, fewer MJX collision groups.
    share_meshes: bool = True
    # MJX broad phase (broadphase.py): collide at most this many pairs of each collision group, the closest by a
    # segment-aware distance bound; 0 collides every pair; -1 takes the object's value in VALIDATED_MAX_PAIRS
    # (every pair for objects not in it). Exact while the env's metrics["broadphase_overflow"] stays 0.
    max_pairs: int = -1


# Broad-phase cull (SceneConfig.max_pairs) of the objects with large collision groups, where it was measured to
# change no outcome (docs/physics.md, "The broad-phase cull").
VALIDATED_MAX_PAIRS: dict[str, int] = {"donut": 32, "tape": 48}


# Physics step (s) of the objects where a step above 2 ms was measured to keep the outcomes (docs/physics.md, "The
# physics step"; results/fidelity/substeps_test_T1000.md, rerun on the issue-21 objects and sets): 5 ms for four
# objects, 2.5 ms for the tape (its 3.33 and 5 ms flip more outcomes than the 2/4 solver does). Any other object
# keeps 2 ms.
DEFAULT_TIMESTEP = 0.002
VALIDATED_TIMESTEP: dict[str, float] = {"donut": 0.005, "bottle": 0.005, "hammer": 0.005, "drill": 0.005,
                                        "tape": 0.0025}


def resolved_timestep(name: str, cfg: SceneConfig) -> float:
    """The physics step (s) that ``cfg`` gives object ``name``'s scene."""
    if cfg.timestep < 0:
        raise ValueError(f"timestep must be 0 (validated per object) or > 0 s, got {cfg.timestep}")
    return VALIDATED_TIMESTEP.get(name, DEFAULT_TIMESTEP) if cfg.timestep == 0 else cfg.timestep


def resolved_max_pairs(name: str, cfg: SceneConfig) -> int:
    """The cull (pairs a collision group; 0: every pair) that ``cfg`` gives object ``name``'s scene."""
    if cfg.max_pairs < -1:
        raise ValueError(f"max_pairs must be -1 (validated per object), 0 (every pair) or K > 0, got {cfg.max_pairs}")
    return VALIDATED_MAX_PAIRS.get(name, 0) if cfg.max_pairs == -1 else cfg.max_pairs


def scene_xml(obj: "objects_lib.ObjectModel", cfg: SceneConfig = SceneConfig(),
              hand: hand_lib.HandSpec = hand_lib.DEFAULT_HAND) -> str:
    """MJCF of hand + object. The object's free joint starts at the origin; reset places it."""
    h = hand_lib.mjcf(hand)
    if cfg.palm_collision not in ("box", "plane"):
        raise ValueError(f"palm_collision must be 'box' or 'plane', got {cfg.palm_collision!r}")
    hand_body, targets = h.body, list(hand_lib.HAND_GEOMS)
    if cfg.palm_collision == "plane":
        anchor = f'<site name="{hand_lib.PALM_SITE}"'
        plane = (f'<geom name="{PALM_PLANE}" type="plane" pos="0 0 {hand.palm_top:.6g}" size="0.06 0.06 0.01" '
                 f'class="hand"/>\n      ')
        hand_body = hand_body.replace(anchor, plane + anchor, 1)
        targets = [PALM_PLANE if g == hand_lib.PALM_GEOM else g for g in targets]
    asset_xml, body_xml = objects_lib.mjcf(obj, body_name=OBJECT_BODY, share_meshes=cfg.share_meshes)
    mu = obj.friction
    pairs = "\n".join(
        f'<pair geom1="{OBJECT_BODY}_{p.name}" geom2="{g}" condim="3" margin="{cfg.margin:.6g}" '
        f'friction="{mu:.6g} {mu:.6g} {cfg.torsional_friction:.6g} {cfg.rolling_friction:.6g} {cfg.rolling_friction:.6g}"/>'
        for p in obj.pieces
        for g in targets
    )
    flag = '<flag eulerdamp="disable"/>' if not cfg.eulerdamp else ""
    k = resolved_max_pairs(obj.name, cfg)
    custom = f'<custom><numeric name="max_geom_pairs" data="{k}"/></custom>' if k else ""
    return f"""<mujoco model="barrett_{obj.name}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{resolved_timestep(obj.name, cfg):.12g}" gravity="0 0 0" iterations="{cfg.solver_iterations}"
          ls_iterations="{cfg.ls_iterations}" solver="{cfg.solver}" integrator="{cfg.integrator}" cone="{cfg.cone}">
    {flag}
  </option>
  {custom}
  <default>{h.default}</default>
  <asset>{asset_xml}</asset>
  <worldbody>{hand_body}
    {body_xml}
  </worldbody>
  <contact>
{pairs}
  </contact>
  <equality>
{h.equality}
  </equality>
  <actuator>
{h.actuator}
  </actuator>
</mujoco>
"""


def build(obj: "objects_lib.ObjectModel | str", cfg: SceneConfig = SceneConfig(),
          hand: hand_lib.HandSpec = hand_lib.DEFAULT_HAND) -> mujoco.MjModel:
    """Compile hand + object into a MuJoCo model. ``obj`` is an ObjectModel or a built-in object's name."""
    if isinstance(obj, str):
        obj = objects_lib.load(obj)
    return compile_xml(scene_xml(obj, cfg, hand))


def compile_xml(xml: str) -> mujoco.MjModel:
    """A scene's MJCF (`scene_xml`) compiled into a MuJoCo model."""
    return mujoco.MjModel.from_xml_string(xml)


@dataclasses.dataclass(frozen=True)
class SceneIndex:
    """Static ids into a compiled scene (numpy, host side)."""

    object_body: int
    object_qpos: int                   # address of the free joint's 7 qpos (pos, quat wxyz)
    object_qvel: int                   # address of its 6 qvel (linear world, angular body frame)
    palm_site: int
    tip_sites: np.ndarray              # [3]
    actuated_qpos: np.ndarray          # [4] qpos addresses of f1/f2/f3 medial + f1 spread
    spread_qpos: np.ndarray            # [2] qpos addresses of f1/f2 spread
    geom_link: np.ndarray              # [ngeom] sensing-link index 0..8 of each geom, -1 for others
    hand_qpos: np.ndarray              # [8] qpos addresses of all hand joints


def index(m: mujoco.MjModel) -> SceneIndex:
    """The ids the env reads from a scene built by `build`; raises if a hand joint or sensing geom is missing."""
    def jid(name: str) -> int:
        i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
        if i < 0:
            raise ValueError(f"joint {name!r} missing from the scene")
        return int(m.jnt_qposadr[i])

    obj_joint = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{OBJECT_BODY}_free")
    geom_link = -np.ones(m.ngeom, np.int32)
    for k, name in enumerate(hand_lib.SENSING_LINKS):
        g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)
        if g < 0:
            raise ValueError(f"sensing-link geom {name!r} missing from the scene")
        geom_link[g] = k
    hand_joints = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(m.njnt) if j != obj_joint]
    return SceneIndex(
        object_body=mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, OBJECT_BODY),
        object_qpos=int(m.jnt_qposadr[obj_joint]),
        object_qvel=int(m.jnt_dofadr[obj_joint]),
        palm_site=mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, hand_lib.PALM_SITE),
        tip_sites=np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, s) for s in hand_lib.FINGERTIP_SITES]),
        actuated_qpos=np.array([jid(j) for j in hand_lib.ACTUATED_JOINTS]),
        spread_qpos=np.array([jid("f1_spread"), jid("f2_spread")]),
        geom_link=geom_link,
        hand_qpos=np.array([jid(j) for j in hand_joints]),
    )
