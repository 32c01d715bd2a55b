"""The paper's two non-learning baselines: constant torque (CT) and the physics score, with Wilson intervals.

CT: one constant action (three flexions, spread; fractions of the motor limits) held for the whole episode,
then the environment's drop test; chosen on the train split from the grid ``CT_FLEX_GRID x CT_SPREAD_GRID``
(best train success, ties to the lowest torque) and evaluated once on the reported split.

Physics score of a pre-grasp: the fraction of ``num_trials`` open-loop trials that hold, each trial starting
from a noisy object pose (the env's pose noise: 1.5 cm ball, 0.3 rad), moved out along the approach to where a
guarded approach stops, then closing at ``SCORE_ACTION`` for the episode and the drop test. "P > 0.5" is the
share of a split's pre-grasps scoring above 0.5. Two definitions (``SCORES``):

- ``"kappler"`` (after Kappler et al. 2015, the default): the object is held still while the fingers close
  and released once every finger touches it or has stopped (`ReleaseRule`); a trial holds if the drop test
  then passes (with ``no_slip``, also only if its COM stays within ``drop_radius`` of where it was released,
  up to the drop test);
- ``"drop"`` (the score before issue 21): the object is free from the start; a trial holds if the drop test
  passes.

Both run as one batched, jitted rollout (`ConstantTorqueRollout`) with the actions as a traced argument. Why
these choices, the measured effect of the closing time and how to size a run: docs/assets.md, "Physics scores
and the CT baseline"; the paper's numbers: docs/paper.md, "The paper in numbers". Command line:
``python -m mjx_grasp.baselines`` (`mjx_grasp.baselines_cli`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from mjx_grasp import acting
from mjx_grasp import env as env_lib
from mjx_grasp import paper as paper_lib
from mjx_grasp import noise as noise_lib
from mjx_grasp import objects as objects_lib
from mjx_grasp import c_episode
from mjx_grasp import pregrasps as pregrasps_lib
# Kappler's closing (hold the object until the fingers are done), shared with the C twin: re-exported here.
from mjx_grasp.release import ReleaseRule, fingers_done, medial_indices  # noqa: F401
from mjx_grasp.held_closing import HeldClosing

CT_FLEX_GRID: tuple[float, ...] = (0.25, 0.5, 0.75, 1.0)
CT_SPREAD_GRID: tuple[float, ...] = (-0.5, 0.0, 0.5)
SCORE_ACTION: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 0.0)
NUM_TRIALS = 31
SCORE_THRESHOLD = 0.5
SCORES: tuple[str, ...] = ("kappler", "drop")
ENGINES: tuple[str, ...] = ("jax", "c")          # the env's MJX rollout, or its C MuJoCo twin (c_episode)
PAPER_CT_ACTION = paper_lib.PAPER_CT_ACTION   # the paper's one CT action for every object (mjx_grasp.paper)
DEFAULT_SCORE = "kappler"
# What meta["score"]["definition"] says for each score (bump the version when a definition changes).
SCORE_DEFINITIONS: dict[str, str] = {"kappler": "kappler-freeze-v2", "drop": "drop-v1"}
# v1 (never stored in a shipped set) also required no slip; v2 counts the drop test after the held closing, and
# no slip only with no_slip=True ("+noslip"): in C MuJoCo the slip check mostly counted the object settling
# 3-7 cm into a grasp that then held (docs/assets.md, "Physics scores and the CT baseline").
TABLE_PAD = 512
BATCH_MULTIPLE = 8

# Paper, Table II (single object, multiple pre-grasps, test set), in %: (P > 0.5, CT), from mjx_grasp.paper.
PAPER_TABLE2: dict[str, tuple[float, float]] = {
    name: (row["P>0.5"], row["CT"]) for name, row in paper_lib.PAPER[2].items()}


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
    (the last one padded) and returns numpy arrays of shape ``[len(ids)]``: ``success`` (the drop test passed),
    ``unstable`` and ``displacement`` (m, the drop test's largest COM excursion). ``action`` is ``[4]`` (the same
    for every scene) or ``[len(ids), 4]`` (one per scene), in [-1, 1] (three flexions, spread). Actions are
    traced: new actions reuse the compile, and a whole CT grid fits one batch.

    With ``release`` (Kappler's closing), the object is held from the start and let go by that rule; the
    outputs add ``release_step`` (1-based control step after which it was released), ``capped`` (released by
    the cap or the episode's end, not because all fingers were done), ``hold_drift`` (m, largest COM offset
    from the start while held: 0 up to rounding) and ``slip`` (m, largest COM offset, palm frame, from where
    the object was ``settle`` s after its release, up to the drop test; measured at the end of each control
    step).
    """

    def __init__(self, name: str, pset: pregrasps_lib.PregraspSet, batch: int, preset: str = "paper",
                 release: ReleaseRule | None = None, **overrides):
        self.name = name
        self.batch = int(batch)
        self.num_pregrasps = len(pset)
        self.release = release
        self.env = env_lib.make_env((name,), contacts=False, pose_noise=False, preset=preset,
                                    pregrasps=[_pad_table(pset)], num_envs=self.batch,
                                    **({"hold_object": True} if release is not None else {}), **overrides)
        self._held = None if release is None else HeldClosing(self.env, release)
        self._fn = jax.jit(self._run)
        self._rng = jax.random.PRNGKey(0)   # only feeds observation noise, which is off

    def _run(self, ids: jax.Array, actions: jax.Array, rng: jax.Array) -> dict[str, jax.Array]:
        env, state = self.env, self.env.reset_to(rng, ids)
        if self._held is not None:
            env, state = self._held, self._held.init(state)
        final = acting.generate_unroll(env, state, lambda s, t: (actions, ()), self.env.episode_length,
                                       record=False).final
        m = final.metrics
        return {"success": m["success"] > 0.5, "unstable": m["unstable"] > 0.5, "inexact": m["inexact"] > 0.5,
                "displacement": m["drop_displacement"],
                **({} if self._held is None else HeldClosing.outputs(final))}

    def __call__(self, ids: np.ndarray, action: Sequence[float] | np.ndarray) -> dict[str, np.ndarray]:
        ids = np.asarray(ids, np.int64)
        if ids.ndim != 1 or len(ids) == 0 or ids.min() < 0 or ids.max() >= self.num_pregrasps:
            raise ValueError(f"pre-grasp ids must be a non-empty 1-D array of indices into {self.num_pregrasps} "
                             f"pre-grasps")
        actions = np.asarray(action, np.float32)
        actions = np.broadcast_to(actions.reshape(4), (len(ids), 4)) if actions.size == 4 else actions
        if actions.shape != (len(ids), 4):
            raise ValueError(f"action must be [4] or [{len(ids)}, 4], got {np.shape(action)}")
        out: dict[str, list] = {}
        for start in range(0, len(ids), self.batch):
            chunk = ids[start:start + self.batch]
            pad = self.batch - len(chunk)
            c_ids = np.concatenate([chunk, np.full(pad, chunk[0])]).astype(np.int32)
            c_act = np.concatenate([actions[start:start + len(chunk)], np.zeros((pad, 4), np.float32)])
            res = jax.device_get(self._fn(jnp.asarray(c_ids), jnp.asarray(c_act), self._rng))
            for key, r in res.items():
                out.setdefault(key, []).append(np.asarray(r)[: len(chunk)])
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


