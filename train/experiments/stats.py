"""Statistics of the tables on per-pre-grasp outcomes: a cell's interval over seeds and pre-grasps, and the
paired comparison of two cells tested on the same pre-grasps (one seed: exact McNemar test and paired bootstrap
of the difference; several seeds: a t-test with seeds and pre-grasps as random effects, `paired_t`).
docs/training.md, "Experiments", says why these and how the verdicts use them.

An outcome table is a boolean array [S, P]: seed (policy) s tested once from pre-grasp p. `shared_seeds`
says how the seeds relate to the pre-grasps: True (Tables II/III) when seed s is one policy tested on every
pre-grasp (seeds and pre-grasps are crossed), False (Table I) when every pre-grasp has its own S policies
(seeds are nested in pre-grasps). Percent figures are 0-100.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy import stats as sps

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


@dataclasses.dataclass(frozen=True)
class TResult:
    """An estimate in points (a mean, or mean a - mean b) with its 95 % t interval, standard error ``se``
    (points), Satterthwaite degrees of freedom ``df`` and two-sided ``p`` against 0: seeds and pre-grasps both
    random (`paired_t`, `t_mean`, `t_gap`)."""

    diff: float
    lo: float
    hi: float
    se: float
    df: float
    p: float
    seeds: int


def _mean_and_variance(d: np.ndarray, shared_seeds: bool) -> tuple[float, float, float]:
    """(mean, variance of the mean, degrees of freedom) of the differences ``d`` [S, P].

    Crossed seeds (S >= 2): the two-way random-effects model d_sp = mu + seed_s + pregrasp_p + e_sp, whose mean
    has variance var_seed / S + var_pregrasp / P + var_e / (S P); the components come from the two-way ANOVA mean
    squares (a negative one is set to 0), the degrees of freedom from Satterthwaite's rule (the quasi-F of Clark
    1973 for subjects and items). Nested seeds, or one seed: the per-pre-grasp means are independent, P - 1 df."""
    s, p = d.shape
    if p < 2:
        raise ValueError(f"{p} pre-grasp: no variance to test with")
    mean = float(d.mean())
    if not shared_seeds or s == 1:
        m = d.mean(axis=0)
        return mean, float(m.var(ddof=1)) / p, float(p - 1)
    rows, cols = d.mean(axis=1), d.mean(axis=0)
    ms_s = p * float(np.sum((rows - mean) ** 2)) / (s - 1)
    ms_p = s * float(np.sum((cols - mean) ** 2)) / (p - 1)
    ms_e = float(np.sum((d - rows[:, None] - cols[None, :] + mean) ** 2)) / ((s - 1) * (p - 1))
    keep_s, keep_p = ms_s > ms_e, ms_p > ms_e
    terms = [(ms_s, s - 1)] * keep_s + [(ms_p, p - 1)] * keep_p + [(ms_e, (s - 1) * (p - 1))]
    coef = [1.0] * (keep_s + keep_p) + [1.0 - keep_s - keep_p]
    var = sum(c * ms for c, (ms, _) in zip(coef, terms)) / (s * p)
    denom = sum((c * ms / (s * p)) ** 2 / dof for c, (ms, dof) in zip(coef, terms))
    return mean, var, (var ** 2 / denom if denom > 0 else float(s - 1))


def _t_result(mean: float, var: float, df: float, seeds: int) -> TResult:
    if var <= 0:   # every pair differs by the same amount
        return TResult(100 * mean, 100 * mean, 100 * mean, 0.0, df, 1.0 if mean == 0 else 0.0, seeds)
    se = var ** 0.5
    half = float(sps.t.ppf(1 - ALPHA / 2, df)) * se
    p = float(2 * sps.t.sf(abs(mean) / se, df))
    return TResult(100 * mean, 100 * (mean - half), 100 * (mean + half), 100 * se, df, p, seeds)


def paired_t(a: np.ndarray, b: np.ndarray, shared_seeds: bool) -> TResult:
    """Is mean a > mean b for outcome tables ``a``, ``b`` [S, P] on the same pre-grasps (seed s of a with seed s
    of b, a one-seed table with every seed of the other)? A t-test on the paired differences whose variance
    counts the seed-to-seed spread of the training as well as the pre-grasp sample (`_mean_and_variance`), unlike
    McNemar's pooled pairs."""
    est = _difference_estimate(a, b, shared_seeds)
    return _t_result(*est, seeds=max(np.shape(a)[0], np.shape(b)[0]))


def _difference_estimate(a: np.ndarray, b: np.ndarray, shared_seeds: bool) -> tuple[float, float, float]:
    """`_mean_and_variance` of a - b for the paired tables ``a``, ``b`` (`paired_outcomes`)."""
    a, b = paired_outcomes(a, b)
    return _mean_and_variance(a.astype(np.float64) - b.astype(np.float64), shared_seeds)


def t_mean(x: np.ndarray, shared_seeds: bool) -> TResult:
    """Mean success of an outcome table ``x`` [S, P] with its 95 % t interval, seeds and pre-grasps random (as
    `paired_t` for a difference): the seed-to-seed spread counts, which a bootstrap over 3 seeds under-counts."""
    return _t_result(*_mean_and_variance(np.asarray(x, np.float64), shared_seeds), seeds=np.shape(x)[0])


def t_gap(gain_a: tuple[np.ndarray, np.ndarray], gain_b: tuple[np.ndarray, np.ndarray],
          shared_seeds: bool) -> TResult:
    """(gain of object A - gain of object B) with its t interval: each gain a `paired_t` difference on its own
    object's pre-grasps, the two independent (Welch-Satterthwaite degrees of freedom)."""
    (ma, va, da), (mb, vb, db) = (_difference_estimate(x, y, shared_seeds) for x, y in (gain_a, gain_b))
    var = va + vb
    denom = (va ** 2 / da if va > 0 else 0.0) + (vb ** 2 / db if vb > 0 else 0.0)
    df = var ** 2 / denom if denom > 0 else min(da, db)
    return _t_result(ma - mb, var, df, seeds=max(gain_a[0].shape[0], gain_b[0].shape[0]))


@dataclasses.dataclass(frozen=True)
class Comparison:
    """The paired comparison a verdict reads: mean a - mean b in points with its 95 % interval and the two-sided
    ``p`` of ``test``: one seed, the exact McNemar test with the paired bootstrap interval; several seeds, the
    random-effects t-test (`paired_t`, ``df`` its degrees of freedom). ``mcnemar`` holds the discordant counts
    (pooled over seeds when there are several: its p then ignores the seed-to-seed spread and is not used)."""

    diff: float
    lo: float
    hi: float
    p: float
    test: str
    df: float | None
    seeds: int
    mcnemar: McNemar


def compare_paired(a: np.ndarray, b: np.ndarray, shared_seeds: bool) -> Comparison:
    """Compare outcome tables ``a``, ``b`` [S, P] on the same pre-grasps (`Comparison`)."""
    m = mcnemar(a, b)
    seeds = max(np.shape(a)[0], np.shape(b)[0])
    if seeds == 1:
        diff, lo, hi = bootstrap_difference(a, b, shared_seeds)
        return Comparison(diff, lo, hi, m.p, "exact McNemar", None, 1, m)
    t = paired_t(a, b, shared_seeds)
    return Comparison(t.diff, t.lo, t.hi, t.p, "random-effects t", round(t.df, 2), seeds, m)
