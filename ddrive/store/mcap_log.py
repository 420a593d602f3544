"""MCAP logs of robot steps with Foxglove schemas (JSON encoding, zstd chunks), ready to watch.

Frames follow REP 105: ``map`` (the world; the goal is its origin) → ``odom`` (the same, as the
simulated odometry does not drift) → ``base_link`` (the robot). Topics:

- ``/tf`` (``foxglove.FrameTransform``): ``map`` → ``odom`` once at the start, then ``odom`` →
  ``base_link`` at every step;
- ``/robot/pose`` (``foxglove.PoseInFrame``): the pose in ``odom``;
- ``/goal`` (``foxglove.SceneUpdate``, once): in ``map``, the goal region Q_s (a disc of d_s),
  its heading tolerance ±α_s, the goal heading and the world's walls;
- ``/robot/footprint`` (``foxglove.SceneUpdate``, once, locked to ``base_link``): the body, its
  wheels 2b apart and its heading;
- ``/ddrive/step`` (``ddrive.Step``, below).

Log time is simulated time: ``k·ΔT`` from the start of the run for training episodes; for
validation tests, test i's step k is logged at ``(i·(T + 1) + k)·ΔT`` with T the step limit,
so tests play one after another. ``ddrive/data/foxglove/layout.json`` opens them in Foxglove.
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

TOPICS = {
    "/tf": "foxglove.FrameTransform", "/robot/pose": "foxglove.PoseInFrame", "/ddrive/step": "ddrive.Step",
    "/goal": "foxglove.SceneUpdate", "/robot/footprint": "foxglove.SceneUpdate",
}
STEP_TOPICS = ("/tf", "/robot/pose", "/ddrive/step")
"""The topics with a message at every step (``/tf`` has one more, map → odom, at the start)."""
MAP, ODOM, BASE = "map", "odom", "base_link"

MEMORY_BUDGET = 2**30
"""The memory a log of steps may take while ``write_steps`` builds it: 1 GiB."""
BYTES_PER_STEP = 1024
"""What one logged step costs in memory while its MCAP is built: its row as Python numbers, its three
messages, the chunk and the file's bytes, and for a validation its trajectory arrays (measured: about
840 bytes per step of ``ddrive eval --tests 1000``, 0.67 GB; rounded up to 1 KiB)."""
MAX_STEPS_IN_MEMORY = MEMORY_BUDGET // BYTES_PER_STEP
"""The most steps one log may hold: 1,048,576 (validation tests of up to 801 states each: 1,309)."""


def max_tests_in_memory(max_episode_steps: int) -> int:
    """The most validation tests whose log (``max_episode_steps + 1`` states each) fits ``MEMORY_BUDGET``."""
    return MAX_STEPS_IN_MEMORY // (max_episode_steps + 1)


def foxglove_schema(name: str) -> dict:
    """A Foxglove JSON schema embedded in the package (``FrameTransform``, ``PoseInFrame`` or ``SceneUpdate``)."""
    text = resources.files("ddrive.data").joinpath("foxglove", f"{name}.json").read_text()
    return json.loads(text)


def layout() -> dict:
    """The Foxglove layout shipped with ddrive: a 3D view following the robot, plots of the state,
    the action and the reward, and the raw step messages."""
    return json.loads(resources.files("ddrive.data").joinpath("foxglove", "layout.json").read_text())


def schemas() -> dict[str, dict]:
    """The JSON schema of each topic."""
    scene = foxglove_schema("SceneUpdate")
    return {
        "/tf": foxglove_schema("FrameTransform"),
        "/robot/pose": foxglove_schema("PoseInFrame"),
        "/ddrive/step": STEP_SCHEMA,
        "/goal": scene,
        "/robot/footprint": scene,
    }


_ZERO = {"sec": 0, "nsec": 0}
_IDENTITY = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def _colour(r: float, g: float, b: float, a: float = 1.0) -> dict:
    return {"r": r, "g": g, "b": b, "a": a}


def _yaw(theta: float, x: float = 0.0, y: float = 0.0, z: float = 0.0) -> dict:
    return {"position": {"x": x, "y": y, "z": z}, "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(theta / 2), "w": math.cos(theta / 2)}}


def _entity(frame: str, name: str, locked: bool, **primitives: list) -> dict:
    empty: dict[str, list] = {k: [] for k in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models")}
    return {"timestamp": _ZERO, "frame_id": frame, "id": name, "lifetime": _ZERO, "frame_locked": locked, "metadata": []} | empty | primitives


def goal_scene(delta: float, x_max: float, y_max: float) -> dict:
    """The goal region Q_s of δ, its heading tolerance, the goal heading and the walls, in ``map``."""
    from ddrive.sim.rewards import vicinity

    goal = vicinity(delta)
    disc = {"pose": _IDENTITY, "size": {"x": 2 * goal.d_s, "y": 2 * goal.d_s, "z": 0.002}, "bottom_scale": 1.0, "top_scale": 1.0, "color": _colour(0.16, 0.63, 0.24, 0.5)}
    wedge = [{"x": 0.3 * math.cos(a), "y": 0.3 * math.sin(a), "z": 0.0} for a in (goal.alpha_s, -goal.alpha_s)]
    tolerance = {"type": 0, "pose": _IDENTITY, "thickness": 0.006, "scale_invariant": False, "points": [wedge[0], {"x": 0.0, "y": 0.0, "z": 0.0}, wedge[1]], "color": _colour(0.16, 0.63, 0.24), "colors": [], "indices": []}
    corners = [{"x": sx * x_max, "y": sy * y_max, "z": 0.0} for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1))]
    walls = {"type": 1, "pose": _IDENTITY, "thickness": 0.02, "scale_invariant": False, "points": corners, "color": _colour(0.25, 0.25, 0.25), "colors": [], "indices": []}
    heading = {"pose": _IDENTITY, "shaft_length": 0.15, "shaft_diameter": 0.01, "head_length": 0.05, "head_diameter": 0.03, "color": _colour(0.16, 0.63, 0.24)}
    label = {"pose": _yaw(0.0, 0.0, -0.12, 0.0), "billboard": True, "font_size": 14.0, "scale_invariant": True, "color": _colour(0.1, 0.1, 0.1), "text": f"goal: d ≤ {goal.d_s:g} m, |θ| ≤ {math.degrees(goal.alpha_s):g}°"}
    return {"deletions": [], "entities": [_entity(MAP, "goal", False, cylinders=[disc], lines=[tolerance, walls], arrows=[heading], texts=[label])]}


def footprint_scene(half_track: float, wheel_radius: float) -> dict:
    """The robot in ``base_link``, locked to it: the body, the two wheels 2b apart and the heading."""
    body = {"pose": _yaw(0.0, 0.0, 0.0, wheel_radius), "size": {"x": 0.09, "y": 2 * half_track * 0.8, "z": 0.03}, "color": _colour(0.78, 0.2, 0.16, 0.9)}
    wheels = [
        {"pose": {"position": {"x": 0.0, "y": side * half_track, "z": wheel_radius}, "orientation": {"x": math.sqrt(0.5), "y": 0.0, "z": 0.0, "w": math.sqrt(0.5)}},
         "size": {"x": 2 * wheel_radius, "y": 2 * wheel_radius, "z": 0.01}, "bottom_scale": 1.0, "top_scale": 1.0, "color": _colour(0.15, 0.15, 0.15)}
        for side in (1, -1)
    ]
    heading = {"pose": _yaw(0.0, 0.0, 0.0, wheel_radius + 0.02), "shaft_length": 0.08, "shaft_diameter": 0.008, "head_length": 0.03, "head_diameter": 0.02, "color": _colour(0.78, 0.2, 0.16)}
    return {"deletions": [], "entities": [_entity(BASE, "robot", True, cubes=[body], cylinders=wheels, arrows=[heading])]}


def _trail_update(t: int, test: int, k: int, last: tuple[float, float, float] | None, point: tuple[float, float]) -> dict:
    """One more segment of the path, in ``odom``; a new test's first point clears the last test's path."""
    stamp = {"sec": t // 1_000_000_000, "nsec": t % 1_000_000_000}
    if last is None or last[0] != test:
        return {"deletions": [{"timestamp": stamp, "type": 1, "id": ""}], "entities": []}
    line = {"type": 0, "pose": _IDENTITY, "thickness": 0.01, "scale_invariant": False, "color": _colour(0.12, 0.47, 0.71), "colors": [], "indices": [],
            "points": [{"x": last[1], "y": last[2], "z": 0.005}, {"x": point[0], "y": point[1], "z": 0.005}]}
    return {"deletions": [], "entities": [_entity(ODOM, f"path-{test}-{k}", False, lines=[line]) | {"timestamp": stamp}]}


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
    delta: float = 0.8,
    robot: tuple[float, float] = (0.026, 0.033),
    world: tuple[float, float] = (2.5, 2.5),
    trail_every: int = 0,
) -> bytes:
    """An MCAP file's bytes: the scenes and map → odom once, then one message per step topic for each row.

    With ``trail_every`` > 0, ``/robot/path`` (``foxglove.SceneUpdate``) draws the path travelled:
    every ``trail_every`` steps one segment more, a new test's path replacing the last one's.

    ``index_name`` is ``"episode"`` or ``"test"``; ``log_step`` is the step count whose
    ``·ΔT`` is the log time; NaN actions and rewards are written as null. ``delta`` draws the
    goal region, ``robot`` is (wheel radius, half-track) and ``world`` (x_max, y_max), in m.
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
    start = int(round(columns[2][0] * dt * 1e9)) if columns[2] else 0
    fixed = {"timestamp": {"sec": start // 1_000_000_000, "nsec": start % 1_000_000_000}, "parent_frame_id": MAP, "child_frame_id": ODOM,
             "translation": {"x": 0.0, "y": 0.0, "z": 0.0}, "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
    add(tf, log_time=start, publish_time=start, sequence=0, data=json.dumps(fixed).encode())
    add(channels["/goal"], log_time=start, publish_time=start, sequence=0, data=json.dumps(goal_scene(delta, *world)).encode())
    add(channels["/robot/footprint"], log_time=start, publish_time=start, sequence=0, data=json.dumps(footprint_scene(robot[1], robot[0])).encode())
    path = writer.register_channel(topic="/robot/path", message_encoding="json", schema_id=writer.register_schema(
        name="foxglove.SceneUpdate", encoding="jsonschema", data=json.dumps(schemas()["/goal"]).encode())) if trail_every > 0 else None
    last: tuple[float, float, float] | None = None  # the test and point the path was drawn to
    ends = set(np.flatnonzero(np.r_[np.diff(np.asarray(index)) != 0, True]).tolist()) if path is not None else set()  # each test's last row
    for row, (i, kk, s, theta, x, y, a0, a1, omega, v, r) in enumerate(zip(*columns, strict=True)):
        t = int(round(s * dt * 1e9))
        if path is not None and (last is None or last[0] != i or int(kk) % trail_every == 0 or row in ends):
            add(path, log_time=t, publish_time=t, sequence=row, data=json.dumps(_trail_update(t, int(i), int(kk), last, (x, y))).encode())
            last = (i, x, y)
        stamp = f'{{"sec":{t // 1_000_000_000},"nsec":{t % 1_000_000_000}}}'
        position = f'{{"x":{x!r},"y":{y!r},"z":0.0}}'
        rotation = f'{{"x":0.0,"y":0.0,"z":{math.sin(theta / 2)!r},"w":{math.cos(theta / 2)!r}}}'
        action = "null" if math.isnan(a0) else f"[{a0!r},{a1!r}]"
        step = (
            f'{{"{index_name}":{int(i)},"k":{int(kk)},"theta":{theta!r},"x":{x!r},"y":{y!r},"action":{action},'
            f'"omega":{_json_number(omega)},"v":{_json_number(v)},"reward":{_json_number(r)}}}'
        )
        add(tf, log_time=t, publish_time=t, sequence=row + 1, data=(
            f'{{"timestamp":{stamp},"parent_frame_id":"{ODOM}","child_frame_id":"{BASE}","translation":{position},"rotation":{rotation}}}'
        ).encode())
        add(pose, log_time=t, publish_time=t, sequence=row, data=f'{{"timestamp":{stamp},"frame_id":"{ODOM}","pose":{{"position":{position},"orientation":{rotation}}}}}'.encode())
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


def step_points(data: bytes, path: object) -> list[dict[str, float]]:
    """``test``, ``x``, ``y`` and ``theta`` of every ``/ddrive/step`` message of a validation log,
    in log-time order. A file that is not such a log (damaged, or made by someone else with a
    matching checksum) is CorruptArtifactError naming ``path``."""
    from ddrive.errors import CorruptArtifactError

    points = []
    try:
        _check_chunk_sizes(data, path)
        from mcap.reader import NonSeekingReader

        # in file order, as ddrive writes them (log-time order); never through the summary's
        # chunk index, which could name chunks the check above did not see
        for _, _channel, message_record in NonSeekingReader(io.BytesIO(data)).iter_messages(topics=["/ddrive/step"]):
            message = json.loads(message_record.data)
            points.append({"test": int(message["test"]), "x": float(message["x"]), "y": float(message["y"]), "theta": float(message["theta"])})
    except CorruptArtifactError:
        raise
    except Exception as error:  # noqa: BLE001 - the MCAP reader fails on foreign input in many ways
        raise CorruptArtifactError(f"{path} is not a ddrive step log ({error.__class__.__name__})") from None
    return points


MAX_CHUNK_BYTES = 256 << 20
"""A chunk of ddrive's logs holds a few MB once decompressed; a larger claim is a decompression bomb."""


def _check_chunk_sizes(data: bytes, path: object) -> None:
    """Refuse a log whose chunks claim to decompress past MAX_CHUNK_BYTES (each) or 64 times the
    file's size (all together), before anything is decompressed."""
    import zstandard
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    from ddrive.errors import CorruptArtifactError

    total = 0
    for record in StreamReader(io.BytesIO(data), emit_chunks=True).records:
        if not isinstance(record, Chunk):
            continue
        claimed = record.uncompressed_size
        if record.compression not in ("", "zstd"):
            raise CorruptArtifactError(f"{path} has a chunk compressed with {record.compression[:20]!r}; ddrive writes zstd only, refused")
        if record.compression == "zstd":
            framed = zstandard.frame_content_size(record.data)
            claimed = max(claimed, framed if framed >= 0 else 0)
        total += claimed
        if claimed > MAX_CHUNK_BYTES or total > 64 * len(data) + MAX_CHUNK_BYTES:
            raise CorruptArtifactError(f"{path} claims {claimed} bytes in one chunk once decompressed; refused as a decompression bomb")
