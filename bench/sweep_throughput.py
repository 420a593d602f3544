"""Sweep throughput: the population trainer on the paper's grid against SB3's DDPG, in one run.

    python bench/sweep_throughput.py [--steps 600]

ddrive: the 384 configurations of ``ddrive sweep --paper`` split into 2 worker processes of
192 runs each (one per core), as the sweep runs them, timed after the warm-up. SB3: its DDPG
with the same hyperparameters as 2 parallel processes, one per core. Prints run-steps/s of
both, their ratio, the projected wall time of the full sweep, and the peak memory.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import resource
import time


def ddrive_worker(half: int, steps: int, queue) -> None:
    import torch

    from ddrive.ddpg.trainer import PopulationTrainer
    from ddrive.sweep.grid import PAPER

    torch.set_num_threads(1)
    configs = PAPER.configs()[half::2]
    trainer = PopulationTrainer(configs, log_every=50)
    trainer.run(200)
    start = time.perf_counter()
    trainer.run(200 + steps)
    elapsed = time.perf_counter() - start
    peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    queue.put((len(configs) * steps / elapsed, peak_mib))


def sb3_worker(steps: int, queue) -> None:
    import sys
    from pathlib import Path

    import torch

    sys.path.insert(0, str(Path(__file__).parent))
    from train_throughput import sb3_rate

    torch.set_num_threads(1)
    queue.put(sb3_rate(steps))


def in_parallel(target, args_list) -> list:
    context = mp.get_context("spawn")
    queue = context.Queue()
    processes = [context.Process(target=target, args=(*args, queue)) for args in args_list]
    for p in processes:
        p.start()
    results = [queue.get() for _ in processes]
    for p in processes:
        p.join()
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=600, help="timed steps of each population")
    parser.add_argument("--sb3-steps", type=int, default=1500, help="timed steps of each SB3 process")
    args = parser.parse_args()
    ours = in_parallel(ddrive_worker, [(0, args.steps), (1, args.steps)])
    ddrive_rate = sum(rate for rate, _ in ours)
    peak = sum(mib for _, mib in ours)
    sb3_rate = sum(in_parallel(sb3_worker, [(args.sb3_steps,), (args.sb3_steps,)]))
    total = 384 * 160_000
    print(f"ddrive population trainer, 2 processes × 192 runs: {ddrive_rate:10,.0f} run-steps/s")
    print(f"Stable-Baselines3 DDPG, 2 processes × 1 run:        {sb3_rate:10,.0f} run-steps/s")
    print(f"ratio:                                              {ddrive_rate / sb3_rate:10.1f}x")
    print(f"projected training time of --paper (384 × 160,000):  {total / ddrive_rate / 60:10.1f} min (SB3: {total / sb3_rate / 3600:.1f} h)")
    print(f"peak memory of the 2 trainer processes:             {peak / 1024:10.2f} GiB")


if __name__ == "__main__":
    main()
