"""brax's PPO (train/ppo/, through mjx_grasp/brax_env.py) against our TRPO (train/trpo/) on one object, same
episode, same physics, same wall-clock budget: test success vs wall-clock.

    python benchmarks/ppo_vs_trpo.py --object drill --budget-s 150 --out runs/ppo_vs_trpo     # one GPU
    python benchmarks/ppo_vs_trpo.py --tiny --out /tmp/pvt                                     # CPU smoke

Each learner trains one policy from `--seed` until `--budget-s` seconds of training have passed (wall-clock from
the start of its training, compile included, its evaluations excluded; the iteration or epoch in progress
finishes). Its deterministic (mean action) policy is tested once from each test pre-grasp of the object (the
first `--eval-max`; 0: all) at the start, whenever `--eval-every-s` more training seconds have passed (at an
iteration's / epoch's end) and at the end. TRPO is tested on the native env (train.evaluation), PPO on the
adapter (brax_env.make_evaluator), which gives the native env's observations for the same pre-grasps
(tests/test_ppo.py). Both use MJX's JAX physics by default (the adapter cannot vmap the warp backend);
`--trpo-impl warp` runs TRPO on warp instead (what a TRPO user would pick on a GPU; not like for like).

Writes `--out`/ppo_vs_trpo.json (both curves, settings, device), table.md and ppo_vs_trpo.png (test success with
95 % Wilson intervals vs training seconds). Budget: about 2 x budget + compile slack + the evaluations (each one
episode of every evaluated test pre-grasp).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

_ROOT = Path(__file__).resolve().parents[1]
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))

from mjx_grasp import baselines, brax_env, make_env  # noqa: E402
from train import evaluation, ppo, provenance, sharding, trpo  # noqa: E402


def device_name() -> str:
    d = jax.devices()[0]
    return f"{d.platform}:{getattr(d, 'device_kind', str(d))}"


class _Clock:
    """Training seconds: wall-clock since start, less the time spent testing."""

    def __init__(self, every: float):
        self.start, self.outside, self.every, self.next = time.perf_counter(), 0.0, every, every

    def train_s(self) -> float:
        return time.perf_counter() - self.start - self.outside

    def due(self, train_s: float) -> bool:
        if train_s < self.next:
            return False
        while self.next <= train_s:
            self.next += self.every
        return True


def _point(res: evaluation.SplitResult, **kw) -> dict:
    # the held pre-grasps' ids: the two learners are tested on the same pre-grasps, so their ends pair up
    return {**kw, "test_successes": res.successes, "test_n": res.n, "test_success": res.rate,
            "success_ids": [int(i) for i in res.success_ids]}


def run_trpo(a: argparse.Namespace, ids: np.ndarray) -> dict:
    config = trpo.PRESETS[a.trpo_preset]
    if a.trpo_max_kl is not None:
        config = dataclasses.replace(config, max_kl=a.trpo_max_kl)
    env = make_env(a.object, contacts=a.contacts, preset=a.preset, num_envs=a.trpo_envs, impl=a.trpo_impl)
    eval_env, eval_ids = evaluation.split_env([a.object], "test", a.contacts, False, a.preset, ids=[ids],
                                              impl=a.trpo_impl)
    steps_per_it = env.num_envs * env.episode_length
    mesh = sharding.make_mesh(1)
    senv = sharding.shard_env(env, mesh)
    clock = _Clock(a.eval_every_s)
    state = sharding.replicate(trpo.init_state(env, config, 1, a.seed), mesh)

    def test(state, it: int) -> dict:
        t0 = time.perf_counter()
        train_s = clock.train_s()
        (res,) = evaluation.evaluate_on_env(eval_env, eval_ids, jax.device_put(state, jax.devices()[0]), 0,
                                            [a.object], "test", seed=a.seed)
        clock.outside += time.perf_counter() - t0
        p = _point(res, iteration=it, env_steps=it * steps_per_it, train_s=round(train_s, 2))
        print(f"  trpo: iteration {it}, {p['env_steps']:.3g} env steps, {train_s:.0f} s: test "
              f"{res.successes}/{res.n}", flush=True)
        return p

    t0 = time.perf_counter()
    compiled = trpo.run_iterations.lower(senv, config, state, 1).compile()
    compile_s = time.perf_counter() - t0
    curve = [test(state, 0)]
    curve[0]["train_s"] = 0.0
    it, history = 0, []
    while it == 0 or clock.train_s() < a.budget_s:   # at least one iteration, as PPO runs at least one epoch
        state, metrics = compiled(state)
        history.append(float(np.mean(jax.device_get(metrics)["success"])))
        it += 1
        done = clock.train_s() >= a.budget_s
        if clock.due(clock.train_s()) or done:
            curve.append(test(state, it))
    return {"learner": "trpo", "preset": a.trpo_preset, "impl": a.trpo_impl, "num_envs": env.num_envs,
            "config": dataclasses.asdict(config), "compile_s": round(compile_s, 2), "iterations": it,
            "env_steps": it * steps_per_it, "train_s": round(clock.train_s(), 2), "curve": curve,
            "train_success": history}


def run_ppo(a: argparse.Namespace, ids: np.ndarray) -> dict:
    config = dataclasses.replace(ppo.PRESETS[a.ppo_preset], **({"num_envs": a.ppo_envs} if a.ppo_envs else {}))
    env = brax_env.make_brax_env(a.object, contacts=a.contacts, preset=a.preset,
                                 privileged=config.privileged_critic)
    # Epochs of about --ppo-epoch-steps env steps; a cap far past what the budget can train (it stops on time).
    epochs = 10_000
    per_epoch = max(1, -(-a.ppo_epoch_steps // config.env_steps_per_training_step)) * config.env_steps_per_training_step
    state: dict = {"evaluator": None, "curve": [], "next": a.eval_every_s, "clock_outside": 0.0, "epochs": []}

    def test(step: int, make_policy, params, train_s: float) -> None:
        t0 = time.perf_counter()
        if state["evaluator"] is None:
            state["evaluator"] = brax_env.make_evaluator(env, make_policy, ids)
        res = ppo.evaluate(state["evaluator"], params, a.object, ids, "test", a.seed)
        p = _point(res, env_steps=step, train_s=round(train_s, 2))
        state["curve"].append(p)
        print(f"  ppo: {step:.3g} env steps, {train_s:.0f} s: test {res.successes}/{res.n} "
              f"(tested in {time.perf_counter() - t0:.0f} s)", flush=True)

    def on_epoch(step: int, make_policy, params, train_s: float) -> None:
        state["epochs"].append({"env_steps": step, "train_s": round(train_s, 2)})
        state["last"] = (step, make_policy, params, train_s)
        if step == 0:
            test(step, make_policy, params, 0.0)
        elif train_s >= state["next"] or train_s >= a.budget_s:
            while state["next"] <= train_s:
                state["next"] += a.eval_every_s
            test(step, make_policy, params, train_s)

    result = ppo.train(env, config, num_timesteps=per_epoch * epochs, num_evals=epochs + 1, seed=a.seed,
                       run_evals=False, time_limit_s=a.budget_s, on_epoch=on_epoch)
    if state["curve"][-1]["env_steps"] != result.env_steps:
        step, make_policy, params, train_s = state["last"]
        test(step, make_policy, params, train_s)
    return {"learner": "brax-ppo", "preset": a.ppo_preset, "impl": "jax", "num_envs": config.num_envs,
            "config": {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(config).items()},
            "epoch_env_steps": per_epoch, "epochs": state["epochs"], "env_steps": result.env_steps,
            "train_s": round(result.train_s, 2), "curve": state["curve"],
            "first_epoch_s (compile included)": state["epochs"][1]["train_s"] if len(state["epochs"]) > 1 else None}


def table(results: list[dict]) -> str:
    lines = ["| learner | envs | env steps | train s | test success |", "| --- | ---: | ---: | ---: | --- |"]
    for r in results:
        for p in r["curve"]:
            lo, hi = baselines.wilson_interval(p["test_successes"], p["test_n"])
            lines.append(f"| {r['learner']} ({r['preset']}, {r['impl']}) | {r['num_envs']} | {p['env_steps']:.3g} | "
                         f"{p['train_s']:.0f} | {100 * p['test_success']:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}] "
                         f"({p['test_successes']}/{p['test_n']}) |")
    return "\n".join(lines)


def paired(runs: list[list[dict]], ids: np.ndarray, at: int = -1) -> dict | None:
    """The two learners' tests number ``at`` (default: the last) on the same pre-grasps ``ids``, one seed a run
    (``runs``: each seed's ``learners`` list, the same two learners in the same order): (first - second) in
    points with its 95 % interval and p (train.experiments.stats.compare_paired: one seed, the paired bootstrap
    and the exact McNemar test; several, the random-effects t-test, which counts the seed-to-seed spread)."""
    if any(len(r) != 2 for r in runs) or len({tuple(x["learner"] for x in r) for r in runs}) != 1:
        return None
    from train.experiments import stats

    held = [np.stack([np.isin(ids, r[i]["curve"][at]["success_ids"]) for r in runs]) for i in (0, 1)]  # [S, P]
    c = stats.compare_paired(held[0], held[1], shared_seeds=True)
    return {"first": runs[0][0]["learner"], "second": runs[0][1]["learner"], "seeds": len(runs),
            "pregrasps": len(ids), "first_held": [int(h.sum()) for h in held[0]],
            "second_held": [int(h.sum()) for h in held[1]], "difference_points": round(c.diff, 1),
            "ci95_points": [round(c.lo, 1), round(c.hi, 1)], "stat_test": c.test, "p": round(c.p, 4), "df": c.df,
            "first_only": c.mcnemar.a_only, "second_only": c.mcnemar.b_only, "mcnemar_p": round(c.mcnemar.p, 4),
            "train_s": [[r[i]["curve"][at]["train_s"] for r in runs] for i in (0, 1)]}


def paired_by_test(runs: list[list[dict]], ids: np.ndarray) -> list[dict]:
    """``paired`` at every test after the first (untrained) one, when every curve has the same number of tests
    (each learner tested every --eval-every-s training seconds, so test k of both is at about k of those);
    otherwise only at the end. The end of a budget can fall between two improvements of one learner, so the
    curve of differences says more than its last point."""
    lengths = {len(x["curve"]) for r in runs for x in r}
    ats = range(1, lengths.pop()) if len(lengths) == 1 else [-1]
    return [{"test": at if at > 0 else "last", **p} for at in ats if (p := paired(runs, ids, at)) is not None]


def paired_line(pair: dict) -> str:
    """One sentence of ``paired``'s result."""
    seeds = f", {pair['seeds']} seeds" if pair["seeds"] > 1 else ""
    return (f"At the end, {pair['first']} - {pair['second']} on the same {pair['pregrasps']} test pre-grasps{seeds}: "
            f"{pair['difference_points']:+.1f} points [95 %: {pair['ci95_points'][0]:+.1f}, "
            f"{pair['ci95_points'][1]:+.1f}] (held {pair['first_held']} vs {pair['second_held']} a seed), "
            f"{_test_text(pair)}")


def _test_text(pair: dict) -> str:
    """The comparison's test: exact McNemar (one seed) or the random-effects t with the pooled discordant counts."""
    if pair.get("df") is None:   # one seed (or a record from before the t-test: its pooled McNemar p)
        return f"exact McNemar {pair['first_only']} / {pair['second_only']}, p = {pair.get('p', pair['mcnemar_p']):.3g}"
    return (f"random-effects t p = {pair['p']:.3g} ({pair['df']:.1f} df; discordant {pair['first_only']} / "
            f"{pair['second_only']} pooled over seeds)")


def pool(paths: list[str]) -> tuple[dict, str]:
    """``paired`` over stored records of one comparison at several seeds: (result, its line). ValueError when the
    records do not pair (another object, preset, budget, learners or test pre-grasps, or a repeated seed)."""
    recs = [json.loads(Path(x).read_text()) for x in paths]
    keys = ("object", "preset", "contacts", "budget_s", "eval_max", "trpo_preset", "trpo_envs", "trpo_max_kl",
            "trpo_impl", "ppo_preset", "ppo_envs", "learners")
    for x, r in zip(paths[1:], recs[1:]):
        other = [k for k in keys if r["args"].get(k) != recs[0]["args"].get(k)]
        if other:
            raise ValueError(f"{x} differs from {paths[0]} in {', '.join(other)}")
    seeds = [r["args"]["seed"] for r in recs]
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"repeated seeds {seeds}")
    missing = [x for x, r in zip(paths, recs) if "test_ids" not in r]
    if missing:
        raise ValueError(f"{', '.join(missing)}: no test_ids (the tested pre-grasps), so nothing to pair")
    if any(r["test_ids"] != recs[0]["test_ids"] for r in recs):
        raise ValueError("the records were tested on different pre-grasps (test_ids)")
    poses = {r["pregrasps_pose_sha256"] for r in recs if "pregrasps_pose_sha256" in r}   # records since 2026-12-18
    if len(poses) > 1:
        raise ValueError(f"the records were tested on different pre-grasp sets (pose hashes "
                         f"{', '.join(sorted(h[:12] for h in poses))}): the same ids, other poses")
    ids = np.asarray(recs[0]["test_ids"])
    pair = paired([r["learners"] for r in recs], ids)
    if pair is None:
        raise ValueError("each record needs the same two learners")
    pair["seed_values"] = seeds
    pair["by_test"] = paired_by_test([r["learners"] for r in recs], ids)
    lines = [paired_line(pair)] + [
        f"  test {p['test']}, at {np.mean(p['train_s'][0]):.0f} / {np.mean(p['train_s'][1]):.0f} training s (mean "
        f"over seeds): {p['difference_points']:+.1f} points [{p['ci95_points'][0]:+.1f}, {p['ci95_points'][1]:+.1f}], "
        f"held {sum(p['first_held'])} vs {sum(p['second_held'])}, {_test_text(p)}"
        for p in pair["by_test"]]
    return pair, "\n".join(lines)


