"""Exports: parity in a fresh process for each format, any heading, metadata, the closed-loop
replay, atomic and refused exports, a policy whose closed loop amplifies rounding, bad input."""

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from typer.testing import CliRunner

from ddrive.cli import app
from ddrive.export.actor import DeployableActor, allowance_used, allowed_error, parity_error, parity_states, reference_float64
from ddrive.export.c_format import CFLAGS, HARNESS
from ddrive.learn.config import TrainConfig
from ddrive.learn.policy import ActorPolicy
from ddrive.pipeline import TrainOptions, evaluate_run, load_actor, train
from ddrive.store.files import Store
from ddrive.store.record import RunRecord

runner = CliRunner()


@pytest.fixture(scope="module", params=["U", "Omega"])
def exported(request, tmp_path_factory):
    """A short trained, validated and exported run of each input type."""
    store = Store(tmp_path_factory.mktemp(f"export-{request.param}"))
    result = train(TrainConfig(input_type=request.param, steps=1200, seed=5), store, TrainOptions(checkpoint_every=10_000))
    evaluate_run(result.run_id, store)
    out = store.root / "exports" / result.run_id  # the default folder, named after the run
    cli = runner.invoke(app, ["export", result.run_id, "--store", str(store.root), "--format", "all", "--json"])
    assert cli.exit_code == 0, cli.output
    record = RunRecord.read(result.path)
    config = record.train_config
    states = parity_states(2000, seed=1)
    actor = DeployableActor.from_arrays(result.run_id, config, load_actor(result.path, record))
    exact = reference_float64(actor, states)  # the exact actor, and what each format may differ from it
    return {
        "store": store, "run": result, "out": out, "report": json.loads(cli.stdout), "states": states, "config": config,
        "exact": exact, "allowed": allowed_error(actor, states, exact),
    }


def _fresh_process(code: str, states: np.ndarray) -> np.ndarray:
    """Run ``code`` in a new interpreter: it reads states from stdin and prints actions as JSON."""
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], input=json.dumps(states.tolist()), capture_output=True, text=True, check=True)
    return np.array(json.loads(out.stdout))


def _within_the_allowance(actions: np.ndarray, exported) -> bool:
    """What the export promises of every format: within ``allowed_error`` of the exact actor, on
    every state and component. Not a fixed distance to the torch actor: where the network cancels
    large terms, two correct float32 evaluations differ by more than 1e-5. (On an AVX2 CPU, MKL
    computes torch's 16→2 output layer without fused multiply-adds and onnxruntime with them; on
    the Ω run here the two are then 1.2e-5 apart, at a state whose float32 bound is 5.3e-4.)"""
    assert actions.shape == exported["exact"].shape
    return allowance_used(actions, exported["exact"], exported["allowed"]) <= 1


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
    assert _within_the_allowance(actions, exported)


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
    assert _within_the_allowance(actions, exported)


def test_c_compiles_warning_free_and_matches(exported, tmp_path):
    c_dir = exported["out"] / "c"
    (tmp_path / "harness.c").write_text(HARNESS)
    binary = tmp_path / "harness"
    subprocess.run(["gcc", *CFLAGS, f"-I{c_dir}", "-o", str(binary), str(tmp_path / "harness.c"), str(c_dir / "ddrive_actor.c"), "-lm"], check=True)
    text = "\n".join(" ".join(f"{v:.9g}" for v in s) for s in exported["states"])
    out = subprocess.run([str(binary)], input=text, capture_output=True, text=True, check=True).stdout
    actions = np.array([[float(v) for v in line.split()] for line in out.splitlines()])
    assert _within_the_allowance(actions, exported)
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
    assert model.producer_name == "ddrive" and model.model_version == 2
    for words in ("theta (rad)", "any real angle", "wrapped to [-pi, pi)", "x (m)", "action", "rad/s", f"every {config.robot.dt * config.action_repeat:g} s"):
        assert words in model.doc_string
    verification = json.loads(meta["verification"])
    assert verification["passed"] and verification["parity"]["own_closed_loop"]["states"] > 0


