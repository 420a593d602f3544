"""95 % intervals for what ddrive publishes: rates, means, and differences between groups
(docs/evaluation.md#intervals).

- Of one run, an interval is about its tests: a rate has Wilson's score interval
  (``scipy.stats.binomtest``), which covers 95 % even at 0/10 or 10/10; a mean has a percentile
  bootstrap over the tests.
- Of several runs, the run (or the seed, where runs share one) is the unit: the mean of the
  units' own values with Student's t-interval over them (``unit_interval``, ``seed_rate``,
  ``seed_mean``); a rate's interval also contains the pooled tests' Wilson interval, so seeds
  that all scored 10/10 do not make a point of it. Wilson's interval over pooled tests is
  otherwise only the test noise within runs.
- A difference of two groups is Welch's t over independent units, or a paired t over the seeds
  both share (``difference_of_units``, ``paired_difference``); claims are decided by Holm's
  correction over a report's family (``holm``, ``decided``), agreement by TOST (``equivalence``).
- ``bootstrap_means`` and ``mean_with_interval``, the two-level bootstrap (runs, then tests), for
  one run's tests; over several runs it covers 81–85 % with 4 seeds, so seeds use the t-interval.

Every draw comes from an explicit generator seeded by ``BOOTSTRAP_SEED``: the same data give
the same intervals.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

LEVEL = 0.95
RESAMPLES = 2000
BOOTSTRAP_SEED = 20261215

BLOCK = 256
"""Inner resamples drawn at once (memory: BLOCK × tests of a run)."""

SUPPORTED, CONTRADICTED, INCONCLUSIVE = "supported", "contradicted", "inconclusive"


def wilson_interval(successes: int, trials: int, level: float = LEVEL) -> tuple[float, float]:
    """Wilson's score interval of a binomial proportion; (0, 1) when there are no trials."""
    if trials == 0:
        return (0.0, 1.0)
    from scipy.stats import binomtest

    ci = binomtest(int(successes), int(trials)).proportion_ci(confidence_level=level, method="wilson")
    return (float(ci.low), float(ci.high))


def rate_with_interval(flags: np.ndarray) -> tuple[float, tuple[float, float]]:
    """The fraction of True in ``flags`` and its Wilson interval."""
    flags = np.asarray(flags, dtype=bool)
    n = int(flags.size)
    return (float(flags.mean()) if n else float("nan")), wilson_interval(int(flags.sum()), n)


def bootstrap_means(groups: Sequence[np.ndarray], resamples: int = RESAMPLES, rng: np.random.Generator | None = None) -> np.ndarray:
    """``resamples`` bootstrap replicates of the pooled mean of ``groups`` (one array of test values
    per run): the runs are drawn with replacement, then the tests within each drawn run."""
    rng = rng if rng is not None else np.random.default_rng(BOOTSTRAP_SEED)
    groups = [np.asarray(g, dtype=float) for g in groups if len(g)]
    if not groups:
        return np.full(resamples, np.nan)
    picks = rng.integers(0, len(groups), size=(resamples, len(groups)))
    totals = np.zeros(resamples)
    counts = np.zeros(resamples)
    for r, values in enumerate(groups):
        times = (picks == r).sum(axis=1)  # how often run r is drawn in each replicate
        draws = int(times.sum())
        if draws == 0:
            continue
        inner = np.concatenate([  # one fresh resample of its tests per draw, a block at a time
            values[rng.integers(0, len(values), size=(min(BLOCK, draws - start), len(values)))].sum(axis=1) for start in range(0, draws, BLOCK)
        ])
        owner = np.repeat(np.arange(resamples), times)
        np.add.at(totals, owner, inner)
        np.add.at(counts, owner, len(values))
    return totals / counts


def percentile_interval(replicates: np.ndarray, level: float = LEVEL) -> tuple[float, float]:
    tail = (1 - level) / 2 * 100
    lo, hi = np.percentile(replicates, [tail, 100 - tail])
    return (float(lo), float(hi))


def mean_with_interval(groups: Sequence[np.ndarray], rng: np.random.Generator | None = None) -> tuple[float, tuple[float, float]]:
    """The pooled mean of every test of every run, and its two-level bootstrap interval."""
    pooled = np.concatenate([np.asarray(g, dtype=float) for g in groups]) if groups else np.zeros(0)
    if pooled.size == 0:
        return float("nan"), (float("nan"), float("nan"))
    return float(pooled.mean()), percentile_interval(bootstrap_means(groups, rng=rng))


