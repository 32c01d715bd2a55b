"""Pre-grasps: where the hand starts relative to the object, and with what spread (SPEC S4).

Schema of one object's pre-grasp set (arrays of length N; object frame = the object's COM frame, see objects.py):
- ``palm_pos [N, 3]`` m: position of the palm site (centre of the palm's contact surface) in the object frame;
- ``palm_quat [N, 4]`` (w, x, y, z): orientation of the palm frame in the object frame; the palm's +z is the
  approach direction, pointing from the palm towards the object;
- ``spread [N]`` rad: spread preshape of fingers 1 and 2 (0..pi);
- ``train [N]`` bool: the fixed 70/30 split (True = train);
- ``score [N]`` float: the physics score (fraction of the noisy open-loop trials held, ``mjx_grasp.baselines``),
  NaN until computed.

Stored file, one per object: ``assets/pregrasps/<name>.npz`` (numpy ``savez_compressed``, no pickles) with the six
schema entries above (``object`` as a 0-d unicode array), ``format_version`` (int, ``FORMAT_VERSION``),
``content_hash`` (hex SHA-256 of the object name, the format version and the five arrays, see `content_hash`;
it covers the split and the scores) and ``meta`` (a JSON string: generator settings, counts, how the scores
were computed; informational, not hashed). `load` refuses a file that is missing (FileNotFoundError naming the
command that writes it), unreadable, of another format version or whose arrays do not match their hash
(ValueError). `save` writes one; ``python -m mjx_grasp.pregrasps --objects all`` regenerates all five.

Generator (`generate`, deterministic in ``seed``; all random draws come from one numpy Generator in a fixed order
and chunk size, and the checks are deterministic C MuJoCo):
1. approach ray: a point on the visual mesh's surface, area-weighted, and its outward face normal n. The approach
   direction a is -n tilted by an angle up to ``max_tilt_deg`` (uniform on the spherical cap) about a random
   axis, so the palm faces the surface roughly square-on, from every side of the object. The ray along a is cast
   from outside the bounding sphere through the sampled point; its first hit on the visual mesh is the surface
   point the palm looks at (this also moves samples that fell on the hidden inner faces of composite objects to
   the outer surface). Surface sampling rather than a sphere of directions through the COM: a long object
   (hammer, bottle) gets pre-grasps all along its length, not only near its middle.
2. palm site on that ray, ``standoff`` m (uniform in ``standoff_range``) before the hit point, palm +z = a;
   roll about a uniform in [0, 2 pi); spread uniform in ``spread_deg``.
3. geometric rejection (counted as ``rejected_geometry``): the ray misses the mesh, or the palm does not face
   the COM (a . (COM - palm) <= 0; happens for approaches into concave parts such as the donut's hole).
4. intersection (``rejected_intersection``): C MuJoCo scene of `scene.build`, object placed by
   `PregraspSet.object_pose_in_hand`, both spread joints set, fingers open, kinematics + collision; reject if
   any contact (palm or finger against any collision piece) has distance < -``penetration_tol`` (1 mm).
   Approach path (``rejected_path``): the open hand must also get there on a straight way in along the approach
   from outside the object (`SceneChecker.approach_shift`, sampled every 5 mm), as a hand that moves in to the
   pre-grasp does; the physics score's noisy trials use the same guarded approach (baselines.py).
5. reach (``rejected_reach``): from that state, the three flexion motors at full torque (action 1, spread action
   0), the object free, gravity off, for ``reach_time`` s (1 s, about the hand's full closing time); reject
   unless at least ``min_touching_links`` of the 9 finger links (palm excluded) touch the object at some step.
   This is a simulated, not a geometric, reach test: it accounts for the coupled finger kinematics and the object
   being pushed.
Candidates are examined in order until ``n`` pass; the counts of the examined ones are stored in ``meta``.
The split is a seeded permutation: the first round(0.3 N) of ``default_rng([seed, 1]).permutation(N)`` are test.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import sys
import time
import zipfile
from pathlib import Path
from typing import Sequence

import mujoco
import numpy as np

from mjx_grasp import hand as hand_lib

FORMAT_VERSION = 1
DEFAULT_ASSET_DIR = Path(__file__).resolve().parents[1] / "assets" / "pregrasps"
GENERATE_CMD = "python -m mjx_grasp.pregrasps --objects all"
TEST_FRACTION = 0.3
_FIELDS = ("palm_pos", "palm_quat", "spread", "train", "score")


@dataclasses.dataclass(frozen=True)
class PregraspSet:
    """The pre-grasps of one object (numpy, host side). See the module doc for the schema.

    ``meta`` is free-form information (generator settings, counts, score settings) carried to and from the file;
    it is not part of the content hash and not compared.
    """

    object: str
    palm_pos: np.ndarray
    palm_quat: np.ndarray
    spread: np.ndarray
    train: np.ndarray
    score: np.ndarray
    meta: dict = dataclasses.field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        n = len(self.spread)
        shapes = {"palm_pos": (n, 3), "palm_quat": (n, 4), "spread": (n,), "train": (n,), "score": (n,)}
        for name, shape in shapes.items():
            got = np.shape(getattr(self, name))
            if got != shape:
                raise ValueError(f"pre-grasps of {self.object!r}: {name} has shape {got}, expected {shape}")
        if n == 0:
            raise ValueError(f"pre-grasps of {self.object!r}: the set is empty")
        if not np.all(np.isfinite(self.palm_pos)) or not np.all(np.isfinite(self.palm_quat)):
            raise ValueError(f"pre-grasps of {self.object!r}: non-finite palm poses")

    def __len__(self) -> int:
        return len(self.spread)

    def split(self, name: str) -> np.ndarray:
        """Indices of the ``"train"``, ``"test"`` or ``"all"`` pre-grasps."""
        if name == "train":
            return np.flatnonzero(self.train)
        if name == "test":
            return np.flatnonzero(~np.asarray(self.train, bool))
        if name == "all":
            return np.arange(len(self))
        raise ValueError(f"unknown split {name!r}: expected 'train', 'test' or 'all'")

    def object_pose_in_hand(self, hand: hand_lib.HandSpec = hand_lib.DEFAULT_HAND) -> tuple[np.ndarray, np.ndarray]:
        """Object poses in the hand (= world) frame that realise each pre-grasp: ``(pos [N, 3], quat [N, 4])``.

        The palm site sits at (0, 0, palm_top) with the hand frame's axes, so T_world_obj = T_world_palm T_obj_palm^-1.
        """
        r_op = quat_to_mat(self.palm_quat)                     # [N, 3, 3] palm axes in the object frame
        r_wo = np.swapaxes(r_op, -1, -2)
        p_wp = np.array([0.0, 0.0, hand.palm_top])
        p_wo = p_wp - np.einsum("nij,nj->ni", r_wo, self.palm_pos)
        return p_wo, mat_to_quat(r_wo)

    def select(self, ids: np.ndarray) -> "PregraspSet":
        """The sub-set of pre-grasps ``ids`` (split flags and scores kept)."""
        ids = np.asarray(ids)
        return dataclasses.replace(self, palm_pos=self.palm_pos[ids], palm_quat=self.palm_quat[ids],
                                   spread=self.spread[ids], train=self.train[ids], score=self.score[ids],
                                   meta=dict(self.meta))

    def with_scores(self, score: np.ndarray, info: dict | None = None) -> "PregraspSet":
        """A copy with ``score`` replaced (and ``info`` about how it was computed stored in ``meta["score"]``)."""
        meta = dict(self.meta)
        if info is not None:
            meta["score"] = info
        return dataclasses.replace(self, score=np.asarray(score, np.float64).copy(), meta=meta)

    def content_hash(self) -> str:
        return content_hash(self)


def from_object_pose_in_hand(name: str, obj_pos: np.ndarray, obj_quat: np.ndarray, spread: np.ndarray,
                             train: np.ndarray | None = None, score: np.ndarray | None = None,
                             hand: hand_lib.HandSpec = hand_lib.DEFAULT_HAND) -> PregraspSet:
    """Inverse of `PregraspSet.object_pose_in_hand`: the pre-grasps that put the object at these hand-frame poses."""
    obj_pos = np.asarray(obj_pos, np.float64)
    r_wo = quat_to_mat(obj_quat)
    r_ow = np.swapaxes(r_wo, -1, -2)
    p_wp = np.array([0.0, 0.0, hand.palm_top])
    palm_pos = np.einsum("nij,nj->ni", r_ow, p_wp - obj_pos)
    n = len(obj_pos)
    return PregraspSet(
        object=name, palm_pos=palm_pos, palm_quat=mat_to_quat(r_ow), spread=np.asarray(spread, np.float64),
        train=np.ones(n, bool) if train is None else np.asarray(train, bool),
        score=np.full(n, np.nan) if score is None else np.asarray(score, np.float64),
    )


def palm_facing(pset: PregraspSet) -> np.ndarray:
    """``[N]`` cosine between the palm's +z and the direction from the palm site to the object's COM."""
    z = quat_to_mat(pset.palm_quat)[:, :, 2]
    to_com = -np.asarray(pset.palm_pos)
    return np.sum(z * to_com, axis=-1) / np.maximum(np.linalg.norm(to_com, axis=-1), 1e-12)


def split_mask(n: int, seed: int, test_fraction: float = TEST_FRACTION) -> np.ndarray:
    """``train [n]`` bool: the first round(test_fraction n) of a seeded permutation are test, the rest train."""
    perm = np.random.default_rng([seed, 1]).permutation(n)
    train = np.ones(n, bool)
    train[perm[: int(round(test_fraction * n))]] = False
    return train


# ----------------------------------------------------------------------------------------------------------------
# Files
# ----------------------------------------------------------------------------------------------------------------


def _canonical(name: str, a) -> np.ndarray:
    if name == "train":
        return np.ascontiguousarray(np.asarray(a, bool))
    a = np.ascontiguousarray(np.asarray(a, "<f8"))
    return np.where(np.isnan(a), np.nan, a)  # one NaN bit pattern


def content_hash(pset: PregraspSet) -> str:
    """Hex SHA-256 of the object name, the format version and the five arrays (dtype, shape and bytes)."""
    h = hashlib.sha256()
    h.update(f"mjx_grasp.pregrasps/v{FORMAT_VERSION}\0{pset.object}\0".encode())
    for name in _FIELDS:
        a = _canonical(name, getattr(pset, name))
        h.update(f"{name}\0{a.dtype.str}\0{a.shape}\0".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def path_of(name: str, asset_dir: str | os.PathLike | None = None) -> Path:
    return (Path(asset_dir) if asset_dir is not None else DEFAULT_ASSET_DIR) / f"{name}.npz"


def save(pset: PregraspSet, asset_dir: str | os.PathLike | None = None) -> Path:
    """Write ``pset`` to ``<asset_dir>/<object>.npz`` (default: the repository's assets/pregrasps). Returns the path."""
    path = path_of(pset.object, asset_dir)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {k: _canonical(k, getattr(pset, k)) for k in _FIELDS}
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(
        tmp, format_version=np.array(FORMAT_VERSION, np.int64), object=np.array(pset.object),
        content_hash=np.array(content_hash(pset)), meta=np.array(json.dumps(pset.meta, sort_keys=True)), **arrays)
    os.replace(tmp, path)
    return path


def restore_hint(name: str, asset_dir: str | os.PathLike | None = None) -> str:
    """How to get a damaged pre-grasp file back. The shipped files carry physics scores from a GPU pass (see
    ``meta["score"]``), which regenerating alone would drop: restore them from git, or regenerate *and* re-score."""
    from mjx_grasp.objects import OBJECTS

    if name not in OBJECTS:   # a user mesh's pre-grasps (train.cli --mesh): made from the mesh, not scored
        return "regenerate them from the mesh: `python -m train.trpo --mesh MESH` (a new --out)"
    score = (f"python -m mjx_grasp.baselines --objects {name} --compute-scores --score-split test --skip-ct"
             + ("" if asset_dir is None else f" --pregrasp-dir {asset_dir}"))
    regen = f"python -m mjx_grasp.pregrasps --objects {name}" + ("" if asset_dir is None else f" --out {asset_dir}")
    if asset_dir is None or Path(asset_dir).resolve() == DEFAULT_ASSET_DIR.resolve():
        rel = path_of(name).relative_to(DEFAULT_ASSET_DIR.parents[1])
        return (f"restore the shipped file with `git checkout -- {rel}` (its physics scores took a GPU pass to "
                f"compute), or regenerate and re-score it: `{regen}`, then `{score}` (the scores need a GPU)")
    return f"regenerate and re-score it: `{regen}`, then `{score}` (the scores need a GPU)"


def load(name: str, asset_dir: str | os.PathLike | None = None) -> PregraspSet:
    """Read the stored pre-grasps of object ``name`` (from ``<asset_dir>/<name>.npz``, default assets/pregrasps)."""
    path = path_of(name, asset_dir)
    hint = restore_hint(name, asset_dir)
    if not path.is_file():
        raise FileNotFoundError(f"pre-grasp file {path} is missing; {hint}")
    try:
        with np.load(path, allow_pickle=False) as z:
            files = set(z.files)
            if "format_version" not in files:
                raise ValueError("no format_version entry")
            version = int(z["format_version"])
            if version != FORMAT_VERSION:
                raise _VersionError(f"pre-grasp file {path} has format version {version}, this code reads "
                                    f"version {FORMAT_VERSION}; {hint}")
            missing = {"object", "content_hash", "meta", *_FIELDS} - files
            if missing:
                raise ValueError(f"entries {sorted(missing)} missing")
            stored_hash = str(z["content_hash"])
            meta = json.loads(str(z["meta"]))
            pset = PregraspSet(object=str(z["object"]), meta=meta, **{k: z[k] for k in _FIELDS})
    except _VersionError as e:
        raise ValueError(str(e)) from None
    except (ValueError, KeyError, TypeError, OSError, EOFError, zipfile.BadZipFile, json.JSONDecodeError) as e:
        why = " ".join(f"{type(e).__name__}: {e}".split())   # one line, whatever the reader said
        raise ValueError(f"corrupted pre-grasp file {path} ({why}); {hint}") from e
    if pset.object != name:
        raise ValueError(f"pre-grasp file {path} holds object {pset.object!r}, expected {name!r}; {hint}")
    if pset.train.dtype != bool:
        raise ValueError(f"corrupted pre-grasp file {path}: train has dtype {pset.train.dtype}; {hint}")
    got = content_hash(pset)
    if got != stored_hash:
        raise ValueError(f"pre-grasp file {path} does not match its content hash (stored {stored_hash[:12]}..., "
                         f"computed {got[:12]}...): it was modified or corrupted; {hint}")
    return pset


class _VersionError(Exception):
    pass


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """Rotation matrices ``[..., 3, 3]`` of unit quaternions ``[..., 4]`` (w, x, y, z)."""
    q = np.asarray(q, np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def mat_to_quat(r: np.ndarray) -> np.ndarray:
    """Unit quaternions ``[..., 4]`` (w >= 0) of rotation matrices ``[..., 3, 3]`` (Shepperd's method)."""
    r = np.asarray(r, np.float64)
    flat = r.reshape(-1, 3, 3)
    out = np.empty((len(flat), 4))
    for i, m in enumerate(flat):  # host-side, N <= a few thousand: clarity over vectorisation
        tr = np.trace(m)
        if tr > 0:
            s = 2.0 * np.sqrt(tr + 1.0)
            out[i] = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
        else:
            k = int(np.argmax(np.diag(m)))
            a, b = (k + 1) % 3, (k + 2) % 3
            s = 2.0 * np.sqrt(1.0 + m[k, k] - m[a, a] - m[b, b])
            v = np.zeros(3)
            v[k] = 0.25 * s
            v[a] = (m[a, k] + m[k, a]) / s
            v[b] = (m[b, k] + m[k, b]) / s
            out[i] = [(m[b, a] - m[a, b]) / s, *v]
        if out[i, 0] < 0:
            out[i] = -out[i]
    return out.reshape(*r.shape[:-2], 4)


def look_rotation(approach: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """Palm orientations ``[N, 3, 3]`` whose +z is ``approach [N, 3]`` (unit), rolled by ``roll [N]`` rad about it."""
    z = approach / np.linalg.norm(approach, axis=-1, keepdims=True)
    helper = np.where(np.abs(z[:, 2:3]) < 0.9, np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]]))
    x0 = np.cross(helper, z)
    x0 /= np.linalg.norm(x0, axis=-1, keepdims=True)
    y0 = np.cross(z, x0)
    c, s = np.cos(roll)[:, None], np.sin(roll)[:, None]
    x = c * x0 + s * y0
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-1)