def test_export_reports_parity_and_the_closed_loop_in_json_and_in_the_manifest(exported):
    import hashlib

    report = exported["report"]
    assert set(report["files"]) == {"onnx", "torchscript", "c"} and report["states_checked"] >= 70_000
    assert report["out"] == str(exported["out"]) and report["matches_ddrive_eval"] is True
    for fmt, check in report["checks"].items():
        assert check["passed"] and set(check["parity"]) == {"grid", "headings", "validation", "own_closed_loop"}
        assert all(p["allowance_used"] <= 1 and p["states"] > 0 for p in check["parity"].values()), fmt
        loop = check["closed_loop"]
        assert loop["tests"] == 10 and len(loop["per_test"]) == 10 and loop["max_position_gap_m"] >= 0
        assert loop["same_outcome_tests"] + len(loop["outcome_differences"]) == 10
    for fmt, check in report["checks"].items():  # the figure reported per format: the distance to torch on the set that used most of its allowance
        worst = max(check["parity"].values(), key=lambda p: p["allowance_used"])
        assert report["parity_max_error"][fmt] == worst["max_error_vs_torch"], fmt
    assert all(p["allowance_used"] <= 1 for p in report["torch_parity"].values())  # the torch actor obeys the bound itself
    manifest = json.loads((exported["out"] / "export.json").read_text())
    assert manifest["checks"] == report["checks"] and manifest["torch_one_ulp"] == report["torch_one_ulp"]
    for relative, entry in manifest["files"].items():
        assert hashlib.sha256((exported["out"] / relative).read_bytes()).hexdigest() == entry["sha256"]
    assert sorted(manifest["files"]) == ["actor.onnx", "actor.torchscript.pt", "c/ddrive_actor.c", "c/ddrive_actor.h"]
    assert not [p for p in exported["out"].parent.iterdir() if p.name.startswith(".") and not p.name.endswith(".lock")]  # no staging left


def test_every_format_takes_any_real_heading(exported, tmp_path):
    """θ, θ ± 2π and θ + 4π are one heading: each format wraps it itself, as a robot's odometry yaw is not wrapped."""
    import math

    from ddrive.export.c_format import CPolicy
    from ddrive.export.onnx_format import OnnxPolicy
    from ddrive.export.torchscript_format import TorchScriptPolicy

    c_dir = exported["out"] / "c"
    base = parity_states(400, seed=3)[:200]
    with CPolicy({p.name: p.read_text() for p in c_dir.iterdir()}) as c_policy:
        policies = {
            "onnx": OnnxPolicy((exported["out"] / "actor.onnx").read_bytes()),
            "torchscript": TorchScriptPolicy((exported["out"] / "actor.torchscript.pt").read_bytes()),
            "c": c_policy,
        }
        for name, policy in policies.items():
            wrapped = policy(base)
            for turns in (1, -1, 2):
                turned = base.astype(np.float64).copy()
                turned[:, 0] += 2 * math.pi * turns
                assert parity_error(policy(turned.astype(np.float32)), wrapped) <= 1e-5, (name, turns)
            odometry = np.array([[10.0, 0.3, -0.2]], dtype=np.float32)
            folded = np.array([[10.0 - 4 * math.pi, 0.3, -0.2]], dtype=np.float32)
            assert parity_error(policy(odometry), policy(folded)) <= 1e-5, name


def test_exported_actions_respect_the_limits(exported):
    from ddrive.export.onnx_format import OnnxPolicy

    far = np.array([[3.0, 40.0, -40.0], [-3.0, -100.0, 100.0]], dtype=np.float32)
    actions = OnnxPolicy((exported["out"] / "actor.onnx").read_bytes())(far)
    limits = exported["config"].robot.action_limits(exported["config"].input_type)
    assert np.all(np.abs(actions) <= limits.astype(np.float32))  # the float32 limit


