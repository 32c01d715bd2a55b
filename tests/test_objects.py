"""Tests of the objects: the five recipes (mjx_grasp.gen.recipes), their stored assets (mjx_grasp.objects), MJCF,
and the user-mesh path (mjx_grasp.gen.mesh_import through objects.from_mesh)."""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull

from mjx_grasp import objects as O
from mjx_grasp.gen import assembly, recipes
from mjx_grasp.math import quat_to_mat_np

# The stated masses (docs/assets.md, "Objects"); build() must hit them within 2 %.
STATED_MASS = {"donut": 0.100, "bottle": 0.500, "hammer": 0.665, "drill": 0.895, "tape": 0.180}
# The documented dimensions (docs/assets.md, "Objects", where each figure's source is given), metres.
DOCUMENTED_MM = {
    "donut": {"outer_diameter": 100.0, "hole_diameter": 60.0, "tube_diameter": 20.0},
    "tape": {"outer_diameter": 100.0, "hole_diameter": 76.0, "width": 48.0},
    "bottle": {"body_diameter": 60.0, "height": 255.0, "body_height": 175.0, "neck_diameter": 25.0,
               "cap_diameter": 30.0},
    "hammer": {"length": 300.0, "handle_diameter": 25.0},
    "drill": {"battery_length": 110.0, "height": 234.0},
}
UNIFORM = ("donut", "bottle", "tape")        # one density: the visual mesh's centroid is the COM
COMPOSITE = ("hammer", "drill")              # several densities: checked by independent grid integration


@pytest.fixture(scope="module")
def built() -> dict[str, O.ObjectModel]:
    return {n: recipes.build(n) for n in O.OBJECTS}


def _wrap(asset: str, body: str) -> str:
    return (f'<mujoco><option gravity="0 0 0"/><asset>{asset}</asset>'
            f"<worldbody>{body}</worldbody></mujoco>")


def test_objects_tuple():
    assert O.OBJECTS == ("donut", "bottle", "hammer", "drill", "tape")


@pytest.mark.parametrize("name", O.OBJECTS)
def test_build_deterministic(name, built):
    assert O.models_allclose(built[name], recipes.build(name), atol=0.0, rtol=0.0)


@pytest.mark.parametrize("name", O.OBJECTS)
def test_committed_assets_match_build(name, built):
    # A stale asset file (generator changed, assets not regenerated) fails here.
    assert O.models_allclose(O.load(name), built[name]), (
        f"assets/objects/{name} is stale: run `{O.GENERATE_CMD}`")


def test_assets_small():
    size = sum(f.stat().st_size for f in O.DEFAULT_ASSET_DIR.rglob("*") if f.is_file())
    assert size < 2_000_000


@pytest.mark.parametrize("name", O.OBJECTS)
def test_mass_and_inertia(name, built):
    m = built[name]
    assert abs(m.mass - STATED_MASS[name]) <= 0.02 * STATED_MASS[name]
    inertia = m.inertia
    assert inertia.shape == (3, 3)
    np.testing.assert_allclose(inertia, inertia.T, atol=1e-15)
    ev = np.linalg.eigvalsh(inertia)
    assert np.all(ev > 0)
    a, b, c = ev
    assert a + b >= c * (1 - 1e-9)  # triangle inequality of the principal moments (a <= b <= c)
    if name in UNIFORM:
        np.testing.assert_allclose(m.visual.to_trimesh().center_mass, 0.0, atol=2e-3)


