"""The recipe switches as command-line options, declared once for ``ddrive train`` and ``ddrive sweep``.

Each ``Switch`` names the ``TrainConfig`` field it sets; its option name, type, choices and the
"paper: …; switch …: …" part of its help come from that field, its default and the recipes
(``ddrive.ddpg.recipes.SWITCHES``). ``with_switches`` appends every switch to a command's
signature (Typer reads the signature) under the help panel "Recipe switches", and hands the
command the switches that were given as one dict of ``TrainConfig`` fields.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable
from dataclasses import MISSING, dataclass, fields
from enum import Enum
from typing import Annotated, Any

import typer

from ddrive.ddpg.config import ENGINES, OBSERVATIONS, TrainConfig
from ddrive.ddpg.engines import ENGINES as ENGINE_DECLARATIONS
from ddrive.ddpg.recipes import NAMED, RECOMMENDED, RECOMMENDED_COST, SWITCHES
from ddrive.model import ROBOT_PRESETS

PANEL = "Recipe switches"
RANDOM_PANEL = "Training-time randomisation"
ROBOT_PANEL = "The robot"


Robot = Enum("Robot", {name: name for name in ROBOT_PRESETS}, type=str)  # type: ignore[misc]
"""The choices of ``--robot``: the robot presets."""
Observation = Enum("Observation", {name: name for name in OBSERVATIONS}, type=str)  # type: ignore[misc]
"""The choices of ``--observation``: ``TrainConfig``'s observations."""
Engine = Enum("Engine", {name: name for name in ENGINES}, type=str)  # type: ignore[misc]
"""The choices of ``--engine``: the declared engines."""


@dataclass(frozen=True)
class Switch:
    """One ``TrainConfig`` field as an option of train and sweep."""

    field: str
    help: str
    """What it does; its paper value and the recipe switches that set it are added."""
    kind: Any = None
    """The option's type: None takes the field's (float, int, bool); an Enum for choices; str for sizes."""
    flags: str | None = None
    """Option declarations when not ``--field-name`` (a bool gets an on/off pair)."""
    panel: str = PANEL

    @property
    def option(self) -> str:
        return "--" + self.field.replace("_", "-")

    def annotation(self) -> Any:
        kind = self.kind or type(_PAPER[self.field])
        declarations = self.flags or (f"{self.option}/--no-{self.option[2:]}" if kind is bool else self.option)
        return Annotated[kind | None, typer.Option(declarations, help=self.full_help(), rich_help_panel=self.panel, show_default=False)]

    def full_help(self) -> str:
        setters = [f"switch {name}: {_shown(values[self.field])}" for name, values in SWITCHES.items() if self.field in values]
        return f"{self.help} (paper: {_shown(_PAPER[self.field])}{'; ' + '; '.join(setters) if setters else ''})."

    def parse(self, value: Any) -> Any:
        """The option's value as the field wants it."""
        if isinstance(value, Enum):
            return value.value
        if self.field in ("actor_hidden", "critic_hidden"):
            from ddrive.cli.common import parse_ints

            return parse_ints(value, self.option)
        return value


def _shown(value: Any) -> str:
    if isinstance(value, bool):
        return "on" if value else "off"
    if value is None:
        return "off"
    if isinstance(value, float):
        return f"{value:g}"
    return ",".join(str(v) for v in value) if isinstance(value, tuple) else str(value)


_PAPER = {f.name: f.default for f in fields(TrainConfig) if f.default is not MISSING}
_PAPER["noise_sigma"] = "1 for gaussian, 0.5 for ou"

