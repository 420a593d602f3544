"""Live training scalars, read back with TensorBoard's own event reader (issue 33)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from ddrive.cli import app

pytest.importorskip("tensorboard", reason="the live metrics need TensorBoard: pip install 'ddrive[live]' (.ci/run installs it)")
runner = CliRunner()
STEPS = 1200


def _scalars(folder):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(folder))
    events.Reload()
    return {tag: [(e.step, e.value) for e in events.Scalars(tag)] for tag in events.Tags()["scalars"]}


def _actor(store, run_id):
    record = json.loads((store / "runs" / run_id / "run.json").read_text())
    return record["artifacts"]["actor.safetensors"]["sha256"]


def test_a_run_writes_its_scalars_at_every_tick_and_learns_the_same_bits(tmp_path):
    args = ["train", "--steps", str(STEPS), "--seed", "6", "--json"]
    plain = runner.invoke(app, [*args, "--store", str(tmp_path / "plain")])
    live = runner.invoke(app, [*args, "--store", str(tmp_path / "live"), "--tensorboard", str(tmp_path / "tb")])
    assert plain.exit_code == 0 and live.exit_code == 0, live.output
    run_id = json.loads(live.stdout)["run_id"]
    assert _actor(tmp_path / "live", run_id) == _actor(tmp_path / "plain", run_id)  # the log draws nothing
    scalars = _scalars(tmp_path / "tb" / run_id)
    assert {"loss/critic", "loss/actor", "q/mean", "noise/sigma", "time/steps_per_second", "train/episode_return", "train/success"} <= set(scalars)
    assert [s for s, _ in scalars["loss/critic"]] == [0, 250, 500, 750, 1000, 1200]  # every 250 transitions and the last
    assert all(q == pytest.approx(-a) for (_, q), (_, a) in zip(scalars["q/mean"], scalars["loss/actor"], strict=True))
    # σ anneals linearly from 1 to 0 over 800 steps (the paper's Gaussian noise), then stays at 0
    sigma = dict(scalars["noise/sigma"])
    assert sigma[0] == pytest.approx(1.0) and sigma[250] == pytest.approx(1 - 250 / 800) and sigma[1000] == 0.0
    # 1,200 steps are one 800-step episode and part of the next: the one ended episode shows up once
    episodes = json.loads((tmp_path / "live" / "runs" / run_id / "run.json").read_text())
    returns = scalars["train/episode_return"]
    assert len(returns) == 1 and returns[0][0] == 1000
    import pyarrow.parquet as pq

    table = pq.read_table(tmp_path / "live" / "runs" / run_id / "train" / "episodes.parquet").to_pylist()
    assert returns[0][1] == pytest.approx(np.float32(table[0]["episode_return"]))
    assert episodes["status"] == "done"


def test_a_sweep_writes_each_run_and_its_population(tmp_path):
    done = runner.invoke(app, [
        "sweep", "--inputs", "U", "--costs", "c1,c8", "--noises", "gaussian", "--deltas", "1.0", "--seeds", "1", "--steps", "600",
        "--jobs", "1", "--tests", "2", "--store", str(tmp_path / "store"), "--tensorboard", str(tmp_path / "tb"), "--json",
    ])
    assert done.exit_code == 0, done.output
    folders = sorted(p.name for p in (tmp_path / "tb").iterdir())
    assert len(folders) == 3 and folders[-1].startswith("population-2-")
    runs = [_scalars(tmp_path / "tb" / f) for f in folders[:2]]
    population = _scalars(tmp_path / "tb" / folders[-1])
    for step_index in range(len(population["loss/critic"])):
        mean = np.mean([r["loss/critic"][step_index][1] for r in runs])
        assert population["loss/critic"][step_index][1] == pytest.approx(mean, rel=1e-6)


def test_tensorboard_never_writes_into_the_runs(tmp_path):
    done = runner.invoke(app, ["train", "--steps", "10", "--store", str(tmp_path), "--tensorboard", str(tmp_path / "runs" / "x")])
    assert done.exit_code == 2 and "inside the store's runs/ folder" in done.output


def test_live_serves_foxglove_a_client_on_the_loopback_address(tmp_path):
    """``ddrive train --live``: a WebSocket client on 127.0.0.1 speaking Foxglove's protocol sees
    the channels advertised, subscribes, and receives the learning curve and the robot's pose; the
    test stops by itself (a deadline, and the training process is terminated)."""
    import socket
    import struct
    import subprocess
    import sys
    import time

    pytest.importorskip("foxglove", reason="--live needs the Foxglove SDK: pip install 'ddrive[live]' (.ci/run installs it)")
    client = pytest.importorskip("websockets.sync.client", reason="the test's client needs the websockets package (a dependency of the live extra)")
    import jsonschema

    from ddrive.runs.live import LEARNING_SCHEMA
    from ddrive.store import mcap_log

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    command = [sys.executable, "-c", "from ddrive.cli import main; main()", "train", "--steps", "40000", "--store", str(tmp_path), "--live", "--live-port", str(port)]
    training = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 90
    try:
        while True:
            try:
                ws = client.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"], open_timeout=2)
                break
            except OSError:
                assert time.monotonic() < deadline and training.poll() is None, "the server never came up"
                time.sleep(0.3)
        with ws:
            channels: dict[str, dict] = {}
            while set(channels) < {"/ddrive/learning", "/tf", "/goal", "/robot/footprint"}:
                message = ws.recv(timeout=max(1.0, deadline - time.monotonic()))
                if isinstance(message, str) and json.loads(message).get("op") == "advertise":
                    channels |= {c["topic"]: c for c in json.loads(message)["channels"]}
            assert channels["/tf"]["schemaName"] == "foxglove.FrameTransform"
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": channels["/ddrive/learning"]["id"]}, {"id": 2, "channelId": channels["/tf"]["id"]}]}))
            received: dict[int, dict] = {}
            while len(received) < 2:
                message = ws.recv(timeout=max(1.0, deadline - time.monotonic()))
                if isinstance(message, bytes) and message[0] == 1:  # message data: opcode, subscription, log time, payload
                    _, subscription, log_time = struct.unpack("<BIQ", message[:13])
                    received[subscription] = json.loads(message[13:]) | {"_log_time": log_time}
    finally:
        training.terminate()
        training.wait(timeout=30)
    learning, pose = received[1], received[2]
    jsonschema.validate({k: v for k, v in learning.items() if not k.startswith("_")}, LEARNING_SCHEMA)
    assert learning["step"] % 250 == 0 and learning["runs"] == 1 and learning["q_mean"] == pytest.approx(-learning["actor_loss"])
    assert learning["_log_time"] == learning["step"] * 5_000_000  # simulated time: 5 ms a transition
    jsonschema.validate({k: v for k, v in pose.items() if not k.startswith("_")}, mcap_log.schemas()["/tf"])
    assert pose["parent_frame_id"] == "odom" and pose["child_frame_id"] == "base_link"


def test_live_refuses_a_port_out_of_range(tmp_path):
    done = runner.invoke(app, ["train", "--steps", "10", "--store", str(tmp_path), "--live", "--live-port", "70000"])
    assert done.exit_code == 2 and "--live-port must be from 1 to 65535" in done.output


def test_the_evaluation_during_training_goes_to_tensorboard_as_sb3s_eval_scalars(tmp_path):
    args = ["train", "--steps", str(STEPS), "--seed", "6", "--eval-every", "500", "--eval-tests", "12", "--json"]
    result = runner.invoke(app, [*args, "--store", str(tmp_path / "store"), "--tensorboard", str(tmp_path / "tb")])
    assert result.exit_code == 0, result.output
    run_id = json.loads(result.stdout)["run_id"]
    scalars = _scalars(tmp_path / "tb" / run_id)
    import pyarrow.parquet as pq

    table = pq.read_table(tmp_path / "store" / "runs" / run_id / "train" / "evaluations.parquet").to_pylist()
    assert [s for s, _ in scalars["eval/success_rate"]] == [row["step"] for row in table] == [500, 1000, 1200]
    assert [v for _, v in scalars["eval/mean_J_xy"]] == pytest.approx([np.float32(row["mean_J_xy"]) for row in table])
