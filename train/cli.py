"""``python -m train.trpo``: train grasp policies with TRPO, log, checkpoint, evaluate on the test split.

    python -m train.trpo --objects drill                    # CPU: a short demo; GPU: the paper-scale run
    python -m train.trpo --objects drill --no-contacts --noise --num-envs 4096 --iterations 300 --out runs/x
    python -m train.trpo --resume runs/x --iterations 400   # continue exactly where runs/x stopped

Writes into ``--out``: ``args.json``, ``metrics.csv`` (one row per iteration, means over runs), TensorBoard
events (``tb/``), ``checkpoints/``, ``learning_curve.png`` and ``eval.json`` / ``eval.md`` (success on every
test pre-grasp with a 95 % Wilson interval). This module maps flags onto the env's and TRPO's frozen configs;
it defines no settings of its own beyond the CPU/GPU defaults below.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import os
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

# Defaults by backend: a CPU run is a demo that finishes in minutes on 2 cores; a GPU run is paper-sized.
# On 2 CPU cores an MJX step of the drill scene costs ~3 ms a scene (benchmarks/RESULTS.md), so the CPU demo is
# small and evaluates on the first 32 test pre-grasps only (said so in its output).
# The CPU demo's 32 x 100-step episodes an iteration are too few for baselines' max_kl = 0.001 to move the
# policy visibly in 10 iterations: it uses the "demo" TRPO preset (max_kl 0.02). Training success is noisy at
# that size (32 episodes, random last actions), so the command also evaluates the untrained policy on the same
# test pre-grasps: "before -> after" of the deterministic policy is the learning signal a CPU run can show.
CPU_DEFAULTS = {"preset": "short", "num_envs": 32, "iterations": 10, "eval_max": 32, "trpo_preset": "demo"}
GPU_DEFAULTS = {"preset": "paper", "num_envs": 4096, "iterations": 100, "eval_max": 0, "trpo_preset": "baselines"}


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m train.trpo", description=__doc__.split("\n\n")[0])
    p.add_argument("--objects", nargs="+", default=["drill"], help="object names, or 'all'")
    p.add_argument("--contacts", action=argparse.BooleanOptionalAction, default=True,
                   help="observe the 27-D link forces (default: on)")
    p.add_argument("--noise", action=argparse.BooleanOptionalAction, default=False,
                   help="noisy object pose in the observation (default: off)")
    p.add_argument("--num-envs", type=int, default=None, help="parallel episodes per run (CPU 16, GPU 4096)")
    p.add_argument("--iterations", type=int, default=None, help="total TRPO iterations (CPU 10, GPU 100)")
    p.add_argument("--preset", default=None, help="env preset: paper, short, tiny (CPU: short, GPU: paper)")
    p.add_argument("--trpo-preset", default=None, help="TRPO preset, train.trpo.PRESETS (CPU demo, GPU baselines)")
    p.add_argument("--max-kl", type=float, default=None, help="override TRPO's max_kl")
    p.add_argument("--num-runs", type=int, default=1, help="independent runs (seeds seed..seed+K-1) trained at once")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-pairs", type=int, default=-1,
                   help="broad-phase cull, pairs a collision group (mjx_grasp/broadphase.py): -1 each object's "
                        "validated value (donut 32, tape 48, others every pair), 0 every pair")
    p.add_argument("--out", default=None, help="output directory (default runs/<objects>-<variant>-<time>)")
    p.add_argument("--resume", default=None, metavar="DIR", help="continue the run in DIR (its settings)")
    p.add_argument("--checkpoint-every", type=int, default=10)
    p.add_argument("--iterations-per-call", type=int, default=1, help="iterations fused into one jitted call")
    p.add_argument("--time-limit", type=float, default=None, metavar="S",
                   help="stop training after S wall-clock s (compile included), checkpoint, then evaluate")
    p.add_argument("--eval", action=argparse.BooleanOptionalAction, default=True,
                   help="evaluate on the test split at the end (default: on)")
    p.add_argument("--eval-max", type=int, default=None,
                   help="evaluate on the first N test pre-grasps per object only; 0 = all (CPU 32, GPU all)")
    p.add_argument("--no-progress", action="store_true", help="log lines instead of a progress bar")
    p.add_argument("--devices", type=int, default=None,
                   help="devices to split the env batch over (default: all local ones if the batch splits, else 1)")
    return p


def check_common(a: argparse.Namespace, p: argparse.ArgumentParser) -> None:
    """Flags shared with train.experiments: expand/validate --objects, check --preset and --trpo-preset."""
    from mjx_grasp import env as env_lib
    from train import evaluation, trpo

    try:
        a.objects = list(evaluation.check_objects(a.objects))
    except ValueError as e:
        p.error(str(e))
    if a.preset not in env_lib.PRESETS:
        p.error(f"unknown --preset {a.preset!r}: expected one of {', '.join(env_lib.PRESETS)}")
    if a.trpo_preset not in trpo.PRESETS:
        p.error(f"unknown --trpo-preset {a.trpo_preset!r}: expected one of {', '.join(trpo.PRESETS)}")


def _resolve(a: argparse.Namespace, p: argparse.ArgumentParser) -> argparse.Namespace:

    if a.resume:
        saved = Path(a.resume) / "args.json"
        if not saved.exists():
            p.error(f"--resume {a.resume}: no args.json there (not a training output directory)")
        # The saved flags define the run; these only steer this invocation and may be given anew.
        steering = {k: getattr(a, k) for k in ("iterations", "eval", "eval_max", "checkpoint_every",
                                                 "iterations_per_call", "no_progress", "time_limit")}
        defaults = vars(p.parse_args([]))
        a = argparse.Namespace(**{**vars(a), **json.loads(saved.read_text()), "resume": a.resume})
        a.out = a.resume
        for k, v in steering.items():
            if v is not None and v != defaults.get(k):
                setattr(a, k, v)
    defaults = GPU_DEFAULTS if jax.default_backend() == "gpu" else CPU_DEFAULTS
    for k, v in defaults.items():
        if getattr(a, k) is None:
            setattr(a, k, v)
    check_common(a, p)
    if a.eval_max < 0:
        p.error("--eval-max must be >= 0")
    if a.max_pairs < -1:
        p.error("--max-pairs must be -1 (each object's validated value), 0 (every pair) or K >= 1")
    for name in ("num_envs", "iterations", "num_runs", "checkpoint_every", "iterations_per_call"):
        if getattr(a, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(a, name)}")
    if a.num_runs > 1 and len(a.objects) > 1:
        # The env lays its batch out by object, TRPO by run: run k would see only some objects.
        p.error("--num-runs > 1 needs a single object (train several objects one run at a time)")
    if a.num_envs % len(a.objects):
        p.error(f"--num-envs {a.num_envs} must be a multiple of the number of objects ({len(a.objects)})")
    if a.max_kl is not None and not a.max_kl > 0:
        p.error("--max-kl must be > 0")
    if a.time_limit is not None and not a.time_limit > 0:
        p.error("--time-limit must be > 0 seconds")
    from train import sharding  # the batch B = K * M envs, split over the devices (train/sharding.py)

    layout = (a.num_envs * a.num_runs, a.num_runs, len(a.objects))
    if a.devices is None:
        a.devices = sharding.auto_num_devices(*layout)
    try:
        sharding.check_layout(layout[0], a.devices, *layout[1:])
    except ValueError as e:
        p.error(f"--devices {a.devices}: {e}")
    if a.out is None:
        variant = ("C" if a.contacts else "noC") + ("-N" if a.noise else "")
        a.out = str(Path("runs") / f"{'+'.join(a.objects)}-{variant}-{time.strftime('%Y%m%d-%H%M%S')}")
    return a


def _write_atomic(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _scalar_rows(history: dict[str, np.ndarray]) -> list[dict]:
    n = len(next(iter(history.values())))
    return [{"iteration": i, **{k: float(np.mean(v[i])) for k, v in sorted(history.items())}} for i in range(n)]


def _csv_text(rows: list[dict]) -> str:
    import io

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def plot_learning_curve(history: dict[str, np.ndarray], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    it = np.arange(len(history["episode_return"]))
    for ax, key, label in zip(axes, ("success", "episode_return", "kl"), ("train success", "episode return", "KL")):
        if key not in history:
            ax.set_visible(False)
            continue
        v = np.asarray(history[key])
        ax.plot(it, v.mean(axis=1), color="C0")
        if v.shape[1] > 1:
            ax.fill_between(it, v.min(axis=1), v.max(axis=1), color="C0", alpha=0.2, linewidth=0)
        ax.set_xlabel("iteration")
        ax.set_title(label)
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(a: argparse.Namespace) -> dict:
    """Train per the resolved flags; returns a summary dict (also written as summary.json)."""
    import dataclasses

    from tensorboardX import SummaryWriter
    from tqdm import tqdm

    from mjx_grasp import make_env
    from train import evaluation, sharding, trpo

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    saved_args = {k: v for k, v in vars(a).items() if k not in ("resume", "out", "no_progress", "devices")}
    if not a.resume:
        _write_atomic(out / "args.json", json.dumps(saved_args, indent=1))
    config = trpo.PRESETS[a.trpo_preset]
    if a.max_kl is not None:
        config = dataclasses.replace(config, max_kl=a.max_kl)
    max_pairs = a.max_pairs   # runs older than the flag resume with the default (-1)
    env = make_env(tuple(a.objects), contacts=a.contacts, pose_noise=a.noise, preset=a.preset,
                   num_envs=a.num_envs * a.num_runs, scene_max_pairs=max_pairs)
    device = jax.devices()[0]
    print(f"{'+'.join(a.objects)} | contacts={a.contacts} noise={a.noise} | preset {a.preset}: "
          f"T={env.episode_length}, {a.num_runs} run(s) x {a.num_envs} envs | {a.iterations} iterations | "
          f"{device.platform}:{getattr(device, 'device_kind', '')} | out {out}", flush=True)

    writer = SummaryWriter(str(out / "tb"))
    csv_path = out / "metrics.csv"
    bar = None if a.no_progress else tqdm(total=a.iterations, unit="it", dynamic_ncols=True)
    t_last = [time.perf_counter()]
    t_start = time.perf_counter()

    def log_fn(i: int, m: dict[str, np.ndarray]) -> None:
        now = time.perf_counter()
        dt, t_last[0] = now - t_last[0], now
        row = {"iteration": i, "wall_s": now - t_start, "step_s": dt, **{k: float(np.mean(v)) for k, v in sorted(m.items())}}
        for k, v in row.items():
            if k != "iteration":
                writer.add_scalar(k, v, i)
        new = not csv_path.exists()
        with open(csv_path, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(row))
            if new:
                w.writeheader()
            w.writerow(row)
        post = {"success": f"{row.get('success', float('nan')):.3f}", "return": f"{row['episode_return']:.2f}",
                "kl": f"{row['kl']:.1e}", "s/it": f"{dt:.2f}"}
        if row.get("env/broadphase_overflow/mean", 0.0) > 0:   # the broad-phase cull was not exact somewhere
            post["broadphase_overflow"] = f"{row['env/broadphase_overflow/mean']:.1e}"
        if bar is not None:
            if bar.n == 0 and i > 0:
                bar.update(i)
            bar.set_postfix(post)
            bar.update(1)
        else:
            print(f"iter {i:4d} " + " ".join(f"{k} {v}" for k, v in post.items()), flush=True)

    eval_env = eval_ids = None
    if a.eval:
        eval_env, eval_ids = evaluation.split_env(a.objects, "test", a.contacts, a.noise, a.preset,
                                                  max_per_object=a.eval_max or None, scene_max_pairs=max_pairs)

    def evaluate(state: "trpo.TrainState") -> list[dict]:
        results = []
        for k in range(a.num_runs):  # one env, one compile, for every run (and for before/after)
            results += [dict(r.as_dict(), run=k) for r in evaluation.evaluate_on_env(
                eval_env, eval_ids, state, k, a.objects, "test", seed=a.seed)]
        return results

    untrained = None
    if a.eval and not a.resume:  # the same seed gives train()'s initial policy
        untrained = evaluate(trpo.init_state(env, config, num_runs=a.num_runs, seed=a.seed))
    if a.resume and csv_path.exists():
        csv_path.unlink()  # rewritten from the checkpoint's history below; live rows restart at the resume point
    state, history = trpo.train(env, config, num_runs=a.num_runs, seed=a.seed, iterations=a.iterations,
                                log_fn=log_fn, checkpoint_dir=out / "checkpoints",
                                checkpoint_every=a.checkpoint_every, resume=bool(a.resume),
                                iterations_per_call=a.iterations_per_call, mesh=sharding.make_mesh(a.devices),
                                time_limit_s=a.time_limit)
    train_s = time.perf_counter() - t_start
    if bar is not None:
        bar.close()
    writer.close()
    if history:
        _write_atomic(csv_path, _csv_text(_scalar_rows(history)))
        variant = f"{'+'.join(a.objects)}, {'contacts' if a.contacts else 'no contacts'}, {'noise' if a.noise else 'no noise'}"
        try:
            plot_learning_curve(history, out / "learning_curve.png", variant)
        except ImportError as e:  # matplotlib is optional on a bare accelerator image
            logging.warning("no learning-curve plot: %s", e)
    summary = {"objects": a.objects, "contacts": a.contacts, "noise": a.noise, "preset": a.preset,
               "num_envs": a.num_envs, "num_runs": a.num_runs, "iterations": a.iterations,
               "iterations_done": int(state.iteration), "train_wall_s": train_s,
               "device": f"{device.platform}:{getattr(device, 'device_kind', '')}"}
    if history:
        summary["final_train_success"] = float(np.mean(history["success"][-1])) if "success" in history else None
        summary["first_train_success"] = float(np.mean(history["success"][0])) if "success" in history else None
    if a.eval:
        results = evaluate(state)
        _write_atomic(out / "eval.json", json.dumps(results, indent=1))
        md = evaluation.markdown([evaluation.SplitResult(r["object"], "test", r["n"], r["successes"], ())
                                  for r in results])
        _write_atomic(out / "eval.md", md + "\n")
        subset = f" (first {a.eval_max} test pre-grasps per object only)" if a.eval_max else ""
        print(f"\nTest split{subset} (deterministic policy, one episode per pre-grasp):\n" + md, flush=True)
        summary["test"] = results
        if untrained is not None:
            summary["test_untrained"] = untrained
            for r0, r1 in zip(untrained, results):
                print(f"{r1['object']} run {r1['run']}: test success {r0['successes']}/{r0['n']} before training "
                      f"-> {r1['successes']}/{r1['n']} after", flush=True)
    _write_atomic(out / "summary.json", json.dumps(summary, indent=1))
    print(f"trained in {train_s:.0f} s; outputs in {out}", flush=True)
    return summary


def main(argv: list[str] | None = None) -> dict:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    for noisy in ("jax", "absl", "root"):  # backend probing chatter
        logging.getLogger(noisy).setLevel(logging.WARNING)
    p = parser()
    a = _resolve(p.parse_args(argv), p)
    try:
        return run(a)
    except Exception as e:  # checkpoint mismatch and the like: one clear line, not a traceback wall
        from train.checkpoint import CheckpointError

        if isinstance(e, CheckpointError):
            print(f"error: {e}", file=sys.stderr)
            sys.exit(2)
        raise


if __name__ == "__main__":
    main()
