"""Export trained actors for deployment: ONNX, TorchScript and dependency-free C.

Every exported model maps the state ``[θ, x, y]`` straight to the physical action of the
run's input type; the tanh scaling and the clipping to the action limits are inside it.
"""