def first(ids: np.ndarray, k: int | None) -> np.ndarray:
    """``ids``, or only its first ``k`` (None: all)."""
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
    train_ids = first(pset.split("train"), max_pregrasps)
    eval_ids = first(pset.split(split), max_pregrasps)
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


def paper_ct(name: str, pset: pregrasps_lib.PregraspSet | None = None, split: str = "test",
             rollout=None, max_pregrasps: int | None = None, preset: str = "paper", batch: int = 4096,
             **overrides) -> CTResult:
    """The paper's CT of one object: `PAPER_CT_ACTION` on ``split``, no grid search (``grid`` empty).

    ``rollout``: a built `ConstantTorqueRollout` of ``pset`` or `c_episode.CRollout` (None: an MJX one)."""
    pset = pregrasps_lib.load(name) if pset is None else pset
    ids = first(pset.split(split), max_pregrasps)
    if len(ids) == 0:
        raise ValueError(f"{name}: empty {split!r} split")
    if rollout is None:
        rollout = ConstantTorqueRollout(name, pset, _batch_for(len(ids), batch), preset, **overrides)
    out = rollout(ids, PAPER_CT_ACTION)
    return CTResult(object=name, action=PAPER_CT_ACTION, grid=[], split=split, k=int(out["success"].sum()),
                    n=int(len(ids)), success=out["success"], ids=ids)


# ----------------------------------------------------------------------------------------------------------------
# Physics score
# ----------------------------------------------------------------------------------------------------------------


