"""Statistics of the tables on per-pre-grasp outcomes: a cell's interval over seeds and pre-grasps, and the
paired comparison of two cells tested on the same pre-grasps (exact McNemar test, paired bootstrap of the
difference). docs/training.md, "Experiments", says why these and how the verdicts use them.

An outcome table is a boolean array [S, P]: seed (policy) s tested once from pre-grasp p. `shared_seeds`
says how the seeds relate to the pre-grasps: True (Tables II/III) when seed s is one policy tested on every
pre-grasp (seeds and pre-grasps are crossed), False (Table I) when every pre-grasp has its own S policies
(seeds are nested in pre-grasps). Percent figures are 0-100.
"""

from __future__ import annotations

import dataclasses

import numpy as np

RESAMPLES = 4000      # bootstrap replicates: the 2.5 / 97.5 % quantiles move by < 0.3 points between seeds
BOOT_SEED = 0         # fixed: a table regenerated from the same outcomes has the same intervals
ALPHA = 0.05


def _rng(tag: int) -> np.random.Generator:
    return np.random.default_rng([BOOT_SEED, tag])


def _resample_means(x: np.ndarray, idx_p: np.ndarray, shared_seeds: bool, rng: np.random.Generator) -> np.ndarray:
    """Mean success of ``x`` [S, P] under each of B pre-grasp resamples ``idx_p`` [B, P] (and, crossed, a seed
    resample of its own): [B]."""
    s = x.shape[0]
    if shared_seeds and s > 1:
        idx_s = rng.integers(0, s, (len(idx_p), s))
        return x[idx_s[:, :, None], idx_p[:, None, :]].mean(axis=(1, 2))
    return x[:, idx_p].mean(axis=(0, 2))


def bootstrap_mean(x: np.ndarray, shared_seeds: bool, resamples: int = RESAMPLES) -> tuple[float, float]:
    """95 % percentile interval (%) of the mean of ``x`` [S, P]: pre-grasps resampled, and seeds too when they
    are crossed with the pre-grasps (the pigeonhole bootstrap); nested seeds travel with their pre-grasp."""
    x = np.asarray(x, np.float64)
    rng = _rng(1)
    idx_p = rng.integers(0, x.shape[1], (resamples, x.shape[1]))
    means = _resample_means(x, idx_p, shared_seeds, rng)
    lo, hi = np.quantile(means, [ALPHA / 2, 1 - ALPHA / 2])
    return 100.0 * float(lo), 100.0 * float(hi)


def bootstrap_difference(a: np.ndarray, b: np.ndarray, shared_seeds: bool,
                         resamples: int = RESAMPLES) -> tuple[float, float, float]:
    """(mean a - mean b, 95 % interval) in points for two outcome tables on the same P pre-grasps: every
    replicate resamples the pre-grasps once for both (the pairing), each table's seeds on their own."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"not paired: {a.shape[1]} and {b.shape[1]} pre-grasps")
    rng = _rng(2)
    idx_p = rng.integers(0, a.shape[1], (resamples, a.shape[1]))
    d = _resample_means(a, idx_p, shared_seeds, rng) - _resample_means(b, idx_p, shared_seeds, rng)
    lo, hi = np.quantile(d, [ALPHA / 2, 1 - ALPHA / 2])
    return 100.0 * float(a.mean() - b.mean()), 100.0 * float(lo), 100.0 * float(hi)


def bootstrap_gap(gain_a: tuple[np.ndarray, np.ndarray], gain_b: tuple[np.ndarray, np.ndarray],
                  shared_seeds: bool, resamples: int = RESAMPLES) -> tuple[float, float, float]:
    """(gain of object A - gain of object B, 95 % interval) in points, a gain being mean x - mean y of a pair
    (x, y) of outcome tables on one object's pre-grasps. The two objects' pre-grasps are resampled
    independently (they are different pre-grasps), each gain's pair jointly."""
    rng = _rng(3)

    def gains(x: np.ndarray, y: np.ndarray) -> tuple[float, np.ndarray]:
        x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
        idx_p = rng.integers(0, x.shape[1], (resamples, x.shape[1]))
        return float(x.mean() - y.mean()), (_resample_means(x, idx_p, shared_seeds, rng)
                                             - _resample_means(y, idx_p, shared_seeds, rng))

    (ga, da), (gb, db) = gains(*gain_a), gains(*gain_b)
    lo, hi = np.quantile(da - db, [ALPHA / 2, 1 - ALPHA / 2])
    return 100.0 * (ga - gb), 100.0 * float(lo), 100.0 * float(hi)


@dataclasses.dataclass(frozen=True)
class McNemar:
    """Exact McNemar test of paired binary outcomes: ``a_only`` pairs where only a succeeded, ``b_only`` where
    only b did, of ``pairs``; ``p`` two-sided (binomial test of a_only of a_only + b_only at 1/2)."""

    a_only: int
    b_only: int
    pairs: int
    p: float


def paired_outcomes(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The pairs of a McNemar test pooled over seeds: seed s of ``a`` [Sa, P] with seed s of ``b`` [Sb, P] on
    each pre-grasp, or a one-seed table (a deterministic baseline) with every seed of the other: ([S, P]) x 2."""
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"not paired: {a.shape[1]} and {b.shape[1]} pre-grasps")
    if a.shape[0] != b.shape[0] and 1 not in (a.shape[0], b.shape[0]):
        raise ValueError(f"{a.shape[0]} and {b.shape[0]} seeds: no pairing of seeds")
    s = max(a.shape[0], b.shape[0])
    return np.broadcast_to(a, (s, a.shape[1])), np.broadcast_to(b, (s, b.shape[1]))


def mcnemar(a: np.ndarray, b: np.ndarray) -> McNemar:
    """Exact McNemar test on the outcome tables ``a``, ``b`` pooled over seeds (`paired_outcomes`)."""
    from scipy.stats import binomtest

    a, b = paired_outcomes(a, b)
    a_only, b_only = int(np.sum(a & ~b)), int(np.sum(~a & b))
    p = 1.0 if a_only + b_only == 0 else float(binomtest(a_only, a_only + b_only, 0.5).pvalue)
    return McNemar(a_only, b_only, int(a.size), p)
