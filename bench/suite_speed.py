"""How long the robustness suite takes: 11 scenarios × 1000 tests of one run, on one core.

    python bench/suite_speed.py

Trains a short run of the recommended recipe into a temporary store (the weights do not change
the cost of a rollout), then times, in the same process, alternating:
- ``ddrive eval RUN --suite robustness`` (the library call behind it, artifacts included);
- its peer: the plain validation of the same 11,000 tests' worth of rollouts (11 × 1000 start
  states, no perturbation, no artifacts), which is the least a suite can cost.
Target: the suite under 30 s.
"""

from __future__ import annotations

import tempfile
import time

import numpy as np
import torch

from ddrive.evaluate.indicators import validate_starts
from ddrive.evaluate.suites import ROBUSTNESS
from ddrive.learn.config import TrainConfig
from ddrive.learn.policy import ActorPolicy
from ddrive.learn.recipes import recipe_fields
from ddrive.pipeline import RunRecord, TrainOptions, load_actor, train
from ddrive.runs.suite_runs import evaluate_suite
from ddrive.sim.rollout import held_policy
from ddrive.store.files import Store

ROUNDS = 3
MEASURED_RECIPE = "parking+relnoise+td3"
"""The recipe whose figures docs/evaluation.md records."""


def main() -> None:
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as folder:
        store = Store(folder)
        config = TrainConfig(steps=2000, cost="c8", delta=1.0, **recipe_fields(MEASURED_RECIPE))
        run = train(config, store, TrainOptions(checkpoint_every=10_000))
        actor = ActorPolicy(config, load_actor(run.path, RunRecord.read(run.path)))
        starts = np.concatenate([s.start_states(1000) for s in ROBUSTNESS])
        suite_times, plain_times = [], []
        for _ in range(ROUNDS):
            started = time.perf_counter()
            evaluate_suite([run.path], store, "robustness", 1000)
            suite_times.append(time.perf_counter() - started)
            started = time.perf_counter()
            validate_starts(held_policy(actor, config.action_repeat), [config.robot_spec], starts)
            plain_times.append(time.perf_counter() - started)
    suite, plain = float(np.median(suite_times)), float(np.median(plain_times))
    print(f"robustness suite, 11 scenarios x 1000 tests, one run, one core: {', '.join(f'{t:.2f}' for t in suite_times)} s (median {suite:.2f} s)")
    print(f"peer, plain validation of the same 11,000 start states:        {', '.join(f'{t:.2f}' for t in plain_times)} s (median {plain:.2f} s)")
    print(f"suite / peer: {suite / plain:.2f}; target: the suite under 30 s ({'met' if suite < 30 else 'NOT met'})")


if __name__ == "__main__":
    main()
