"""Graspable regions of the five objects: where a grasp planner puts the hand, and with what pre-shape.

A region says how the pre-grasp generator draws a candidate (`pregrasp_generator`): on which part of the
surface, with which roll and spread, how far from the surface, and which of the object's pieces the closing
fingers must end on (the reach check's region rule). Regions are drawn in proportion to their weights, so the
mix of a set is a choice, not an accident of surface area. The drill's, hammer's, tape's and bottle's weights are
calibrated so that the sets' P>0.5 and CT land near the paper's figures (docs/assets.md, section 7); the donut's
are the first, planner-like choice. Object frame (origin at the COM, metres, degrees
where named so); the regions are built from the object's own pieces, by name, so they follow the recipes.
Why these regions, rolls and spreads: docs/assets.md, "Objects and pre-grasps like the paper's (issue 21)".
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mjx_grasp.math import quat_to_mat_np
from mjx_grasp.objects import ObjectModel, Piece

KINDS = ("surface", "through_hole", "face")
ROLLS = ("any", "align_x", "align_y")


@dataclasses.dataclass(frozen=True)
class Region:
    """One graspable region of an object (object frame; m, degrees where named so).

    kind "surface": the palm faces a point of the visual surface drawn on the region's triangles (those nearest
    one of ``pieces``, inside ``band`` along ``axis``, with the normal rules below), approach = -normal tilted by
    up to ``max_tilt_deg``, the palm ``standoff`` before the surface. kind "through_hole" (rings; ``axis`` = the
    ring's axis): the palm faces the ring face-on, offset so that finger 3's open medial link lies on the hole's
    centre (+ ``lateral_x/y``). kind "face" (rings): face-on, the ring's centre at ``lateral_x/y`` in the palm frame.

    Roll "any": uniform; "align_x" / "align_y": the hand's x axis (the line of fingers 1 and 2; fingers close
    across it) / its y axis (from finger 3 to fingers 1 and 2) along ``axis`` projected on the palm plane,
    within +-``psi_deg``, either way round.
    """

    name: str
    weight: float
    kind: str
    pieces: tuple[str, ...]                         # the region's own pieces; () = every piece
    spread_deg: tuple[float, float]
    roll: str = "any"
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    psi_deg: float = 0.0
    max_tilt_deg: float = 20.0
    standoff: tuple[float, float] = (0.003, 0.030)  # m, palm site to the surface along the approach
    band: tuple[float, float] | None = None         # m, surface: triangle centroids' coordinate along axis
    normal_dot: tuple[float, float] = (-1.0, 1.0)   # surface: range of (outward normal . axis)
    radial_out: float | None = None                 # surface: least (normal . outward radial direction)
    lateral_x: tuple[float, float] = (0.0, 0.0)     # m, through_hole / face: offset in the palm's x
    lateral_y: tuple[float, float] = (0.0, 0.0)     # m, ... and y

    def __post_init__(self) -> None:
        if self.kind not in KINDS or self.roll not in ROLLS or self.weight <= 0:
            raise ValueError(f"region {self.name}: bad kind {self.kind!r}, roll {self.roll!r} or weight "
                             f"{self.weight}")


def piece_extent(p: Piece, axis: np.ndarray) -> tuple[float, float]:
    """(lo, hi) m: the piece's extent along the unit ``axis`` (object frame)."""
    if p.kind == "mesh":
        c = p.vertices @ axis
        return float(c.min()), float(c.max())
    rot = quat_to_mat_np(p.quat)
    if p.kind == "box":
        half = float(np.abs(rot.T @ axis) @ p.size)
    elif p.kind == "capsule":
        half = abs(float(rot[:, 2] @ axis)) * p.size[1] + p.size[0]
    else:                                    # sphere
        half = float(p.size[0])
    c = float(p.pos @ axis)
    return c - half, c + half


def _extent(obj: ObjectModel, name: str, axis) -> tuple[float, float]:
    piece = {p.name: p for p in obj.pieces}[name]
    return piece_extent(piece, np.asarray(axis, float))


X, Z = (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)


