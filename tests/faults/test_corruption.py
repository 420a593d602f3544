"""Truncate, bit-flip or delete each kind of artifact, then run eval, export, report and a
resuming sweep over the damaged store. Each command either refuses with a one-line message
naming the damaged file, or goes on and says which file is damaged (rebuilding it where it
can); the sweep rebuilds every run to exactly what an undamaged sweep gives."""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import pytest
from fault_helpers import fingerprint, store_problems
from typer.testing import CliRunner

from ddrive import faults
from ddrive.cli import app
from ddrive.errors import WriteError
from ddrive.pipeline import TrainOptions, train
from ddrive.store.files import Store
from ddrive.sweep.grid import SweepSpec
from ddrive.sweep.runner import run_sweep

pytestmark = pytest.mark.faults

SPEC = SweepSpec(inputs=("U",), costs=tuple(f"c{k}" for k in range(1, 9)), noises=("gaussian",), deltas=(1.0,), seeds=1, steps=900)
OPTIONS = TrainOptions(checkpoint_every=300, log_every=1)
TESTS = 3
DAMAGED = ["actor.safetensors", "run.json", "train/episodes.parquet", "train/episodes.mcap", "eval/tests.parquet", "eval/tests.mcap", "checkpoints/step-000000900.pt"]
"""Run k of the grid (c{k+1}) gets DAMAGED[k]; the last run (c8) is left interrupted at its first checkpoint."""


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _bitflip(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x10
    path.write_bytes(bytes(data))


DAMAGE = {"truncate": _truncate, "bitflip": _bitflip, "delete": Path.unlink}


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    """(a store of 7 done runs and one interrupted run, the same store after an undamaged sweep)."""
    base = tmp_path_factory.mktemp("base")
    configs = SPEC.configs()
    done = SweepSpec(inputs=("U",), costs=tuple(f"c{k}" for k in range(1, 8)), noises=("gaussian",), deltas=(1.0,), seeds=1, steps=900)
    assert run_sweep(done, Store(base), jobs=1, n_tests=TESTS, options=OPTIONS).counts == {"done": 7}
    interrupted = configs[-1]
    assert interrupted.cost == "c8"
    mp = pytest.MonkeyPatch()
    mp.setenv(faults.ENV, "enospc:checkpoint:partial:2")
    faults._hits.clear()
    with pytest.raises(WriteError):
        train(interrupted, Store(base), OPTIONS)
    mp.undo()
    reference = tmp_path_factory.mktemp("reference")
    shutil.copytree(base, reference, dirs_exist_ok=True)
    assert run_sweep(SPEC, Store(reference), jobs=1, n_tests=TESTS, options=OPTIONS).counts == {"done": 8}
    return base, reference


def _damaged_copy(stores, tmp_path: Path, damage: str) -> tuple[Path, list[Path]]:
    store = tmp_path / "store"
    shutil.copytree(stores[0], store)
    runs = sorted((store / "runs").iterdir())
    files = [run / relative for run, relative in zip(runs[: len(DAMAGED)], DAMAGED, strict=True)]  # the last run is unfinished
    files.append(next((runs[-1] / "checkpoints").glob("*.pt")))  # the interrupted run's only checkpoint
    for path in files:
        DAMAGE[damage](path)
    return store, files


def _invoke(*args: str):
    return CliRunner().invoke(app, list(args))


def _one_line_error(result) -> str:
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert "Traceback" not in result.output and len(lines) == 1 and lines[0].startswith("error:"), result.output
    return lines[0]


@pytest.mark.parametrize("damage", sorted(DAMAGE))
@pytest.mark.parametrize("command", ["eval", "export"])
def test_eval_and_export_refuse_what_they_need_and_name_what_they_do_not(stores, tmp_path, caplog, damage, command):
    store, files = _damaged_copy(stores, tmp_path, damage)
    for path in files[:7]:
        run = path.parent.parent if path.parent.name in ("train", "eval", "checkpoints") else path.parent
        caplog.clear()
        extra = ["--tests", str(TESTS)] if command == "eval" else ["--format", "onnx", "--out", str(tmp_path / "export" / run.name)]
        with caplog.at_level(logging.WARNING, logger="ddrive"):
            result = _invoke(command, run.name, "--store", str(store), *extra)
        if path.name in ("actor.safetensors", "run.json"):
            assert result.exit_code == 4, result.output
            assert str(path) in _one_line_error(result)
        else:
            assert result.exit_code == 0, result.output
            assert any(str(path) in message for message in caplog.messages), (path, caplog.messages)
            if command == "eval" and path.parent.name == "eval":
                assert not [p for p in store_problems(store) if str(run) in p]  # validation wrote it again


@pytest.mark.parametrize("damage", sorted(DAMAGE))
def test_report_names_every_damaged_file_and_leaves_out_unreadable_runs(stores, tmp_path, caplog, damage):
    store, files = _damaged_copy(stores, tmp_path, damage)
    with caplog.at_level(logging.WARNING, logger="ddrive"):
        result = _invoke("report", "--store", str(store), "--out", str(tmp_path / "report"), "--json")
    assert result.exit_code == 0, result.output
    for path in files:
        assert any(str(path) in message for message in caplog.messages), (path, caplog.messages)
    import json

    report = json.loads(result.stdout)
    assert report["runs"] == 5  # 7 validated, less the one without a readable record and the one without intact tests


@pytest.mark.parametrize("damage", sorted(DAMAGE))
def test_resumed_sweep_rebuilds_every_run(stores, tmp_path, caplog, damage):
    store, files = _damaged_copy(stores, tmp_path, damage)
    with caplog.at_level(logging.WARNING, logger="ddrive"):
        result = run_sweep(SPEC, Store(store), jobs=1, n_tests=TESTS, options=OPTIONS)
    assert result.counts == {"done": 8}
    for path in files:
        if not (damage == "delete" and path.name == "run.json"):  # a run without a record is simply trained
            assert any(str(path) in message for message in caplog.messages), (path, caplog.messages)
    clean = fingerprint(stores[1])
    clean[files[6].parent.parent.name]["checkpoints"] = []  # the finished run's damaged checkpoint is removed
    assert fingerprint(store) == clean
    expected = [] if damage == "delete" else [f"quarantined {store / 'quarantine'}"]
    assert store_problems(store) == [f"{e}/{p.name}" for e in expected for p in (store / "quarantine").iterdir()]
