"""``python -m mjx_grasp.baselines``: the P>0.5 and CT columns of the paper's Table II, beside the paper's.

Prints the table with 95 % Wilson intervals and writes ``table.md``, ``baselines.csv`` and ``baselines.json``
under ``--out``. ``--compute-scores`` first runs the physics-score pass and writes the scores into the pre-grasp
files (their content hash recomputed, ``meta["score"]`` the settings); without it the stored scores are used.
``--merge`` keeps the other objects' rows already in ``--out``, so that a full pass can run object by object.
``--score kappler|drop`` picks the score's definition (``mjx_grasp.baselines`` module doc; default ``kappler``
when computing); every row and the caption name the score its P>0.5 column used.
``--engine c`` runs the same episodes in C MuJoCo on the CPU (`mjx_grasp.c_episode`; ``--workers`` processes)
instead of the env's MJX rollout, for the scores and for CT; ``--ct-paper`` evaluates the paper's one CT action
(full flexion torque, spread motor off) on ``--split`` instead of choosing one from the grid on the train split.
The full MJX pass is for a GPU; a CPU-sized run: ``--preset short --max-pregrasps 8 --num-trials 2 --batch 16``;
the full C MuJoCo pass of one object's test split: ``--compute-scores --score-split test --engine c --workers 2
--ct-paper`` (docs/assets.md, "Physics scores and the CT baseline", has the cost).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import sys
import time
from pathlib import Path
from typing import Sequence

import jax
import numpy as np

from mjx_grasp import c_episode
from mjx_grasp import env as env_lib
from mjx_grasp import objects as objects_lib
from mjx_grasp import pregrasps as pregrasps_lib
from mjx_grasp.baselines import (DEFAULT_SCORE, ENGINES, NUM_TRIALS, PAPER_TABLE2, SCORES, ReleaseRule,
                                 constant_torque, first, p_above, paper_ct, score_and_store, score_kind,
                                 stored_part_scores, wilson_interval)
from mjx_grasp.io import write_text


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
    ap.add_argument("--score", default=None, choices=SCORES,
                    help=f"the physics score's definition (default with --compute-scores: {DEFAULT_SCORE}; without "
                         "it, the stored scores are reported, and naming a score checks that they are of it)")
    ap.add_argument("--release-cap", type=float, default=ReleaseRule().cap,
                    help="kappler score: latest release of the held object, s (default %(default)s)")
    ap.add_argument("--no-slip", action="store_true",
                    help="kappler score: also require no slip after the release (not only the drop test)")
    ap.add_argument("--score-split", default="all", choices=["train", "test", "all"],
                    help="pre-grasps to score with --compute-scores (default all; the table needs only --split)")
    ap.add_argument("--no-guarded-approach", action="store_true",
                    help="score trials start at the noisy pose even where the object is inside the open hand")
    ap.add_argument("--skip-ct", action="store_true", help="only the P>0.5 column")
    ap.add_argument("--max-pregrasps", type=int, default=None,
                    help="use only the first K pre-grasps of each split (CPU-sized runs)")
    ap.add_argument("--batch", type=int, default=4096, help="most scenes in one jitted rollout")
    ap.add_argument("--impl", default="jax", choices=("jax", "warp"), help="MJX physics (docs/physics.md)")
    ap.add_argument("--engine", default="jax", choices=ENGINES,
                    help="jax: the env's MJX rollout (default); c: its C MuJoCo twin on the CPU (mjx_grasp.c_episode)")
    ap.add_argument("--workers", type=int, default=None,
                    help="--engine c: processes (one C MuJoCo thread each; the result does not depend on it; "
                         "default 1)")
    ap.add_argument("--ct-paper", action="store_true",
                    help="CT: the paper's one action (full flexion, spread off) on --split, no grid search")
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
    if args.release_cap <= 0:
        ap.error(f"--release-cap must be > 0 s, got {args.release_cap}")
    score = args.score or DEFAULT_SCORE
    if args.engine == "c" and args.impl != "jax":
        ap.error(f"--engine c runs C MuJoCo: --impl {args.impl} is an MJX option")
    if args.workers is not None and args.engine != "c":
        ap.error("--workers is for --engine c (the MJX rollout batches with --batch)")
    workers = 1 if args.workers is None else args.workers
    if workers < 1:
        ap.error(f"--workers must be >= 1, got {workers}")
    if args.ct_paper and args.skip_ct:
        ap.error("--ct-paper and --skip-ct contradict each other")
    if args.no_slip and (score != "kappler" or not args.compute_scores):
        ap.error("--no-slip is a criterion of the kappler score being computed: use it with --compute-scores "
                 "and --score kappler")
    for name in names:   # every set is readable (and of the named score) before any work starts
        try:
            stored = pregrasps_lib.load(name, args.pregrasp_dir)
        except (OSError, ValueError) as e:
            ap.error(f"{name}: {e}")
        if not args.compute_scores and args.score:
            kind = score_kind(stored)
            if kind != args.score:
                ap.error(f"{name}: the stored scores are {kind!r} scores, not {args.score!r}: "
                         f"add --compute-scores to compute them, or leave --score out to report the stored ones")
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
            ids = first(pset.split(args.score_split), args.max_pregrasps)
            if args.score_split != args.split:   # with --max-pregrasps, make sure the reported ones are scored
                ids = np.union1d(ids, first(pset.split(args.split), args.max_pregrasps))
            pset = score_and_store(name, ids, args.pregrasp_dir, num_trials=args.num_trials, preset=args.preset,
                                   batch=args.batch, seed=args.seed, back_off=not args.no_guarded_approach,
                                   score=score, release=ReleaseRule(cap=args.release_cap), no_slip=args.no_slip,
                                   engine=args.engine, workers=workers, verbose=True, **overrides)
        rep_ids = first(pset.split(args.split), args.max_pregrasps)
        pk, pn, missing = p_above(pset, rep_ids)
        if missing:
            print(f"  {missing} of {len(rep_ids)} reported pre-grasps have no physics score "
                  f"(run with --compute-scores)", flush=True)
        row = {"object": name, "split": args.split, "preset": args.preset,
               "episode_steps": env_lib.make_config(args.preset, **overrides).episode_steps,
               "num_trials": pset.meta.get("score", {}).get("num_trials", ""), "score": score_kind(pset),
               "score_engine": (pset.meta.get("score") or {}).get("engine", "mjx" if score_kind(pset) != "none"
                                                                   else ""),
               "p05_k": pk, "p05_n": pn, "p05_missing": missing, "p05_paper": PAPER_TABLE2[name][0],
               "ct_paper": PAPER_TABLE2[name][1]}
        if pn:
            lo, hi = wilson_interval(pk, pn)
            row.update(p05_pct=100 * pk / pn, p05_lo=100 * lo, p05_hi=100 * hi)
        if row["score"] == "kappler":   # the other reading: the drop test alone, without the no-slip criterion
            bk, bn, _ = p_above(pset.with_scores(stored_part_scores(pset, "held_b")), rep_ids)
            row.update(p05_drop_only_k=bk, p05_drop_only_n=bn)
            print(f"  P>0.5 {_pct(pk, pn)}; counting the drop test alone (no slip check): {_pct(bk, bn)}", flush=True)
        if not args.skip_ct:
            t_ct = time.perf_counter()
            rollout = None
            if args.engine == "c":
                rollout = c_episode.CRollout(name, pset, args.preset, workers=workers, **overrides)
            if args.ct_paper:
                ct = paper_ct(name, pset, args.split, rollout, args.max_pregrasps, args.preset, args.batch,
                              **overrides)
            else:
                ct = constant_torque(name, pset, args.split, args.preset, batch=args.batch,
                                     max_pregrasps=args.max_pregrasps, rollout=rollout, verbose=True, **overrides)
            lo, hi = wilson_interval(ct.k, ct.n)
            row.update(ct_k=ct.k, ct_n=ct.n, ct_pct=100 * ct.rate, ct_lo=100 * lo, ct_hi=100 * hi,
                       ct_flex=ct.action[0], ct_spread=ct.action[3], ct_grid=ct.grid,
                       ct_choice="paper" if args.ct_paper else "grid on train",
                       ct_engine=rollout.settings()["engine"] if rollout is not None else "mjx",
                       ct_seconds=round(time.perf_counter() - t_ct, 1))
            if ct.grid:
                best = next(g for g in ct.grid if tuple(g["action"]) == ct.action)
                row["ct_train_pct"] = 100 * best["train_k"] / best["train_n"]
            print(f"  CT ({row['ct_choice']}, {row['ct_engine']}): {_pct(ct.k, ct.n)}", flush=True)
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
    settings = {(r["split"], r["preset"], r["episode_steps"], r["num_trials"], r.get("max_pregrasps"),
                 r.get("score", "unknown"), r.get("score_engine"), r.get("ct_engine"), r.get("ct_choice"))
                for r in rows}
    if len(settings) == 1:
        r0 = rows[0]
        caption = (f"Baselines on the {args.split} split, preset {args.preset!r} (episode {r0['episode_steps']} "
                   f"steps), physics score {r0.get('score', 'unknown')!r} from {r0['num_trials'] or '?'} "
                   f"trials" + (f" ({r0['score_engine']})" if r0.get("score_engine") else "")
                   + (f", CT {r0['ct_choice']} ({r0['ct_engine']})" if "ct_k" in r0 else "")
                   + (f", first {args.max_pregrasps} pre-grasps per split" if args.max_pregrasps else ""))
    else:
        caption = "Baselines (rows of different settings, see baselines.csv)"
    lines = [
        caption + ". Success %, [95 % Wilson interval], (k/n); paper: Table II.",
        "",
        "| object | P>0.5 ours | score | P>0.5 paper | CT ours | CT paper | CT action (flex, spread) | CT train |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        ct = _pct(r["ct_k"], r["ct_n"]) if "ct_k" in r else "skipped"
        act = f"({r['ct_flex']:g}, {r['ct_spread']:g})" if "ct_k" in r else ""
        tr = f"{r['ct_train_pct']:.1f}" if "ct_train_pct" in r else ""
        lines.append(f"| {r['object']} | {_pct(r['p05_k'], r['p05_n'])} | {r.get('score', 'unknown')} | "
                     f"{r['p05_paper']:.1f} | {ct} | "
                     f"{r['ct_paper']:.1f} | {act} | {tr} |")
    table = "\n".join(lines)
    print()
    print(table)
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "table.md", table + "\n")
    cols = ["object", "split", "preset", "episode_steps", "score", "score_engine", "num_trials", "max_pregrasps", "p05_k", "p05_n", "p05_missing", "p05_pct",
            "p05_lo", "p05_hi", "p05_drop_only_k", "p05_drop_only_n", "p05_paper", "ct_k", "ct_n", "ct_pct", "ct_lo", "ct_hi", "ct_paper", "ct_flex",
            "ct_spread", "ct_train_pct", "ct_choice", "ct_engine", "seconds"]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({c: (f"{r[c]:.2f}" if isinstance(r.get(c), float) else r.get(c, "")) for c in cols})
    write_text(out / "baselines.csv", buf.getvalue())
    write_text(out / "baselines.json", json.dumps({"args": vars(args), "rows": rows}, indent=1, default=_jsonable)
               + "\n")
    print(f"\nwrote {out / 'table.md'}, {out / 'baselines.csv'}, {out / 'baselines.json'} "
          f"({time.perf_counter() - t_all:.1f} s in all)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
