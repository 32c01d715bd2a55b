"""C MuJoCo checks of one object's hand-object configurations: penetration, the frozen-object closing (the
reach check), and the guarded approach.

Poses are the object's in the hand (= world) frame: ``obj_pos [3]`` m, ``obj_quat [4]`` (w, x, y, z); ``spread``
rad. The pre-grasp generator rejects candidates with them, and the physics score (`mjx_grasp.baselines`) starts
its noisy trials where the guarded approach stops. docs/assets.md, "Pre-grasps".
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from mjx_grasp import hand as hand_lib
from mjx_grasp import scene as scene_lib
from mjx_grasp.objects import ObjectModel


@dataclasses.dataclass(frozen=True)
class Closing:
    """The contacts of a frozen-object closing (`SceneChecker.frozen_close`), C contacts of the stopped hand.

    ``angle [3]`` rad, each finger's medial angle where it stopped; per contact: ``finger [C]`` (0-2: f1, f2,
    f3), ``knuckle [C]`` (bool: by the finger's fixed knuckle link), ``piece [C]`` (index into the object's
    pieces), ``pos [C, 3]`` m (hand frame).
    """

    angle: np.ndarray
    finger: np.ndarray
    knuckle: np.ndarray
    piece: np.ndarray
    pos: np.ndarray

    def touching(self, knuckles: bool = False) -> np.ndarray:
        """[3] bool: fingers touching by a moving link (medial, distal), or by any link with ``knuckles``."""
        out = np.zeros(3, bool)
        sel = np.ones(len(self.finger), bool) if knuckles else ~self.knuckle
        out[self.finger[sel]] = True
        return out


class SceneChecker:
    """C MuJoCo checks of hand-object configurations of one object (intersection, closing, back-off).

    Scene: `scene.build(obj)` (the same model the environment puts into MJX), gravity off, hand welded.
    """

    def __init__(self, obj: ObjectModel, scene_cfg: scene_lib.SceneConfig | None = None):
        self.obj = obj
        self.model = scene_lib.build(obj) if scene_cfg is None else scene_lib.build(obj, scene_cfg)
        self.data = mujoco.MjData(self.model)
        self.idx = scene_lib.index(self.model)
        self.hand = hand_lib.DEFAULT_HAND
        gid = lambda name: mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, name)
        jq = lambda name: self.model.jnt_qposadr[mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, name)]
        # per geom: its finger (0-2, -1 for the palm and the object), whether it moves with flexion (medial and
        # distal links), and the object piece it is (-1 for hand geoms)
        self.geom_finger = -np.ones(self.model.ngeom, np.int64)
        self.geom_moving = np.zeros(self.model.ngeom, bool)
        for k, f in enumerate(hand_lib.FINGERS):
            for link in hand_lib.LINKS:
                self.geom_finger[gid(f"{f}_{link}")] = k
                self.geom_moving[gid(f"{f}_{link}")] = link != "knuckle"
        self.geom_piece = -np.ones(self.model.ngeom, np.int64)
        for k, p in enumerate(obj.pieces):
            self.geom_piece[gid(f"{scene_lib.OBJECT_BODY}_{p.name}")] = k
        self.medial_qpos = np.array([jq(f"{f}_medial") for f in hand_lib.FINGERS])
        self.distal_qpos = np.array([jq(f"{f}_distal") for f in hand_lib.FINGERS])
        # Highest point (hand frame z, m) any hand geom's bounding sphere reaches with the fingers open.
        mujoco.mj_resetData(self.model, self.data)
        mujoco.mj_kinematics(self.model, self.data)
        hand_geoms = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in hand_lib.HAND_GEOMS]
        self.hand_top = float(max(self.data.geom_xpos[g][2] + self.model.geom_rbound[g] for g in hand_geoms))
        # Finger 3's open medial link (x, y) in the hand frame, m: what a through-the-hole grasp centres on.
        self.f3_xy = self.data.xpos[mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "f3_medial")][:2].copy()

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

    def frozen_close(self, obj_pos: np.ndarray, obj_quat: np.ndarray, spread: float,
                     step_deg: float = 2.0) -> Closing:
        """Kinematic closing on the object held in place: every finger flexes from open in ``step_deg`` steps
        (the distal joint coupled), each stopping where its medial or distal link first touches the object
        (contact distance <= 0) or at its limit. Kappler's "contacts resolved once all fingers touch" closing,
        without dynamics. Contacts of the stopped hand: `Closing`."""
        m, d, idx = self.model, self.data, self.idx
        self._place(obj_pos, obj_quat, spread)
        lim = np.deg2rad(self.hand.flex_range_deg)
        q = np.zeros(3)
        done = np.zeros(3, bool)
        while True:
            d.qpos[self.medial_qpos] = q
            d.qpos[self.distal_qpos] = q * self.hand.distal_ratio
            mujoco.mj_kinematics(m, d)
            mujoco.mj_collision(m, d)
            n = d.ncon
            geom = d.contact.geom[:n]
            hit = d.contact.dist[:n] <= 0.0
            finger = np.where(self.geom_moving[geom[:, 0]], self.geom_finger[geom[:, 0]],
                              np.where(self.geom_moving[geom[:, 1]], self.geom_finger[geom[:, 1]], -1))
            touched = np.zeros(3, bool)
            touched[finger[hit & (finger >= 0)]] = True
            done |= touched | (q >= lim - 1e-12)
            if done.all():
                break
            q = np.where(done, q, np.minimum(q + np.deg2rad(step_deg), lim))
        # contacts of the closed hand: which finger (and whether by its knuckle), which object piece, where
        hand_col = np.where(self.geom_piece[geom[:, 0]] >= 0, 1, 0)
        hand_geom = geom[np.arange(n), hand_col]
        obj_geom = geom[np.arange(n), 1 - hand_col]
        keep = hit & (self.geom_finger[hand_geom] >= 0)           # finger contacts (not the palm's)
        return Closing(angle=q.copy(), finger=self.geom_finger[hand_geom][keep],
                       knuckle=~self.geom_moving[hand_geom][keep], piece=self.geom_piece[obj_geom][keep],
                       pos=d.contact.pos[:n][keep].copy())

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
