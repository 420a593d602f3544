"""The boundary where a store's files are read (ddrive.store.untrusted, ddrive.store.files, RunRecord):
each defect the break-it pass of docs/artifacts.md#security found, one test each."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time

import pytest
from typer.testing import CliRunner

from ddrive.cli import app
from ddrive.errors import ConfigError, CorruptArtifactError
from ddrive.learn.config import TrainConfig
from ddrive.pipeline import TrainOptions, train
from ddrive.store.files import TEMP_MARK, Store, check_run_id, record_digest
from ddrive.store.inventory import verify_store
from ddrive.store.untrusted import check_inside, parse_json, read_regular

pytestmark = pytest.mark.faults


@pytest.mark.parametrize("bad", ["run\n", "a/b", "..", "a..b", "/abs", "-x", "a" * 201, "ü", "a b", "a*/b"])
def test_a_run_id_is_one_plain_bounded_component(bad):
    with pytest.raises(ConfigError):
        check_run_id(bad)


def test_a_run_id_may_hold_plus_and_the_longest_allowed():
    assert check_run_id("parking+relnoise-U-c8") and check_run_id("a" * 200)


@pytest.mark.parametrize(
    "text, reason",
    [
        ('{"a": NaN}', "non-finite number NaN"), ('{"a": -Infinity}', "non-finite"), ('{"a": 1e999}', "not finite"),
        ('{"a": ' + "7" * 4300 + "}", "4300 digits"), ('{"a": 9223372036854775808}', "beyond 64 bits"),
        ("[" * 100_000 + "]" * 100_000, "nests"), ("[" * 40 + "]" * 40, "more than 32 levels"), (b"\xff\xfe".decode("latin-1"), "not valid JSON"),
    ],
)
def test_strict_json_refuses_what_python_would_accept_or_crash_on(text, reason):
    with pytest.raises(CorruptArtifactError, match=reason):
        parse_json(text.encode("latin-1") if text.startswith("\xff") else text.encode(), "x.json")


def test_strict_json_keeps_ordinary_records():
    assert parse_json(b'{"a": [1, 2.5, -3e-7, null, "t"], "b": 9223372036854775807}', "x") == {"a": [1, 2.5, -3e-7, None, "t"], "b": 2**63 - 1}


def test_reads_refuse_fifos_links_and_oversized_files_without_blocking(tmp_path):
    fifo = tmp_path / "tests.parquet"
    os.mkfifo(fifo)
    link = tmp_path / "actor.safetensors"
    link.symlink_to("/dev/zero")
    big = tmp_path / "big"
    big.write_bytes(b"x" * 101)
    outcome: list[str] = []

    def read_all() -> None:
        for path, limit in ((fifo, 100), (link, 100), (big, 100), (tmp_path, 100)):
            try:
                read_regular(path, limit)
            except CorruptArtifactError as error:
                outcome.append(str(error))

    reader = threading.Thread(target=read_all, daemon=True)
    reader.start()
    reader.join(10)
    assert not reader.is_alive(), "a read blocked"
    assert ["not a regular file" in outcome[0], "symbolic link" in outcome[1], "more than the 100" in outcome[2], "not a regular file" in outcome[3]] == [True] * 4
    assert read_regular(big, 101) == b"x" * 101


def test_paths_through_a_planted_link_are_refused(tmp_path):
    root = tmp_path / "run"
    (root / "train").mkdir(parents=True)
    (root / "eval").symlink_to(tmp_path)
    assert check_inside(root, root / "train" / "episodes.parquet")
    for path in (root / "eval" / "tests.parquet", root / ".." / "x", tmp_path / "elsewhere"):
        with pytest.raises(CorruptArtifactError):
            check_inside(root, path)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    store = Store(tmp_path_factory.mktemp("trained") / "store")
    result = train(TrainConfig(steps=300, seed=1), store, TrainOptions(checkpoint_every=300))
    return store, result


def _edited(folder, **changes) -> None:
    record = json.loads((folder / "run.json").read_text()) | changes
    record.pop("record_sha256")
    record["record_sha256"] = record_digest(record)  # anyone can recompute it
    (folder / "run.json").write_text(json.dumps(record))


def test_a_record_whose_run_id_differs_from_its_folder_is_damaged(tmp_path, trained):
    store, result = trained
    copy = Store(tmp_path / "store")
    import shutil

    shutil.copytree(result.path, copy.runs_dir / result.run_id)
    _edited(copy.runs_dir / result.run_id, run_id=result.run_id.replace("s1", "s2"))
    outcome = CliRunner().invoke(app, ["eval", result.run_id, "--store", str(copy.root)])
    assert outcome.exit_code == 4 and "is not the name of its folder" in outcome.output, outcome.output


def test_verify_of_a_missing_store_is_not_found(tmp_path):
    outcome = CliRunner().invoke(app, ["store", "verify", "--store", str(tmp_path / "nowhere")])
    assert outcome.exit_code == 3 and "no store" in outcome.output


def _hold_lock(folder, ready):
    """A child process that holds the run's lock until it is killed."""
    code = f"import time, pathlib; from ddrive.store.files import run_lock\nwith run_lock(pathlib.Path({str(folder)!r})):\n    pathlib.Path({str(ready)!r}).touch(); time.sleep(60)"
    child = subprocess.Popen([sys.executable, "-c", code])
    for _ in range(300):
        if ready.exists():
            return child
        time.sleep(0.05)
    child.kill()
    raise AssertionError("the child never took the lock")


