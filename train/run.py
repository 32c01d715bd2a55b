"""One run of ``python -m train.trpo`` from its `RunConfig`: the training env, training through the one driver
(metrics.csv, TensorBoard events, progress), evaluation before and after, and the run folder's result files
(eval.json / eval.md, summary.json, learning_curve.png). docs/training.md describes the outputs."""

from __future__ import annotations

import concurrent.futures
import json
import logging
import sys
from pathlib import Path

import jax
import numpy as np

from mjx_grasp import io as fio
from train import config as config_lib
from train import provenance
from train.config import Launch, RunConfig
from train.errors import UserError
from train.metrics_log import MetricsLog, plot_learning_curve


def fixed_ids(pset, n: int) -> np.ndarray:
    """The `n` pre-grasps of a --fixed-pregrasps run: those with the highest stored physics score (the share of
    noisy full-torque closings that held, mjx_grasp.baselines; the shipped files score their test split), i.e.
    ones a firm closing can hold; for a set with fewer than `n` scores (a user's mesh), the first `n` train ones."""
    scored = np.flatnonzero(np.isfinite(pset.score))
    if len(scored) >= n:
        return scored[np.argsort(-pset.score[scored], kind="stable")[:n]]
    return pset.split("train")[:n]


def fixed_description(pset, n: int) -> str:
    return (f"{n} fixed pre-grasps with the highest stored physics score" if np.isfinite(pset.score).sum() >= n
            else f"the first {n} train pre-grasps")


