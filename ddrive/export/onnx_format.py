"""ONNX export: a hand-built graph with a dynamic batch axis. The heading is wrapped in float64
(Split, Cast, Abs, Greater, Add, Div, Floor, Mul, Sub, Where), then the network runs in float32
(MatMul, Add, Relu; Sin, Cos for sincos observations) and its output is scaled and clipped
(Tanh, Mul, Min, Max)."""

from __future__ import annotations

import numpy as np

from ddrive.export.actor import CONTRACT_VERSION, PI, PI_FLOAT32, TWO_PI, DeployableActor

OPSET = 17


def _heading_nodes(sincos: bool, input_name: str = "state", last_scale: np.ndarray | None = None):
    """Nodes and initializers that turn ``state`` [θ, x, y] into the network's input: θ wrapped
    as ``ddrive.export.actor.wrap_heading`` does (in float64), then [θ, x, y] or [sin θ, cos θ, x, y];
    with ``last_scale`` (last actions) the input is ``observation`` [θ, x, y, a₁, …] and the last
    actions are divided by it and appended."""
    from onnx import TensorProto, helper, numpy_helper

    split = [1, 2] if last_scale is None else [1, 2, len(last_scale)]
    initializers = [
        numpy_helper.from_array(np.array(split, dtype=np.int64), "state_split"),
        numpy_helper.from_array(np.array(PI, dtype=np.float64), "pi"),
        numpy_helper.from_array(np.array(TWO_PI, dtype=np.float64), "two_pi"),
        numpy_helper.from_array(np.array(PI_FLOAT32, dtype=np.float64), "pi_float32"),
    ]
    outputs = ["theta", "position"] if last_scale is None else ["theta", "position", "last_actions"]
    nodes = [
        helper.make_node("Split", [input_name, "state_split"], outputs, axis=1),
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
    rest = ["position"]
    if last_scale is not None:
        initializers.append(numpy_helper.from_array(last_scale.astype(np.float32), "last_action_scale"))
        nodes.append(helper.make_node("Div", ["last_actions", "last_action_scale"], ["last_actions_scaled"]))
        rest.append("last_actions_scaled")
    if sincos:
        nodes += [
            helper.make_node("Sin", ["theta_wrapped"], ["sin_theta"]),
            helper.make_node("Cos", ["theta_wrapped"], ["cos_theta"]),
            helper.make_node("Concat", ["sin_theta", "cos_theta", *rest], ["features"], axis=1),
        ]
    else:
        nodes.append(helper.make_node("Concat", ["theta_wrapped", *rest], ["features"], axis=1))
    return nodes, initializers


def build_model(actor: DeployableActor, extra_metadata: dict[str, str] | None = None):
    """The ONNX ModelProto of the actor: ``state`` [batch, 3] → ``action`` [batch, 2], float32."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    last_scale = np.tile(actor.last_action_scale, actor.last_actions) if actor.last_actions else None
    input_name = "observation" if actor.last_actions else "state"
    nodes, initializers = _heading_nodes(actor.sincos, input_name, last_scale)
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
        [
            helper.make_tensor_value_info("state", TensorProto.FLOAT, ["batch", 3], "[theta (rad, any real angle), x (m), y (m)] in the goal frame")
            if not actor.last_actions else
            helper.make_tensor_value_info("observation", TensorProto.FLOAT, ["batch", actor.input_dim], "; ".join(actor.input_layout()) + ": the pose in the goal frame, then this model's last actions, newest first")
        ],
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
        self.input_name = self.session.get_inputs()[0].name  # state, or observation with last actions

    def __call__(self, states: np.ndarray) -> np.ndarray:
        return self.session.run(["action"], {self.input_name: np.asarray(states, dtype=np.float32)})[0].astype(np.float64)


Policy = OnnxPolicy
