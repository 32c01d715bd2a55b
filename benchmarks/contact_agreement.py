"""Link forces of each physics backend against C MuJoCo's ``mj_contactForce`` on the same states (issue 17, 20).

For each object, C MuJoCo closes the first ``--num`` test pre-grasps at full flexion torque and stops at each of
``--times`` (s); at each such state (positions, velocities, controls and the solver's warm start copied over) the
JAX and warp backends run one ``forward`` and their per-link forces ``[9, 3]`` (N, palm frame) are compared with
C MuJoCo's. Reported per object and backend over the states where C MuJoCo's hand carries at least 1 N: the
relative error ``|F - F_C| / |F_C|`` (all 27 components), its median and 90th percentile and max, and the share
of states within 5 %. Physics is the same algorithm on any device, so a CPU run answers it.

    python benchmarks/contact_agreement.py --objects all --num 20 --out results/fidelity/contact_agreement.json
    python benchmarks/contact_agreement.py --tiny
"""

from __future__ import annotations

import argparse
import platform

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_grasp import OBJECTS, backend, contacts, objects, pregrasps, scene
from mjx_grasp.io import write_json


def closed_states(name: str, num: int, times: list[float]):
    """C MuJoCo states ``[S, nq + nv + nu + nv]`` and their link forces ``[S, 9, 3]``."""
    m = scene.build(objects.load(name), scene.SceneConfig())
    idx = scene.index(m)
    grasps = pregrasps.load(name)
    pos, quat = grasps.object_pose_in_hand()
    states, forces = [], []
    for i in grasps.split("test")[:num]:
        d = mujoco.MjData(m)
        d.qpos[idx.spread_qpos] = grasps.spread[i]
        d.qpos[idx.object_qpos:idx.object_qpos + 3] = pos[i]
        d.qpos[idx.object_qpos + 3:idx.object_qpos + 7] = quat[i]
        d.ctrl[:] = [1.0, 1.0, 1.0, 0.0]
        t = 0.0
        for stop in sorted(times):
            while t < stop - 1e-9:
                mujoco.mj_step(m, d)
                t += m.opt.timestep
            mujoco.mj_forward(m, d)
            states.append(np.concatenate([d.qpos, d.qvel, d.ctrl, d.qacc_warmstart]))
            forces.append(contacts.link_forces_c(m, d, idx.geom_link, d.site_xmat[idx.palm_site]))
    return m, idx, np.stack(states), np.stack(forces)


def backend_forces(m: mujoco.MjModel, idx: scene.SceneIndex, impl: str, states: np.ndarray, name: str):
    """``([S, 9, 3] link forces, [S] inexact)`` of one ``forward`` of backend ``impl`` at each state of object
    ``name``'s scene (its warp buffers are the env's: ``WarpSizes.for_object``)."""
    be = backend.make(m, len(states), impl, backend.WarpSizes().for_object(name))
    nq, nv, nu = m.nq, m.nv, m.nu

    def place(x):
        return be.template.replace(qpos=x[:nq], qvel=x[nq:nq + nv], ctrl=x[nq + nv:nq + nv + nu],
                                   qacc_warmstart=x[nq + nv + nu:])

    @jax.jit
    def run(x):
        d = jax.vmap(lambda s: be.forward(place(s)))(x)
        f = be.link_forces(d, jnp.asarray(idx.geom_link), d.site_xmat[:, idx.palm_site].reshape(-1, 3, 3))
        inexact = be.inexact(d) if impl == "warp" else jnp.zeros(len(x), bool)
        return f, inexact

    f, inexact = run(jnp.asarray(states, jnp.float32))
    return np.asarray(f), np.asarray(inexact)


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--objects", nargs="+", default=["all"])
    p.add_argument("--num", type=int, default=20, help="test pre-grasps an object")
    p.add_argument("--times", nargs="+", type=float, default=[0.1, 0.3, 1.0], help="closing times (s)")
    p.add_argument("--impls", nargs="+", default=[i for i in backend.IMPLS if i == "jax" or backend.warp_available()])
    p.add_argument("--tiny", action="store_true")
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    if a.tiny:
        a.num, a.times, a.objects = 2, [0.1], ["drill"]
    names = list(OBJECTS) if a.objects == ["all"] else a.objects
    print(f"device: {jax.devices()[0].platform} | host {platform.node()} | mujoco {mujoco.__version__} | "
          f"{a.num} test pre-grasps x closing times {a.times} s an object")
    print("| object | backend | states | median rel. err | p90 | max | within 5 % | inexact |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    out = {}
    for name in names:
        m, idx, states, f_c = closed_states(name, a.num, a.times)
        scale = np.linalg.norm(f_c.reshape(len(f_c), -1), axis=1)
        loaded = scale >= 1.0
        for impl in a.impls:
            f, inexact = backend_forces(m, idx, impl, states, name)
            err = np.linalg.norm((f - f_c).reshape(len(f), -1), axis=1)[loaded] / scale[loaded]
            row = {"states": int(loaded.sum()), "median": float(np.median(err)) if err.size else float("nan"),
                   "p90": float(np.quantile(err, 0.9)) if err.size else float("nan"),
                   "max": float(err.max()) if err.size else float("nan"),
                   "within_5pct": float(np.mean(err <= 0.05)) if err.size else float("nan"),
                   "inexact": int(inexact.sum())}
            out.setdefault(name, {})[impl] = row
            print(f"| {name} | {impl} | {row['states']} | {100 * row['median']:.1f} % | {100 * row['p90']:.1f} % | "
                  f"{100 * row['max']:.1f} % | {100 * row['within_5pct']:.0f} % | {row['inexact']} |", flush=True)
    if a.out:
        write_json(a.out, out, indent=1)   # atomic; makes the folder
    return out


if __name__ == "__main__":
    main()
