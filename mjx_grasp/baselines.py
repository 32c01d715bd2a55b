"""The paper's two non-learning baselines (Merzic et al. 2019, Sec. V-B; SPEC S1): CT and the physics score.

CT (constant torque): an open-loop policy that applies one constant action to the four motors for the whole
episode, then the environment's drop test (in its last ``step``). The action is chosen on the TRAIN split only:
a grid of flexion actions ``CT_FLEX_GRID`` (the same on the three fingers; fractions of the 2 N m motor limit)
times spread actions ``CT_SPREAD_GRID`` (fractions of the 1 N m spread motor), the best by train success (ties:
the first in grid order, i.e. the lowest torque), then evaluated once on the test split. Why a grid: the paper
gives no torque, full torque is not obviously best (a hard, fast closing may push a free object out before the
other fingers arrive), and choosing on train keeps the test number honest.

Physics score (after Kappler et al. 2015): per pre-grasp, ``num_trials`` (31) open-loop grasp trials on noisy
object poses; the score is the fraction of trials that hold, and "P > 0.5" is the share of a split's
pre-grasps whose score exceeds 0.5. One trial:
- noise (SPEC S1, `mjx_grasp.noise.noisy_pose`): the object's pose relative to the hand is perturbed, position
  by an offset uniform in a 1.5 cm ball, orientation by a rotation about its COM, axis uniform on the sphere,
  angle uniform in [-0.3, 0.3] rad (hand-frame axes). This is the planner's pose error: the hand goes where the
  pre-grasp says, the object is elsewhere;
- guarded approach: the open hand comes in along its approach direction and stops at the first contact deeper
  than 1 mm (`pregrasps.SceneChecker.approach_shift`, C MuJoCo, sampled every 5 mm from outside the object,
  refined to 0.16 mm); where the displaced object blocks the way, the trial starts there, farther out, instead of
  with the object inside the hand (which would be decided by the solver's penetration recovery, not by the
  grasp). The stored pre-grasps themselves are reachable this way (the generator checks it), so a noise-free
  trial starts exactly at its pre-grasp;
- closing: constant action (1, 1, 1, 0) (full flexion torque, spread motor off) for the whole episode of the
  chosen preset (``--episode-steps`` overrides its length), then the environment's drop test. The stored
  scores (assets/pregrasps, test split, H200 2026-12-13) use the paper preset's 10 s episode, the same episode
  as CT and the learned policies. A shorter closing (``--episode-steps 200``: 2 s, Kappler's "close, then
  test") scores higher, since over 10 s of full torque a free (gravity-off) object is often squeezed out:
  measured on the H200, P>0.5 on the test split with 2 s / 10 s: bottle 7.3 / 0.7 %, drill 9.3 / 4.7 %,
  hammer 41.3 / 32.7 %, donut 0.7 / 0.7 % (in C MuJoCo full-torque CT holds 33 % of the drill's pre-grasps
  after 1 s of closing and 21 % after 10 s; benchmarks/RESULTS.md, solver fidelity);
- success ("held"): the drop test passes, i.e. the object's centre of mass stays within ``drop_radius``
  (2.5 cm) of where it was after closing while 12 N push it along its "up" for ``drop_duration`` (0.5 s) and
  then down for as long, and the scene never went numerically unstable.
Differences from Kappler's simulator: there contacts were resolved only once all fingers touched or were
closed; here the object is free (gravity off) during closing, so a finger can push it away. The noise keys are
``fold_in(fold_in(PRNGKey(seed), object index), pre-grasp index)``, so a pre-grasp's trials do not depend on
which other pre-grasps are scored.

Each evaluation is one batched, jitted rollout of the environment (`ConstantTorqueRollout`): the scenes of a
call are padded to one fixed batch size (chunks of at most ``--batch`` scenes), and the actions are a traced
per-scene argument, so the whole CT grid (every train pre-grasp under every candidate action) runs as one batch
and the test evaluation reuses the same compiled program. The physics score builds a `PregraspSet` of the
perturbed trials and runs them through the same kind of rollout. Pre-grasp tables are padded to a multiple of
``TABLE_PAD`` entries: jax (0.12) hoists closed-over arrays out of the program as arguments, so the CT and the
score rollouts of one object at one batch size lower to the same program, and the second one is a hit of the
persistent compilation cache (``--jax-cache``; measured on CPU: about 10 s of tracing instead of 40-50 s).

CLI (prints the P>0.5 and CT columns of Table II with 95 % Wilson intervals beside the paper's, writes
``table.md``, ``baselines.csv`` and ``baselines.json`` under ``--out``)::

    python -m mjx_grasp.baselines --objects all --split test [--preset short] [--num-trials 31]
        [--compute-scores] [--max-pregrasps K] [--batch 4096] [--out results/baselines]

``--compute-scores`` runs the physics-score pass first and writes the scores into the pre-grasp files (the
content hash is recomputed; ``meta["score"]`` records the settings); without it the stored scores are used.
``--merge`` keeps the rows of other objects already in ``--out``, so the full pass can run object by object.

Sizes. The full pass (paper preset: 1000 + 100 steps an episode; 31 trials of 150 test pre-grasps, 4650 scenes
an object; CT: 12 x 350 train scenes plus 150 test) is for a GPU. CPU-sized runs: ``--preset short`` (or
``tiny``), ``--max-pregrasps 8 --num-trials 2 --batch 16`` (about 1.5-3 min an object on 2 cores, most of it
compile).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import sys
import time
from pathlib import Path
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from mjx_grasp import env as env_lib
from mjx_grasp import noise as noise_lib
from mjx_grasp import objects as objects_lib
from mjx_grasp import pregrasps as pregrasps_lib

CT_FLEX_GRID: tuple[float, ...] = (0.25, 0.5, 0.75, 1.0)
CT_SPREAD_GRID: tuple[float, ...] = (-0.5, 0.0, 0.5)
SCORE_ACTION: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 0.0)
NUM_TRIALS = 31
SCORE_THRESHOLD = 0.5
TABLE_PAD = 512
BATCH_MULTIPLE = 8

# Paper, Table II (single object, multiple pre-grasps, test set), in %: (P > 0.5, CT).
PAPER_TABLE2: dict[str, tuple[float, float]] = {
    "donut": (48.0, 48.3),
    "bottle": (22.1, 51.5),
    "hammer": (26.4, 34.9),
    "drill": (7.3, 20.7),
    "tape": (15.6, 33.3),
}


# ----------------------------------------------------------------------------------------------------------------
# Statistics
# ----------------------------------------------------------------------------------------------------------------


def wilson_interval(k: float, n: float, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion ``k / n`` (default 95 %). ``n == 0`` gives (0, 1)."""
    if n < 0 or k < 0 or k > n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    if n == 0:
        return 0.0, 1.0
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


