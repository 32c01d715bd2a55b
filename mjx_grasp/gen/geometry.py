"""Convex hulls and primitive solids as trimesh meshes, for building objects (metres, build or object frame).

Meshes come out closed, wound outward and in a canonical vertex/face order, so that generated assets do not
depend on the order in which qhull reports facets.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import trimesh
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, HalfspaceIntersection

from mjx_grasp.math import quat_to_mat_np, quat_z_to_np
from mjx_grasp.objects import Piece


def area_matched_radius(r: float, n: int) -> float:
    """Vertex radius of a regular n-gon whose area equals that of a circle of radius r (so volume is kept)."""
    return r * np.sqrt(2.0 * np.pi / (n * np.sin(2.0 * np.pi / n)))


def ngon(r: float, n: int, phase: float = 0.0) -> np.ndarray:
    """[n, 2] vertices of a regular n-gon of vertex radius r."""
    a = phase + 2.0 * np.pi * np.arange(n) / n
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=1)


def ring(r: float, n: int, coord: float, axis: int, phase: float = 0.0) -> np.ndarray:
    """[n, 3] n-gon of vertex radius r in the plane normal to `axis` at `coord` along it."""
    xy = ngon(r, n, phase)
    out = np.zeros((n, 3))
    others = [i for i in range(3) if i != axis]
    out[:, others[0]] = xy[:, 0]
    out[:, others[1]] = xy[:, 1]
    out[:, axis] = coord
    return out


def hull_vertices(points: np.ndarray) -> np.ndarray:
    """The extreme points of `points` (convex hull vertices), in their original order."""
    hull = ConvexHull(points)
    return np.ascontiguousarray(points[np.sort(hull.vertices)], dtype=np.float64)


def hull_mesh(points: np.ndarray) -> trimesh.Trimesh:
    """Closed convex trimesh of the hull of `points`, outward normals, in a canonical vertex/face order.

    Canonical order (vertices by input index, faces rotated to start at their smallest index, rows sorted) so the
    generated arrays do not depend on the order qhull happens to emit facets in.
    """
    points = np.asarray(points, dtype=np.float64)
    hull = ConvexHull(points)
    faces = hull.simplices.copy()
    tri = points[faces]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    inward = np.einsum("ij,ij->i", normals, hull.equations[:, :3]) < 0
    faces[inward] = faces[inward][:, ::-1]
    used = np.unique(faces)
    remap = np.full(len(points), -1)
    remap[used] = np.arange(len(used))
    faces = remap[faces]
    faces = np.stack([np.roll(f, -int(np.argmin(f))) for f in faces])
    faces = faces[np.lexsort(faces.T[::-1])]
    mesh = trimesh.Trimesh(vertices=points[used], faces=faces, process=False)
    if not mesh.is_watertight or mesh.volume <= 0:  # pragma: no cover - qhull output is closed
        raise RuntimeError("convex hull is not a closed volume")
    return mesh


def translate(mesh: trimesh.Trimesh, t: np.ndarray) -> trimesh.Trimesh:
    """A copy of `mesh` moved by `t [3]` m."""
    return trimesh.Trimesh(vertices=mesh.vertices + np.asarray(t)[None, :], faces=mesh.faces.copy(), process=False)


def capsule_mesh(radius: float, p0: np.ndarray, p1: np.ndarray, count: tuple[int, int] = (32, 16)) -> trimesh.Trimesh:
    """Closed polygonal capsule between segment end points p0, p1 (used for mass and visuals)."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    d = p1 - p0
    m = trimesh.creation.capsule(height=float(np.linalg.norm(d)), radius=radius, count=list(count))
    tf = np.eye(4)
    tf[:3, :3] = quat_to_mat_np(quat_z_to_np(d))
    tf[:3, 3] = 0.5 * (p0 + p1)
    m.apply_transform(tf)
    return trimesh.Trimesh(vertices=m.vertices, faces=m.faces, process=False)


def box_mesh(lo: Sequence[float], hi: Sequence[float]) -> trimesh.Trimesh:
    """Closed axis-aligned box between corners `lo` and `hi` [3] m."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    m = trimesh.creation.box(extents=hi - lo)
    return translate(m, 0.5 * (lo + hi))


def convex_intersection(a: trimesh.Trimesh, b: trimesh.Trimesh) -> trimesh.Trimesh | None:
    """Exact intersection of two convex solids (halfspace intersection); None if it has no volume."""
    hs = np.vstack([ConvexHull(a.vertices).equations, ConvexHull(b.vertices).equations])  # n.x + c <= 0 inside
    norms = np.linalg.norm(hs[:, :3], axis=1)
    # Chebyshev centre: the deepest interior point, needed as HalfspaceIntersection's seed.
    res = linprog(
        c=[0.0, 0.0, 0.0, -1.0],
        A_ub=np.hstack([hs[:, :3], norms[:, None]]),
        b_ub=-hs[:, 3],
        bounds=[(None, None)] * 3 + [(0.0, None)],
        method="highs",
    )
    if not res.success or res.x[3] < 1e-6:  # touching or disjoint: no volume worth counting
        return None
    pts = HalfspaceIntersection(hs, res.x[:3]).intersections
    return hull_mesh(pts)


def inside_convex(mesh: trimesh.Trimesh, pts: np.ndarray, eps: float = 1e-7) -> np.ndarray:
    """[N] bool: points inside or on the boundary of a convex mesh."""
    eq = ConvexHull(mesh.vertices).equations
    return (pts @ eq[:, :3].T + eq[:, 3]).max(axis=1) <= eps


def piece_signed_distance(p: Piece, pts: np.ndarray) -> np.ndarray:
    """[N] signed distance (m, negative inside) from points ``pts [N, 3]`` (object frame) to a collision piece.

    Exact for capsules, boxes and spheres; for mesh pieces the largest distance to a face plane, which is exact
    inside and a lower bound outside (exact where the nearest feature is a face).
    """
    pts = np.asarray(pts, float)
    if p.kind == "mesh":
        eq = ConvexHull(p.vertices).equations
        return (pts @ eq[:, :3].T + eq[:, 3]).max(axis=1)
    local = (pts - p.pos) @ quat_to_mat_np(p.quat)
    if p.kind == "capsule":
        r, hl = p.size
        axis_pt = np.zeros_like(local)
        axis_pt[:, 2] = np.clip(local[:, 2], -hl, hl)
        return np.linalg.norm(local - axis_pt, axis=1) - r
    if p.kind == "box":
        q = np.abs(local) - p.size
        return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)
    if p.kind == "sphere":
        return np.linalg.norm(local, axis=1) - p.size[0]
    raise ValueError(f"unknown piece kind {p.kind!r}")
