"""``python -m train.experiments``: the paper's Tables I-III (Merzic et al. 2019, Sec. V), with our numbers beside theirs.

    python -m train.experiments --table 2 --objects all                    # GPU: paper-sized (see defaults below)
    python -m train.experiments --table 1 2 3 --objects drill --seeds 3    # several tables share trainings
    python -m train.experiments --table 2 --quick                          # CPU: the same code path, minutes

Tables (success % of stable grasps, every cell with its 95 % Wilson interval, n and the number of seeds):

- Table I, single object single pre-grasp: per object, P pre-grasps (default 100) drawn without replacement from
  ``--table1-split`` (default ``test``, so that the CT action, chosen on the train split, never saw them) with
  ``numpy.random.default_rng([seed, object index, 1])``; one policy per pre-grasp, all trained at once with
  ``trpo.train(..., num_runs=P * S)`` on one env of ``P * S * M`` scenes whose ``pregrasp_ids`` give run k the
  pre-grasp ``k // S`` on its envs ``k*M .. (k+1)*M - 1`` (run k is seed ``seed + k``). Each policy is then
  tested once on its own pre-grasp, deterministic (mean action), no noise: `trpo.evaluate` on the training env
  itself, taking the first of the run's M (identical) scenes; how often the M copies agree is recorded
  (``replica_agreement``: 1.0 on CPU; MJX on a GPU may differ in round-off). Columns: P>0.5, CT, no contacts,
  contacts.
- Table II, single object multiple pre-grasps: one policy per object (per seed), trained on the train split
  (every episode starts at train pre-grasps drawn uniformly), tested once on every test pre-grasp as
  `evaluation.evaluate_on_split` does it (its env, deterministic policy; the env is built once and reused by
  every policy and seed, so that the evaluation compiles once: `Runner.evaluate_split`). Columns: P>0.5, CT
  (both on the test split), -C, C.
- Table III, as II but tested with pose noise (the same noise keys for every policy: common random numbers);
  four policies: {-C, C} x trained without (-N) / with (N) noise. The -N policies are Table II's policies (when
  both tables run in one invocation they are trained once). CT and P>0.5 are Table II's: CT is open loop, so
  observation noise does not change it, and the physics score has noise built in.

Baselines (`mjx_grasp.baselines`): CT is one constant action chosen on the train split by the module's grid
search (`constant_torque`; with ``--ct-max-train K`` on its first K train pre-grasps only), then run once on the
table's pre-grasps with a shared `ConstantTorqueRollout` (Table I: the P pre-grasps; II/III: the test split).
The action and each outcome are cached in ``<out>/ct/<object>.json`` and reused by a later run in that folder
whose settings, pre-grasps, env config and platform match (`Runner.ct_result`); ``--skip-ct`` leaves the column
"not run" (for a process of a ``--merge`` whose partner computes it). Per object, the learned columns run first
and the baselines after them, so that a time-limited run tests what it trained before the CT grid.
P>0.5 is the share of the table's pre-grasps whose stored physics score is > 0.5 (`baselines.p_above`). Scores
are NaN until ``python -m mjx_grasp.baselines --compute-scores`` has written them: the cell then reads "n/a" and
the run says so.

Seeds: ``--seeds S`` trains S independent runs of every policy at once (``num_runs``; Table I: S per
pre-grasp). A learned cell reports the mean over seeds of each seed's success %, and the Wilson interval pooled
over all seed x pre-grasp trials (k = successes summed over seeds, n = S x pre-grasps). Every seed sees the same
pre-grasps, so the mean equals the pooled k / n; the pooled interval treats the S x n trials as independent,
which ignores the between-seed variance (the per-seed rates are in the JSON to judge it).

Verdicts: for each claim of the paper (learned > CT, contacts >= no contacts, and in Table III noise-trained >=
noise-free-trained under noise), every pair of cells is "holds (resolved)" when our intervals are disjoint in
the claimed order, "reversed (resolved)" when disjoint in the other order, and "not resolved" when they overlap.

``--columns`` runs only the named learned columns (e.g. ``--columns C "C N"``); the others read "not run" and
their comparisons "n/a". The tests use it to cover every table's code path with fewer compiled programs.

Paired columns (default; ``--separate-columns`` turns it off): a -C policy and its C partner (same table, same
training noise) are trained as runs of one program on the contacts env, the -C runs with their 27 contact inputs
zeroed after normalisation (`normalize.Normaliser.seen`), and both are tested by one evaluation program. That
is the same learner as a 17-input one: the zeroed inputs' weights get no gradient and, under the orthogonal
init, the other first-layer weights are distributed as a 17-input network's, so only the random streams differ
(with S seeds, -C seed s is run s, C seed s run S + s, each initialised from seed + run). What it buys: one
compile of the env step, the TRPO iteration and the evaluation instead of two, and on a shared GPU half the
processes.

Outputs under ``--out`` (default ``results/``; with ``--quick`` ``results/quick/``): ``table<N>.md``,
``table<N>.csv`` (one row per cell), ``table<N>.png`` (bar chart with the paper's values as markers),
``table<N>.json`` (everything: settings, device, every cell with per-seed counts and the ids of the pre-grasps
held, CT actions, per-training wall-clock), and ``runs/<kind>/<object>-<variant>/`` per training: ``args.json``
(as ``train.cli`` writes it, so `train.render` can load the policy), ``checkpoints/``, ``summary.json``.
Trainings are resumed from their checkpoints (``--no-resume`` refuses existing ones): a run that is cut off
continues where it stopped, and a finished one is reused without training.

Fixed device budgets: ``--train-time-limit S`` stops each training after S wall-clock seconds (compile
included) with a checkpoint and tests what it learned; the tables state the iterations done next to those asked.
``--merge DIR ... --out OUT`` writes one table from several runs' ``table<N>.json`` (e.g. one process per object
and column sharing a GPU, ``benchmarks/gpu_session.sh table2all``), refusing runs of different settings or with
disagreeing baseline cells (`merge`).

Sizes. Defaults are the paper's, for a GPU: ``--preset paper``; Tables II/III ``--num-envs 4096`` envs per policy,
``--iterations 100``; Table I ``--pregrasps 100 --envs-per-pregrasp 32``, ``--iterations 100``. ``--quick`` is the
same code path at CPU size: preset ``tiny``, object ``donut`` unless given, 8 envs per policy, 2 pre-grasps x 4
envs for Table I, 2 iterations, CT grid on the first 4 train pre-grasps, Tables II/III on the first 16 test
pre-grasps (``--max-test``: the same evaluation steps on a subset; P>0.5 and CT then use the same subset), XLA's
fast-compile mode (``jax_disable_most_optimizations``: about half the XLA compile time of each env program on
CPU, slower steps, the right trade for tiny runs); explicit flags override any of these. Objects default to
``drill`` (quick: ``donut``); ``--objects all`` gives the paper's five rows.

CPU cost (2 shared cores): every distinct env program (one per training variant, one per evaluation env, one
for CT) costs about 15-20 s of tracing and lowering plus 10-30 s of XLA compile, whatever the batch; the compute
of a quick run is seconds. ``--table 1 2 3 --quick`` builds 13 such programs (8.3 min measured), ``--table 2
--quick`` 5 (about 4 min).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import hashlib
import io
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

REPO = Path(__file__).resolve().parents[1]

# SPEC S1: the paper's tables, success % on the test set.
PAPER: dict[int, dict[str, dict[str, float]]] = {
    1: {
        "donut": {"P>0.5": 37, "CT": 57, "-C": 81, "C": 91},
        "bottle": {"P>0.5": 31, "CT": 43, "-C": 58, "C": 62},
        "hammer": {"P>0.5": 26, "CT": 27, "-C": 45, "C": 48},
        "drill": {"P>0.5": 15, "CT": 22, "-C": 38, "C": 46},
        "tape": {"P>0.5": 17, "CT": 28, "-C": 35, "C": 37},
    },
    2: {
        "donut": {"P>0.5": 48.0, "CT": 48.3, "-C": 51.7, "C": 56.3},
        "bottle": {"P>0.5": 22.1, "CT": 51.5, "-C": 67.7, "C": 69.1},
        "hammer": {"P>0.5": 26.4, "CT": 34.9, "-C": 35.8, "C": 38.7},
        "drill": {"P>0.5": 7.3, "CT": 20.7, "-C": 23.2, "C": 25.6},
        "tape": {"P>0.5": 15.6, "CT": 33.3, "-C": 40.0, "C": 41.5},
    },
    3: {
        "donut": {"P>0.5": 37.9, "CT": 48.3, "-C -N": 50.6, "C -N": 51.7, "-C N": 52.9, "C N": 56.3},
        "bottle": {"P>0.5": 27.9, "CT": 51.5, "-C -N": 64.7, "C -N": 64.7, "-C N": 63.2, "C N": 70.6},
        "hammer": {"P>0.5": 16.0, "CT": 34.9, "-C -N": 33.9, "C -N": 35.8, "-C N": 34.9, "C N": 39.6},
        "drill": {"P>0.5": 7.3, "CT": 20.7, "-C -N": 18.3, "C -N": 19.5, "-C N": 19.5, "C N": 28.0},
        "tape": {"P>0.5": 15.5, "CT": 33.3, "-C -N": 39.3, "C -N": 40.7, "-C N": 43.7, "C N": 44.4},
    },
}

# Learned columns: name -> (contacts, trained with pose noise). Test-time noise: Table III only.
LEARNED: dict[int, dict[str, tuple[bool, bool]]] = {
    1: {"-C": (False, False), "C": (True, False)},
    2: {"-C": (False, False), "C": (True, False)},
    3: {"-C -N": (False, False), "C -N": (True, False), "-C N": (False, True), "C N": (True, True)},
}
TEST_NOISE = {1: False, 2: False, 3: True}
TITLES = {
    1: "Table I: single object, single pre-grasp (one policy per pre-grasp, tested on its own pre-grasp)",
    2: "Table II: single object, multiple pre-grasps (one policy per object, tested on the test split)",
    3: "Table III: multiple pre-grasps, pose noise at test time (policies trained without -N / with N noise)",
}
BASELINE_COLUMNS = ("P>0.5", "CT")


def columns(table: int) -> tuple[str, ...]:
    return BASELINE_COLUMNS + tuple(LEARNED[table])


def partner(table: int, column: str) -> str:
    """The learned column of ``table`` with the other contacts setting and the same training noise."""
    contacts, noise = LEARNED[table][column]
    return next(c for c, v in LEARNED[table].items() if v == (not contacts, noise))


def pair_layout(n: int) -> tuple[np.ndarray, dict[str, np.ndarray], list[str]]:
    """A -C / C pair of n runs each: (obs_seen [2n, 44], column -> run indices, column of every run).

    Runs 0..n-1 are -C and see the 17 state dimensions only; runs n..2n-1 are C and see all 44.
    """
    from mjx_grasp import env as env_lib

    seen = np.ones((2 * n, env_lib.STATE_SIZE + env_lib.CONTACT_SIZE), np.float32)
    seen[:n, env_lib.STATE_SIZE:] = 0.0
    return seen, {"-C": np.arange(n), "C": np.arange(n, 2 * n)}, ["-C"] * n + ["C"] * n


# ---------------------------------------------------------------------------------------------- settings


@dataclasses.dataclass(frozen=True)
class Sizes:
    """How big a run is. ``FULL`` is the paper's (GPU); ``QUICK`` is CPU-sized (tests, smoke runs)."""

    preset: str
    objects: tuple[str, ...]
    iterations: int
    num_envs: int            # Tables II/III: envs per policy (per seed)
    pregrasps: int           # Table I: P
    envs_per_pregrasp: int   # Table I: M
    ct_max_train: int | None  # CT grid on the first K train pre-grasps (None: all)
    max_test: int | None      # Tables II/III: only the first K test pre-grasps (None: all, the paper's protocol)
    fast_compile: bool


