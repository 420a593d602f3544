"""The reward study's aggregates (rliable's definitions) and ``ddrive report --rewards``."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from ddrive.cli import app
from ddrive.evaluate.stats import iqm, mean_score, probability_of_improvement, stratified_bootstrap_interval
from ddrive.report.reward_study import RunScore, study, tiers

runner = CliRunner()


def test_iqm_is_the_mean_of_the_middle_half():
    assert iqm(np.arange(1, 9, dtype=float).reshape(8, 1)) == 4.5  # 3, 4, 5, 6
    assert iqm(np.array([[0.0, 100.0], [1.0, 2.0], [3.0, 4.0], [5.0, -50.0]])) == 2.5  # 1, 2, 3, 4 of 8 scores
    assert mean_score(np.array([[1.0, 10.0], [3.0, 30.0]])) == 11.0


def test_probability_of_improvement_counts_ties_as_half_and_averages_tasks():
    x, y = np.array([[1.0], [2.0]]), np.array([[0.0], [2.0]])
    assert probability_of_improvement(x, y) == 0.625  # 1 + 0 + 1 + ½ of 4 pairs
    assert probability_of_improvement(y, x) == 0.375
    two_tasks_x = np.array([[1.0, 0.0], [1.0, 0.0]])
    two_tasks_y = np.array([[0.0, 1.0], [0.0, 1.0]])
    assert probability_of_improvement(two_tasks_x, two_tasks_y) == 0.5  # 1 on the first task, 0 on the second


def test_the_aggregates_agree_with_rliable():
    metrics = pytest.importorskip("rliable.metrics", reason="rliable is not installed (pip install rliable)")
    gen = np.random.default_rng(3)
    for _ in range(20):
        x, y = gen.random((8, 2)), gen.random((6, 2))
        x[gen.random(x.shape) < 0.3] = 1.0  # ties, as success rates have
        y[gen.random(y.shape) < 0.3] = 1.0
        assert iqm(x) == pytest.approx(metrics.aggregate_iqm(x), abs=1e-12)
        assert mean_score(x) == pytest.approx(metrics.aggregate_mean(x), abs=1e-12)
        assert probability_of_improvement(x, y) == pytest.approx(metrics.probability_of_improvement(x, y), abs=1e-12)


def test_the_stratified_bootstrap_is_reproducible_and_brackets_the_estimate():
    gen = np.random.default_rng(0)
    scores = gen.random((8, 2))
    point, interval = stratified_bootstrap_interval(iqm, scores)
    assert interval[0] < point < interval[1]
    assert stratified_bootstrap_interval(iqm, scores) == (point, interval)
    assert stratified_bootstrap_interval(iqm, np.full((8, 2), 0.7)) == (0.7, (0.7, 0.7))
    # More seeds, a narrower interval.
    _, wide = stratified_bootstrap_interval(mean_score, scores[:4])
    _, narrow = stratified_bootstrap_interval(mean_score, gen.random((64, 2)))
    assert narrow[1] - narrow[0] < wide[1] - wide[0]


def _scores(successes: dict[str, list[float]], tasks=("Omega", "U")) -> list[RunScore]:
    return [
        RunScore("r", task, cost, seed, value, 1000, 0.1, 50.0, "suite")
        for cost, values in successes.items() for task in tasks for seed, value in enumerate(values)
    ]


def test_a_clear_winner_is_resolved_and_a_tie_is_not():
    section = study(_scores({"c1": [0.9, 0.95, 1.0, 0.92, 0.97, 0.99, 0.94, 0.96], "c2": [0.1, 0.0, 0.2, 0.05, 0.15, 0.1, 0.0, 0.12],
                             "c3": [0.11, 0.02, 0.18, 0.04, 0.16, 0.1, 0.01, 0.13]}))[0]
    assert [r["cost"] for r in section["rows"]][0] == "c1"
    assert section["pairs"]["c1>c2"]["resolved"] and section["pairs"]["c1>c2"]["p"] == 1.0
    assert not section["pairs"]["c2>c3"]["resolved"] and not section["pairs"]["c3>c2"]["resolved"]
    assert section["tiers"] == [["c1"], sorted(["c2", "c3"], key=[r["cost"] for r in section["rows"]].index)]


def test_each_input_type_also_gets_its_own_ranking():
    """c1 parks with U and c2 with Ω: pooled, neither is resolved; alone, each input's winner is."""
    high, low = [0.9, 0.95, 1.0, 0.92, 0.97, 0.99, 0.94, 0.96], [0.1, 0.0, 0.2, 0.05, 0.15, 0.1, 0.0, 0.12]
    scores = [RunScore("r", task, cost, seed, value, 1000, 0.1, 50.0, "suite")
              for task, cost, values in (("U", "c1", high), ("U", "c2", low), ("Omega", "c1", low), ("Omega", "c2", high))
              for seed, value in enumerate(values)]
    pooled, omega, u = study(scores)
    assert [s["title"] for s in (pooled, omega, u)] == ["r", "r, Omega only", "r, U only"]
    assert pooled["tasks"] == ["Omega", "U"] and not pooled["pairs"]["c1>c2"]["resolved"]
    assert u["tasks"] == ["U"] and u["tiers"] == [["c1"], ["c2"]] and u["pairs"]["c1>c2"]["p"] == 1.0
    assert omega["tiers"] == [["c2"], ["c1"]] and omega["pairs"]["c1>c2"]["p"] == 0.0


