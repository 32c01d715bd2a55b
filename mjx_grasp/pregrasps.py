"""Pre-grasps: where the hand starts relative to the object, and with what spread.

Schema of one object's pre-grasp set (arrays of length N; object frame = the object's COM frame, see objects.py):
- ``palm_pos [N, 3]`` m: position of the palm site (centre of the palm's contact surface) in the object frame;
- ``palm_quat [N, 4]`` (w, x, y, z): orientation of the palm frame in the object frame; the palm's +z is the
  approach direction, pointing from the palm towards the object;
- ``spread [N]`` rad: spread preshape of fingers 1 and 2 (0..pi);
- ``train [N]`` bool: the fixed 70/30 split (True = train);
- ``score [N]`` float: the physics score (fraction of 31 noisy open-loop trials held), NaN until computed.

This module holds the schema and a small hand-made set (``handmade``) that the tests and the environment use
until the generated database exists.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mjx_grasp import hand as hand_lib


@dataclasses.dataclass(frozen=True)
class PregraspSet:
    """The pre-grasps of one object (numpy, host side). See the module doc for the schema."""

    object: str
    palm_pos: np.ndarray
    palm_quat: np.ndarray
    spread: np.ndarray
    train: np.ndarray
    score: np.ndarray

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
            return np.flatnonzero(~self.train)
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
