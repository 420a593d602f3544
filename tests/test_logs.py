"""The MCAP logs read back and validate against their schemas; the Parquet schemas."""

import json

import jsonschema
import numpy as np
import pyarrow.parquet as pq
import pytest

from ddrive.store import mcap_log
from ddrive.store.files import read_run_json
from ddrive.store.tables import EPISODES_SCHEMA, TESTS_SCHEMA


def _messages(path):
    return list(mcap_log.read_messages(path))


def test_eval_mcap_has_every_step_of_every_test_valid_against_its_schema(trained_store):
    store, result = trained_store
    tests = pq.read_table(result.path / "eval/tests.parquet").to_pylist()
    messages = _messages(result.path / "eval/tests.mcap")
    validators = {topic: jsonschema.Draft7Validator(schema) for topic, schema in mcap_log.schemas().items()}
    expected = sum(row["N"] + 1 for row in tests)
    counts = {topic: sum(1 for m in messages if m[0] == topic) for topic in mcap_log.TOPICS}
    assert counts == {"/tf": expected + 1, "/robot/pose": expected, "/ddrive/step": expected, "/goal": 1, "/robot/footprint": 1}
    for topic, schema_name, _, message in messages:
        assert schema_name == mcap_log.TOPICS[topic]
        validators[topic].validate(message)
    steps = [m for m in messages if m[0] == "/ddrive/step"]
    first = steps[0][3]
    assert first["test"] == 0 and first["k"] == 0
    assert (first["theta"], first["x"], first["y"]) == pytest.approx((tests[0]["start_theta"], tests[0]["start_x"], tests[0]["start_y"]))
    last_of_test0 = [m[3] for m in steps if m[3]["test"] == 0][-1]
    assert last_of_test0["k"] == tests[0]["N"] and last_of_test0["action"] is None
    # log time is simulated time: test 0, step k at k·ΔT
    assert steps[1][2] == 5_000_000
    # the pose topic carries the heading as a yaw quaternion
    pose = [m[3] for m in messages if m[0] == "/robot/pose"][0]["pose"]["orientation"]
    assert 2 * np.arctan2(pose["z"], pose["w"]) == pytest.approx(first["theta"])


def test_training_mcap_logs_the_chosen_episodes(trained_store):
    store, result = trained_store
    steps = [m[3] for m in _messages(result.path / "train/episodes.mcap") if m[0] == "/ddrive/step"]
    assert {s["episode"] for s in steps} == {0, 2}  # log_every = 2 over episodes 0, 1, 2
    validator = jsonschema.Draft7Validator(mcap_log.STEP_SCHEMA)
    for s in steps:
        validator.validate(s)
    assert [s["k"] for s in steps if s["episode"] == 0] == list(range(801))


def test_parquet_schemas_and_content(trained_store):
    store, result = trained_store
    episodes = pq.read_table(result.path / "train/episodes.parquet")
    tests = pq.read_table(result.path / "eval/tests.parquet")
    assert episodes.schema.equals(EPISODES_SCHEMA) and tests.schema.equals(TESTS_SCHEMA)
    rows = episodes.to_pylist()
    assert [r["episode"] for r in rows] == list(range(len(rows))) and len(rows) >= 2
    assert rows[0]["first_step"] == 0 and rows[1]["first_step"] == rows[0]["length"]
    for r in rows:
        assert r["terminated"] != r["truncated"]
        assert r["mean_reward"] == pytest.approx(r["episode_return"] / r["length"])
    record = read_run_json(result.path)
    assert {r["run_id"] for r in rows} == {record["run_id"]} and len(tests) == 4
    assert json.loads(json.dumps(record["eval"]))["tests"] == 4


def _protobuf_json(value, key=""):
    """Foxglove's JSON encoding in protobuf's JSON mapping: a ``timestamp`` as RFC 3339, a
    ``lifetime`` as seconds ("0.000000000s")."""
    import datetime

    if isinstance(value, dict) and set(value) == {"sec", "nsec"}:
        if key == "lifetime":
            return f"{value['sec']}.{value['nsec']:09d}s"
        moment = datetime.datetime.fromtimestamp(value["sec"], datetime.UTC).strftime("%Y-%m-%dT%H:%M:%S")
        return f"{moment}.{value['nsec']:09d}Z"
    if isinstance(value, dict):
        return {k: _protobuf_json(v, k) for k, v in value.items()}
    if isinstance(value, list):
        return [_protobuf_json(v, key) for v in value]
    return value


def _official(schema_name: str, message: dict):
    """The message parsed by Foxglove's own definition of its schema (the foxglove-schemas-protobuf
    package): an unknown field, a wrong type or a bad enum value is an error."""
    import importlib

    from google.protobuf import json_format

    name = schema_name.split(".")[1]
    message_class = getattr(importlib.import_module(f"foxglove_schemas_protobuf.{name}_pb2"), name)
    return json_format.ParseDict(_protobuf_json(message), message_class())


def test_every_foxglove_message_parses_with_foxglove_s_own_schemas_in_rep_105_frames(trained_store):
    pytest.importorskip("foxglove_schemas_protobuf", reason="Foxglove's schema package (pip install foxglove-schemas-protobuf) is needed")
    store, result = trained_store
    messages = _messages(result.path / "eval/tests.mcap")
    for _topic, schema_name, _, message in messages[:400] + [m for m in messages if m[0] in ("/goal", "/robot/footprint")]:
        if schema_name.startswith("foxglove."):
            _official(schema_name, message)
    frames = {(m[3]["parent_frame_id"], m[3]["child_frame_id"]) for m in messages if m[0] == "/tf"}
    assert frames == {("map", "odom"), ("odom", "base_link")}
    assert {m[3]["frame_id"] for m in messages if m[0] == "/robot/pose"} == {"odom"}
    goal = next(m[3] for m in messages if m[0] == "/goal")["entities"][0]
    record = read_run_json(result.path)
    assert goal["frame_id"] == "map" and goal["cylinders"][0]["size"]["x"] == pytest.approx(2 * 0.05 * record["config"]["delta"])
    footprint = next(m[3] for m in messages if m[0] == "/robot/footprint")["entities"][0]
    assert footprint["frame_id"] == "base_link" and footprint["frame_locked"] is True
    wheels = [c["pose"]["position"]["y"] for c in footprint["cylinders"]]
    assert sorted(wheels) == pytest.approx([-0.033, 0.033])  # 2b apart


