"""Sweep throughput: the population trainer on the paper's grid against SB3's DDPG, in one run.

    python bench/sweep_throughput.py [--steps 600]

ddrive: the 384 configurations of ``ddrive sweep --paper`` split into 2 worker processes of
192 runs each (one per core), as the sweep runs them, timed after the warm-up. SB3: its DDPG
with the same hyperparameters as 2 parallel processes, one per core. Prints run-steps/s of
both, their ratio, the projected wall time of the full sweep, and the peak memory. The two
alternate for ``--rounds`` rounds, because this machine's speed drifts by tens of percent over
minutes; the figures printed last are the medians (the ratio is the median of each round's).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import resource
import statistics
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
    parser.add_argument("--rounds", type=int, default=5, help="alternate ddrive and SB3 this many times (the machine's speed drifts)")
    args = parser.parse_args()
    rounds = []
    for r in range(args.rounds):
        ours = in_parallel(ddrive_worker, [(0, args.steps), (1, args.steps)])
        sb3 = sum(in_parallel(sb3_worker, [(args.sb3_steps,), (args.sb3_steps,)]))
        rounds.append((sum(rate for rate, _ in ours), sb3, sum(mib for _, mib in ours)))
        print(f"round {r + 1}: ddrive {rounds[-1][0]:,.0f} run-steps/s, SB3 {sb3:,.0f} run-steps/s, ratio {rounds[-1][0] / sb3:.1f}x", flush=True)
    ddrive_rate = statistics.median(r[0] for r in rounds)
    sb3_rate = statistics.median(r[1] for r in rounds)
    ratio = statistics.median(r[0] / r[1] for r in rounds)
    peak = max(r[2] for r in rounds)
    total = 384 * 160_000
    print(f"medians over {len(rounds)} rounds:")
    print(f"ddrive population trainer, 2 processes × 192 runs: {ddrive_rate:10,.0f} run-steps/s")
    print(f"Stable-Baselines3 DDPG, 2 processes × 1 run:        {sb3_rate:10,.0f} run-steps/s")
    print(f"ratio:                                              {ratio:10.1f}x")
    print(f"projected training time of --paper (384 × 160,000):  {total / ddrive_rate / 60:10.1f} min (SB3: {total / sb3_rate / 3600:.1f} h)")
    print(f"peak memory of the 2 trainer processes:             {peak / 1024:10.2f} GiB")


if __name__ == "__main__":
    main()
