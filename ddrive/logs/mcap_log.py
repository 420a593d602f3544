"""MCAP logs of robot steps with Foxglove schemas (JSON encoding, zstd chunks).

Topics: ``/tf`` (``foxglove.FrameTransform``, world → base_link), ``/robot/pose``
(``foxglove.PoseInFrame`` in ``world``) and ``/ddrive/step`` (``ddrive.Step``, below). Log
time is simulated time: ``k·ΔT`` from the start of the run for training episodes; for
validation tests, test i's step k is logged at ``(i·(T + 1) + k)·ΔT`` with T the step limit,
so tests play one after another.
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Iterable
from importlib import resources

import numpy as np

STEP_SCHEMA = {
    "title": "ddrive.Step",
    "description": "One step of a ddrive robot: the state q_k, the action u_k taken from it and the reward r_{k+1} it earned (null at a test's or episode's last state).",
    "type": "object",
    "properties": {
        "episode": {"type": "integer", "minimum": 0, "description": "Training episode index"},
        "test": {"type": "integer", "minimum": 0, "description": "Validation test index"},
        "k": {"type": "integer", "minimum": 0, "description": "Step index within the episode or test"},
        "theta": {"type": "number", "description": "Orientation θ (rad)"},
        "x": {"type": "number", "description": "Position x (m)"},
        "y": {"type": "number", "description": "Position y (m)"},
        "action": {"type": ["array", "null"], "items": {"type": "number"}, "minItems": 2, "maxItems": 2, "description": "Applied action in the input type's units"},
        "omega": {"type": ["number", "null"], "description": "Applied yaw rate ω (rad/s)"},
        "v": {"type": ["number", "null"], "description": "Applied forward speed v (m/s)"},
        "reward": {"type": ["number", "null"], "description": "Reward of the step"},
    },
    "required": ["k", "theta", "x", "y", "action", "omega", "v", "reward"],
}

TOPICS = {"/tf": "foxglove.FrameTransform", "/robot/pose": "foxglove.PoseInFrame", "/ddrive/step": "ddrive.Step"}


def foxglove_schema(name: str) -> dict:
    """A Foxglove JSON schema embedded in the package (``FrameTransform`` or ``PoseInFrame``)."""
    text = resources.files("ddrive.data").joinpath("foxglove", f"{name}.json").read_text()
    return json.loads(text)


def schemas() -> dict[str, dict]:
    """The JSON schema of each topic."""
    return {
        "/tf": foxglove_schema("FrameTransform"),
        "/robot/pose": foxglove_schema("PoseInFrame"),
        "/ddrive/step": STEP_SCHEMA,
    }


def _json_number(value: float) -> str:
    """A finite float as JSON (Python's shortest repr), NaN as null."""
    return "null" if math.isnan(value) else repr(value)


def write_steps(
    index_name: str,
    index: np.ndarray,
    k: np.ndarray,
    log_step: np.ndarray,
    states: np.ndarray,
    actions: np.ndarray,
    omega_v: np.ndarray,
    rewards: np.ndarray,
    dt: float,
    metadata: dict[str, str] | None = None,
) -> bytes:
    """An MCAP file's bytes with one message per topic for each row.

    ``index_name`` is ``"episode"`` or ``"test"``; ``log_step`` is the step count whose
    ``·ΔT`` is the log time; NaN actions and rewards are written as null.
    """
    from mcap.writer import CompressionType, Writer

    buffer = io.BytesIO()
    writer = Writer(buffer, compression=CompressionType.ZSTD)
    writer.start(profile="", library="ddrive")
    channels = {}
    for topic, schema in schemas().items():
        schema_id = writer.register_schema(name=TOPICS[topic], encoding="jsonschema", data=json.dumps(schema).encode())
        channels[topic] = writer.register_channel(topic=topic, message_encoding="json", schema_id=schema_id)
    if metadata:
        writer.add_metadata("ddrive", {key: str(value) for key, value in metadata.items()})
    columns = [np.asarray(c, dtype=float).tolist() for c in (index, k, log_step, states[:, 0], states[:, 1], states[:, 2], actions[:, 0], actions[:, 1], omega_v[:, 0], omega_v[:, 1], rewards)]
    tf, pose, step_channel = channels["/tf"], channels["/robot/pose"], channels["/ddrive/step"]
    add = writer.add_message
    for row, (i, kk, s, theta, x, y, a0, a1, omega, v, r) in enumerate(zip(*columns, strict=True)):
        t = int(round(s * dt * 1e9))
        stamp = f'{{"sec":{t // 1_000_000_000},"nsec":{t % 1_000_000_000}}}'
        position = f'{{"x":{x!r},"y":{y!r},"z":0.0}}'
        rotation = f'{{"x":0.0,"y":0.0,"z":{math.sin(theta / 2)!r},"w":{math.cos(theta / 2)!r}}}'
        action = "null" if math.isnan(a0) else f"[{a0!r},{a1!r}]"
        step = (
            f'{{"{index_name}":{int(i)},"k":{int(kk)},"theta":{theta!r},"x":{x!r},"y":{y!r},"action":{action},'
            f'"omega":{_json_number(omega)},"v":{_json_number(v)},"reward":{_json_number(r)}}}'
        )
        add(tf, log_time=t, publish_time=t, sequence=row, data=(
            f'{{"timestamp":{stamp},"parent_frame_id":"world","child_frame_id":"base_link","translation":{position},"rotation":{rotation}}}'
        ).encode())
        add(pose, log_time=t, publish_time=t, sequence=row, data=f'{{"timestamp":{stamp},"frame_id":"world","pose":{{"position":{position},"orientation":{rotation}}}}}'.encode())
        add(step_channel, log_time=t, publish_time=t, sequence=row, data=step.encode())
    writer.finish()
    return buffer.getvalue()


def read_messages(source, topics: list[str] | None = None) -> Iterable[tuple[str, str, int, dict]]:
    """(topic, schema name, log time in ns, decoded message) for every message of an MCAP file
    (a path, or its bytes), or of the given topics, in log-time order."""
    from mcap.reader import make_reader

    with (io.BytesIO(source) if isinstance(source, bytes) else open(source, "rb")) as f:
        for schema, channel, message in make_reader(f).iter_messages(topics=topics):
            yield channel.topic, schema.name if schema else "", message.log_time, json.loads(message.data)
