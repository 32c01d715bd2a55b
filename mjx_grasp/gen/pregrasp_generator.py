"""The pre-grasp generator: candidate palm poses drawn on the object's graspable regions, kept if they pass
the checks.

Each candidate is drawn on one region (`regions.Region`, chosen in proportion to the regions' weights), with
the region's pre-shape: a surface point or a ring placement, an approach, a roll, a standoff and a spread. It is
then checked, in this order, every rejection counted by reason, overall and per region:

1. geometry: the approach ray misses the object or first hits a piece outside the region;
2. intersection: the open hand penetrates the object by more than ``penetration_tol``. A pre-shape search comes
   first: the spread is halved up to ``preshape_halvings`` times, and a candidate that passes so is kept with
   the smaller spread (counted as ``preshape_adjusted``);
3. path: the open hand cannot come in straight along the approach;
4. reach, on the frozen-object closing (`SceneChecker.frozen_close`): finger 3 and finger 1 or 2 must both
   touch (``reach_opposition``; ``knuckle_only`` where they would only with the knuckle links counted), and on
   each side a touching link must touch one of the region's own pieces (``reach_region``; for a
   through-the-hole grasp, finger 3 on the tube's inside and fingers 1/2 on its outside).

Deterministic in ``seed``: every random draw comes from one numpy Generator, ten uniforms a candidate in a
fixed order and chunk size, and the checks are deterministic C MuJoCo. Poses in the object frame (metres,
quaternions w, x, y, z). Why this procedure: docs/assets.md, "Pre-grasps".
"""

from __future__ import annotations

import dataclasses
import time

import mujoco
import numpy as np
import trimesh

from mjx_grasp import objects as objects_lib
from mjx_grasp.gen import regions as regions_lib
from mjx_grasp.gen.geometry import piece_signed_distance
from mjx_grasp.gen.scene_check import Closing, SceneChecker
from mjx_grasp.math import look_rotation_np, mat_to_quat_np, quat_to_mat_np
from mjx_grasp.pregrasps import (GENERATE_CMD, PENETRATION_TOL, TEST_FRACTION, PregraspSet, palm_facing,
                                 split_mask)

REASONS = ("geometry", "intersection", "path", "knuckle_only", "reach_opposition", "reach_region")
# Uniform draws a candidate, in this order (part of what a seed means).
_U_REGION, _U_POINT, _U_A, _U_B, _U_TILT, _U_PHASE, _U_STANDOFF, _U_ROLL, _U_FLIP, _U_SPREAD = range(10)
N_UNIFORMS = 10
SAMPLE_MAX_EDGE = 0.01   # m: candidates are drawn on the visual mesh subdivided to edges no longer than this


