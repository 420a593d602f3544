"""ONNX export: a hand-built graph with a dynamic batch axis. The heading is wrapped in float64
(Split, Cast, Abs, Greater, Add, Div, Floor, Mul, Sub, Where), then the network runs in float32
(MatMul, Add, Relu; Sin, Cos for sincos observations) and its output is scaled and clipped
(Tanh, Mul, Min, Max)."""

from __future__ import annotations

import numpy as np

from ddrive.export.actor import CONTRACT_VERSION, PI, PI_FLOAT32, TWO_PI, DeployableActor

OPSET = 17


def _heading_nodes(sincos: bool):
    """Nodes and initializers that turn ``state`` [θ, x, y] into the network's input: θ wrapped
    as ``ddrive.export.actor.wrap_heading`` does (in float64), then [θ, x, y] or [sin θ, cos θ, x, y]."""
    from onnx import TensorProto, helper, numpy_helper

    initializers = [
        numpy_helper.from_array(np.array([1, 2], dtype=np.int64), "state_split"),
        numpy_helper.from_array(np.array(PI, dtype=np.float64), "pi"),
        numpy_helper.from_array(np.array(TWO_PI, dtype=np.float64), "two_pi"),
        numpy_helper.from_array(np.array(PI_FLOAT32, dtype=np.float64), "pi_float32"),
    ]
    nodes = [
        helper.make_node("Split", ["state", "state_split"], ["theta", "position"], axis=1),
        helper.make_node("Cast", ["theta"], ["theta64"], to=TensorProto.DOUBLE),
        helper.make_node("Add", ["theta64", "pi"], ["theta_shifted"]),
        helper.make_node("Div", ["theta_shifted", "two_pi"], ["theta_turns_real"]),
        helper.make_node("Floor", ["theta_turns_real"], ["theta_turns"]),
        helper.make_node("Mul", ["theta_turns", "two_pi"], ["theta_turns_rad"]),
        helper.make_node("Sub", ["theta64", "theta_turns_rad"], ["theta_folded"]),
        helper.make_node("Abs", ["theta64"], ["theta_abs"]),
        helper.make_node("Greater", ["theta_abs", "pi_float32"], ["theta_outside"]),
        helper.make_node("Where", ["theta_outside", "theta_folded", "theta64"], ["theta_wrapped64"]),
        helper.make_node("Cast", ["theta_wrapped64"], ["theta_wrapped"], to=TensorProto.FLOAT),
    ]
    if sincos:
        nodes += [
            helper.make_node("Sin", ["theta_wrapped"], ["sin_theta"]),
            helper.make_node("Cos", ["theta_wrapped"], ["cos_theta"]),
            helper.make_node("Concat", ["sin_theta", "cos_theta", "position"], ["features"], axis=1),
        ]
    else:
        nodes.append(helper.make_node("Concat", ["theta_wrapped", "position"], ["features"], axis=1))
    return nodes, initializers


def build_model(actor: DeployableActor, extra_metadata: dict[str, str] | None = None):
    """The ONNX ModelProto of the actor: ``state`` [batch, 3] → ``action`` [batch, 2], float32."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    nodes, initializers = _heading_nodes(actor.sincos)
    current = "features"
    last = len(actor.weights) - 1
    for i, (w, b) in enumerate(actor.weights):
        initializers += [numpy_helper.from_array(w, f"l{i}.weight"), numpy_helper.from_array(b, f"l{i}.bias")]
        nodes.append(helper.make_node("MatMul", [current, f"l{i}.weight"], [f"l{i}.matmul"]))
        nodes.append(helper.make_node("Add", [f"l{i}.matmul", f"l{i}.bias"], [f"l{i}.out"]))
        current = f"l{i}.out"
        if i < last:
            nodes.append(helper.make_node("Relu", [current], [f"l{i}.relu"]))
            current = f"l{i}.relu"
    if actor.bounded:
        initializers += [
            numpy_helper.from_array(actor.limits.astype(np.float32), "action_limit"),
            numpy_helper.from_array(-actor.limits.astype(np.float32), "action_limit_neg"),
        ]
        nodes += [  # limit·tanh(z), then clipped per component to [−limit, limit]
            helper.make_node("Tanh", [current], ["squashed"]),
            helper.make_node("Mul", ["squashed", "action_limit"], ["scaled"]),
            helper.make_node("Min", ["scaled", "action_limit"], ["upper_clipped"]),
            helper.make_node("Max", ["upper_clipped", "action_limit_neg"], ["action"]),
        ]
    else:
        nodes.append(helper.make_node("Identity", [current], ["action"]))
    names = ", ".join(f"{n} ({u})" for n, u in zip(actor.config.input_type.action_names, actor.config.input_type.action_units, strict=True))
    graph = helper.make_graph(
        nodes,
        "ddrive_actor",
        [helper.make_tensor_value_info("state", TensorProto.FLOAT, ["batch", 3], "[theta (rad, any real angle), x (m), y (m)] in the goal frame")],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", 2], f"[{names}], the physical command to hold for one control period")],
        initializers,
    )
    import ddrive

    model = helper.make_model(
        graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="ddrive", producer_version=ddrive.__version__,
        model_version=CONTRACT_VERSION, doc_string=actor.contract(),
    )
    model.ir_version = 8
    onnx.helper.set_model_props(model, actor.metadata | (extra_metadata or {}))
    onnx.checker.check_model(model, full_check=True)
    return model


def to_bytes(actor: DeployableActor, extra_metadata: dict[str, str] | None = None) -> bytes:
    return build_model(actor, extra_metadata).SerializeToString()


class OnnxPolicy:
    """An ONNX actor run by onnxruntime: states (n, 3) → actions (n, 2)."""

    def __init__(self, model_bytes: bytes) -> None:
        import onnxruntime as ort

        options = ort.SessionOptions()
        options.intra_op_num_threads = 1
        options.log_severity_level = 3
        self.session = ort.InferenceSession(model_bytes, options, providers=["CPUExecutionProvider"])

    def __call__(self, states: np.ndarray) -> np.ndarray:
        return self.session.run(["action"], {"state": np.asarray(states, dtype=np.float32)})[0].astype(np.float64)


Policy = OnnxPolicy
