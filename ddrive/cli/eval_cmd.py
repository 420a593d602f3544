"""``ddrive eval``: the paper's validation of runs or of a reference controller, or a scenario suite."""

from __future__ import annotations

from enum import Enum, StrEnum
from pathlib import Path
from typing import Annotated, Any

import typer

from ddrive.cli.run_cmd import DEFAULT_STORE, JsonOption, StoreOption
from ddrive.cli.switches import Robot
from ddrive.evaluate.controllers import CONTROLLERS
from ddrive.sim.model import InputType

Controller = Enum("Controller", {name: name for name in CONTROLLERS}, type=str)  # type: ignore[misc]


class Sim(StrEnum):
    """The simulators ``--sim`` names (``ddrive.sim.simulator.SIMULATORS``)."""

    kinematic = "kinematic"
    mujoco = "mujoco"

SUITE_PANEL = "Scenario suites"
CONTROLLER_PANEL = "A reference controller instead of runs"
MODEL_PANEL = "An exported model instead of runs"


def evaluate(
    runs: Annotated[list[str] | None, typer.Argument(help="Run ids, run folders, or 'latest' (the most recently updated run of the store); RUN:best takes the run's best actor of its evaluation during training (--eval-every), RUN or RUN:last its last.", metavar="RUN...", show_default=False)] = None,
    tests: Annotated[int | None, typer.Option(help="Tests: of the validation (default 10, the paper's start states; at most 1,309, or 349 on the burger: every test's steps go to eval/tests.mcap, built in memory within 1 GiB), or per scenario of a suite (default 1000; at most 32,000, one batched rollout of about 3 GB).", show_default=False)] = None,
    suite: Annotated[str | None, typer.Option(help="Run a scenario suite instead of the validation: robustness (held-out starts, model mismatch, noise, latency), actuators (the wheels' motors: a lag, acceleration limits, a deadband) or region (a grid of starts over the world). See docs/evaluation.md.", rich_help_panel=SUITE_PANEL, show_default=False)] = None,
    scenario: Annotated[list[str] | None, typer.Option(help="Only this scenario of the suite; repeat it for several.", rich_help_panel=SUITE_PANEL, show_default=False)] = None,
    suite_seed: Annotated[int | None, typer.Option(help="The seed of the suite's start states and noise, from 0 to 2^63 − 1 (default 20261216, the seed the recipes were chosen on). Another seed gives held-out starts; its results are kept beside the default's, as <suite>-seed<N>.", rich_help_panel=SUITE_PANEL, show_default=False)] = None,
    controller: Annotated[Controller | None, typer.Option(help="Evaluate a classical reference controller instead of runs: aicardi (Aicardi et al., 1995), graceful (Park and Kuipers' law as Nav2's Graceful Controller parks), mppi (Williams et al., 2017, as Nav2's MPPI) or nmpc (nonlinear MPC with CasADi and IPOPT: pip install 'ddrive[mpc]'). See docs/league.md.", rich_help_panel=CONTROLLER_PANEL, show_default=False)] = None,
    controller_option: Annotated[list[str] | None, typer.Option("--controller-option", "-O", metavar="KEY=VALUE", help="With --controller: one of its options (docs/league.md lists them with their defaults), e.g. -O samples=256 -O goal.xy=0.02; repeat it. Options that differ from the defaults give the controller a folder of its own.", rich_help_panel=CONTROLLER_PANEL, show_default=False)] = None,
    input_type: Annotated[InputType, typer.Option("--input", help="With --controller: the input type it drives.", rich_help_panel=CONTROLLER_PANEL)] = InputType.U,
    delta: Annotated[float, typer.Option(help="With --controller or --model: the goal-vicinity factor δ that defines success: 0.8, 1.0 or 1.2.", rich_help_panel=CONTROLLER_PANEL)] = 0.8,
    robot: Annotated[Robot, typer.Option(help="With --controller: the robot it drives (runs use their own).", rich_help_panel=CONTROLLER_PANEL)] = Robot["paper"],
    model: Annotated[Path | None, typer.Option(help="Evaluate an exported actor model instead of runs: an ONNX file of ddrive's contract (ddrive export, or another learner's actor written with ddrive.export.onnx_format, as examples/sb3_recommended.py does), run in onnxruntime at its control period with its last actions fed back; what it drives comes from its metadata. Nothing is written.", rich_help_panel=MODEL_PANEL, show_default=False)] = None,
    sim: Annotated[Sim, typer.Option(help="The simulator the tests run in: kinematic (the paper's Euler-integrated kinematics, what runs train in) or mujoco (the robot as rigid bodies with wheel motors in MuJoCo: pip install 'ddrive[mujoco]'; docs/evaluation.md#the-mujoco-simulator). A suite in MuJoCo is kept beside the kinematic one, as <suite>-mujoco; a validation in MuJoCo is printed, not written.")] = Sim.kinematic,
    store: StoreOption = DEFAULT_STORE,
    json_output: JsonOption = False,
) -> None:
    """Validate runs (or a reference controller, or an exported model) on the paper's start
    states, or run a scenario suite: J_xy, J_q, J_qk, J_a, success and escape, with 95 % intervals.
    A RUN argument that is an .onnx file is evaluated as --model."""
    from ddrive.cli.common import options_named, print_json
    from ddrive.errors import ConfigError
    from ddrive.store.files import Store

    root = Store(store)
    if model is None and runs and len(runs) == 1 and runs[0].lower().endswith(".onnx"):
        model, runs = Path(runs[0]), None  # the exported file itself, as --model takes it
    if scenario and suite is None:
        raise ConfigError("--scenario picks scenarios of a suite: give --suite too")
    if suite_seed is not None and suite is None:
        raise ConfigError("--suite-seed seeds a suite's start states: give --suite too")
    if sum(bool(x) for x in (runs, controller is not None, model is not None)) > 1:
        raise ConfigError("give runs, --controller or --model: one of them")
    if controller_option and controller is None:
        raise ConfigError("--controller-option sets an option of --controller: give --controller too")
    settings = parse_settings(controller_option or [])
    if controller is not None:
        from ddrive.evaluate.controllers import controller_options

        controller_options(controller.value, settings)  # a bad option fails before anything runs
    if suite is not None:
        from ddrive.evaluate.suites import DEFAULT_SUITE_TESTS, SUITE_SEED, check_suite_seed, scenarios
        from ddrive.runs.suite_runs import MAX_BATCH_TESTS, evaluate_controller_suite, evaluate_suite

        scenarios(suite, scenario)  # an unknown suite or scenario fails before anything is read
        seed = SUITE_SEED if suite_seed is None else check_suite_seed(suite_seed)
        n = DEFAULT_SUITE_TESTS if tests is None else tests
        if n > MAX_BATCH_TESTS:  # one run's tests of a scenario are one batched rollout, in memory
            raise ConfigError(f"--tests of a suite must be at most {MAX_BATCH_TESTS:,} per scenario (one batched rollout, about 3 GB), got {n}")
        with options_named(TESTS_NAME):
            if model is not None:
                from ddrive.export.model_eval import evaluate_model_suite

                suite_result = evaluate_model_suite(model, delta, suite, n, scenario, seed, sim.value)
            elif controller is not None:
                suite_result = evaluate_controller_suite(controller.value, input_type.value, delta, root, suite, n, scenario, robot.value, seed, sim.value, settings)
            else:
                from ddrive.cli.common import suite_progress

                folders, actors = _resolve(root, runs)
                with suite_progress() as on_progress:
                    suite_result = evaluate_suite(folders, root, suite, n, scenario, on_progress, seed, actors, sim.value)
        if json_output:
            print_json(suite_result.to_dict())
        else:
            _print_suite(suite_result)
        return
    from ddrive.pipeline import evaluate_controller, evaluate_runs

    n = 10 if tests is None else tests
    with options_named(TESTS_NAME):  # the tests' bound is each robot's, checked before any test runs
        if model is not None:
            from ddrive.export.model_eval import evaluate_model

            results = [evaluate_model(model, delta, n, sim.value)]
        elif controller is not None:
            from ddrive.runs.validation import check_tests, robot_params

            check_tests(n, robot_params(robot.value))
            results = [evaluate_controller(controller.value, input_type.value, delta, root, n, robot.value, sim.value, settings)]
        else:
            folders, actors = _resolve(root, runs)
            results = [r for r in evaluate_runs(folders, root, n, actors=actors, sim=sim.value) if r is not None]
    if json_output:
        documents = [{"run_id": r.run_id, "path": str(r.path), "tests": r.rows, "means": r.means} for r in results]
        print_json(documents[0] if len(documents) == 1 else {"runs": documents, "pooled": _pooled(results)})
        return
    for result in results:
        _print_validation(result)
    if len(results) > 1:
        _print_pooled(_pooled(results), len(results))


