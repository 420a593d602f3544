"""``ddrive train`` and ``ddrive eval``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ddrive.cli.choices import InputChoice, NoiseChoice, ProfileChoice, SpawnChoice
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
    RecipeOption,
    RepeatOption,
    RewardScaleOption,
)

DEFAULT_STORE = Path("artifacts")


StoreOption = Annotated[Path, typer.Option("--store", help="The artifact store folder; runs go to <store>/runs/<run_id>/.")]
JsonOption = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout and nothing else.")]


def train(
    input_type: Annotated[InputChoice, typer.Option("--input", help="Input type: U ([ω, v]) or Omega ([ω_R, ω_L]).")] = InputChoice.U,
    cost: Annotated[str, typer.Option(help="Goal cost: c1 … c8 (the definitions are in the Gymnasium environment's docstring and docs/decisions.md).")] = "c8",
    noise: Annotated[NoiseChoice, typer.Option(help="Exploration noise: gaussian (σ=1) or ou (Ornstein–Uhlenbeck, θ=3, σ=0.5), annealed to 0 over 800 steps.")] = NoiseChoice.gaussian,
    delta: Annotated[float, typer.Option(help="Goal-vicinity factor δ: 0.8, 1.0 or 1.2.")] = 0.8,
    seed: Annotated[int, typer.Option(help="Seed of every random stream of the run (>= 0).")] = 0,
    steps: Annotated[int, typer.Option(help="Training steps; the paper's is 160000 (800 per episode).")] = 160_000,
    profile: Annotated[ProfileChoice, typer.Option(help="bounded: tanh actor and clipped actions; paper: linear actor, unbounded actions.")] = ProfileChoice.bounded,
    spawn: Annotated[SpawnChoice, typer.Option(help="Start positions: on the unit circle (paper) or uniform over the unit disc.")] = SpawnChoice.circle,
    timeout_terminal: Annotated[bool, typer.Option("--timeout-terminal", help="Treat the 800-step time limit as terminal in the critic target, as keras-rl did (default: bootstrap).")] = False,
    store: StoreOption = DEFAULT_STORE,
    checkpoint_every: Annotated[int, typer.Option(help="Save a resumable checkpoint every N steps; rerun the same command after a kill to resume.")] = 10_000,
    log_every: Annotated[int, typer.Option(help="Log every k-th training episode, step by step, to train/episodes.mcap.")] = 10,
    log_all: Annotated[bool, typer.Option("--log-all", help="Log every training episode to MCAP (same as --log-every 1).")] = False,
    recipe: RecipeOption = "paper",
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
    """Train one DDPG run into the store, resuming it if it was interrupted."""
    from ddrive.cli.common import training_progress
    from ddrive.cli.switches import switch_overrides
    from ddrive.ddpg.config import TrainConfig
    from ddrive.ddpg.recipes import recipe_fields
    from ddrive.pipeline import TrainOptions
    from ddrive.pipeline import train as train_run
    from ddrive.store import Store

    switches = switch_overrides(observation, noise_sigma, noise_relative, noise_floor, noise_anneal_steps, action_repeat, gamma, reward_scale, actor_hidden, critic_hidden, batch_size, engine)
    config = TrainConfig(
        input_type=input_type.value, cost=cost, noise=noise.value, delta=delta, seed=seed, steps=steps,
        profile=profile.value, spawn=spawn.value, timeout_terminal=timeout_terminal, **(recipe_fields(recipe) | switches),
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
    run: Annotated[str, typer.Argument(help="A run id, a run folder, or 'latest' (the most recently updated run of the store).")] = "latest",
    tests: Annotated[int, typer.Option(help="Number of validation tests (no noise, 800 steps, fixed start states).")] = 10,
    controller: Annotated[Optional[str], typer.Option(help="Evaluate a classical reference controller instead of a run: aicardi (Aicardi et al., 1995).")] = None,
    input_type: Annotated[InputChoice, typer.Option("--input", help="With --controller: the input type it drives.")] = InputChoice.U,
    delta: Annotated[float, typer.Option(help="With --controller: the goal-vicinity factor δ that defines success.")] = 0.8,
    store: StoreOption = DEFAULT_STORE,
    json_output: JsonOption = False,
) -> None:
    """Validate a trained run (or a reference controller): J_xy, J_q, J_qk, J_a, success and escape of each test."""
    from ddrive.cli.common import print_json
    from ddrive.pipeline import evaluate_controller, evaluate_run
    from ddrive.store import Store

    if controller is not None:
        result = evaluate_controller(controller, input_type.value, delta, Store(store), tests)
    else:
        result = evaluate_run(run, Store(store), tests)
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
