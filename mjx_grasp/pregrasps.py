"""Pre-grasps: where the hand starts relative to the object, and with what spread; their files and split.

One object's set, arrays of length N in the object frame (origin at the COM, see objects.py):
``palm_pos [N, 3]`` m, the palm site (centre of the palm's contact surface); ``palm_quat [N, 4]`` (w, x, y, z),
the palm frame, whose +z is the approach direction towards the object; ``spread [N]`` rad, the spread preshape
of fingers 1 and 2; ``train [N]`` bool, the fixed 70/30 split; ``score [N]``, the physics score (fraction of
noisy open-loop trials held, `mjx_grasp.baselines`), NaN until computed; ``region [N]`` int, the index of the
graspable region the generator drew the entry from, into ``meta["regions"]`` (-1: none, e.g. handmade sets).

Stored as ``assets/pregrasps/<name>.npz`` (no pickles) with a format version and a SHA-256 over the name, the
version and the six arrays (`content_hash`; it covers the split, the regions and the scores); `load` refuses a
file that is missing, unreadable, of another version or off its hash. The sets are made by
`mjx_grasp.gen.pregrasp_generator` (``python -m mjx_grasp.pregrasps``); how and why: docs/assets.md,
"Pre-grasps"; docs/paper.md, "Pre-grasps".
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import sys
import zipfile
from pathlib import Path

import numpy as np

from mjx_grasp import hand as hand_lib
from mjx_grasp import io
from mjx_grasp.math import mat_to_quat_np, quat_to_mat_np

FORMAT_VERSION = 2
# What each older format version was, for the error that refuses it.
_OLD_VERSIONS = {1: "the sets made before issue 21's objects and grasp regions"}
DEFAULT_ASSET_DIR = Path(__file__).resolve().parents[1] / "assets" / "pregrasps"
GENERATE_CMD = "python -m mjx_grasp.pregrasps --objects all"
TEST_FRACTION = 0.3
PENETRATION_TOL = 0.001   # m: no stored pre-grasp starts with the open hand deeper than this in the object
_FIELDS = ("palm_pos", "palm_quat", "spread", "train", "score", "region")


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
    region: np.ndarray | None = None     # [N] int64; None: -1 (no region) for every entry
    meta: dict = dataclasses.field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        n = len(self.spread)
        region = np.full(n, -1, np.int64) if self.region is None else np.asarray(self.region)
        if region.dtype.kind not in "iu" and region.size:
            raise ValueError(f"pre-grasps of {self.object!r}: region has dtype {region.dtype}, expected integers")
        object.__setattr__(self, "region", region.astype(np.int64))
        shapes = {"palm_pos": (n, 3), "palm_quat": (n, 4), "spread": (n,), "train": (n,), "score": (n,),
                  "region": (n,)}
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
        r_op = quat_to_mat_np(self.palm_quat)                     # [N, 3, 3] palm axes in the object frame
        r_wo = np.swapaxes(r_op, -1, -2)
        p_wp = np.array([0.0, 0.0, hand.palm_top])
        p_wo = p_wp - np.einsum("nij,nj->ni", r_wo, self.palm_pos)
        return p_wo, mat_to_quat_np(r_wo)

    def select(self, ids: np.ndarray) -> "PregraspSet":
        """The sub-set of pre-grasps ``ids`` (split flags and scores kept)."""
        ids = np.asarray(ids)
        return dataclasses.replace(self, palm_pos=self.palm_pos[ids], palm_quat=self.palm_quat[ids],
                                   spread=self.spread[ids], train=self.train[ids], score=self.score[ids],
                                   region=self.region[ids], meta=dict(self.meta))

    def with_scores(self, score: np.ndarray, info: dict | None = None) -> "PregraspSet":
        """A copy with ``score`` replaced (and ``info`` about how it was computed stored in ``meta["score"]``)."""
        meta = dict(self.meta)
        if info is not None:
            meta["score"] = info
        return dataclasses.replace(self, score=np.asarray(score, np.float64).copy(), meta=meta)

    def content_hash(self) -> str:
        return content_hash(self)

    def pose_hash(self) -> str:
        """`content_hash` without the physics scores: what two tests on "the same pre-grasps" must share (a score
        pass changes the content hash, not the poses)."""
        return content_hash(self, tuple(f for f in _FIELDS if f != "score"))


def from_object_pose_in_hand(name: str, obj_pos: np.ndarray, obj_quat: np.ndarray, spread: np.ndarray,
                             train: np.ndarray | None = None, score: np.ndarray | None = None,
                             hand: hand_lib.HandSpec = hand_lib.DEFAULT_HAND) -> PregraspSet:
    """Inverse of `PregraspSet.object_pose_in_hand`: the pre-grasps that put the object at these hand-frame poses."""
    obj_pos = np.asarray(obj_pos, np.float64)
    r_wo = quat_to_mat_np(obj_quat)
    r_ow = np.swapaxes(r_wo, -1, -2)
    p_wp = np.array([0.0, 0.0, hand.palm_top])
    palm_pos = np.einsum("nij,nj->ni", r_ow, p_wp - obj_pos)
    n = len(obj_pos)
    return PregraspSet(
        object=name, palm_pos=palm_pos, palm_quat=mat_to_quat_np(r_ow), spread=np.asarray(spread, np.float64),
        train=np.ones(n, bool) if train is None else np.asarray(train, bool),
        score=np.full(n, np.nan) if score is None else np.asarray(score, np.float64),
    )


def palm_facing(pset: PregraspSet) -> np.ndarray:
    """``[N]`` cosine between the palm's +z and the direction from the palm site to the object's COM."""
    z = quat_to_mat_np(pset.palm_quat)[:, :, 2]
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
    if name == "region":
        return np.ascontiguousarray(np.asarray(a, "<i8"))
    a = np.ascontiguousarray(np.asarray(a, "<f8"))
    return np.where(np.isnan(a), np.nan, a)  # one NaN bit pattern


def content_hash(pset: PregraspSet, fields: tuple[str, ...] = _FIELDS) -> str:
    """Hex SHA-256 of the object name, the format version and the six arrays (dtype, shape and bytes)."""
    h = hashlib.sha256()
    h.update(f"mjx_grasp.pregrasps/v{FORMAT_VERSION}\0{pset.object}\0".encode())
    for name in fields:
        a = _canonical(name, getattr(pset, name))
        h.update(f"{name}\0{a.dtype.str}\0{a.shape}\0".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def path_of(name: str, asset_dir: str | os.PathLike | None = None) -> Path:
    """The file of object ``name``'s pre-grasps: ``<asset_dir>/<name>.npz`` (default: assets/pregrasps)."""
    return (Path(asset_dir) if asset_dir is not None else DEFAULT_ASSET_DIR) / f"{name}.npz"


