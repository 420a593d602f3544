"""Steer the Gymnasium environment with an exported ONNX actor, using onnxruntime alone (no torch).

    ddrive export RUN --format onnx --out export
    python examples/onnx_control_loop.py export/actor.onnx

The model maps the observation [θ, x, y] (any real θ) straight to the physical action of its
input type; its metadata says which (input_type, action_units, action_limits). It is called
once per control period (``control_period_s``) and its action held in between, as in training.
A model trained with last-action inputs (metadata ``last_actions``) also gets the actions it
returned at its last calls, newest first.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import onnxruntime as ort

import ddrive  # noqa: F401  (registers ddrive/DiffDrive-v0; imports no torch)
from ddrive.sim.model import ROBOT_PRESETS


def main(path: str, seed: int = 0) -> None:
    session = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    meta = session.get_modelmeta().custom_metadata_map
    print(f"run {meta['run_id']}: input {meta['input_type']}, actions {meta['action_units']}, limits {json.loads(meta['action_limits'])}")
    robot = ROBOT_PRESETS[meta.get("robot_preset", "paper")]  # the robot it was trained for
    env = gym.make("ddrive/DiffDrive-v0", input_type=meta["input_type"], profile=meta["profile"], params=robot, max_episode_steps=robot.max_episode_steps)
    hold = round(float(meta["control_period_s"]) / json.loads(meta["robot"])["dt_s"])  # env steps per call
    obs, info = env.reset(seed=seed)
    name = session.get_inputs()[0].name  # "state", or "observation" for a model that also takes its last actions
    last = np.zeros(2 * int(meta.get("last_actions", 0)), dtype=np.float32)
    total, steps = 0.0, 0
    while True:
        if steps % hold == 0:
            action = session.run(["action"], {name: np.concatenate([obs, last])[None, :].astype(np.float32)})[0][0]
            last = np.concatenate([action, last[:-2]]) if len(last) else last
        obs, reward, terminated, truncated, info = env.step(action)
        total, steps = total + reward, steps + 1
        if terminated or truncated:
            break
    outcome = "parked in Q_s" if info["in_goal"] else ("left the world" if terminated else "ran out of time")
    print(f"{steps} steps, return {total:.2f}, final d = {info['d']:.3f} m, |θ| = {info['alpha']:.3f} rad: {outcome}")
    assert "torch" not in sys.modules


if __name__ == "__main__":
    model = sys.argv[1] if len(sys.argv) > 1 else "artifacts/export/actor.onnx"
    if not Path(model).is_file():
        sys.exit(f"error: no model at {model}: give the actor.onnx of a ddrive export (ddrive export RUN writes <store>/exports/<run_id>/actor.onnx)")
    main(model)