def place_on_approach(vertices: np.ndarray, approach: np.ndarray, roll: np.ndarray, standoff: np.ndarray,
                      lateral: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Palm poses in the object frame that look at the COM along ``approach`` from ``standoff`` m off the surface.

    The palm site is put on the line through the object's COM (offset by ``lateral [N, 2]`` m in the palm's x/y),
    ``standoff`` metres before the object's farthest-out vertex along ``-approach``.
    Returns ``(palm_pos [N, 3], palm_quat [N, 4])``.
    """
    rot = look_rotation(approach, roll)
    z = rot[:, :, 2]
    extent = np.max(-(vertices @ z.T), axis=0)          # [N] how far the object reaches towards the palm
    pos = -z * (extent + standoff)[:, None]
    if lateral is not None:
        pos = pos + rot[:, :, 0] * lateral[:, :1] + rot[:, :, 1] * lateral[:, 1:2]
    return pos, mat_to_quat(rot)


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


# ----------------------------------------------------------------------------------------------------------------
# Generator
# ----------------------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class GeneratorConfig:
    """Settings of `generate` (SI units; angles in degrees where named so). See the module doc."""

    standoff_range: tuple[float, float] = (0.003, 0.03)   # m, palm site to the surface along the approach
    max_tilt_deg: float = 20.0                             # approach = -normal tilted by up to this
    spread_deg: tuple[float, float] = (0.0, 90.0)          # spread preshape range
    penetration_tol: float = 0.001                         # m, deepest allowed initial contact
    reach_time: float = 1.0                                # s of closing at full flexion torque
    min_touching_links: int = 1                            # finger links that must touch during it
    chunk: int = 256                                       # candidates drawn at a time (part of the seed's meaning)
    max_candidates: int = 20_000


class SceneChecker:
    """C MuJoCo checks of hand-object configurations of one object (intersection, reach, back-off).

    Scene: `scene.build(obj)` (the same model the environment puts into MJX), gravity off, hand welded.
    """

    def __init__(self, obj, scene_cfg=None):
        from mjx_grasp import scene as scene_lib   # scene imports objects; keep this module's import light

        self.obj = obj
        self.model = scene_lib.build(obj) if scene_cfg is None else scene_lib.build(obj, scene_cfg)
        self.data = mujoco.MjData(self.model)
        self.idx = scene_lib.index(self.model)
        link_geoms = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in hand_lib.SENSING_LINKS]
        self.geom_link = -np.ones(self.model.ngeom, np.int64)
        self.geom_link[link_geoms] = np.arange(len(link_geoms))
        self.flex_act = np.array([mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"{f}_flex")
                                  for f in hand_lib.FINGERS])
        # Highest point (hand frame z, m) any hand geom's bounding sphere reaches with the fingers open.
        mujoco.mj_resetData(self.model, self.data)
        mujoco.mj_kinematics(self.model, self.data)
        hand_geoms = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in hand_lib.HAND_GEOMS]
        self.hand_top = float(max(self.data.geom_xpos[g][2] + self.model.geom_rbound[g] for g in hand_geoms))

    def _place(self, obj_pos: np.ndarray, obj_quat: np.ndarray, spread: float) -> None:
        m, d, idx = self.model, self.data, self.idx
        mujoco.mj_resetData(m, d)
        d.qpos[idx.object_qpos:idx.object_qpos + 3] = obj_pos
        d.qpos[idx.object_qpos + 3:idx.object_qpos + 7] = obj_quat
        d.qpos[idx.spread_qpos] = spread

    def _min_dist(self) -> float:
        d = self.data
        return float(d.contact.dist[: d.ncon].min()) if d.ncon else np.inf

    def min_distance(self, obj_pos: np.ndarray, obj_quat: np.ndarray, spread: float) -> float:
        """Deepest contact distance (m, negative = penetration; inf without contact), fingers open."""
        self._place(obj_pos, obj_quat, spread)
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_collision(self.model, self.data)
        return self._min_dist()

    def touching_links(self, obj_pos: np.ndarray, obj_quat: np.ndarray, spread: float, duration: float,
                       stop_at: int | None = None) -> int:
        """Finger links that touch the object while the flexion motors close at full torque for ``duration`` s."""
        m, d = self.model, self.data
        self._place(obj_pos, obj_quat, spread)
        d.ctrl[:] = 0.0
        d.ctrl[self.flex_act] = 1.0
        touched = np.zeros(len(hand_lib.SENSING_LINKS), bool)
        for _ in range(max(1, int(round(duration / m.opt.timestep)))):
            mujoco.mj_step(m, d)
            if d.ncon:
                links = self.geom_link[d.contact.geom[: d.ncon]].ravel()
                touched[links[links >= 0]] = True
                if stop_at is not None and touched.sum() >= stop_at:
                    break
        return int(touched.sum())

    def approach_shift(self, obj_pos: np.ndarray, obj_quat: np.ndarray, spread: float, tol: float,
                       step: float = 0.005, refine: int = 5) -> float:
        """Where a guarded straight approach stops: the open hand comes in along its approach (+z of the hand
        frame) from where it cannot touch the object and stops at the first contact deeper than ``tol``.

        Returns the stop's distance before the requested pose (m, the object shifted by it along +z of the
        hand frame, away from the palm): 0 when the whole way in and the pose itself are clear. The way is
        sampled every ``step`` m from the far end (thinner obstacles can be missed), the stop refined by
        ``refine`` bisections (to step / 2^refine).
        """
        up = np.array([0.0, 0.0, 1.0])
        obj_pos = np.asarray(obj_pos, np.float64)
        far = max(0.0, self.hand_top + self.obj.radius - float(obj_pos[2])) + step   # surely clear from here
        hits = lambda t: self.min_distance(obj_pos + t * up, obj_quat, spread) < -tol
        ts = np.arange(int(np.ceil(far / step)), -1, -1) * step                      # far end first
        for t in ts:
            if hits(t):
                lo, hi = t, t + step
                for _ in range(refine):
                    mid = 0.5 * (lo + hi)
                    lo, hi = (mid, hi) if hits(mid) else (lo, mid)
                return float(hi)
        return 0.0


def _first_hit(origins: np.ndarray, dirs: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Distance along each ray ``origins + t dirs`` ([R, 3], unit dirs) to its first triangle hit (inf: none).

    Moller-Trumbore, vectorised over rays x triangles ``[F, 3, 3]``.
    """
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
    return np.where(hit, t, np.inf).min(axis=1)


