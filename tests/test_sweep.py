"""Sweeps: the grid and its shards, resume after SIGKILL, concurrent sweeps, the Ray backend."""

import contextlib
import hashlib
import itertools
import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from safetensors.numpy import load_file
from typer.testing import CliRunner

from ddrive.cli import app
from ddrive.errors import ConfigError
from ddrive.pipeline import TrainOptions
from ddrive.store.files import Store, read_run_json
from ddrive.sweep.grid import PAPER, SweepSpec, parse_shard, shard
from ddrive.sweep.runner import run_sweep

TINY = ["--inputs", "U,Omega", "--costs", "c1,c8", "--noises", "gaussian", "--deltas", "1.0", "--seeds", "1", "--steps", "2500", "--checkpoint-every", "500"]


def test_paper_preset_is_exactly_the_384_runs():
    configs = PAPER.configs()
    assert len(configs) == 384 and len({c.run_id for c in configs}) == 384
    combos = {(c.input_type.value, c.cost, c.noise.value, c.delta, c.seed) for c in configs}
    assert combos == {(i, f"c{k}", n, d, s) for i in ("U", "Omega") for k in range(1, 9) for n in ("gaussian", "ou") for d in (0.8, 1.0, 1.2) for s in range(4)}
    assert {c.steps for c in configs} == {160_000}


