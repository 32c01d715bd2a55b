"""The five objects of the paper, built by code: shapes, part densities and friction (metres, kilograms).

Each recipe returns mass parts and collision pieces in build coordinates; `assembly.assemble` moves the origin
to the centre of mass. Object frames, dimensions and the mass split: docs/assets.md ("Objects");
docs/paper.md, "Objects". `write_assets` (``python -m mjx_grasp.objects``) writes what `objects.load` reads.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import numpy as np
import trimesh

from mjx_grasp.gen import assembly, geometry
from mjx_grasp.objects import OBJECTS, ObjectModel, check_name, to_files, write_files

FRICTION: dict[str, float] = {
    "donut": 0.7,    # soft plastic/foam toy
    "bottle": 0.5,   # PET
    "hammer": 0.5,   # steel head, varnished handle
    "drill": 0.8,    # rubber-overmoulded grip
    "tape": 0.8,     # tape backing / rubbery
}

STEEL_DENSITY = 7850.0  # kg/m^3


def _donut():
    # A ring toy (ring toss / dive ring). No source gives a ring toy's sizes: 100 mm across and 0.10 kg assumed;
    # the 20 mm tube (60 mm hole) is chosen so the hand's 25 mm medial link passes through the hole with 17 mm
    # to spare (docs/assets.md, issue 21 section 2). A solid 1100 kg/m^3 rubber ring of this size is 0.087 kg.
    R, r, mass = 0.040, 0.010, 0.100     # tube centre-line radius, tube radius, kg: 100 mm across, 60 mm hole
    n = 10                                # ring of 10 capsules: axis within +-1.0 mm of the true tube centre
    torus = trimesh.creation.torus(R, r, major_sections=48, minor_sections=20)
    torus = trimesh.Trimesh(vertices=torus.vertices, faces=torus.faces, process=False)
    # Polygon vertex radius chosen so that the capsule axes average the true centre-line radius R.
    rv = 2.0 * R / (1.0 + np.cos(np.pi / n))
    corners = np.column_stack([geometry.ngon(rv, n), np.zeros(n)])
    pieces = [assembly.capsule_piece(f"seg{k:02d}", r, corners[k], corners[(k + 1) % n]) for k in range(n)]
    return [("torus", torus, None, mass)], pieces


def _tape():
    # A duct-tape roll: 48 mm wide (1 7/8 in, the usual duct tape width) [src]; a 76 mm (3 in) core [assumed:
    # the usual core size], 100 mm across [assumed]; 0.18 kg [assumed: the tape's annulus at ~1100 kg/m^3, 0.17 kg,
    # plus ~10 g of core]. docs/assets.md, issue 21 section 1.
    r_in, r_out, h, mass = 0.038, 0.050, 0.048, 0.180
    n = 12                                # 12 wedges of 8 vertices; faces within ~0.9 mm of the true cylinders
    ann = trimesh.creation.annulus(r_min=r_in, r_max=r_out, height=h, sections=96)
    ann = trimesh.Trimesh(vertices=ann.vertices, faces=ann.faces, process=False)
    k = 2.0 / (1.0 + np.cos(np.pi / n))  # vertex radius so chord and vertex radii average the true radius
    ro, ri = r_out * k, r_in * k
    pieces = []
    for s in range(n):
        a = 2.0 * np.pi * np.array([s, s + 1]) / n
        c, si = np.cos(a), np.sin(a)
        pts = [(rr * c[j], rr * si[j], z) for rr in (ri, ro) for j in (0, 1) for z in (-h / 2, h / 2)]
        pieces.append(assembly.mesh_piece(f"seg{s:02d}", np.array(pts)))
    return [("roll", ann, None, mass)], pieces


def _bottle():
    # A slim 0.5 L PET bottle [assumed: a real kind, not a measured one]: the average 500 mL PET bottle is 70 mm
    # across [src: a bottle maker's size guide], which leaves the open hand 2.5 mm (docs/assets.md, issue 21
    # section 2); a 60 mm body leaves 7.5 mm. 175 mm of body hold 0.5 L; 0.50 kg = 0.5 L of water + ~20 g PET.
    mass = 0.500
    r_body, z_body = 0.030, 0.175        # 60 mm body, 175 mm tall
    r_neck, z_neck = 0.0125, 0.205       # shoulder narrows to the 25 mm neck at 205 mm [assumed]
    r_cap, z_cap0, z_top = 0.015, 0.237, 0.255   # 30 mm cap on a 28 mm (PCO 1881) finish [assumed], 255 mm tall
    profile = np.array([
        [0.0, 0.0], [r_body, 0.0], [r_body, z_body], [r_neck, z_neck], [r_neck, z_cap0],
        [r_cap, z_cap0], [r_cap, z_top], [0.0, z_top],
    ])
    solid = trimesh.creation.revolve(profile, sections=64)
    solid = trimesh.Trimesh(vertices=solid.vertices, faces=solid.faces, process=False)
    nb, nn = 16, 12
    rb = geometry.area_matched_radius(r_body, nb)
    pieces = [
        assembly.mesh_piece("body", np.vstack([geometry.ring(rb, nb, 0.0, 2), geometry.ring(rb, nb, z_body, 2)])),
        assembly.mesh_piece("shoulder", np.vstack([geometry.ring(rb, nb, z_body, 2),
                                           geometry.ring(geometry.area_matched_radius(r_neck, nb), nb, z_neck, 2)])),
        # neck and cap as one hull: it only fills the 2.5 mm ledge under the cap
        assembly.mesh_piece("neck", np.vstack([geometry.ring(geometry.area_matched_radius(r_neck, nn), nn, z_neck, 2),
                                       geometry.ring(geometry.area_matched_radius(r_cap, nn), nn, z_cap0, 2),
                                       geometry.ring(geometry.area_matched_radius(r_cap, nn), nn, z_top, 2)])),
    ]
    return [("bottle", solid, None, mass)], pieces


def _hammer():
    # YCB 048_hammer's mass, 0.665 kg [src: the YCB object list's masses]. The shape (300 mm, 25 mm round handle,
    # steel head) is assumed: the handle fits the hand as it is (docs/assets.md, issue 21 section 2). The head is
    # steel; the handle takes the rest (0.234 kg, ~1660 kg/m^3: a fibreglass-composite handle).
    total = 0.665
    length = 0.300                       # grip end (x = 0) to the top of the head
    hx = hz = 0.013                      # head cross-section 2.6 x 2.6 cm
    hy = 0.025                           # head block 5 cm along y
    xh = length - hx                     # head centre on the handle axis
    rh = 0.0125                          # handle radius (2.5 cm)
    face_r, face_len = 0.0125, 0.020     # round striking face on +y
    peen_len, peen_tip = 0.028, 0.0025   # cross peen on -y, tapering in x to a 5 mm edge
    # Handle capsule runs into the head so its end is hidden (head owns the overlap in the mass model).
    h0, h1 = np.array([rh, 0.0, 0.0]), np.array([xh, 0.0, 0.0])
    nf = 12
    rf = geometry.area_matched_radius(face_r, nf)
    face_pts = np.vstack([geometry.ring(rf, nf, hy, 1, np.pi / nf), geometry.ring(rf, nf, hy + face_len, 1, np.pi / nf)])
    face_pts[:, 0] += xh
    peen_pts = np.array([(xh + sx * w, y, sz * hz) for (y, w) in ((-hy, hx), (-hy - peen_len, peen_tip))
                         for sx in (-1, 1) for sz in (-1, 1)])
    head_lo, head_hi = (xh - hx, -hy, -hz), (xh + hx, hy, hz)
    head_box = geometry.box_mesh(head_lo, head_hi)
    face_mesh, peen_mesh = geometry.hull_mesh(face_pts), geometry.hull_mesh(peen_pts)
    handle = geometry.capsule_mesh(rh, h0, h1)
    steel_mass = STEEL_DENSITY * (head_box.volume + face_mesh.volume + peen_mesh.volume)
    handle_mass = total - steel_mass
    parts = [
        ("head", head_box, STEEL_DENSITY, None),
        ("face", face_mesh, STEEL_DENSITY, None),
        ("peen", peen_mesh, STEEL_DENSITY, None),
        ("handle", handle, None, handle_mass),
    ]
    pieces = [
        assembly.capsule_piece("handle", rh, h0, h1),
        assembly.box_piece("head", head_lo, head_hi),
        assembly.mesh_piece("face", face_pts),
        assembly.mesh_piece("peen", peen_pts),
    ]
    return parts, pieces


def _drill():
    # YCB 035_power_drill's mass, 0.895 kg [src: the YCB object list's masses]; the shape and the split
    # (battery, body, chuck, handle: the former 0.45 / 0.60 / 0.15 / 0.10 kg scaled to 0.895) are assumed.
    # battery 11 x 7.5 x 6.5 cm at the bottom; vertical grip 4.4 x 3.3 cm; motor body a 6.4 cm capsule on top.
    bat_lo, bat_hi = (-0.055, -0.0375, 0.0), (0.055, 0.0375, 0.065)
    hnd_lo, hnd_hi = (-0.022, -0.0165, 0.055), (0.022, 0.0165, 0.200)   # runs into battery and body
    r_body, z_axis = 0.032, 0.202
    b0, b1 = np.array([-0.030, 0.0, z_axis]), np.array([0.090, 0.0, z_axis])
    scale = 0.895 / 1.300
    nc = 12
    chuck_pts = np.vstack([geometry.ring(geometry.area_matched_radius(0.020, nc), nc, 0.110, 0),
                           geometry.ring(geometry.area_matched_radius(0.015, nc), nc, 0.165, 0)])
    chuck_pts[:, 2] += z_axis
    parts = [
        ("battery", geometry.box_mesh(bat_lo, bat_hi), None, 0.45 * scale),
        ("body", geometry.capsule_mesh(r_body, b0, b1), None, 0.60 * scale),
        ("chuck", geometry.hull_mesh(chuck_pts), None, 0.15 * scale),
        ("handle", geometry.box_mesh(hnd_lo, hnd_hi), None, 0.10 * scale),
    ]
    pieces = [
        assembly.box_piece("battery", bat_lo, bat_hi),
        assembly.box_piece("handle", hnd_lo, hnd_hi),
        assembly.capsule_piece("body", r_body, b0, b1),
        assembly.mesh_piece("chuck", chuck_pts),
    ]
    return parts, pieces


_BUILDERS = {"donut": _donut, "bottle": _bottle, "hammer": _hammer, "drill": _drill, "tape": _tape}


def _build_with_parts(name: str) -> tuple[ObjectModel, tuple[assembly.MassPart, ...]]:
    check_name(name)
    parts, pieces = _BUILDERS[name]()
    return assembly.assemble(name, parts, pieces, FRICTION[name])


def build(name: str) -> ObjectModel:
    """Generate one of OBJECTS deterministically (object frame: origin at the COM, +z canonical up)."""
    return _build_with_parts(name)[0]


def mass_parts(name: str) -> tuple[assembly.MassPart, ...]:
    """The solids and densities of build(name)'s mass model, object frame (earlier parts own overlaps)."""
    return _build_with_parts(name)[1]


def write_assets(out_dir: str | os.PathLike, names: Sequence[str] = OBJECTS) -> list[Path]:
    """Build the named objects and write what `objects.load` reads: <out_dir>/<name>/{object.json, arrays.npz}."""
    out: list[Path] = []
    for name in names:
        model, mparts = _build_with_parts(name)
        meta, arrays = to_files(model)
        # For people reading the files: the stated split of the mass (not read back).
        meta["parts"] = [{"name": m.name, "density_kg_m3": m.density} for m in mparts]
        out += write_files(Path(out_dir) / name, meta, arrays)
    return out
