"""Where the physics time goes, and what each speed lever buys (issue 7: prediction -> change -> measurement).

Raw batched ``mjx.step`` of one object's scene (no env: no force extraction, reward or observation), from the
stored pre-grasps with a constant closing torque, timed for named variants of the scene:

- ``default``: ``SceneConfig()`` as shipped;
- ``iter<N>_ls<M>``: Newton with N iterations and M line-search steps;
- ``nopalm``: the palm box's contact pairs removed (not a valid scene: it shows what the palm pairs cost);
- ``palmplane``: ``SceneConfig(palm_collision="plane")``, the palm's pairs on a plane at its contact surface (a
  candidate lever: plane collisions are MJX's cheapest; a half-space also blocks what would pass beside the
  palm, so its outcomes must be checked: ``benchmarks/solver_fidelity.py --settings 2/4:plane``); suffixes ``_nopalm`` / ``_palmplane`` combine
  with ``iter<N>_ls<M>``;
- ``meshcopies``: ``SceneConfig(share_meshes=False)``, every mesh piece its own mesh asset, as before the
  lever of 2026-12-13 (the same surfaces; MJX then runs one collision group per mesh: the tape's 24 instead of 2);
- ``allpairs``: ``SceneConfig(max_pairs=0)``, every candidate pair collided (``default`` culls the objects in
  ``scene.VALIDATED_MAX_PAIRS``);
- ``cull<K>``: ``SceneConfig(max_pairs=K)``, at most K pairs of each collision group collided, the closest by
  broadphase.py's segment-aware bound (exact while no pair that may touch is left out; the rows report the
  largest such overflow seen at the end of a timed call);
- stages of the default step: ``collision`` (kinematics + collision), ``position`` (``mjx.fwd_position``: also
  inertia, factorisation, constraint rows), so the solver's share is ``step - position``.

    python benchmarks/physics_ablation.py --objects drill --batch 32768 --variants default iter1_ls4 nopalm stages
    python benchmarks/physics_ablation.py --tiny     # CPU smoke test

Prints one Markdown row per measurement as it finishes (so a cut-off run still reports), then the table;
``--out`` writes JSON.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import re
import statistics
import sys
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from throughput import device_description, write_results  # benchmarks/ is on sys.path (script dir or tests)

from mjx_grasp import OBJECTS, broadphase, env as env_lib, hand as hand_lib, objects as objects_lib, scene as scene_lib

CLOSING = np.array([0.6, 0.6, 0.6, 0.0], np.float32)


def _variant(name: str) -> tuple[scene_lib.SceneConfig, bool]:
    """(scene config, drop the palm's pairs) of a variant name."""
    cfg = scene_lib.SceneConfig()
    if name in ("default", "stages"):
        return cfg, False
    if name == "nopalm":
        return cfg, True
    if name == "palmplane":
        return dataclasses.replace(cfg, palm_collision="plane"), False
    if name == "meshcopies":
        return dataclasses.replace(cfg, share_meshes=False), False
    if name == "allpairs":
        return dataclasses.replace(cfg, max_pairs=0), False
    if m := re.fullmatch(r"cull(\d+)", name):
        return dataclasses.replace(cfg, max_pairs=int(m[1])), False
    m = re.fullmatch(r"iter(\d+)_ls(\d+)(_nopalm|_palmplane)?", name)
    if not m:
        raise ValueError(f"unknown variant {name!r}")
    cfg = dataclasses.replace(cfg, solver_iterations=int(m[1]), ls_iterations=int(m[2]))
    if m[3] == "_palmplane":
        cfg = dataclasses.replace(cfg, palm_collision="plane")
    return cfg, m[3] == "_nopalm"


def _model(name: str, cfg: scene_lib.SceneConfig, drop_palm: bool) -> mujoco.MjModel:
    xml = scene_lib.scene_xml(objects_lib.load(name), cfg)
    if drop_palm:
        xml = "\n".join(l for l in xml.splitlines() if f'geom2="{hand_lib.PALM_GEOM}"' not in l)
    return mujoco.MjModel.from_xml_string(xml)


def _initial(name: str, mjm: mujoco.MjModel, batch: int) -> tuple[mjx.Model, mjx.Data]:
    """Batched data of ``mjm`` at the env's reset states (train pre-grasps, drawn with seed 0)."""
    env = env_lib.make_env((name,), preset="paper", num_envs=batch, episode_steps=10**9)
    # The qpos env.reset(PRNGKey(0)) starts from, without compiling the env's reset program for poses alone.
    s = env.scenes[0]
    qpos = jax.vmap(lambda i: env.start_qpos(s, i))(env.reset_pregrasps(jax.random.PRNGKey(0))[1][0])
    m = mjx.put_model(mjm)
    template = mjx.make_data(m)
    d = jax.jit(jax.vmap(lambda q: broadphase.forward(m, template.replace(qpos=q, ctrl=jnp.asarray(CLOSING)))))(qpos)
    return m, jax.block_until_ready(d)


def _time(fn, d, steps: int, repeats: int) -> tuple[float, float, mjx.Data]:
    """(seconds per call of ``steps`` applications of ``fn`` (median), compile seconds, the last state)."""
    def run(d):
        return jax.lax.fori_loop(0, steps, lambda _, x: fn(x), d)
    t0 = time.perf_counter()
    compiled = jax.jit(run).lower(d).compile()
    compile_s = time.perf_counter() - t0
    out = jax.block_until_ready(compiled(d))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(compiled(out))
        times.append(time.perf_counter() - t0)
    if not bool(jnp.all(jnp.isfinite(out.qpos))):
        print("  (some scenes went non-finite)", flush=True)
    return statistics.median(times), compile_s, out


def bench(name: str, variant: str, batch: int, steps: int, repeats: int) -> list[dict]:
    cfg, drop_palm = _variant(variant)
    mjm = _model(name, cfg, drop_palm)
    m, d = _initial(name, mjm, batch)
    # Every stage is traced inside broadphase.tight_broadphase (below), so mjx.step / mjx.fwd_position use
    # broadphase.collision: MJX's own driver (tests/test_broadphase.py), with its cull where the scene has one.
    stages = {"step": lambda x: mjx.step(m, x)}
    if variant == "stages":
        stages = {
            "collision": lambda x: broadphase.collision(m, mjx.kinematics(m, x)),
            "position": lambda x: mjx.fwd_position(m, x),
            "step": lambda x: mjx.step(m, x),
        }
    rows = []
    for stage, f in stages.items():
        with broadphase.tight_broadphase():
            t, c, out = _time(jax.vmap(f), d, steps, repeats)
        over = int(jax.jit(jax.vmap(lambda x: broadphase.overflow(m, x)))(out).max())
        rows.append({"object": name, "variant": variant, "stage": stage, "batch": batch, "overflow": over,
                     "contact_slots": int(d._impl.contact.dist.shape[-1]),
                     "per_s": batch * steps / t, "ms_per_batch_step": 1e3 * t / steps, "compile_s": c,
                     "solver_iterations": cfg.solver_iterations, "ls_iterations": cfg.ls_iterations})
        print(_row(rows[-1]), flush=True)
    return rows


def _row(r: dict) -> str:
    return (f"| {r['object']} | {r['variant']} | {r['stage']} | {r['batch']:,} | {r['contact_slots']} | "
            f"{r['per_s']:,.0f} | {r['ms_per_batch_step']:.2f} | {r['compile_s']:.1f} | {r['overflow']} |")


HEAD = ("| object | variant | stage | batch | contact slots | calls/s (scene-steps) | ms per batch step | compile s | overflow |\n"
        "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |")


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--objects", nargs="+", default=["drill"], help="names or 'all'")
    p.add_argument("--variants", nargs="+", default=["default", "iter1_ls4", "nopalm", "stages"])
    p.add_argument("--batch", type=int, default=32768)
    p.add_argument("--steps", type=int, default=20, help="physics steps per timed call")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--tiny", action="store_true", help="CPU smoke size")
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    if a.tiny:
        a.batch, a.steps, a.repeats = 2, 2, 1
    names = list(OBJECTS) if a.objects == ["all"] else a.objects
    header = (f"device: {device_description()} | host: {platform.node()} "
              f"{os.cpu_count()} cores | jax {jax.__version__} | mujoco {mujoco.__version__} | "
              f"python {sys.version.split()[0]}")
    print(header + "\n" + HEAD, flush=True)
    rows = []
    for name in names:
        for v in a.variants:
            try:
                rows += bench(name, v, a.batch, a.steps, a.repeats)
            except Exception as e:  # one failed variant (e.g. out of memory) must not lose the others
                print(f"{name} {v}: failed: {type(e).__name__}: {str(e)[:200]}", flush=True)
    print("\n" + header + "\n" + HEAD + "\n" + "\n".join(_row(r) for r in rows))
    if a.out:
        write_results(a.out, header, rows)
    return rows


if __name__ == "__main__":
    main()
