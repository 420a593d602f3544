"""The recipe switches as command-line options, shared by ``ddrive train`` and ``ddrive sweep``."""

from __future__ import annotations

from typing import Annotated, Any, Optional

import typer

RecipeOption = Annotated[str, typer.Option(help="Recipe: paper (the faithful reproduction), parking+relnoise+td3 (recommended: parks U and Omega), parking (paper+floor+anneal+repeat+scale), or paper/parking+SWITCH+… with switches floor, relnoise, sincos, td3, anneal, repeat, gamma, scale, wide, batch (docs/results/recipes/). The options below override it.")]
NoiseFloorOption = Annotated[Optional[float], typer.Option(help="σ anneals to this fraction of itself instead of 0 (recipe switch floor: 0.2).")]
NoiseSigmaOption = Annotated[Optional[float], typer.Option(help="σ of the exploration noise (paper: 1 for gaussian, 0.5 for ou; switch relnoise: 0.3 of each action's limit).")]
NoiseRelativeOption = Annotated[Optional[bool], typer.Option("--noise-relative/--noise-absolute", help="σ as a fraction of each action's limit (switch relnoise) or in the action's own units (paper).", show_default=False)]
ObservationOption = Annotated[Optional[str], typer.Option(help="What the networks see: raw [θ, x, y] (paper) or sincos [sin θ, cos θ, x, y] (switch sincos); exports take [θ, x, y] either way.", show_default=False)]
AnnealOption = Annotated[Optional[int], typer.Option(help="Steps over which σ anneals (paper: 800; switch anneal: 8000).")]
RepeatOption = Annotated[Optional[int], typer.Option(help="Hold each action for N steps of ΔT = 5 ms, one transition per action (paper: 1; switch repeat: 10).")]
GammaOption = Annotated[Optional[float], typer.Option(help="Discount factor per transition (paper: 0.99; switch gamma: 0.998).")]
RewardScaleOption = Annotated[Optional[float], typer.Option(help="Multiply rewards by this before replay (paper: 1; switch scale: 0.1).")]
HiddenOption = Annotated[Optional[str], typer.Option(help="Hidden layer sizes, comma-separated (paper: actor 16,16,16 and critic 32,32,32; switch wide: 64,64).")]
EngineOption = Annotated[Optional[str], typer.Option(help="How gradient steps are computed: torch (default) or native (each run's update in C, about twice as fast; needs AVX-512 and a C compiler, DDPG only). Their runs round differently, so they are different runs.", show_default=False)]
BatchOption = Annotated[Optional[int], typer.Option(help="Minibatch size (paper: 32; switch batch: 128).")]


def switch_overrides(
    observation: str | None, noise_sigma: float | None, noise_relative: bool | None, noise_floor: float | None, noise_anneal_steps: int | None, action_repeat: int | None, gamma: float | None,
    reward_scale: float | None, actor_hidden: str | None, critic_hidden: str | None, batch_size: int | None, engine: str | None = None,
) -> dict[str, Any]:
    """The switches given on the command line, as TrainConfig fields."""
    from ddrive.cli.common import parse_ints

    values = {
        "observation": observation, "noise_sigma": noise_sigma, "noise_relative": noise_relative, "noise_floor": noise_floor, "noise_anneal_steps": noise_anneal_steps, "action_repeat": action_repeat, "gamma": gamma,
        "reward_scale": reward_scale, "batch_size": batch_size, "engine": engine,
        "actor_hidden": parse_ints(actor_hidden, "--actor-hidden") if actor_hidden is not None else None,
        "critic_hidden": parse_ints(critic_hidden, "--critic-hidden") if critic_hidden is not None else None,
    }
    return {k: v for k, v in values.items() if v is not None}
