"""How often the tables' paired verdicts call a difference that is not there (and find one that is): simulated
outcome tables with a known truth, scored by each rule of train.experiments.stats.

    python benchmarks/verdict_calibration.py                    # S = 3 seeds, P = 50 and 150 pre-grasps
    python benchmarks/verdict_calibration.py --seeds 5 --pregrasps 100 --tables 2000 --out runs/calib.json

A table is what an experiment stores: [S, P] outcomes of S trainings tested on the same P pre-grasps. Each
pre-grasp has a success probability q_p ~ Beta(0.6, 0.9) (many near 0 or 1, as real pre-grasps), each training
an offset u_s ~ N(0, spread) (its seed-to-seed spread, in probability), and outcome s, p is Bernoulli(q_p + u_s)
(clipped to [0, 1]). Two designs: two learned columns (independent trainings, S seeds each), and a learned column
against a deterministic baseline (one outcome a pre-grasp, the CT column). ``--effect`` adds a true difference
to the first column (power); at 0 every "resolved" is a false call, whose rate should be about 5 %.

Rules (a call is "resolved" either way):
- ``pooled McNemar``: the exact McNemar test on the S x P pairs pooled over seeds, p < 0.05;
- ``bootstrap + pooled McNemar``: the tables' rule before 2026-12-18 (the paired bootstrap interval excludes 0
  and the pooled McNemar p < 0.05), with ``--resamples`` bootstrap replicates;
- ``random-effects t``: the rule since (stats.paired_t: seeds and pre-grasps random, Satterthwaite df).
Prints a Markdown table naming the machine (the numbers do not depend on it); ``--out`` writes JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from train import provenance  # noqa: E402
from train.experiments import stats  # noqa: E402

RULES = ("pooled McNemar", "bootstrap + pooled McNemar", "random-effects t")


def _tables(rng: np.random.Generator, seeds: int, pregrasps: int, spread: float, effect: float,
            design: str) -> tuple[np.ndarray, np.ndarray]:
    q = rng.beta(0.6, 0.9, pregrasps)

    def learned(shift: float) -> np.ndarray:
        p = np.clip(q[None, :] + shift + rng.normal(0.0, spread, (seeds, 1)), 0.0, 1.0)
        return rng.random((seeds, pregrasps)) < p

    a = learned(effect)
    b = learned(0.0) if design == "learned vs learned" else (rng.random(pregrasps) < q)[None]
    return a, b


def calls(a: np.ndarray, b: np.ndarray, resamples: int) -> dict[str, bool]:
    """Which rules resolve a vs b."""
    m = stats.mcnemar(a, b)
    _, lo, hi = stats.bootstrap_difference(a, b, True, resamples=resamples)
    t = stats.paired_t(a, b, True)
    return {"pooled McNemar": m.p < stats.ALPHA,
            "bootstrap + pooled McNemar": m.p < stats.ALPHA and (lo > 0 or hi < 0),
            "random-effects t": t.p < stats.ALPHA}


def run(seeds: int, pregrasps: list[int], spreads: list[float], effect: float, tables: int, resamples: int,
        seed: int) -> list[dict]:
    rows = []
    for design in ("learned vs learned", "learned vs baseline"):
        for p in pregrasps:
            for spread in spreads:
                rng = np.random.default_rng([seed, p, round(1000 * spread), design == "learned vs baseline"])
                counts = dict.fromkeys(RULES, 0)
                for _ in range(tables):
                    for rule, hit in calls(*_tables(rng, seeds, p, spread, effect, design), resamples).items():
                        counts[rule] += hit
                rows.append({"design": design, "seeds": seeds, "pregrasps": p, "spread": spread, "effect": effect,
                             "tables": tables, **{rule: counts[rule] / tables for rule in RULES}})
                print(f"  {design}, P = {p}, spread {spread:g}: "
                      + ", ".join(f"{r} {rows[-1][r]:.3f}" for r in RULES), file=sys.stderr, flush=True)
    return rows


def table(rows: list[dict]) -> str:
    lines = [f"machine: {provenance.cpu_model()} (the rates do not depend on it)", "",
             "| design | seeds | pre-grasps | seed spread (points) | true difference (points) | tables | "
             + " | ".join(RULES) + " |",
             "| --- | ---: | ---: | ---: | ---: | ---: | " + " | ".join("---:" for _ in RULES) + " |"]
    for r in rows:
        lines.append(f"| {r['design']} | {r['seeds']} | {r['pregrasps']} | {100 * r['spread']:g} | "
                     f"{100 * r['effect']:g} | {r['tables']} | " + " | ".join(f"{100 * r[k]:.1f} %" for k in RULES)
                     + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=3, help="trainings a column")
    p.add_argument("--pregrasps", type=int, nargs="+", default=[50, 150])
    p.add_argument("--spreads", type=float, nargs="+", default=[0.0, 0.05, 0.10, 0.15],
                   help="seed-to-seed spread of a training's success rate (probability, standard deviation)")
    p.add_argument("--effect", type=float, default=0.0, help="true difference of the first column (probability)")
    p.add_argument("--tables", type=int, default=1000, help="simulated tables a row")
    p.add_argument("--resamples", type=int, default=1000, help="bootstrap replicates of the old rule")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="JSON of the rows")
    a = p.parse_args(argv)
    if a.seeds < 2:
        p.error("--seeds must be >= 2 (one seed has no seed spread to count)")
    if min(a.pregrasps) < 2 or a.tables < 1 or a.resamples < 1:
        p.error("--pregrasps must be >= 2, --tables and --resamples >= 1")
    if min(a.spreads) < 0 or not 0 <= abs(a.effect) < 1:
        p.error("--spreads must be >= 0 and --effect in (-1, 1)")
    rows = run(a.seeds, a.pregrasps, a.spreads, a.effect, a.tables, a.resamples, a.seed)
    print(table(rows))
    if a.out:
        from mjx_grasp import io

        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        io.write_json(a.out, {"args": vars(a), "provenance": provenance.provenance(), "rows": rows})
    return rows


if __name__ == "__main__":
    main()
