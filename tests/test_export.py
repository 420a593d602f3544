"""Exports: parity in a fresh process for each format, metadata, the closed loop, bad input."""

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from typer.testing import CliRunner

from ddrive.cli import app
from ddrive.ddpg.config import TrainConfig
from ddrive.ddpg.policy import ActorPolicy
from ddrive.export.actor import parity_error, parity_states
from ddrive.export.c_format import CFLAGS, HARNESS
from ddrive.pipeline import TrainOptions, evaluate_run, load_actor, run_config, train
from ddrive.store import Store, read_run_json

runner = CliRunner()


@pytest.fixture(scope="module", params=["U", "Omega"])
def exported(request, tmp_path_factory):
    """A short trained, validated and exported run of each input type."""
    store = Store(tmp_path_factory.mktemp(f"export-{request.param}"))
    result = train(TrainConfig(input_type=request.param, steps=1200, seed=5), store, TrainOptions(checkpoint_every=10_000))
    evaluate_run(result.run_id, store)
    out = result.path / "export"
    cli = runner.invoke(app, ["export", result.run_id, "--store", str(store.root), "--format", "all", "--json"])
    assert cli.exit_code == 0, cli.output
    record = read_run_json(result.path)
    config = run_config(record, result.path)
    states = parity_states(2000, seed=1)
    reference = ActorPolicy(config, load_actor(result.path, record))(states.astype(float))
    return {"store": store, "run": result, "out": out, "report": json.loads(cli.stdout), "states": states, "reference": reference, "config": config}


def _fresh_process(code: str, states: np.ndarray) -> np.ndarray:
    """Run ``code`` in a new interpreter: it reads states from stdin and prints actions as JSON."""
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], input=json.dumps(states.tolist()), capture_output=True, text=True, check=True)
    return np.array(json.loads(out.stdout))


def test_onnx_parity_in_a_fresh_process_without_torch(exported):
    code = f"""
        import json, sys
        import numpy as np, onnxruntime as ort
        session = ort.InferenceSession({str(exported["out"] / "actor.onnx")!r}, providers=["CPUExecutionProvider"])
        states = np.array(json.load(sys.stdin), dtype=np.float32)
        print(json.dumps(session.run(["action"], {{"state": states}})[0].tolist()))
        assert "torch" not in sys.modules
    """
    actions = _fresh_process(code, exported["states"])
    assert parity_error(actions, exported["reference"]) <= 1e-5


def test_torchscript_parity_in_a_fresh_process(exported):
    code = f"""
        import json, sys, warnings
        import torch
        warnings.simplefilter("ignore")
        module = torch.jit.load({str(exported["out"] / "actor.torchscript.pt")!r})
        states = torch.tensor(json.load(sys.stdin), dtype=torch.float32)
        print(json.dumps(module(states).tolist()))
    """
    actions = _fresh_process(code, exported["states"])
    assert parity_error(actions, exported["reference"]) <= 1e-5


def test_c_compiles_warning_free_and_matches(exported, tmp_path):
    c_dir = exported["out"] / "c"
    (tmp_path / "harness.c").write_text(HARNESS)
    binary = tmp_path / "harness"
    subprocess.run(["gcc", *CFLAGS, f"-I{c_dir}", "-o", str(binary), str(tmp_path / "harness.c"), str(c_dir / "ddrive_actor.c"), "-lm"], check=True)
    text = "\n".join(" ".join(f"{v:.9g}" for v in s) for s in exported["states"])
    out = subprocess.run([str(binary)], input=text, capture_output=True, text=True, check=True).stdout
    actions = np.array([[float(v) for v in line.split()] for line in out.splitlines()])
    assert actions.shape == exported["reference"].shape
    assert np.max(np.abs(actions - exported["reference"]) / np.maximum(1, np.abs(exported["reference"]))) <= 1e-4  # vs the float32 torch actor
    source = (c_dir / "ddrive_actor.c").read_text()
    assert "static const float W0[" in source and "malloc" not in source
    assert "void ddrive_actor(const float state[3], float action[2])" in (c_dir / "ddrive_actor.h").read_text()


