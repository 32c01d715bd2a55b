"""The training loop: `train` runs jitted TRPO iterations, logs, checkpoints and resumes exactly (the algorithm
itself is train/trpo/algorithm.py)."""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import time
from typing import Any, Callable

import jax
import numpy as np

from train import checkpoint as ckpt
from train import sharding
from train.protocol import BatchedEnv
from train.trpo.algorithm import Metrics, TrainState, check_obs_seen, critic_input_size, init_state, run_iterations
from train.trpo.config import TRPOConfig, upgrade_meta

log = logging.getLogger("train.trpo")


def _meta(env: BatchedEnv, config: TRPOConfig, num_runs: int, seed: int, obs_seen: Any = None) -> dict[str, Any]:
    """What a checkpoint must agree with to be resumed by this training run."""
    meta = {
        "config": dataclasses.asdict(config),
        "num_runs": num_runs,
        "seed": seed,
        "num_envs": env.num_envs,
        "observation_size": env.observation_size,
        "action_size": env.action_size,
        "episode_length": env.episode_length,
    }
    # The episodes themselves (objects, pre-grasps, physics, backend), where the env can say (GraspEnv.identity):
    # a checkpoint of other episodes with the same sizes would otherwise resume silently.
    identity = getattr(env.env if isinstance(env, sharding.ShardedEnv) else env, "identity", None)
    if callable(identity):
        meta["env"] = identity()
    if config.asymmetric_critic:   # only then (older meta stays as it was): a template needs the critic's size
        meta["critic_observation_size"] = critic_input_size(env, config) - 1
    seen = check_obs_seen(obs_seen, num_runs, env.observation_size)
    if (seen == 0).any():      # only then: checkpoints of runs that see everything keep their old meta
        meta["obs_unseen"] = [np.flatnonzero(row == 0).tolist() for row in seen]
    return meta


def _resume(
    directory: str | os.PathLike, template: TrainState, meta: dict[str, Any]
) -> tuple[TrainState, dict[str, np.ndarray]] | None:
    """Latest checkpoint of `directory` restored into `template`, or None if there is none.

    Raises CheckpointError if it is damaged or was written by a run with different settings.
    """
    path = ckpt.latest(directory)
    if path is None:
        return None
    # Settings first (a run with other options has another state structure; say so, not which leaf differs).
    _check_meta(path, meta)
    state, step, _, history = ckpt.load(path, template)
    if int(state.iteration) != step:
        raise ckpt.CheckpointError(f"{path}: holds iteration {int(state.iteration)}, named {step}")
    log.info("resuming from %s (iteration %d)", path, step)
    return state, history


def check_resume(env: BatchedEnv, config: TRPOConfig, num_runs: int = 1, seed: int = 0, *,
                 checkpoint_dir: str | os.PathLike, obs_seen: Any = None) -> None:
    """Raise CheckpointError now where `train(..., resume=True)` would refuse the newest checkpoint of
    `checkpoint_dir` for its settings or episodes (nothing to resume: no error), so that a caller can check before
    it starts other work."""
    path = ckpt.latest(checkpoint_dir)
    if path is not None:
        _check_meta(path, _meta(env, config, num_runs, seed, obs_seen))


def _check_meta(path: os.PathLike, meta: dict[str, Any]) -> None:
    """CheckpointError unless checkpoint `path` was written by a run with these settings (`_meta`)."""
    _, saved_meta, _, _ = ckpt.read(path)
    saved_meta = upgrade_meta(saved_meta)
    # json round trip: tuples in the config come back as lists.
    now = json.loads(json.dumps(meta, sort_keys=True))
    if now != saved_meta:
        nested = ("config", "env")
        diff = {k: (saved_meta.get(k), v) for k, v in now.items() if saved_meta.get(k) != v and k not in nested}
        for part in nested:
            saved_part, part_now = saved_meta.get(part) or {}, now.get(part) or {}
            diff |= {f"{part}.{k}": (saved_part.get(k), v) for k, v in part_now.items() if saved_part.get(k) != v}
        diff |= {k: (v, None) for k, v in saved_meta.items() if k not in now}
        hint = (" (a checkpoint written before checkpoints recorded their episodes: its objects, pre-grasps and "
                "physics cannot be checked)" if "env" in now and "env" not in saved_meta else "")
        raise ckpt.CheckpointError(f"{path}: written by a run with other settings (saved, now): {diff}{hint}")