def test_tiers_cut_only_where_every_member_beats_the_next():
    def pairs(resolved: set[tuple[str, str]], order):
        return {
            f"{a}>{b}": {"p": 0.9 if (a, b) in resolved else 0.5, "resolved": (a, b) in resolved, "difference": 0.1 if (a, b) in resolved else 0.0}
            for a in order for b in order if a != b
        }

    order = ["a", "b", "c"]
    assert tiers(order, pairs({("a", "b"), ("a", "c"), ("b", "c")}, order)) == [["a"], ["b"], ["c"]]
    assert tiers(order, pairs({("a", "c")}, order)) == [["a", "b", "c"]]  # b is not resolved below a, nor c below b
    assert tiers(order, pairs({("a", "c"), ("b", "c")}, order)) == [["a", "b"], ["c"]]
    assert tiers(order, pairs({("a", "b")}, order)) == [["a", "b", "c"]]  # {a} > {b, c} would claim a > c, which is not resolved


def test_report_rewards_writes_a_ranking(tmp_path):
    from ddrive.learn.config import TrainConfig
    from ddrive.pipeline import Store, evaluate_run, train_population

    store = Store(tmp_path)
    configs = [TrainConfig(cost=c, seed=s, steps=300) for c in ("c1", "c8") for s in (0, 1)]
    for result in train_population(configs, store):
        evaluate_run(result.run_id, store, 3)
    result = runner.invoke(app, ["report", "--rewards", "--store", str(tmp_path), "--out", str(tmp_path / "study"), "--json"])
    assert result.exit_code == 0, result.output
    section = json.loads(result.stdout)["sections"][0]
    assert section["recipe"] == "paper" and section["tasks"] == ["U"] and section["score_source"] == ["validation"]
    assert {r["cost"] for r in section["rows"]} == {"c1", "c8"} and all(r["seeds"] == 2 for r in section["rows"])
    text = (tmp_path / "study" / "rewards.md").read_text()
    assert "P(row beats column)" in text and (tmp_path / "study" / "rewards-paper.png").is_file()
    plain = runner.invoke(app, ["report", "--rewards", "--store", str(tmp_path), "--out", str(tmp_path / "study")])
    assert plain.exit_code == 0 and "Reward study of 1 recipe(s)" in plain.stderr
    both = runner.invoke(app, ["report", "--rewards", "--recipes", "--store", str(tmp_path)])
    assert both.exit_code == 2 and "choose one" in both.output
