"""A full disk: writes fail with ENOSPC. The command stops with a one-line error naming the
file, the last good checkpoint stays recorded and verifiable, nothing partial is left, and
the same command resumes once there is space again."""

from __future__ import annotations

import pytest
from fault_helpers import fingerprint, run_commands, store_problems

from ddrive.store.files import Store, read_run_json

pytestmark = pytest.mark.faults

TRAIN = ["train", "--steps", "1500", "--checkpoint-every", "500", "--log-every", "1", "--cost", "c2", "--seed", "3", "--json"]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    store = tmp_path_factory.mktemp("reference")
    assert run_commands([[*TRAIN, "--store", str(store)]], store / "log.txt") == 0
    return fingerprint(store)


@pytest.mark.parametrize(
    "point, last_checkpoint",
    [("checkpoint:partial:2", 500), ("checkpoint:synced:3", 1000), ("run.json:partial:4", 1000), ("episodes.parquet:partial:1", 1500), ("episodes.mcap:synced:1", 1500)],
)
def test_train_on_a_full_disk_stops_cleanly_and_resumes(tmp_path, reference, point, last_checkpoint):
    store = tmp_path / "store"
    log = tmp_path / "log.txt"
    assert run_commands([[*TRAIN, "--store", str(store)]], log, faults=f"enospc:{point}") == 8
    lines = [line for line in log.read_text().splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and "No space left on device" in lines[0] and "cannot write" in lines[0], log.read_text()
    assert "Traceback" not in log.read_text()
    folder = next((store / "runs").iterdir())
    record = read_run_json(folder)
    assert record["status"] == "running" and record["progress"]["checkpoint"]["step"] == last_checkpoint
    assert store_problems(store) == []  # the recorded checkpoint verifies, no temporary file is left
    assert run_commands([[*TRAIN, "--store", str(store)]], log) == 0
    assert fingerprint(store) == reference and store_problems(store) == []


def test_sweep_on_a_full_disk_stops_cleanly_and_resumes(tmp_path):
    grid = ["sweep", "--inputs", "U", "--costs", "c1,c4", "--noises", "gaussian", "--deltas", "0.8", "--seeds", "1", "--steps", "1000", "--checkpoint-every", "500", "--tests", "3", "--jobs", "1", "--json"]
    clean, store, log = tmp_path / "clean", tmp_path / "store", tmp_path / "log.txt"
    assert run_commands([[*grid, "--store", str(clean)]], log) == 0
    assert run_commands([[*grid, "--store", str(store)]], log, faults="enospc:tests.parquet:partial:1") == 8
    assert [line for line in log.read_text().splitlines() if line.startswith("error:")][-1].count("No space left on device") == 1
    assert store_problems(store) == []
    assert {read_run_json(f)["status"] for f in (store / "runs").iterdir()} == {"done"}  # trained; validation was cut short
    assert run_commands([[*grid, "--store", str(store)]], log) == 0
    assert fingerprint(store) == fingerprint(clean) and store_problems(store) == []
    assert Store(store).run_ids() == Store(clean).run_ids()