def train(
    env: BatchedEnv,
    config: TRPOConfig,
    num_runs: int = 1,
    seed: int = 0,
    *,
    iterations: int,
    log_fn: Callable[[int, dict[str, np.ndarray]], None] | None = None,
    checkpoint_dir: str | os.PathLike | None = None,
    checkpoint_every: int = 10,
    keep_checkpoints: int | None = 3,
    resume: bool = False,
    iterations_per_call: int = 1,
    mesh: jax.sharding.Mesh | None = None,
    time_limit_s: float | None = None,
    obs_seen: Any = None,
) -> tuple[TrainState, dict[str, np.ndarray]]:
    """Train `num_runs` independent policies on `env` until `iterations` iterations are complete in total.

    log_fn(i, metrics) is called on the host after iteration i (0-based), metrics[name]: [K] numpy arrays.
    Checkpoints (policy, value, optimiser, normaliser(s), value-target scale if any, RNG keys, iteration counter
    and the history so far) are written atomically to `checkpoint_dir` every `checkpoint_every` iterations and at the end; with `resume`, the
    latest one is continued exactly (a damaged or mismatching one raises CheckpointError). Up to
    `iterations_per_call` iterations run in one jitted call (fewer host round trips; calls never straddle a
    checkpoint). `mesh` (train.sharding.make_mesh; None: one device) splits the env batch over its devices, the
    learner state replicated (data-parallel, the same result up to round-off). `time_limit_s` (wall-clock
    seconds from this call's start, compile included) stops early after the first call that ends past it, with a
    checkpoint there (a later call with `resume` continues it): what a fixed device budget can train. `obs_seen`
    ([K, D] of 0 / 1, see `init_state`) lets runs differ in what they observe within one program. Returns the
    final state and the history {name: [iterations done, K]} (fewer than `iterations` rows when stopped early).
    """
    if iterations_per_call < 1 or checkpoint_every < 1:
        raise ValueError("iterations_per_call and checkpoint_every must be >= 1")
    if time_limit_s is not None and not time_limit_s > 0:
        raise ValueError(f"time_limit_s must be > 0 seconds, got {time_limit_s}")
    t_start = time.monotonic()
    state = init_state(env, config, num_runs, seed, obs_seen)
    env = sharding.shard_env(env, sharding.make_mesh(1) if mesh is None else mesh, num_runs)
    meta = _meta(env, config, num_runs, seed, obs_seen)
    history: dict[str, list[np.ndarray]] = {}
    if resume and checkpoint_dir is not None:
        restored = _resume(checkpoint_dir, state, meta)
        if restored is not None:
            state, saved = restored
            history = {name: list(values) for name, values in saved.items()}
    # Commit every leaf to the device the outputs will live on: a first call with uncommitted leaves (fresh jnp
    # arrays) next to committed ones (an env's device-put model) compiles for a different key than every later
    # call, i.e. the whole iteration would compile twice (seen: 49 s twice on the grasp env, CPU).
    state = sharding.replicate(state, env.mesh)
    # Host-side copy of the counter so that the loop never syncs on the device value.
    done = int(state.iteration)
    while done < iterations:
        n = min(iterations_per_call, iterations - done)
        if checkpoint_dir is not None:
            n = min(n, checkpoint_every - done % checkpoint_every)
        state, metrics = run_iterations(env, config, state, n)
        metrics = jax.device_get(metrics)
        for j in range(n):
            row = {name: np.asarray(v[j]) for name, v in metrics.items()}
            prior = max((len(h) for h in history.values()), default=0)
            for name, v in row.items():
                # a metric the restored history lacks (a run resumed across a version that added it): NaN before
                history.setdefault(name, [np.full_like(v, np.nan, dtype=np.float64)] * prior).append(v)
            if log_fn is not None:
                log_fn(done + j, row)
        done += n
        out_of_time = time_limit_s is not None and time.monotonic() - t_start > time_limit_s and done < iterations
        if checkpoint_dir is not None and (done % checkpoint_every == 0 or done == iterations or out_of_time):
            stacked = {name: np.stack(v) for name, v in history.items()}
            ckpt.save(checkpoint_dir, done, state, meta, stacked, keep=keep_checkpoints)
        if out_of_time:
            log.warning("time limit of %.0f s reached: stopping after iteration %d of %d", time_limit_s, done,
                        iterations)
            break
    state = jax.device_put(state, env.mesh.devices.flat[0])  # one copy, usable with any env (evaluate, act)
    return state, {name: np.stack(v) for name, v in history.items()}
