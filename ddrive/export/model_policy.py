"""An exported actor model as a policy to evaluate: ``ddrive eval --model actor.onnx``.

The model is an ONNX file in ddrive's contract (``ddrive export``, or any actor written with
``ddrive.export.onnx_format`` from another learner's weights, as ``examples/sb3_recommended.py``
does for Stable-Baselines3): ``state`` [batch, 3] (or ``observation`` with the last actions in
their physical units) → ``action`` [batch, 2], and the metadata that says what it drives
(``DeployableActor.metadata``): the input type, profile, action limits, control period, robot and
last actions. Every metadata value is checked against the robot it names; a model whose weights
live in external files is refused (it would read files beside it). The model runs in onnxruntime,
as a deployment runs it, held for its control period, with its last actions fed back.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ddrive.errors import ConfigError, CorruptArtifactError, NotFoundError
from ddrive.sim.model import ROBOT_PRESETS, DiffDriveParams, InputType, Profile, Spawn, effective_limits
from ddrive.sim.rollout import Policy

MAX_MODEL_BYTES = 1 << 30
"""An actor's model: 8 hidden layers of 4,096 are 0.5 GB."""
REQUIRED = ("input_type", "profile", "action_limits", "control_period_s", "robot")


@dataclass(frozen=True)
class ModelPolicy:
    """A model made ready to evaluate: its policy (called every ΔT, held for its period) and what it drives."""

    label: str
    input_type: InputType
    profile: Profile
    spawn: Spawn
    """Where its validation tests start: its run's spawn (``circle`` unless its metadata says ``disk``)."""
    params: DiffDriveParams
    robot: str
    """The robot preset it was trained for (``paper`` unless its metadata names another)."""
    repeat: int
    """Its control period in steps of ΔT."""
    last_actions: int
    policy: Policy
    """States (n, 3) → actions (n, 2), one call per control period; the last actions fed back."""
    metadata: dict[str, str]


def load_model(path: Path) -> ModelPolicy:
    """The ONNX actor at ``path`` as a ``ModelPolicy``; a file that is not one is ConfigError or
    CorruptArtifactError naming what is wrong."""
    import onnx

    path = Path(path)
    if not path.is_file():
        raise NotFoundError(f"no model file at {path}")
    if path.stat().st_size > MAX_MODEL_BYTES:
        raise ConfigError(f"{path} is larger than {MAX_MODEL_BYTES >> 20} MiB, more than any ddrive actor")
    data = path.read_bytes()
    try:
        model = onnx.load_model_from_string(data)
    except Exception as error:  # noqa: BLE001 - protobuf's DecodeError and others: not an ONNX model
        raise CorruptArtifactError(f"{path} is not an ONNX model ({error.__class__.__name__})") from None
    for tensor in model.graph.initializer:
        if tensor.data_location == onnx.TensorProto.EXTERNAL:
            raise CorruptArtifactError(f"{path} keeps its weights in external files ({tensor.name}); refused: a model to evaluate must hold them itself")
    meta = {p.key: p.value for p in model.metadata_props}
    missing = [k for k in REQUIRED if k not in meta]
    if missing:
        raise ConfigError(f"{path} is not a ddrive actor model: its metadata lacks {', '.join(missing)} (write it with ddrive export or ddrive.export.onnx_format)")
    return _policy(path, data, meta)


def _policy(path: Path, data: bytes, meta: dict[str, str]) -> ModelPolicy:
    try:
        input_type, profile = InputType.parse(meta["input_type"]), Profile.parse(meta["profile"])
        robot = meta.get("robot_preset", "paper")
        if robot not in ROBOT_PRESETS:
            raise ValueError(f"robot_preset {robot!r} is not one of {', '.join(ROBOT_PRESETS)}")
        params = ROBOT_PRESETS[robot]
        body = json.loads(meta["robot"])
        for key, value in (("wheel_radius_m", params.wheel_radius), ("half_track_m", params.half_track), ("dt_s", params.dt)):
            if not math.isclose(float(body[key]), value, rel_tol=1e-9):
                raise ValueError(f"its robot's {key} is {body[key]}, the {robot} robot's {value} (a custom robot's model cannot be evaluated here)")
        period = float(meta["control_period_s"])
        if not math.isfinite(period) or period <= 0:
            raise ValueError(f"its control period {meta['control_period_s'][:40]!r} s is not a positive number")
        repeat = round(period / params.dt)
        if not (1 <= repeat <= params.max_episode_steps and math.isclose(repeat * params.dt, period, rel_tol=1e-9)):
            raise ValueError(f"its control period {period} s is not a whole number of steps of {params.dt} s within an episode")
        limits = [math.inf if v is None else float(v) for v in json.loads(meta["action_limits"])]
        expected = effective_limits(input_type, profile, params).astype(np.float32)
        if len(limits) != 2 or not np.array_equal(np.array(limits, dtype=np.float32), expected):
            raise ValueError(f"its action limits {limits} are not the {robot} robot's {expected.tolist()} for {input_type.value}, {profile.value}")
        last = int(meta.get("last_actions", "0"))
        if not 0 <= last <= params.max_episode_steps:
            raise ValueError(f"last_actions {last} is out of range")
        spawn = Spawn.parse(meta.get("spawn", "circle"))
    except (KeyError, ValueError, TypeError, OverflowError, json.JSONDecodeError, ConfigError) as error:
        raise ConfigError(f"{path}: its metadata does not describe a ddrive actor: {error}") from None
    try:
        from ddrive.export.onnx_format import OnnxPolicy
    except ImportError:
        raise ConfigError("evaluating a model needs onnxruntime: pip install 'ddrive[export]'") from None
    try:
        runner = OnnxPolicy(data)
    except ImportError:
        raise ConfigError("evaluating a model needs onnxruntime: pip install 'ddrive[export]'") from None
    except Exception as error:  # noqa: BLE001 - onnxruntime refuses a graph in its own exception types
        raise CorruptArtifactError(f"{path}: onnxruntime cannot run it ({str(error)[:200]})") from None
    check_signature(path, runner.session, last)
    from ddrive.export.verify import WithLastActions

    policy: Policy = WithLastActions(runner, last) if last else runner
    label = "model:" + re.sub(r"[^A-Za-z0-9._+-]", "_", path.name)[:100]
    return ModelPolicy(label, input_type, profile, spawn, params, robot, repeat, last, policy, meta)


def check_signature(path: Path, session: Any, last: int) -> None:
    """One float32 input of [batch, 3 + 2·last] and an ``action`` output of [batch, 2]: ddrive's contract."""
    inputs, outputs = session.get_inputs(), session.get_outputs()
    want = 3 + 2 * last
    if len(inputs) != 1 or inputs[0].type != "tensor(float)" or len(inputs[0].shape) != 2 or inputs[0].shape[1] != want or isinstance(inputs[0].shape[0], int):
        shown = [(i.name, i.type, i.shape) for i in inputs][:3]
        raise ConfigError(f"{path} takes {shown}; ddrive's contract with {last} last actions is one float32 input of [batch, {want}], its batch size free")
    action = [o for o in outputs if o.name == "action"]
    if not action or action[0].type != "tensor(float)" or len(action[0].shape) != 2 or action[0].shape[1] != 2:
        raise ConfigError(f"{path} has no float32 output 'action' of [batch, 2] (its outputs: {[o.name for o in outputs][:5]})")