def save(pset: PregraspSet, asset_dir: str | os.PathLike | None = None) -> Path:
    """Write ``pset`` to ``<asset_dir>/<object>.npz`` (default: the repository's assets/pregrasps). Returns the path."""
    arrays = {k: _canonical(k, getattr(pset, k)) for k in _FIELDS}
    return io.atomic_write(path_of(pset.object, asset_dir), lambda f: np.savez_compressed(
        f, format_version=np.array(FORMAT_VERSION, np.int64), object=np.array(pset.object),
        content_hash=np.array(content_hash(pset)), meta=np.array(json.dumps(pset.meta, sort_keys=True)), **arrays))


def restore_hint(name: str, asset_dir: str | os.PathLike | None = None) -> str:
    """How to get a damaged or outdated pre-grasp file back. A shipped file may carry physics scores from a long
    scoring pass (``meta["score"]``), which regenerating alone would drop: restore it from git, or regenerate *and*
    re-score."""
    from mjx_grasp.objects import OBJECTS

    if name not in OBJECTS:   # a user mesh's pre-grasps (train.cli --mesh): made from the mesh, not scored
        return "regenerate them from the mesh: `python -m train.trpo --mesh MESH` (a new --out)"
    score = (f"python -m mjx_grasp.baselines --objects {name} --compute-scores --score-split test --skip-ct"
             + ("" if asset_dir is None else f" --pregrasp-dir {asset_dir}"))
    hours = ("a GPU pass, or add `--engine c --workers 2` for C MuJoCo on the CPU: about 15 min an object on 2 "
             "shared cores, the tape about twice that")
    regen = f"python -m mjx_grasp.pregrasps --objects {name}" + ("" if asset_dir is None else f" --out {asset_dir}")
    if asset_dir is None or Path(asset_dir).resolve() == DEFAULT_ASSET_DIR.resolve():
        rel = path_of(name).relative_to(DEFAULT_ASSET_DIR.parents[1])
        return (f"restore the shipped file with `git checkout -- {rel}` (any physics scores in it took a long pass "
                f"to compute), or regenerate and re-score it: `{regen}`, then `{score}` ({hours})")
    return f"regenerate and re-score it: `{regen}`, then `{score}` ({hours})"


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
                what = f" ({_OLD_VERSIONS[version]})" if version in _OLD_VERSIONS else ""
                raise _VersionError(f"pre-grasp file {path} has format version {version}{what}; this code reads "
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


# ----------------------------------------------------------------------------------------------------------------
# Generation (mjx_grasp.gen.pregrasp_generator), imported on first use: loading stored sets does not need it.
# ----------------------------------------------------------------------------------------------------------------


def generate(obj, n: int = 500, seed: int = 0, cfg=None, regions=None, verbose: bool = False) -> PregraspSet:
    """``n`` valid pre-grasps of ``obj`` (an ObjectModel or a built-in name), deterministic in ``seed``.

    `mjx_grasp.gen.pregrasp_generator.generate` (see there); ``cfg``: its ``GeneratorConfig`` (default: the
    defaults); ``regions``: `mjx_grasp.gen.regions.Region`s (default: the object's own).
    """
    from mjx_grasp.gen import pregrasp_generator

    cfg = pregrasp_generator.GeneratorConfig() if cfg is None else cfg
    return pregrasp_generator.generate(obj, n=n, seed=seed, cfg=cfg, regions=regions, verbose=verbose)


def handmade(obj, n_roll: int = 2, standoff: float = 0.01) -> PregraspSet:
    """A small deterministic set for tests and demos: `mjx_grasp.gen.pregrasp_generator.handmade` (see there)."""
    from mjx_grasp.gen import pregrasp_generator

    return pregrasp_generator.handmade(obj, n_roll=n_roll, standoff=standoff)


if __name__ == "__main__":   # `python -m mjx_grasp.pregrasps`: the generator's command line
    from mjx_grasp.gen import pregrasps_cli

    sys.exit(pregrasps_cli.main())