FULL = Sizes(preset="paper", objects=("drill",), iterations=100, num_envs=4096, pregrasps=100,
             envs_per_pregrasp=32, ct_max_train=None, max_test=None, fast_compile=False)
QUICK = Sizes(preset="tiny", objects=("donut",), iterations=2, num_envs=8, pregrasps=2, envs_per_pregrasp=4,
              ct_max_train=4, max_test=16, fast_compile=True)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m train.experiments", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--table", type=int, nargs="+", required=True, choices=(1, 2, 3),
                   help="table(s) to produce; several in one call share trainings and baselines")
    p.add_argument("--objects", nargs="+", default=None, help="object names or 'all' (default drill; quick: donut)")
    p.add_argument("--quick", action="store_true", help="CPU-sized run of the same code path (see the module doc)")
    p.add_argument("--out", default=None, help="output folder (default results/, quick: results/quick/)")
    p.add_argument("--preset", default=None, help="env preset: paper, short, tiny (default paper; quick: tiny)")
    p.add_argument("--iterations", type=int, default=None, help="TRPO iterations per training (100; quick 2)")
    p.add_argument("--num-envs", type=int, default=None,
                   help="Tables II/III: parallel envs per policy and seed (4096; quick 8)")
    p.add_argument("--pregrasps", type=int, default=None, help="Table I: pre-grasps per object, P (100; quick 2)")
    p.add_argument("--envs-per-pregrasp", type=int, default=None, help="Table I: envs per policy, M (32; quick 4)")
    p.add_argument("--table1-split", default="test", choices=("train", "test", "all"),
                   help="Table I draws its pre-grasps from this split (default test)")
    p.add_argument("--columns", nargs="+", default=None, metavar="COLUMN",
                   help="run only these learned columns (of -C, C; -C -N, C -N, -C N, C N), the others read "
                        "'not run' (default: all); 'noC' spells '-C' where the shell word would start with '-' "
                        "(--columns noC C)")
    p.add_argument("--separate-columns", action="store_true",
                   help="train every learned column as its own program (default: -C and C paired in one, the -C "
                        "runs' contact inputs zeroed)")
    p.add_argument("--seeds", type=int, default=1, help="independent runs of every policy, trained at once (1)")
    p.add_argument("--seed", type=int, default=0, help="first seed; run k of a training is seed + k")
    p.add_argument("--trpo-preset", default="baselines", help="TRPO preset (train.trpo.PRESETS)")
    p.add_argument("--max-kl", type=float, default=None, help="override TRPO's max_kl")
    p.add_argument("--impl", default="jax", choices=("jax", "warp"), help="physics (docs/physics.md)")
    p.add_argument("--ct-max-train", type=int, default=None,
                   help="CT grid search on the first K train pre-grasps only (default all; quick 4)")
    p.add_argument("--max-test", type=int, default=None,
                   help="Tables II/III: evaluate on the first K test pre-grasps only (default all; quick 16)")
    p.add_argument("--ct-batch", type=int, default=4096, help="most scenes in one CT rollout")
    p.add_argument("--skip-ct", action="store_true",
                   help="leave the CT column 'not run' (e.g. when another process of a --merge computes it)")
    p.add_argument("--checkpoint-every", type=int, default=10)
    p.add_argument("--train-time-limit", type=float, default=None, metavar="S",
                   help="stop each training after S wall-clock s (compile included) with a checkpoint, then test "
                        "what it learned; the tables state the iterations done (default: no limit)")
    p.add_argument("--iterations-per-call", type=int, default=1, help="TRPO iterations fused into one jitted call")
    p.add_argument("--resume", action=argparse.BooleanOptionalAction, default=True,
                   help="continue (or reuse) trainings found under --out (default on)")
    p.add_argument("--fast-compile", action=argparse.BooleanOptionalAction, default=None,
                   help="XLA fast-compile mode (default off; quick: on)")
    p.add_argument("--jax-cache", default=str(REPO / ".jax_cache"),
                   help="persistent XLA compilation cache ('' to disable)")
    p.add_argument("--merge", nargs="+", default=None, metavar="DIR",
                   help="write one table under --out from these runs' table<N>.json (no training; see merge())")
    return p