TESTS_NAME = {"tests": "--tests"}


def parse_settings(items: list[str]) -> dict[str, str]:
    """``KEY=VALUE`` texts as a mapping; a malformed or repeated one is a ConfigError."""
    from ddrive.errors import ConfigError

    settings: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip() or not value.strip():
            raise ConfigError(f"--controller-option takes KEY=VALUE, got {item!r}")
        if key.strip() in settings:
            raise ConfigError(f"--controller-option {key.strip()} is given twice")
        settings[key.strip()] = value.strip()
    return settings


def _resolve(root: Any, runs: list[str] | None) -> tuple[list[Any], list[str]]:
    """The folders of the runs given (``latest`` if none) and which actor of each (``RUN:best``)."""
    from ddrive.store.artifacts import split_actor_ref

    refs = [split_actor_ref(r) for r in runs or ["latest"]]
    return [root.resolve(name) for name, _ in refs], [actor for _, actor in refs]


def _pooled(results: list[Any]) -> dict[str, Any]:
    from ddrive.evaluate.indicators import summary

    return summary([r.validation for r in results])


def _plus_minus(mean: float, interval: list[float]) -> str:
    half = (interval[1] - interval[0]) / 2
    return f"{mean:.3g} ±{round(half) if half >= 10 else f'{half:.1g}'}"