def test_the_layout_ships_with_the_package_and_lands_beside_each_store(trained_store):
    store, result = trained_store
    layout = mcap_log.layout()
    panel = layout["configById"]["3D!ddrive"]
    assert panel["followTf"] == "map" and {"/goal", "/robot/footprint", "/robot/pose"} <= set(panel["topics"])
    paths = [p["value"] for k, v in layout["configById"].items() if k.startswith("Plot!") for p in v["paths"]]
    assert {"/ddrive/step.x", "/ddrive/step.y", "/ddrive/step.theta", "/ddrive/step.reward"} <= set(paths)
    assert json.loads((store.root / "foxglove-layout.json").read_text()) == layout
    referenced = {layout["layout"]["first"], layout["layout"]["second"]["first"], layout["layout"]["second"]["second"]["first"], layout["layout"]["second"]["second"]["second"]}
    assert referenced == set(layout["configById"])  # every panel is placed, and every placed panel is configured


def test_play_writes_a_gif_of_every_test_and_a_log_whose_path_foxglove_reads(trained_store, tmp_path):
    """``ddrive play``: the GIF has each test's every stride-th state and its last (the stride from
    --speed and --fps: 4 × 1/25 s = 32 steps of 5 ms), the log has the validation log's steps, and
    its /robot/path segments join consecutive drawn points and parse with Foxglove's own schema."""
    from PIL import Image
    from typer.testing import CliRunner

    from ddrive.cli import app

    pytest.importorskip("foxglove_schemas_protobuf", reason="Foxglove's schema package (pip install foxglove-schemas-protobuf) is needed")
    store, result = trained_store
    out = tmp_path / "play" / "run.gif"
    done = CliRunner().invoke(app, ["play", result.run_id, "--store", str(store.root), "--out", str(out), "--tests", "2", "--json"])
    assert done.exit_code == 0, done.output
    messages = _messages(out.with_suffix(".mcap"))
    steps = [m[3] for m in messages if m[0] == "/ddrive/step"]
    lengths = [max(s["k"] for s in steps if s["test"] == t) for t in (0, 1)]  # N of each test, from the log
    expected_frames = sum(len(range(0, n, 32)) + 1 for n in lengths)
    with Image.open(out) as gif:
        assert gif.n_frames == expected_frames
    paths = [m for m in messages if m[0] == "/robot/path"]
    for _, schema_name, _, message in paths:
        _official(schema_name, message)
    for test in (0, 1):
        segments = [m[3]["entities"][0]["lines"][0]["points"] for m in paths if m[3]["entities"] and m[3]["entities"][0]["id"].startswith(f"path-{test}-")]
        assert all(a[1] == b[0] for a, b in zip(segments, segments[1:], strict=False))  # one continuous line
        drawn = [(s["x"], s["y"]) for s in steps if s["test"] == test and (s["k"] % 10 == 0 or s["k"] == lengths[test])]
        assert [(seg[1]["x"], seg[1]["y"]) for seg in segments] == drawn[1:]  # a segment every 10 steps and to the end, to where the robot was
    assert [m[3]["deletions"][0]["type"] for m in paths if m[3]["deletions"]] == [1, 1]  # each test's path starts anew


def test_play_refuses_what_it_cannot_write(trained_store, tmp_path):
    from typer.testing import CliRunner

    from ddrive.cli import app

    store, result = trained_store
    base = ["play", result.run_id, "--store", str(store.root)]
    for args, message in (
        (["--out", str(tmp_path / "x.avi")], "must end in .gif or .mp4"),
        (["--out", str(tmp_path / "x.gif"), "--start", "0,9,0"], "outside the world"),
        (["--out", str(tmp_path / "x.gif"), "--tests", "0"], "--tests must be from 1 to 50"),
        (["--out", str(tmp_path / "x.gif"), "--start", "0,nan,0"], "finite"),
        (["--out", str(tmp_path / "x.gif"), "--tests", "50", "--speed", "0.1"], "frames, more than 4,000"),  # refused before drawing
    ):
        done = CliRunner().invoke(app, [*base, *args])
        assert done.exit_code == 2 and message in done.output and "Traceback" not in done.output, (args, done.output)
        assert not (tmp_path / "x.gif").exists()


def test_play_writes_an_mp4_that_ffmpeg_reads_back(trained_store, tmp_path):
    iio = pytest.importorskip("imageio.v3", reason="an MP4 needs imageio with ffmpeg: pip install 'ddrive[video]' (.ci/run installs it)")
    from PIL import Image
    from typer.testing import CliRunner

    from ddrive.cli import app

    store, result = trained_store
    gif, mp4 = tmp_path / "run.gif", tmp_path / "run.mp4"
    for out in (gif, mp4):
        done = CliRunner().invoke(app, ["play", result.run_id, "--store", str(store.root), "--out", str(out), "--tests", "1", "--speed", "8"])
        assert done.exit_code == 0, done.output
    frames = iio.imread(mp4)  # every frame, decoded by ffmpeg
    with Image.open(gif) as reference:
        assert len(frames) == reference.n_frames and frames.shape[1:] == (256, 256, 3)
