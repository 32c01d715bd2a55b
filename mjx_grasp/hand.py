"""The BarrettHand (BH-282) as an MJCF built from primitives: `HandSpec` (its constants), `mjcf` (fragments for
the scene), `standalone_xml`. No public MJCF of the hand exists, so this module is the source of truth
(`python -m mjx_grasp.hand --out assets/hand` writes a viewing copy; a test checks it is current).

Units: m, kg, rad, N m. Hand frame = the palm's base frame = world frame (the base is welded at the origin): +z
the approach direction, fingers 1 and 2 on the +y side, finger 3 on -y. The site `palm`, on the palm's contact
surface with the hand frame's axes, is the palm frame of the contact forces. Actions in [-1, 1] scale each
motor's torque limit (its gear). The figures and their sources: docs/paper.md, "Hand"; the modelling choices
(coupling without the breakaway clutch, motor dynamics, capsules): docs/physics.md, "The hand model".
"""

from __future__ import annotations

import dataclasses

import numpy as np

FINGERS: tuple[str, ...] = ("f1", "f2", "f3")
LINKS: tuple[str, ...] = ("knuckle", "medial", "distal")
# The 9 sensing links, in the order of the contact-force observation ([9, 3]).
SENSING_LINKS: tuple[str, ...] = tuple(f"{f}_{l}" for f in FINGERS for l in LINKS)
# The 4 observed / actuated DOF, in the order of actions and of the joint part of the observation.
ACTUATED_JOINTS: tuple[str, ...] = ("f1_medial", "f2_medial", "f3_medial", "f1_spread")
FINGERTIP_SITES: tuple[str, ...] = tuple(f"{f}_tip" for f in FINGERS)
PALM_SITE = "palm"
PALM_GEOM = "palm"
HAND_GEOMS: tuple[str, ...] = (PALM_GEOM,) + SENSING_LINKS


@dataclasses.dataclass(frozen=True)
class HandSpec:
    """Physical constants of the hand (SI units, hand frame). Defaults: BH-282 figures (docs/paper.md, "Hand")."""

    spread_pivot_x: float = 0.025      # m, |x| of the spread pivots of fingers 1 and 2
    spread_pivot_z: float = 0.0415     # m
    knuckle_out: float = 0.050         # m, pivot -> flexion joint, outward
    knuckle_up: float = 0.0339         # m, pivot -> flexion joint, along +z
    medial_length: float = 0.0699      # m, flexion joint -> distal joint
    distal_length: float = 0.050       # m, distal joint -> fingertip end
    knuckle_mass: float = 0.141        # kg
    medial_mass: float = 0.062         # kg
    distal_mass: float = 0.041         # kg
    knuckle_radius: float = 0.013      # m, capsule radii (the real links are about 25 mm wide)
    medial_radius: float = 0.0125
    distal_radius: float = 0.011
    palm_half: tuple[float, float, float] = (0.045, 0.050, 0.0375)  # m, palm box half extents
    flex_range_deg: float = 140.0
    distal_range_deg: float = 48.0
    spread_range_deg: float = 180.0
    distal_ratio: float = 1.0 / 3.0    # distal angle / medial angle (125 : 375)
    flex_torque: float = 2.0           # N m at |action| = 1
    spread_torque: float = 1.0         # N m at |action| = 1
    armature: float = 0.01             # kg m^2, reflected motor inertia
    flex_damping: float = 0.5          # N m s / rad
    spread_damping: float = 0.5        # N m s / rad

    @property
    def palm_top(self) -> float:
        """z of the palm's contact surface (m, hand frame)."""
        return 2.0 * self.palm_half[2]

    @property
    def flex_joint_z(self) -> float:
        return self.spread_pivot_z + self.knuckle_up


DEFAULT_HAND = HandSpec()


def _f(*xs: float) -> str:
    return " ".join(f"{x:.6g}" for x in xs)


