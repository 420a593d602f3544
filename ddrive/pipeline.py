"""Train and validate runs in a store: the functions most callers need, in one place.

    from ddrive.pipeline import TrainConfig, Store, train, evaluate_run
    result = train(TrainConfig(cost="c3"), Store("artifacts"))
    evaluate_run(result.run_id, Store("artifacts"))

They live in ``ddrive.runs`` (training, validation, artifacts, the run record).
"""

from __future__ import annotations

from ddrive.learn.config import TrainConfig
from ddrive.runs.training import Progress, RunResult, TrainOptions, train, train_population
from ddrive.runs.validation import EvalResult, evaluate_controller, evaluate_run, evaluate_runs, is_evaluated
from ddrive.store.artifacts import (
    ACTOR_FILE,
    EPISODES_MCAP,
    EPISODES_PARQUET,
    TESTS_MCAP,
    TESTS_PARQUET,
    TRAINING_ARTIFACTS,
    actor_bytes,
    damaged_artifacts,
    load_actor,
    safetensors_bytes,
)
from ddrive.store.files import Store
from ddrive.store.inventory import warn_about_damage
from ddrive.store.record import RunRecord

__all__ = [
    "ACTOR_FILE", "EPISODES_MCAP", "EPISODES_PARQUET", "TESTS_MCAP", "TESTS_PARQUET", "TRAINING_ARTIFACTS",
    "EvalResult", "Progress", "RunRecord", "RunResult", "Store", "TrainConfig", "TrainOptions",
    "actor_bytes", "damaged_artifacts", "evaluate_controller", "evaluate_run", "evaluate_runs", "is_evaluated",
    "load_actor", "safetensors_bytes", "train", "train_population", "warn_about_damage",
]
