"""The one training driver of the commands (train.cli's runs and train.experiments' trainings): build (or reuse)
the training env, write the run folder's ``args.json``, train with `trpo.train` (checkpoints in
``<run_dir>/checkpoints``, resumed exactly), and time every iteration for the logs."""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import jax
import numpy as np

from mjx_grasp import io as fio
from train import trpo

# log(i, metrics {name: [K]}, step_s): called on the host after iteration i (0-based); step_s is its wall time.
LogFn = Callable[[int, dict[str, np.ndarray], float], None]


@dataclasses.dataclass(frozen=True)
class Training:
    """One training: K runs of `config` from `seed`, until `iterations` in all (or `time_limit_s` of wall time)."""

    config: trpo.TRPOConfig
    iterations: int
    num_runs: int = 1
    seed: int = 0
    checkpoint_every: int = 10
    iterations_per_call: int = 1
    time_limit_s: float | None = None
    keep_checkpoints: int | None = 3


@dataclasses.dataclass
class Trained:
    """What a training returns: the final state, the history {name: [iterations done, K]}, the wall time of each
    iteration this call ran (the first includes compile) and of the whole call."""

    state: trpo.TrainState
    history: dict[str, np.ndarray]
    iteration_s: list[float]
    wall_s: float


_ENVS: dict[tuple, Any] = {}


def training_env(objects: Sequence[Any], *, contacts: bool, noise: bool, preset: str, num_envs: int,
                 pregrasp_sets: Sequence[Any], pregrasp_ids: Sequence[np.ndarray] | None = None,
                 max_pairs: int = -1, impl: str = "jax", cache: bool = True):
    """The grasp env of a training (mjx_grasp.make_env), kept per process by what defines it (unless `cache` is
    False, e.g. a user's mesh): a second training in one process (a resume, the tests, an experiment's tables)
    reuses the first one's compiled programs, which jax keys on the env object."""
    from mjx_grasp import SceneConfig, make_env

    def build():
        return make_env(tuple(objects), contacts=contacts, pose_noise=noise, preset=preset, pregrasps=list(pregrasp_sets),
                        pregrasp_ids=pregrasp_ids, num_envs=num_envs, scene=SceneConfig(max_pairs=max_pairs), impl=impl)

    if not cache:
        return build()
    key = (tuple(objects), tuple(s.content_hash() for s in pregrasp_sets), contacts, noise, preset, num_envs,
           max_pairs, None if pregrasp_ids is None else tuple(tuple(map(int, i)) for i in pregrasp_ids), impl)
    return cached(("train", *key), build)


def cached(key: tuple, build: Callable[[], Any]) -> Any:
    """`build()`, kept under `key` for this process (the four most recent)."""
    if key not in _ENVS:
        while len(_ENVS) >= 4:
            _ENVS.pop(next(iter(_ENVS)))
        _ENVS[key] = build()
    return _ENVS[key]


def write_args(run_dir: Path, args: dict[str, Any], replace: bool) -> None:
    """The run folder's ``args.json`` (what `train.render` and ``--resume`` read); kept if it exists and not
    `replace` (a resumed CLI run keeps its original settings)."""
    path = Path(run_dir) / "args.json"
    if replace or not path.exists():
        fio.write_text(path, json.dumps(args, indent=1))


def train(env: Any, training: Training, run_dir: Path, args: dict[str, Any], *, replace_args: bool,
          resume: bool, log: Sequence[LogFn] = (), mesh: jax.sharding.Mesh | None = None,
          obs_seen: np.ndarray | None = None) -> Trained:
    """Train `training` on `env` in `run_dir` (``args.json``, ``checkpoints/``), resuming its newest checkpoint
    if `resume` (a mismatching or damaged one raises checkpoint.CheckpointError). obs_seen: see trpo.train."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    write_args(run_dir, args, replace_args)
    times: list[float] = []
    t_start = time.perf_counter()
    t_last = [t_start]

    def log_fn(i: int, metrics: dict[str, np.ndarray]) -> None:
        now = time.perf_counter()
        times.append(now - t_last[0])
        t_last[0] = now
        for fn in log:
            fn(i, metrics, times[-1])

    state, history = trpo.train(env, training.config, num_runs=training.num_runs, seed=training.seed,
                                iterations=training.iterations, log_fn=log_fn,
                                checkpoint_dir=run_dir / "checkpoints", checkpoint_every=training.checkpoint_every,
                                keep_checkpoints=training.keep_checkpoints, resume=resume,
                                iterations_per_call=training.iterations_per_call, mesh=mesh,
                                time_limit_s=training.time_limit_s, obs_seen=obs_seen)
    return Trained(state, history, times, time.perf_counter() - t_start)