def _draw_candidates(rng: np.random.Generator, obj, cfg: GeneratorConfig) -> dict:
    """One chunk of candidate pre-grasps (geometry only). Draw order is fixed: it is part of the seed's meaning."""
    k = cfg.chunk
    mesh = obj.visual
    tri = np.asarray(mesh.triangles, np.float64)
    area = np.asarray(mesh.area_faces, np.float64)
    normals = np.asarray(mesh.face_normals, np.float64)
    face = rng.choice(len(area), size=k, p=area / area.sum())
    u, v = rng.random(k), rng.random(k)
    tilt_cos = 1.0 - rng.random(k) * (1.0 - np.cos(np.deg2rad(cfg.max_tilt_deg)))   # uniform on the cap
    tilt_phase = rng.random(k) * 2.0 * np.pi
    standoff = rng.uniform(*cfg.standoff_range, size=k)
    roll = rng.random(k) * 2.0 * np.pi
    spread = np.deg2rad(rng.uniform(*cfg.spread_deg, size=k))

    su = np.sqrt(u)
    point = ((1 - su)[:, None] * tri[face, 0] + (su * (1 - v))[:, None] * tri[face, 1]
             + (su * v)[:, None] * tri[face, 2])
    inward = -normals[face]
    # Tilt -n by acos(tilt_cos) towards a random perpendicular direction.
    basis = look_rotation(inward, tilt_phase)                     # columns x, y, z=inward
    sin_t = np.sqrt(np.maximum(0.0, 1.0 - tilt_cos**2))
    approach = tilt_cos[:, None] * basis[:, :, 2] + sin_t[:, None] * basis[:, :, 0]
    approach /= np.linalg.norm(approach, axis=-1, keepdims=True)
    # Cast the ray from outside the bounding sphere through the sampled point; first hit = the surface point.
    far = 2.0 * obj.radius + 0.05
    origin = point - far * approach
    t = _first_hit(origin, approach, tri)
    hit = origin + np.where(np.isfinite(t), t, far)[:, None] * approach
    palm_pos = hit - standoff[:, None] * approach
    palm_quat = mat_to_quat(look_rotation(approach, roll))
    facing = np.sum(approach * -palm_pos, axis=-1) > 0.0
    return {"palm_pos": palm_pos, "palm_quat": palm_quat, "spread": spread, "ok": np.isfinite(t) & facing}


