"""``ddrive train`` and ``ddrive eval``."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Annotated, Any

import typer

from ddrive.cli.switches import RecipeOption, with_switches
from ddrive.controllers import CONTROLLERS
from ddrive.model import InputType, Profile, Spawn
from ddrive.noise import NoiseKind

DEFAULT_STORE = Path("artifacts")

RUN_PANEL = "The run"
OUTPUT_PANEL = "Store, checkpoints and output"

StoreOption = Annotated[Path, typer.Option("--store", help="The artifact store folder; runs go to <store>/runs/<run_id>/.", rich_help_panel=OUTPUT_PANEL)]
JsonOption = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout and nothing else.", rich_help_panel=OUTPUT_PANEL)]
InputOption = Annotated[InputType, typer.Option("--input", help="Input type: U ([ω, v]) or Omega ([ω_R, ω_L]).", rich_help_panel=RUN_PANEL)]
DeltaOption = Annotated[float, typer.Option(help="Goal-vicinity factor δ: 0.8, 1.0 or 1.2 (d_s = 0.05·δ m, α_s = 30°·δ).", rich_help_panel=RUN_PANEL)]
Controller = Enum("Controller", {name: name for name in CONTROLLERS}, type=str)  # type: ignore[misc]


@with_switches
def train(
    input_type: InputOption = InputType.U,
    cost: Annotated[str, typer.Option(help="Goal cost: c1 … c8 (definitions: docs/decisions.md).", rich_help_panel=RUN_PANEL)] = "c8",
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
    from ddrive.ddpg.recipes import recipe_fields
    from ddrive.pipeline import TrainOptions
    from ddrive.pipeline import train as train_run
    from ddrive.store import Store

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


def evaluate(
    run: Annotated[str, typer.Argument(help="A run id, a run folder, or 'latest' (the most recently updated run of the store).", metavar="RUN")] = "latest",
    tests: Annotated[int, typer.Option(help="Number of validation tests (no noise, 800 steps, fixed start states).")] = 10,
    controller: Annotated[Controller | None, typer.Option(help="Evaluate a classical reference controller instead of a run: aicardi (Aicardi et al., 1995).")] = None,
    input_type: Annotated[InputType, typer.Option("--input", help="With --controller: the input type it drives.")] = InputType.U,
    delta: Annotated[float, typer.Option(help="With --controller: the goal-vicinity factor δ that defines success.")] = 0.8,
    store: StoreOption = DEFAULT_STORE,
    json_output: JsonOption = False,
) -> None:
    """Validate a trained run (or a reference controller): J_xy, J_q, J_qk, J_a, success and escape of each test."""
    from ddrive.cli.common import print_json
    from ddrive.pipeline import evaluate_controller, evaluate_run
    from ddrive.store import Store

    result = evaluate_controller(controller.value, input_type.value, delta, Store(store), tests) if controller is not None else evaluate_run(run, Store(store), tests)
    if json_output:
        print_json({"run_id": result.run_id, "path": str(result.path), "tests": result.rows, "means": result.means})
        return
    _print_validation(result)


def _print_validation(result) -> None:
    from rich.table import Table

    from ddrive.cli.common import stdout_console

    table = Table(title=f"Validation of {result.run_id}", caption="d_N in m, α_N in rad; lower J is better; ok: the final state is in Q_s")
    for column in ("test", "N", "J_xy", "J_q", "J_qk", "J_a", "d_N", "α_N", "result"):
        table.add_column(column, justify="right")
    for row in result.rows:
        outcome = "ok" if row["success"] else ("escaped" if row["escaped"] else "")
        table.add_row(
            str(row["test"]), str(row["N"]), f"{row['J_xy']:.3g}", f"{row['J_q']:.3g}", f"{row['J_qk']:.3g}",
            f"{row['J_a']:.3g}", f"{row['final_d']:.3f}", f"{row['final_alpha']:.3f}", outcome,
        )
    m = result.means
    table.add_section()
    table.add_row("mean", "", f"{m['mean_J_xy']:.3g}", f"{m['mean_J_q']:.3g}", f"{m['mean_J_qk']:.3g}", f"{m['mean_J_a']:.3g}", "", "", "")
    stdout_console.print(table)
    stdout_console.print(f"{m['success_rate']:.0%} of {m['tests']} tests ended in Q_s; {m['escape_rate']:.0%} left the world.")
