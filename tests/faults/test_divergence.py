"""A run forced to NaN by an absurd learning rate is marked failed with its reason, and the
rest of its sweep goes on: the healthy runs finish and are validated."""

from __future__ import annotations

from dataclasses import replace

import pytest

from ddrive.pipeline import TrainOptions
from ddrive.store.files import Store, read_run_json
from ddrive.sweep.grid import SweepSpec
from ddrive.sweep.runner import run_sweep

pytestmark = pytest.mark.faults


class MixedSpec(SweepSpec):
    """The grid, plus the same runs with an absurd learning rate (a second population)."""

    def configs(self):
        healthy = super().configs()
        return healthy + [replace(c, actor_lr=1e30, critic_lr=1e30) for c in healthy]


def test_a_diverging_run_fails_with_its_reason_and_the_sweep_goes_on(tmp_path):
    spec = MixedSpec(inputs=("U", "Omega"), costs=("c2",), noises=("gaussian",), deltas=(1.0,), seeds=1, steps=600)
    result = run_sweep(spec, Store(tmp_path), jobs=1, n_tests=3, options=TrainOptions(checkpoint_every=300))
    assert result.counts == {"done": 2, "failed": 2}
    for run in result.runs:
        record = read_run_json(Store(tmp_path).run_dir(run["run_id"]))
        if record["config"]["actor_lr"] == 1e30:
            assert record["status"] == "failed" and ("non-finite" in record["reason"] or "NaN" in record["reason"]) and "eval" not in record
        else:
            assert record["status"] == "done" and record["eval"]["tests"] == 3
    assert run_sweep(spec, Store(tmp_path), jobs=1, n_tests=3).counts == {"done": 2, "failed": 2}  # a rerun keeps both
