"""The ``ddrive env`` commands and the CLI's error boundary and start-up."""

import json
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from ddrive.cli import app

runner = CliRunner()


def test_rollout_json_is_the_trajectory():
    result = runner.invoke(app, ["env", "rollout", "--action", "0,0.5", "--start", "0,0.5,0", "--steps", "10", "--json", "--cost", "c3"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert data["steps"] == 10 and len(data["rows"]) == 11
    last = data["rows"][-1]
    assert last["x"] == pytest.approx(0.5 + 10 * 0.005 * 0.5) and last["y"] == 0.0
    # c3 along the x axis with θ = 0: reward −200·x at each step k
    assert [row["reward"] for row in data["rows"][1:]] == pytest.approx([-200 * (0.5 + 0.0025 * k) for k in range(1, 11)])


def test_rollout_table_is_printed():
    result = runner.invoke(app, ["env", "rollout", "--input", "Omega", "--action", "10,10", "--steps", "5"])
    assert result.exit_code == 0, result.output
    assert "Omega, c8" in result.stdout and "Return" in result.stdout


def test_rollout_stops_when_leaving_the_world():
    result = runner.invoke(app, ["env", "rollout", "--action", "0,1", "--start", "0,2.401,0", "--steps", "800", "--json"])
    data = json.loads(result.stdout)
    assert data["escaped"] and data["steps"] == 20  # 0.1 m at 5 mm per step


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--cost", "c9"], "unknown cost 'c9'"),
        (["--delta", "0.7"], "unknown delta 0.7"),
        (["--action", "nan,1"], "--action must be 2"),
        (["--steps", "0"], "steps must be between 1 and 800"),
        (["--start", "1,2"], "--start must be 3"),
    ],
)
def test_bad_input_is_one_line_and_nonzero(args, message):
    result = runner.invoke(app, ["env", "rollout", *args])
    assert result.exit_code == 2
    assert message in result.stderr
    assert "Traceback" not in result.output
    assert len(result.stderr.strip().splitlines()) == 1


def test_help_imports_none_of_the_heavy_libraries():
    """What keeps ``ddrive --help`` fast: torch, pyarrow, matplotlib and onnx load inside the commands."""
    code = "import sys; from ddrive.cli import app; print(sorted(m for m in ('torch', 'pyarrow', 'matplotlib', 'onnx', 'onnxruntime', 'mcap') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
    help_run = subprocess.run([sys.executable, "-m", "ddrive", "--help"], capture_output=True, text=True)
    assert help_run.returncode == 0 and "env" in help_run.stdout


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["train", "--input", "X"], "Invalid value for '--input'"),
        (["train", "--steps", "abc"], "Invalid value for '--steps'"),
        (["trian"], "No such command 'trian'"),
        (["env", "rollout", "--bogus"], "No such option: --bogus"),
        (["--bogus"], "No such option: --bogus"),
    ],
)
def test_bad_command_lines_are_one_line_errors(args, message):
    result = runner.invoke(app, args)
    assert result.exit_code == 2
    assert result.stderr.startswith("error: ") and message in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and "Traceback" not in result.output


def test_bare_ddrive_prints_the_help():
    result = runner.invoke(app, [])
    assert result.exit_code == 2 and "Usage: ddrive" in result.stdout and "error" not in result.stderr


def _leaf_commands():
    import typer

    def walk(group, prefix):
        for name, command in group.commands.items():
            if hasattr(command, "commands"):
                yield from walk(command, [*prefix, name])
            else:
                yield [*prefix, name], command

    return list(walk(typer.main.get_command(app), []))


@pytest.mark.parametrize(("path", "command"), _leaf_commands(), ids=lambda v: " ".join(v) if isinstance(v, list) else "")
def test_every_help_page_fits_80_columns_with_every_option_whole(path, command):
    result = runner.invoke(app, [*path, "--help"], env={"COLUMNS": "80"})
    assert result.exit_code == 0, result.output
    lines = result.stdout.splitlines()
    assert max(len(line) for line in lines) <= 80
    text = " ".join(lines)
    for param in command.params:
        for name in getattr(param, "opts", []) + getattr(param, "secondary_opts", []):
            if name.startswith("--"):
                assert name in text.split() or f"{name}/" in text or any(w.startswith(name) for w in text.split()), (path, name)
        help_words = (getattr(param, "help", None) or "").split()
        if help_words:  # the whole help text is there, wrapped, not cut
            assert " ".join(help_words[-3:]).rstrip(".") in " ".join(text.split()), (path, param.name)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--profile", "paper", "--cost", "c1", "--action", "0,1e200", "--json"], "--action components must each be at most 1e+06 in magnitude"),
        (["--action", "-2e6,0"], "at most 1e+06"),
        (["--start", "0,2.6,0"], "--start x and y must lie in the world"),
        (["--seed", "-1"], "--seed must be from 0 to 9223372036854775807"),
        (["--seed", "9223372036854775808"], "--seed must be from 0 to 9223372036854775807"),
        (["--every", "801"], "--every must be from 0 to 800"),
        (["--every", "-3"], "--every must be from 0 to 800"),
    ],
)
def test_rollout_numbers_beyond_their_bounds_are_one_line_errors(args, message):
    result = runner.invoke(app, ["env", "rollout", *args])
    assert result.exit_code == 2, result.output
    assert result.stderr.startswith("error: ") and message in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert "Traceback" not in result.output and result.stdout == ""


def test_rollout_wraps_a_huge_start_heading():
    result = runner.invoke(app, ["env", "rollout", "--start", "1e308,0,0", "--steps", "3", "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert all(-3.141592653589793 <= row["theta"] < 3.141592653589793 for row in data["rows"]) and data["start"][0] == data["rows"][0]["theta"]


def test_rollout_json_writes_a_number_that_is_not_finite_as_null(monkeypatch):
    from ddrive.sim import demo

    real = demo.constant_action_rollout

    def overflowing(**kwargs):
        report = real(**kwargs)
        report.rows[1]["reward"] = float("-inf")
        return demo.RolloutReport(**(report.to_dict() | {"total_reward": float("-inf")}))

    monkeypatch.setattr(demo, "constant_action_rollout", overflowing)
    result = runner.invoke(app, ["env", "rollout", "--steps", "2", "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert data["total_reward"] is None and data["rows"][1]["reward"] is None and data["rows"][2]["reward"] is not None


def _numeric(param) -> bool:
    """The option takes an int or a float (read from its annotation: Typer's own types)."""
    import typing

    annotation = param.type_descriptor.annotation
    return annotation in (int, float) or bool(set(typing.get_args(annotation)) & {int, float})


def test_every_numeric_option_documents_its_upper_bound():
    """An int or float option's help says how far it goes (a choice of numbers lists them)."""
    bounded = ("at most", "2**63−1", " to ", "0.8, 1.0 or 1.2", "below", "<=", "between")
    numeric, missing = [], []
    for path, command in _leaf_commands():
        for param in command.params:
            if getattr(param, "type_descriptor", None) is not None and _numeric(param):
                numeric.append((" ".join(path), param.opts[0]))
                if not any(word in (param.help or "") for word in bounded):
                    missing.append(numeric[-1])
    assert ("train", "--seed") in numeric and ("train", "--batch-size") in numeric and ("sweep", "--tests") in numeric
    assert missing == []