def _dimensions_mm(m: O.ObjectModel) -> dict[str, float]:
    """The documented dimensions of a stored object, measured on its visual mesh and pieces (mm)."""
    v = m.visual.vertices
    rad = np.linalg.norm(v[:, :2], axis=1)
    ext = 1e3 * (v.max(axis=0) - v.min(axis=0))
    piece = {p.name: p for p in m.pieces}
    if m.name in ("donut", "tape"):
        out = {"outer_diameter": 2e3 * rad.max(), "hole_diameter": 2e3 * rad.min()}
        out["tube_diameter" if m.name == "donut" else "width"] = ext[2]
        return out
    if m.name == "bottle":
        z = 1e3 * (v[:, 2] - v[:, 2].min())
        side = rad > 1e-6
        return {"body_diameter": 2e3 * rad.max(), "height": ext[2],
                "body_height": float(z[side & (rad > rad.max() - 1e-6)].max()),
                "neck_diameter": 2e3 * rad[side & (z > 200) & (z < 236)].max(),
                "cap_diameter": 2e3 * rad[side & (z > 238)].max()}
    if m.name == "hammer":
        return {"length": ext[0], "handle_diameter": 2e3 * piece["handle"].size[0]}
    return {"battery_length": 2e3 * piece["battery"].size[0], "height": ext[2]}


@pytest.mark.parametrize("name", O.OBJECTS)
def test_documented_dimensions_and_mass(name):
    """The stored assets have the dimensions and mass that docs/assets.md states (and sources) for them."""
    m = O.load(name)
    assert m.mass == pytest.approx(STATED_MASS[name], rel=1e-6)
    got = _dimensions_mm(m)
    for key, want in DOCUMENTED_MM[name].items():
        assert got[key] == pytest.approx(want, abs=0.05), f"{name} {key}: {got[key]:.2f} mm, documented {want} mm"


