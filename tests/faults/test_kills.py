"""SIGKILL ``ddrive train`` (with ``ddrive eval``) and ``ddrive sweep`` at 12 seeded moments each,
chosen among the moments an uninterrupted run writes checkpoints, Parquet, MCAP, the actor and
the run record, or has validated but written nothing yet. After every kill the same commands
run again must finish the work and leave exactly the store an uninterrupted run leaves."""

from __future__ import annotations

import numpy as np
import pytest
from fault_helpers import fingerprint, run_commands, store_problems, traced_points

pytestmark = pytest.mark.faults

KILLS = 12
"""Per command: every one of the 8 kinds of write at least once, then 4 more moments drawn."""
SEED = 20261213


def _train_commands(store) -> list[list[str]]:
    train = ["train", "--steps", "1700", "--checkpoint-every", "500", "--log-every", "1", "--cost", "c3", "--seed", "4", "--store", str(store), "--json"]
    return [train, ["eval", "latest", "--tests", "4", "--store", str(store), "--json"]]


def _sweep_commands(store) -> list[list[str]]:
    grid = ["--inputs", "U", "--costs", "c1,c8", "--noises", "gaussian,ou", "--deltas", "1.0", "--seeds", "1", "--steps", "1200"]
    return [["sweep", *grid, "--checkpoint-every", "400", "--log-every", "1", "--tests", "4", "--jobs", "1", "--store", str(store), "--json"]]


def _kill_moments(points: list[str], rng: np.random.Generator) -> list[tuple[str, int]]:
    """KILLS (point, occurrence) pairs, drawn kind by kind so that every kind of write is hit."""
    occurrences: dict[str, list[tuple[str, int]]] = {}
    seen: dict[str, int] = {}
    for name in points:
        seen[name] = seen.get(name, 0) + 1
        occurrences.setdefault(name.split(":")[0], []).append((name, seen[name]))
    kinds = sorted(occurrences)
    moments: list[tuple[str, int]] = []
    while len(moments) < KILLS:
        for kind in kinds:
            left = [m for m in occurrences[kind] if m not in moments]
            if left and len(moments) < KILLS:
                moments.append(left[rng.integers(len(left))])
    return moments


@pytest.mark.parametrize("commands", [_train_commands, _sweep_commands], ids=["train+eval", "sweep"])
def test_every_kill_is_recovered_with_nothing_lost(tmp_path, commands, capsys):
    clean = tmp_path / "clean"
    points = traced_points(commands(clean), tmp_path)
    reference = fingerprint(clean)
    assert store_problems(clean) == []
    moments = _kill_moments(points, np.random.default_rng(SEED))
    assert {m[0].split(":")[0] for m in moments} >= {"checkpoint", "run.json", "episodes.parquet", "episodes.mcap", "tests.parquet", "tests.mcap", "validation", "actor.safetensors"}
    killed = recovered = lost = 0
    failures = []
    for k, (name, occurrence) in enumerate(moments):
        store = tmp_path / f"kill-{k}"
        log = tmp_path / f"kill-{k}.log"
        code = run_commands(commands(store), log, faults=f"kill:{name}:{occurrence}")
        killed += code == -9
        if run_commands(commands(store), log) != 0:
            failures.append(f"{name}#{occurrence}: the rerun failed: {log.read_text()[-500:]}")
            continue
        recovered += 1
        problems = store_problems(store)
        if fingerprint(store) != reference:
            problems.append("the store differs from the uninterrupted one")
        if problems:
            lost += 1
            failures.append(f"{name}#{occurrence}: {problems}")
    with capsys.disabled():
        print(f"\n{commands.__name__[1:]}: kills tried {len(moments)}, killed {killed}, recovered {recovered}, data lost {lost}")
    assert failures == [] and killed == len(moments) == KILLS


@pytest.mark.parametrize("moment", ["actor.onnx:partial", "ddrive_actor.c:synced", "export.json:renamed"])
def test_a_killed_export_leaves_the_earlier_export_and_the_rerun_replaces_it(tmp_path, moment):
    store = tmp_path / "store"
    assert run_commands(_train_commands(store), tmp_path / "train.log") == 0
    out = tmp_path / "deploy"
    export = ["export", "latest", "--store", str(store), "--format", "all", "--out", str(out), "--json"]
    assert run_commands([[*export[:4], "--format", "onnx", *export[6:]]], tmp_path / "first.log") == 0
    earlier = {p.name: p.read_bytes() for p in out.iterdir()}
    assert run_commands([export], tmp_path / "killed.log", faults=f"kill:{moment}:1") == -9
    assert {p.name: p.read_bytes() for p in out.iterdir()} == earlier  # the kill touched nothing in place
    assert [p.name for p in tmp_path.glob(".deploy.tmp-*")]  # only a hidden staging folder is left
    assert run_commands([export], tmp_path / "rerun.log") == 0
    assert sorted(p.name for p in out.iterdir()) == ["actor.onnx", "actor.torchscript.pt", "c", "export.json"]
    assert not list(tmp_path.glob(".deploy.tmp-*")) and not list(tmp_path.glob(".deploy.old-*"))