def test_a_refused_export_writes_nothing_and_exits_7(exported, tmp_path, monkeypatch):
    """A model that differs from the actor (here a bias moved by 1e-3) is refused, whatever the
    format; the output folder, new or an earlier export, is left exactly as it was."""
    from ddrive.export import onnx_format

    store, run_id = str(exported["store"].root), exported["run"].run_id
    earlier = tmp_path / "earlier"
    assert runner.invoke(app, ["export", run_id, "--store", store, "--format", "c", "--out", str(earlier)]).exit_code == 0
    before = {p.relative_to(earlier): p.read_bytes() for p in earlier.rglob("*") if p.is_file()}
    original = onnx_format.build_model

    def off_by_a_little(actor, extra_metadata=None):
        weights = [(w, b) for w, b in actor.weights]
        w, b = weights[-1]
        weights[-1] = (w, b + np.float32(1e-3))
        return original(type(actor)(actor.run_id, actor.config, weights, actor.bounded, actor.limits), extra_metadata)

    monkeypatch.setattr(onnx_format, "build_model", off_by_a_little)
    for out in (tmp_path / "new", earlier):
        result = runner.invoke(app, ["export", run_id, "--store", store, "--format", "all", "--out", str(out)])
        assert result.exit_code == 7, result.output
        assert "the ONNX export of run" in result.stderr and "nothing was written" in result.stderr
        assert len(result.stderr.strip().splitlines()) == 1 and "Traceback" not in result.output
    assert not (tmp_path / "new").exists()
    assert {p.relative_to(earlier): p.read_bytes() for p in earlier.rglob("*") if p.is_file()} == before
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == [".earlier.lock", ".new.lock"]


def test_a_folder_that_is_not_an_export_is_never_replaced(exported, tmp_path):
    mine = tmp_path / "deploy"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    result = runner.invoke(app, ["export", exported["run"].run_id, "--store", str(exported["store"].root), "--out", str(mine)])
    assert result.exit_code == 2 and "exists and is not a ddrive export" in result.stderr
    assert [p.name for p in mine.iterdir()] == ["notes.txt"]


def test_latest_says_which_run_it_took(exported, tmp_path):
    result = runner.invoke(app, ["export", "latest", "--store", str(exported["store"].root), "--format", "onnx", "--out", str(tmp_path / "x")])
    assert result.exit_code == 0, result.output
    assert f"latest is run {exported['run'].run_id}" in result.stderr
    assert f"→ {tmp_path / 'x'}" in "".join(result.stderr.split("\n"))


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


def _linear_feedback_actor(gain: np.ndarray) -> dict[str, np.ndarray]:
    """A 3-16-16-16-2 ReLU actor that computes z = gain · [θ, x, y] exactly: relu(q) and relu(−q)
    pass through the hidden layers and are recombined in the output layer."""
    w0 = np.zeros((3, 16), np.float32)
    w3 = np.zeros((16, 2), np.float32)
    for i in range(3):
        w0[i, 2 * i], w0[i, 2 * i + 1] = 1, -1
        w3[2 * i], w3[2 * i + 1] = gain[:, i], -gain[:, i]
    pass_through = np.diag((np.arange(16) < 6).astype(np.float32))
    zeros = [np.zeros(n, np.float32) for n in (16, 16, 16, 2)]
    return {"l0.weight": w0, "l1.weight": pass_through, "l2.weight": pass_through.copy(), "l3.weight": w3} | {f"l{i}.bias": z for i, z in enumerate(zeros)}


def test_a_policy_that_keeps_correcting_exports_though_its_closed_loop_amplifies_rounding(tmp_path):
    """ω = π·tanh(−160θ − 320y), v = tanh(−100x): with ΔT = 5 ms the heading loop's gain
    π·160·ΔT ≈ 2.5 exceeds 2, so near its set point the policy corrects every step and a float32
    ulp grows into a different trajectory, as in the recommended recipe's full-length runs. The old
    check (indicators within 1e-6 of the torch actor's) refused such models; the export must pass
    them, and say how far the trajectories drift and that the torch actor drifts as far from itself."""
    from ddrive.evaluate.indicators import INDICATORS, validate
    from ddrive.export.onnx_format import OnnxPolicy
    from ddrive.pipeline import ACTOR_FILE, actor_bytes
    from ddrive.store.artifacts import write_artifact

    store = Store(tmp_path / "store")
    config = TrainConfig(steps=150, delta=1.0)
    run = train(config, store)
    arrays = _linear_feedback_actor(np.array([[-160.0, 0.0, -320.0], [0.0, -100.0, 0.0]]))
    record = RunRecord.read(run.path)
    write_artifact(run.path, record, ACTOR_FILE, actor_bytes(config, arrays))
    record.write(run.path)
    evaluate_run(run.run_id, store)
    cli = runner.invoke(app, ["export", run.run_id, "--store", str(store.root), "--format", "onnx", "--json"])
    assert cli.exit_code == 0, cli.output
    report = json.loads(cli.stdout)
    onnx = OnnxPolicy((store.root / "exports" / run.run_id / "actor.onnx").read_bytes())
    by_onnx, by_torch = validate(onnx, config.robot_spec), validate(ActorPolicy(config, arrays), config.robot_spec)
    old = max(float(np.max(np.abs(by_onnx.indicators[n] - by_torch.indicators[n]) / np.abs(by_torch.indicators[n]))) for n in INDICATORS)
    assert old > 1e-4  # the old check's figure: far above its 1e-6, so it would have refused this model
    loop = report["checks"]["onnx"]["closed_loop"]
    assert loop["max_heading_gap_rad"] > 1e-3 and loop["max_position_gap_m"] > 1e-6 and loop["identical_tests"] < 10
    assert report["checks"]["onnx"]["parity"]["own_closed_loop"]["allowance_used"] <= 1  # every action that drove its loop is within the allowance ...
    assert loop["outcome_differences_cause"] in (None, "amplification")  # ... so a different outcome is the amplification's
    assert report["torch_one_ulp"]["max_heading_gap_rad"] > 1e-3  # the torch actor itself, moved by one ulp, drifts as far


