"""train.experiments.stats on hand-made and simulated outcome tables: the exact McNemar test, the random-effects
t-test over seeds and pre-grasps, the bootstrap intervals, and how often a verdict over seeds is resolved by
chance (docs/training.md, "Seeds and intervals", "Verdicts")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from train import experiments as ex


def test_mcnemar_exact_p_value_of_a_hand_made_outcome_table():
    """20 pre-grasps: 5 held by both, 5 by neither, 8 by a only, 2 by b only. Exact two-sided p: 2 P(X >= 8),
    X ~ Bin(10, 1/2) = 2 (45 + 10 + 1) / 1024 = 0.109375. Pooled over two seeds whose discordant pairs are 7 vs 0
    and 3 vs 0: 2 / 2^10."""
    a = np.array([1] * 5 + [0] * 5 + [1] * 8 + [0] * 2, bool)
    b = np.array([1] * 5 + [0] * 5 + [0] * 8 + [1] * 2, bool)
    t = ex.mcnemar(a[None], b[None])
    assert (t.a_only, t.b_only, t.pairs) == (8, 2, 20)
    assert t.p == pytest.approx(112 / 1024, abs=1e-12)
    assert ex.mcnemar(b[None], a[None]).p == pytest.approx(112 / 1024, abs=1e-12)
    a2 = np.array([[1] * 7 + [0] * 3, [1] * 3 + [0] * 7], bool)
    b2 = np.zeros((2, 10), bool)
    assert ex.mcnemar(a2, b2).p == pytest.approx(2 / 1024, abs=1e-12)
    assert ex.mcnemar(a2, b2[:1]).pairs == 20                       # a one-seed baseline pairs with every seed
    assert ex.mcnemar(a2, a2).p == 1.0
    with pytest.raises(ValueError, match="pre-grasps"):
        ex.mcnemar(a2, b2[:, :5])


def test_paired_t_of_hand_made_crossed_tables():
    """Two seeds x 4 pre-grasps, d = a - b. (1) d = [[1,1,1,1],[1,0,0,0]]: mean 5/8, two-way ANOVA mean squares
    seeds 1.125, pre-grasps 0.125, residual 0.125, so only the seed component is kept: var = 1.125 / 8,
    se 0.375, 1 df, t = 5/3, p = 2 (1/2 - atan(5/3) / pi). (2) d = [[1,0,0,1],[1,0,0,0]]: seeds 0.125 (not above
    the residual's 0.125), pre-grasps 0.4583: var = 0.4583 / 8 on 3 df."""
    a = np.array([[1, 1, 1, 1], [1, 0, 0, 0]], bool)
    t = ex.paired_t(a, np.zeros((2, 4), bool), shared_seeds=True)
    assert t.diff == pytest.approx(62.5) and t.se == pytest.approx(37.5) and t.df == pytest.approx(1.0)
    assert t.p == pytest.approx(2 * (0.5 - math.atan(5 / 3) / math.pi), rel=1e-9)
    assert t.hi - t.diff == pytest.approx(37.5 * 12.7062047, rel=1e-6)        # t(0.975, 1 df)
    a = np.array([[1, 1, 0, 1], [1, 1, 0, 0]], bool)
    b = np.array([[0, 1, 0, 0], [0, 1, 0, 0]], bool)
    t = ex.paired_t(a, b, shared_seeds=True)
    assert t.diff == pytest.approx(37.5) and t.df == pytest.approx(3.0)
    assert t.se == pytest.approx(100 * (0.4583333333 / 8) ** 0.5, rel=1e-6)


def test_paired_t_reduces_to_the_paired_t_test_and_copied_seeds_add_no_evidence():
    from scipy.stats import ttest_rel

    a, b = np.arange(40) < 20, np.roll(np.arange(40) < 12, 14)   # 20 vs 12 held, shifted
    one = ex.paired_t(a[None], b[None], shared_seeds=True)
    assert one.p == pytest.approx(ttest_rel(a.astype(float), b.astype(float)).pvalue, rel=1e-9) and one.df == 39
    three = ex.paired_t(np.repeat(a[None], 3, 0), b[None], shared_seeds=True)   # 3 identical seeds, one baseline
    assert (three.diff, three.lo, three.hi, three.p, three.df) == pytest.approx((one.diff, one.lo, one.hi, one.p, 39))
    assert ex.mcnemar(np.repeat(a[None], 3, 0), b[None]).p < one.p / 10      # pooling counts each pair 3 times
    nested = np.random.default_rng(0).random((3, 40)) < 0.5                 # Table I: the per-pre-grasp means
    t = ex.paired_t(nested, np.zeros((3, 40), bool), shared_seeds=False)
    assert t.p == pytest.approx(ttest_rel(nested.mean(0), np.zeros(40)).pvalue, rel=1e-9) and t.df == 39


def test_verdicts_over_seeds_count_the_seed_spread():
    """No true difference, 3 seeds a column whose success rates spread by 15 points: McNemar on the pairs pooled
    over seeds calls 'significant' in 42 % of 200 such tables, the verdict (random-effects t) in 6.5 %."""
    rng = np.random.default_rng(0)
    pooled = resolved = 0
    for _ in range(200):
        q = rng.beta(0.6, 0.9, 60)
        tables = [rng.random((3, 60)) < np.clip(q + rng.normal(0, 0.15, (3, 1)), 0, 1) for _ in range(2)]
        a, b = (ex.Cell("C", k=int(t.sum()), n=t.size, per_seed=[(int(r.sum()), 60) for r in t], outcomes=t)
                for t in tables)
        c = ex.compare(a, b)
        assert c["test"] == "random-effects t" and c["seeds"] == 3
        pooled += c["mcnemar"]["p"] < 0.05
        resolved += c["verdict"] != "not resolved"
    assert pooled > 60 and resolved < 24


def test_bootstrap_intervals_of_crossed_and_nested_seeds():
    """Two seeds, one holding every pre-grasp and one none: crossed seeds (one policy over all pre-grasps) put
    the seed-to-seed spread into the interval; nested ones (Table I's own policies a pre-grasp) travel with their
    pre-grasp, whose mean is always 1/2. Fixed resampling keys: the same interval every time."""
    x = np.array([[True] * 40, [False] * 40])
    lo, hi = ex.bootstrap_mean(x, shared_seeds=True)
    assert lo == 0.0 and hi == 100.0
    assert ex.bootstrap_mean(x, shared_seeds=False) == (50.0, 50.0)
    y = np.random.default_rng(1).random((3, 150)) < 0.3
    assert ex.bootstrap_mean(y, True) == ex.bootstrap_mean(y, True)
    lo, hi = ex.bootstrap_mean(y, True)
    assert lo < 100 * y.mean() < hi
    d, lo, hi = ex.bootstrap_difference(y, y, True)
    assert d == 0.0 and lo <= 0.0 <= hi
    d, lo, hi = ex.bootstrap_difference(np.ones((1, 50), bool), (np.arange(50) < 10)[None], True)
    assert d == pytest.approx(80.0) and 60 < lo <= hi < 95