def _finger_xml(s: HandSpec, finger: str) -> str:
    """One finger, from its knuckle body down to the fingertip site.

    Local frame of every finger body: +y points outward (away from the palm centre), +x is the flexion
    axis, so a positive flexion angle swings the finger's +z towards -y, i.e. closes it onto the palm axis.
    """
    if finger == "f1":
        pos, quat, spread_axis = (-s.spread_pivot_x, 0.0, s.spread_pivot_z), (1, 0, 0, 0), (0, 0, 1)
    elif finger == "f2":
        pos, quat, spread_axis = (s.spread_pivot_x, 0.0, s.spread_pivot_z), (1, 0, 0, 0), (0, 0, -1)
    else:  # finger 3: fixed knuckle, opposite fingers 1 and 2 (rotated 180 deg about z)
        pos, quat, spread_axis = (0.0, 0.0, s.spread_pivot_z), (0, 0, 0, 1), None
    spread = ""
    if spread_axis is not None:
        spread = (
            f'<joint name="{finger}_spread" axis="{_f(*spread_axis)}" range="0 {np.deg2rad(s.spread_range_deg):.6g}" '
            f'armature="{s.armature:.6g}" damping="{s.spread_damping:.6g}"/>'
        )
    flex_range = np.deg2rad(s.flex_range_deg)
    dist_range = np.deg2rad(s.distal_range_deg)
    return f"""
      <body name="{finger}_knuckle" pos="{_f(*pos)}" quat="{_f(*quat)}">
        {spread}
        <geom name="{finger}_knuckle" type="capsule" fromto="0 0 0 0 {s.knuckle_out:.6g} {s.knuckle_up:.6g}"
              size="{s.knuckle_radius:.6g}" mass="{s.knuckle_mass:.6g}" class="hand"/>
        <body name="{finger}_medial" pos="0 {s.knuckle_out:.6g} {s.knuckle_up:.6g}">
          <joint name="{finger}_medial" axis="1 0 0" range="0 {flex_range:.6g}"
                 armature="{s.armature:.6g}" damping="{s.flex_damping:.6g}"/>
          <geom name="{finger}_medial" type="capsule" fromto="0 0 0 0 0 {s.medial_length:.6g}"
                size="{s.medial_radius:.6g}" mass="{s.medial_mass:.6g}" class="hand"/>
          <body name="{finger}_distal" pos="0 0 {s.medial_length:.6g}">
            <joint name="{finger}_distal" axis="1 0 0" range="0 {dist_range:.6g}"
                   armature="{s.armature / 10:.6g}" damping="{s.flex_damping / 10:.6g}"/>
            <geom name="{finger}_distal" type="capsule" fromto="0 0 0 0 0 {s.distal_length - s.distal_radius:.6g}"
                  size="{s.distal_radius:.6g}" mass="{s.distal_mass:.6g}" class="hand"/>
            <site name="{finger}_tip" pos="0 0 {s.distal_length - s.distal_radius:.6g}" size="0.004"/>
          </body>
        </body>
      </body>"""


@dataclasses.dataclass(frozen=True)
class HandMJCF:
    """MJCF fragments of the hand, to be placed in the scene's sections."""

    default: str     # inside <default>
    body: str        # inside <worldbody>
    equality: str    # inside <equality>
    actuator: str    # inside <actuator>


def mjcf(spec: HandSpec = DEFAULT_HAND) -> HandMJCF:
    """The hand's MJCF fragments. The base body ``hand`` has no joint: it is welded to the world."""
    px, py, pz = spec.palm_half
    fingers = "".join(_finger_xml(spec, f) for f in FINGERS)
    body = f"""
    <body name="hand" pos="0 0 0">
      <geom name="{PALM_GEOM}" type="box" pos="0 0 {pz:.6g}" size="{_f(px, py, pz)}" mass="0.6" class="hand"/>
      <site name="{PALM_SITE}" pos="0 0 {spec.palm_top:.6g}" size="0.005"/>{fingers}
    </body>"""
    default = '<default class="hand"><geom contype="0" conaffinity="0" group="2" rgba="0.35 0.35 0.4 1"/></default>'
    r = spec.distal_ratio
    equality = "\n".join(
        ['<joint name="spread_mirror" joint1="f2_spread" joint2="f1_spread" polycoef="0 1 0 0 0"/>']
        + [
            f'<joint name="{f}_coupling" joint1="{f}_distal" joint2="{f}_medial" polycoef="0 {r:.8g} 0 0 0"/>'
            for f in FINGERS
        ]
    )
    actuator = "\n".join(
        [
            f'<motor name="{f}_flex" joint="{f}_medial" gear="{spec.flex_torque:.6g}" ctrlrange="-1 1" ctrllimited="true"/>'
            for f in FINGERS
        ]
        + [f'<motor name="spread" joint="f1_spread" gear="{spec.spread_torque:.6g}" ctrlrange="-1 1" ctrllimited="true"/>']
    )
    return HandMJCF(default=default, body=body, equality=equality, actuator=actuator)


def standalone_xml(spec: HandSpec = DEFAULT_HAND) -> str:
    """A complete MJCF file of the hand alone (gravity off), for viewing and for tests."""
    m = mjcf(spec)
    return f"""<mujoco model="barrett_hand">
  <!-- Generated by `python -m mjx_grasp.hand`; edit mjx_grasp/hand.py instead. -->
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" gravity="0 0 0"/>
  <default>{m.default}</default>
  <worldbody>{m.body}
  </worldbody>
  <equality>
{m.equality}
  </equality>
  <actuator>
{m.actuator}
  </actuator>
</mujoco>
"""


if __name__ == "__main__":   # `python -m mjx_grasp.hand`: write the standalone copy
    from mjx_grasp.gen import hand_cli

    hand_cli.main()