def place_on_approach(vertices: np.ndarray, approach: np.ndarray, roll: np.ndarray, standoff: np.ndarray,
                      lateral: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Palm poses in the object frame that look at the COM along ``approach`` from ``standoff`` m off the surface.

    The palm site is put on the line through the object's COM (offset by ``lateral [N, 2]`` m in the palm's x/y),
    ``standoff`` metres before the object's farthest-out vertex along ``-approach``.
    Returns ``(palm_pos [N, 3], palm_quat [N, 4])``.
    """
    rot = look_rotation_np(approach, roll)
    z = rot[:, :, 2]
    extent = np.max(-(vertices @ z.T), axis=0)          # [N] how far the object reaches towards the palm
    pos = -z * (extent + standoff)[:, None]
    if lateral is not None:
        pos = pos + rot[:, :, 0] * lateral[:, :1] + rot[:, :, 1] * lateral[:, 1:2]
    return pos, mat_to_quat_np(rot)


def handmade(obj, n_roll: int = 2, standoff: float = 0.01) -> PregraspSet:
    """A small deterministic set: the palm faces the object from +-x, +-y and +z, at ``n_roll`` rolls each.

    For tests and demos only. Every 3rd pre-grasp is in the test split.
    """
    dirs = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0], [0, 0, -1.0]])
    approach = np.repeat(dirs, n_roll, axis=0)
    roll = np.tile(np.linspace(0.0, np.pi / 2, n_roll, endpoint=False), len(dirs))
    vertices = np.asarray(obj.visual.vertices)
    pos, quat = place_on_approach(vertices, approach, roll, np.full(len(roll), standoff))
    n = len(roll)
    return PregraspSet(
        object=obj.name,
        palm_pos=pos,
        palm_quat=quat,
        spread=np.full(n, np.deg2rad(30.0)),
        train=(np.arange(n) % 3) != 2,
        score=np.full(n, np.nan),
    )


@dataclasses.dataclass(frozen=True)
class GeneratorConfig:
    """Settings of `generate` (SI units). The regions (`regions.for_object`) carry the per-region pre-shapes."""

    penetration_tol: float = PENETRATION_TOL               # m, deepest allowed initial contact
    preshape_halvings: int = 3                             # spread halvings tried before an intersection rejects
    close_step_deg: float = 2.0                            # frozen closing's flexion step
    chunk: int = 256                                       # candidates drawn at a time (part of the seed's meaning)
    max_candidates: int = 20_000


def _first_hit(origins: np.ndarray, dirs: np.ndarray, tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance along each ray ``origins + t dirs`` ([R, 3], unit dirs) to its first triangle hit (inf: none),
    and that triangle's index (-1: none). Moller-Trumbore, vectorised over rays x triangles ``[F, 3, 3]``."""
    v0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    p = np.cross(dirs[:, None, :], e2[None])                       # [R, F, 3]
    det = np.einsum("fk,rfk->rf", e1, p)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = origins[:, None, :] - v0[None]
    u = np.einsum("rfk,rfk->rf", s, p) * inv
    q = np.cross(s, e1[None])
    v = np.einsum("rk,rfk->rf", dirs, q) * inv
    t = np.einsum("fk,rfk->rf", e2, q) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9)
    t = np.where(hit, t, np.inf)
    face = np.argmin(t, axis=1)
    dist = t[np.arange(len(t)), face]
    return dist, np.where(np.isfinite(dist), face, -1)


@dataclasses.dataclass(frozen=True, eq=False)
class _Surface:
    """The object's visual triangles, which piece each lies on, and which are hidden inside another piece."""

    tri: np.ndarray          # [F, 3, 3] m
    area: np.ndarray         # [F] m^2
    normal: np.ndarray       # [F, 3] outward
    centroid: np.ndarray     # [F, 3]
    piece: np.ndarray        # [F] index of the nearest piece
    exposed: np.ndarray      # [F] bool: not inside another piece (composite objects' inner faces are hidden)

    @classmethod
    def of(cls, obj, max_edge: float | None = None) -> "_Surface":
        """The visual mesh's triangles, subdivided to edges of at most ``max_edge`` m if given (so that bands
        and piece assignment see local triangles, not the long sides of a cylinder)."""
        mesh = obj.visual.to_trimesh()
        if max_edge is not None:
            v, f = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=max_edge)
            mesh = trimesh.Trimesh(vertices=v, faces=f, process=False)
        tri = np.asarray(mesh.triangles, np.float64)
        cen = tri.mean(axis=1)
        sd = np.stack([piece_signed_distance(p, cen) for p in obj.pieces], axis=1)      # [F, P]
        piece = np.argmin(np.abs(sd), axis=1)
        others = np.where(np.arange(len(obj.pieces))[None, :] == piece[:, None], np.inf, sd)
        return cls(tri=tri, area=np.asarray(mesh.area_faces, np.float64),
                   normal=np.asarray(mesh.face_normals, np.float64), centroid=cen, piece=piece,
                   exposed=others.min(axis=1) > -1e-3)


