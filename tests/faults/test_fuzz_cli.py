"""Fuzz the command line with hypothesis: numbers, NaN, infinities, negatives, huge values,
empty strings, unicode and paths with '..' for every option of every command (read from the
commands themselves, so a new option is fuzzed too). Each either
stops with a nonzero exit code and one ``error:`` line, never a traceback, or hands only
valid arguments to the library (stubbed here so that nothing trains). Run ids from the
command line never resolve outside the store. Derandomized: every run tries the same
command lines, so CI is reproducible (a random run once found ``sweep --seeds <huge>``
building a grid of billions of runs in memory, now refused)."""

from __future__ import annotations

import string
from pathlib import Path

import pytest
import typer
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.core import TyperArgument
from typer.testing import CliRunner

from ddrive.cli import app
from ddrive.errors import DDriveError
from ddrive.learn.config import TrainConfig
from ddrive.store.files import Store

pytestmark = pytest.mark.faults


class Reached(DDriveError):
    """The library was reached: the command line was valid."""

    exit_code = 90


def _reached(*args, **kwargs):
    for value in [*args, *kwargs.values()]:
        if isinstance(value, TrainConfig):
            TrainConfig.from_dict(value.to_dict())  # a valid config round-trips
    raise Reached("reached the library")


STUBS = [
    "ddrive.pipeline.train", "ddrive.pipeline.evaluate_run", "ddrive.pipeline.evaluate_controller",
    "ddrive.sweep.runner.run_sweep", "ddrive.report.build.build_report", "ddrive.export.exporter.export_run",
    "ddrive.sim.demo.constant_action_rollout", "ddrive.report.recipe_study.build_recipe_report",
]

NASTY = st.one_of(
    st.sampled_from(["nan", "-nan", "inf", "-inf", "-1", "0", "1e400", "-1e400", "1e30", "99999999999999999999999", "", " ", "..", "../..",
                     "../../etc/passwd", "/", "./..", "a/../../b", "c0", "c9", "U,", ",", ",,", "0/0", "1/0", "3/2", "-1/2", "1.5", "0x10", "½", "∞", "c８",
                     "9223372036854775808", "1e9", "10000000", "0,1e200", "1e308,0,0", ",".join(["4096"] * 64), "U,c9,gaussian,nan", "0/1000000"]),
    st.text(max_size=12),
    st.integers(min_value=-(10**30), max_value=10**30).map(str),
    st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=False).map(repr),  # torch flushes denormals process-wide
)

def _every_option() -> dict[str, list[tuple[str, bool]]]:
    """Every command's options, as (name, is a flag), and "RUN" for its argument; each
    on/off flag pair gives both of its names."""
    out: dict[str, list[tuple[str, bool]]] = {}

    def walk(group, prefix: list[str]) -> None:
        for name, command in group.commands.items():
            if hasattr(command, "commands"):
                walk(command, [*prefix, name])
                continue
            options = []
            for param in command.params:
                if isinstance(param, TyperArgument):
                    options.append(("RUN", False))
                elif param.name != "help":
                    options += [(opt, bool(param.is_flag)) for opt in [*param.opts, *param.secondary_opts] if opt.startswith("--")]
            out[" ".join([*prefix, name])] = options

    walk(typer.main.get_command(app), [])
    return out


COMMANDS = _every_option()


def test_every_option_of_every_command_is_fuzzed():
    """The list is read from the commands: the switches, --recipe, --engine, … are all in it."""
    assert {"train", "eval", "sweep", "report", "export", "store ls", "store show", "store verify", "store gc", "env rollout"} <= set(COMMANDS)
    train = {name for name, _ in COMMANDS["train"]}
    assert {"--recipe", "--engine", "--timeout-terminal", "--log-all", "--noise-relative", "--noise-absolute", "--twin-critics", "--observation"} <= train
    assert {"--recipes", "--address", "--backend", "--engine"} <= {name for name, _ in COMMANDS["sweep"]}


@st.composite
def command_lines(draw):
    command = draw(st.sampled_from(sorted(COMMANDS)))
    options = draw(st.lists(st.sampled_from(COMMANDS[command]), min_size=1, max_size=3, unique=True))
    argv = command.split()
    for option, flag in options:
        if flag:
            argv.append(option)
        else:
            value = draw(NASTY)
            argv += [value] if option == "RUN" else [option, value]
    if ("RUN", False) in COMMANDS[command] and ("RUN", False) not in options:
        argv.insert(len(command.split()), "latest")
    return argv


@pytest.fixture
def stubbed(monkeypatch, tmp_path):
    for target in STUBS:
        monkeypatch.setattr(target, _reached)
    monkeypatch.chdir(tmp_path)
    return tmp_path


