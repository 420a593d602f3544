"""``ddrive env``: look at the environment without training anything."""

from __future__ import annotations

from typing import Annotated

import typer

from ddrive.cli.help import PanelCommand
from ddrive.sim.model import InputType, Profile

app = typer.Typer(help="Explore the robot environment: roll out actions, see states and rewards.", no_args_is_help=True, rich_markup_mode=None)


@app.command(short_help="Roll out a constant action: states and rewards.", cls=PanelCommand)
def rollout(
    action: Annotated[str, typer.Option(help="The constant action 'a0,a1' in the input type's units: [ω rad/s, v m/s] for U, [ω_R, ω_L] rad/s for Omega; each at most 1e6 in magnitude, so that every reward is finite.")] = "0.5,0.2",
    input_type: Annotated[InputType, typer.Option("--input", help="Input type: U (yaw rate, speed) or Omega (wheel speeds).")] = InputType.U,
    cost: Annotated[str, typer.Option(help="Goal cost c1 … c8 used for the reward.")] = "c8",
    delta: Annotated[float, typer.Option(help="Goal-vicinity factor δ: 0.8, 1.0 or 1.2 (d_s = 0.05·δ m, α_s = 30°·δ).")] = 0.8,
    profile: Annotated[Profile, typer.Option(help="bounded clips actions to the limits; paper leaves them unbounded.")] = Profile.BOUNDED,
    steps: Annotated[int, typer.Option(help="Number of steps (1 to 800); the rollout stops early if the robot leaves the world.")] = 100,
    start: Annotated[str | None, typer.Option(help="Start state 'θ,x,y' (rad, m, m): any finite θ, wrapped to [−π, π); |x|, |y| <= 2.5 (the world). Default: drawn on the unit circle from --seed.")] = None,
    seed: Annotated[int, typer.Option(help="Seed for the start state when --start is not given, from 0 to 2**63−1.")] = 0,
    every: Annotated[int, typer.Option(help="Show every N-th step in the table, N from 0 to 800 (0: about 20 rows). JSON output holds every step.")] = 0,
    json_output: Annotated[bool, typer.Option("--json", help="Print the trajectory as one JSON object instead of a table.")] = False,
) -> None:
    """Roll out a constant action and print the trajectory and rewards."""
    from ddrive.cli.common import INT64_MAX, check_int, options_named, parse_floats, print_json
    from ddrive.sim.demo import check_action, check_start, constant_action_rollout
    from ddrive.sim.model import DEFAULT_PARAMS

    check_int("--seed", seed, 0, INT64_MAX, " (2**63−1)")
    check_int("--every", every, 0, DEFAULT_PARAMS.max_episode_steps, " (an episode's steps)")
    start_state = parse_floats(start, 3, "--start") if start is not None else None
    actions = parse_floats(action, 2, "--action")
    with options_named({"action": "--action", "start": "--start", "seed": "--seed", "steps": "--steps"}):
        check_action(actions)  # the rollout checks them too; here before anything else
        if start_state is not None:
            check_start(start_state)
        result = constant_action_rollout(
            action=actions,
            input_type=input_type.value,
            cost=cost,
            delta=delta,
            profile=profile.value,
            steps=steps,
            start=start_state,
            seed=seed,
        )
    if json_output:
        print_json(result.to_dict())  # a number that is not finite is written as null, with a warning
        return
    _print_rollout_table(result, every)


def _print_rollout_table(result, every: int) -> None:
    from rich import box
    from rich.table import Table

    from ddrive.cli.common import stdout_console

    stride = every if every > 0 else max(1, len(result.rows) // 20)
    table = Table(
        title=f"{result.input_type}, {result.cost}, δ={result.delta}, {result.profile}: constant action {result.action}",
        caption="θ in rad; x, y, d in m; ω in rad/s; v in m/s; r = reward of the step into the row's state",
        box=box.SIMPLE_HEAD, collapse_padding=True, pad_edge=False,  # no vertical rules: nine numeric columns fit in 80 characters
    )
    for column in ("k", "θ", "x", "y", "ω", "v", "r", "d", "in Q_s"):
        table.add_column(column, justify="right", no_wrap=True, overflow="fold")  # a number is shown whole or not cut
    rows = result.rows
    for row in rows:
        if row["k"] % stride and row is not rows[-1]:
            continue
        omega = "" if row["omega"] is None else f"{row['omega']:.4f}"
        speed = "" if row["v"] is None else f"{row['v']:.4f}"
        reward = "" if row["reward"] is None else f"{row['reward']:.4f}"
        table.add_row(str(row["k"]), f"{row['theta']:.4f}", f"{row['x']:.4f}", f"{row['y']:.4f}", omega, speed, reward, f"{row['d']:.4f}", "yes" if row["in_goal"] else "")
    stdout_console.print(table)
    ending = "left the world" if result.escaped else f"ran {result.steps} steps"
    stdout_console.print(f"Return {result.total_reward:.4f} over {result.steps} steps; the robot {ending}.")
