"""95 % intervals for what ddrive publishes: rates, means, and differences between groups.

- A success or escape rate is a binomial proportion of tests: its interval is Wilson's score
  interval (``scipy.stats.binomtest``). It covers 95 % even for 0/10 or 10/10, where the normal
  approximation collapses to a point, and is less conservative than Clopper–Pearson. It treats
  the tests as independent, so for tests pooled over several seeds it leaves out the
  seed-to-seed spread; the bootstrap below does not.
- A mean of an indicator over tests of several runs (seeds) has a percentile bootstrap
  interval that resamples the runs, then the tests within each resampled run: the spread of
  training between seeds is part of the interval, not only the spread between start states.
- A difference of two groups' means (a claim such as "U beats Ω") has the same two-level
  bootstrap, drawn independently for the two groups; a claim is decided by where that interval
  lies, not by which mean is larger (``verdict``).

Every draw comes from an explicit generator seeded by ``BOOTSTRAP_SEED``: the same data give
the same intervals.
"""

from __future__ import annotations

from collections.abc import Sequence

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


def difference_interval(a: Sequence[np.ndarray], b: Sequence[np.ndarray], rng: np.random.Generator | None = None) -> tuple[float, tuple[float, float]]:
    """mean(a) − mean(b) and its interval, each side bootstrapped on its own (runs, then tests)."""
    rng = rng if rng is not None else np.random.default_rng(BOOTSTRAP_SEED)
    mean_a, _ = mean_with_interval(a, rng)
    mean_b, _ = mean_with_interval(b, rng)
    replicates = bootstrap_means(a, rng=rng) - bootstrap_means(b, rng=rng)
    return mean_a - mean_b, percentile_interval(replicates)


def verdict(interval: tuple[float, float], expect_negative: bool = True) -> str:
    """``supported`` when the whole interval of a difference lies on the side the claim expects,
    ``contradicted`` when it lies wholly on the other side, else ``inconclusive``."""
    lo, hi = interval
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return INCONCLUSIVE
    below, above = hi < 0, lo > 0
    if (below and expect_negative) or (above and not expect_negative):
        return SUPPORTED
    if below or above:
        return CONTRADICTED
    return INCONCLUSIVE


def combine(verdicts: Sequence[str]) -> str:
    """A claim made of several parts: contradicted if any part is, supported if all are."""
    if any(v == CONTRADICTED for v in verdicts):
        return CONTRADICTED
    if verdicts and all(v == SUPPORTED for v in verdicts):
        return SUPPORTED
    return INCONCLUSIVE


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