def run(config: RunConfig, launch: Launch) -> dict:
    """Train `config` as `launch` says; returns a summary dict (also written as summary.json)."""
    from mjx_grasp import pregrasps as pregrasps_lib
    from mjx_grasp.scene import SceneConfig
    from train import checkpoint as ckpt
    from train import driver, evaluation, sharding, trpo
    from train.user_mesh import prepare_mesh

    a = config
    out = Path(launch.out)
    out.mkdir(parents=True, exist_ok=True)
    driver.write_args(out, a.to_json(), replace=False)
    trpo_config = a.trpo_config()
    max_pairs = a.max_pairs
    if a.mesh is not None:
        model, pset = prepare_mesh(a, launch, out)
        objects, sets = (model,), [pset]
    else:
        objects, sets = tuple(a.objects), [pregrasps_lib.load(n) for n in a.objects]
    fixed = a.fixed_pregrasps
    train_ids = chosen = None
    if fixed:
        chosen = [fixed_ids(s, fixed) for s in sets]
        for s, c in zip(sets, chosen):
            if len(c) < fixed:
                raise UserError(f"--fixed-pregrasps {fixed}: {s.object} has {len(s.split('train'))} train pre-grasps")
        per_object = a.num_envs * a.num_runs // len(objects)
        train_ids = [np.tile(c, per_object // fixed) for c in chosen]
    env = driver.training_env(objects, contacts=a.contacts, noise=a.noise, preset=a.preset,
                              num_envs=a.num_envs * a.num_runs, pregrasp_sets=sets, pregrasp_ids=train_ids,
                              max_pairs=max_pairs, impl=a.impl, cache=a.mesh is None)
    device = jax.devices()[0]
    where = (f"{fixed_description(sets[0], fixed)}, {a.num_envs // len(objects) // fixed} envs each"
             f"{' (ids ' + ', '.join(map(str, chosen[0])) + ')' if len(objects) == 1 else ''}" if fixed
             else "sampled from the train split")
    print(f"{'+'.join(a.objects)} | contacts={a.contacts} noise={a.noise} | preset {a.preset}: "
          f"T={env.episode_length}, {a.num_runs} run(s) x {a.num_envs} envs ({where}) | {a.iterations} iterations | "
          f"{device.platform}:{getattr(device, 'device_kind', '')} | out {out}", flush=True)

    metrics_log = MetricsLog(out / "metrics.csv")
    restored: dict[str, np.ndarray] = {}
    start = 0
    if launch.resume_from is not None:
        _, _, _, restored = ckpt.read(out / "checkpoints" / launch.resume_from["checkpoint"])
        start = launch.resume_from["iteration"]
    writer = None
    bar = None
    wall = [0.0]

    def log_fn(i: int, m: dict[str, np.ndarray], dt: float) -> None:
        nonlocal writer, bar
        if writer is None:   # the first iteration after a successful restore: only now touch the logs
            from tensorboardX import SummaryWriter

            if launch.resume:
                metrics_log.restore(restored)
            writer = SummaryWriter(str(out / "tb"), purge_step=start if launch.resume else None)
        wall[0] += dt
        row = {"iteration": i, "wall_s": metrics_log.wall_offset + wall[0], "step_s": dt,
               **{k: float(np.mean(v)) for k, v in sorted(m.items())}}
        for k, v in row.items():
            if k != "iteration":
                writer.add_scalar(k, v, i)
        metrics_log.append(row)
        post = {"success": f"{row.get('success', float('nan')):.3f}", "return": f"{row['episode_return']:.2f}",
                "kl": f"{row['kl']:.1e}", "s/it": f"{dt:.2f}"}
        if row.get("env/broadphase_overflow/mean", 0.0) > 0:   # the broad-phase cull was not exact somewhere
            post["broadphase_overflow"] = f"{row['env/broadphase_overflow/mean']:.1e}"
        if not launch.no_progress:
            if bar is None:
                from tqdm import tqdm

                bar = tqdm(total=a.iterations, initial=i, unit="it", dynamic_ncols=True)
            bar.set_postfix(post)
            bar.update(1)
        else:
            print(f"iter {i:4d} " + " ".join(f"{k} {v}" for k, v in post.items()), flush=True)

    training = driver.Training(trpo_config, a.iterations, num_runs=a.num_runs, seed=a.seed,
                               checkpoint_every=a.checkpoint_every, iterations_per_call=a.iterations_per_call,
                               time_limit_s=a.time_limit)
    mesh = sharding.make_mesh(launch.devices)
    eval_split = "fixed" if fixed else "test"
    names = list(a.objects)
    untrained = results = None
    pending = None
    if a.eval:
        def build_eval():
            return evaluation.split_env(objects, eval_split, a.contacts, a.noise, a.preset, pregrasp_sets=sets,
                                        ids=chosen, max_per_object=a.eval_max or None,
                                        scene=SceneConfig(max_pairs=max_pairs), impl=a.impl)

        eval_env, eval_ids = (build_eval() if a.mesh is not None else driver.cached(
            ("eval", env, a.eval_max, eval_split), build_eval))

        def evaluate(s: "trpo.TrainState") -> list[dict]:
            out_ = []
            for k in range(a.num_runs):  # one env, one compile, for every run (and for before/after)
                out_ += [dict(r.as_dict(), run=k) for r in evaluation.evaluate_on_env(
                    eval_env, eval_ids, s, k, names, eval_split, seed=a.seed)]
            return out_

        if launch.resume:   # a resume that will be refused is refused now, before the evaluation below starts
            trpo.check_resume(env, trpo_config, a.num_runs, a.seed, checkpoint_dir=out / "checkpoints")
        # The untrained policy on the same pre-grasps, for "before -> after": the same seed gives train()'s initial
        # policy (deterministic, so a resumed run gets it too), on the device train() returns its state on, so
        # that both evaluations share one compile. It runs on a thread beside the training: XLA compiles a
        # program mostly on one core, so the evaluation's compile overlaps the training's first one (CPU demo:
        # 27-49 s sooner, docs/training.md).
        first = mesh.devices.flat[0]
        pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="eval")
        pending = pool.submit(
            evaluate, jax.device_put(trpo.init_state(env, trpo_config, num_runs=a.num_runs, seed=a.seed), first))
        pool.shutdown(wait=False)   # the submitted evaluation still runs; the thread ends with it
    try:
        trained = driver.train(env, training, out, a.to_json(), replace_args=False, resume=launch.resume,
                               log=[log_fn], mesh=mesh)
        state, history, train_s = trained.state, trained.history, trained.wall_s
    except BaseException:
        if pending is not None and not pending.cancel() and not pending.done():
            # A compile cannot be interrupted, and the process would wait for it at exit anyway: say so, wait.
            print("the training stopped; waiting for the untrained policy's evaluation (started beside it) to end",
                  file=sys.stderr, flush=True)
            concurrent.futures.wait([pending])
        raise
    finally:
        if bar is not None:
            bar.close()
        if writer is not None:
            writer.close()
    if pending is not None:
        untrained = pending.result()
        results = evaluate(state)
    if history:
        if not metrics_log.rows:   # resumed with nothing left to train: the restored history is the log
            metrics_log.restore(history)
        metrics_log.write()
        variant = f"{'+'.join(a.objects)}, {'contacts' if a.contacts else 'no contacts'}, {'noise' if a.noise else 'no noise'}"
        try:
            plot_learning_curve(history, out / "learning_curve.png", variant)
        except ImportError as e:  # matplotlib is optional on a bare accelerator image
            logging.warning("no learning-curve plot: %s", e)
    summary = {"objects": list(a.objects), "contacts": a.contacts, "noise": a.noise, "preset": a.preset,
               "num_envs": a.num_envs, "num_runs": a.num_runs, "iterations": a.iterations,
               "iterations_done": int(state.iteration), "train_wall_s": train_s,
               "device": f"{device.platform}:{getattr(device, 'device_kind', '')}",
               "fixed_pregrasps": fixed, "provenance": provenance.provenance()}
    if a.mesh is not None:
        summary["mesh"] = {"file": a.mesh, "mass": a.mass, "pregrasps": len(sets[0]),
                           "train": int(sets[0].train.sum()), "test": int((~sets[0].train).sum())}
    if launch.resume:
        summary["resumed_from"] = None if launch.resume_from is None else dict(launch.resume_from)
        summary["skipped_checkpoints"] = [dict(x) for x in launch.resume_skipped]
    if history:
        summary["final_train_success"] = float(np.mean(history["success"][-1])) if "success" in history else None
        summary["first_train_success"] = float(np.mean(history["success"][0])) if "success" in history else None
        if "success" in history and len(history["success"]) >= 8:   # one iteration's 32 episodes are noisy
            k = len(history["success"]) // 4
            first, last = (float(np.mean(history["success"][sl])) for sl in (slice(0, k), slice(-k, None)))
            summary["train_success_trend"] = (f"{100 * first:.0f} % in the first {k} iterations, "
                                              f"{100 * last:.0f} % in the last {k}")
    if a.eval:
        fio.write_text(out / "eval.json", json.dumps(results, indent=1))
        md = evaluation.markdown([evaluation.SplitResult(r["object"], r["split"], r["n"], r["successes"], (),
                                                         unstable=r.get("unstable"), inexact=r.get("inexact"))
                                  for r in results])
        fio.write_text(out / "eval.md", md + "\n")
        if fixed:
            what = f"the {fixed_description(sets[0], fixed)} it trained on"
        else:
            what = "test pre-grasps" + (f" (first {a.eval_max} per object only)" if a.eval_max else "")
        print(f"\nEvaluated on {what} (deterministic policy, one episode per pre-grasp):\n" + md, flush=True)
        key = "fixed" if fixed else "test"
        summary["eval_on"] = what
        summary[key] = results
        summary[f"{key}_untrained"] = untrained
        for r0, r1 in zip(untrained, results):
            print(f"{r1['object']} run {r1['run']}: success {r0['successes']}/{r0['n']} before training "
                  f"-> {r1['successes']}/{r1['n']} after", flush=True)
    fio.write_text(out / "summary.json", json.dumps(summary, indent=1))
    print(f"trained in {train_s:.0f} s; outputs in {out}", flush=True)
    if a.eval:
        print(_verdict(a, summary, untrained, results), flush=True)
    return summary


def _contacts(results: list[dict]) -> float:
    """Mean finger links touching the object after the last control step, over the evaluated pre-grasps."""
    pairs = [(r["contacts"], r["n"]) for r in results if r.get("contacts") is not None]
    return sum(c * n for c, n in pairs) / max(1, sum(n for _, n in pairs)) if pairs else float("nan")


def _verdict(a: RunConfig, summary: dict, untrained: list[dict], results: list[dict]) -> str:
    """The last line: what was learned, and what the full run is."""
    k0, k1 = sum(r["successes"] for r in untrained), sum(r["successes"] for r in results)
    c0, c1 = _contacts(untrained), _contacts(results)
    n = sum(r["n"] for r in results)
    done = summary["iterations_done"]
    done = f"{done} iteration{'' if done == 1 else 's'}"
    learned = []
    if c1 > c0 + 0.25:
        learned.append(f"to close the hand on the object ({c0:.1f} -> {c1:.1f} of its 9 finger links touching it "
                       f"at the end of an episode)")
    if k1 > k0:
        learned.append(f"to hold {k1} of {n} pre-grasps through the drop test ({k0} untrained)")
    trend = summary.get("train_success_trend")
    if learned and trend:
        learned[-1] += f"; its training episodes held {trend}"
    change = ("learned " + " and ".join(learned) if learned else
              f"did not visibly improve ({k0} -> {k1} of {n} held; {c0:.1f} -> {c1:.1f} finger links touching)")
    if a.fixed_pregrasps:
        what = f"--mesh {a.mesh}" if a.mesh is not None else f"--objects {' '.join(a.objects)}"
        gpu = config_lib.run_preset("gpu-paper")
        full = (f"python -m train.trpo {what} on a GPU: {gpu.preset} preset, "
                f"{gpu.num_envs:,} envs sampling the train split, {gpu.iterations} "
                f"iterations, tested on every unseen test pre-grasp")
        return (f"In {done} the policy {change}, on the same pre-grasps it trained on: this shows the "
                f"pipeline learning, not grasping unseen pre-grasps. The full run: {full}.")
    return f"In {done} the policy {change} on test pre-grasps (95 % intervals in eval.md)."


