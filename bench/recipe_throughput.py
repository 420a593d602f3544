"""The recommended recipe's throughput: each native vector path, the torch engine and SB3's TD3, in one run.

    python bench/recipe_throughput.py [--steps 600] [--sb3-steps 400] [--rounds 3]

ddrive: the 64 runs of the recommended recipe over the eight costs (parking+relnoise+td3,
U and Ω × c1 … c8 × seeds 0–3, δ = 1.0), split into 2 worker processes of 32 runs (one per
core) as ``ddrive sweep`` runs them, timed after the warm-up: the native engine once on each
vector path this CPU runs (``DDRIVE_NATIVE_ISA=avx512|avx2|generic``), then the torch engine.
A run-step is one transition: one action held for 10 steps of ΔT, then one gradient step.

SB3: its TD3 with the same settings, 2 processes of one run: the actions held by a frame-skip
wrapper (10 steps of ΔT, rewards summed), rewards × 0.1, Gaussian noise of 0.3 × each action's
limit, twin critics, policy delay 2, target noise 0.2 clipped at 0.5 (SB3 applies it in its
[−1, 1] action space, which is ddrive's fraction of each action's scale), actor 16×3, critics
32×3, batch 32, τ = 0.001, γ = 0.99, learning rate 0.001, warm-up 100, one gradient step per
transition, on one torch thread. SB3 has no noise floor or annealing; the noise costs the same.

The trainers alternate for ``--rounds`` rounds, because this machine's speed drifts by tens
of percent over minutes; the figures printed last are medians (a ratio is the median of each
round's ratio).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

RUNS = 64
TRANSITIONS = 160_000
REPEAT = 10
MEASURED_RECIPE = "parking+relnoise+td3"
"""The recipe whose figures docs/benchmarks.md records (the recommended one until issue 17)."""


def recipe_configs(engine: str):
    from ddrive.learn.config import TrainConfig
    from ddrive.learn.recipes import recipe_fields

    return [
        TrainConfig(**recipe_fields(MEASURED_RECIPE), input_type=i, cost=f"c{c}", delta=1.0, seed=s, engine=engine)
        for i in ("U", "Omega") for c in range(1, 9) for s in range(4)
    ]


def ddrive_worker(half: int, steps: int, engine: str, isa: str | None, queue) -> None:
    if isa is not None:
        os.environ["DDRIVE_NATIVE_ISA"] = isa
    import torch

    from ddrive.learn.trainer import PopulationTrainer

    torch.set_num_threads(1)
    configs = recipe_configs(engine)[half::2]
    trainer = PopulationTrainer(configs, log_every=50)
    trainer.run(200)
    start = time.perf_counter()
    trainer.run(200 + steps)
    queue.put(len(configs) * steps / (time.perf_counter() - start))


def sb3_worker(steps: int, seed: int, queue) -> None:
    import gymnasium as gym
    import numpy as np
    import torch
    from stable_baselines3 import TD3
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.noise import NormalActionNoise

    from ddrive.integrations.gym_env import DiffDriveEnv

    class HeldActions(gym.Wrapper):
        """Frame skip: each action held for ``repeat`` steps of ΔT or until the episode ends, rewards summed."""

        def __init__(self, env, repeat: int) -> None:
            super().__init__(env)
            self.repeat = repeat

        def step(self, action):
            total = 0.0
            for _ in range(self.repeat):
                obs, reward, terminated, truncated, info = self.env.step(action)
                total += float(reward)
                if terminated or truncated:
                    break
            return obs, total, terminated, truncated, info

    torch.set_num_threads(1)
    base = DiffDriveEnv("U", "c8", 1.0)
    limits = np.asarray(base.action_space.high, dtype=np.float64)
    env = gym.wrappers.TransformReward(HeldActions(base, REPEAT), lambda r: 0.1 * r)
    model = TD3(
        "MlpPolicy", env, learning_rate=1e-3, buffer_size=100_000, learning_starts=100, batch_size=32, tau=0.001, gamma=0.99,
        train_freq=1, gradient_steps=1, action_noise=NormalActionNoise(np.zeros(2), 0.3 * limits),
        policy_delay=2, target_policy_noise=0.2, target_noise_clip=0.5,
        policy_kwargs={"net_arch": {"pi": [16, 16, 16], "qf": [32, 32, 32]}}, seed=seed, device="cpu", verbose=0,
    )
    model.set_logger(Logger(folder=None, output_formats=[]))
    model.learn(200)
    start = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    queue.put(steps / (time.perf_counter() - start))


def in_parallel(target, args_list) -> float:
    """Start one process per argument tuple, at once; the sum of their rates."""
    from sweep_throughput import in_parallel as each

    return sum(each(target, args_list))


def native_paths() -> list[str]:
    """The vector paths this machine runs, each built once here (not in both workers at once)."""
    from ddrive.learn import native

    reason = native.unavailable_reason()
    if reason is not None:
        print(f"native engine skipped: {reason}")
        return []
    for isa in native.runnable_isas():
        native.library(isa)
    native.prepare()
    return list(native.runnable_isas())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=600, help="timed transitions of each population")
    parser.add_argument("--sb3-steps", type=int, default=400, help="timed transitions of each SB3 process")
    parser.add_argument("--rounds", type=int, default=3, help="alternate the trainers this many times (the machine's speed drifts)")
    args = parser.parse_args()
    paths = native_paths()
    trainers = [(f"native {isa}", "native", isa) for isa in paths] + [("torch", "torch", None)]
    rounds: list[dict[str, float]] = []
    for r in range(args.rounds):
        measured = {name: in_parallel(ddrive_worker, [(0, args.steps, engine, isa), (1, args.steps, engine, isa)]) for name, engine, isa in trainers}
        measured["SB3 TD3"] = in_parallel(sb3_worker, [(args.sb3_steps, 0), (args.sb3_steps, 1)])
        rounds.append(measured)
        print(f"round {r + 1}: " + ", ".join(f"{name} {rate:,.0f}" for name, rate in measured.items()) + " run-steps/s", flush=True)

    def median(name: str) -> float:
        return statistics.median(m[name] for m in rounds)

    def ratio(a: str, b: str) -> float:
        return statistics.median(m[a] / m[b] for m in rounds)

    total = RUNS * TRANSITIONS
    print(f"\nmedians over {len(rounds)} rounds, 2 processes each (the recommended recipe's 64 runs as 2 × 32; SB3 as 2 × 1):")
    for name in rounds[0]:
        print(f"  {name:15s} {median(name):9,.0f} run-steps/s  {ratio(name, 'SB3 TD3'):7.1f}x SB3 TD3  "
              f"64 runs × 160,000 transitions: {total / median(name) / 60:7.1f} min of training")
    if paths:
        best = f"native {paths[0]}"
        if "avx2" in paths and "avx512" in paths:
            print(f"AVX2 path / AVX-512 path:    {ratio('native avx2', 'native avx512'):5.2f}  (target >= 0.70)")
        print(f"generic path / torch engine: {ratio('native generic', 'torch'):5.2f}  (target >= 1.5)")
        print(f"{best} / SB3 TD3:    {ratio(best, 'SB3 TD3'):5.1f}x (target >= 100)")


if __name__ == "__main__":
    main()
