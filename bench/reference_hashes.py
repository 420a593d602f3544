"""Reference hashes: the bits a refactor must not change, printed for a fixed set of populations.

    python bench/reference_hashes.py            # prints one line per population, and run ids

Each population trains a few thousand steps in one process and is hashed whole (sha256 of its
actors, critics, target networks, Adam moments, replay memory, episode rows and step log).
Run it before and after a change on the same machine: equal lines mean the change kept every
stored result (the paper sweep's and the recipes' runs) bit for bit. The hashes are machine
specific, as ddrive's determinism is (docs/artifacts.md); the run ids are not.
"""

from __future__ import annotations

import hashlib

import numpy as np
import torch

from ddrive.learn.config import TrainConfig
from ddrive.learn.recipes import recipe_fields
from ddrive.learn.trainer import PopulationTrainer

PAPER_MIX = [
    dict(input_type="U", cost="c3", noise="gaussian", delta=1.0, seed=0),
    dict(input_type="Omega", cost="c8", noise="ou", delta=0.8, seed=1),
    dict(input_type="U", cost="c5", noise="ou", delta=1.2, seed=2, profile="paper"),
    dict(input_type="Omega", cost="c1", noise="gaussian", delta=1.0, seed=3, timeout_terminal=True),
]


def populations() -> dict[str, list[TrainConfig]]:
    recipe = lambda name, **kw: [TrainConfig(**(c | kw | recipe_fields(name))) for c in PAPER_MIX[:3]]  # noqa: E731
    out = {
        "paper mix of 4": [TrainConfig(**c, steps=3000) for c in PAPER_MIX],
        "parking+relnoise of 3": recipe("parking+relnoise", steps=600),
        "parking+relnoise+td3 of 3": recipe("parking+relnoise+td3", steps=600),
        "parking+relnoise+sincos of 3": recipe("parking+relnoise+sincos", steps=600),
        "paper+batch+wide of 2": [TrainConfig(**(c | recipe_fields("paper+batch+wide")), steps=1500) for c in PAPER_MIX[:2]],
    }
    from ddrive.learn.native import unavailable_reason

    if unavailable_reason() is None:
        out["native paper mix of 4"] = [TrainConfig(**c, steps=3000, engine="native") for c in PAPER_MIX]
        out["native parking+relnoise+td3 of 3"] = recipe("parking+relnoise+td3", steps=1500, engine="native")
        out["native recommended of 3"] = recipe("recommended", steps=1500, engine="native")
    return out


def population_hash(configs: list[TrainConfig]) -> str:
    trainer = PopulationTrainer(configs)
    trainer.run()
    digest = hashlib.sha256()
    nets = trainer.nets
    for tensor in (nets.actor, nets.critic, nets.actor_target, nets.critic_target, nets.actor_adam.m, nets.actor_adam.v, nets.critic_adam.m, nets.critic_adam.v, trainer.replay.data):
        digest.update(tensor.numpy().tobytes())
    for m, table in enumerate(trainer.recorder.step_tables()):
        digest.update(np.ascontiguousarray(table).tobytes())
        digest.update(repr(trainer.recorder.rows[m]).encode())
    return digest.hexdigest()


def main() -> None:
    torch.set_num_threads(1)
    for name, configs in populations().items():
        print(f"{name:32s} {population_hash(configs)}")
    for name in ("paper", "parking", "parking+relnoise+td3"):
        print(f"run id {name:25s} {TrainConfig(**recipe_fields(name)).run_id}")


if __name__ == "__main__":
    main()
