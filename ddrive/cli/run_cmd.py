"""``ddrive train``, and the options ``ddrive eval`` shares with it."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from ddrive.cli.switches import RecipeOption, with_switches
from ddrive.model import InputType, Profile, Spawn
from ddrive.noise import NoiseKind

DEFAULT_STORE = Path("artifacts")

RUN_PANEL = "The run"
OUTPUT_PANEL = "Store, checkpoints and output"

StoreOption = Annotated[Path, typer.Option("--store", help="The artifact store folder; runs go to <store>/runs/<run_id>/.", rich_help_panel=OUTPUT_PANEL)]
JsonOption = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout and nothing else.", rich_help_panel=OUTPUT_PANEL)]
InputOption = Annotated[InputType, typer.Option("--input", help="Input type: U ([ω, v]) or Omega ([ω_R, ω_L]).", rich_help_panel=RUN_PANEL)]
DeltaOption = Annotated[float, typer.Option(help="Goal-vicinity factor δ: 0.8, 1.0 or 1.2 (d_s = 0.05·δ m, α_s = 30°·δ).", rich_help_panel=RUN_PANEL)]


@with_switches
def train(
    input_type: InputOption = InputType.U,
    cost: Annotated[str | None, typer.Option(help="Goal cost: c1 … c8 (definitions: docs/decisions.md); default c8, or the cost --recipe recommended names.", rich_help_panel=RUN_PANEL, show_default=False)] = None,
    noise: Annotated[NoiseKind, typer.Option(help="Exploration noise: gaussian (σ = 1) or ou (Ornstein–Uhlenbeck, θ = 3, σ = 0.5).", rich_help_panel=RUN_PANEL)] = NoiseKind.GAUSSIAN,
    delta: DeltaOption = 0.8,
    seed: Annotated[int, typer.Option(help="Seed of every random stream of the run (>= 0).", rich_help_panel=RUN_PANEL)] = 0,
    steps: Annotated[int, typer.Option(help="Training transitions; the paper's is 160000 (800 per episode).", rich_help_panel=RUN_PANEL)] = 160_000,
    profile: Annotated[Profile, typer.Option(help="bounded: tanh actor and clipped actions; paper: linear actor, unbounded actions.", rich_help_panel=RUN_PANEL)] = Profile.BOUNDED,
    spawn: Annotated[Spawn, typer.Option(help="Start positions: on the unit circle (the paper's) or uniform over the unit disc.", rich_help_panel=RUN_PANEL)] = Spawn.CIRCLE,
    timeout_terminal: Annotated[bool, typer.Option("--timeout-terminal", help="Treat the 800-step time limit as terminal in the critic target, as keras-rl did (default: bootstrap).", rich_help_panel=RUN_PANEL)] = False,
    recipe: RecipeOption = "paper",
    store: StoreOption = DEFAULT_STORE,
    checkpoint_every: Annotated[int, typer.Option(help="Save a resumable checkpoint every N steps; rerun the same command after a kill to resume.", rich_help_panel=OUTPUT_PANEL)] = 10_000,
    log_every: Annotated[int, typer.Option(help="Log every k-th training episode, step by step, to train/episodes.mcap.", rich_help_panel=OUTPUT_PANEL)] = 10,
    log_all: Annotated[bool, typer.Option("--log-all", help="Log every training episode to MCAP (same as --log-every 1).", rich_help_panel=OUTPUT_PANEL)] = False,
    json_output: JsonOption = False,
    *,
    switches: dict[str, Any],
) -> None:
    """Train one DDPG run into the store, resuming it if it was interrupted."""
    from ddrive.cli.common import training_progress
    from ddrive.ddpg.config import TrainConfig
    from ddrive.ddpg.recipes import recipe_cost, recipe_fields
    from ddrive.pipeline import TrainOptions
    from ddrive.pipeline import train as train_run
    from ddrive.store import Store

    cost = cost or recipe_cost(recipe) or "c8"
    config = TrainConfig(
        input_type=input_type, cost=cost, noise=noise, delta=delta, seed=seed, steps=steps,
        profile=profile, spawn=spawn, timeout_terminal=timeout_terminal, **(recipe_fields(recipe) | switches),
    )
    options = TrainOptions(checkpoint_every=checkpoint_every, log_every=1 if log_all else log_every)
    with training_progress() as on_progress:
        result = train_run(config, Store(store), options, on_progress)
    _report_training(result, json_output)


def _report_training(result, json_output: bool) -> None:
    from ddrive.cli.common import print_json, stderr_console
    from ddrive.errors import RunFailedError

    if result.status == "failed":
        raise RunFailedError(f"run {result.run_id} failed: {result.reason}")
    if json_output:
        print_json({"run_id": result.run_id, "path": str(result.path)})
        return
    if result.already_done:
        stderr_console.print(f"Run {result.run_id} is already trained; nothing to do.")
    elif result.resumed_from:
        stderr_console.print(f"Resumed run {result.run_id} from step {result.resumed_from}.")
    stderr_console.print(f"[bold]{result.run_id}[/] trained in {result.train_seconds:.1f} s → {result.path}")
    stderr_console.print(f"Validate it with: ddrive eval {result.run_id} --store {result.path.parent.parent}")
