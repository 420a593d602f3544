"""``ddrive sweep``: train and validate a grid of runs."""

from __future__ import annotations

from enum import StrEnum
from typing import Annotated, Any

import typer

from ddrive.cli.run_cmd import DEFAULT_STORE, OUTPUT_PANEL, JsonOption, StoreOption, TensorBoardOption, live_folder
from ddrive.cli.switches import PANEL as SWITCH_PANEL
from ddrive.cli.switches import SWITCH_NAMES, with_switches
from ddrive.learn.noise import NoiseKind
from ddrive.sim.model import InputType, Profile

GRID_PANEL = "The grid"


class Backend(StrEnum):
    local = "local"
    ray = "ray"

WORK_PANEL = "Workers and shards"


def _split(text: str) -> list[str]:
    return [part.strip() for part in text.split(",") if part.strip()]


@with_switches
def sweep(
    inputs: Annotated[str, typer.Option(help="Comma-separated input types: U, Omega.", rich_help_panel=GRID_PANEL)] = "U,Omega",
    costs: Annotated[str | None, typer.Option(help="Comma-separated costs out of c1 … c8; default all eight, or the cost --recipes recommended names.", rich_help_panel=GRID_PANEL, show_default=False)] = None,
    noises: Annotated[str, typer.Option(help="Comma-separated noises: gaussian, ou.", rich_help_panel=GRID_PANEL)] = "gaussian,ou",
    deltas: Annotated[str, typer.Option(help="Comma-separated δ values out of 0.8, 1.0, 1.2.", rich_help_panel=GRID_PANEL)] = "0.8,1.0,1.2",
    seeds: Annotated[int, typer.Option(help="How many seeds of every configuration, from --first-seed (seeds 0 … N−1 by default); the grid may have at most 100,000 runs, so N at most 100,000.", rich_help_panel=GRID_PANEL)] = 4,
    first_seed: Annotated[int, typer.Option(help="The first seed, from 0 to 10**9: --first-seed 10 --seeds 10 trains seeds 10–19, held out from a recipe chosen on seeds 0–3.", rich_help_panel=GRID_PANEL)] = 0,
    steps: Annotated[int, typer.Option(help="Training transitions of every run, at most 10**9 and at most 1,048,576 × --log-every (each run's step log is built in memory).", rich_help_panel=GRID_PANEL)] = 160_000,
    profile: Annotated[Profile, typer.Option(help="bounded (tanh actor, clipped actions) or paper (linear actor, unbounded).", rich_help_panel=GRID_PANEL)] = Profile.BOUNDED,
    paper: Annotated[bool, typer.Option("--paper", help="The paper's grid: 2 inputs × 8 costs × 2 noises × 3 δ × 4 seeds = 384 runs of 160,000 steps (overrides the axes and --steps).", rich_help_panel=GRID_PANEL)] = False,
    recipes: Annotated[str, typer.Option(help="Comma-separated recipes, an axis like the others: paper, parking, paper+SWITCH+… (see ddrive train --help).", rich_help_panel=SWITCH_PANEL)] = "paper",
    tests: Annotated[int, typer.Option(help="Validation tests per run: 1 to 1,309 (349 on the burger), as many as its in-memory MCAP log of 1 GiB holds (ddrive eval --help).", rich_help_panel=GRID_PANEL)] = 10,
    jobs: Annotated[int | None, typer.Option(help="Worker processes, each training a population on its share of the cores (default: one per core this process may use, from its CPU affinity, e.g. under taskset or Slurm; with --backend ray, the cluster's CPUs); at most 100,000, the largest grid's runs.", rich_help_panel=WORK_PANEL, show_default=False)] = None,
    shard: Annotated[str | None, typer.Option(help="Take shard I of N of the grid, 'I/N' with 0 <= I < N <= 100,000, for job arrays; the N shards cover the grid exactly.", rich_help_panel=WORK_PANEL, show_default=False)] = None,
    backend: Annotated[Backend, typer.Option(help="local (processes on this machine) or ray (tasks on a Ray cluster; pip install 'ddrive[ray]').", rich_help_panel=WORK_PANEL)] = Backend.local,
    address: Annotated[str | None, typer.Option(help="With --backend ray: the cluster address (default: start a local Ray instance).", rich_help_panel=WORK_PANEL, show_default=False)] = None,
    store: StoreOption = DEFAULT_STORE,
    checkpoint_every: Annotated[int, typer.Option(help="Checkpoint every run every N steps (N from 1 to 2**63−1); rerun the same command to resume.", rich_help_panel=OUTPUT_PANEL)] = 10_000,
    log_every: Annotated[int, typer.Option(help="Log every k-th training episode of each run to MCAP (k from 1 to 2**63−1).", rich_help_panel=OUTPUT_PANEL)] = 50,
    tensorboard: TensorBoardOption = None,
    json_output: JsonOption = False,
    *,
    switches: dict[str, Any],
) -> None:
    """Train and validate every run of a grid; rerun the same command to resume it."""
    from ddrive.cli.common import check_int, options_named, print_json, stderr_console, sweep_progress
    from ddrive.cli.run_cmd import check_logged_steps, check_output_options
    from ddrive.errors import ConfigError
    from ddrive.learn.recipes import recipe_cost
    from ddrive.pipeline import TrainOptions
    from ddrive.runs.validation import check_tests
    from ddrive.store.files import Store
    from ddrive.sweep.grid import MAX_RUNS, SweepSpec, parse_shard
    from ddrive.sweep.runner import run_sweep

    check_output_options(checkpoint_every, log_every)
    if jobs is not None:
        check_int("--jobs", jobs, 1, MAX_RUNS, " (the largest grid's runs)")

    if costs is None:  # every recipe names the same cost (--recipes recommended): that one; else all eight
        named = {recipe_cost(r) for r in _split(recipes)}
        only = named.pop() if len(named) == 1 else None
        costs = only or "c1,c2,c3,c4,c5,c6,c7,c8"
    with options_named(SWEEP_NAMES):
        if paper and first_seed:
            raise ConfigError("--paper is the paper's grid, seeds 0–3; give the axes and --seeds with --first-seed instead")
        if paper:
            spec = SweepSpec(profile=profile, recipes=tuple(_split(recipes)), overrides=switches)
        else:
            spec = SweepSpec(
                inputs=tuple(InputType.parse(i) for i in _split(inputs)), costs=tuple(_split(costs)), noises=tuple(NoiseKind.parse(n) for n in _split(noises)),
                deltas=tuple(_parse_delta(d) for d in _split(deltas)), seeds=seeds, steps=steps, profile=profile,
                recipes=tuple(_split(recipes)), overrides=switches, first_seed=first_seed,
            )
        for robot in spec.robots():  # the validation's bound, before any run trains
            check_tests(tests, robot)
    check_logged_steps(spec.steps, log_every)
    index, count = parse_shard(shard)
    options = TrainOptions(checkpoint_every=checkpoint_every, log_every=log_every, tensorboard=live_folder(tensorboard, store))
    with sweep_progress() as on_progress:
        result = run_sweep(spec, Store(store), jobs, index, count, tests, options, backend.value, address, on_progress)
    if json_output:
        print_json({"sweep_id": result.sweep_id, "record": str(result.record_path), "counts": result.counts, "wall_seconds": result.wall_seconds, "runs": result.runs})
        return
    counts = ", ".join(f"{n} {status}" for status, n in sorted(result.counts.items()))
    stderr_console.print(f"Sweep {result.sweep_id}: {len(result.runs)} runs ({counts}) in {result.wall_seconds:.0f} s → {result.record_path}")


SWEEP_NAMES = SWITCH_NAMES | {"seeds": "--seeds", "steps": "--steps", "tests": "--tests", "first_seed": "--first-seed"}
"""The fields sweep's options set, for its messages."""


def _parse_delta(text: str) -> float:
    from ddrive.errors import ConfigError

    try:
        return float(text)
    except ValueError:
        raise ConfigError(f"unknown delta {text!r}; allowed: 0.8, 1.0, 1.2") from None