def combine(verdicts: Sequence[str]) -> str:
    """A claim made of several parts: contradicted if any part is, supported if all are."""
    if any(v == CONTRADICTED for v in verdicts):
        return CONTRADICTED
    if verdicts and all(v == SUPPORTED for v in verdicts):
        return SUPPORTED
    return INCONCLUSIVE


# --- the run (or the seed) as the unit ------------------------------------------------------
#
# Runs of one recipe differ by their seed far more than their tests differ by start state, so
# an interval about the recipe must treat a run, not a test, as one draw: the mean of the runs'
# own means (rates) with a t-interval over them, n − 1 degrees of freedom. Where runs share a
# seed (the same random streams: a seed's U and Ω runs, or its δ cells), they are one unit, and
# two groups that share seeds are compared seed by seed. ``tests/test_stats.py`` simulates runs
# with a known seed-to-seed spread: this interval covers 95 % with 4, 8 and 16 seeds, where the
# pooled Wilson interval and the two-level bootstrap do not.


def t_quantile(level: float, df: float) -> float:
    """The two-sided ``level`` quantile of Student's t with ``df`` degrees of freedom."""
    from scipy.stats import t

    return float(t.ppf(0.5 + level / 2, df))


def unit_means(values: Sequence[float], units: Sequence[object] | None = None) -> np.ndarray:
    """One value per unit: the mean of the values that share a unit (a seed), in order of first
    appearance; the values themselves without ``units``."""
    array = np.asarray(values, dtype=float)
    if units is None:
        return array
    order: dict[object, list[float]] = {}
    for unit, value in zip(units, array, strict=True):
        order.setdefault(unit, []).append(float(value))
    return np.array([np.mean(v) for v in order.values()])


def unit_interval(values: Sequence[float] | np.ndarray, level: float = LEVEL, bounds: tuple[float, float] | None = None) -> tuple[float, tuple[float, float]]:
    """The mean of one value per unit (each run's rate or mean) and its t-interval over the units;
    the interval is (nan, nan) with fewer than 2 units, and clipped to ``bounds`` (a rate's [0, 1])."""
    array = np.asarray(values, dtype=float)
    if array.size == 0:
        return float("nan"), (float("nan"), float("nan"))
    mean = float(array.mean())
    if array.size < 2:
        return mean, (float("nan"), float("nan"))
    half = t_quantile(level, array.size - 1) * float(array.std(ddof=1)) / np.sqrt(array.size)
    lo, hi = mean - half, mean + half
    if bounds is not None:
        lo, hi = max(lo, bounds[0]), min(hi, bounds[1])
    return mean, (float(lo), float(hi))


def rate_interval(unit_rates: Sequence[float] | np.ndarray, successes: int, trials: int, level: float = LEVEL) -> tuple[float, tuple[float, float]]:
    """A rate over units (each seed's rate): their mean, and the t-interval over them widened to
    contain Wilson's interval of the pooled ``successes`` of ``trials`` tests, so that units that
    all agree (every seed 10/10) still carry the uncertainty of their tests."""
    mean, (lo, hi) = unit_interval(unit_rates, level, bounds=(0.0, 1.0))
    if not (np.isfinite(lo) and np.isfinite(hi)) or trials == 0:
        return mean, (lo, hi)
    wlo, whi = wilson_interval(successes, trials, level)
    return mean, (min(lo, wlo), max(hi, whi))


def seed_rate(flags_per_run: Sequence[np.ndarray], seeds: Sequence[object] | None = None, level: float = LEVEL) -> tuple[float, tuple[float, float]]:
    """A rate over runs: the mean of each seed's rate (its runs' tests pooled by run first) and the
    t-interval over seeds (``rate_interval``), within [0, 1]."""
    rates = [float(np.mean(f)) for f in flags_per_run if len(f)]
    kept = None if seeds is None else [s for s, f in zip(seeds, flags_per_run, strict=True) if len(f)]
    successes, trials = int(sum(np.sum(f) for f in flags_per_run)), int(sum(len(f) for f in flags_per_run))
    return rate_interval(unit_means(rates, kept), successes, trials, level)