@settings(max_examples=400, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(argv=command_lines())
def test_bad_command_lines_get_one_line_errors(stubbed, argv):
    before = sorted(p.relative_to(stubbed) for p in stubbed.rglob("*"))
    result = CliRunner().invoke(app, argv)
    assert "Traceback" not in result.output, (argv, result.output)
    assert result.exception is None or isinstance(result.exception, SystemExit), (argv, repr(result.exception))
    if result.exit_code != 0:
        # train --live announces its server before it starts training: a status line, not the error
        lines = [line for line in result.stderr.splitlines() if line.strip() and not line.startswith("Serving the training to Foxglove at ")]
        assert len(lines) == 1 and lines[0].startswith("error: "), (argv, result.stderr)
    else:  # only the store commands and the rollout can succeed, and on nothing
        assert argv[0] in ("store", "env"), (argv, result.output)
    after = sorted(p.relative_to(stubbed) for p in stubbed.rglob("*"))
    assert after == before, (argv, "wrote files")


BEYOND_BOUNDS = [
    (["train", "--seed", str(2**63)], "--seed must be at most 9223372036854775807"),
    (["train", "--latency-max", "1e9"], "--latency-max must be at most the episode's length, 4 s"),
    (["train", "--last-actions", "10000000"], "--last-actions must be at most 800"),
    (["train", "--last-actions", "30", "--engine", "native"], "--last-actions must be at most 29 with engine native"),
    (["train", "--actor-hidden", ",".join(["4096"] * 64)], "--actor-hidden takes at most 8 layer sizes"),
    (["train", "--critic-hidden", "4097"], "--critic-hidden sizes must be between 1 and 4096"),
    (["train", "--actor-hidden", "64,64,64,64,64,64,64,64", "--engine", "native"], "the native engine needs 1 to 7 hidden layers"),
    (["train", "--batch-size", "1000000000"], "--batch-size must be at most 100000 (the replay memory's size)"),
    (["train", "--steps", "1000000001"], "--steps must be at most 1000000000"),
    (["train", "--steps", "2000000", "--log-all"], "give --log-every 2 or more"),
    (["train", "--log-every", "99999999999999999999"], "--log-every must be from 1 to 9223372036854775807"),
    (["train", "--checkpoint-every", str(2**63)], "--checkpoint-every must be from 1 to 9223372036854775807"),
    (["train", "--action-repeat", "801"], "--action-repeat must be at most 800"),
    (["train", "--noise-sigma", "1e38"], "--noise-sigma must be at most 1e+06"),
    (["train", "--reward-scale", "1e7"], "--reward-scale must be at most 1e+06"),
    (["sweep", "--tests", "0"], "--tests must be between 1 and 1309, got 0"),
    (["sweep", "--tests", "1310"], "--tests must be between 1 and 1309, got 1310"),
    (["sweep", "--tests", "400", "--robot", "turtlebot3-burger"], "--tests must be between 1 and 349"),
    (["sweep", "--seeds", str(2**63 + 1)], "runs, more than 100,000"),
    (["sweep", "--jobs", "1000000"], "--jobs must be from 1 to 100000"),
    (["sweep", "--shard", "0/1000000"], "N <= 100,000"),
    (["sweep", "--batch-size", "1000000000"], "--batch-size must be at most 100000"),
    (["eval", "--controller", "aicardi", "--tests", "100000"], "--tests must be between 1 and 1309"),
    (["eval", "latest", "--suite", "robustness", "--tests", "40000"], "--tests of a suite must be at most 32,000"),
    (["env", "rollout", "--profile", "paper", "--cost", "c1", "--action", "0,1e200", "--json"], "--action components must each be at most 1e+06"),
    (["env", "rollout", "--seed", str(2**63)], "--seed must be from 0 to 9223372036854775807"),
    (["report", "--focus", "U,c9,gaussian,nan"], "--focus: unknown cost 'c9'"),
    (["report", "--focus", "U,c8,gaussian,nan"], "--focus: unknown delta 'nan'"),
    (["report", "--focus", "X,c8,gaussian,0.8"], "--focus: unknown input type 'X'"),
    (["report", "--focus", "U,c8,pink,0.8"], "--focus: unknown noise 'pink'"),
]
"""Numbers beyond their documented bound, each found to crash or to cost hours or gigabytes before
it failed: each is refused before the library does any work, with the bound in one error line."""


@pytest.mark.parametrize(("argv", "message"), BEYOND_BOUNDS, ids=lambda v: " ".join(v)[:60] if isinstance(v, list) else "")
def test_numbers_beyond_their_bounds_are_refused_before_any_work(stubbed, argv, message):
    result = CliRunner().invoke(app, argv)
    assert result.exit_code == 2, (argv, result.output, repr(result.exception))  # 90: the stubbed library was reached
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], (argv, result.stderr)
    assert "Traceback" not in result.output and not list(stubbed.rglob("*"))


RUN_IDS = st.one_of(st.text(max_size=40), st.text(alphabet=string.ascii_letters + "./-_\\", max_size=40), st.sampled_from(["..", ".", "../x", "x/..", "/etc", "~", "a\x00b"]))


@settings(max_examples=500, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(run_id=RUN_IDS)
def test_run_ids_never_resolve_outside_the_store(tmp_path, run_id):
    root = tmp_path / "store"
    (root / "runs").mkdir(parents=True, exist_ok=True)
    store = Store(root)
    try:
        folder = store.run_dir(run_id)
    except DDriveError:
        return
    assert Path(folder).resolve().parent == (root / "runs").resolve()