def perturbed_pregrasps(obj: objects_lib.ObjectModel, pset: pregrasps_lib.PregraspSet, ids: np.ndarray,
                        num_trials: int = NUM_TRIALS, seed: int = 0, pos_radius: float = 0.015,
                        max_angle: float = 0.3, back_off: bool = True,
                        tol: float = pregrasps_lib.PENETRATION_TOL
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
        # The generator's C MuJoCo checker, imported here: CT and the statistics do not need the generation code.
        from mjx_grasp.gen.scene_check import SceneChecker

        checker = SceneChecker(obj)
        for j in range(len(p_n)):
            shift[j] = checker.approach_shift(p_n[j], q_n[j], spread[j], tol)
        p_n[:, 2] += shift
    trials = pregrasps_lib.from_object_pose_in_hand(obj.name, p_n, q_n, spread)
    return trials, shift


def physics_scores(name: str, pset: pregrasps_lib.PregraspSet | None = None, ids: np.ndarray | None = None,
                   num_trials: int = NUM_TRIALS, preset: str = "paper", batch: int = 4096, seed: int = 0,
                   back_off: bool = True, action: Sequence[float] = SCORE_ACTION, obj=None,
                   score: str = DEFAULT_SCORE, release: ReleaseRule = ReleaseRule(), no_slip: bool = False,
                   engine: str = "jax", workers: int = 1, verbose: bool = False,
                   **overrides) -> tuple[np.ndarray, dict]:
    """Physics scores ``[len(ids)]`` (fractions of ``num_trials`` noisy trials held) of pre-grasps ``ids``.

    ``score``: one of ``SCORES`` (module doc); ``release`` is Kappler's rule and ``no_slip`` also requires (a) no
    slip after the release besides (b) the drop test (``score="kappler"`` only). ``engine``: one of ``ENGINES``,
    the env's MJX rollout (``"jax"``; ``batch`` scenes a chunk) or its C MuJoCo twin (``"c"``,
    `mjx_grasp.c_episode`; ``workers`` processes), on the same noisy trials.
    Returns ``(scores, info)``; ``info`` says how they were computed (stored with the scores as ``meta["score"]``).
    """
    if score not in SCORES:
        raise ValueError(f"unknown score {score!r}: expected one of {SCORES}")
    if no_slip and score != "kappler":
        raise ValueError("no_slip is a criterion of the kappler score only")
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}: expected one of {ENGINES}")
    t0 = time.perf_counter()
    pset = pregrasps_lib.load(name) if pset is None else pset
    obj = objects_lib.load(name) if obj is None else obj
    ids = np.arange(len(pset)) if ids is None else np.asarray(ids, np.int64)
    cfg = env_lib.make_config(preset, **dict(overrides))
    trials, shift = perturbed_pregrasps(obj, pset, ids, num_trials, seed, cfg.noise_pos_radius,
                                        cfg.noise_max_angle, back_off)
    t1 = time.perf_counter()
    kappler = score == "kappler"
    if engine == "c":
        rollout = c_episode.CRollout(name, trials, preset, release=release if kappler else None, workers=workers,
                                     verbose=verbose, **overrides)
        engine_info = rollout.settings()
    else:
        rollout = ConstantTorqueRollout(name, trials, _batch_for(len(trials), batch), preset,
                                        release=release if kappler else None, **overrides)
        engine_info = {"engine": "mjx"}
    out = rollout(np.arange(len(trials)), action)
    held_b = out["success"]
    per = lambda x: np.asarray(x, np.float64).reshape(len(ids), num_trials).mean(axis=1)
    info = {
        "score": score, "definition": SCORE_DEFINITIONS[score] + ("+noslip" if kappler and no_slip else ""),
        "num_trials": num_trials, "preset": preset, "overrides": {k: repr(v) for k, v in overrides.items()},
        "episode_steps": cfg.episode_steps, "drop_duration": cfg.drop_duration, "drop_radius": cfg.drop_radius,
        "drop_force": cfg.drop_force, "action": list(action), "seed": seed, "back_off": back_off,
        "noise_pos_radius": cfg.noise_pos_radius, "noise_max_angle": cfg.noise_max_angle,
        **({"impl": cfg.impl} if engine == "jax" else {}), **engine_info,
        "success": (f"held still until the fingers were done, then {'no slip and ' if no_slip else ''}the drop "
                    "test passed (mjx_grasp.baselines module doc)" if kappler
                    else "drop test passed after closing (mjx_grasp.baselines module doc)"),
        "backed_off_fraction": float(np.mean(shift > 0)), "unstable_fraction": float(np.mean(out["unstable"])),
        "n_scored": int(len(ids)),
    }
    if kappler:
        held_a = (out["slip"] <= cfg.drop_radius) & ~out["unstable"]
        held = held_a & held_b if no_slip else held_b
        release_s = out["release_step"] * cfg.ctrl_dt
        info.update(
            release=release.as_dict(), release_cap_s=rule_cap_s(release, cfg),
            release_s_quartiles=[round(float(x), 4) for x in np.percentile(release_s, [25, 50, 75])],
            capped_fraction=float(np.mean(out["capped"])),
            max_hold_drift=float(np.max(out["hold_drift"])),
            slip_fraction=float(np.mean(~held_a)),
            # Per scored pre-grasp (in the order of scored_ids): the share of trials passing (a) no slip and
            # (b) the drop test; the score is the share passing (b), or both with no_slip.
            held_a=[round(float(x), 4) for x in per(held_a)], held_b=[round(float(x), 4) for x in per(held_b)])
    else:
        held = held_b
    scores = per(held)
    info.update(seconds_noise=round(t1 - t0, 2), seconds_rollout=round(time.perf_counter() - t1, 2))
    if verbose:
        extra = (f", released at {info['release_s_quartiles'][1]:.2f} s (median), by the cap "
                 f"{info['capped_fraction']:.0%}, slipped {info['slip_fraction']:.0%}" if kappler else "")
        print(f"  score {name} ({score}): {len(ids)} pre-grasps x {num_trials} trials, mean {scores.mean():.3f}, "
              f"backed off {info['backed_off_fraction']:.0%}{extra}, {time.perf_counter() - t0:.1f} s", flush=True)
    return scores, info