def resolve(a: argparse.Namespace, p: argparse.ArgumentParser) -> argparse.Namespace:
    sizes = QUICK if a.quick else FULL
    for f in dataclasses.fields(Sizes):
        if getattr(a, f.name, None) is None:
            setattr(a, f.name, getattr(sizes, f.name))
    a.table = sorted(set(a.table))
    from train.cli import check_common

    check_common(a, p)
    for name in ("iterations", "num_envs", "pregrasps", "envs_per_pregrasp", "seeds", "checkpoint_every",
                 "iterations_per_call", "ct_batch"):
        if getattr(a, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1")
    for name in ("ct_max_train", "max_test"):
        if getattr(a, name) is not None and getattr(a, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1")
    if a.max_kl is not None and not a.max_kl > 0:
        p.error("--max-kl must be > 0")
    if a.train_time_limit is not None and not a.train_time_limit > 0:
        p.error("--train-time-limit must be > 0 seconds")
    known = {c for t in LEARNED.values() for c in t}
    if a.columns is not None:
        # argparse takes a lone "-C" for an option: "noC" is its spelling inside a list of columns.
        a.columns = ["-C" + c[3:] if c.startswith("noC") else c for c in a.columns]
    if a.columns is not None and not set(a.columns) <= known:
        p.error(f"unknown --columns {sorted(set(a.columns) - known)}: expected some of {sorted(known)}")
    if a.out is None:
        a.out = str(REPO / "results" / "quick") if a.quick else str(REPO / "results")
    return a


# ------------------------------------------------------------------------------------------------- cells


def wilson(k: int, n: int) -> tuple[float, float]:
    from mjx_grasp import baselines

    return baselines.wilson_interval(k, n)


@dataclasses.dataclass
class Cell:
    """One table entry: ours (k of n over all seeds, mean over seeds), its interval, and the paper's number."""

    column: str
    k: int = 0
    n: int = 0
    per_seed: list[tuple[int, int]] = dataclasses.field(default_factory=list)
    paper: float | None = None
    note: str = ""
    detail: dict[str, Any] = dataclasses.field(default_factory=dict)
    skipped: bool = False           # left out: a learned column by --columns, CT by --skip-ct

    @property
    def available(self) -> bool:
        return self.n > 0

    @property
    def seeds(self) -> int:
        return len(self.per_seed)

    @property
    def pct(self) -> float:
        """Mean over seeds of each seed's success % (baselines: one 'seed')."""
        if not self.available:
            return float("nan")
        return 100.0 * float(np.mean([k / n for k, n in self.per_seed if n]))

    @property
    def ci(self) -> tuple[float, float]:
        """95 % Wilson interval (%) pooled over all seed x pre-grasp trials."""
        if not self.available:
            return float("nan"), float("nan")
        lo, hi = wilson(self.k, self.n)
        return 100.0 * lo, 100.0 * hi

    def text(self) -> str:
        if self.skipped:
            return "not run"
        if not self.available:
            return "n/a"
        lo, hi = self.ci
        seeds = f", {self.seeds} seeds" if self.seeds > 1 else ""
        return f"{self.pct:.1f} [{lo:.1f}, {hi:.1f}] (n={self.n}{seeds})"

    def as_dict(self) -> dict:
        lo, hi = self.ci
        return {"column": self.column, "pct": _num(self.pct), "ci95_low": _num(lo), "ci95_high": _num(hi),
                "k": self.k, "n": self.n, "seeds": self.seeds, "per_seed": [list(x) for x in self.per_seed],
                "paper_pct": self.paper, "note": self.note, "skipped": self.skipped, **self.detail}


def _num(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), 4)


def learned_cell(column: str, per_seed_success: Sequence[np.ndarray], ids: np.ndarray, paper: float | None,
                 **detail) -> Cell:
    """A learned column from per-seed boolean success arrays over the same pre-grasps ``ids``."""
    per_seed = [(int(np.sum(s)), int(len(s))) for s in per_seed_success]
    held = [[int(i) for i in np.asarray(ids)[np.asarray(s, bool)]] for s in per_seed_success]
    return Cell(column, k=sum(k for k, _ in per_seed), n=sum(n for _, n in per_seed), per_seed=per_seed,
                paper=paper, detail={"held_ids_per_seed": held, **detail})


def p_cell(pset, ids: np.ndarray, paper: float | None) -> Cell:
    """The P>0.5 column: share of pre-grasps ``ids`` whose stored physics score is > 0.5."""
    from mjx_grasp import baselines

    k, n, missing = baselines.p_above(pset, ids)
    note = ""
    if missing:
        note = (f"{missing} of {len(ids)} pre-grasps have no physics score (run python -m mjx_grasp.baselines "
                f"--compute-scores)")
    return Cell("P>0.5", k=k, n=n, per_seed=[(k, n)] if n else [], paper=paper, note=note,
                detail={"missing_scores": missing})


def compare(a: Cell, b: Cell) -> str:
    """Is a > b? 'holds (resolved)', 'reversed (resolved)', 'not resolved' (intervals overlap) or 'n/a'."""
    if not (a.available and b.available):
        return "n/a"
    (alo, ahi), (blo, bhi) = a.ci, b.ci
    if alo > bhi:
        return "holds (resolved)"
    if ahi < blo:
        return "reversed (resolved)"
    return "not resolved"


# --------------------------------------------------------------------------------------------- the runner


def _device() -> str:
    import jax

    d = jax.devices()[0]
    return f"{d.platform}:{getattr(d, 'device_kind', '')} x{len(jax.devices())}"


def _git_commit() -> str | None:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True,
                              timeout=5).stdout.strip() or None
    except Exception:
        return None


def _write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _variant_name(contacts: bool, noise: bool) -> str:
    return ("C" if contacts else "noC") + ("-N" if noise else "")