def plot(results: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4))
    for r, c in zip(results, ("C0", "C1")):
        x = [p["train_s"] for p in r["curve"]]
        y = np.array([p["test_success"] for p in r["curve"]])
        ci = np.array([baselines.wilson_interval(p["test_successes"], p["test_n"]) for p in r["curve"]])
        ax.errorbar(x, 100 * y, yerr=100 * np.abs(ci.T - y), color=c, marker="o", capsize=3,
                    label=f"{r['learner']} ({r['preset']}, {r['num_envs']} envs, {r['impl']})")
    ax.set_xlabel("training seconds (compile included, testing excluded)")
    ax.set_ylabel("test success % (95 % Wilson)")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--object", default="drill")
    p.add_argument("--preset", default="paper", help="env preset, both learners (mjx_grasp.env.PRESETS)")
    p.add_argument("--contacts", action=argparse.BooleanOptionalAction, default=True)
    p.add_argument("--budget-s", type=float, default=150.0, help="training seconds a learner (compile included)")
    p.add_argument("--eval-every-s", type=float, default=None, help="test every S training s (default budget/3)")
    p.add_argument("--eval-max", type=int, default=0, help="first N test pre-grasps only (0: all)")
    p.add_argument("--trpo-preset", default="learner", help="train.trpo.PRESETS")
    p.add_argument("--trpo-envs", type=int, default=1024)
    p.add_argument("--trpo-max-kl", type=float, default=None, help="override the TRPO preset's max_kl")
    p.add_argument("--trpo-impl", default="jax", choices=("jax", "warp"))
    p.add_argument("--ppo-preset", default="playground", help="train.ppo.PRESETS")
    p.add_argument("--ppo-envs", type=int, default=None, help="override the PPO preset's num_envs")
    p.add_argument("--ppo-epoch-steps", type=int, default=2_000_000, help="env steps between PPO callbacks")
    p.add_argument("--learners", nargs="+", default=["ppo", "trpo"], choices=("ppo", "trpo"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tiny", action="store_true", help="CPU smoke size (donut, tiny presets)")
    p.add_argument("--out", default="runs/ppo_vs_trpo")
    p.add_argument("--pool", nargs="+", metavar="JSON", default=None,
                   help="no training: pool stored ppo_vs_trpo.json records of other seeds (writes --out/pooled.json)")
    a = p.parse_args(argv)
    if a.pool is not None:
        try:
            pair, line = pool(a.pool)
        except (OSError, ValueError, KeyError) as e:
            p.error(f"--pool: {e}")
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "pooled.json").write_text(json.dumps({"records": a.pool, "paired_end": pair}, indent=1))
        print(line, flush=True)
        return pair
    if a.tiny:
        a.object, a.preset, a.trpo_envs, a.ppo_preset, a.ppo_epoch_steps = "donut", "tiny", 4, "tiny", 32
        a.eval_max = a.eval_max or 4
        a.budget_s = min(a.budget_s, 30.0)
    if a.eval_every_s is None:
        a.eval_every_s = a.budget_s / 3
    if not (a.budget_s > 0 and a.eval_every_s > 0 and a.eval_max >= 0 and a.trpo_envs >= 1
            and (a.trpo_max_kl is None or a.trpo_max_kl > 0)):
        p.error("--budget-s, --eval-every-s, --trpo-max-kl must be > 0, --eval-max >= 0, --trpo-envs >= 1")
    if a.trpo_preset not in trpo.PRESETS or a.ppo_preset not in ppo.PRESETS:
        p.error(f"--trpo-preset: one of {sorted(trpo.PRESETS)}; --ppo-preset: one of {sorted(ppo.PRESETS)}")
    try:
        evaluation.check_objects([a.object])
    except ValueError as e:
        p.error(str(e))
    from mjx_grasp import pregrasps as pregrasps_lib

    pset = pregrasps_lib.load(a.object)
    ids = pset.split("test")[:a.eval_max or None]
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    device = device_name()
    print(f"brax PPO vs TRPO on {a.object} ({a.preset} preset, contacts={a.contacts}), {a.budget_s:.0f} s of "
          f"training each, {len(ids)} test pre-grasps, device {device}", flush=True)
    results: list[dict] = []
    record = {"device": device, "jax": jax.__version__, "provenance": provenance.provenance(), "args": vars(a),
              "test_ids": [int(i) for i in ids], "pregrasps_pose_sha256": pset.pose_hash(), "learners": results}
    for name in a.learners:
        t0 = time.perf_counter()
        results.append((run_ppo if name == "ppo" else run_trpo)(a, ids))
        results[-1]["wall_s"] = round(time.perf_counter() - t0, 1)
        (out / "ppo_vs_trpo.json").write_text(json.dumps(record, indent=1))   # after each: a cut call keeps it
    md = table(results)
    pair = paired([results], ids)
    if pair is not None:
        record["paired_end"] = pair
        (out / "ppo_vs_trpo.json").write_text(json.dumps(record, indent=1))
        md += "\n\n" + paired_line(pair)
    title = f"{a.object}, {a.preset} preset, {device}"
    (out / "table.md").write_text(f"{title}; test split, mean action, {a.budget_s:.0f} s budget\n\n{md}\n")
    try:
        plot(results, out / "ppo_vs_trpo.png", title)
    except ImportError as e:
        print(f"no plot: {e}", flush=True)
    print("\n" + md, flush=True)
    return record


if __name__ == "__main__":
    main()