@dataclasses.dataclass(frozen=True, eq=False)
class _RegionSampler:
    """A region with what drawing from it needs: its triangles' CDF, its pieces' indices, the ring's radii."""

    region: regions_lib.Region
    faces: np.ndarray        # surface kind: candidate triangles
    cdf: np.ndarray          # their cumulative area share
    pieces: np.ndarray       # piece indices of the region ([] = all)
    ring: tuple[float, float, float]   # ring kinds: hole radius, outer radius, half width along the axis (m)

    @classmethod
    def of(cls, region: regions_lib.Region, obj, surf: _Surface) -> "_RegionSampler":
        """``surf``: the (subdivided) surface that candidates are drawn on."""
        names = [p.name for p in obj.pieces]
        unknown = set(region.pieces) - set(names)
        if unknown:
            raise ValueError(f"{obj.name}: region {region.name} names unknown pieces {sorted(unknown)}")
        pieces = np.array([names.index(n) for n in region.pieces], np.int64)
        axis = np.asarray(region.axis, float)
        axis = axis / np.linalg.norm(axis)
        v = obj.visual.vertices
        radial = np.linalg.norm(v - np.outer(v @ axis, axis), axis=1)
        along = v @ axis
        ring = (float(radial.min()), float(radial.max()), 0.5 * float(along.max() - along.min()))
        faces = np.zeros(0, np.int64)
        cdf = np.zeros(0)
        if region.kind == "surface":
            # hidden inner faces only matter for regions of named pieces (the composite recipes); a region of
            # every piece keeps all triangles (a user mesh's convex pieces overlap its one closed surface)
            sel = np.isin(surf.piece, pieces) & surf.exposed if len(pieces) else np.ones(len(surf.area), bool)
            nd = surf.normal @ axis
            sel &= (nd >= region.normal_dot[0]) & (nd <= region.normal_dot[1])
            if region.band is not None:
                c = surf.centroid @ axis
                sel &= (c >= region.band[0]) & (c <= region.band[1])
            if region.radial_out is not None:
                r = surf.centroid - np.outer(surf.centroid @ axis, axis)
                r /= np.maximum(np.linalg.norm(r, axis=1, keepdims=True), 1e-12)
                sel &= np.sum(surf.normal * r, axis=1) >= region.radial_out
            faces = np.flatnonzero(sel)
            if len(faces) == 0:
                raise ValueError(f"{obj.name}: region {region.name} selects no surface triangle")
            cdf = np.cumsum(surf.area[faces])
            cdf /= cdf[-1]
        return cls(region=region, faces=faces, cdf=cdf, pieces=pieces, ring=ring)


def _tilted(direction: np.ndarray, u_tilt: np.ndarray, u_phase: np.ndarray, max_deg: float) -> np.ndarray:
    """``direction [K, 3]`` tilted by an angle uniform on the spherical cap of ``max_deg``, about a random axis."""
    tilt_cos = 1.0 - u_tilt * (1.0 - np.cos(np.deg2rad(max_deg)))
    basis = look_rotation_np(direction, u_phase * 2.0 * np.pi)        # columns x, y, z = direction
    sin_t = np.sqrt(np.maximum(0.0, 1.0 - tilt_cos**2))
    out = tilt_cos[:, None] * basis[:, :, 2] + sin_t[:, None] * basis[:, :, 0]
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def _palm_rotation(region: regions_lib.Region, approach: np.ndarray, u_roll: np.ndarray,
                   u_flip: np.ndarray) -> np.ndarray:
    """[K, 3, 3] palm frames (columns x, y, z = approach) with the region's roll rule."""
    any_roll = look_rotation_np(approach, u_roll * 2.0 * np.pi)
    if region.roll == "any":
        return any_roll
    axis = np.asarray(region.axis, float) / np.linalg.norm(region.axis)
    perp = axis[None, :] - (approach @ axis)[:, None] * approach
    norm = np.linalg.norm(perp, axis=1)
    perp /= np.maximum(norm, 1e-12)[:, None]
    x0 = perp if region.roll == "align_x" else np.cross(perp, approach)     # align_y: y0 = perp
    psi = np.deg2rad(region.psi_deg) * (2.0 * u_roll - 1.0) + np.pi * (u_flip < 0.5)
    x = np.cos(psi)[:, None] * x0 + np.sin(psi)[:, None] * np.cross(approach, x0)
    rot = np.stack([x, np.cross(approach, x), approach], axis=-1)
    # an approach along the axis leaves no roll to align: any roll there
    return np.where((norm > 0.3)[:, None, None], rot, any_roll)


