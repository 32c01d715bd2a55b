"""``python -m train.ppo``: train a grasp policy with brax's PPO (via mjx_grasp.brax_env), log, checkpoint, evaluate.

    python -m train.ppo --objects drill                      # CPU: a small demo; GPU: paper-sized
    python -m train.ppo --objects drill --num-timesteps 50000000 --time-limit 300 --out runs/ppo-drill

Writes into ``--out``: ``args.json`` (the resolved settings), ``metrics.csv`` (one row an epoch: brax's metrics,
``env_steps``, ``train_s``), TensorBoard events (``tb/``), ``checkpoints/`` (the policy's params after every epoch,
train.checkpoint's atomic files), ``eval.json`` / ``eval.md`` (the deterministic policy once from every test
pre-grasp, before and after training, with 95 % Wilson intervals) and ``summary.json``. No ``--resume``: brax's
PPO restarts from params, not from its optimiser state (docs/ppo.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
import time
from pathlib import Path

import jax
from typing import Any


@dataclasses.dataclass(frozen=True)
class DeviceDefaults:
    """What a flag left out means on one kind of device (a named preset, as train.config's CPU_DEMO / GPU_PAPER)."""

    preset: str          # env preset (mjx_grasp.env.PRESETS)
    ppo_preset: str      # train.ppo.PRESETS
    num_timesteps: int   # env steps to train
    num_evals: int       # brax's callbacks: epochs + 1
    eval_max: int        # first N test pre-grasps evaluated; 0: all
    brax_evals: bool     # brax's own evaluation after every epoch


# CPU: a demo sized for 2 shared cores (compile dominates); GPU: paper-sized (the paper preset's 10 s episode).
CPU_DEMO = DeviceDefaults(preset="short", ppo_preset="cpu", num_timesteps=4800, num_evals=2, eval_max=16,
                          brax_evals=False)
GPU_PAPER = DeviceDefaults(preset="paper", ppo_preset="playground", num_timesteps=100_000_000, num_evals=10,
                           eval_max=0, brax_evals=True)
# Flags that override one PPOConfig field each (flag dest -> field).
PPO_FLAGS = {"num_envs": "num_envs", "batch_size": "batch_size", "num_minibatches": "num_minibatches",
             "unroll_length": "unroll_length", "updates_per_batch": "num_updates_per_batch",
             "learning_rate": "learning_rate", "entropy_cost": "entropy_cost", "discounting": "discounting",
             "privileged_critic": "privileged_critic", "num_eval_envs": "num_eval_envs",
             "resets_per_eval": "num_resets_per_eval"}
_REPO = Path(__file__).resolve().parents[1]


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Everything one ``python -m train.ppo`` run does, resolved once from the flags."""

    object: str
    contacts: bool
    noise: bool
    preset: str
    ppo_preset: str
    ppo: Any                    # train.ppo.PPOConfig
    num_timesteps: int
    num_evals: int
    brax_evals: bool
    seed: int
    eval: bool
    eval_max: int               # 0: every test pre-grasp
    time_limit: float | None    # s of training (compile included)
    out: str
    no_progress: bool

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["ppo"] = {k: list(v) if isinstance(v, tuple) else v for k, v in d["ppo"].items()}
        return d


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:   # one line, exit 2 (argparse prints the usage too)
        _fail(message)


def _fail(message: str) -> None:
    print(f"error: {' '.join(str(message).split())}", file=sys.stderr, flush=True)
    sys.exit(2)


def _both(key: str) -> str:
    return f"CPU {getattr(CPU_DEMO, key)}, GPU {getattr(GPU_PAPER, key)}"


def parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m train.ppo", description=__doc__.split("\n\n")[0])
    p.add_argument("--objects", nargs="+", default=["drill"], help="one object name (default drill)")
    p.add_argument("--contacts", action=argparse.BooleanOptionalAction, default=True,
                   help="observe the 27-D link forces (default: on)")
    p.add_argument("--noise", action=argparse.BooleanOptionalAction, default=False,
                   help="noisy object pose in the observation (default: off)")
    p.add_argument("--preset", default=None, help=f"env preset: paper, short, tiny ({_both('preset')})")
    p.add_argument("--ppo-preset", default=None, help=f"PPO preset, train.ppo.PRESETS ({_both('ppo_preset')})")
    p.add_argument("--num-timesteps", type=int, default=None, help=f"env steps to train ({_both('num_timesteps')})")
    p.add_argument("--num-evals", type=int, default=None,
                   help=f"brax's callbacks: epochs + 1; a checkpoint and a metrics row each ({_both('num_evals')})")
    p.add_argument("--brax-evals", action=argparse.BooleanOptionalAction, default=None,
                   help="brax's own evaluation after every epoch (episodes from test pre-grasps it samples; "
                        f"{_both('brax_evals')})")
    for flag, typ, what in (("num-envs", int, "parallel envs"), ("batch-size", int, "minibatch size"),
                            ("num-minibatches", int, "minibatches an update"), ("unroll-length", int, "steps an unroll"),
                            ("updates-per-batch", int, "SGD passes over a batch"), ("learning-rate", float, "Adam"),
                            ("entropy-cost", float, "entropy bonus"), ("discounting", float, "gamma"),
                            ("num-eval-envs", int, "brax's evaluation episodes"),
                            ("resets-per-eval", int, "brax's num_resets_per_eval (fresh pre-grasps)")):
        p.add_argument(f"--{flag}", type=typ, default=None, help=f"{what} (default: the PPO preset's)")
    p.add_argument("--privileged-critic", action=argparse.BooleanOptionalAction, default=None,
                   help="value net sees the noise-free 44-D observation + time left (default: the preset's, on)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--eval", action=argparse.BooleanOptionalAction, default=True,
                   help="evaluate on the test pre-grasps before and after training (default: on)")
    p.add_argument("--eval-max", type=int, default=None,
                   help=f"evaluate on the first N test pre-grasps only; 0 = all ({_both('eval_max')})")
    p.add_argument("--time-limit", type=float, default=None, metavar="S",
                   help="stop after the first epoch that ends past S s of training (compile included)")
    p.add_argument("--out", default=None, help="output directory (default runs/ppo-<object>-<time>)")
    p.add_argument("--no-progress", action="store_true", help="(kept for symmetry with train.trpo; lines only)")
    p.add_argument("--jax-cache", default=str(_REPO / ".jax_cache"),
                   help="persistent XLA compilation cache ('' to disable)")
    return p


def resolve(a: argparse.Namespace, on_gpu: bool) -> RunConfig:
    """The run's settings from parsed flags and the backend's defaults; ValueError on a bad combination."""
    from mjx_grasp import env as env_lib
    from train import evaluation, ppo

    defaults = GPU_PAPER if on_gpu else CPU_DEMO
    get = lambda k: getattr(defaults, k) if getattr(a, k) is None else getattr(a, k)  # noqa: E731
    objects = list(evaluation.check_objects(a.objects))
    if len(objects) != 1:
        raise ValueError(f"--objects: one object a run (brax's PPO trains one env), got {len(objects)}")
    preset, ppo_preset = get("preset"), get("ppo_preset")
    if preset not in env_lib.PRESETS:
        raise ValueError(f"unknown --preset {preset!r}: expected one of {', '.join(env_lib.PRESETS)}")
    if ppo_preset not in ppo.PRESETS:
        raise ValueError(f"unknown --ppo-preset {ppo_preset!r}: expected one of {', '.join(ppo.PRESETS)}")
    over = {field: getattr(a, flag) for flag, field in PPO_FLAGS.items() if getattr(a, flag) is not None}
    try:
        config = dataclasses.replace(ppo.PRESETS[ppo_preset], **over)
    except ValueError as e:
        raise ValueError(f"PPO settings: {e}") from None
    num_timesteps, num_evals, eval_max = get("num_timesteps"), get("num_evals"), get("eval_max")
    if num_timesteps < 1:
        raise ValueError(f"--num-timesteps must be >= 1, got {num_timesteps}")
    if num_evals < 1:
        raise ValueError(f"--num-evals must be >= 1, got {num_evals}")
    if eval_max < 0:
        raise ValueError("--eval-max must be >= 0")
    if a.time_limit is not None and not a.time_limit > 0:
        raise ValueError("--time-limit must be > 0 seconds")
    out = a.out or str(Path("runs") / f"ppo-{objects[0]}-{'C' if a.contacts else 'noC'}{'-N' if a.noise else ''}-"
                                      f"{time.strftime('%Y%m%d-%H%M%S')}")
    return RunConfig(object=objects[0], contacts=a.contacts, noise=a.noise, preset=preset, ppo_preset=ppo_preset,
                     ppo=config, num_timesteps=num_timesteps, num_evals=num_evals, brax_evals=get("brax_evals"),
                     seed=a.seed, eval=a.eval, eval_max=eval_max, time_limit=a.time_limit, out=out,
                     no_progress=a.no_progress)


def _check_out(out: Path) -> None:
    """`out` must be a writable directory without an earlier run's checkpoints: one line and exit 2 if not."""
    from train import checkpoint as ckpt
    from train import run_folder
    from train.errors import UserError

    try:
        run_folder.check_out(out, "--out")
    except UserError as e:
        _fail(str(e))
    found = ckpt.list_checkpoints(out / "checkpoints")
    if found:
        _fail(f"--out {out} holds checkpoints of an earlier run ({found[-1][1].name}): choose another --out")


def _write_atomic(path: Path, text: str) -> None:
    """Replace `path` by a complete file (never a truncated one): mjx_grasp.io, as every writer."""
    from mjx_grasp import io

    io.write_text(path, text)


def run(cfg: RunConfig) -> dict:
    """Train, log, checkpoint and evaluate per ``cfg``; returns the summary (also summary.json)."""
    from mjx_grasp import brax_env
    from train import evaluation, metrics_log, ppo, provenance

    out = Path(cfg.out)
    _write_atomic(out / "args.json", json.dumps(cfg.as_dict(), indent=1))
    env = brax_env.make_brax_env(cfg.object, contacts=cfg.contacts, pose_noise=cfg.noise, preset=cfg.preset,
                                 privileged=cfg.ppo.privileged_critic)
    eval_env = brax_env.make_brax_env(cfg.object, contacts=cfg.contacts, pose_noise=cfg.noise, preset=cfg.preset,
                                      privileged=cfg.ppo.privileged_critic, split="test")
    device = jax.devices()[0]
    device_name = f"{device.platform}:{getattr(device, 'device_kind', '')}"
    print(f"{cfg.object} | contacts={cfg.contacts} noise={cfg.noise} | preset {cfg.preset}: T={env.episode_length} | "
          f"brax PPO ({cfg.ppo_preset}), {cfg.ppo.num_envs} envs, {cfg.num_timesteps:,} env steps, "
          f"{cfg.num_evals} callbacks | {device_name} | out {out}", flush=True)
    meta = {"object": cfg.object, "contacts": cfg.contacts, "noise": cfg.noise, "preset": cfg.preset,
            "ppo": cfg.as_dict()["ppo"], "observation_size": env.observation_size, "learner": "brax-ppo",
            "env": env.native.identity()}
    rows: list[dict] = []
    writer = None

    def on_epoch(step: int, make_policy, params, train_s: float) -> None:
        ppo.save(out / "checkpoints", step, params, meta)

    def on_metrics(row: dict) -> None:
        nonlocal writer
        if writer is None:
            from tensorboardX import SummaryWriter

            writer = SummaryWriter(str(out / "tb"))
        rows.append(row)
        for k, v in row.items():
            if k != "env_steps":
                writer.add_scalar(k, v, row["env_steps"])
        _write_atomic(out / "metrics.csv", metrics_log.csv_text(rows))
        shown = {k: row[k] for k in ("eval/episode_success", "eval/episode_reward", "training/sps") if k in row}
        print(f"env steps {row['env_steps']:>12,} | train {row['train_s']:7.1f} s | "
              + " ".join(f"{k} {v:.3g}" for k, v in shown.items()), flush=True)

    try:
        result = ppo.train(env, cfg.ppo, num_timesteps=cfg.num_timesteps, num_evals=cfg.num_evals, seed=cfg.seed,
                           eval_env=eval_env, run_evals=cfg.brax_evals, time_limit_s=cfg.time_limit,
                           on_epoch=on_epoch, on_metrics=on_metrics)
    finally:
        if writer is not None:
            writer.close()
    summary = {"learner": "brax-ppo", "object": cfg.object, "contacts": cfg.contacts, "noise": cfg.noise,
               "preset": cfg.preset, "episode_length": env.episode_length, "ppo_preset": cfg.ppo_preset,
               "env_steps": result.env_steps, "train_s": result.train_s, "stopped_by_time": result.stopped_by_time,
               "device": device_name, "provenance": provenance.provenance()}
    if result.stopped_by_time:
        print(f"time limit of {cfg.time_limit:.0f} s reached after {result.env_steps:,} env steps", flush=True)
    if cfg.eval:
        ids = ppo.eval_ids(env, "test", cfg.eval_max or None)
        evaluator = brax_env.make_evaluator(env, result.make_policy, ids)
        before = ppo.evaluate(evaluator, result.initial_params, cfg.object, ids, "test", cfg.seed)
        after = ppo.evaluate(evaluator, result.params, cfg.object, ids, "test", cfg.seed)
        results = [dict(after.as_dict(), run=0)]
        _write_atomic(out / "eval.json", json.dumps(results, indent=1))
        md = evaluation.markdown([after])
        _write_atomic(out / "eval.md", md + "\n")
        what = "test pre-grasps" + (f" (first {cfg.eval_max} only)" if cfg.eval_max else "")
        print(f"\nEvaluated on {what} (deterministic policy, one episode per pre-grasp):\n{md}", flush=True)
        print(f"{cfg.object}: success {before.successes}/{before.n} before training -> {after.successes}/{after.n} "
              f"after", flush=True)
        summary.update(eval_on=what, test=results, test_untrained=[dict(before.as_dict(), run=0)])
    _write_atomic(out / "summary.json", json.dumps(summary, indent=1))
    print(f"trained {result.env_steps:,} env steps in {result.train_s:.0f} s; outputs in {out}", flush=True)
    return summary


def main(argv: list[str] | None = None) -> dict:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    a = parser().parse_args(argv)
    if a.jax_cache:
        jax.config.update("jax_compilation_cache_dir", a.jax_cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    try:
        cfg = resolve(a, jax.default_backend() == "gpu")
    except ValueError as e:
        _fail(str(e))
    _check_out(Path(cfg.out))
    from train.checkpoint import CheckpointError

    try:
        return run(cfg)
    except CheckpointError as e:
        _fail(str(e))


if __name__ == "__main__":
    main()