SWITCH_OPTIONS: tuple[Switch, ...] = (
    Switch("observation", "What the networks see: raw [θ, x, y] or sincos [sin θ, cos θ, x, y]; exports take [θ, x, y] either way", Observation),
    Switch("noise_sigma", "σ of the exploration noise", float),
    Switch("noise_relative", "σ as a fraction of each action's limit, not in the action's units", bool, "--noise-relative/--noise-absolute"),
    Switch("noise_floor", "σ anneals to this fraction of itself instead of 0"),
    Switch("noise_anneal_steps", "Steps over which σ anneals"),
    Switch("action_repeat", "Hold each action for N steps of ΔT = 5 ms: one transition per action"),
    Switch("gamma", "Discount factor per transition"),
    Switch("reward_scale", "Multiply rewards by this before replay"),
    Switch("actor_hidden", "The actor's hidden layer sizes, comma-separated", str),
    Switch("critic_hidden", "The critic's hidden layer sizes, comma-separated", str),
    Switch("batch_size", "Minibatch size"),
    Switch("twin_critics", "TD3: two critics, the target the smaller of their values", bool, "--twin-critics/--one-critic"),
    Switch("policy_delay", "TD3: the actor and the targets update once per N critic updates"),
    Switch("target_noise", "TD3 target smoothing: σ as a fraction of each action's scale"),
    Switch("target_noise_clip", "TD3 target smoothing: the noise's clip, in the same units"),
    Switch("engine", " ".join(f"{name}: {e.summary}." for name, e in ENGINE_DECLARATIONS.items()) + " Runs of two engines round differently: they are different runs", Engine),
    Switch("obs_noise_xy", "Randomise: σ of noise on the observed x and y in training (m)", panel=RANDOM_PANEL),
    Switch("obs_noise_theta", "Randomise: σ of noise on the observed θ in training (rad)", panel=RANDOM_PANEL),
    Switch("latency_min", "Randomise: each episode's latency from observation to wheels is uniform from this (s) …", panel=RANDOM_PANEL),
    Switch("latency_max", "… to this (s)", panel=RANDOM_PANEL),
    Switch("last_actions", "The networks also see the last N actions they commanded; exports then take them too", panel=RANDOM_PANEL),
    Switch("wheel_radius_spread", "Randomise: each episode's true wheel radius is nominal × (1 ± up to this)", panel=RANDOM_PANEL),
    Switch("half_track_spread", "Randomise: the same for the half-track", panel=RANDOM_PANEL),
    Switch("spawn_radius_min", "Randomise: each episode starts at a radius uniform from this (m) …", float, panel=RANDOM_PANEL),
    Switch("spawn_radius_max", "… to this (m; with --spawn disk, over the disc of this radius)", float, panel=RANDOM_PANEL),
    Switch("robot_preset", f"The robot: {', '.join(ROBOT_PRESETS)} (wheel radius 0.033 m, wheel separation 0.160 m, |v| <= 0.22 m/s, |ω| <= 2.84 rad/s, episodes of 15 s); part of the run id", Robot, "--robot", panel=ROBOT_PANEL),
)
"""Every switch, in the order --help lists them."""

RECIPE_HELP = (
    f"paper (the faithful reproduction, the default), recommended (= {RECOMMENDED} with cost {RECOMMENDED_COST} unless a cost is given), "
    + ", ".join(f"{name} ({'+'.join(('paper', *switches))})" for name, switches in NAMED.items() if name != "paper")
    + f", or paper+SWITCH+… with the switches {', '.join(SWITCHES)} (docs/results/recipes/, docs/results/robust-recipe/). The options below override it"
)

RecipeOption = Annotated[str, typer.Option(help=f"The recipe: {RECIPE_HELP}.", rich_help_panel=PANEL)]


def overrides(given: dict[str, Any]) -> dict[str, Any]:
    """The switches given on the command line (``{field: value or None}``), as TrainConfig fields."""
    by_field = {s.field: s for s in SWITCH_OPTIONS}
    return {name: by_field[name].parse(value) for name, value in given.items() if value is not None}


def with_switches(command: Callable[..., None]) -> Callable[..., None]:
    """Append every switch to ``command``'s options; the command gets them as ``switches=``, a dict
    of the TrainConfig fields given on the command line."""
    signature = inspect.signature(command, eval_str=True)
    own = [p for p in signature.parameters.values() if p.name != "switches"]
    names = {s.field for s in SWITCH_OPTIONS}
    clash = names & {p.name for p in own}
    assert not clash, f"{command.__name__} declares switch options itself: {sorted(clash)}"
    added = [inspect.Parameter(s.field, inspect.Parameter.KEYWORD_ONLY, default=None, annotation=s.annotation()) for s in SWITCH_OPTIONS]

    @functools.wraps(command)
    def with_given_switches(**kwargs: Any) -> None:
        given = {name: kwargs.pop(name) for name in names}
        command(**kwargs, switches=overrides(given))

    with_given_switches.__signature__ = signature.replace(parameters=[*own, *added])  # type: ignore[attr-defined]
    return with_given_switches