def _float32_forward(actor, states: np.ndarray, order: str) -> np.ndarray:
    """The actor in float32 NumPy, each dot product summed in the given order: another float32
    implementation of the same weights, independent of torch and of every runtime."""
    from ddrive.export.actor import wrap_heading

    h = wrap_heading(states)
    for i, (w, b) in enumerate(actor.weights):
        products = h[:, :, None] * w[None, :, :]  # (n, in, out), each product rounded to float32
        if order == "reversed":
            products = products[:, ::-1]
        z = np.zeros((len(h), w.shape[1]), np.float32) + b
        if order == "pairwise":
            z = z + products.sum(axis=1, dtype=np.float32)
        else:
            for k in range(products.shape[1]):
                z = z + products[:, k]
        h = np.maximum(z, np.float32(0)) if i < len(actor.weights) - 1 else z
    return (actor.limits * np.tanh(h)).astype(np.float64) if actor.bounded else h.astype(np.float64)


def test_the_float32_rounding_bound_holds_for_any_summation_order_and_catches_a_changed_weight(exported):
    from ddrive.export.actor import DeployableActor, allowance_used, allowed_error, reference_float64, rounding_bound

    config = exported["config"]
    arrays = load_actor(exported["run"].path, RunRecord.read(exported["run"].path))
    actor = DeployableActor.from_arrays(exported["run"].run_id, config, arrays)
    states = parity_states(4000, seed=7)
    exact = reference_float64(actor, states)
    bound = rounding_bound(actor, states)
    for order in ("sequential", "reversed", "pairwise"):
        assert np.all(np.abs(_float32_forward(actor, states, order) - exact) <= bound), order
    assert np.all(np.abs(ActorPolicy(config, arrays)(states.astype(float)) - exact) <= bound)
    weights = [(w.copy(), b.copy()) for w, b in actor.weights]
    weights[1][0][:] *= np.float32(1.001)  # a hidden layer's weights off by 0.1 %
    changed = DeployableActor(actor.run_id, config, weights, actor.bounded, actor.limits)
    assert allowance_used(reference_float64(changed, states), exact, allowed_error(actor, states, exact)) > 1


def test_c_comment_text_and_c_string_literal(tmp_path):
    """Record text reaches the C only escaped: ordinary text is unchanged, hostile text can end
    no comment and no string, and a string literal holds exactly the text's UTF-8."""
    from ddrive.export.c_format import c_comment_text, c_string_literal

    ordinary = ["U-c8-gaussian-d0.8-s0-1a2b3c4d", "parking_relnoise_td3-Omega-c8-ou-d1.2-s3+x", '["rad/s", "m/s"]', "turtlebot3-burger", "[3.1415927410125732, null]"]
    for text in ordinary:
        assert c_comment_text(text) == text
    assert c_string_literal("turtlebot3-burger") == '"turtlebot3-burger"'
    hostile = ["a*/b", "a/*b", "*/*/", "//**//", "/*/", "x\ny", "x\r\n#define A 1", "\x00\x1b[31m", "ω θ €", "??/", "???=", "a\\", 'q"uote', "\ud800", "*" * 5 + "/" * 5]
    for text in hostile:
        safe = c_comment_text(text)
        assert "*/" not in safe and "/*" not in safe and "??" not in safe and "\\" not in safe
        assert all(" " <= ch <= "~" for ch in safe) and len(safe) == len(text), safe
    program = ["#include <stdio.h>", "int main(void)", "{"]
    for text in hostile + ordinary:  # each in a comment and as a literal; 0xff (never in UTF-8) after each
        literal = c_string_literal(text)
        program += [f"    /* {c_comment_text(text)} */", f"    fwrite({literal}, 1, sizeof {literal} - 1, stdout);", "    putchar(255);"]
    program += ["    return 0;", "}"]
    (tmp_path / "t.c").write_text("\n".join(program) + "\n")
    subprocess.run(["gcc", *CFLAGS, "-o", str(tmp_path / "t"), str(tmp_path / "t.c")], check=True, capture_output=True)
    out = subprocess.run([str(tmp_path / "t")], capture_output=True, check=True).stdout
    assert out == b"".join(text.encode("utf-8", "surrogatepass") + b"\xff" for text in hostile + ordinary)