def _draw(sampler: _RegionSampler, u: np.ndarray, obj, surf: _Surface, rays: _Surface,
          checker: SceneChecker) -> dict:
    """Candidates of one region from uniforms ``u [K, N_UNIFORMS]``: palm poses, spreads and the geometry flag.

    Points are drawn on ``surf`` (subdivided), rays cast against ``rays`` (the visual mesh as stored)."""
    reg = sampler.region
    k = len(u)
    standoff = reg.standoff[0] + u[:, _U_STANDOFF] * (reg.standoff[1] - reg.standoff[0])
    spread = np.deg2rad(reg.spread_deg[0] + u[:, _U_SPREAD] * (reg.spread_deg[1] - reg.spread_deg[0]))
    if reg.kind == "surface":
        face = sampler.faces[np.minimum(np.searchsorted(sampler.cdf, u[:, _U_POINT]), len(sampler.faces) - 1)]
        su, v = np.sqrt(u[:, _U_A]), u[:, _U_B]
        tri = surf.tri[face]
        point = (1 - su)[:, None] * tri[:, 0] + (su * (1 - v))[:, None] * tri[:, 1] + (su * v)[:, None] * tri[:, 2]
        approach = _tilted(-surf.normal[face], u[:, _U_TILT], u[:, _U_PHASE], reg.max_tilt_deg)
        # cast a ray from outside the bounding sphere through the point: its first hit is what the palm faces
        far = 2.0 * obj.radius + 0.05
        origin = point - far * approach
        t, hit_face = _first_hit(origin, approach, rays.tri)
        ok = np.isfinite(t)
        if len(sampler.pieces):
            ok &= np.isin(rays.piece[np.maximum(hit_face, 0)], sampler.pieces)
        hit = origin + np.where(ok, t, far)[:, None] * approach
        rot = _palm_rotation(reg, approach, u[:, _U_ROLL], u[:, _U_FLIP])
        palm_pos = hit - standoff[:, None] * approach
    else:
        axis = np.asarray(reg.axis, float) / np.linalg.norm(reg.axis)
        sign = np.where(u[:, _U_FLIP] < 0.5, 1.0, -1.0)
        approach = _tilted(-sign[:, None] * axis[None, :], u[:, _U_TILT], u[:, _U_PHASE], reg.max_tilt_deg)
        rot = look_rotation_np(approach, u[:, _U_ROLL] * 2.0 * np.pi)
        lx = reg.lateral_x[0] + u[:, _U_A] * (reg.lateral_x[1] - reg.lateral_x[0])
        ly = reg.lateral_y[0] + u[:, _U_B] * (reg.lateral_y[1] - reg.lateral_y[0])
        if reg.kind == "through_hole":
            lx, ly = lx + checker.f3_xy[0], ly + checker.f3_xy[1]
        depth = standoff + sampler.ring[2]          # palm to the ring's mid-plane along the approach
        # the ring's centre (the origin) sits at (lx, ly, depth) in the palm frame
        palm_pos = -(lx[:, None] * rot[:, :, 0] + ly[:, None] * rot[:, :, 1] + depth[:, None] * rot[:, :, 2])
        ok = np.ones(k, bool)
    return {"palm_pos": palm_pos, "palm_quat": mat_to_quat_np(rot), "spread": spread, "ok": ok}


def reach_verdict(closing: Closing, sampler: _RegionSampler, obj_pos: np.ndarray,
                  obj_quat: np.ndarray) -> str | None:
    """Why a frozen closing fails the reach check (a key of REASONS), or None when it passes.

    Opposition: finger 3 and finger 1 or 2 touch by a moving link. Region: on each side a moving link touches
    one of the region's pieces (through the hole: finger 3 nearer the ring axis than the tube's centre line,
    fingers 1/2 farther out)."""
    md, any_link = closing.touching(), closing.touching(knuckles=True)
    if not (md[2] and (md[0] or md[1])):
        return "knuckle_only" if any_link[2] and (any_link[0] or any_link[1]) else "reach_opposition"
    ok = ~closing.knuckle
    if len(sampler.pieces):
        ok &= np.isin(closing.piece, sampler.pieces)
    side3, side12 = ok & (closing.finger == 2), ok & (closing.finger != 2)
    if sampler.region.kind == "through_hole":
        axis = np.asarray(sampler.region.axis, float) / np.linalg.norm(sampler.region.axis)
        local = (closing.pos - obj_pos) @ quat_to_mat_np(obj_quat[None])[0]       # into the object frame
        radial = np.linalg.norm(local - np.outer(local @ axis, axis), axis=1)
        centre_line = 0.5 * (sampler.ring[0] + sampler.ring[1])
        side3 &= radial < centre_line
        side12 &= radial > centre_line
    return None if side3.any() and side12.any() else "reach_region"