def _ci(values: list[float], digits: str = ".3g") -> str:
    return f"[{values[0]:{digits}}, {values[1]:{digits}}]"


def _print_validation(result: Any) -> None:
    from rich import box
    from rich.table import Table

    from ddrive.cli.common import stdout_console

    table = Table(title=f"Validation of {result.run_id}", caption="d_N in m, α_N in rad; lower J is better; ok: the final state is in Q_s", box=box.SIMPLE_HEAD)
    for column in ("test", "N", "J_xy", "J_q", "J_qk", "J_a", "d_N", "α_N", "result"):
        table.add_column(column, justify="right", no_wrap=True)
    for row in result.rows:
        outcome = "ok" if row["success"] else ("escaped" if row["escaped"] else "")
        table.add_row(
            str(row["test"]), str(row["N"]), f"{row['J_xy']:.3g}", f"{row['J_q']:.3g}", f"{row['J_qk']:.3g}",
            f"{row['J_a']:.3g}", f"{row['final_d']:.3f}", f"{row['final_alpha']:.3f}", outcome,
        )
    m = result.means
    table.add_section()
    table.add_row("mean", "", f"{m['mean_J_xy']:.3g}", f"{m['mean_J_q']:.3g}", f"{m['mean_J_qk']:.3g}", f"{m['mean_J_a']:.3g}", "", "", "")
    for end, label in ((0, "95 % CI from"), (1, "to")):  # one number a cell: the row never wraps in 80 columns
        table.add_row(label, "", *(f"{m[f'mean_{n}_ci95'][end]:.3g}" for n in ("J_xy", "J_q", "J_qk", "J_a")), "", "", "")
    stdout_console.print(table)
    stdout_console.print(_rates_line(m))


def _rates_line(m: dict[str, Any]) -> str:
    return (
        f"{m['success_rate']:.0%} of {m['tests']} tests ended in Q_s (95 % CI {_ci(m['success_ci95'], '.0%')}); "
        f"{m['escape_rate']:.0%} left the world ({_ci(m['escape_ci95'], '.0%')})."
    )


def _print_pooled(m: dict[str, Any], runs: int) -> None:
    from ddrive.cli.common import stdout_console

    stdout_console.print(f"All {runs} runs: J̄_xy {m['mean_J_xy']:.3g} {_ci(m['mean_J_xy_ci95'])}, J̄_qk {m['mean_J_qk']:.3g} {_ci(m['mean_J_qk_ci95'])}. " + _rates_line(m))


def _print_suite(result: Any) -> None:
    from rich import box
    from rich.table import Table

    from ddrive.cli.common import stdout_console
    from ddrive.evaluate.suites import SUITE_SEED

    runs = ", ".join(result.labels) if len(result.labels) <= 2 else f"{len(result.labels)} runs"
    table = Table(
        title=f"Suite {result.suite} of {runs}" + ("" if result.seed == SUITE_SEED else f", suite seed {result.seed}") + ("" if result.sim == "kinematic" else f", in {result.sim}"),
        box=box.SIMPLE_HEAD, padding=(0, 1),
        caption=(
            f"{result.scenarios[0]['tests'] if result.scenarios else 0} tests per scenario; (…) and ±: 95 % intervals (one run: Wilson, bootstrap over tests; several: t over runs) "
            "over runs, then tests; ± is half the interval's width); --json has every interval"
        ),
    )
    table.add_column("scenario", no_wrap=True)
    for column in ("success %", "esc. %", "J̄_xy", "J̄_qk"):
        table.add_column(column, justify="right", no_wrap=True)
    for s in result.scenarios:
        lo, hi = s["success_ci95"]
        table.add_row(
            s["scenario"], f"{100 * s['success_rate']:.1f} ({100 * lo:.1f}–{100 * hi:.1f})", f"{100 * s['escape_rate']:.1f}",
            _plus_minus(s["mean_J_xy"], s["mean_J_xy_ci95"]), _plus_minus(s["mean_J_qk"], s["mean_J_qk_ci95"]),
        )
    stdout_console.print(table)
