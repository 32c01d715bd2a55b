"""The drop test re-simulated in C MuJoCo from an MJX state (the env runs it inside its last step and returns
none of its states), and C MuJoCo's per-link contact forces."""

from __future__ import annotations

import numpy as np


def c_link_forces(m, d, geom_link: np.ndarray, palm_rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """C MuJoCo per-link contact forces (palm frame, [9, 3] N, on the link from the object) and anchors.

    Anchors ``[9, 3]`` (world): each link's force-weighted mean contact point, NaN where it has no contact.
    Same convention as ``mjx_grasp.contacts``: the solver's force acts on geom2 from geom1.
    """
    import mujoco

    forces = np.zeros((9, 3))
    anchor_sum, weight = np.zeros((9, 3)), np.zeros(9)
    f6 = np.zeros(6)
    for i in range(d.ncon):
        c = d.contact[i]
        mujoco.mj_contactForce(m, d, i, f6)
        f = c.frame.reshape(3, 3).T @ f6[:3]                  # contact frame rows -> world
        for g, sign in ((c.geom2, 1.0), (c.geom1, -1.0)):
            link = geom_link[g]
            if link >= 0:
                forces[link] += sign * f
                w = np.linalg.norm(f)
                anchor_sum[link] += w * c.pos
                weight[link] += w
    with np.errstate(invalid="ignore", divide="ignore"):
        anchors = anchor_sum / weight[:, None]
    anchors[weight <= 0] = np.nan
    return forces @ palm_rot, anchors                          # R^T f, row-wise


def simulate_drop(env, stash: dict, action: np.ndarray, up: np.ndarray) -> tuple[list[dict], dict]:
    """Re-simulate the last policy step and the drop test in C MuJoCo (docs/render.md, "What it does", step 2).

    Returns (frames: qpos, qvel, ctrl, xfrc, phase, C forces for 1 + 2 * drop_steps control steps, outcome).
    """
    import mujoco

    cfg, s = env.cfg, env.scenes[0]
    m = s.mj_model
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = stash["qpos"], stash["qvel"]
    if m.na:
        d.act[:] = stash["act"]
    d.qacc_warmstart[:] = stash["qacc_warmstart"]
    d.ctrl[:] = action
    body, qadr = s.idx.object_body, s.idx.object_qpos
    frames, ref, worst, finite = [], None, 0.0, True
    for i in range(1 + 2 * cfg.drop_steps):
        sign = 1.0 if i <= cfg.drop_steps else -1.0
        force = 0.0 if i == 0 else sign * cfg.drop_force
        d.xfrc_applied[:] = 0.0
        d.xfrc_applied[body, :3] = force * up
        for _ in range(s.substeps):
            mujoco.mj_step(m, d)
        finite = finite and bool(np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel)))
        pos = d.qpos[qadr:qadr + 3].copy()
        if i == 0:
            ref = pos
        else:
            worst = max(worst, float(np.linalg.norm(pos - ref)))
        phase = "policy" if i == 0 else ("drop: up" if i <= cfg.drop_steps else "drop: down")
        frames.append({"qpos": d.qpos.copy(), "qvel": d.qvel.copy(), "ctrl": np.array(action),
                       "xfrc": d.xfrc_applied.copy(), "phase": phase, "forces": None})
    outcome = {"success": bool(finite and worst <= cfg.drop_radius), "displacement": worst, "finite": finite}
    return frames, outcome
