"""``ddrive eval --model``: an exported actor tested as its run is, in onnxruntime, with its
control period and its last actions fed back; models that are not ddrive actors are refused."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from ddrive.cli import app

pytest.importorskip("onnxruntime", reason="evaluating a model needs onnxruntime: pip install 'ddrive[export]' (.ci/run installs it)")
onnx = pytest.importorskip("onnx", reason="the export extra: pip install 'ddrive[export]'")

runner = CliRunner()


def _json(*args: str) -> dict:
    result = runner.invoke(app, [*args, "--json"])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """A run that holds its actions for 25 ms, sees its last 2 actions and trained under latency, and its ONNX export."""
    root = tmp_path_factory.mktemp("model")
    store = str(root / "store")
    run = _json("train", "--steps", "1500", "--action-repeat", "5", "--last-actions", "2", "--latency-max", "0.05", "--delta", "1.0", "--store", store)["run_id"]
    _json("export", run, "--store", store, "--out", str(root / "export"))
    return root, store, run, root / "export" / "actor.onnx"


def test_a_model_is_validated_as_its_run_is(exported):
    _, store, run, model = exported
    ours = _json("eval", "--model", str(model), "--delta", "1.0", "--tests", "20")
    theirs = _json("eval", run, "--store", store, "--tests", "20")
    assert ours["run_id"] == "model:actor.onnx"
    for a, b in zip(ours["tests"], theirs["tests"], strict=True):  # the same start states: each test ends as the run's
        assert a["N"] == b["N"] and a["success"] == b["success"]
        assert a["J_xy"] == pytest.approx(b["J_xy"], rel=5e-3) and a["J_a"] == pytest.approx(b["J_a"], rel=5e-3)  # float32 rounding, amplified over 160 periods


def test_a_models_suite_is_its_runs_suite(exported):
    _, store, run, model = exported
    args = ["--suite", "robustness", "--scenario", "latency-50ms", "--scenario", "obs-noise-1cm-1deg", "--tests", "40"]
    ours = _json("eval", "--model", str(model), "--delta", "1.0", *args)
    theirs = _json("eval", run, "--store", store, *args)
    for a, b in zip(ours["scenarios"], theirs["scenarios"], strict=True):  # the same starts, noise and latency
        assert a["scenario"] == b["scenario"] and a["success_rate"] == b["success_rate"] and a["escape_rate"] == b["escape_rate"]
        assert a["mean_J_xy"] == pytest.approx(b["mean_J_xy"], rel=5e-3)


def test_what_is_not_a_ddrive_actor_model_is_refused(exported, tmp_path):
    root, _, _, model = exported
    proto = onnx.load(str(model))

    def variant(name, change):
        copy = onnx.ModelProto()
        copy.CopyFrom(proto)
        change(copy)
        path = tmp_path / name
        path.write_bytes(copy.SerializeToString())
        return path

    def drop(key):
        return lambda m: [m.metadata_props.remove(p) for p in list(m.metadata_props) if p.key == key]

    def set_meta(key, value):
        return lambda m: next(p for p in m.metadata_props if p.key == key).__setattr__("value", value)

    def rename_output(m):  # a valid graph whose output is not ddrive's 'action'
        for node in m.graph.node:
            node.output[:] = ["y" if o == "action" else o for o in node.output]
        m.graph.output[0].name = "y"

    def fixed_batch(m):  # torch.onnx.export without dynamic_axes: a batch of exactly 1
        m.graph.input[0].type.tensor_type.shape.dim[0].dim_value = 1

    def external(m):
        m.graph.initializer[0].data_location = onnx.TensorProto.EXTERNAL

    cases = [
        (variant("no-period.onnx", drop("control_period_s")), 2, "lacks control_period_s"),
        (variant("other-robot.onnx", set_meta("robot", json.dumps({"wheel_radius_m": 0.05, "half_track_m": 0.033, "dt_s": 0.005}))), 2, "wheel_radius_m"),
        (variant("limits.onnx", set_meta("action_limits", "[1.0, 1.0]")), 2, "action limits"),
        (variant("last.onnx", set_meta("last_actions", "1")), 2, "with 1 last actions is one float32 input of [batch, 5]"),
        (variant("external.onnx", external), 4, "external files"),
        (variant("period.onnx", set_meta("control_period_s", "inf")), 2, "is not a positive number"),
        (variant("output.onnx", rename_output), 2, "no float32 output 'action'"),
        (variant("spawn.onnx", lambda m: m.metadata_props.add(key="spawn", value="square")), 2, "spawn"),
        (variant("batch.onnx", fixed_batch), 2, "its batch size free"),
    ]
    not_onnx = tmp_path / "text.onnx"
    not_onnx.write_text("not a model")
    cases.append((not_onnx, 4, "is not an ONNX model"))
    for path, code, text in cases:
        result = runner.invoke(app, ["eval", "--model", str(path)])
        assert result.exit_code == code and text in result.output and "Traceback" not in result.output, (path.name, result.exit_code, result.output)


def test_model_and_runs_are_one_or_the_other(exported):
    _, store, run, model = exported
    result = runner.invoke(app, ["eval", run, "--model", str(model), "--store", store])
    assert result.exit_code == 2 and "one of them" in result.output
    assert np.isfinite(_json("eval", "--model", str(model))["means"]["mean_J_xy"])


def test_a_disk_spawn_run_is_validated_from_its_own_starts(tmp_path):
    store = str(tmp_path / "store")
    run = _json("train", "--steps", "300", "--spawn", "disk", "--store", store)["run_id"]
    _json("export", run, "--store", store, "--out", str(tmp_path / "export"))
    model = tmp_path / "export" / "actor.onnx"
    assert {p.key: p.value for p in onnx.load(str(model)).metadata_props}["spawn"] == "disk"
    ours, theirs = _json("eval", "--model", str(model)), _json("eval", run, "--store", store)
    assert [(t["start_x"], t["start_y"]) for t in ours["tests"]] == [(t["start_x"], t["start_y"]) for t in theirs["tests"]]
