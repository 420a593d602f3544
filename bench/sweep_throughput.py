"""Sweep throughput: the population trainer on the paper's grid against SB3's DDPG, in one run.

    python bench/sweep_throughput.py [--steps 600] [--engines torch,native]

ddrive: the 384 configurations of ``ddrive sweep --paper`` split into 2 worker processes of
192 runs each (one per core), as the sweep runs them, timed after the warm-up, once with each
engine (torch, and native where the CPU and a C compiler allow it). SB3: its DDPG with the
same hyperparameters as 2 parallel processes, one per core. Prints run-steps/s of each,
the ratios, the projected wall time of the full sweep, and the peak memory. They alternate
for ``--rounds`` rounds, because this machine's speed drifts by tens of percent over
minutes; the figures printed last are the medians (a ratio is the median of each round's).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import resource
import statistics
import time


def ddrive_worker(half: int, steps: int, engine: str, queue) -> None:
    import dataclasses

    import torch

    from ddrive.learn.trainer import PopulationTrainer
    from ddrive.sweep.grid import PAPER

    torch.set_num_threads(1)
    configs = [dataclasses.replace(c, engine=engine) for c in PAPER.configs()[half::2]]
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


def available_engines(wanted: list[str]) -> list[str]:
    """The engines asked for that can run here (the native one needs AVX-512 and a C compiler)."""
    from ddrive.learn.native import unavailable_reason

    reason = unavailable_reason() if "native" in wanted else None  # built once here, not in both workers at once
    if reason is not None:
        print(f"native engine skipped: {reason}")
        wanted = [e for e in wanted if e != "native"]
    return wanted


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=600, help="timed steps of each population")
    parser.add_argument("--sb3-steps", type=int, default=1500, help="timed steps of each SB3 process")
    parser.add_argument("--rounds", type=int, default=5, help="alternate the trainers this many times (the machine's speed drifts)")
    parser.add_argument("--engines", default="torch,native", help="comma-separated ddrive engines to time: torch, native")
    args = parser.parse_args()
    engines = available_engines([e.strip() for e in args.engines.split(",") if e.strip()])
    rounds: list[dict] = []
    for r in range(args.rounds):
        measured = {}
        for engine in engines:
            ours = in_parallel(ddrive_worker, [(0, args.steps, engine), (1, args.steps, engine)])
            measured[engine] = (sum(rate for rate, _ in ours), sum(mib for _, mib in ours))
        sb3 = sum(in_parallel(sb3_worker, [(args.sb3_steps,), (args.sb3_steps,)]))
        rounds.append({"sb3": sb3, **measured})
        text = ", ".join(f"ddrive {e} {measured[e][0]:,.0f} run-steps/s ({measured[e][0] / sb3:.1f}x)" for e in engines)
        print(f"round {r + 1}: {text}, SB3 {sb3:,.0f} run-steps/s", flush=True)
    sb3_rate = statistics.median(r["sb3"] for r in rounds)
    total = 384 * 160_000
    print(f"medians over {len(rounds)} rounds:")
    print(f"Stable-Baselines3 DDPG, 2 processes × 1 run:          {sb3_rate:10,.0f} run-steps/s (--paper would take {total / sb3_rate / 3600:.1f} h)")
    for engine in engines:
        rate = statistics.median(r[engine][0] for r in rounds)
        ratio = statistics.median(r[engine][0] / r["sb3"] for r in rounds)
        peak = max(r[engine][1] for r in rounds)
        print(f"ddrive, engine {engine:6s}, 2 processes × 192 runs: {rate:10,.0f} run-steps/s, ratio {ratio:6.1f}x, "
              f"--paper projected {total / rate / 60:5.1f} min, peak memory of the 2 processes {peak / 1024:5.2f} GiB")


if __name__ == "__main__":
    main()
