"""ONNX export: a hand-built graph (MatMul, Add, Relu, Tanh, Mul, Min, Max; Split, Sin, Cos,
Concat for sincos observations) with a dynamic batch axis."""

from __future__ import annotations

import numpy as np

from ddrive.export.actor import DeployableActor

OPSET = 17


def build_model(actor: DeployableActor):
    """The ONNX ModelProto of the actor: ``state`` [batch, 3] → ``action`` [batch, 2], float32."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    nodes, initializers = [], []
    current = "state"
    if actor.sincos:  # [θ, x, y] → [sin θ, cos θ, x, y]
        initializers.append(numpy_helper.from_array(np.array([1, 2], dtype=np.int64), "state_split"))
        nodes += [
            helper.make_node("Split", ["state", "state_split"], ["theta", "position"], axis=1),
            helper.make_node("Sin", ["theta"], ["sin_theta"]),
            helper.make_node("Cos", ["theta"], ["cos_theta"]),
            helper.make_node("Concat", ["sin_theta", "cos_theta", "position"], ["features"], axis=1),
        ]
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
    graph = helper.make_graph(
        nodes,
        "ddrive_actor",
        [helper.make_tensor_value_info("state", TensorProto.FLOAT, ["batch", 3])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", 2])],
        initializers,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="ddrive")
    model.ir_version = 8
    onnx.helper.set_model_props(model, actor.metadata)
    onnx.checker.check_model(model, full_check=True)
    return model


def to_bytes(actor: DeployableActor) -> bytes:
    return build_model(actor).SerializeToString()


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
