"""Nothing in the store is unpickled: a malicious pickle planted where an actor or a checkpoint
should be, with its checksum updated to match, is refused and never executed."""

from __future__ import annotations

import hashlib
import io
import json
import logging
import pickle

import numpy as np
import pytest
import torch
from safetensors.numpy import load_file
from typer.testing import CliRunner

from ddrive import faults
from ddrive.cli import app
from ddrive.errors import WriteError
from ddrive.learn.config import TrainConfig
from ddrive.pipeline import TrainOptions, train
from ddrive.store.files import Store, read_run_json, write_run_json

pytestmark = pytest.mark.faults

CONFIG = TrainConfig(steps=600, seed=5, cost="c6")
OPTIONS = TrainOptions(checkpoint_every=300, log_every=1)


class Payload:
    """Unpickling this creates the marker file: proof that the pickle ran."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _plant(folder, relative, data: bytes, checkpoint: bool) -> None:
    (folder / relative).write_bytes(data)
    record = json.loads((folder / "run.json").read_text())
    digest = hashlib.sha256(data).hexdigest()
    if checkpoint:
        record["progress"]["checkpoint"]["sha256"] = digest
    else:
        record["artifacts"][relative] = {"sha256": digest, "bytes": len(data)}
    write_run_json(folder, record)  # an attacker who can write files can recompute every checksum


def test_a_pickle_planted_as_the_actor_is_refused(tmp_path):
    marker = tmp_path / "pwned"
    result = train(CONFIG, Store(tmp_path / "store"), OPTIONS)
    _plant(result.path, "actor.safetensors", pickle.dumps(Payload(marker)), checkpoint=False)
    for command in (["eval", result.run_id], ["export", result.run_id, "--format", "onnx", "--out", str(tmp_path / "x")]):
        outcome = CliRunner().invoke(app, [*command, "--store", str(tmp_path / "store")])
        assert outcome.exit_code == 4 and "actor.safetensors" in outcome.output and "Traceback" not in outcome.output, outcome.output
    assert not marker.exists()


def test_a_pickle_planted_as_the_checkpoint_is_refused_and_the_run_retrained(tmp_path, monkeypatch, caplog):
    marker = tmp_path / "pwned"
    store = Store(tmp_path / "store")
    monkeypatch.setenv(faults.ENV, "enospc:actor.safetensors:partial:1")  # stop after the last checkpoint
    faults._hits.clear()
    with pytest.raises(WriteError):
        train(CONFIG, store, OPTIONS)
    monkeypatch.delenv(faults.ENV)
    folder = store.run_dir(CONFIG.run_id)
    entry = read_run_json(folder)["progress"]["checkpoint"]
    buffer = io.BytesIO()
    torch.save(Payload(marker), buffer)
    _plant(folder, entry["file"], buffer.getvalue(), checkpoint=True)
    with caplog.at_level(logging.WARNING, logger="ddrive"):
        resumed = train(CONFIG, store, OPTIONS)
    assert not marker.exists()
    assert resumed.status == "done" and resumed.resumed_from is None  # trained again from step 0
    assert any("cannot be loaded" in m and entry["file"] in m for m in caplog.messages), caplog.messages
    clean = train(CONFIG, Store(tmp_path / "clean"), OPTIONS)
    a, b = load_file(resumed.path / "actor.safetensors"), load_file(clean.path / "actor.safetensors")
    assert all(np.array_equal(a[k], b[k]) for k in b)