def rule_cap_s(release: ReleaseRule, cfg: env_lib.EnvConfig) -> float:
    """The release cap in effect, s: the rule's, or the episode's length where that is shorter."""
    return round(release.cap_steps(cfg.ctrl_dt, cfg.episode_steps) * cfg.ctrl_dt, 6)


def score_kind(pset: pregrasps_lib.PregraspSet) -> str:
    """Which score a set's stored scores are: one of ``SCORES``, ``"none"`` (never scored) or ``"unknown"``.

    Sets scored before the choice existed (no ``meta["score"]["score"]``) hold drop-test scores."""
    info = pset.meta.get("score")
    if not info:
        return "none"
    if "score" in info:
        return str(info["score"])
    return "drop" if str(info.get("success", "")).startswith("drop test") else "unknown"


def score_and_store(name: str, ids: np.ndarray | None = None, asset_dir=None, **kwargs) -> pregrasps_lib.PregraspSet:
    """Compute the physics scores of pre-grasps ``ids`` (default all) and write them into the pre-grasp file.

    Scores of other pre-grasps are kept only if they are of the same score (`score_kind`); otherwise they become
    NaN, so that one file never mixes two definitions."""
    pset = pregrasps_lib.load(name, asset_dir)
    ids = np.arange(len(pset)) if ids is None else np.asarray(ids, np.int64)
    scores, info = physics_scores(name, pset, ids, **kwargs)
    new = np.array(pset.score, np.float64)
    if score_kind(pset) != info["score"]:
        new[:] = np.nan
    new[ids] = scores
    info["scored_ids"] = "all" if len(ids) == len(pset) else [int(i) for i in ids]
    out = pset.with_scores(new, info)
    pregrasps_lib.save(out, asset_dir)
    return out


def stored_part_scores(pset: pregrasps_lib.PregraspSet, key: str = "held_b") -> np.ndarray:
    """``[len(pset)]`` a stored Kappler criterion's per-pre-grasp share (``"held_a"`` no slip, ``"held_b"`` the drop
    test; `physics_scores`) from ``meta["score"]``, NaN where the last scoring call did not score it or has none."""
    info = pset.meta.get("score") or {}
    out = np.full(len(pset), np.nan)
    if key in info:
        ids = np.arange(len(pset)) if info.get("scored_ids") == "all" else np.asarray(info["scored_ids"], np.int64)
        out[ids] = np.asarray(info[key], np.float64)
    return out


def p_above(pset: pregrasps_lib.PregraspSet, ids: np.ndarray,
            threshold: float = SCORE_THRESHOLD) -> tuple[int, int, int]:
    """``(k, n, missing)``: among pre-grasps ``ids`` with a score, ``k`` of ``n`` score above ``threshold``."""
    s = np.asarray(pset.score)[np.asarray(ids, np.int64)]
    have = np.isfinite(s)
    return int(np.sum(s[have] > threshold)), int(have.sum()), int((~have).sum())


if __name__ == "__main__":   # `python -m mjx_grasp.baselines`: the command line
    import sys

    from mjx_grasp import baselines_cli

    sys.exit(baselines_cli.main())
