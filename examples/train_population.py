"""Train several runs as one population with the library API, then validate each.

    python examples/train_population.py --store artifacts --costs c3,c8 --seeds 4 --steps 160000

This is how docs/results/u-c3-c8.md was produced. The `ddrive sweep` command does the same
for whole grids, with sharding and resumption across processes.
"""

from __future__ import annotations

import argparse
import json
import time

from ddrive.learn.config import TrainConfig
from ddrive.pipeline import TrainOptions, evaluate_run, train_population
from ddrive.store.files import Store


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--store", default="artifacts")
    parser.add_argument("--input", default="U")
    parser.add_argument("--costs", default="c3,c8")
    parser.add_argument("--noise", default="gaussian")
    parser.add_argument("--delta", type=float, default=0.8)
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--steps", type=int, default=160_000)
    args = parser.parse_args()
    configs = [
        TrainConfig(input_type=args.input, cost=cost, noise=args.noise, delta=args.delta, seed=seed, steps=args.steps)
        for cost in args.costs.split(",")
        for seed in range(args.seeds)
    ]
    store = Store(args.store)
    started = time.perf_counter()
    results = train_population(configs, store, TrainOptions(checkpoint_every=20_000))
    wall = time.perf_counter() - started
    summary = []
    for config, result in zip(configs, results, strict=True):
        means = evaluate_run(result.run_id, store).means if result.status == "done" else None
        summary.append({"run_id": result.run_id, "cost": config.cost, "seed": config.seed, "status": result.status, "means": means})
    print(json.dumps({"train_wall_seconds": wall, "runs": summary}, indent=2))


if __name__ == "__main__":
    main()
