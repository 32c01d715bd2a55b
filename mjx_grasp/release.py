"""When the Kappler score's closing lets go of the held object: the release rule and the finger test it uses.

Shared by the MJX rollout (`mjx_grasp.baselines`) and its C MuJoCo twin (`mjx_grasp.c_episode`), which import it
from here so that neither imports the other.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np


@dataclasses.dataclass(frozen=True)
class ReleaseRule:
    """When the score's closing lets go of the object (docs/assets.md, "Physics scores and the CT baseline").

    Finger k is *done* after a control step when one of its three links is in contact with the object (link
    force above ``EnvConfig.contact_threshold``), or its medial joint is at ``closed_angle`` or beyond (fully
    closed), or, from ``stall_after`` s on, it turns slower than ``stall_speed`` (stalled). The object is
    released after the first control step where all three are done, and at the latest after ``cap`` s or at
    the episode's last control step, whichever is earlier (the drop test never runs held). Slip is measured
    from the object's position ``settle`` s after the release (0: from the release itself) to the drop test.
    """

    cap: float = 2.0                                # s
    closed_angle: float = math.radians(139.0)       # rad (the joint's range ends at 140 deg)
    stall_speed: float = 0.05                       # rad/s
    stall_after: float = 0.1                        # s
    settle: float = 0.0                             # s

    def cap_steps(self, ctrl_dt: float, episode_steps: int) -> int:
        """The control step (1-based) after which a still-held object is released."""
        return int(min(max(1, round(self.cap / ctrl_dt)), episode_steps))

    def settle_steps(self, ctrl_dt: float) -> int:
        return int(max(0, round(self.settle / ctrl_dt)))

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def fingers_done(touching, medial_angle, medial_speed, t: float, rule: ReleaseRule):
    """``[..., 3]`` bool (`ReleaseRule`), numpy or jax. ``touching``: ``[..., 3]`` bool, some link of the finger in
    contact; ``medial_angle`` rad and ``medial_speed`` rad/s ``[..., 3]``; ``t``: s since the closing began."""
    return touching | (medial_angle >= rule.closed_angle) | ((abs(medial_speed) < rule.stall_speed)
                                                            & (t >= rule.stall_after))


def medial_indices(mj_model) -> tuple[np.ndarray, np.ndarray]:
    """``(qpos [3], dof [3])`` addresses of the three medial flexion joints (f1, f2, f3) in a scene model."""
    import mujoco

    from mjx_grasp import hand as hand_lib

    ids = [mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_JOINT, f"{f}_medial") for f in hand_lib.FINGERS]
    if min(ids) < 0:
        raise ValueError("the scene has no f1/f2/f3_medial joints")
    return np.array([mj_model.jnt_qposadr[i] for i in ids]), np.array([mj_model.jnt_dofadr[i] for i in ids])
