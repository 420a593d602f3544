"""``ddrive store``: ls, show, verify and gc."""

import json

from typer.testing import CliRunner

from ddrive.cli import app
from ddrive.learn.config import TrainConfig
from ddrive.pipeline import TrainOptions, evaluate_run, train
from ddrive.store.files import Store, read_run_json

runner = CliRunner()


def _store(tmp_path):
    store = Store(tmp_path / "store")
    done = train(TrainConfig(steps=300, seed=1), store, TrainOptions(checkpoint_every=100))
    evaluate_run(done.run_id, store, 2)
    failed = train(TrainConfig(steps=300, critic_lr=1e30, actor_lr=1e30), store)
    return store, done, failed


def _json(*args):
    result = runner.invoke(app, ["store", *args, "--json"])
    return result, (json.loads(result.stdout) if result.stdout.strip() else None)


def test_ls_show_verify_gc(tmp_path):
    store, done, failed = _store(tmp_path)
    root = str(store.root)
    _, rows = _json("ls", "--store", root)
    assert {r["run_id"]: r["status"] for r in rows} == {done.run_id: "done", failed.run_id: "failed"}
    _, shown = _json("show", done.run_id, "--store", root)
    assert shown["run_id"] == done.run_id and shown["problems"] == [] and shown["config"]["steps"] == 300
    result, report = _json("verify", "--store", root)
    assert result.exit_code == 0 and report["ok"] and report["runs"] == 2
    checkpoint_bytes = sum(p.stat().st_size for p in (done.path / "checkpoints").iterdir())
    (done.path / ".actor.safetensors.tmp-stale").write_bytes(b"x" * 10)
    result, gc = _json("gc", "--store", root)
    assert result.exit_code == 0 and gc["bytes_freed"] == checkpoint_bytes + 10
    assert not (done.path / "checkpoints").exists() and not (done.path / ".actor.safetensors.tmp-stale").exists()
    assert read_run_json(done.path)["progress"]["checkpoint"] is None
    assert _json("verify", "--store", root)[1]["ok"]  # nothing that verify checks was removed


def test_verify_reports_damage_and_exits_nonzero(tmp_path):
    store, done, _ = _store(tmp_path)
    root = str(store.root)
    parquet = done.path / "eval/tests.parquet"
    data = bytearray(parquet.read_bytes())
    data[len(data) // 2] ^= 0x01
    parquet.write_bytes(bytes(data))
    (done.path / "train/episodes.mcap").unlink()
    result, report = _json("verify", "--store", root)
    assert result.exit_code == 4 and not report["ok"]
    assert {(p["file"].split("/")[-1], p["problem"]) for p in report["problems"]} == {("tests.parquet", "checksum mismatch"), ("episodes.mcap", "missing")}
    (done.path / "run.json").write_text("{")
    result, report = _json("verify", "--store", root)
    assert any("run.json is not valid JSON" in p["problem"] for p in report["problems"])
    _, rows = _json("ls", "--store", root)
    assert {r["run_id"]: r["status"] for r in rows}[done.path.name] == "corrupt"


def test_gc_keeps_the_checkpoint_of_an_unfinished_run(tmp_path):
    store = Store(tmp_path / "store")
    config = TrainConfig(steps=400, seed=3)
    from ddrive.learn.trainer import PopulationTrainer
    from ddrive.runs.training import _open_member, _write_checkpoint

    member = _open_member(config, store.run_dir(config.run_id))
    trainer = PopulationTrainer([config])
    trainer.run(200)
    _write_checkpoint(member, trainer.step, next(trainer.member_states()))
    result, gc = _json("gc", "--store", str(store.root))
    assert gc["bytes_freed"] == 0 and (member.folder / "checkpoints").is_dir()
    assert train(config, store).resumed_from == 200