def _bottle(obj: ObjectModel) -> tuple[Region, ...]:
    b0, b1 = _extent(obj, "body", Z)
    side = (-0.3, 0.3)
    return (
        # wrap grasps: the body between finger 3 and fingers 1/2, which needs the roll aligned and the spread small
        Region("body_side", 0.38, "surface", ("body",), (0.0, 15.0), "align_x", Z, psi_deg=10.0,
               band=(b0 + 0.03, b1 - 0.02), normal_dot=side),
        Region("neck_side", 0.10, "surface", ("neck",), (0.0, 45.0), "align_x", Z, psi_deg=30.0,
               normal_dot=side),
        Region("shoulder", 0.32, "surface", ("shoulder",), (0.0, 30.0), "align_x", Z, psi_deg=30.0),
        # onto the cap from above / the bottom from below: the fingers close around the neck / the body's foot
        Region("top", 0.10, "surface", ("neck", "shoulder"), (30.0, 90.0), normal_dot=(0.9, 1.0)),
        Region("bottom", 0.10, "surface", ("body",), (30.0, 90.0), normal_dot=(-1.0, -0.9)),
    )


def _hammer(obj: ObjectModel) -> tuple[Region, ...]:
    h0, _ = _extent(obj, "handle", X)
    head0, _ = _extent(obj, "head", X)
    side = (-0.5, 0.5)
    return (
        # power grasps of the grip half of the handle (x runs from the grip end towards the head)
        Region("handle", 0.10, "surface", ("handle",), (0.0, 15.0), "align_x", X, psi_deg=20.0,
               band=(h0, 0.5 * (h0 + head0)), normal_dot=side),
        Region("head", 0.80, "surface", ("head", "face", "peen"), (0.0, 90.0)),
        Region("neck", 0.10, "surface", ("handle", "head"), (0.0, 30.0), "align_x", X, psi_deg=30.0,
               band=(head0 - 0.05, head0), normal_dot=side),
    )


def _drill(obj: ObjectModel) -> tuple[Region, ...]:
    return (
        # the vertical grip (z), wrapped like a handle
        Region("grip", 0.10, "surface", ("handle",), (0.0, 15.0), "align_x", Z, psi_deg=15.0, max_tilt_deg=10.0,
               normal_dot=(-0.5, 0.5)),
        # onto the motor body from above, fingers closing across the chuck axis (x)
        Region("body_top", 0.30, "surface", ("body",), (0.0, 30.0), "align_x", X, psi_deg=20.0,
               normal_dot=(0.5, 1.0)),
        Region("battery", 0.20, "surface", ("battery",), (0.0, 90.0)),
        Region("chuck", 0.40, "surface", ("chuck", "body"), (0.0, 30.0), "align_x", X, psi_deg=20.0,
               normal_dot=(-0.5, 0.5)),
    )


def _ring(obj: ObjectModel, weights: tuple[float, float, float]) -> tuple[Region, ...]:
    w_hole, w_rim, w_face = weights
    return (
        # finger 3 through the hole, fingers 1 and 2 outside the ring: they pinch the tube
        Region("through_hole", w_hole, "through_hole", (), (0.0, 30.0), max_tilt_deg=10.0,
               standoff=(0.005, 0.035), lateral_x=(-0.005, 0.005), lateral_y=(-0.005, 0.005)),
        # onto the outer rim, finger 3 on one face and fingers 1/2 on the other (the hand's y along the axis);
        # with the hand's x along the axis the 100 mm ring cannot fit the 75 mm open finger gap
        Region("rim_edge", w_rim, "surface", (), (0.0, 30.0), "align_y", Z, psi_deg=20.0, radial_out=0.7),
        # face-on, the ring's centre moved towards fingers 1/2 so that finger 3 clears the outer rim; a wide
        # spread lets the fingers close over the rim from outside
        Region("face", w_face, "face", (), (45.0, 90.0), max_tilt_deg=15.0, standoff=(0.003, 0.020),
               lateral_x=(-0.005, 0.005), lateral_y=(0.005, 0.025)),
    )


def for_object(obj: ObjectModel) -> tuple[Region, ...]:
    """The graspable regions of ``obj``: the built-in objects' own, else one region covering the whole surface
    with any roll and a spread of 0-90 degrees (the generator before regions; e.g. a user's mesh)."""
    builders = {"bottle": _bottle, "hammer": _hammer, "drill": _drill,
                "donut": lambda o: _ring(o, (0.40, 0.35, 0.25)),
                "tape": lambda o: _ring(o, (0.20, 0.10, 0.70))}
    if obj.name in builders:
        try:
            return builders[obj.name](obj)
        except KeyError:     # a user's mesh of the same name: its pieces are not the recipe's
            pass
    return (Region("surface", 1.0, "surface", (), (0.0, 90.0)),)