def region_quota(weights: np.ndarray, n: int) -> np.ndarray:
    """[R] int: how many of ``n`` pre-grasps each region gets, in proportion to ``weights`` (largest remainder)."""
    share = n * np.asarray(weights, float) / np.sum(weights)
    quota = np.floor(share).astype(np.int64)
    order = np.argsort(-(share - quota), kind="stable")
    quota[order[: n - int(quota.sum())]] += 1
    return quota


def _new_counts() -> dict:
    return {"generated": 0, **{f"rejected_{r}": 0 for r in REASONS}, "preshape_adjusted": 0, "accepted": 0}


def generate(obj, n: int = 500, seed: int = 0, cfg: GeneratorConfig = GeneratorConfig(),
             regions: tuple[regions_lib.Region, ...] | None = None, verbose: bool = False) -> PregraspSet:
    """``n`` valid pre-grasps of ``obj`` (an ObjectModel or a built-in name), deterministic in ``seed``.

    ``regions``: default `regions.for_object(obj)`. The procedure is the module doc's. ``meta["counts"]``
    holds the candidates examined and rejected by reason (``rejected_reach``: the three reach reasons
    together), overall and under ``"regions"`` per region, and ``skipped_full``, candidates drawn on a region
    whose share (`region_quota`: the weights times ``n``) was already full; ``meta["regions"]`` the regions;
    the ``region`` array, which region each pre-grasp came from.
    """
    if isinstance(obj, str):
        obj = objects_lib.load(obj)
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    t0 = time.perf_counter()
    regions = regions_lib.for_object(obj) if regions is None else tuple(regions)
    checker = SceneChecker(obj)
    surf, rays = _Surface.of(obj, SAMPLE_MAX_EDGE), _Surface.of(obj)
    samplers = [_RegionSampler.of(r, obj, surf) for r in regions]
    weights = np.cumsum([r.weight for r in regions])
    weights /= weights[-1]
    quota = region_quota(np.array([r.weight for r in regions]), n)
    rng = np.random.default_rng([seed, 0])
    total = {**_new_counts(), "skipped_full": 0}
    per = {r.name: _new_counts() for r in regions}
    keep_pos, keep_quat, keep_spread, keep_region = [], [], [], []
    while len(keep_spread) < n:
        if total["generated"] >= cfg.max_candidates:
            short = {r.name: f"{per[r.name]['accepted']}/{q}" for r, q in zip(regions, quota)
                     if per[r.name]["accepted"] < q}
            raise RuntimeError(f"{obj.name}: only {len(keep_spread)} of {n} pre-grasps valid after "
                               f"{cfg.max_candidates} candidates; regions short of their share: {short}")
        u = rng.random((cfg.chunk, N_UNIFORMS))
        which = np.minimum(np.searchsorted(weights, u[:, _U_REGION], side="right"), len(regions) - 1)
        palm_pos, palm_quat = np.zeros((cfg.chunk, 3)), np.tile([1.0, 0.0, 0.0, 0.0], (cfg.chunk, 1))
        spread, ok = np.zeros(cfg.chunk), np.zeros(cfg.chunk, bool)
        for j, sampler in enumerate(samplers):
            sel = np.flatnonzero(which == j)
            if len(sel):
                c = _draw(sampler, u[sel], obj, surf, rays, checker)
                palm_pos[sel], palm_quat[sel] = c["palm_pos"], c["palm_quat"]
                spread[sel], ok[sel] = c["spread"], c["ok"]
        cand = PregraspSet(object=obj.name, palm_pos=palm_pos, palm_quat=palm_quat, spread=spread,
                           train=np.ones(cfg.chunk, bool), score=np.full(cfg.chunk, np.nan))
        obj_pos, obj_quat = cand.object_pose_in_hand()
        for i in range(cfg.chunk):
            if len(keep_spread) >= n:
                break
            j = int(which[i])
            if per[regions[j].name]["accepted"] >= quota[j]:     # this region's share is full
                total["skipped_full"] += 1
                continue
            reason, s_used, adjusted = _check(checker, samplers[j], obj_pos[i], obj_quat[i], spread[i], ok[i], cfg)
            for c in (per[regions[j].name], total):
                c["generated"] += 1
                c["preshape_adjusted"] += int(adjusted and reason is None)
                c["accepted" if reason is None else f"rejected_{reason}"] += 1
            if reason is None:
                keep_pos.append(palm_pos[i])
                keep_quat.append(palm_quat[i])
                keep_spread.append(s_used)
                keep_region.append(j)
    for c in (total, *per.values()):
        c["rejected_reach"] = c["rejected_knuckle_only"] + c["rejected_reach_opposition"] + c["rejected_reach_region"]
    region = np.array(keep_region, np.int64)
    meta = {
        "generator": f"mjx_grasp.pregrasps.generate ({GENERATE_CMD})",
        "seed": seed,
        "n": n,
        "config": dataclasses.asdict(cfg),
        "regions": [dataclasses.asdict(r) for r in regions],
        "region_mix": {r.name: int(np.sum(region == j)) for j, r in enumerate(regions)},   # = the quotas
        "counts": {**total, "regions": per},
        "test_fraction": TEST_FRACTION,
        "split_seed": [seed, 1],
        "mujoco": mujoco.__version__,
    }
    pset = PregraspSet(object=obj.name, palm_pos=np.array(keep_pos), palm_quat=np.array(keep_quat),
                       spread=np.array(keep_spread), train=split_mask(n, seed), score=np.full(n, np.nan),
                       region=region, meta=meta)
    if verbose:
        print(f"{obj.name}: {total} in {time.perf_counter() - t0:.1f} s", flush=True)
    return pset