def generate(obj, n: int = 500, seed: int = 0, cfg: GeneratorConfig = GeneratorConfig(),
             verbose: bool = False) -> PregraspSet:
    """``n`` valid pre-grasps of ``obj`` (an ObjectModel or a built-in name), deterministic in ``seed``.

    See the module doc for the procedure. The counts of examined candidates are in ``meta["counts"]``.
    """
    if isinstance(obj, str):
        from mjx_grasp import objects as objects_lib
        obj = objects_lib.load(obj)
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    t0 = time.perf_counter()
    checker = SceneChecker(obj)
    rng = np.random.default_rng([seed, 0])
    counts = {"generated": 0, "rejected_geometry": 0, "rejected_intersection": 0, "rejected_path": 0,
              "rejected_reach": 0}
    keep_pos, keep_quat, keep_spread = [], [], []
    while len(keep_spread) < n:
        if counts["generated"] >= cfg.max_candidates:
            raise RuntimeError(f"{obj.name}: only {len(keep_spread)} of {n} pre-grasps valid after "
                               f"{cfg.max_candidates} candidates ({counts})")
        c = _draw_candidates(rng, obj, cfg)
        cand = PregraspSet(object=obj.name, palm_pos=c["palm_pos"], palm_quat=c["palm_quat"], spread=c["spread"],
                           train=np.ones(cfg.chunk, bool), score=np.full(cfg.chunk, np.nan))
        obj_pos, obj_quat = cand.object_pose_in_hand()
        for i in range(cfg.chunk):
            if len(keep_spread) >= n:
                break
            counts["generated"] += 1
            if not c["ok"][i]:
                counts["rejected_geometry"] += 1
                continue
            if checker.min_distance(obj_pos[i], obj_quat[i], c["spread"][i]) < -cfg.penetration_tol:
                counts["rejected_intersection"] += 1
                continue
            if checker.approach_shift(obj_pos[i], obj_quat[i], c["spread"][i], cfg.penetration_tol) > 0:
                counts["rejected_path"] += 1
                continue
            if checker.touching_links(obj_pos[i], obj_quat[i], c["spread"][i], cfg.reach_time,
                                      stop_at=cfg.min_touching_links) < cfg.min_touching_links:
                counts["rejected_reach"] += 1
                continue
            keep_pos.append(c["palm_pos"][i])
            keep_quat.append(c["palm_quat"][i])
            keep_spread.append(c["spread"][i])
    counts["accepted"] = n
    meta = {
        "generator": f"mjx_grasp.pregrasps.generate ({GENERATE_CMD})",
        "seed": seed,
        "n": n,
        "config": dataclasses.asdict(cfg),
        "counts": counts,
        "test_fraction": TEST_FRACTION,
        "split_seed": [seed, 1],
        "mujoco": mujoco.__version__,
    }
    pset = PregraspSet(object=obj.name, palm_pos=np.array(keep_pos), palm_quat=np.array(keep_quat),
                       spread=np.array(keep_spread), train=split_mask(n, seed), score=np.full(n, np.nan), meta=meta)
    if verbose:
        print(f"{obj.name}: {counts} in {time.perf_counter() - t0:.1f} s", flush=True)
    return pset


