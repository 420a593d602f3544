"""The run as the unit of an interval (issue 28): coverage under a known seed-to-seed spread,
Holm's correction, Welch's and the paired t-test, TOST, and exact copies counted once."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats as scipy_stats

from ddrive.evaluate.stats import (
    CONTRADICTED,
    EQUIVALENT,
    INCONCLUSIVE,
    NOT_SHOWN_EQUIVALENT,
    SUPPORTED,
    decided,
    difference_of_units,
    equivalence,
    holm,
    paired_difference,
    seed_mean,
    seed_rate,
    unit_interval,
    unit_means,
    wilson_interval,
)

REPLICATES = 2000
"""Simulated experiments per case: a coverage of 95 % is then estimated within ±1 % (2 SE)."""


def _coverage_of_rates(n_seeds: int, gen: np.random.Generator) -> tuple[float, float]:
    """Experiments of ``n_seeds`` runs of 1,000 tests each, whose success probabilities spread
    from seed to seed as N(0.80, 0.05²): how often the seed-level interval (``rate_interval``, what
    ``seed_rate`` computes from the runs' tests) and the pooled Wilson interval contain the
    recipe's true rate, 0.80."""
    from ddrive.evaluate.stats import rate_interval

    truth, tests = 0.80, 1000
    successes = gen.binomial(tests, gen.normal(truth, 0.05, (REPLICATES, n_seeds)).clip(0, 1))  # each run's parked tests
    seed_level = pooled = 0
    for runs in successes:
        _, (lo, hi) = rate_interval(runs / tests, int(runs.sum()), n_seeds * tests)
        seed_level += lo <= truth <= hi
        wlo, whi = wilson_interval(int(runs.sum()), n_seeds * tests)
        pooled += wlo <= truth <= whi
    return seed_level / REPLICATES, pooled / REPLICATES


@pytest.mark.parametrize("n_seeds", [4, 8, 16])
def test_the_seed_level_rate_interval_covers_95_percent_where_pooled_wilson_does_not(n_seeds):
    seed_level, pooled = _coverage_of_rates(n_seeds, np.random.default_rng(28 + n_seeds))
    assert 0.93 <= seed_level <= 0.97, seed_level
    assert pooled < 0.70, pooled  # 4,000+ tests taken as independent: far too narrow


@pytest.mark.parametrize("n_seeds", [4, 8, 16])
def test_the_seed_level_mean_interval_covers_95_percent(n_seeds):
    """Runs of 200 tests of an exponential indicator whose scale spreads from seed to seed as
    N(1, 0.2²): the recipe's true mean is 1."""
    gen = np.random.default_rng(280 + n_seeds)
    hits = 0
    for _ in range(REPLICATES):
        values = [gen.exponential(scale, 200) for scale in gen.normal(1.0, 0.2, n_seeds)]
        _, (lo, hi) = seed_mean(values)
        hits += lo <= 1.0 <= hi
    assert 0.93 <= hits / REPLICATES <= 0.97, hits / REPLICATES


def test_a_unit_interval_is_students_t_over_the_units():
    values = [0.9, 0.7, 0.8, 1.0]  # mean 0.85, sd 0.1291, t(3, 0.975) = 3.1824
    mean, (lo, hi) = unit_interval(values)
    assert mean == pytest.approx(0.85)
    assert (lo, hi) == pytest.approx((0.85 - 3.182446 * 0.129099 / 2, 0.85 + 3.182446 * 0.129099 / 2), abs=1e-5)
    assert unit_interval(values, bounds=(0.0, 1.0))[1][1] == 1.0  # a rate's interval stays within [0, 1]
    assert np.isnan(unit_interval([0.5])[1][0])  # one unit says nothing of the spread between units


def test_seed_rate_is_rate_interval_over_the_runs_tests():
    from ddrive.evaluate.stats import rate_interval

    flags = [np.array([1, 1, 0, 1]), np.array([1, 0, 0, 0]), np.array([1, 1, 1, 1])]
    assert seed_rate(flags) == rate_interval([0.75, 0.25, 1.0], 8, 12)


def test_runs_that_share_a_seed_are_one_unit():
    assert unit_means([1.0, 3.0, 10.0, 2.0], units=[0, 0, 1, 1]).tolist() == [2.0, 6.0]
    rate, _ = seed_rate([np.array([1, 1, 0, 0]), np.array([1, 1, 1, 1]), np.array([0, 0, 0, 0])], seeds=[0, 0, 1])
    assert rate == pytest.approx((0.75 + 0.0) / 2)


def test_holms_adjusted_p_values_by_hand():
    # sorted 0.005, 0.01, 0.03, 0.04 → 4·0.005 = 0.02, 3·0.01 = 0.03, 2·0.03 = 0.06, max(0.06, 1·0.04) = 0.06
    assert holm([0.01, 0.04, 0.03, 0.005]) == pytest.approx([0.03, 0.06, 0.06, 0.02])
    adjusted = holm([0.2, float("nan"), 0.01])  # an untestable part is not in the family: m = 2
    assert adjusted[0] == pytest.approx(0.2) and np.isnan(adjusted[1]) and adjusted[2] == pytest.approx(0.02)
    assert holm([0.6, 0.7]).tolist() == [1.0, 1.0]


def test_welchs_and_the_paired_t_test_are_scipys():
    a, b = [0.12, 0.15, 0.11, 0.19, 0.14], [0.20, 0.18, 0.25, 0.22]
    welch = difference_of_units(a, b)
    assert welch.p_value == pytest.approx(scipy_stats.ttest_ind(a, b, equal_var=False).pvalue, rel=1e-9)
    ci = scipy_stats.ttest_ind(a, b, equal_var=False).confidence_interval(0.95)
    assert welch.interval == pytest.approx((ci.low, ci.high), rel=1e-9) and not welch.paired
    x = {0: 0.3, 1: 0.5, 2: 0.4, 3: 0.45, 9: 7.0}
    y = {0: 0.2, 1: 0.45, 2: 0.41, 3: 0.30, 8: 7.0}  # seeds 8 and 9 have no partner
    paired = paired_difference(x, y)
    reference = scipy_stats.ttest_rel([0.3, 0.5, 0.4, 0.45], [0.2, 0.45, 0.41, 0.30])
    assert paired.p_value == pytest.approx(reference.pvalue, rel=1e-9) and paired.units == (4, 4) and paired.paired
    assert paired.interval == pytest.approx(tuple(reference.confidence_interval(0.95)), rel=1e-9)


def test_a_verdict_follows_the_corrected_p_and_the_sign():
    lower = difference_of_units([1.0, 1.1, 0.9, 1.05], [2.0, 2.1, 1.9, 2.2])
    assert lower.p_value < 0.001
    assert decided(lower, lower.p_value, expect_negative=True) == SUPPORTED
    assert decided(lower, lower.p_value, expect_negative=False) == CONTRADICTED
    assert decided(lower, 0.06, expect_negative=True) == INCONCLUSIVE  # resolved alone, not within its family


def test_equivalence_needs_the_90_percent_interval_inside_the_margin():
    close = difference_of_units([1.00, 1.02, 0.98, 1.01, 0.99, 1.00], [1.01, 0.99, 1.00, 1.02, 0.98, 1.00], level=0.90)
    assert equivalence(close, margin=0.05) == EQUIVALENT
    assert equivalence(close, margin=0.005) == NOT_SHOWN_EQUIVALENT
    few = difference_of_units([1.0, 1.5], [1.2, 0.7], level=0.90)  # contains 0, and is wide: no claim of agreement
    assert few.interval[0] < 0 < few.interval[1] and equivalence(few, margin=0.25) == NOT_SHOWN_EQUIVALENT


def test_seeds_that_all_agree_keep_the_uncertainty_of_their_tests():
    from ddrive.evaluate.stats import rate_interval

    rate, (lo, hi) = rate_interval([1.0, 1.0, 1.0, 1.0], 40, 40)  # 4 seeds × 10 tests, all parked
    assert rate == 1.0 and hi == 1.0 and lo == pytest.approx(wilson_interval(40, 40)[0]) and lo < 0.92
    same = difference_of_units([0.5, 0.5, 0.5], [0.7, 0.7, 0.7])  # no spread: the exact permutation test, 2 of the C(6, 3) = 20 splits
    assert same.p_value == pytest.approx(2 / 20) and decided(same, holm([same.p_value])[0]) == INCONCLUSIVE
    apart = difference_of_units([1.0] * 6, [0.0] * 6)  # every seed parked against none: resolved, 2 / C(12, 6)
    assert apart.p_value == pytest.approx(2 / 924) and decided(apart, apart.p_value, expect_negative=False) == SUPPORTED
    shifted = paired_difference({s: s + 0.5 for s in range(6)}, {s: float(s) for s in range(6)})  # every seed 0.5 apart: the sign test
    assert shifted.p_value == pytest.approx(2 * 0.5**6) and shifted.paired
    assert equivalence(difference_of_units([0.0] * 4, [0.0] * 4, level=0.90), margin=0.1) == NOT_SHOWN_EQUIVALENT  # no spread shows nothing