NON_NEGATIVE = (0.0, math.inf)
"""The bounds of a mean of the indicators (sums of squares): its interval never goes below 0."""


def seed_mean(
    values_per_run: Sequence[np.ndarray], seeds: Sequence[object] | None = None, level: float = LEVEL, bounds: tuple[float, float] | None = NON_NEGATIVE
) -> tuple[float, tuple[float, float]]:
    """A mean over runs: the mean of each seed's mean and the t-interval over seeds (within
    ``bounds``: an indicator's mean is never negative)."""
    means = [float(np.mean(v)) for v in values_per_run if len(v)]
    kept = None if seeds is None else [s for s, v in zip(seeds, values_per_run, strict=True) if len(v)]
    return unit_interval(unit_means(means, kept), level, bounds)


_ROUNDING = 64 * float(np.finfo(float).eps)
"""A standard error this small against the values is rounding, not spread (0.7 three times has a variance of 1e-33)."""


@dataclass(frozen=True)
class Difference:
    """mean(a) − mean(b) over units, its interval and the two-sided p-value of "no difference"."""

    difference: float
    interval: tuple[float, float]
    p_value: float
    units: tuple[int, int]
    """How many units (seeds) each side had; equal when ``paired``."""
    paired: bool


def difference_of_units(first: Sequence[float] | np.ndarray, second: Sequence[float] | np.ndarray, level: float = LEVEL) -> Difference:
    """Two groups of independent units (runs of unrelated seeds): Welch's t-interval and test."""
    from scipy.stats import t

    a, b = np.asarray(first, dtype=float), np.asarray(second, dtype=float)
    diff = float(a.mean() - b.mean()) if a.size and b.size else float("nan")
    if a.size < 2 or b.size < 2:
        return Difference(diff, (float("nan"), float("nan")), float("nan"), (int(a.size), int(b.size)), False)
    va, vb = a.var(ddof=1) / a.size, b.var(ddof=1) / b.size
    se = float(np.sqrt(va + vb))
    if se <= _ROUNDING * max(float(np.abs(a).max()), float(np.abs(b).max())):  # no spread: the exact permutation test
        p = 1.0 if diff == 0 else min(1.0, 2.0 / math.comb(int(a.size + b.size), int(a.size)))  # the observed split is the most extreme one
        return Difference(diff, (diff, diff), p, (int(a.size), int(b.size)), False)
    df = float((va + vb) ** 2 / (va**2 / (a.size - 1) + vb**2 / (b.size - 1)))
    half = t_quantile(level, df) * se
    return Difference(diff, (diff - half, diff + half), float(2 * t.sf(abs(diff) / se, df)), (int(a.size), int(b.size)), False)


def paired_difference(a: Mapping[Any, float], b: Mapping[Any, float], level: float = LEVEL) -> Difference:
    """Two groups that share seeds (common random numbers): the t-interval and test of the seed-by-seed
    differences, over the seeds both have."""
    from scipy.stats import t

    shared = [k for k in a if k in b]
    d = np.array([a[k] - b[k] for k in shared], dtype=float)
    diff = float(d.mean()) if d.size else float("nan")
    if d.size < 2:
        return Difference(diff, (float("nan"), float("nan")), float("nan"), (int(d.size), int(d.size)), True)
    se = float(d.std(ddof=1) / np.sqrt(d.size))
    if se <= _ROUNDING * float(max(np.abs([*a.values(), *b.values()]))):  # every seed differs by exactly the same: the exact sign test
        p = 1.0 if diff == 0 else min(1.0, 2.0 * 0.5 ** int(d.size))
        return Difference(diff, (diff, diff), p, (int(d.size), int(d.size)), True)
    half = t_quantile(level, d.size - 1) * se
    return Difference(diff, (diff - half, diff + half), float(2 * t.sf(abs(diff) / se, d.size - 1)), (int(d.size), int(d.size)), True)