def test_cli_paper_flag_builds_the_paper_grid(monkeypatch, tmp_path):
    seen = {}

    def fake_run_sweep(spec, store, *args, **kwargs):
        seen["spec"] = spec
        from ddrive.sweep.runner import SweepResult

        return SweepResult("x", tmp_path / "x.json", [], 0.0, {})

    monkeypatch.setattr("ddrive.sweep.runner.run_sweep", fake_run_sweep)
    result = CliRunner().invoke(app, ["sweep", "--paper", "--steps", "10", "--store", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert seen["spec"].configs() == PAPER.configs()


def test_held_out_seeds_start_where_first_seed_says_and_older_sweeps_keep_their_ids(monkeypatch, tmp_path):
    from ddrive.sweep.grid import sweep_id

    spec = SweepSpec(inputs=("U",), costs=("c8",), noises=("gaussian",), deltas=(1.0,), seeds=3, first_seed=10)
    assert [c.seed for c in spec.configs()] == [10, 11, 12]
    assert sweep_id(PAPER, 0, 1) == "sweep-384runs-" + hashlib.sha256(json.dumps({
        "inputs": ["U", "Omega"], "costs": [f"c{k}" for k in range(1, 9)], "noises": ["gaussian", "ou"], "deltas": [0.8, 1.0, 1.2],
        "seeds": 4, "steps": 160_000, "profile": "bounded", "overrides": {}}, sort_keys=True).encode()).hexdigest()[:8]  # first_seed 0 adds no key
    assert sweep_id(spec, 0, 1) != sweep_id(SweepSpec(inputs=("U",), costs=("c8",), noises=("gaussian",), deltas=(1.0,), seeds=3), 0, 1)
    seen = {}

    def fake_run_sweep(spec, store, *args, **kwargs):
        from ddrive.sweep.runner import SweepResult

        seen["spec"] = spec
        return SweepResult("x", tmp_path / "x.json", [], 0.0, {})

    monkeypatch.setattr("ddrive.sweep.runner.run_sweep", fake_run_sweep)
    ran = CliRunner().invoke(app, ["sweep", "--inputs", "U", "--costs", "c8", "--noises", "gaussian", "--deltas", "1.0", "--seeds", "2", "--first-seed", "10", "--store", str(tmp_path)])
    assert ran.exit_code == 0, ran.output
    assert [c.seed for c in seen["spec"].configs()] == [10, 11]
    paper = CliRunner().invoke(app, ["sweep", "--paper", "--first-seed", "10", "--store", str(tmp_path)])
    assert paper.exit_code == 2 and "--paper is the paper's grid, seeds 0–3" in paper.stderr
    bad = CliRunner().invoke(app, ["sweep", "--first-seed", "-1", "--store", str(tmp_path)])
    assert bad.exit_code == 2 and "--first-seed must be a whole number from 0 to 1,000,000,000, got -1" in bad.stderr, bad.output


@pytest.mark.parametrize("count", [1, 2, 3, 5, 7, 384])
def test_shards_are_disjoint_and_cover_the_grid(count):
    configs = PAPER.configs()
    parts = [shard(configs, i, count) for i in range(count)]
    ids = [c.run_id for part in parts for c in part]
    assert sorted(ids) == sorted(c.run_id for c in configs) and len(ids) == len(set(ids))
    sizes = [len(p) for p in parts]
    assert max(sizes) - min(sizes) <= 1
    assert [c.run_id for c in shard(configs, 0, count)] == [c.run_id for c in parts[0]]  # deterministic


@pytest.mark.parametrize("text", ["3/3", "-1/2", "a/b", "1", "1/0"])
def test_bad_shards_are_refused(text):
    with pytest.raises(ConfigError, match="shard"):
        parse_shard(text)


def test_bad_axes_are_refused():
    with pytest.raises(ConfigError, match="unknown cost 'c9'"):
        SweepSpec(costs=("c1", "c9"))
    with pytest.raises(ConfigError, match="listed twice"):
        SweepSpec(deltas=(0.8, 0.8))
    assert SweepSpec(seeds=1041).size == 96 * 1041 <= 100_000  # the paper's axes with 1,041 seeds still fit
    with pytest.raises(ConfigError, match="the grid has 96,000,000,000 runs, more than 100,000"):
        SweepSpec(seeds=10**9)  # refused before the grid is built (it would not fit in memory)


def _sweep_command(store: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "ddrive", "sweep", *TINY, "--store", str(store), "--jobs", "2", "--json", *extra]


def _actors(store: Path) -> dict[str, dict]:
    return {p.name: load_file(p / "actor.safetensors") for p in sorted((store / "runs").iterdir())}


def _evals(store: Path) -> dict[str, dict]:
    return {p.name: read_run_json(p)["eval"] for p in sorted((store / "runs").iterdir())}


def _same_actors(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(all(np.array_equal(a[r][k], b[r][k]) for k in a[r]) for r in a)


@pytest.fixture(scope="module")
def clean_sweep(tmp_path_factory):
    store = tmp_path_factory.mktemp("clean")
    subprocess.run(_sweep_command(store), check=True, capture_output=True)
    return store


def test_sweep_resumes_after_sigkill_to_the_uninterrupted_results(tmp_path, clean_sweep):
    store = tmp_path / "killed"
    process = subprocess.Popen(_sweep_command(store), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    killed = False
    deadline = time.time() + 120
    while time.time() < deadline and process.poll() is None:
        steps = []
        for path in store.glob("runs/*/run.json"):
            with contextlib.suppress(ValueError, KeyError):
                steps.append(json.loads(path.read_text())["progress"]["step"])
        if len(steps) == 4 and min(steps) >= 500 and max(steps) >= 1000:  # every run has a checkpoint (both workers started)
            process.send_signal(signal.SIGKILL)
            killed = True
            break
        time.sleep(0.02)
    process.wait()
    assert killed
    time.sleep(0.5)  # the workers die with the sweep (PR_SET_PDEATHSIG)
    rerun = subprocess.run(_sweep_command(store), check=True, capture_output=True, text=True)
    summary = json.loads(rerun.stdout)
    assert summary["counts"] == {"done": 4}
    assert _same_actors(_actors(store), _actors(clean_sweep))
    assert _evals(store) == _evals(clean_sweep)
    for run in (store / "runs").iterdir():
        starts = [segment["from_step"] for segment in read_run_json(run)["history"]]
        assert starts[0] == 0 and all(b > a for a, b in itertools.pairwise(starts))  # resumed, never restarted
        assert not [p for p in run.rglob("*") if ".tmp-" in p.name]


def test_rerun_of_a_finished_sweep_trains_nothing(clean_sweep):
    before = {p.name: read_run_json(p)["history"] for p in (clean_sweep / "runs").iterdir()}
    rerun = subprocess.run(_sweep_command(clean_sweep), check=True, capture_output=True, text=True)
    assert json.loads(rerun.stdout)["counts"] == {"done": 4}
    assert {p.name: read_run_json(p)["history"] for p in (clean_sweep / "runs").iterdir()} == before


def test_two_concurrent_sweeps_train_every_run_once(tmp_path, clean_sweep):
    store = tmp_path / "shared"
    first = subprocess.Popen(_sweep_command(store), stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    overlap = [a if a != "c1,c8" else "c8" for a in _sweep_command(store)]  # a grid overlapping the first
    second = subprocess.Popen(overlap, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    out_first, out_second = first.communicate(timeout=300), second.communicate(timeout=300)
    assert first.returncode == 0 and second.returncode == 0
    assert json.loads(out_first[0])["counts"] == {"done": 4} and json.loads(out_second[0])["counts"] == {"done": 2}
    for run in (store / "runs").iterdir():
        assert len(read_run_json(run)["history"]) == 1  # trained exactly once
    assert _same_actors(_actors(store), _actors(clean_sweep))


def test_a_failed_run_is_recorded_and_the_sweep_goes_on(tmp_path):
    spec = SweepSpec(inputs=("U",), costs=("c1", "c2"), noises=("gaussian",), deltas=(1.0,), seeds=1, steps=300, profile="paper", overrides={"noise_sigma": 1e38})
    result = run_sweep(spec, Store(tmp_path), jobs=1, options=TrainOptions(checkpoint_every=100))
    assert result.counts == {"failed": 2}
    healthy = SweepSpec(inputs=("U",), costs=("c1",), noises=("gaussian",), deltas=(1.0,), seeds=1, steps=300)
    assert run_sweep(healthy, Store(tmp_path), jobs=1).counts == {"done": 1}


@pytest.mark.ray
def test_ray_backend_matches_the_local_backend(tmp_path, clean_sweep):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        result = CliRunner().invoke(app, ["sweep", *TINY, "--store", str(tmp_path), "--backend", "ray", "--json"])
    finally:
        ray.shutdown()
    assert result.exit_code == 0, result.output
    assert _same_actors(_actors(tmp_path), _actors(clean_sweep))
    assert _evals(tmp_path) == _evals(clean_sweep)


LONG = SweepSpec(inputs=("U", "Omega"), costs=("c1", "c8"), noises=("gaussian",), deltas=(1.0,), seeds=1, steps=8000)
"""Four runs long enough to lose a node in the middle of them."""


def _run_steps(store: Path) -> list[int]:
    steps = []
    for path in store.glob("runs/*/run.json"):
        with contextlib.suppress(ValueError, KeyError):
            steps.append(json.loads(path.read_text())["progress"]["step"])
    return steps


@pytest.mark.ray
def test_a_ray_sweep_that_loses_a_node_completes_with_every_run_trained_once(tmp_path):
    """Two nodes of one CPU: one chunk of two runs on each. The second node is killed once every run
    has a checkpoint; Ray runs its task again on the first node, which resumes those runs from their
    checkpoints. Every run ends as an uninterrupted sweep's, its history never restarting from 0."""
    ray = pytest.importorskip("ray")
    from ray.cluster_utils import Cluster

    clean = tmp_path / "clean"
    run_sweep(LONG, Store(clean), jobs=2, options=TrainOptions(checkpoint_every=500))
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
    doomed = cluster.add_node(num_cpus=1)
    cluster.wait_for_nodes()
    ray.init(address=cluster.address, include_dashboard=False, log_to_driver=False)
    store, snapshots, outcome = tmp_path / "cluster", [], {}

    def sweep() -> None:
        try:
            outcome["result"] = run_sweep(LONG, Store(store), options=TrainOptions(checkpoint_every=500), backend="ray", on_progress=snapshots.append)
        except BaseException as error:  # noqa: BLE001 - reported by the test below
            outcome["error"] = error

    try:
        thread = threading.Thread(target=sweep)
        thread.start()
        deadline, killed = time.time() + 180, False
        while time.time() < deadline and thread.is_alive():
            steps = _run_steps(store)
            if len(steps) == 4 and min(steps) >= 500:  # both tasks are training
                cluster.remove_node(doomed, allow_graceful=False)
                killed = True
                break
            time.sleep(0.02)
        thread.join(timeout=400)
        assert killed and not thread.is_alive()
        assert snapshots and max(s.run_steps_done for s in snapshots) > 0  # progress came back from the tasks
    finally:
        ray.shutdown()
        cluster.shutdown()
    if "error" in outcome or outcome["result"].counts != {"done": 4}:  # a rerun may be needed
        outcome["result"] = run_sweep(LONG, Store(store), jobs=1, options=TrainOptions(checkpoint_every=500))
    assert outcome["result"].counts == {"done": 4}
    assert _same_actors(_actors(store), _actors(clean)) and _evals(store) == _evals(clean)
    histories = [read_run_json(run)["history"] for run in (store / "runs").iterdir()]
    for history in histories:
        starts = [segment["from_step"] for segment in history]
        assert starts[0] == 0 and all(b > a for a, b in itertools.pairwise(starts))  # resumed, never trained again from 0
    assert any(len(history) > 1 for history in histories)  # the lost node's runs were resumed elsewhere


def test_the_ray_backend_sizes_its_chunks_from_the_cluster(monkeypatch, tmp_path):
    """Without --jobs, a Ray sweep makes one chunk per CPU of the cluster, not of this machine."""
    from ddrive.sweep import ray_backend

    seen = {}
    monkeypatch.setattr(ray_backend, "connect", lambda address: 16)
    monkeypatch.setattr(ray_backend, "run_chunks", lambda work, payload, address, tracker: seen.setdefault("chunks", len(payload)))
    monkeypatch.setattr("ddrive.sweep.runner.available_cores", lambda: 2)
    spec = SweepSpec(inputs=("U", "Omega"), costs=("c1", "c2", "c3", "c4", "c5", "c6", "c7", "c8"), noises=("gaussian",), deltas=(1.0,), seeds=2, steps=100)
    with contextlib.suppress(Exception):  # nothing was trained by the stub; the leftovers would train locally
        monkeypatch.setattr("ddrive.sweep.runner.work_chunk", lambda *a, **k: [])
        run_sweep(spec, Store(tmp_path), backend="ray")
    assert seen["chunks"] == 16


def test_the_default_jobs_follow_the_cpu_affinity_not_the_machine(monkeypatch):
    import os

    from ddrive.sweep import runner

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {3}, raising=False)
    monkeypatch.setattr(os, "cpu_count", lambda: 64)
    assert runner.available_cores() == 1
    monkeypatch.delattr(os, "sched_getaffinity")
    assert runner.available_cores() == 64
