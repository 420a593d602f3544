"""``ddrive train``, and the options ``ddrive eval`` shares with it."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from ddrive.cli.switches import SWITCH_NAMES, RecipeOption, with_switches
from ddrive.learn.noise import NoiseKind
from ddrive.sim.model import InputType, Profile, Spawn

DEFAULT_STORE = Path("artifacts")

RUN_PANEL = "The run"
OUTPUT_PANEL = "Store, checkpoints and output"

StoreOption = Annotated[Path, typer.Option("--store", help="The artifact store folder; runs go to <store>/runs/<run_id>/.", rich_help_panel=OUTPUT_PANEL)]
TensorBoardOption = Annotated[Path | None, typer.Option(
    "--tensorboard", metavar="FOLDER", rich_help_panel=OUTPUT_PANEL, show_default=False,
    help="Write live training scalars there for TensorBoard (tensorboard --logdir FOLDER): episode return, success, losses, mean Q, σ and steps/s, per run and for the population. Needs pip install 'ddrive[live]'. Off by default.",
)]
JsonOption = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout and nothing else.", rich_help_panel=OUTPUT_PANEL)]
InputOption = Annotated[InputType, typer.Option("--input", help="Input type: U ([ω, v]) or Omega ([ω_R, ω_L]).", rich_help_panel=RUN_PANEL)]
DeltaOption = Annotated[float, typer.Option(help="Goal-vicinity factor δ: 0.8, 1.0 or 1.2 (d_s = 0.05·δ m, α_s = 30°·δ).", rich_help_panel=RUN_PANEL)]


@with_switches
def train(
    input_type: InputOption = InputType.U,
    cost: Annotated[str | None, typer.Option(help="Goal cost: c1 … c8 (definitions: docs/decisions.md); default c8, or the cost --recipe recommended names.", rich_help_panel=RUN_PANEL, show_default=False)] = None,
    noise: Annotated[NoiseKind, typer.Option(help="Exploration noise: gaussian (σ = 1) or ou (Ornstein–Uhlenbeck, θ = 3, σ = 0.5).", rich_help_panel=RUN_PANEL)] = NoiseKind.GAUSSIAN,
    delta: DeltaOption = 0.8,
    seed: Annotated[int, typer.Option(help="Seed of every random stream of the run, from 0 to 2**63−1 (seeds are stored as int64).", rich_help_panel=RUN_PANEL)] = 0,
    steps: Annotated[int, typer.Option(help="Training transitions; the paper's is 160000 (800 per episode); at most 10**9, and at most 1,048,576 × --log-every (the step log is built in memory).", rich_help_panel=RUN_PANEL)] = 160_000,
    profile: Annotated[Profile, typer.Option(help="bounded: tanh actor and clipped actions; paper: linear actor, unbounded actions.", rich_help_panel=RUN_PANEL)] = Profile.BOUNDED,
    spawn: Annotated[Spawn, typer.Option(help="Start positions: on the unit circle (the paper's) or uniform over the unit disc.", rich_help_panel=RUN_PANEL)] = Spawn.CIRCLE,
    timeout_terminal: Annotated[bool, typer.Option("--timeout-terminal", help="Treat the 800-step time limit as terminal in the critic target, as keras-rl did (default: bootstrap).", rich_help_panel=RUN_PANEL)] = False,
    recipe: RecipeOption = "paper",
    store: StoreOption = DEFAULT_STORE,
    checkpoint_every: Annotated[int, typer.Option(help="Save a resumable checkpoint every N steps (N from 1 to 2**63−1); rerun the same command after a kill to resume.", rich_help_panel=OUTPUT_PANEL)] = 10_000,
    log_every: Annotated[int, typer.Option(help="Log every k-th training episode, step by step, to train/episodes.mcap (k from 1 to 2**63−1).", rich_help_panel=OUTPUT_PANEL)] = 10,
    log_all: Annotated[bool, typer.Option("--log-all", help="Log every training episode to MCAP (same as --log-every 1).", rich_help_panel=OUTPUT_PANEL)] = False,
    tensorboard: TensorBoardOption = None,
    live: Annotated[bool, typer.Option("--live", help="Serve the training live to Foxglove (Open connection → ws://127.0.0.1:PORT): the robot, its goal and the learning curve at every 250 transitions. Needs pip install 'ddrive[live]'.", rich_help_panel=OUTPUT_PANEL)] = False,
    live_port: Annotated[int, typer.Option(help="The port of --live's server on 127.0.0.1, from 1 to 65535 (Foxglove's default 8765).", rich_help_panel=OUTPUT_PANEL)] = 8765,
    json_output: JsonOption = False,
    *,
    switches: dict[str, Any],
) -> None:
    """Train one DDPG run into the store, resuming it if it was interrupted."""
    from ddrive.cli.common import check_int, options_named, stderr_console, training_progress
    from ddrive.learn.config import TrainConfig
    from ddrive.learn.recipes import recipe_cost, recipe_fields
    from ddrive.pipeline import TrainOptions
    from ddrive.pipeline import train as train_run
    from ddrive.store.files import Store

    cost = cost or recipe_cost(recipe) or "c8"
    log_every = 1 if log_all else log_every
    check_output_options(checkpoint_every, log_every)
    with options_named(TRAIN_NAMES):
        config = TrainConfig(
            input_type=input_type, cost=cost, noise=noise, delta=delta, seed=seed, steps=steps,
            profile=profile, spawn=spawn, timeout_terminal=timeout_terminal, **(recipe_fields(recipe) | switches),
        )
    check_logged_steps(config.steps, log_every)
    if live:
        check_int("--live-port", live_port, 1, 65535)
    options = TrainOptions(checkpoint_every=checkpoint_every, log_every=log_every, tensorboard=live_folder(tensorboard, store), live_port=live_port if live else None)
    if live:
        stderr_console.print(f"Serving the training to Foxglove at ws://127.0.0.1:{live_port} (Open connection in Foxglove)", markup=False)
    with training_progress() as on_progress:
        result = train_run(config, Store(store), options, on_progress)
    _report_training(result, json_output)


TRAIN_NAMES = SWITCH_NAMES | {
    "input_type": "--input", "cost": "--cost", "noise": "--noise", "delta": "--delta", "seed": "--seed", "steps": "--steps",
    "profile": "--profile", "spawn": "--spawn",
}
"""The TrainConfig fields train's options set, for its messages."""