def test_verify_skips_runs_a_live_writer_holds_and_folders_being_made(tmp_path, trained):
    store, result = trained
    (result.path / "checkpoints" / "step-000000300.pt").rename(result.path / "checkpoints" / "moved")  # as a rotation does
    making = store.runs_dir / "U-c8-gaussian-d0.8-s9-00000000"
    making.mkdir()
    (making / f".run.json{TEMP_MARK}abc").write_bytes(b"{")
    lost = store.runs_dir / "U-c8-gaussian-d0.8-s8-00000000"
    (lost / "train").mkdir(parents=True)
    child = _hold_lock(result.path, tmp_path / "ready")
    try:
        report = verify_store(store)
    finally:
        child.kill()
        child.wait()
    assert report.busy == [result.run_id] and report.in_progress == [making.name]
    assert [p["file"] for p in report.problems] == [str(lost / "run.json")]  # no record and nothing at work: damaged
    report = verify_store(store)  # the writer is gone: now the missing checkpoint counts
    assert {p["file"] for p in report.problems} == {str(lost / "run.json"), str(result.path / "checkpoints" / "step-000000300.pt")}
    (result.path / "checkpoints" / "moved").rename(result.path / "checkpoints" / "step-000000300.pt")
    import shutil

    shutil.rmtree(making)
    shutil.rmtree(lost)


def test_training_moves_a_planted_run_folder_link_to_the_quarantine_and_trains(tmp_path):
    config = TrainConfig(steps=200, seed=3)
    store = Store(tmp_path / "store")
    outside = tmp_path / "outside"
    (outside / "checkpoints").mkdir(parents=True)
    victim = outside / "checkpoints" / "step-000000001.pt"
    victim.write_bytes(b"mine")
    store.runs_dir.mkdir(parents=True)
    (store.runs_dir / config.run_id).symlink_to(outside)
    result = train(config, store, TrainOptions(checkpoint_every=100))
    assert result.status == "done" and not result.path.is_symlink()
    assert victim.read_bytes() == b"mine" and sorted(p.name for p in outside.iterdir()) == ["checkpoints"]
    assert [p.name for p in (store.root / "quarantine").iterdir()][0].startswith(config.run_id)


@pytest.mark.parametrize("poison", ['"train_seconds": NaN', '"train_seconds": 1e999', '"train_seconds": ' + "9" * 4300, '"deep": ' + "[" * 100_000 + "]" * 100_000])
def test_training_quarantines_a_record_that_parses_badly_and_trains_afresh(tmp_path, poison):
    config = TrainConfig(steps=200, seed=4)
    store = Store(tmp_path / "store")
    first = train(config, store, TrainOptions(checkpoint_every=100))
    text = (first.path / "run.json").read_text()
    (first.path / "run.json").write_text(text.replace('"train_seconds": ', poison + ', "x": ', 1) if "train" in poison else text[:-2] + ", " + poison + "}\n")
    listed = CliRunner().invoke(app, ["store", "ls", "--json", "--store", str(store.root)])
    assert listed.exit_code == 0 and json.loads(listed.output)[0]["status"] == "corrupt", listed.output
    again = train(config, store, TrainOptions(checkpoint_every=100))
    assert again.status == "done" and not again.already_done
    assert (again.path / "actor.safetensors").read_bytes() == (tmp_path / "store" / "quarantine").glob("*/actor.safetensors").__next__().read_bytes()