def _check(checker: SceneChecker, sampler: _RegionSampler, obj_pos: np.ndarray, obj_quat: np.ndarray,
           spread: float, ok: bool, cfg: GeneratorConfig) -> tuple[str | None, float, bool]:
    """One candidate through the checks: (rejection reason or None, the spread kept, whether it was reduced)."""
    if not ok:
        return "geometry", spread, False
    used, adjusted = float(spread), False
    if checker.min_distance(obj_pos, obj_quat, used) < -cfg.penetration_tol:
        for _ in range(cfg.preshape_halvings):      # the pre-shape search: a smaller spread
            used *= 0.5
            if checker.min_distance(obj_pos, obj_quat, used) >= -cfg.penetration_tol:
                adjusted = True
                break
        else:
            return "intersection", spread, False
    if checker.approach_shift(obj_pos, obj_quat, used, cfg.penetration_tol) > 0:
        return "path", used, adjusted
    closing = checker.frozen_close(obj_pos, obj_quat, used, cfg.close_step_deg)
    return reach_verdict(closing, sampler, obj_pos, obj_quat), used, adjusted


def check(pset: PregraspSet, obj, tol: float = GeneratorConfig.penetration_tol) -> dict[str, np.ndarray]:
    """Validity of stored pre-grasps: ``{"min_distance": [N] m, "facing": [N] cos, "valid": [N] bool}``.

    Valid: the deepest contact with the fingers open is no deeper than ``tol``. ``facing`` (the palm's +z
    against the direction to the COM) is reported only: a handle grasp may face away from a COM near the head.
    """
    checker = SceneChecker(obj)
    pos, quat = pset.object_pose_in_hand()
    dist = np.array([checker.min_distance(p, q, s) for p, q, s in zip(pos, quat, pset.spread)])
    return {"min_distance": dist, "facing": palm_facing(pset), "valid": dist >= -tol}
