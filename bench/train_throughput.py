"""Training throughput of one run: ddrive against Stable-Baselines3's DDPG, in the same run.

    python bench/train_throughput.py [--steps 3000]

Both train U, c8, Gaussian noise (σ = 1), δ = 0.8 with the paper's hyperparameters: actor
16×3, critic 32×3, batch 32, τ = 0.001, learning rate 0.001, warm-up 100, replay 100,000,
one gradient step per environment step, on one torch thread. SB3 steps the Gymnasium
environment ``ddrive/DiffDrive-v0``; ddrive's trainer steps the batched NumPy environment
built on the same functions, so the figure also reports how much the Gymnasium environment's
own step would add to ddrive's time per step.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from ddrive.integrations.gym_env import DiffDriveEnv
from ddrive.learn.config import TrainConfig
from ddrive.learn.trainer import PopulationTrainer
from ddrive.sim.env import BatchedDiffDrive


def ddrive_rate(steps: int, engine: str = "torch") -> float:
    trainer = PopulationTrainer([TrainConfig(steps=steps + 200, engine=engine)])
    trainer.run(200)  # past the warm-up: every timed step has a gradient step
    start = time.perf_counter()
    trainer.run(steps + 200)
    return steps / (time.perf_counter() - start)


def sb3_rate(steps: int) -> float:
    from stable_baselines3 import DDPG
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.noise import NormalActionNoise

    env = DiffDriveEnv("U", "c8", 0.8)
    model = DDPG(
        "MlpPolicy",
        env,
        learning_rate=1e-3,
        buffer_size=100_000,
        learning_starts=100,
        batch_size=32,
        tau=0.001,
        gamma=0.99,
        train_freq=1,
        gradient_steps=1,
        action_noise=NormalActionNoise(np.zeros(2), np.ones(2)),
        policy_kwargs={"net_arch": {"pi": [16, 16, 16], "qf": [32, 32, 32]}},
        seed=0,
        device="cpu",
        verbose=0,
    )
    model.set_logger(Logger(folder=None, output_formats=[]))  # SB3's default logger leaves a folder in /tmp per call
    model.learn(200)
    start = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - start)


def env_step_seconds(steps: int = 5000) -> tuple[float, float]:
    """Seconds per step of the Gymnasium env and of the batched env at P = 1."""
    gym_env = DiffDriveEnv("U", "c8", 0.8)
    gym_env.reset(seed=0)
    action = np.array([0.1, 0.0], dtype=np.float32)
    start = time.perf_counter()
    for _ in range(steps):
        gym_env.step(action)
    gym_time = (time.perf_counter() - start) / steps
    batched = BatchedDiffDrive([gym_env_spec()], seeds=[0])
    actions = np.array([[0.1, 0.0]])
    start = time.perf_counter()
    for _ in range(steps):
        batched.step(actions)
    return gym_time, (time.perf_counter() - start) / steps


def gym_env_spec():
    from ddrive.sim.env import RobotSpec

    return RobotSpec("U", "c8", 0.8)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=3000, help="timed training steps per library")
    args = parser.parse_args()
    torch.set_num_threads(1)
    ours = ddrive_rate(args.steps)
    theirs = sb3_rate(args.steps)
    gym_step, batched_step = env_step_seconds()
    through_gym = 1.0 / (1.0 / ours + gym_step - batched_step)
    print(f"ddrive (batched env, P = 1)      {ours:8.0f} env steps/s, one gradient step each")
    print(f"Stable-Baselines3 DDPG (gym env) {theirs:8.0f} env steps/s, one gradient step each")
    print(f"ratio ddrive / SB3               {ours / theirs:8.2f}x")
    print(f"env step: gymnasium {gym_step * 1e6:.1f} µs, batched {batched_step * 1e6:.1f} µs")
    print(f"ddrive if it stepped the gym env {through_gym:8.0f} steps/s, ratio {through_gym / theirs:.2f}x")
    native = native_rate(args.steps)
    if native is not None:
        print(f"ddrive, native engine (P = 1)    {native:8.0f} env steps/s, ratio {native / theirs:.2f}x SB3, {native / ours:.2f}x torch engine")


def native_rate(steps: int) -> float | None:
    """The native engine's rate, or None (with the reason) where it cannot run."""
    from ddrive.learn.native import unavailable_reason

    reason = unavailable_reason()
    if reason is not None:
        print(f"native engine skipped: {reason}")
        return None
    return ddrive_rate(steps, "native")

if __name__ == "__main__":
    main()
