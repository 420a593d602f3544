"""This checkout's training speed against another checkout's, in one run: what a refactor must keep.

    python bench/revision_speed.py BASELINE_FOLDER [--rounds 5] [--steps 600]

    git worktree add /tmp/baseline 5fb03da        # e.g. the tree before issue 27
    python bench/revision_speed.py /tmp/baseline

Measures what ``bench/recipe_throughput.py`` and ``bench/sweep_throughput.py`` time for ddrive,
on both trees, alternating tree by tree and round by round, because this machine's speed drifts
by tens of percent over minutes:

- the recipe: the 64 runs of ``parking+relnoise+td3`` over the eight costs as 2 processes of
  32 runs, on every native vector path this CPU runs and on the torch engine;
- the paper's sweep: its 384 runs as 2 processes of 192, on the torch and the native engine.

Each figure is run-steps per CPU-second (the two processes' sum) after a warm-up of 200
transitions: CPU time, not wall time, because on a shared virtual machine the wall clock also
counts what other tenants take. The ratio printed last is the median over the rounds of this
tree's figure over the baseline's measured next to it. Either
tree may use the module names from before or after issue 27 (``ddrive.ddpg`` or ``ddrive.learn``).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent

WORKER = r"""
import json, os, sys, time
half, steps, grid, engine = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3], sys.argv[4]
import torch
import ddrive
if os.path.isdir(os.path.join(os.path.dirname(ddrive.__file__), "learn")):  # not by ImportError: an editable install maps ddrive.learn to its own tree
    from ddrive.learn.config import TrainConfig
    from ddrive.learn.recipes import recipe_fields
    from ddrive.learn.trainer import PopulationTrainer
else:  # a tree from before issue 27
    from ddrive.ddpg.config import TrainConfig
    from ddrive.ddpg.recipes import recipe_fields
    from ddrive.ddpg.trainer import PopulationTrainer
from ddrive.sweep.grid import PAPER
import dataclasses
assert sys.modules[PopulationTrainer.__module__].__file__.startswith(os.path.dirname(ddrive.__file__)), "a module from another tree"
torch.set_num_threads(1)
if grid == "recipe":
    configs = [TrainConfig(**recipe_fields("parking+relnoise+td3"), input_type=i, cost=f"c{c}", delta=1.0, seed=s, engine=engine)
               for i in ("U", "Omega") for c in range(1, 9) for s in range(4)]
else:
    configs = [dataclasses.replace(c, engine=engine) for c in PAPER.configs()]
configs = configs[half::2]
trainer = PopulationTrainer(configs, log_every=50)
trainer.run(200)
start, cpu = time.perf_counter(), time.process_time()
trainer.run(200 + steps)
print(json.dumps([len(configs) * steps / (time.perf_counter() - start), len(configs) * steps / (time.process_time() - cpu)]))
"""


def rate(tree: Path, steps: int, grid: str, engine: str, isa: str | None) -> float:
    """Run-steps per CPU-second of two worker processes of ``tree`` at once, one per half of the
    runs (each on one thread: its CPU time is its work, without the time other tenants of a
    shared machine take from it, which made wall-clock ratios swing by ±20 % here)."""
    env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS="1")
    env.pop("DDRIVE_NATIVE_ISA", None)
    if isa is not None:
        env["DDRIVE_NATIVE_ISA"] = isa
    workers = [
        subprocess.Popen([sys.executable, "-c", WORKER, str(half), str(steps), grid, engine], cwd=tree, env=env, stdout=subprocess.PIPE, text=True)
        for half in (0, 1)
    ]
    rates = []
    for worker in workers:
        out, _ = worker.communicate()
        if worker.returncode:
            raise SystemExit(f"a worker of {tree} failed ({grid}, {engine}, {isa})")
        rates.append(json.loads(out.strip().splitlines()[-1])[1])
    return sum(rates)


def native_paths(tree: Path) -> list[str]:
    """The native vector paths this CPU runs, built once by ``tree`` before timing."""
    probe = (
        "import ddrive, os\nif os.path.isdir(os.path.join(os.path.dirname(ddrive.__file__), 'learn')):\n from ddrive.learn import native\nelse:\n from ddrive.ddpg import native\n"
        "import json\nr = native.unavailable_reason()\n"
        "if r is None:\n  [native.library(i) for i in native.runnable_isas()]; native.prepare()\n"
        "print(json.dumps([] if r else list(native.runnable_isas())))"
    )
    out = subprocess.run([sys.executable, "-c", probe], cwd=tree, env=dict(os.environ, PYTHONPATH=str(tree)), capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("baseline", type=Path, help="the other checkout's folder (its ddrive/ is imported)")
    parser.add_argument("--rounds", type=int, default=5, help="alternate the trees this many times (the machine's speed drifts)")
    parser.add_argument("--steps", type=int, default=600, help="timed transitions of each population")
    args = parser.parse_args()
    trees = {"baseline": args.baseline.resolve(), "this tree": HERE}
    paths = native_paths(trees["this tree"])
    native_paths(trees["baseline"])
    measures = [("recipe", "native", isa) for isa in paths] + [("recipe", "torch", None), ("paper sweep", "torch", None)]
    measures += [("paper sweep", "native", None)] if paths else []
    rounds: list[dict[str, dict[str, float]]] = []
    for r in range(args.rounds):
        measured: dict[str, dict[str, float]] = {}
        for grid, engine, isa in measures:
            name = f"{grid}, {engine}" + (f" {isa}" if isa else "")
            order = list(trees.items()) if r % 2 == 0 else list(trees.items())[::-1]  # who goes first alternates
            measured[name] = {label: rate(tree, args.steps, "recipe" if grid == "recipe" else "paper", engine, isa) for label, tree in order}
        rounds.append(measured)
        print(f"round {r + 1}: " + "; ".join(f"{n} {m['this tree'] / m['baseline']:.3f}" for n, m in measured.items()), flush=True)
    print(f"\nmedians over {len(rounds)} rounds (run-steps per CPU-second, 2 processes each):")
    for name in rounds[0]:
        base = statistics.median(m[name]["baseline"] for m in rounds)
        this = statistics.median(m[name]["this tree"] for m in rounds)
        ratio = statistics.median(m[name]["this tree"] / m[name]["baseline"] for m in rounds)
        print(f"  {name:24s} baseline {base:9,.0f}  this tree {this:9,.0f}  ratio {ratio:.3f}")


if __name__ == "__main__":
    main()
