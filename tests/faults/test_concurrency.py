"""Three sweeps started at once on one store, with overlapping grids: every run is trained
exactly once, every sweep ends with all of its runs done, and the store verifies."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from fault_helpers import store_problems

from ddrive.store.files import read_run_json

pytestmark = pytest.mark.faults

GRIDS = [("c1", "c2"), ("c2", "c3"), ("c1", "c3")]


def _command(store, costs) -> list[str]:
    grid = ["--inputs", "U", "--costs", ",".join(costs), "--noises", "gaussian", "--deltas", "1.0", "--seeds", "1", "--steps", "1000"]
    return [sys.executable, "-m", "ddrive", "sweep", *grid, "--checkpoint-every", "400", "--tests", "3", "--jobs", "1", "--store", str(store), "--json"]


def test_three_concurrent_overlapping_sweeps_train_every_run_once(tmp_path):
    store = tmp_path / "shared"
    sweeps = [subprocess.Popen(_command(store, costs), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for costs in GRIDS]
    outputs = [p.communicate(timeout=600) for p in sweeps]
    for p, (out, err) in zip(sweeps, outputs, strict=True):
        assert p.returncode == 0, err
        assert json.loads(out)["counts"] == {"done": 2}
    runs = sorted((store / "runs").iterdir())
    assert len(runs) == 3  # each cost once
    for run in runs:
        record = read_run_json(run)
        assert record["status"] == "done" and len(record["history"]) == 1, record["history"]  # trained once, never resumed
    assert store_problems(store) == []
    records = sorted((store / "sweeps").glob("*.json"))
    assert len(records) == 3 and all(r["status"] == "done" for path in records for r in json.loads(path.read_text())["runs"])
