"""Where warp's link forces part from C MuJoCo's (results/fidelity/contact_agreement.md's outliers): the contacts
or the solver's few iterations?

For the states of `benchmarks.contact_agreement` where warp is more than 5 % off C MuJoCo (Newton 2/4, the env's
setting), both engines solve the same state again with a converged solver (100 iterations, 50 line-search
steps, tolerance 1e-12). If warp and C then agree, the outlier is two valid unconverged solves that stopped at
different points, not different contacts. Also printed: C MuJoCo's contact count and how many are active.

    python -m benchmarks.probes.warp_outlier_probe --objects donut hammer --num 10 --out OUT.json
"""

from __future__ import annotations

import argparse
import copy
from pathlib import Path

import mujoco
import numpy as np

from benchmarks.contact_agreement import backend_forces, closed_states
from mjx_grasp import contacts
from mjx_grasp.io import write_json


def converged(m: mujoco.MjModel) -> mujoco.MjModel:
    """``m`` with a converged Newton solve."""
    mc = copy.deepcopy(m)
    mc.opt.iterations, mc.opt.ls_iterations, mc.opt.tolerance = 100, 50, 1e-12
    return mc


def c_forces(m: mujoco.MjModel, idx, states: np.ndarray) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """C MuJoCo's link forces ``[S, 9, 3]`` after one forward at each state, and (contacts, active) a state."""
    nq, nv, nu = m.nq, m.nv, m.nu
    out, counts = [], []
    d = mujoco.MjData(m)
    for x in states:
        d.qpos[:], d.qvel[:], d.ctrl[:] = x[:nq], x[nq:nq + nv], x[nq + nv:nq + nv + nu]
        d.qacc_warmstart[:] = x[nq + nv + nu:]
        mujoco.mj_forward(m, d)
        out.append(contacts.link_forces_c(m, d, idx.geom_link, d.site_xmat[idx.palm_site]))
        active = sum(int(d.efc_state[d.contact[i].efc_address] != 0) if d.contact[i].efc_address >= 0 else 0
                     for i in range(d.ncon))
        counts.append((int(d.ncon), active))
    return np.stack(out), counts


def rel(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|a - b| / |b| over the 27 components, per state."""
    s = len(a)
    return np.linalg.norm((a - b).reshape(s, -1), axis=1) / np.maximum(np.linalg.norm(b.reshape(s, -1), axis=1),
                                                                      1e-9)


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--objects", nargs="+", default=["donut", "hammer"])
    p.add_argument("--num", type=int, default=10)
    p.add_argument("--times", nargs="+", type=float, default=[0.1, 0.3, 1.0])
    p.add_argument("--threshold", type=float, default=0.05)
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    if a.out and Path(a.out).exists():
        raise SystemExit(f"{a.out} exists: not overwritten")
    record = {}
    print("| object | state | C contacts (active) | warp vs C 2/4 | warp vs C conv. | C 2/4 vs C conv. | "
          "warp conv. vs C conv. |")
    print("| --- | ---: | --- | ---: | ---: | ---: | ---: |")
    for name in a.objects:
        m, idx, states, f_c = closed_states(name, a.num, a.times)
        loaded = np.linalg.norm(f_c.reshape(len(f_c), -1), axis=1) >= 1.0
        f_w, _ = backend_forces(m, idx, "warp", states, name)
        bad = np.flatnonzero(loaded & (rel(f_w, f_c) > a.threshold))
        if bad.size == 0:
            print(f"| {name} | none above {100 * a.threshold:.0f} % | | | | | |")
            record[name] = []
            continue
        mc = converged(m)
        f_cc, counts = c_forces(mc, idx, states[bad])
        f_wc, _ = backend_forces(mc, idx, "warp", states[bad], name)
        rows = []
        for j, s in enumerate(bad):
            r = {"state": int(s), "c_contacts": counts[j][0], "c_active": counts[j][1],
                 "warp_vs_c": float(rel(f_w[s:s + 1], f_c[s:s + 1])[0]),
                 "warp_vs_cconv": float(rel(f_w[s:s + 1], f_cc[j:j + 1])[0]),
                 "c_vs_cconv": float(rel(f_c[s:s + 1], f_cc[j:j + 1])[0]),
                 "warpconv_vs_cconv": float(rel(f_wc[j:j + 1], f_cc[j:j + 1])[0])}
            rows.append(r)
            print(f"| {name} | {s} | {r['c_contacts']} ({r['c_active']}) | {100 * r['warp_vs_c']:.1f} % | "
                  f"{100 * r['warp_vs_cconv']:.1f} % | {100 * r['c_vs_cconv']:.1f} % | "
                  f"{100 * r['warpconv_vs_cconv']:.1f} % |", flush=True)
        record[name] = rows
    if a.out:
        write_json(a.out, record, indent=1)   # atomic; makes the folder
    return record


if __name__ == "__main__":
    main()
