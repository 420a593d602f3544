"""``ddrive sweep``: train and validate a grid of runs."""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from ddrive.cli.choices import ProfileChoice
from ddrive.cli.run_cmd import DEFAULT_STORE, JsonOption, StoreOption
from ddrive.cli.switches import (
    AnnealOption,
    BatchOption,
    EngineOption,
    GammaOption,
    HiddenOption,
    NoiseFloorOption,
    NoiseRelativeOption,
    NoiseSigmaOption,
    ObservationOption,
    RepeatOption,
    RewardScaleOption,
)


def _split(text: str) -> list[str]:
    return [part.strip() for part in text.split(",") if part.strip()]


def sweep(
    inputs: Annotated[str, typer.Option(help="Comma-separated input types: U, Omega.")] = "U,Omega",
    costs: Annotated[str, typer.Option(help="Comma-separated costs out of c1 … c8.")] = "c1,c2,c3,c4,c5,c6,c7,c8",
    noises: Annotated[str, typer.Option(help="Comma-separated noises: gaussian, ou.")] = "gaussian,ou",
    deltas: Annotated[str, typer.Option(help="Comma-separated δ values out of 0.8, 1.0, 1.2.")] = "0.8,1.0,1.2",
    seeds: Annotated[int, typer.Option(help="Seeds 0 … N−1 of every configuration.")] = 4,
    steps: Annotated[int, typer.Option(help="Training steps of every run.")] = 160_000,
    profile: Annotated[ProfileChoice, typer.Option(help="bounded (tanh actor, clipped actions) or paper (linear actor, unbounded).")] = ProfileChoice.bounded,
    paper: Annotated[bool, typer.Option("--paper", help="The paper's grid: 2 inputs × 8 costs × 2 noises × 3 δ × 4 seeds = 384 runs of 160,000 steps (overrides the axes and --steps).")] = False,
    store: StoreOption = DEFAULT_STORE,
    jobs: Annotated[Optional[int], typer.Option(help="Worker processes, each training a population on its share of the cores (default: one per core this process may use, from its CPU affinity, e.g. under taskset or Slurm).")] = None,
    shard: Annotated[Optional[str], typer.Option(help="Take shard I of N of the grid, 'I/N' with 0 <= I < N, for job arrays; the N shards cover the grid exactly.")] = None,
    tests: Annotated[int, typer.Option(help="Validation tests per run.")] = 10,
    checkpoint_every: Annotated[int, typer.Option(help="Checkpoint every run every N steps; rerun the same command to resume.")] = 10_000,
    log_every: Annotated[int, typer.Option(help="Log every k-th training episode of each run to MCAP.")] = 50,
    backend: Annotated[str, typer.Option(help="local (processes on this machine) or ray (tasks on a Ray cluster; pip install 'ddrive[ray]').")] = "local",
    address: Annotated[Optional[str], typer.Option(help="With --backend ray: the cluster address (default: start a local Ray instance).")] = None,
    recipes: Annotated[str, typer.Option(help="Comma-separated recipes, an axis like the others: paper, parking, paper+SWITCH+… (see ddrive train --help).")] = "paper",
    observation: ObservationOption = None,
    noise_sigma: NoiseSigmaOption = None,
    noise_relative: NoiseRelativeOption = None,
    noise_floor: NoiseFloorOption = None,
    noise_anneal_steps: AnnealOption = None,
    action_repeat: RepeatOption = None,
    gamma: GammaOption = None,
    reward_scale: RewardScaleOption = None,
    actor_hidden: HiddenOption = None,
    critic_hidden: HiddenOption = None,
    batch_size: BatchOption = None,
    engine: EngineOption = None,
    json_output: JsonOption = False,
) -> None:
    """Train and validate every run of a grid; rerun the same command to resume it."""
    from ddrive.cli.common import print_json, stderr_console, sweep_progress
    from ddrive.cli.switches import switch_overrides
    from ddrive.pipeline import TrainOptions
    from ddrive.store import Store
    from ddrive.sweep.grid import SweepSpec, parse_shard
    from ddrive.sweep.runner import run_sweep

    switches = switch_overrides(observation, noise_sigma, noise_relative, noise_floor, noise_anneal_steps, action_repeat, gamma, reward_scale, actor_hidden, critic_hidden, batch_size, engine)
    if paper:
        spec = SweepSpec(profile=profile.value, recipes=tuple(_split(recipes)), overrides=switches)
    else:
        spec = SweepSpec(
            inputs=tuple(_split(inputs)), costs=tuple(_split(costs)), noises=tuple(_split(noises)),
            deltas=tuple(_parse_delta(d) for d in _split(deltas)), seeds=seeds, steps=steps, profile=profile.value,
            recipes=tuple(_split(recipes)), overrides=switches,
        )
    index, count = parse_shard(shard)
    options = TrainOptions(checkpoint_every=checkpoint_every, log_every=log_every)
    with sweep_progress() as on_progress:
        result = run_sweep(spec, Store(store), jobs, index, count, tests, options, backend, address, on_progress)
    if json_output:
        print_json({"sweep_id": result.sweep_id, "record": str(result.record_path), "counts": result.counts, "wall_seconds": result.wall_seconds, "runs": result.runs})
        return
    counts = ", ".join(f"{n} {status}" for status, n in sorted(result.counts.items()))
    stderr_console.print(f"Sweep {result.sweep_id}: {len(result.runs)} runs ({counts}) in {result.wall_seconds:.0f} s → {result.record_path}")


def _parse_delta(text: str) -> float:
    from ddrive.errors import ConfigError

    try:
        return float(text)
    except ValueError:
        raise ConfigError(f"unknown delta {text!r}; allowed: 0.8, 1.0, 1.2") from None