def holm(p_values: Sequence[float]) -> np.ndarray:
    """Holm's (1979) step-down adjusted p-values, in the given order: the family-wise error of
    rejecting every adjusted p below α is at most α. A NaN (an untestable part) stays NaN and
    does not count in the family."""
    p = np.asarray(p_values, dtype=float)
    adjusted = np.full(p.shape, np.nan)
    tested = np.flatnonzero(np.isfinite(p))
    m = tested.size
    running = 0.0
    for rank, i in enumerate(tested[np.argsort(p[tested], kind="stable")]):
        running = max(running, min(1.0, (m - rank) * float(p[i])))
        adjusted[i] = running
    return adjusted


def decided(difference: Difference, adjusted_p: float, expect_negative: bool = True, alpha: float = 1 - LEVEL) -> str:
    """A claim's verdict from its corrected test: ``supported`` when the adjusted p is below α and
    the difference has the claimed sign, ``contradicted`` when it is below α with the other sign,
    else ``inconclusive``."""
    if not np.isfinite(adjusted_p) or adjusted_p >= alpha or not np.isfinite(difference.difference) or difference.difference == 0:
        return INCONCLUSIVE
    return SUPPORTED if (difference.difference < 0) == expect_negative else CONTRADICTED


EQUIVALENT, NOT_SHOWN_EQUIVALENT = "equivalent", "not shown equivalent"


def equivalence(difference_at_90: Difference, margin: float) -> str:
    """Schuirmann's (1987) two one-sided tests at α = 5 % each: ``equivalent`` when the 90 %
    interval of the difference lies wholly inside (−margin, margin), the margin stated in advance."""
    lo, hi = difference_at_90.interval
    if not (np.isfinite(lo) and np.isfinite(hi)) or lo == hi:  # a degenerate sample (no spread) shows nothing
        return NOT_SHOWN_EQUIVALENT
    return EQUIVALENT if -margin < lo and hi < margin else NOT_SHOWN_EQUIVALENT


# --- aggregates over runs, as rliable defines them (Agarwal et al., 2021) ---------------------
#
# A score matrix is [runs, tasks]: one score per run (seed) and task (here an input type). The
# interquartile mean (IQM) is the mean of the middle 50 % of all scores; the probability of
# improvement P(X > Y) is, per task, the chance that a random run of X scores above a random
# run of Y (ties count half), averaged over tasks. Intervals come from the stratified
# bootstrap: runs are resampled with replacement within each task.


def iqm(scores: np.ndarray) -> float:
    """The 25 %-trimmed mean of every score (``rliable.metrics.aggregate_iqm``)."""
    from scipy.stats import trim_mean

    return float(trim_mean(np.asarray(scores, dtype=float), proportiontocut=0.25, axis=None))


def mean_score(scores: np.ndarray) -> float:
    """The mean over tasks of each task's mean score (``rliable.metrics.aggregate_mean``)."""
    return float(np.mean(np.mean(np.asarray(scores, dtype=float), axis=0)))


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) averaged over tasks (``rliable.metrics.probability_of_improvement``): per task the
    Mann–Whitney U statistic of X's runs against Y's over the number of pairs, ties counting ½."""
    x, y = np.atleast_2d(np.asarray(x, dtype=float)), np.atleast_2d(np.asarray(y, dtype=float))
    per_task = []
    for task in range(x.shape[1]):
        a, b = x[:, task][:, None], y[:, task][None, :]
        per_task.append(float(((a > b) + 0.5 * (a == b)).mean()))
    return float(np.mean(per_task))


def stratified_bootstrap_interval(
    statistic, *score_matrices: np.ndarray, resamples: int = RESAMPLES, level: float = LEVEL, rng: np.random.Generator | None = None
) -> tuple[float, tuple[float, float]]:
    """``statistic(*matrices)`` and its percentile interval over stratified bootstrap replicates:
    each matrix's runs resampled with replacement within each task, independently per matrix."""
    rng = rng if rng is not None else np.random.default_rng(BOOTSTRAP_SEED)
    matrices = [np.asarray(m, dtype=float) for m in score_matrices]
    point = float(statistic(*matrices))
    replicates = np.empty(resamples)
    for i in range(resamples):
        drawn = []
        for m in matrices:
            picks = rng.integers(0, m.shape[0], size=m.shape)  # a run index per (run slot, task)
            drawn.append(np.take_along_axis(m, picks, axis=0))
        replicates[i] = statistic(*drawn)
    return point, percentile_interval(replicates, level)
