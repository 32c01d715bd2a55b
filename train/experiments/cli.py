"""``python -m train.experiments``: flags -> `config.ExperimentConfig`, then the tables (train.experiments.runner) or
a merge of earlier runs' tables (train.experiments.merge). docs/training.md, "Experiments", describes the tables,
the paired columns, the outputs and the sizes.

    python -m train.experiments --table 2 --objects all                    # GPU: paper-sized
    python -m train.experiments --table 1 2 3 --objects drill --seeds 3    # several tables share trainings
    python -m train.experiments --table 2 --quick                          # CPU: the same code path, minutes
    python -m train.experiments --table 2 --from-checkpoints results       # the table again, nothing trained
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Sequence

from train.config import EXPERIMENT_FIELDS, FULL, QUICK, REPO, ExperimentConfig
from train.experiments.merge import merge
from train.experiments.paper import LEARNED
from train.experiments.report import print_summary
from train.experiments.runner import RunError, Runner, _device

_DESCRIPTION = "the paper's Tables I-III (Merzic et al. 2019, Sec. V), with our numbers beside theirs"


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m train.experiments", description=_DESCRIPTION,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--table", type=int, nargs="+", required=True, choices=(1, 2, 3),
                   help="table(s) to produce; several in one call share trainings and baselines")
    p.add_argument("--objects", nargs="+", default=None, help="object names or 'all' (default drill; quick: donut)")
    p.add_argument("--quick", action="store_true", help="CPU-sized run of the same code path (see the module doc)")
    p.add_argument("--out", default=None, help="output folder (default results/, quick: results/quick/)")
    p.add_argument("--preset", default=None, help="env preset: paper, short, tiny (default paper; quick: tiny)")
    p.add_argument("--iterations", type=int, default=None,
                   help="TRPO iterations a training at most: its budget (200; quick 2)")
    p.add_argument("--plateau-window", type=int, default=None, metavar="W",
                   help="stop a training once its train success rose less than --plateau-delta over the last W "
                        "iterations, checked every W (10; quick 1; 0: train the whole budget)")
    p.add_argument("--plateau-delta", type=float, default=None,
                   help="the plateau's rise, as a success fraction (0.01: one point)")
    p.add_argument("--num-envs", type=int, default=None,
                   help="Tables II/III: parallel envs per policy and seed (4096; quick 8)")
    p.add_argument("--pregrasps", type=int, default=None, help="Table I: pre-grasps per object, P (100; quick 2)")
    p.add_argument("--envs-per-pregrasp", type=int, default=None, help="Table I: envs per policy, M (32; quick 4)")
    p.add_argument("--table1-split", default=None, choices=("train", "test", "all"),
                   help="Table I draws its pre-grasps from this split (default test)")
    p.add_argument("--columns", nargs="+", default=None, metavar="COLUMN",
                   help="run only these learned columns (of -C, C; -C -N, C -N, -C N, C N), the others read "
                        "'not run' (default: all); 'noC' spells '-C' where the shell word would start with '-' "
                        "(--columns noC C)")
    p.add_argument("--separate-columns", action="store_true", default=None,
                   help="train every learned column as its own program (default: -C and C paired in one, the -C "
                        "runs' contact inputs zeroed)")
    p.add_argument("--seeds", type=int, default=None,
                   help="independent trainings of every policy, as runs of one program (3; quick 1)")
    p.add_argument("--seed", type=int, default=None, help="first seed; run k of a training is seed + k")
    p.add_argument("--trpo-preset", default=None, help="TRPO preset, train.trpo.PRESETS (default baselines)")
    p.add_argument("--max-kl", type=float, default=None, help="override TRPO's max_kl")
    p.add_argument("--impl", default=None, choices=("jax", "warp"), help="physics (default jax; docs/physics.md)")
    p.add_argument("--ct-max-train", type=int, default=None,
                   help="CT grid search on the first K train pre-grasps only (default all; quick 4)")
    p.add_argument("--max-test", type=int, default=None,
                   help="Tables II/III: evaluate on the first K test pre-grasps only (default all; quick 16)")
    p.add_argument("--ct-batch", type=int, default=None, help="most scenes in one CT rollout (default 4096)")
    p.add_argument("--skip-ct", action="store_true", default=None,
                   help="leave both CT columns 'not run' (e.g. when another process of a --merge computes them)")
    p.add_argument("--ct-tuned", action=argparse.BooleanOptionalAction, default=None,
                   help="the 'CT (tuned)' column: a grid of constant actions an object, the best on its train "
                        "split (default on)")
    p.add_argument("--checkpoint-every", type=int, default=None, help="iterations between checkpoints (default 10)")
    p.add_argument("--train-time-limit", type=float, default=None, metavar="S",
                   help="stop each training after S wall-clock s (compile included) with a checkpoint, then test "
                        "what it learned; the tables state the iterations done (default: no limit)")
    p.add_argument("--iterations-per-call", type=int, default=None,
                   help="TRPO iterations fused into one jitted call (default 1)")
    p.add_argument("--resume", action=argparse.BooleanOptionalAction, default=None,
                   help="continue (or reuse) trainings found under --out (default on)")
    p.add_argument("--fast-compile", action=argparse.BooleanOptionalAction, default=None,
                   help="XLA fast-compile mode (default off; quick: on)")
    p.add_argument("--jax-cache", default=str(REPO / ".jax_cache"),
                   help="persistent XLA compilation cache ('' to disable)")
    p.add_argument("--merge", nargs="+", default=None, metavar="DIR",
                   help="write one table under --out from these runs' table<N>.json (no training; see merge())")
    p.add_argument("--from-checkpoints", default=None, metavar="DIR",
                   help="regenerate the table(s) from the trainings and CT caches of an earlier run's --out DIR, "
                        "with its settings (DIR/table<N>.json), training nothing; written under --out (default "
                        "DIR/from-checkpoints)")
    return p


def resolve(a: argparse.Namespace, p: argparse.ArgumentParser) -> ExperimentConfig:
    """Parsed flags -> the experiment's config: the quick or full preset, then every flag given."""
    from train.cli import check_common

    flags = {k: getattr(a, k) for k in EXPERIMENT_FIELDS if getattr(a, k, None) is not None}
    flags["table"] = sorted(set(a.table))
    c = (QUICK if a.quick else FULL).replace(**flags)
    c = c.replace(objects=check_common(c.objects, c.preset, c.trpo_preset, p))
    for name in ("iterations", "num_envs", "pregrasps", "envs_per_pregrasp", "seeds", "checkpoint_every",
                 "iterations_per_call", "ct_batch"):
        if getattr(c, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1")
    if c.plateau_window < 0 or not c.plateau_delta > 0:
        p.error("--plateau-window must be >= 0 and --plateau-delta > 0")
    for name in ("ct_max_train", "max_test"):
        if getattr(c, name) is not None and getattr(c, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1")
    if c.max_kl is not None and not c.max_kl > 0:
        p.error("--max-kl must be > 0")
    if c.train_time_limit is not None and not c.train_time_limit > 0:
        p.error("--train-time-limit must be > 0 seconds")
    known = {col for t in LEARNED.values() for col in t}
    if c.columns is not None:
        # argparse takes a lone "-C" for an option: "noC" is its spelling inside a list of columns.
        c = c.replace(columns=["-C" + col[3:] if col.startswith("noC") else col for col in c.columns])
        if not set(c.columns) <= known:
            p.error(f"unknown --columns {sorted(set(c.columns) - known)}: expected some of {sorted(known)}")
    return c


def regenerated(a: argparse.Namespace, p: argparse.ArgumentParser) -> list[tuple[ExperimentConfig, list[int]]]:
    """--from-checkpoints DIR: the configs that wrote DIR's requested tables (their ``settings``), each with the
    tables it regenerates. The config keeps its original table list: which columns trained as pairs depends on
    it."""
    given = [k for k in EXPERIMENT_FIELDS if k not in ("table", "out", "from_checkpoints") and getattr(a, k, None)
             not in (None, False)]
    if given:
        p.error(f"--from-checkpoints takes its settings from DIR/table<N>.json: drop "
                f"{', '.join('--' + k.replace('_', '-') for k in given)}")
    src = Path(a.from_checkpoints)
    out = a.out or str(src / "from-checkpoints")
    if Path(out).resolve() == src.resolve():
        p.error("--from-checkpoints writes its tables elsewhere: give another --out")
    jobs: list[tuple[ExperimentConfig, list[int]]] = []
    for t in sorted(set(a.table)):
        path = src / f"table{t}.json"
        if not path.exists():
            p.error(f"{path} not found: --from-checkpoints regenerates the tables a run wrote")
        settings = json.loads(path.read_text())["settings"]
        if settings.get("merged_from"):
            p.error(f"{path} is a merge of {', '.join(settings['merged_from'])}: regenerate each of them, then "
                    f"--merge the results")
        fields = {k: v for k, v in settings.items() if k in EXPERIMENT_FIELDS and k not in ("out", "from_checkpoints")}
        c = FULL.replace(**fields).replace(out=out, from_checkpoints=str(src), resume=True)
        for job in jobs:
            if job[0] == c:
                job[1].append(t)
                break
        else:
            jobs.append((c, [t]))
    return jobs


def main(argv: Sequence[str] | None = None) -> dict[int, dict]:
    p = parser()
    a = p.parse_args(argv)
    if a.from_checkpoints is not None and a.merge is not None:
        p.error("--from-checkpoints and --merge: one at a time")
    if a.merge is not None:
        if a.out is None:
            p.error("--merge needs --out")
        results = {}
        for t in sorted(set(a.table)):
            try:
                results[t] = merge(t, a.merge, a.out)
            except ValueError as e:
                print(f"error: {e}", file=sys.stderr)
                sys.exit(2)
            print_summary(results[t])
        print(f"\nwrote the merged table(s) under {a.out}", flush=True)
        return results
    import jax

    if a.jax_cache:
        jax.config.update("jax_compilation_cache_dir", a.jax_cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    if a.from_checkpoints is not None:
        jobs = regenerated(a, p)
    else:
        c = resolve(a, p)
        jobs = [(c, list(c.table))]
    if any(c.fast_compile for c, _ in jobs):
        jax.config.update("jax_disable_most_optimizations", True)
    t0 = time.perf_counter()
    results = {}
    from train.checkpoint import CheckpointError

    for c, tables in jobs:
        print(f"tables {tables} | objects {', '.join(c.objects)} | preset {c.preset} | up to {c.iterations} "
              f"iterations | {c.seeds} seed(s) | device {_device()} | out {c.out}"
              + (f" | from the checkpoints in {c.from_checkpoints}" if c.from_checkpoints else ""), flush=True)
        runner = Runner(c)
        try:
            for t in tables:
                results[t] = runner.table(t)
        except CheckpointError as e:  # e.g. --out holds trainings of other settings
            print(f"error: {e}\n(pass another --out, or --no-resume after removing that folder)", file=sys.stderr)
            sys.exit(2)
        except RunError as e:
            print(f"error: {e}", file=sys.stderr)
            sys.exit(2)
    for t in sorted(results):
        print_summary(results[t])
    print(f"\nwrote {', '.join(f'table{t}.md/csv/json/png' for t in sorted(results))} under "
          f"{', '.join(sorted({c.out for c, _ in jobs}))} ({time.perf_counter() - t0:.0f} s in all)", flush=True)
    return results


if __name__ == "__main__":
    main()