# ----------------------------------------------------------------------------------------------------------------
# Batched constant-action rollouts
# ----------------------------------------------------------------------------------------------------------------


def _round_up(x: int, m: int) -> int:
    return max(m, -(-x // m) * m)


def _pad_table(pset: pregrasps_lib.PregraspSet, multiple: int = TABLE_PAD) -> pregrasps_lib.PregraspSet:
    """``pset`` with its first entry repeated up to a multiple of ``multiple`` entries (never indexed)."""
    n = len(pset)
    extra = _round_up(n, multiple) - n
    if extra == 0:
        return pset
    ids = np.concatenate([np.arange(n), np.zeros(extra, np.int64)])
    return pset.select(ids)


class ConstantTorqueRollout:
    """One object's environment and one jitted function: every scene holds one constant action for the episode.

    ``__call__(ids, action)`` runs the pre-grasps ``ids`` (indices into ``pset``) in chunks of ``batch`` scenes
    (the last one padded) and returns numpy ``{"success", "unstable", "displacement"}`` of shape ``[len(ids)]``.
    ``action`` is ``[4]`` (the same for every scene) or ``[len(ids), 4]`` (one per scene), in [-1, 1] (three
    flexions, spread). Actions are traced: new actions reuse the compile, and a whole CT grid fits one batch.
    """

    def __init__(self, name: str, pset: pregrasps_lib.PregraspSet, batch: int, preset: str = "paper",
                 **overrides):
        self.name = name
        self.batch = int(batch)
        self.num_pregrasps = len(pset)
        self.env = env_lib.make_env((name,), contacts=False, pose_noise=False, preset=preset,
                                    pregrasps=[_pad_table(pset)], num_envs=self.batch, **overrides)
        self._fn = jax.jit(self._run)
        self._rng = jax.random.PRNGKey(0)   # only feeds observation noise, which is off

    def _run(self, ids: jax.Array, actions: jax.Array, rng: jax.Array):
        env = self.env
        state = env.reset_to(rng, ids)
        state = jax.lax.fori_loop(0, env.episode_length, lambda _, s: env.step(s, actions), state)
        m = state.metrics
        return m["success"] > 0.5, m["unstable"] > 0.5, m["drop_displacement"]

    def __call__(self, ids: np.ndarray, action: Sequence[float] | np.ndarray) -> dict[str, np.ndarray]:
        ids = np.asarray(ids, np.int64)
        if ids.ndim != 1 or len(ids) == 0 or ids.min() < 0 or ids.max() >= self.num_pregrasps:
            raise ValueError(f"pre-grasp ids must be a non-empty 1-D array of indices into {self.num_pregrasps} "
                             f"pre-grasps")
        actions = np.asarray(action, np.float32)
        actions = np.broadcast_to(actions.reshape(4), (len(ids), 4)) if actions.size == 4 else actions
        if actions.shape != (len(ids), 4):
            raise ValueError(f"action must be [4] or [{len(ids)}, 4], got {np.shape(action)}")
        out = {"success": [], "unstable": [], "displacement": []}
        for start in range(0, len(ids), self.batch):
            chunk = ids[start:start + self.batch]
            pad = self.batch - len(chunk)
            c_ids = np.concatenate([chunk, np.full(pad, chunk[0])]).astype(np.int32)
            c_act = np.concatenate([actions[start:start + len(chunk)], np.zeros((pad, 4), np.float32)])
            res = jax.device_get(self._fn(jnp.asarray(c_ids), jnp.asarray(c_act), self._rng))
            for key, r in zip(out, res):
                out[key].append(np.asarray(r)[: len(chunk)])
        return {k: np.concatenate(v) for k, v in out.items()}


def _batch_for(n: int, batch: int) -> int:
    """Scenes per chunk for ``n`` scenes with at most ``batch`` a chunk: as few chunks, as little padding."""
    chunks = -(-n // max(1, batch))
    return _round_up(-(-n // chunks), BATCH_MULTIPLE)


# ----------------------------------------------------------------------------------------------------------------
# CT baseline
# ----------------------------------------------------------------------------------------------------------------


@dataclasses.dataclass
class CTResult:
    object: str
    action: tuple[float, float, float, float]     # the chosen constant action
    grid: list[dict]                              # per candidate: action, train k, n
    split: str
    k: int                                        # successes on the evaluated split
    n: int
    success: np.ndarray                           # [n] per pre-grasp of the evaluated split
    ids: np.ndarray                               # [n] their indices

    @property
    def rate(self) -> float:
        return self.k / self.n if self.n else float("nan")


def ct_grid(flex: Sequence[float] = CT_FLEX_GRID, spread: Sequence[float] = CT_SPREAD_GRID) -> list[tuple]:
    return [(f, f, f, s) for f in flex for s in spread]


def _first(ids: np.ndarray, k: int | None) -> np.ndarray:
    return ids if k is None else ids[:k]


def constant_torque(name: str, pset: pregrasps_lib.PregraspSet | None = None, split: str = "test",
                    preset: str = "paper", grid: Sequence[Sequence[float]] | None = None, batch: int = 4096,
                    max_pregrasps: int | None = None, rollout: ConstantTorqueRollout | None = None,
                    verbose: bool = False, **overrides) -> CTResult:
    """CT baseline of one object: grid search on the train split, one evaluation on ``split``.

    ``max_pregrasps`` keeps the first K pre-grasps of each split (CPU-sized runs). ``rollout`` reuses a built
    `ConstantTorqueRollout` of this ``pset`` (then ``preset``, ``batch`` and ``overrides`` are its own).
    """
    pset = pregrasps_lib.load(name) if pset is None else pset
    grid = ct_grid() if grid is None else [tuple(float(x) for x in g) for g in grid]
    train_ids = _first(pset.split("train"), max_pregrasps)
    eval_ids = _first(pset.split(split), max_pregrasps)
    if len(train_ids) == 0 or len(eval_ids) == 0:
        raise ValueError(f"{name}: empty train or {split!r} split")
    n_train = len(train_ids)
    if rollout is None:
        rollout = ConstantTorqueRollout(name, pset, _batch_for(len(grid) * n_train, batch), preset, **overrides)
    # The whole grid in one batch: every train pre-grasp under every candidate action.
    t0 = time.perf_counter()
    held = rollout(np.tile(train_ids, len(grid)), np.repeat(np.asarray(grid, np.float32), n_train, axis=0))
    held = held["success"].reshape(len(grid), n_train)
    results = [{"action": list(a), "train_k": int(h.sum()), "train_n": int(n_train)} for a, h in zip(grid, held)]
    if verbose:
        print(f"  CT {name}: {len(grid)} actions x {n_train} train pre-grasps in {time.perf_counter() - t0:.1f} s: "
              + ", ".join(f"{tuple(r['action'][::3])}: {r['train_k']}" for r in results), flush=True)
    best = max(range(len(grid)), key=lambda i: (results[i]["train_k"], -i))
    action = tuple(grid[best])
    out = rollout(eval_ids, action)
    return CTResult(object=name, action=action, grid=results, split=split, k=int(out["success"].sum()),
                    n=int(len(eval_ids)), success=out["success"], ids=eval_ids)


# ----------------------------------------------------------------------------------------------------------------
# Physics score
# ----------------------------------------------------------------------------------------------------------------


def perturbed_pregrasps(obj: objects_lib.ObjectModel, pset: pregrasps_lib.PregraspSet, ids: np.ndarray,
                        num_trials: int = NUM_TRIALS, seed: int = 0, pos_radius: float = 0.015,
                        max_angle: float = 0.3, back_off: bool = True,
                        tol: float = pregrasps_lib.GeneratorConfig.penetration_tol
                        ) -> tuple[pregrasps_lib.PregraspSet, np.ndarray]:
    """The noisy trials of pre-grasps ``ids``: a set of ``len(ids) * num_trials`` pre-grasps (pre-grasp major).

    Returns ``(trials, shift [len(ids) * num_trials] m)``: the guarded-approach shift of each trial (module doc).
    """
    ids = np.asarray(ids, np.int64)
    pos, quat = pset.object_pose_in_hand()
    obj_index = objects_lib.OBJECTS.index(obj.name) if obj.name in objects_lib.OBJECTS else 0
    base = jax.random.fold_in(jax.random.PRNGKey(seed), obj_index)

    def one(i, p, q):
        keys = jax.random.split(jax.random.fold_in(base, i), num_trials)
        return jax.vmap(lambda k: noise_lib.noisy_pose(k, p[None], q[None], pos_radius, max_angle))(keys)

    with jax.default_device(jax.devices("cpu")[0]):
        p_n, q_n = jax.jit(jax.vmap(one))(jnp.asarray(ids), jnp.asarray(pos[ids], jnp.float32),
                                         jnp.asarray(quat[ids], jnp.float32))
    p_n = np.asarray(p_n, np.float64).reshape(-1, 3)
    q_n = np.asarray(q_n, np.float64).reshape(-1, 4)
    q_n /= np.linalg.norm(q_n, axis=-1, keepdims=True)
    spread = np.repeat(np.asarray(pset.spread)[ids], num_trials)
    shift = np.zeros(len(p_n))
    if back_off:
        checker = pregrasps_lib.SceneChecker(obj)
        for j in range(len(p_n)):
            shift[j] = checker.approach_shift(p_n[j], q_n[j], spread[j], tol)
        p_n[:, 2] += shift
    trials = pregrasps_lib.from_object_pose_in_hand(obj.name, p_n, q_n, spread)
    return trials, shift


def physics_scores(name: str, pset: pregrasps_lib.PregraspSet | None = None, ids: np.ndarray | None = None,
                   num_trials: int = NUM_TRIALS, preset: str = "paper", batch: int = 4096, seed: int = 0,
                   back_off: bool = True, action: Sequence[float] = SCORE_ACTION, obj=None,
                   verbose: bool = False, **overrides) -> tuple[np.ndarray, dict]:
    """Physics scores ``[len(ids)]`` (fractions of ``num_trials`` noisy trials held) of pre-grasps ``ids``.

    Returns ``(scores, info)``; ``info`` says how they were computed (stored with the scores).
    """
    t0 = time.perf_counter()
    pset = pregrasps_lib.load(name) if pset is None else pset
    obj = objects_lib.load(name) if obj is None else obj
    ids = np.arange(len(pset)) if ids is None else np.asarray(ids, np.int64)
    cfg = env_lib.make_config(preset, **dict(overrides))
    trials, shift = perturbed_pregrasps(obj, pset, ids, num_trials, seed, cfg.noise_pos_radius,
                                        cfg.noise_max_angle, back_off)
    t1 = time.perf_counter()
    rollout = ConstantTorqueRollout(name, trials, _batch_for(len(trials), batch), preset, **overrides)
    out = rollout(np.arange(len(trials)), action)
    held = out["success"].reshape(len(ids), num_trials)
    scores = held.mean(axis=1)
    info = {
        "num_trials": num_trials, "preset": preset, "overrides": {k: repr(v) for k, v in overrides.items()},
        "episode_steps": cfg.episode_steps, "drop_duration": cfg.drop_duration, "drop_radius": cfg.drop_radius,
        "drop_force": cfg.drop_force, "action": list(action), "seed": seed, "back_off": back_off,
        "noise_pos_radius": cfg.noise_pos_radius, "noise_max_angle": cfg.noise_max_angle,
        "success": "drop test passed after closing (mjx_grasp.baselines module doc)",
        "backed_off_fraction": float(np.mean(shift > 0)), "unstable_fraction": float(np.mean(out["unstable"])),
        "n_scored": int(len(ids)), "seconds_noise": round(t1 - t0, 2),
        "seconds_rollout": round(time.perf_counter() - t1, 2),
    }
    if verbose:
        print(f"  score {name}: {len(ids)} pre-grasps x {num_trials} trials, mean {scores.mean():.3f}, "
              f"backed off {info['backed_off_fraction']:.0%}, {time.perf_counter() - t0:.1f} s", flush=True)
    return scores, info


def score_and_store(name: str, ids: np.ndarray | None = None, asset_dir=None, **kwargs) -> pregrasps_lib.PregraspSet:
    """Compute the physics scores of pre-grasps ``ids`` (default all) and write them into the pre-grasp file."""
    pset = pregrasps_lib.load(name, asset_dir)
    ids = np.arange(len(pset)) if ids is None else np.asarray(ids, np.int64)
    scores, info = physics_scores(name, pset, ids, **kwargs)
    new = np.array(pset.score, np.float64)
    new[ids] = scores
    info["scored_ids"] = "all" if len(ids) == len(pset) else [int(i) for i in ids]
    out = pset.with_scores(new, info)
    pregrasps_lib.save(out, asset_dir)
    return out


def p_above(pset: pregrasps_lib.PregraspSet, ids: np.ndarray,
            threshold: float = SCORE_THRESHOLD) -> tuple[int, int, int]:
    """``(k, n, missing)``: among pre-grasps ``ids`` with a score, ``k`` of ``n`` score above ``threshold``."""
    s = np.asarray(pset.score)[np.asarray(ids, np.int64)]
    have = np.isfinite(s)
    return int(np.sum(s[have] > threshold)), int(have.sum()), int((~have).sum())


# ----------------------------------------------------------------------------------------------------------------
# CLI
# ----------------------------------------------------------------------------------------------------------------


def _pct(k: int, n: int) -> str:
    if n == 0:
        return "n/a"
    lo, hi = wilson_interval(k, n)
    return f"{100 * k / n:.1f} [{100 * lo:.1f}, {100 * hi:.1f}] ({k}/{n})"


def _jsonable(x):
    if isinstance(x, np.generic):
        return x.item()
    return str(x)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mjx_grasp.baselines",
                                 description="The P>0.5 and CT baselines of the paper's Table II.")
    ap.add_argument("--objects", nargs="+", default=["all"], help="object names or 'all'")
    ap.add_argument("--split", default="test", choices=["train", "test", "all"], help="split to report")
    ap.add_argument("--preset", default="paper", choices=sorted(env_lib.PRESETS))
    ap.add_argument("--episode-steps", type=int, default=None, help="override the preset's episode length")
    ap.add_argument("--num-trials", type=int, default=NUM_TRIALS, help="noisy trials per pre-grasp (score)")
    ap.add_argument("--compute-scores", action="store_true",
                    help="run the physics-score pass first and write the scores into the pre-grasp files")
    ap.add_argument("--score-split", default="all", choices=["train", "test", "all"],
                    help="pre-grasps to score with --compute-scores (default all; the table needs only --split)")
    ap.add_argument("--no-guarded-approach", action="store_true",
                    help="score trials start at the noisy pose even where the object is inside the open hand")
    ap.add_argument("--skip-ct", action="store_true", help="only the P>0.5 column")
    ap.add_argument("--max-pregrasps", type=int, default=None,
                    help="use only the first K pre-grasps of each split (CPU-sized runs)")
    ap.add_argument("--batch", type=int, default=4096, help="most scenes in one jitted rollout")
    ap.add_argument("--impl", default="jax", choices=("jax", "warp"), help="physics (docs/physics.md)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the score's pose noise")
    ap.add_argument("--pregrasp-dir", default=None, help="pre-grasp files (default assets/pregrasps)")
    ap.add_argument("--out", default="results/baselines", help="folder for table.md, baselines.csv/json")
    ap.add_argument("--merge", action="store_true",
                    help="keep the other objects' rows of an earlier run in --out (run object by object)")
    ap.add_argument("--jax-cache", default=str(Path(__file__).resolve().parents[1] / ".jax_cache"),
                    help="persistent XLA compilation cache ('' to disable)")
    args = ap.parse_args(argv)
    names = list(objects_lib.OBJECTS) if args.objects == ["all"] else args.objects
    for n in names:
        if n not in objects_lib.OBJECTS:
            ap.error(f"unknown object {n!r}: expected 'all' or names from {objects_lib.OBJECTS}")
    if args.jax_cache:
        jax.config.update("jax_compilation_cache_dir", args.jax_cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    overrides = {} if args.episode_steps is None else {"episode_steps": args.episode_steps}
    if args.impl != "jax":
        overrides["impl"] = args.impl
    t_all = time.perf_counter()
    rows = []
    for name in names:
        t0 = time.perf_counter()
        print(f"{name}:", flush=True)
        pset = pregrasps_lib.load(name, args.pregrasp_dir)
        if args.compute_scores:
            ids = _first(pset.split(args.score_split), args.max_pregrasps)
            if args.score_split != args.split:   # with --max-pregrasps, make sure the reported ones are scored
                ids = np.union1d(ids, _first(pset.split(args.split), args.max_pregrasps))
            pset = score_and_store(name, ids, args.pregrasp_dir, num_trials=args.num_trials, preset=args.preset,
                                   batch=args.batch, seed=args.seed, back_off=not args.no_guarded_approach,
                                   verbose=True, **overrides)
        rep_ids = _first(pset.split(args.split), args.max_pregrasps)
        pk, pn, missing = p_above(pset, rep_ids)
        if missing:
            print(f"  {missing} of {len(rep_ids)} reported pre-grasps have no physics score "
                  f"(run with --compute-scores)", flush=True)
        row = {"object": name, "split": args.split, "preset": args.preset,
               "episode_steps": env_lib.make_config(args.preset, **overrides).episode_steps,
               "num_trials": pset.meta.get("score", {}).get("num_trials", ""),
               "p05_k": pk, "p05_n": pn, "p05_missing": missing, "p05_paper": PAPER_TABLE2[name][0],
               "ct_paper": PAPER_TABLE2[name][1]}
        if pn:
            lo, hi = wilson_interval(pk, pn)
            row.update(p05_pct=100 * pk / pn, p05_lo=100 * lo, p05_hi=100 * hi)
        if not args.skip_ct:
            ct = constant_torque(name, pset, args.split, args.preset, batch=args.batch,
                                 max_pregrasps=args.max_pregrasps, verbose=True, **overrides)
            lo, hi = wilson_interval(ct.k, ct.n)
            best = next(g for g in ct.grid if tuple(g["action"]) == ct.action)
            row.update(ct_k=ct.k, ct_n=ct.n, ct_pct=100 * ct.rate, ct_lo=100 * lo, ct_hi=100 * hi,
                       ct_flex=ct.action[0], ct_spread=ct.action[3],
                       ct_train_pct=100 * best["train_k"] / best["train_n"], ct_grid=ct.grid)
        row["seconds"] = round(time.perf_counter() - t0, 1)
        rows.append(row)
        print(f"  done in {row['seconds']} s", flush=True)

    out = Path(args.out)
    for r in rows:
        r["max_pregrasps"] = args.max_pregrasps
    if args.merge and (out / "baselines.json").is_file():
        old = json.loads((out / "baselines.json").read_text()).get("rows", [])
        rows = [r for r in old if r["object"] not in names] + rows
        rows.sort(key=lambda r: objects_lib.OBJECTS.index(r["object"]))
    settings = {(r["split"], r["preset"], r["episode_steps"], r["num_trials"], r.get("max_pregrasps")) for r in rows}
    if len(settings) == 1:
        caption = (f"Baselines on the {args.split} split, preset {args.preset!r} (episode {rows[0]['episode_steps']} "
                   f"steps), physics score from {rows[0]['num_trials'] or '?'} trials"
                   + (f", first {args.max_pregrasps} pre-grasps per split" if args.max_pregrasps else ""))
    else:
        caption = "Baselines (rows of different settings, see baselines.csv)"
    lines = [
        caption + ". Success %, [95 % Wilson interval], (k/n); paper: Table II.",
        "",
        "| object | P>0.5 ours | P>0.5 paper | CT ours | CT paper | CT action (flex, spread) | CT train |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        ct = _pct(r["ct_k"], r["ct_n"]) if "ct_k" in r else "skipped"
        act = f"({r['ct_flex']:g}, {r['ct_spread']:g})" if "ct_k" in r else ""
        tr = f"{r['ct_train_pct']:.1f}" if "ct_k" in r else ""
        lines.append(f"| {r['object']} | {_pct(r['p05_k'], r['p05_n'])} | {r['p05_paper']:.1f} | {ct} | "
                     f"{r['ct_paper']:.1f} | {act} | {tr} |")
    table = "\n".join(lines)
    print()
    print(table)
    out.mkdir(parents=True, exist_ok=True)
    (out / "table.md").write_text(table + "\n")
    cols = ["object", "split", "preset", "episode_steps", "num_trials", "max_pregrasps", "p05_k", "p05_n", "p05_missing", "p05_pct",
            "p05_lo", "p05_hi", "p05_paper", "ct_k", "ct_n", "ct_pct", "ct_lo", "ct_hi", "ct_paper", "ct_flex",
            "ct_spread", "ct_train_pct", "seconds"]
    with open(out / "baselines.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({c: (f"{r[c]:.2f}" if isinstance(r.get(c), float) else r.get(c, "")) for c in cols})
    (out / "baselines.json").write_text(json.dumps({"args": vars(args), "rows": rows}, indent=1, default=_jsonable)
                                        + "\n")
    print(f"\nwrote {out / 'table.md'}, {out / 'baselines.csv'}, {out / 'baselines.json'} "
          f"({time.perf_counter() - t_all:.1f} s in all)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
