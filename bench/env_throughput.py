"""Robot-steps/s of the batched environment against Gymnasium's SyncVectorEnv, in one run.

    python bench/env_throughput.py [--seconds 2]

Each figure is the best of three timed windows; the ratio compares the two on this machine now.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

from ddrive.integrations.gym_env import DiffDriveEnv
from ddrive.sim.env import BatchedDiffDrive, RobotSpec


def best_rate(step, n_robots: int, seconds: float) -> float:
    """Robot-steps/s of ``step()``: the best of three windows of about ``seconds / 3``."""
    rates = []
    for _ in range(3):
        steps, start = 0, time.perf_counter()
        while (elapsed := time.perf_counter() - start) < seconds / 3:
            for _ in range(10):
                step()
            steps += 10
        rates.append(steps * n_robots / elapsed)
    return max(rates)


def batched_rate(n_robots: int, seconds: float, mixed: bool) -> float:
    costs = [f"c{i % 8 + 1}" for i in range(n_robots)] if mixed else ["c8"] * n_robots
    inputs = ["U" if i % 2 == 0 else "Omega" for i in range(n_robots)] if mixed else ["U"] * n_robots
    env = BatchedDiffDrive([RobotSpec(i, c, 0.8) for i, c in zip(inputs, costs, strict=True)], seeds=list(range(n_robots)))
    actions = np.random.default_rng(0).uniform(-1, 1, size=(n_robots, 2))
    return best_rate(lambda: env.step(actions), n_robots, seconds)


def sync_vector_rate(n_robots: int, seconds: float) -> float:
    envs = gym.vector.SyncVectorEnv([lambda: DiffDriveEnv("U", "c8", 0.8) for _ in range(n_robots)])
    envs.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, size=(n_robots, 2)).astype(np.float32)
    return best_rate(lambda: envs.step(actions), n_robots, seconds)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=2.0, help="time per measurement")
    args = parser.parse_args()
    print(f"{'P':>6} {'batched U,c8':>16} {'batched mixed':>16} {'SyncVectorEnv':>16} {'ratio':>8}")
    for n_robots in (1, 64, 4096):
        homogeneous = batched_rate(n_robots, args.seconds, mixed=False)
        mixed = batched_rate(n_robots, args.seconds, mixed=True)
        sync = sync_vector_rate(n_robots, args.seconds)
        print(f"{n_robots:>6} {homogeneous:>16,.0f} {mixed:>16,.0f} {sync:>16,.0f} {homogeneous / sync:>7.0f}x")
    print("robot-steps/s; ratio = batched (U, c8) / SyncVectorEnv at the same P")


if __name__ == "__main__":
    main()