def test_onnx_metadata_and_checker(exported):
    import onnx

    model = onnx.load(str(exported["out"] / "actor.onnx"))
    onnx.checker.check_model(model, full_check=True)
    meta = {p.key: p.value for p in model.metadata_props}
    config = exported["config"]
    assert meta["run_id"] == exported["run"].run_id and meta["input_type"] == config.input_type.value
    assert json.loads(meta["action_units"]) == list(config.input_type.action_units)
    assert json.loads(meta["action_limits"]) == pytest.approx(list(config.robot.action_limits(config.input_type)))
    assert json.loads(meta["state_layout"]) == ["theta (rad)", "x (m)", "y (m)"]
    assert meta["ddrive_version"] and meta["recipe"] == config.recipe
    assert float(meta["control_period_s"]) == config.robot.dt * config.action_repeat
    assert model.graph.input[0].type.tensor_type.shape.dim[0].dim_param == "batch"
    assert not list((exported["out"]).glob("*.data"))  # self-contained: no external-data sidecar


def test_export_reports_parity_and_the_closed_loop(exported):
    report = exported["report"]
    assert set(report["files"]) == {"onnx", "torchscript", "c"} and report["states_checked"] >= 10_000
    assert all(error <= 1e-5 for error in report["parity_max_error"].values())
    loop = report["closed_loop"]
    assert loop["tests"] == 10 and loop["max_relative_difference"] <= 1e-6 and loop["same_success_and_escape"]


def test_exported_actions_respect_the_limits(exported):
    from ddrive.export.onnx_format import OnnxPolicy

    far = np.array([[3.0, 40.0, -40.0], [-3.0, -100.0, 100.0]], dtype=np.float32)
    actions = OnnxPolicy((exported["out"] / "actor.onnx").read_bytes())(far)
    limits = exported["config"].robot.action_limits(exported["config"].input_type)
    assert np.all(np.abs(actions) <= limits.astype(np.float32))  # the float32 limit


def test_bad_input(tmp_path, exported):
    store = str(exported["store"].root)
    unknown = runner.invoke(app, ["export", "nope", "--store", store])
    assert unknown.exit_code == 3 and "no run 'nope'" in unknown.stderr
    bad_format = runner.invoke(app, ["export", exported["run"].run_id, "--store", store, "--format", "tflite"])
    assert bad_format.exit_code == 2 and "unknown format 'tflite'" in bad_format.stderr
    blocker = tmp_path / "file"
    blocker.write_text("x")
    unwritable = runner.invoke(app, ["export", exported["run"].run_id, "--store", store, "--out", str(blocker / "out")])
    assert unwritable.exit_code == 2 and "cannot create the output folder" in unwritable.stderr
    failed = train(TrainConfig(steps=300, critic_lr=1e30, actor_lr=1e30), Store(tmp_path / "s"))
    no_actor = runner.invoke(app, ["export", failed.run_id, "--store", str(tmp_path / "s")])
    assert no_actor.exit_code == 3 and "has no trained actor to export: its status is failed" in no_actor.stderr
    for result in (unknown, bad_format, unwritable, no_actor):
        assert "Traceback" not in result.output and len(result.stderr.strip().splitlines()) == 1


def test_examples_run_against_the_export(exported, tmp_path):
    from pathlib import Path

    root = Path(__file__).parent.parent
    onnx_run = subprocess.run([sys.executable, str(root / "examples/onnx_control_loop.py"), str(exported["out"] / "actor.onnx")], capture_output=True, text=True)
    assert onnx_run.returncode == 0, onnx_run.stderr
    assert "steps, return" in onnx_run.stdout
    build = subprocess.run(["make", "-s", "-C", str(root / "examples/c_controller"), f"DDRIVE_C={exported['out'] / 'c'}", f"CONTROLLER={tmp_path / 'controller'}"], capture_output=True, text=True)
    assert build.returncode == 0, build.stderr
    run = subprocess.run([str(tmp_path / "controller"), "0.5", "-0.8", "0.6"], capture_output=True, text=True)
    assert "k=  0" in run.stdout and ("final distance" in run.stdout or "left the world" in run.stdout)