def _grid_mass_properties(parts: tuple[assembly.MassPart, ...], h: float = 0.002):
    """Mass, COM and inertia by sampling cells of h metres; the first part that contains a point owns it."""
    lo = np.min([p.mesh.bounds[0] for p in parts], axis=0)
    hi = np.max([p.mesh.bounds[1] for p in parts], axis=0)
    axes = [np.arange(lo[i] + h / 2, hi[i], h) for i in range(3)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    # one random point in each cell (jittered grid): no aliasing with faces parallel to the grid
    pts += np.random.default_rng(0).uniform(-h / 2, h / 2, size=pts.shape)
    # coplanar hull facets repeat a plane: drop duplicates to keep the containment test cheap
    eqs = [np.unique(np.round(ConvexHull(p.mesh.vertices).equations, 12), axis=0) for p in parts]
    rho = np.zeros(len(pts))
    for s in range(0, len(pts), 20000):
        chunk = pts[s:s + 20000]
        r = np.zeros(len(chunk))
        for p, eq in reversed(list(zip(parts, eqs))):  # reversed: earlier parts overwrite later ones
            inside = (chunk @ eq[:, :3].T + eq[:, 3]).max(axis=1) <= 0
            r[inside] = p.density
        rho[s:s + 20000] = r
    dm = rho * h**3
    mass = dm.sum()
    com = (dm[:, None] * pts).sum(0) / mass
    d = pts - com
    inertia = np.eye(3) * (dm * (d * d).sum(1)).sum() - np.einsum("n,ni,nj->ij", dm, d, d)
    return mass, com, inertia


@pytest.mark.parametrize("name", COMPOSITE)
def test_composite_mass_model_by_grid(name, built):
    m = built[name]
    mass, com, inertia = _grid_mass_properties(recipes.mass_parts(name))
    assert abs(mass - m.mass) <= 0.02 * m.mass
    np.testing.assert_allclose(com, 0.0, atol=2e-3)  # the body origin is the COM
    np.testing.assert_allclose(inertia, m.inertia, atol=0.03 * np.abs(m.inertia).max())


def _distance_to_piece(p: O.Piece, x: np.ndarray) -> np.ndarray:
    """Distance (outside, >= 0 lower bound for meshes) from points x [N,3] to one piece."""
    if p.kind == "mesh":
        eq = ConvexHull(p.vertices).equations
        return np.maximum((x @ eq[:, :3].T + eq[:, 3]).max(axis=1), 0.0)
    R = quat_to_mat_np(p.quat)
    local = (x - p.pos) @ R  # into the piece frame
    if p.kind == "capsule":
        r, hl = p.size
        closest = np.stack([np.zeros(len(x)), np.zeros(len(x)), np.clip(local[:, 2], -hl, hl)], axis=1)
        return np.maximum(np.linalg.norm(local - closest, axis=1) - r, 0.0)
    if p.kind == "box":
        q = np.abs(local) - p.size
        return np.linalg.norm(np.maximum(q, 0.0), axis=1)
    if p.kind == "sphere":
        return np.maximum(np.linalg.norm(local, axis=1) - p.size[0], 0.0)
    raise AssertionError(p.kind)


@pytest.mark.parametrize("name", O.OBJECTS)
def test_pieces(name, built):
    m = built[name]
    assert 1 <= len(m.pieces) <= 12
    assert len({p.name for p in m.pieces}) == len(m.pieces)
    for p in m.pieces:
        assert p.kind in ("mesh", "capsule", "box", "sphere")
        assert p.pos.shape == (3,) and p.quat.shape == (4,)
        np.testing.assert_allclose(np.linalg.norm(p.quat), 1.0, atol=1e-12)
        if p.kind == "mesh":
            assert p.vertices is not None and p.vertices.shape[1] == 3
            assert 4 <= len(p.vertices) <= 64
            assert len(ConvexHull(p.vertices).vertices) == len(p.vertices)  # convex: every vertex extreme
            np.testing.assert_array_equal(p.pos, 0.0)
        else:
            assert p.vertices is None
            assert p.size.shape == {"capsule": (2,), "box": (3,), "sphere": (1,)}[p.kind]
            assert np.all(p.size > 0)
    # The collision pieces cover the visual surface (within 3 mm) and the radius bounds everything.
    pts = m.visual.to_trimesh().sample(2000, seed=1)
    dist = np.min([_distance_to_piece(p, pts) for p in m.pieces], axis=0)
    assert dist.max() < 3e-3, f"visual surface {dist.max() * 1e3:.1f} mm away from the collision pieces"
    vis_r = np.linalg.norm(m.visual.vertices, axis=1).max()
    assert vis_r <= m.radius < vis_r + 3e-3
    assert m.surface_points.shape == (64, 3)
    assert np.linalg.norm(m.surface_points, axis=1).max() <= m.radius
    assert len(m.visual.faces) <= 2000 and m.visual.to_trimesh().is_watertight
    assert 0 < m.friction <= 1.5


@pytest.mark.parametrize("name", O.OBJECTS)
def test_mujoco_and_mjx_load(name, built):
    from mujoco import mjx  # prints "Failed to import warp": harmless

    m = built[name]
    asset, body = O.mjcf(m, body_name="obj")
    model = mujoco.MjModel.from_xml_string(_wrap(asset, body))
    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "obj")
    assert model.nbody == 2 and model.njnt == 1 and model.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "obj_free") >= 0
    np.testing.assert_allclose(model.body_mass[bid], m.mass, rtol=1e-12)
    np.testing.assert_allclose(model.body_ipos[bid], 0.0, atol=1e-12)
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, model.body_iquat[bid])
    rot = rot.reshape(3, 3)
    np.testing.assert_allclose(rot @ np.diag(model.body_inertia[bid]) @ rot.T, m.inertia,
                               atol=1e-9 * np.abs(m.inertia).max())
    allowed = {int(mujoco.mjtGeom.mjGEOM_CAPSULE), int(mujoco.mjtGeom.mjGEOM_BOX),
               int(mujoco.mjtGeom.mjGEOM_SPHERE), int(mujoco.mjtGeom.mjGEOM_MESH)}
    for p in m.pieces:
        gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"obj_{p.name}")
        assert gid >= 0
        assert int(model.geom_type[gid]) in allowed
        assert model.geom_contype[gid] == 0 and model.geom_conaffinity[gid] == 0 and model.geom_group[gid] == 3
        np.testing.assert_allclose(model.geom_friction[gid, 0], m.friction)
    vid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "obj_visual")
    assert model.geom_group[vid] == 1 and model.geom_contype[vid] == 0 and model.geom_conaffinity[vid] == 0
    assert model.ngeom == len(m.pieces) + 1
    mjx.put_model(model)