def check_output_options(checkpoint_every: int, log_every: int) -> None:
    """--checkpoint-every and --log-every within 1 … 2**63−1 (they meet int64 step and episode counters)."""
    from ddrive.cli.common import INT64_MAX, check_int

    check_int("--checkpoint-every", checkpoint_every, 1, INT64_MAX, " (2**63−1)")
    check_int("--log-every", log_every, 1, INT64_MAX, " (2**63−1)")


def check_logged_steps(steps: int, log_every: int) -> None:
    """Every log_every-th episode's steps, about steps / log_every of them, are held in memory until the
    run's train/episodes.mcap is written: at most ``mcap_log.MAX_STEPS_IN_MEMORY`` (1 GiB)."""
    from ddrive.errors import ConfigError
    from ddrive.store.mcap_log import MAX_STEPS_IN_MEMORY

    logged = -(-steps // log_every)
    if logged > MAX_STEPS_IN_MEMORY:
        needed = -(-steps // MAX_STEPS_IN_MEMORY)
        raise ConfigError(
            f"--steps {steps} with --log-every {log_every} logs about {logged:,} steps, and the log is built in memory: "
            f"at most {MAX_STEPS_IN_MEMORY:,} (1 GiB); give --log-every {needed} or more"
        )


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
    if validated(result.path):
        stderr_console.print(f"It is validated already: ddrive store show {result.run_id} --store {result.path.parent.parent}")
    else:
        stderr_console.print(f"Validate it with: ddrive eval {result.run_id} --store {result.path.parent.parent}")
    _report_best(result.path, stderr_console)


def _report_best(folder, console) -> None:
    """The best actor of the evaluation during training, if the run has one."""
    from ddrive.errors import CorruptArtifactError, NotFoundError
    from ddrive.store.record import RunRecord

    try:
        best = RunRecord.read(folder).best
    except (CorruptArtifactError, NotFoundError):
        return
    if best is not None:
        console.print(
            f"Its best actor of {best['evaluations']} evaluations on {best['tests']} start states is the one of step {best['step']:,} "
            f"({best['success_rate']:.0%} parked): {folder.name}:best for eval, export and play.", markup=False,
        )  # every key read here is one RunRecord.read checks


def live_folder(tensorboard: Path | None, store: Path) -> str | None:
    """``--tensorboard``'s folder, checked (``ddrive.runs.live.check_folder``), or None."""
    if tensorboard is None:
        return None
    from ddrive.runs.live import check_folder, summary_writer

    summary_writer()  # TensorBoard is installed, before any run trains
    return check_folder(tensorboard, store)


def validated(folder: Path) -> bool:
    """Whether the run in ``folder`` has a validation in its record (an unreadable record: no)."""
    from ddrive.errors import DDriveError
    from ddrive.store.record import RunRecord

    try:
        return bool(RunRecord.read(folder).eval)
    except DDriveError:
        return False
