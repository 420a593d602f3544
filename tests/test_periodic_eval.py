"""Evaluation during training (--eval-every): the best actor beside the last, RUN:best, and
training that stays bit for bit the same with the evaluation on or off."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from safetensors.numpy import load_file
from typer.testing import CliRunner

from ddrive.cli import app
from ddrive.errors import ConfigError, CorruptArtifactError
from ddrive.evaluate.indicators import EVAL_SEED, evaluation_start_states, validate_starts
from ddrive.evaluate.periodic import PERIODIC_SEED, EvalPoint, best_of, periodic_start_states
from ddrive.evaluate.suites import ROBUSTNESS, SUITE_SEED
from ddrive.learn.config import TrainConfig
from ddrive.learn.policy import ActorPolicy
from ddrive.pipeline import TrainOptions, train
from ddrive.runs import training
from ddrive.sim.model import DEFAULT_PARAMS, Spawn
from ddrive.sim.rollout import held_policy
from ddrive.store.files import Store
from ddrive.store.record import RunRecord

STEPS, EVERY, TESTS = 2400, 600, 24
BASE = TrainConfig(steps=STEPS, warmup_steps=50, memory_size=5_000, seed=3, action_repeat=2)
EVALUATED = replace(BASE, eval_every=EVERY, eval_tests=TESTS)


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    """The same run trained with and without the evaluation, and the evaluated one again after a
    kill that lands between two checkpoints (after an evaluation the checkpoint does not hold)."""
    root = tmp_path_factory.mktemp("periodic")
    plain, evaluated = Store(root / "plain"), Store(root / "evaluated")
    train(BASE, plain, TrainOptions(checkpoint_every=1000))
    train(EVALUATED, evaluated, TrainOptions(checkpoint_every=1000))
    return root, plain, evaluated


def _arrays(folder: Path, name: str = "actor.safetensors") -> dict:
    return load_file(folder / name)


def test_training_is_bit_for_bit_the_same_with_the_evaluation_on(stores):
    _, plain, evaluated = stores
    assert BASE.config_hash() == replace(BASE, eval_every=0).config_hash()  # off: the id of a run made before the switch
    assert EVALUATED.run_id != BASE.run_id  # on: the run writes more, so it is another run
    a, b = _arrays(plain.run_dir(BASE.run_id)), _arrays(evaluated.run_dir(EVALUATED.run_id))
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    ea = pq.read_table(plain.run_dir(BASE.run_id) / "train/episodes.parquet").select(["episode_return", "length"])
    eb = pq.read_table(evaluated.run_dir(EVALUATED.run_id) / "train/episodes.parquet").select(["episode_return", "length"])
    assert ea.equals(eb)


def test_the_evaluation_set_is_its_own():
    starts = periodic_start_states(TESTS, Spawn.CIRCLE, DEFAULT_PARAMS)
    assert PERIODIC_SEED not in (EVAL_SEED, SUITE_SEED)
    assert np.allclose(np.hypot(starts[:, 1], starts[:, 2]), DEFAULT_PARAMS.spawn_radius)  # the run's own start distribution
    others = np.concatenate([evaluation_start_states(10), ROBUSTNESS[0].start_states(1000)])
    assert not any(np.allclose(s, o) for s in starts for o in others)
    assert np.array_equal(starts, periodic_start_states(TESTS, Spawn.CIRCLE, DEFAULT_PARAMS))


def test_every_evaluation_is_recorded_and_the_best_is_the_actor_of_its_step(stores, tmp_path):
    _, _, evaluated = stores
    folder = evaluated.run_dir(EVALUATED.run_id)
    table = pq.read_table(folder / "train/evaluations.parquet").to_pylist()
    assert [row["step"] for row in table] == [600, 1200, 1800, 2400]
    record = RunRecord.read(folder)
    best_row = next(row for row in table if row["best"])
    assert sum(row["best"] for row in table) == 1
    # the best: the highest success rate, then the lowest mean J_xy (recomputed here from the table)
    expected = sorted(table, key=lambda r: (-r["success_rate"], r["mean_J_xy"], r["step"]))[0]
    assert best_row["step"] == expected["step"] == record.best["step"]
    assert record.best["evaluations"] == 4 and record.best["tests"] == TESTS and record.best["seed"] == PERIODIC_SEED
    # each evaluation's figures are those of that actor on the evaluation set, recomputed here
    starts = periodic_start_states(TESTS, BASE.spawn, BASE.robot)

    def scores(arrays):
        v = validate_starts(held_policy(ActorPolicy([EVALUATED], [arrays]), EVALUATED.action_repeat), [EVALUATED.robot_spec], starts, EVALUATED.robot)[0]
        return v.success.mean(), v.indicators["J_xy"].mean()

    best = _arrays(folder, "train/actor-best.safetensors")
    assert scores(best) == pytest.approx((best_row["success_rate"], best_row["mean_J_xy"]), rel=1e-12)
    assert scores(_arrays(folder)) == pytest.approx((table[-1]["success_rate"], table[-1]["mean_J_xy"]), rel=1e-12)
    # the best actor is the actor of its step: a run of that many steps ends with it
    short = Store(tmp_path / "short")
    result = train(replace(BASE, steps=best_row["step"]), short)
    assert all(np.array_equal(best[k], v) for k, v in _arrays(result.path).items())


def test_a_killed_run_resumes_to_the_same_evaluations_and_best_actor(stores, monkeypatch):
    root, _, evaluated = stores
    store = Store(root / "killed")
    real = training._write_checkpoint

    def killed_after(member, step, state):
        real(member, step, state)
        if step == 1000:  # the evaluation at 1200 is past this checkpoint: the resumed run does it again
            raise KeyboardInterrupt

    monkeypatch.setattr(training, "_write_checkpoint", killed_after)
    with pytest.raises(KeyboardInterrupt):
        train(EVALUATED, store, TrainOptions(checkpoint_every=1000))
    monkeypatch.setattr(training, "_write_checkpoint", real)
    result = train(EVALUATED, store, TrainOptions(checkpoint_every=1000))
    assert result.resumed_from == 1000
    ours, theirs = store.run_dir(EVALUATED.run_id), evaluated.run_dir(EVALUATED.run_id)
    for name in ("actor.safetensors", "train/actor-best.safetensors", "train/evaluations.parquet"):
        assert (ours / name).read_bytes() == (theirs / name).read_bytes(), name
    assert RunRecord.read(ours).best == RunRecord.read(theirs).best


def test_the_best_is_the_highest_success_then_the_lowest_j_xy():
    points = [EvalPoint(1, 0.5, 0, 0.3, 0, 0), EvalPoint(2, 0.7, 0, 0.9, 0, 0), EvalPoint(3, 0.7, 0, 0.4, 0, 0), EvalPoint(4, 0.7, 0, 0.4, 0, 0)]
    assert best_of(points) == 2  # step 3: 0.7 with the lower J_xy; step 4 ties it and the earlier stays
    assert best_of([]) is None


def test_eval_options_are_checked():
    with pytest.raises(ConfigError, match="give eval_every too"):
        TrainConfig(eval_tests=50)
    with pytest.raises(ConfigError, match="eval_tests must be at most 1000"):
        TrainConfig(eval_every=10, eval_tests=1001)
    with pytest.raises(ConfigError, match="eval_every must be an integer >= 0"):
        TrainConfig(eval_every=-1)


def _cli(*args: str):
    return CliRunner().invoke(app, list(args))


def test_run_best_in_eval_suites_export_and_play(stores, tmp_path):
    _, plain, evaluated = stores
    run, store = EVALUATED.run_id, str(evaluated.root)
    result = _cli("eval", f"{run}:best", "--store", store, "--json")
    assert result.exit_code == 0, result.output
    document = json.loads(result.stdout)
    assert document["run_id"] == f"{run}:best"
    record = RunRecord.read(evaluated.run_dir(run))
    assert record.best["eval"]["mean_J_xy"] == pytest.approx(document["means"]["mean_J_xy"])
    assert record.eval is None  # the last actor's validation is its own
    assert "eval/best-tests.parquet" in record.artifacts and "eval/tests.parquet" not in record.artifacts
    # the best actor's validation is that actor's (not the last one's)
    best = _arrays(evaluated.run_dir(run), "train/actor-best.safetensors")
    starts = evaluation_start_states(10, EVALUATED.spawn, EVALUATED.robot)
    v = validate_starts(held_policy(ActorPolicy([EVALUATED], [best]), EVALUATED.action_repeat), [EVALUATED.robot_spec], starts, EVALUATED.robot)[0]
    assert document["means"]["mean_J_xy"] == pytest.approx(float(v.indicators["J_xy"].mean()), rel=1e-12)

    result = _cli("eval", f"{run}:best", "--suite", "robustness", "--scenario", "nominal", "--tests", "20", "--store", store, "--json")
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["runs"] == [f"{run}:best"]
    record = RunRecord.read(evaluated.run_dir(run))
    assert "robustness" in record.best["suites"] and "robustness" not in record.suites
    assert "eval/best-suite-robustness.parquet" in record.artifacts

    out = tmp_path / "best-export"
    result = _cli("export", f"{run}:best", "--store", store, "--out", str(out), "--json")
    assert result.exit_code == 0, result.output
    import onnx
    from onnx import numpy_helper

    model = onnx.load(str(out / "actor.onnx"))
    assert "best of the evaluation during training" in {p.key: p.value for p in model.metadata_props}["actor"]
    weights = {i.name: numpy_helper.to_array(i) for i in model.graph.initializer}
    assert np.array_equal(weights["l0.weight"], best["l0.weight"])

    # the export's closed-loop check replays the best actor's own validation (not the last actor's)
    assert json.loads(_cli("eval", run, "--store", store, "--tests", "12", "--json").stdout)["means"]["tests"] == 12
    result = _cli("export", f"{run}:best", "--store", store, "--out", str(tmp_path / "again"), "--json")
    assert result.exit_code == 0 and json.loads(result.stdout)["matches_ddrive_eval"] is True, result.output

    result = _cli("play", f"{run}:best", "--store", store, "--out", str(tmp_path / "best.gif"), "--tests", "1", "--speed", "20")
    assert result.exit_code == 0, result.output

    # a run trained without the evaluation has no best actor; RUN and RUN:best are two commands
    result = _cli("eval", f"{BASE.run_id}:best", "--store", str(plain.root))
    assert result.exit_code == 3 and "trained without --eval-every" in result.output
    result = _cli("eval", run, f"{run}:best", "--store", store)
    assert result.exit_code != 0 and "two commands" in result.output and "Traceback" not in result.output


def test_a_tampered_best_entry_is_refused(stores, tmp_path):
    import shutil

    from ddrive.store.files import write_run_json

    _, _, evaluated = stores
    copy = tmp_path / "runs" / EVALUATED.run_id
    shutil.copytree(evaluated.run_dir(EVALUATED.run_id), copy)
    data = json.loads((copy / "run.json").read_text())
    data["best"]["file"] = "../../outside.safetensors"
    write_run_json(copy, {k: v for k, v in data.items() if k != "checksum"})
    with pytest.raises(CorruptArtifactError, match="best.file"):
        RunRecord.read(copy)