def test_unknown_name():
    for fn in (recipes.build, O.load):
        with pytest.raises(ValueError) as e:
            fn("teapot")
        assert all(n in str(e.value) for n in O.OBJECTS)


def test_load_missing(tmp_path):
    with pytest.raises(FileNotFoundError, match="python -m mjx_grasp.objects"):
        O.load("donut", tmp_path)


def test_load_round_trip_and_corruption(tmp_path, built):
    paths = recipes.write_assets(tmp_path, ["tape"])
    assert {p.name for p in paths} == {"object.json", "arrays.npz"}
    assert O.models_allclose(O.load("tape", tmp_path), built["tape"], atol=0.0, rtol=0.0)
    jp, npz = tmp_path / "tape" / "object.json", tmp_path / "tape" / "arrays.npz"

    meta = json.loads(jp.read_text())
    meta["format_version"] = O.FORMAT_VERSION + 1
    jp.write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="format version"):
        O.load("tape", tmp_path)

    jp.write_text("{not json")
    with pytest.raises(ValueError, match="corrupted"):
        O.load("tape", tmp_path)

    recipes.write_assets(tmp_path, ["tape"])
    npz.write_bytes(npz.read_bytes()[:100])
    with pytest.raises(ValueError, match="corrupted"):
        O.load("tape", tmp_path)


def _export(mesh: trimesh.Trimesh, path: Path) -> Path:
    mesh.export(str(path))
    return path


def test_from_mesh_rejects_open_mesh(tmp_path):
    box = trimesh.creation.box((0.05, 0.05, 0.05))
    # Two adjacent sides removed: a 6-edge hole, too large for fill_holes.
    sides = [i for i, n in enumerate(box.face_normals) if n[0] > 0.9 or n[2] > 0.9]
    keep = np.setdiff1d(np.arange(len(box.faces)), sides)
    open_box = trimesh.Trimesh(box.vertices, box.faces[keep], process=False)
    path = _export(open_box, tmp_path / "open.stl")
    with pytest.raises(ValueError, match="not watertight.*fill_holes"):
        O.from_mesh(path, mass=0.1)


def test_from_mesh_rejects_garbage(tmp_path):
    rng = np.random.default_rng(0)
    for suffix in (".stl", ".obj", ".ply"):
        path = tmp_path / f"garbage{suffix}"
        path.write_bytes(rng.bytes(3000))
        with pytest.raises(ValueError):
            O.from_mesh(path, mass=0.1)
    empty = tmp_path / "empty.obj"
    empty.write_text("")
    with pytest.raises(ValueError, match="no triangle mesh"):
        O.from_mesh(empty, mass=0.1)


def test_from_mesh_annulus(tmp_path):
    pytest.importorskip("coacd")
    ring = trimesh.creation.annulus(r_min=0.02, r_max=0.04, height=0.03, sections=32)
    ring.apply_translation([0.1, -0.05, 0.2])  # off-centre: from_mesh must recentre to the COM
    path = _export(ring, tmp_path / "ring.stl")
    m = O.from_mesh(path, mass=0.2, max_pieces=8, max_hull_vertices=32)
    assert m.name == "ring" and m.mass == pytest.approx(0.2)
    assert 2 <= len(m.pieces) <= 8  # a ring is not convex
    for p in m.pieces:
        assert p.kind == "mesh" and 4 <= len(p.vertices) <= 32
        assert len(ConvexHull(p.vertices).vertices) == len(p.vertices)
    np.testing.assert_allclose(m.visual.to_trimesh().center_mass, 0.0, atol=1e-6)
    assert np.all(np.linalg.eigvalsh(m.inertia) > 0)
    model = mujoco.MjModel.from_xml_string(_wrap(*O.mjcf(m)))
    np.testing.assert_allclose(model.body_mass[1], 0.2)


