"""The MCAP logs read back and validate against their schemas; the Parquet schemas."""

import json

import jsonschema
import numpy as np
import pyarrow.parquet as pq
import pytest

from ddrive.logs import mcap_log
from ddrive.logs.tables import EPISODES_SCHEMA, TESTS_SCHEMA
from ddrive.store import read_run_json


def _messages(path):
    return list(mcap_log.read_messages(path))


def test_eval_mcap_has_every_step_of_every_test_valid_against_its_schema(trained_store):
    store, result = trained_store
    tests = pq.read_table(result.path / "eval/tests.parquet").to_pylist()
    messages = _messages(result.path / "eval/tests.mcap")
    validators = {topic: jsonschema.Draft7Validator(schema) for topic, schema in mcap_log.schemas().items()}
    expected = sum(row["N"] + 1 for row in tests)
    for topic in mcap_log.TOPICS:
        assert sum(1 for m in messages if m[0] == topic) == expected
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
        assert r["mean_reward"] == pytest.approx(r["return"] / r["length"])
    record = read_run_json(result.path)
    assert {r["run_id"] for r in rows} == {record["run_id"]} and len(tests) == 4
    assert json.loads(json.dumps(record["eval"]))["tests"] == 4