def check(pset: PregraspSet, obj, tol: float = GeneratorConfig.penetration_tol) -> dict[str, np.ndarray]:
    """Validity of stored pre-grasps: ``{"min_distance": [N] m, "facing": [N] cos}`` (valid: > -tol and > 0)."""
    checker = SceneChecker(obj)
    pos, quat = pset.object_pose_in_hand()
    dist = np.array([checker.min_distance(p, q, s) for p, q, s in zip(pos, quat, pset.spread)])
    return {"min_distance": dist, "facing": palm_facing(pset), "valid": (dist >= -tol) & (palm_facing(pset) > 0)}




# ----------------------------------------------------------------------------------------------------------------
# CLI
# ----------------------------------------------------------------------------------------------------------------


def main(argv: Sequence[str] | None = None) -> int:
    from mjx_grasp import objects as objects_lib

    ap = argparse.ArgumentParser(prog="python -m mjx_grasp.pregrasps",
                                 description="Generate the pre-grasp files assets/pregrasps/<object>.npz.")
    ap.add_argument("--objects", nargs="+", default=["all"], help="object names or 'all'")
    ap.add_argument("-n", type=int, default=500, help="pre-grasps per object (default 500)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(DEFAULT_ASSET_DIR), help="output folder (default: assets/pregrasps)")
    args = ap.parse_args(argv)
    names = list(objects_lib.OBJECTS) if args.objects == ["all"] else args.objects
    for name in names:
        if name not in objects_lib.OBJECTS:
            ap.error(f"unknown object {name!r}: expected 'all' or names from {objects_lib.OBJECTS}")
    print("| object | generated | rejected: geometry | rejected: intersection | rejected: approach path "
          "| rejected: reach | kept | train/test | seconds | file |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for name in names:
        t0 = time.perf_counter()
        pset = generate(objects_lib.load(name), n=args.n, seed=args.seed)
        path = save(pset, args.out)
        c = pset.meta["counts"]
        print(f"| {name} | {c['generated']} | {c['rejected_geometry']} | {c['rejected_intersection']} | "
              f"{c['rejected_path']} | {c['rejected_reach']} | {c['accepted']} | {int(pset.train.sum())}/{int((~pset.train).sum())} | "
              f"{time.perf_counter() - t0:.1f} | {path} ({path.stat().st_size} B) |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