def test_the_c_check_gives_the_bits_of_the_compiled_export(exported, tmp_path):
    """The check's child process returns exactly what the exported C computes (the text harness
    prints 9 significant digits: every float32 exactly)."""
    from ddrive.export.c_format import CPolicy

    c_dir = exported["out"] / "c"
    (tmp_path / "harness.c").write_text(HARNESS)
    binary = tmp_path / "harness"
    subprocess.run(["gcc", *CFLAGS, f"-I{c_dir}", "-o", str(binary), str(tmp_path / "harness.c"), str(c_dir / "ddrive_actor.c"), "-lm"], check=True)
    states = parity_states(3000, seed=9)
    text = "\n".join(" ".join(f"{v:.9g}" for v in s) for s in states)
    out = subprocess.run([str(binary)], input=text, capture_output=True, text=True, check=True).stdout
    harness = np.array([[np.float32(v) for v in line.split()] for line in out.splitlines()], dtype=np.float32)
    with CPolicy({p.name: p.read_text() for p in c_dir.iterdir()}) as policy:
        checked = policy(states)
    assert checked.dtype == np.float64 and np.array_equal(checked.astype(np.float32), harness)
    assert np.array_equal(checked, checked.astype(np.float32).astype(np.float64))


@pytest.mark.parametrize("op", ["Tanh", "Sin", "Cos"])
def test_onnxruntime_computes_tanh_sin_and_cos_within_the_bounds_assumption(op):
    """The float32 bound takes tanh, sin and cos within ELEMENTARY_ULPS ulps (2u·|f| each) on the
    CPU that runs the model. onnxruntime computes them with its own kernels (MLAS, chosen by the
    CPU's instruction set), so the assumption is checked where the tests run: on AVX2,
    onnxruntime 1.32's tanh is within 2.7 of the 8 (5.5 ulps of float32 near |z| = 8.5), sin and
    cos within 1. Besides, an absolute 1e-33 is allowed, which an action limit below 1000 keeps
    inside the bound's absolute 1e-30: that tanh is 0 at |z| < 2.4e-36 once torch has turned on
    flush-to-zero for the process (ddrive's trainer and actor do), and up to 104 ulps (< 1e-42)
    off at |z| < 2⁻¹²² without it."""
    import onnxruntime as ort
    from onnx import TensorProto, helper

    from ddrive.export.actor import ELEMENTARY_ULPS, UNIT_ROUNDOFF

    vector = [helper.make_tensor_value_info(name, TensorProto.FLOAT, ["n"]) for name in ("z", "f")]
    model = helper.make_model(helper.make_graph([helper.make_node(op, ["z"], ["f"])], op, vector[:1], vector[1:]), opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    session = ort.InferenceSession(model.SerializeToString(), options, providers=["CPUExecutionProvider"])
    gen = np.random.default_rng(0)
    reach = 12.0 if op == "Tanh" else np.pi  # tanh saturates beyond; sin and cos take wrapped headings
    magnitudes = np.concatenate([gen.uniform(0, reach, 1_000_000), np.exp2(gen.uniform(-150, np.log2(reach), 1_000_000))])
    z = (magnitudes * gen.choice([-1, 1], len(magnitudes))).astype(np.float32)
    f = session.run(["f"], {"z": z})[0].astype(np.float64)
    exact = getattr(np, op.lower())(z.astype(np.float64))
    assert np.all(np.abs(f - exact) <= ELEMENTARY_ULPS * 2 * UNIT_ROUNDOFF * np.abs(exact) + 1e-33)
