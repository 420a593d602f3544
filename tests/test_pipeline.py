"""Training and validation through the store: determinism, resume after SIGKILL, populations, bad input."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from native_support import ENGINES
from safetensors.numpy import load_file
from typer.testing import CliRunner

from ddrive.cli import app
from ddrive.evaluate.indicators import validate
from ddrive.learn.config import TrainConfig
from ddrive.learn.trainer import PopulationTrainer
from ddrive.pipeline import TrainOptions, evaluate_run, safetensors_bytes, train
from ddrive.sim.rollout import constant_policy
from ddrive.store.files import Store, read_run_json

runner = CliRunner()


def _actor(path: Path) -> dict:
    return load_file(path / "actor.safetensors")


def _temp_files(root: Path) -> list[Path]:
    return [p for p in root.rglob("*") if ".tmp-" in p.name]


def test_same_config_and_seed_give_identical_runs(tmp_path):
    config = TrainConfig(steps=900, seed=4, cost="c3")
    a = train(config, Store(tmp_path / "a"), TrainOptions(checkpoint_every=300))
    b = train(config, Store(tmp_path / "b"), TrainOptions(checkpoint_every=10_000))
    assert a.run_id == b.run_id
    actor_a, actor_b = _actor(a.path), _actor(b.path)
    assert all(np.array_equal(actor_a[k], actor_b[k]) for k in actor_a)
    assert (a.path / "train/episodes.parquet").read_bytes() == (b.path / "train/episodes.parquet").read_bytes()
    assert (a.path / "actor.safetensors").read_bytes() == (b.path / "actor.safetensors").read_bytes()
    assert evaluate_run(a.run_id, Store(tmp_path / "a")).rows == evaluate_run(b.run_id, Store(tmp_path / "b")).rows


def test_actor_files_are_standard_safetensors_with_a_sorted_header():
    from safetensors.numpy import load

    arrays = {"l1.weight": np.arange(6, dtype=np.float32).reshape(2, 3), "l0.bias": np.array([0.5, -1.0], dtype=np.float32)}
    data = safetensors_bytes(arrays, {"b": "2", "a": "1"})
    assert data == safetensors_bytes(dict(reversed(arrays.items())), {"a": "1", "b": "2"})
    loaded = load(data)
    assert sorted(loaded) == ["l0.bias", "l1.weight"] and all(np.array_equal(loaded[k], arrays[k]) for k in arrays)
    header_size = int.from_bytes(data[:8], "little")
    assert header_size % 8 == 0 and data[8 : 8 + header_size].startswith(b'{"__metadata__":{"a":"1","b":"2"}')


@pytest.mark.parametrize("engine", ENGINES)
def test_sigkill_then_rerun_resumes_to_the_uninterrupted_actor(tmp_path, engine):
    args = ["--steps", "6000", "--checkpoint-every", "1000", "--cost", "c5", "--noise", "ou", "--seed", "2", "--engine", engine]
    command = [sys.executable, "-m", "ddrive", "train", *args, "--store", str(tmp_path / "killed"), "--json"]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    killed_at = None
    while time.time() < deadline and process.poll() is None:
        records = list((tmp_path / "killed").glob("runs/*/run.json"))
        if records:
            try:
                step = json.loads(records[0].read_text())["progress"]["step"]
            except (ValueError, KeyError):
                step = 0
            if step >= 2000:
                process.send_signal(signal.SIGKILL)
                killed_at = step
                break
        time.sleep(0.02)
    process.wait()
    assert killed_at is not None and process.returncode == -signal.SIGKILL
    record = read_run_json(next((tmp_path / "killed").glob("runs/*")))
    assert record["status"] == "running"
    resumed = subprocess.run(command, capture_output=True, text=True, check=True)
    run_dir = Path(json.loads(resumed.stdout)["path"])
    uninterrupted = runner.invoke(app, ["train", *args, "--store", str(tmp_path / "clean"), "--json"])
    clean_dir = Path(json.loads(uninterrupted.stdout)["path"])
    killed_actor, clean_actor = _actor(run_dir), _actor(clean_dir)
    assert all(np.array_equal(killed_actor[k], clean_actor[k]) for k in clean_actor)
    assert (run_dir / "train/episodes.parquet").read_bytes() == (clean_dir / "train/episodes.parquet").read_bytes()
    assert read_run_json(run_dir)["status"] == "done"
    assert _temp_files(tmp_path) == []
    assert [p.name for p in (run_dir / "checkpoints").iterdir()] == ["step-000006000.pt"]


@pytest.mark.parametrize("engine", ENGINES)
def test_a_member_learns_the_same_alone_and_in_a_mixed_population(engine):
    member = TrainConfig(input_type="Omega", cost="c8", noise="ou", delta=1.2, seed=3, steps=2000, engine=engine)
    others = [
        TrainConfig(input_type=i, cost=c, noise=n, delta=d, seed=s, profile=p, steps=2000, engine=engine)
        for i, c, n, d, s, p in [
            ("U", "c1", "gaussian", 0.8, 0, "bounded"),
            ("U", "c3", "ou", 1.0, 1, "paper"),
            ("Omega", "c2", "gaussian", 0.8, 2, "bounded"),
            ("U", "c8", "gaussian", 1.2, 3, "bounded"),
            ("Omega", "c5", "ou", 1.0, 4, "paper"),
            ("U", "c6", "ou", 0.8, 5, "bounded"),
            ("Omega", "c7", "gaussian", 1.2, 6, "bounded"),
        ]
    ]
    alone = PopulationTrainer([member])
    alone.run()
    crowd = PopulationTrainer(others[:4] + [member] + others[4:])
    crowd.run()
    a, b = alone.actor_arrays(0), crowd.actor_arrays(4)
    assert all(np.array_equal(a[k], b[k]) for k in a)  # bit for bit: the member axis only batches the arithmetic
    assert np.array_equal(alone.replay.data[0].numpy(), crowd.replay.data[4].numpy())


def test_failed_run_is_recorded_with_its_reason(tmp_path):
    result = train(TrainConfig(steps=300, critic_lr=1e30, actor_lr=1e30), Store(tmp_path))
    assert result.status == "failed" and "non-finite" in result.reason
    record = read_run_json(result.path)
    assert record["status"] == "failed" and record["reason"] == result.reason
    assert not (result.path / "actor.safetensors").exists()
    with pytest.raises(Exception, match="has no trained actor: its status is failed"):
        evaluate_run(result.run_id, Store(tmp_path))


def _cli(*args):
    return runner.invoke(app, list(args))


def _assert_one_line_error(result, code, text):
    assert result.exit_code == code, result.output
    assert text in result.stderr
    assert "Traceback" not in result.output and len(result.stderr.strip().splitlines()) == 1


def test_bad_input_gets_one_line_errors(tmp_path, trained_store):
    store, trained = trained_store
    _assert_one_line_error(_cli("eval", "no-such-run", "--store", str(store.root)), 3, "no run 'no-such-run'")
    _assert_one_line_error(_cli("eval", "../../etc", "--store", str(store.root)), 3, "no run at ../../etc")
    _assert_one_line_error(_cli("train", "--steps", "0", "--store", str(tmp_path)), 2, "steps must be an integer >= 1, got 0")
    _assert_one_line_error(_cli("train", "--cost", "c11", "--store", str(tmp_path)), 2, "unknown cost 'c11'")
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    _assert_one_line_error(_cli("train", "--steps", "10", "--store", str(blocker / "store")), 2, "cannot create the store")
    _assert_one_line_error(_cli("eval", "latest", "--store", str(tmp_path / "empty")), 3, "no runs in store")


def test_corrupt_actor_and_run_json_are_reported(tmp_path):
    store = Store(tmp_path)
    result = train(TrainConfig(steps=150, seed=9), store)
    actor = result.path / "actor.safetensors"
    data = bytearray(actor.read_bytes())
    data[-3] ^= 0xFF
    actor.write_bytes(bytes(data))
    _assert_one_line_error(_cli("eval", result.run_id, "--store", str(tmp_path)), 4, "actor.safetensors does not match its checksum")
    actor.write_bytes(bytes(data[:100]))
    _assert_one_line_error(_cli("eval", result.run_id, "--store", str(tmp_path)), 4, "does not match its checksum")
    text = (result.path / "run.json").read_text()
    (result.path / "run.json").write_text(text.replace('"timings"', '"dimings"', 1))  # one flipped bit, still JSON
    _assert_one_line_error(_cli("eval", result.run_id, "--store", str(tmp_path)), 4, "run.json does not match its own checksum")
    (result.path / "run.json").write_text("{ not json")
    _assert_one_line_error(_cli("eval", result.run_id, "--store", str(tmp_path)), 4, "run.json is not valid JSON")


def test_cli_train_json_prints_only_the_run(tmp_path):
    result = _cli("train", "--steps", "150", "--store", str(tmp_path), "--json")
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert set(data) == {"run_id", "path"} and data["run_id"].startswith("U-c8-gaussian-d0.8-s0-")
    evaluated = _cli("eval", data["run_id"], "--store", str(tmp_path), "--json", "--tests", "3")
    payload = json.loads(evaluated.stdout)
    assert len(payload["tests"]) == 3 and set(payload["means"]) >= {"mean_J_xy", "success_rate"}


@pytest.mark.slow
def test_learning_beats_the_zero_action_policy():
    """U, c3, Gaussian, δ = 1.0, 40,000 steps, 2 seeds: mean J_xy clearly below the zero-action policy's."""
    configs = [TrainConfig(input_type="U", cost="c3", noise="gaussian", delta=1.0, seed=s, steps=40_000) for s in (0, 1)]
    trainer = PopulationTrainer(configs)
    trainer.run()
    from ddrive.learn.policy import ActorPolicy

    learned = np.mean([validate(ActorPolicy(c, trainer.actor_arrays(m)), c.robot_spec).means()["mean_J_xy"] for m, c in enumerate(configs)])
    zero = validate(constant_policy([0.0, 0.0]), configs[0].robot_spec).means()["mean_J_xy"]
    assert learned < 0.8 * zero, (learned, zero)