class Runner:
    """Trains, evaluates and caches everything the requested tables need (trainings shared across tables)."""

    def __init__(self, a: argparse.Namespace):
        from train import trpo

        self.a = a
        self.out = Path(a.out)
        self.config = trpo.PRESETS[a.trpo_preset]
        if a.max_kl is not None:
            self.config = dataclasses.replace(self.config, max_kl=a.max_kl)
        self.trainings: dict[tuple, dict] = {}      # key -> {"state", "record", "env"}
        self.ct: dict[str, dict] = {}               # object -> {"rollout", "info"}
        self.psets: dict[str, Any] = {}
        self.eval_envs: dict[tuple, tuple] = {}     # (object, contacts, noise) -> (env, test ids)

    # -- shared pieces --------------------------------------------------------------------------------------
    def pset(self, name: str):
        from mjx_grasp import pregrasps

        if name not in self.psets:
            self.psets[name] = pregrasps.load(name)
        return self.psets[name]

    def _train(self, key: tuple, env, num_runs: int, run_dir: Path, args_json: dict, label: str,
               obs_seen: np.ndarray | None = None, groups: dict[str, np.ndarray] | None = None) -> dict:
        """Train (or resume / reuse) ``num_runs`` runs on ``env``; cached under ``key``. obs_seen: see trpo.train.

        groups: column -> its run indices (a pair's -C and C runs), for the logged and recorded train success.
        """
        if key in self.trainings:
            return self.trainings[key]
        from train import checkpoint as ckpt
        from train import trpo

        a = self.a
        ckpt_dir = run_dir / "checkpoints"
        if not a.resume and ckpt.latest(ckpt_dir) is not None:
            raise SystemExit(f"error: {ckpt_dir} holds checkpoints; pass --resume (the default) to continue "
                             f"them, or another --out")
        run_dir.mkdir(parents=True, exist_ok=True)
        _write(run_dir / "args.json", json.dumps(args_json, indent=1))
        times: list[float] = []
        t_start = time.perf_counter()
        t_last = [t_start]

        runs_of = groups or {"all": np.arange(num_runs)}

        def log_fn(i: int, m: dict[str, np.ndarray]) -> None:
            now = time.perf_counter()
            times.append(now - t_last[0])
            t_last[0] = now
            # Every iteration on a time budget (few of them, each worth seeing), else ten lines a training.
            if (a.train_time_limit is not None or i == 0 or (i + 1) % max(1, a.iterations // 10) == 0
                    or i + 1 == a.iterations):
                succ = np.asarray(m.get("success", np.full(num_runs, np.nan)))
                s = ", ".join(f"{c} {float(np.mean(succ[r])):.3f}" for c, r in runs_of.items()) if groups else \
                    f"{float(np.mean(succ)):.3f}"
                print(f"    {label}: iteration {i + 1}/{a.iterations}, train success {s}, "
                      f"return {float(np.mean(m['episode_return'])):.2f}, {times[-1]:.1f} s", flush=True)

        state, history = trpo.train(env, self.config, num_runs=num_runs, seed=a.seed, iterations=a.iterations,
                                    log_fn=log_fn, checkpoint_dir=ckpt_dir, checkpoint_every=a.checkpoint_every,
                                    keep_checkpoints=2, resume=a.resume,
                                    iterations_per_call=a.iterations_per_call,
                                    time_limit_s=a.train_time_limit, obs_seen=obs_seen)
        wall = time.perf_counter() - t_start
        earlier = 0.0
        if times and len(times) < a.iterations and (run_dir / "summary.json").exists():  # resumed mid-way
            earlier = float(json.loads((run_dir / "summary.json").read_text()).get("wall_s_all_calls", 0.0))
        elif not times and (run_dir / "summary.json").exists():                         # reused as it was
            earlier = float(json.loads((run_dir / "summary.json").read_text()).get("wall_s_all_calls", 0.0)) - wall
        record = {
            "label": label, "run_dir": str(run_dir), "num_runs": num_runs, "num_envs": env.num_envs,
            "iterations": a.iterations, "iterations_done": int(state.iteration),
            "iterations_this_call": len(times), "wall_s": round(wall, 2),
            "wall_s_all_calls": round(earlier + wall, 2),
            "first_iteration_s": round(times[0], 2) if times else None,
            "mean_iteration_s_after_first": round(float(np.mean(times[1:])), 3) if len(times) > 1 else None,
            "device": _device(),
            "final_train_success": (float(np.mean(history["success"][-1]))
                                    if history and "success" in history else None),
            # Mean train success (stochastic policy, the iteration's own episodes) per iteration, per column.
            "train_success": ({c: [round(float(x), 4) for x in np.asarray(history["success"])[:, r].mean(axis=1)]
                               for c, r in runs_of.items()} if history and "success" in history else None),
        }
        _write(run_dir / "summary.json", json.dumps(record, indent=1))
        print(f"    {label}: {record['iterations_this_call']} iteration(s) in {wall:.1f} s "
              f"(first, with compile: {record['first_iteration_s']} s)", flush=True)
        self.trainings[key] = {"state": state, "record": record, "env": env}
        return self.trainings[key]

    def _args_json(self, obj: str, contacts: bool, noise: bool, num_envs: int, num_runs: int, **extra) -> dict:
        a = self.a
        return {"objects": [obj], "contacts": contacts, "noise": noise, "preset": a.preset, "num_envs": num_envs,
                "num_runs": num_runs, "seed": a.seed, "trpo_preset": a.trpo_preset, "max_kl": a.max_kl,
                "iterations": a.iterations, "checkpoint_every": a.checkpoint_every,
                "iterations_per_call": a.iterations_per_call, "written_by": "train.experiments", **extra}

    def _ct_key(self, name: str) -> dict:
        """What a CT result depends on: a cached one is reused only when all of it matches."""
        import jax
        import mujoco

        from mjx_grasp import baselines
        from mjx_grasp import env as env_lib
        from mjx_grasp import objects as objects_lib
        from mjx_grasp import pregrasps
        from mjx_grasp import scene as scene_lib

        a = self.a
        cfg = env_lib.make_config(a.preset, impl=getattr(a, "impl", "jax"))
        xml = scene_lib.scene_xml(objects_lib.load(name), cfg.scene)       # the object's and hand's geometry too
        return {"object": name, "preset": a.preset, "env_config": repr(cfg),
                "scene_xml_sha256": hashlib.sha256(xml.encode()).hexdigest(),
                "pregrasps_sha256": pregrasps.content_hash(self.pset(name)),
                "grid": [list(g) for g in baselines.ct_grid()], "ct_max_train": a.ct_max_train,
                "platform": jax.devices()[0].platform, "mujoco": mujoco.__version__}

    def _ct_cache_path(self, name: str) -> Path:
        return self.out / "ct" / f"{name}.json"

    def _save_ct(self, name: str) -> None:
        ct = self.ct[name]
        _write(self._ct_cache_path(name), json.dumps({"key": ct["key"], "info": ct["info"],
                                                      "outcomes": ct["outcomes"]}, indent=1))

    def ct_result(self, name: str) -> dict:
        """The CT action of ``name`` (grid search on the train split) and the rollout to run it elsewhere.

        Cached in ``<out>/ct/<object>.json`` (written atomically as soon as the grid is done, and again with
        each table's outcome): a later run in the same folder (a resumed time-limited one, or a process of
        ``gpu_session.sh table2all`` continued in another device session) reuses the action and the outcomes
        when `_ct_key` matches, and compiles no CT program; a stale file (other settings, pre-grasps, scene
        geometry, physics config or platform) is recomputed and replaced, with a message.
        """
        if name in self.ct:
            return self.ct[name]
        from mjx_grasp import baselines

        a = self.a
        key = self._ct_key(name)
        path = self._ct_cache_path(name)
        if path.exists():
            try:
                cached = json.loads(path.read_text())
            except json.JSONDecodeError as e:
                cached = None
                print(f"  CT {name}: unreadable cache {path} ({e}): recomputing", flush=True)
            if cached is not None and cached.get("key") == key:
                self.ct[name] = {"rollout": None, "info": cached["info"], "key": key,
                                 "outcomes": cached.get("outcomes", {})}
                info = cached["info"]
                print(f"  CT {name}: action {tuple(round(x, 2) for x in info['action'])} from {path} "
                      f"({info['train_k']}/{info['train_n']} train pre-grasps held)", flush=True)
                return self.ct[name]
            if cached is not None:
                diff = sorted(k for k in key if cached.get("key", {}).get(k) != key[k])
                print(f"  CT {name}: {path} was computed with other {', '.join(diff)}: recomputing", flush=True)
        pset = self.pset(name)
        n_train = len(pset.split("train")) if a.ct_max_train is None else min(a.ct_max_train,
                                                                               len(pset.split("train")))
        grid = baselines.ct_grid()
        t0 = time.perf_counter()
        rollout = self._ct_rollout(name, len(grid) * n_train)
        # split="train": the grid's own evaluation is on the (first K) train pre-grasps; the tables run the
        # chosen action on their own pre-grasps with the same rollout (one compiled program).
        res = baselines.constant_torque(name, pset, split="train", grid=grid, max_pregrasps=a.ct_max_train,
                                        rollout=rollout)
        info = {"action": list(res.action), "train_k": res.k, "train_n": res.n, "grid": res.grid,
                "grid_train_pregrasps": n_train, "seconds_grid": round(time.perf_counter() - t0, 2)}
        print(f"  CT {name}: action {tuple(round(x, 2) for x in res.action)} chosen on {n_train} train "
              f"pre-grasps ({res.k}/{res.n} held), {info['seconds_grid']} s", flush=True)
        self.ct[name] = {"rollout": rollout, "info": info, "key": key, "outcomes": {}}
        self._save_ct(name)
        return self.ct[name]

    def _ct_rollout(self, name: str, n: int):
        from mjx_grasp import baselines

        per_chunk = -(-n // -(-n // self.a.ct_batch))          # as few chunks as the cap allows, evenly filled
        mult = baselines.BATCH_MULTIPLE
        batch = max(mult, -(-per_chunk // mult) * mult)
        return baselines.ConstantTorqueRollout(name, self.pset(name), batch, self.a.preset,
                                               impl=getattr(self.a, "impl", "jax"))

    def ct_cell(self, name: str, ids: np.ndarray, paper: float | None) -> Cell:
        ct = self.ct_result(name)
        ids = np.asarray(ids)
        ids_key = ",".join(str(int(i)) for i in ids)
        if ids_key in ct["outcomes"]:
            ok = np.asarray(ct["outcomes"][ids_key], bool)
        else:
            if ct["rollout"] is None:         # action from the cache, outcome on these pre-grasps not yet run
                ct["rollout"] = self._ct_rollout(name, len(ids))
            out = ct["rollout"](ids, ct["info"]["action"])
            ok = np.asarray(out["success"], bool)
            ct["outcomes"][ids_key] = [bool(x) for x in ok]
            self._save_ct(name)
        return Cell("CT", k=int(ok.sum()), n=len(ids), per_seed=[(int(ok.sum()), len(ids))], paper=paper,
                    note=f"constant action {tuple(round(x, 2) for x in ct['info']['action'])} chosen on the train "
                         f"split", detail={"held_ids": [int(i) for i in ids[ok]],
                                            "ct": {k: v for k, v in ct["info"].items() if k != "grid"},
                                            "ct_grid": ct["info"]["grid"]})

    def p_cell(self, name: str, ids: np.ndarray, paper: float | None) -> Cell:
        return p_cell(self.pset(name), ids, paper)

    # -- Table I ----------------------------------------------------------------------------------------------
    def table1_ids(self, name: str) -> np.ndarray:
        from mjx_grasp import objects as objects_lib

        pool = self.pset(name).split(self.a.table1_split)
        if self.a.pregrasps > len(pool):
            raise SystemExit(f"error: --pregrasps {self.a.pregrasps} > {len(pool)} pre-grasps in the "
                             f"{self.a.table1_split} split of {name}")
        rng = np.random.default_rng([self.a.seed, objects_lib.OBJECTS.index(name), 1])
        return np.sort(rng.choice(pool, self.a.pregrasps, replace=False))

    def requested(self, tables: Sequence[int], contacts: bool, noise: bool) -> bool:
        """Whether a learned column of ``tables`` (among those run) trains the policy (contacts, noise)."""
        a = self.a
        return any(LEARNED[t][c] == (contacts, noise) and (a.columns is None or c in a.columns)
                   for t in tables if t in a.table for c in LEARNED[t])

    def paired(self, table: int, column: str) -> bool:
        """Whether ``column`` trains in one program with its contacts partner: both policies are asked for (Table
        I: by Table I; II and III: by either, since III's -N columns are II's policies) and not turned off."""
        if self.a.separate_columns:
            return False
        contacts, noise = LEARNED[table][column]
        tables = (1,) if table == 1 else (2, 3)
        return self.requested(tables, contacts, noise) and self.requested(tables, not contacts, noise)

    def table1_learned(self, name: str, column: str, contacts: bool, ids: np.ndarray) -> Cell:
        import jax

        from mjx_grasp import make_env
        from train import trpo

        a = self.a
        s, m, p = a.seeds, a.envs_per_pregrasp, len(ids)
        runs = p * s
        pair = self.paired(1, column)
        ids_key = tuple(int(i) for i in ids)
        # Run k = pregrasp (k // S), seed (k % S); run k owns envs k*M .. (k+1)*M - 1. Paired: the -C block of
        # P x S runs, then the C block.
        key = ("single-pair", name, ids_key) if pair else ("single", name, contacts, ids_key)
        if key not in self.trainings:
            blocks = 2 if pair else 1
            env_ids = np.tile(np.repeat(ids, s * m), blocks)
            env = make_env((name,), contacts=contacts or pair, pose_noise=False, preset=a.preset,
                           pregrasps=[self.pset(name)], pregrasp_ids=[env_ids], num_envs=blocks * runs * m,
                           impl=getattr(a, "impl", "jax"))
            variant = "pair" if pair else _variant_name(contacts, False)
            run_dir = (self.out / "runs" / "single"
                       / f"{name}-{variant}-{a.preset}-{a.table1_split}-P{p}xM{m}-S{s}-seed{a.seed}")
            seen, groups, run_columns = pair_layout(runs) if pair else (None, None, None)
            extra = {"paired": run_columns} if pair else {}
            args = self._args_json(name, contacts or pair, False, m, blocks * runs, table=1,
                                   run_pregrasp=[int(i) for i in np.tile(np.repeat(ids, s), blocks)],
                                   pregrasp_index="absolute", **extra)
            label = f"T1 {name} " + ("-C+C" if pair else column)
            self._train(key, env, blocks * runs, run_dir, args, label, obs_seen=seen, groups=groups)
        tr = self.trainings[key]
        t0 = time.perf_counter()
        if "eval" not in tr:   # one evaluation of the whole program: both columns of a pair
            out = trpo.evaluate(tr["env"], tr["state"], key=jax.random.PRNGKey(a.seed), deterministic=True)
            tr["eval"] = np.asarray(out["success"]) > 0.5            # [K, M]
        success = tr["eval"]
        if pair:
            success = success[runs:] if contacts else success[:runs]
        agreement = float(np.mean(success == success[:, :1]))
        first = success[:, 0].reshape(p, s)                          # [P, S]: each policy tested once
        cell = learned_cell(column, [first[:, j] for j in range(s)], ids, PAPER[1][name][column],
                            replica_agreement=agreement, seconds_eval=round(time.perf_counter() - t0, 2),
                            training=tr["record"])
        return cell

    # -- Tables II and III ------------------------------------------------------------------------------------
    def multi_learned(self, name: str, table: int, column: str, contacts: bool, train_noise: bool) -> Cell:
        from mjx_grasp import make_env

        a = self.a
        pair_key = ("multi-pair", name, train_noise)
        # The same decision in Table II and III (paired() looks at both), so III's -N columns reuse II's training.
        pair = self.paired(table, column)
        key = pair_key if pair else ("multi", name, contacts, train_noise)
        if key not in self.trainings:
            runs = 2 * a.seeds if pair else a.seeds
            env = make_env((name,), contacts=contacts or pair, pose_noise=train_noise, preset=a.preset,
                           pregrasps=[self.pset(name)], num_envs=a.num_envs * runs, impl=getattr(a, "impl", "jax"))
            variant = ("pair" + ("-N" if train_noise else "")) if pair else _variant_name(contacts, train_noise)
            run_dir = self.out / "runs" / "multi" / f"{name}-{variant}-{a.preset}-E{a.num_envs}-S{a.seeds}-seed{a.seed}"
            seen, groups, run_columns = pair_layout(a.seeds) if pair else (None, None, None)
            extra = {"paired": run_columns} if pair else {}
            args = self._args_json(name, contacts or pair, train_noise, a.num_envs, runs, table="2/3", **extra)
            neg, posc = (partner(table, column), column) if contacts else (column, partner(table, column))
            label = f"T{table} {name} " + (f"{neg}+{posc}" if pair else column)
            if pair:   # this table's column names (Table III: "-C N", "C N")
                groups = {neg: groups["-C"], posc: groups["C"]}
            self._train(key, env, runs, run_dir, args, label, obs_seen=seen, groups=groups)
        tr = self.trainings[key]
        test_noise = TEST_NOISE[table]
        t0 = time.perf_counter()
        ids = self.test_ids(name)
        per_seed = []
        for s in range(a.seeds):
            # The same evaluation key for every policy (common random numbers for the noisy Table III). A pair's
            # -C runs are tested on the contacts env: their normaliser zeroes the contact inputs.
            run = s + (a.seeds if pair and contacts else 0)
            per_seed.append(self.evaluate_split(tr["state"], run, name, ids, contacts or pair, test_noise,
                                                a.seed + s))
        return learned_cell(column, per_seed, ids, PAPER[table][name][column], test_noise=test_noise,
                            seconds_eval=round(time.perf_counter() - t0, 2), training=tr["record"])

    def test_ids(self, name: str) -> np.ndarray:
        ids = self.pset(name).split("test")
        return ids if self.a.max_test is None else ids[: self.a.max_test]

    def evaluate_split(self, state, run: int, name: str, ids: np.ndarray, contacts: bool, noise: bool,
                       seed: int) -> np.ndarray:
        """Success [len(ids)] of run ``run``'s deterministic policy, once from every pre-grasp ``ids``.

        The steps of `evaluation.evaluate_on_split` (whose env, `evaluation.split_env`, is used as it is for the
        whole test split): the ids padded by repetition to a multiple of 16 scenes, `trpo.evaluate` of
        ``select_run(state, run)`` with key ``PRNGKey(seed)``, the first len(ids) scenes counted. The env is
        built once per (object, contacts, noise) and reused for every policy and seed, so the evaluation
        compiles once (`evaluate_on_split` builds a new env, i.e. a new jitted program, on every call).
        """
        import jax

        from train import trpo

        env, env_ids = self._eval_env(name, contacts, noise)
        assert np.array_equal(env_ids, ids)
        out = trpo.evaluate(env, trpo.select_run(state, run), key=jax.random.PRNGKey(seed), deterministic=True)
        return np.asarray(out["success"])[0, : len(ids)] > 0.5

    def _eval_env(self, name: str, contacts: bool, noise: bool):
        from mjx_grasp import make_env
        from train import evaluation

        key = (name, contacts, noise)
        if key not in self.eval_envs:
            a = self.a
            if a.max_test is None:
                env, ids = evaluation.split_env((name,), "test", contacts, noise, a.preset,
                                                impl=getattr(a, "impl", "jax"))
                ids = ids[0]
            else:
                ids = self.test_ids(name)
                padded = np.resize(ids, -(-len(ids) // 16) * 16)
                env = make_env((name,), contacts=contacts, pose_noise=noise, preset=a.preset,
                               pregrasps=[self.pset(name)], pregrasp_ids=[padded], num_envs=len(padded),
                               impl=getattr(a, "impl", "jax"))
            self.eval_envs[key] = (env, np.asarray(ids))
        return self.eval_envs[key]

    # -- a whole table ------------------------------------------------------------------------------------------
    def table(self, table: int) -> dict:
        a = self.a
        t0 = time.perf_counter()
        print(f"\n{TITLES[table]}", flush=True)
        rows = {}
        for name in a.objects:
            paper = PAPER[table][name]
            ids = self.table1_ids(name) if table == 1 else self.test_ids(name)
            # Learned columns first: a time-limited run (--train-time-limit) tests what it trained before it
            # spends time on the CT grid (cached, see ct_result).
            cells = {}
            for column, (contacts, train_noise) in LEARNED[table].items():
                if a.columns is not None and column not in a.columns:
                    cells[column] = Cell(column, paper=paper[column], note="not run (--columns)", skipped=True)
                    continue
                if table == 1:
                    cells[column] = self.table1_learned(name, column, contacts, ids)
                else:
                    cells[column] = self.multi_learned(name, table, column, contacts, train_noise)
                print(f"  {name} {column}: {cells[column].text()}", flush=True)
            cells["P>0.5"] = self.p_cell(name, ids, paper["P>0.5"])
            cells["CT"] = (Cell("CT", paper=paper["CT"], note="not run (--skip-ct)", skipped=True) if a.skip_ct
                           else self.ct_cell(name, ids, paper["CT"]))
            cells = {c: cells[c] for c in columns(table)}
            rows[name] = {"pregrasp_ids": [int(i) for i in ids], "cells": cells}
        result = {"table": table, "title": TITLES[table], "rows": rows, "seconds": round(time.perf_counter() - t0, 1)}
        result["verdicts"] = verdicts(table, rows)
        write_table(self.out, table, result, self.settings())
        return result

    def settings(self) -> dict:
        a = self.a
        s = {k: v for k, v in vars(a).items() if k not in ("jax_cache",)}
        s["device"] = _device()
        s["git_commit"] = _git_commit()
        import jax

        s["jax"] = jax.__version__
        try:
            import mujoco

            s["mujoco"] = mujoco.__version__
        except Exception:
            pass
        from mjx_grasp import env as env_lib

        cfg = env_lib.make_config(a.preset)
        s["episode_steps"] = cfg.episode_steps
        s["drop_duration_s"] = cfg.drop_duration
        return s


# ------------------------------------------------------------------------------------------------ verdicts


def verdicts(table: int, rows: dict) -> dict:
    """Each of the paper's claims, checked pairwise per object with our intervals (module doc)."""
    claims: dict[str, list[tuple[str, str, str]]] = {"learned > CT": [], "contacts >= no contacts": []}
    if table == 3:
        claims["noise-trained >= noise-free-trained (tested under noise)"] = []
    for name in rows:
        for col in LEARNED[table]:
            claims["learned > CT"].append((name, col, "CT"))
        if table in (1, 2):
            claims["contacts >= no contacts"].append((name, "C", "-C"))
        else:
            claims["contacts >= no contacts"] += [(name, "C -N", "-C -N"), (name, "C N", "-C N")]
            claims["noise-trained >= noise-free-trained (tested under noise)"] += [
                (name, "-C N", "-C -N"), (name, "C N", "C -N")]
    out = {}
    for claim, pairs in claims.items():
        lines, counts = [], {"holds (resolved)": 0, "reversed (resolved)": 0, "not resolved": 0, "n/a": 0}
        for name, x, y in pairs:
            cx, cy = rows[name]["cells"][x], rows[name]["cells"][y]
            v = compare(cx, cy)
            counts[v] += 1
            order = ("vs" if v == "n/a" else ">" if cx.pct > cy.pct else "=" if cx.pct == cy.pct else "<")
            lines.append({"object": name, "a": x, "b": y, "verdict": v,
                          "text": f"{name}: {x} {cx.text()} {order} {y} {cy.text()}: {v}"})
        n = len(pairs)
        summary = (f"holds in {counts['holds (resolved)']}/{n}, reversed in {counts['reversed (resolved)']}/{n}, "
                   f"not resolved in {counts['not resolved']}/{n}"
                   + (f", n/a in {counts['n/a']}/{n}" if counts["n/a"] else ""))
        out[claim] = {"summary": summary, "counts": counts, "pairs": lines}
    return out


# ---------------------------------------------------------------------------------------------------- output


def markdown(result: dict, settings: dict) -> str:
    table = result["table"]
    cols = columns(table)
    head = ["object"] + [f"{c} {w}" for c in cols for w in ("ours", "paper")]
    lines = [f"# {result['title']}", "",
             _settings_line(table, settings), "",
             "Ours: success % [95 % Wilson interval] (n trials; seeds when > 1: mean over seeds, interval pooled "
             "over seed x pre-grasp trials). Paper: SPEC S1. Our objects and pre-grasps are generated, not the "
             "paper's: compare the shape of the result, not absolute numbers.", "",
             "| " + " | ".join(head) + " |", "| --- |" + " ---: |" * (len(head) - 1)]
    notes: dict[str, list[str]] = {}
    for name, row in result["rows"].items():
        cells = []
        for c in cols:
            cell = row["cells"][c]
            cells += [cell.text(), "" if cell.paper is None else f"{cell.paper:g}"]
            if cell.note:
                notes.setdefault(cell.note, []).append(f"{name} {c}")
        lines.append("| " + " | ".join([name] + cells) + " |")
    if notes:
        lines += [""] + [f"- {', '.join(where)}: {note}" for note, where in notes.items()]
    if any(not row["cells"]["P>0.5"].available for row in result["rows"].values()):
        lines += ["", "P>0.5 is n/a where the stored physics scores are NaN (not computed yet): "
                      "`python -m mjx_grasp.baselines --compute-scores --objects ...` writes them."]
    lines += ["", "## Verdict", ""]
    for claim, v in result["verdicts"].items():
        lines.append(f"- **{claim}**: {v['summary']}")
        for p in v["pairs"]:
            lines.append(f"  - {p['text']}")
    lines += ["", "A difference whose intervals overlap is 'not resolved'.", "",
              "## Trainings", "", "| training | runs | envs | iterations done / asked (this call) | wall s (all calls) | first iteration s "
              "(compile) | s / iteration after | train success, last iteration | device |",
              "| --- | ---: | ---: | ---: | ---: | ---: | ---: | --- | --- |"]
    seen = set()
    for row in result["rows"].values():
        for c in cols:
            tr = row["cells"][c].detail.get("training")
            if tr and tr["run_dir"] not in seen:
                seen.add(tr["run_dir"])
                lines.append(f"| {tr['label']} (`{Path(tr['run_dir']).name}`) | {tr['num_runs']} | {tr['num_envs']} | "
                             f"{tr.get('iterations_done', '?')} / {tr['iterations']} ({tr['iterations_this_call']}) | "
                             f"{tr['wall_s']} ({tr.get('wall_s_all_calls')}) | "
                             f"{tr['first_iteration_s']} | {_or_dash(tr['mean_iteration_s_after_first'])} | "
                             f"{_last_success(tr)} | {tr['device']} |")
    return "\n".join(lines) + "\n"


def _settings_line(table: int, s: dict) -> str:
    common = (f"Preset `{s['preset']}` ({s['episode_steps']} policy steps + 2 x {s['drop_duration_s']} s drop test), "
              f"{s['iterations']} TRPO iterations"
              + (f" or {s['train_time_limit']:.0f} s a training, whichever ends first" if s.get("train_time_limit")
                 else "") + f" (`{s['trpo_preset']}`"
              + (f", max_kl {s['max_kl']}" if s.get("max_kl") else "") + f"), {s['seeds']} seed(s) from "
              f"{s['seed']}, device {s['device']}"
              + (", quick (CPU-sized) run" if s.get("quick") else ""))
    if table == 1:
        size = (f"{s['pregrasps']} pre-grasps per object from the {s['table1_split']} split x "
                f"{s['envs_per_pregrasp']} envs per policy")
    else:
        which = "every test pre-grasp" if s.get("max_test") is None else f"the first {s['max_test']} test pre-grasps"
        size = f"{s['num_envs']} envs per policy, tested once on {which}" + (
            " with pose noise" if table == 3 else "")
    ct = ("CT action from the grid on " + ("all" if s.get("ct_max_train") is None else f"the first {s['ct_max_train']}")
          + " train pre-grasps")
    # False, not absent: tables written before the pairing existed trained every column alone.
    pair = ("; a -C column and its C partner, where both ran, trained as runs of one program (the -C runs' "
            "contact inputs zeroed)" if s.get("separate_columns") is False else "")
    return f"{common}; {size}; {ct}{pair}."


def csv_text(result: dict) -> str:
    buf = io.StringIO()
    fields = ["table", "object", "column", "pct", "ci95_low", "ci95_high", "k", "n", "seeds", "paper_pct", "note"]
    w = csv.DictWriter(buf, fieldnames=fields, extrasaction="ignore")
    w.writeheader()
    for name, row in result["rows"].items():
        for c in columns(result["table"]):
            d = row["cells"][c].as_dict()
            w.writerow({"table": result["table"], "object": name, **{k: ("" if v is None else v) for k, v in d.items()}})
    return buf.getvalue()


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    table, rows = result["table"], result["rows"]
    cols = columns(table)
    names = list(rows)
    width = 0.8 / len(cols)
    fig, ax = plt.subplots(figsize=(2.6 + 1.4 * len(names) * len(cols) / 4, 3.8))
    x = np.arange(len(names))
    for j, c in enumerate(cols):
        xs = x - 0.4 + width * (j + 0.5)
        vals = np.array([rows[n]["cells"][c].pct for n in names])
        lo = np.array([rows[n]["cells"][c].ci[0] for n in names])
        hi = np.array([rows[n]["cells"][c].ci[1] for n in names])
        ok = np.isfinite(vals)
        ax.bar(xs[ok], vals[ok], width, color=f"C{j}", label=c,
               yerr=np.vstack([vals[ok] - lo[ok], hi[ok] - vals[ok]]), capsize=2, error_kw={"linewidth": 0.8})
        for xi in xs[~ok]:
            ax.text(xi, 1, "n/a", ha="center", va="bottom", fontsize=6, rotation=90)
        paper = np.array([rows[n]["cells"][c].paper or np.nan for n in names], float)
        ax.scatter(xs, paper, marker="_", s=120, color="k", zorder=3, label="paper" if j == 0 else None)
    ax.set_xticks(x, names)
    ax.set_ylim(0, 100)
    ax.set_ylabel("success % (95 % Wilson interval)")
    ax.set_title(result["title"].split(":")[0] + " (bars: ours; black marks: paper)", fontsize=9)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _jsonable(x):
    if isinstance(x, Cell):
        return x.as_dict()
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    return str(x)


def write_table(out: Path, table: int, result: dict, settings: dict) -> dict[str, Path]:
    out.mkdir(parents=True, exist_ok=True)
    paths = {ext: out / f"table{table}.{ext}" for ext in ("md", "csv", "json", "png")}
    _write(paths["md"], markdown(result, settings))
    _write(paths["csv"], csv_text(result))
    _write(paths["json"], json.dumps({"settings": settings, **result}, indent=1, default=_jsonable) + "\n")
    try:
        plot(result, paths["png"])
    except ImportError as e:
        print(f"  no bar chart ({e})", flush=True)
    return paths


def print_summary(result: dict) -> None:
    table = result["table"]
    cols = columns(table)
    print(f"\n{result['title']}")
    print("  " + " | ".join(["object"] + list(cols)))
    for name, row in result["rows"].items():
        print("  " + " | ".join([name] + [f"{row['cells'][c].text()} (paper {row['cells'][c].paper:g})"
                                           for c in cols]))
    if any(not row["cells"]["P>0.5"].available for row in result["rows"].values()):
        print("  P>0.5: n/a - the stored physics scores are NaN (not computed yet; python -m mjx_grasp.baselines "
              "--compute-scores writes them)")
    print(f"Verdict, Table {table} (95 % Wilson intervals; overlapping intervals = not resolved):")
    for claim, v in result["verdicts"].items():
        print(f"  {claim}: {v['summary']}")
        for p in v["pairs"]:
            print(f"    {p['text']}")


# ----------------------------------------------------------------------------------------------------- merge

# Settings that must agree for cells of several runs to share one table (objects and columns may differ).
_MERGE_KEYS = ("preset", "iterations", "num_envs", "pregrasps", "envs_per_pregrasp", "table1_split", "seeds",
               "seed", "trpo_preset", "max_kl", "ct_max_train", "max_test", "train_time_limit", "episode_steps",
               "drop_duration_s")


def _cell_from_dict(d: dict) -> Cell:
    base = {"column", "pct", "ci95_low", "ci95_high", "k", "n", "seeds", "per_seed", "paper_pct", "note", "skipped"}
    return Cell(d["column"], k=int(d["k"]), n=int(d["n"]), per_seed=[tuple(x) for x in d["per_seed"]],
                paper=d.get("paper_pct"), note=d.get("note", ""), skipped=bool(d.get("skipped", False)),
                detail={k: v for k, v in d.items() if k not in base})


def _last_success(tr: dict) -> str:
    """A training's last train success rate (stochastic policy), per column of a pair: '-C 0.104, C 0.098'."""
    curves = tr.get("train_success")
    if not curves:
        return _or_dash(tr.get("final_train_success"))
    if list(curves) == ["all"]:
        return f"{curves['all'][-1]:.3f}"
    return ", ".join(f"{c} {v[-1]:.3f}" for c, v in curves.items())


def _or_dash(x) -> str:
    """A table cell: '-' where a figure does not exist (one iteration has no mean time after the first)."""
    return "-" if x is None else str(x)


def merge(table: int, sources: Sequence[str | os.PathLike], out: str | os.PathLike, rescore: bool = True) -> dict:
    """One table from several runs' ``table<N>.json`` (e.g. one process per object and column on a GPU).

    A learned cell is taken from the run that trained it (a run's "not run" cells are ignored, and so is a CT
    cell of ``--skip-ct``); the CT cells of an object that several runs computed must agree (CT is deterministic), and the runs must share the settings in
    ``_MERGE_KEYS``: otherwise ValueError. P>0.5 is recomputed from the physics scores stored in the pre-grasp
    files now (``pregrasps.load``; with ``rescore=False`` taken from the runs, which must agree): a score pass
    that ran beside the trainings fills it. Verdicts are recomputed; rows follow the paper's order.
    """
    from mjx_grasp import pregrasps
    from mjx_grasp.objects import OBJECTS

    loaded = []
    for src in sources:
        path = Path(src) / f"table{table}.json"
        if not path.exists():
            raise ValueError(f"{path}: not found (a run that did not finish writes no table)")
        loaded.append((path, json.loads(path.read_text())))
    ref_path, ref = loaded[0]
    rows: dict[str, dict] = {}
    for path, res in loaded:
        for key in _MERGE_KEYS:
            if res["settings"].get(key) != ref["settings"].get(key):
                raise ValueError(f"{path}: {key} = {res['settings'].get(key)!r}, but {ref_path} has "
                                 f"{ref['settings'].get(key)!r}: not one table")
        for name, row in res["rows"].items():
            cells = {c: _cell_from_dict(d) for c, d in row["cells"].items()}
            if name not in rows:
                rows[name] = {"pregrasp_ids": row["pregrasp_ids"], "cells": cells}
                continue
            have = rows[name]["cells"]
            if row["pregrasp_ids"] != rows[name]["pregrasp_ids"]:
                raise ValueError(f"{path}: {name} was tested on other pre-grasps than in an earlier run")
            for c, cell in cells.items():
                if cell.skipped:              # "not run" here (--columns, --skip-ct): another run has it
                    continue
                if have[c].skipped:
                    have[c] = cell
                elif c in LEARNED[table]:
                    raise ValueError(f"{path}: {name} {c} was trained by two runs")
                elif (c != "P>0.5" or not rescore) and (cell.k, cell.n) != (have[c].k, have[c].n):
                    raise ValueError(f"{path}: {name} {c} = {cell.k}/{cell.n}, another run has "
                                     f"{have[c].k}/{have[c].n}: the baselines differ")
    rows = {name: rows[name] for name in OBJECTS if name in rows}
    if rescore:
        for name, row in rows.items():
            row["cells"]["P>0.5"] = p_cell(pregrasps.load(name), np.asarray(row["pregrasp_ids"]),
                                           row["cells"]["P>0.5"].paper)
    settings = dict(ref["settings"])
    settings["objects"] = list(rows)
    settings["columns"] = [c for c in LEARNED[table]
                           if any(not r["cells"][c].skipped for r in rows.values())]   # trained in some run
    settings["merged_from"] = [str(p.parent) for p, _ in loaded]
    settings["device"] = " / ".join(sorted({r["settings"].get("device", "?") for _, r in loaded}))
    result = {"table": table, "title": TITLES[table], "rows": rows,
              "seconds": round(sum(float(r.get("seconds", 0.0)) for _, r in loaded), 1)}
    result["verdicts"] = verdicts(table, rows)
    write_table(Path(out), table, result, settings)
    return result


# ------------------------------------------------------------------------------------------------------ main


def main(argv: Sequence[str] | None = None) -> dict[int, dict]:
    p = parser()
    a = p.parse_args(argv)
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
    a = resolve(a, p)
    if a.fast_compile:
        jax.config.update("jax_disable_most_optimizations", True)
    t0 = time.perf_counter()
    print(f"tables {a.table} | objects {', '.join(a.objects)} | preset {a.preset} | {a.iterations} iterations | "
          f"{a.seeds} seed(s) | device {_device()} | out {a.out}", flush=True)
    runner = Runner(a)
    results = {}
    from train.checkpoint import CheckpointError

    try:
        for t in a.table:
            results[t] = runner.table(t)
    except CheckpointError as e:  # e.g. --out holds trainings of other settings
        print(f"error: {e}\n(pass another --out, or --no-resume after removing that folder)", file=sys.stderr)
        sys.exit(2)
    for t in a.table:
        print_summary(results[t])
    print(f"\nwrote {', '.join(f'table{t}.md/csv/json/png' for t in a.table)} under {a.out} "
          f"({time.perf_counter() - t0:.0f} s in all)", flush=True)
    return results


if __name__ == "__main__":
    main()