def test_from_mesh_fills_small_hole(tmp_path):
    pytest.importorskip("coacd")
    box = trimesh.creation.box((0.04, 0.06, 0.08))
    top = [i for i, n in enumerate(box.face_normals) if n[2] > 0.9]  # one quad side: fill_holes closes it
    keep = np.setdiff1d(np.arange(len(box.faces)), top)
    path = _export(trimesh.Trimesh(box.vertices, box.faces[keep], process=False), tmp_path / "holey.stl")
    m = O.from_mesh(path, mass=0.3)
    assert m.visual.to_trimesh().is_watertight
    np.testing.assert_allclose(np.linalg.eigvalsh(m.inertia),
                               np.sort(0.3 / 12 * np.array([0.06**2 + 0.08**2, 0.04**2 + 0.08**2,
                                                             0.04**2 + 0.06**2])), rtol=1e-6)


def test_from_mesh_fixes_winding(tmp_path):
    pytest.importorskip("coacd")
    box = trimesh.creation.box((0.05, 0.05, 0.05))
    faces = box.faces.copy()
    faces[[0, 5]] = faces[[0, 5]][:, ::-1]  # two faces wound inwards
    path = _export(trimesh.Trimesh(box.vertices, faces, process=False), tmp_path / "flipped.obj")
    m = O.from_mesh(path, mass=0.1)
    visual = m.visual.to_trimesh()
    assert visual.is_winding_consistent and visual.volume > 0
    np.testing.assert_allclose(np.linalg.eigvalsh(m.inertia), 0.1 * 0.05**2 / 6, rtol=1e-6)


def test_rigid_copy_finds_placed_copies_only():
    """objects.rigid_copy: what lets congruent mesh pieces share one mesh asset (objects.mjcf)."""
    rng = np.random.default_rng(0)
    v = rng.normal(size=(8, 3)) * 0.02
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    r = q * np.sign(np.linalg.det(q))                      # a proper rotation
    t = np.array([0.01, -0.02, 0.03])
    got = O.rigid_copy(v, v @ r.T + t)
    assert got is not None
    np.testing.assert_allclose(got[0], r, atol=1e-9)
    np.testing.assert_allclose(got[1], t, atol=1e-12)
    assert O.rigid_copy(v, v * np.array([1.0, 1.0, -1.0])) is None        # a mirror image is no copy
    assert O.rigid_copy(v, v * 1.01) is None                                # nor a scaled one
    assert O.rigid_copy(v, v[::-1] @ r.T) is None                           # vertex order must correspond
    assert O.rigid_copy(v, v[:6]) is None
    tape = O.load("tape").pieces
    assert all(O.rigid_copy(tape[0].vertices, p.vertices) is not None for p in tape)


def test_mesh_model_files_round_trip(tmp_path):
    """save_mesh_model / load_mesh_model (a user mesh's files): exact round trip; mesh pieces only."""
    tape = O.load("tape")                                   # twelve convex mesh pieces, like a from_mesh model
    paths = O.save_mesh_model(tape, tmp_path / "tape")
    assert [p.name for p in paths] == ["object.json", "arrays.npz"]
    assert O.models_allclose(O.load_mesh_model(tmp_path / "tape"), tape, atol=0.0, rtol=0.0)
    O.save_mesh_model(O.load("donut"), tmp_path / "donut")   # capsules: not what from_mesh makes
    with pytest.raises(ValueError, match="mesh pieces only"):
        O.load_mesh_model(tmp_path / "donut")
    with pytest.raises(ValueError, match="missing or corrupted"):
        O.load_mesh_model(tmp_path / "nothing")


def test_visual_mesh_arrays():
    """ObjectModel.visual is plain arrays (no mesh library at run time); to_trimesh() is the same surface."""
    m = O.load("bottle")
    assert isinstance(m.visual, O.Mesh) and m.visual.vertices.dtype == np.float64
    t = m.visual.to_trimesh()
    np.testing.assert_array_equal(t.vertices, m.visual.vertices)
    np.testing.assert_array_equal(t.faces, m.visual.faces)
    assert t.is_watertight
    with pytest.raises(ValueError, match="do not form a mesh"):
        O.Mesh(m.visual.vertices, m.visual.faces + len(m.visual.vertices))
    with pytest.raises(ValueError, match="do not form a mesh"):
        O.Mesh(m.visual.vertices[:, :2], m.visual.faces)
