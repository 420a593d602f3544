"""What a new user of SB3, RL Zoo and Foxglove hit first (issue 33): shell habits, help pages they
can read, one-line errors in ddrive's own words, and the Gymnasium and SB3 defects they found."""

from __future__ import annotations

import errno
import os
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import numpy as np
import pytest
from test_report import make_run
from typer.testing import CliRunner

from ddrive.cli import app
from ddrive.store.files import Store

ROOT = Path(__file__).resolve().parent.parent
runner = CliRunner()


def _ddrive(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    """``ddrive ARGS`` in a process of its own, as a shell runs it (its terminal width from COLUMNS)."""
    return subprocess.run([sys.executable, "-c", "from ddrive.cli import main; main()", *args], capture_output=True, text=True, env={**os.environ, **(env or {})}, cwd=ROOT)


def test_version_prints_the_installed_version():
    done = runner.invoke(app, ["--version"])
    assert done.exit_code == 0 and done.output.strip() == f"ddrive {version('ddrive')}"


def test_shell_completion_completes_commands_and_choices():
    done = _ddrive(env={"_DDRIVE_COMPLETE": "complete_bash", "COMP_WORDS": "ddrive tr", "COMP_CWORD": "1"})
    assert done.returncode == 0 and done.stdout.split() == ["train"]
    choices = _ddrive(env={"_DDRIVE_COMPLETE": "complete_bash", "COMP_WORDS": "ddrive train --input ", "COMP_CWORD": "3"})
    assert choices.stdout.split() == ["U", "Omega"]
    assert "--install-completion" in runner.invoke(app, ["--help"]).output


HELP_PAGES = [[], ["train"], ["eval"], ["sweep"], ["report"], ["export"], ["store", "show"], ["store", "ls"], ["env", "rollout"]]


@pytest.mark.parametrize("command", HELP_PAGES, ids=lambda c: " ".join(c) or "ddrive")
def test_help_pages_name_values_as_a_user_reads_them(command):
    page = runner.invoke(app, [*command, "--help"], terminal_width=100).output
    for python_type in ("<list[", "<int>", "<float>", "<str>", "<path>", "{RUN}", "[RUN...]..."):
        assert python_type not in page, f"{python_type} in ddrive {' '.join(command)} --help"


def test_usage_and_arguments_of_run_commands():
    assert "Usage: ddrive export [OPTIONS] RUN\n" in runner.invoke(app, ["export", "--help"]).output
    page = runner.invoke(app, ["eval", "--help"]).output
    assert "Usage: ddrive eval [OPTIONS] [RUN...]\n" in page and "--tests INTEGER" in page


def test_a_bad_choice_is_said_in_ddrives_words():
    done = runner.invoke(app, ["train", "--robot", "roomba"])
    assert done.exit_code == 2 and "Value error" not in done.output
    assert "'roomba' is not one of 'paper', 'turtlebot3-burger'" in done.output


def test_virtual_environments_are_ignored_by_git():
    ignored = subprocess.run(["git", "check-ignore", "-q", ".venv/bin/python"], cwd=ROOT)
    assert ignored.returncode == 0


def test_a_second_train_of_a_validated_run_does_not_ask_to_validate_it(tmp_path):
    store = ["--store", str(tmp_path), "--steps", "200", "--seed", "3"]
    assert runner.invoke(app, ["train", *store]).exit_code == 0
    assert runner.invoke(app, ["eval", "latest", "--store", str(tmp_path), "--tests", "2"]).exit_code == 0
    again = runner.invoke(app, ["train", *store])
    assert again.exit_code == 0 and "already trained" in again.stderr
    assert "Validate it with" not in again.stderr and "validated already" in again.stderr


def test_a_read_only_store_is_a_failed_write_exit_8(tmp_path, monkeypatch):
    from filelock import FileLock

    store = Store(tmp_path / "store")
    make_run(store, "U", "c8", "gaussian", 0.8, 0, [1, 2])

    def read_only(self, *args, **kwargs):
        raise OSError(errno.EROFS, "Read-only file system", str(self.lock_file))

    monkeypatch.setattr(FileLock, "acquire", read_only)
    for command in (["store", "index"], ["eval", "latest", "--tests", "2"]):
        done = runner.invoke(app, [*command, "--store", str(store.root)])
        assert done.exit_code == 8, (command, done.output)
        assert "Read-only file system" in done.output and "Traceback" not in done.output


def test_a_store_without_the_papers_focus_still_gets_fig5_to_7_and_a_missing_focus_is_refused(tmp_path, caplog):
    store = Store(tmp_path / "store")
    make_run(store, "U", "c8", "gaussian", 1.0, 0, [1, 2, 3], success=[True, False, True], mcap=True)
    done = runner.invoke(app, ["report", "--store", str(store.root), "--out", str(tmp_path / "out"), "--json"])
    assert done.exit_code == 0, done.output
    assert "they show input U, cost c8, noise gaussian, delta 1.0" in caplog.text
    assert {"fig5", "fig6", "fig7"} <= set(__import__("json").loads(done.stdout)["figures"])
    missing = runner.invoke(app, ["report", "--store", str(store.root), "--out", str(tmp_path / "out2"), "--focus", "U,c8,gaussian,1.2"])
    assert missing.exit_code == 2 and "no validated run has that configuration" in missing.output and "U,c8,gaussian,1.0" in missing.output


def test_the_vector_env_renders_and_its_info_says_is_success():
    import gymnasium as gym

    import ddrive.integrations.gym_env  # noqa: F401 - registers the environment

    envs = gym.make_vec("ddrive/DiffDrive-v0", num_envs=3, render_mode="rgb_array")
    envs.reset(seed=4, options={"state": np.array([[0.0, 0.01, 0.0], [0.0, 1.0, 0.0], [0.0, -0.5, 0.5]])})
    _, _, _, _, info = envs.step(np.zeros((3, 2)))
    assert info["is_success"].tolist() == [True, False, False] and info["_is_success"].all()
    frames = envs.render()
    assert len(frames) == 3 and all(f.shape == (256, 256, 3) and f.dtype == np.uint8 for f in frames)
    assert not np.array_equal(frames[0], frames[1])  # each robot where it is


def test_sb3s_vec_env_passes_the_goal_quantities_and_renders():
    pytest.importorskip("stable_baselines3")
    from ddrive.integrations.sb3 import SB3VecEnv

    env = SB3VecEnv(num_envs=2, render_mode="rgb_array", max_episode_steps=2)
    env.reset()
    _, _, dones, infos = env.step(np.zeros((2, 2)))
    assert not dones.any() and all(set(i) == {"d", "alpha", "in_goal", "is_success"} for i in infos)
    _, _, dones, infos = env.step(np.zeros((2, 2)))
    assert dones.all() and all("terminal_observation" in i and "is_success" in i for i in infos)
    image = env.render()
    assert image is not None and image.shape == (512, 256, 3)  # SB3 tiles the two robots' drawings (a column of two)


def test_a_200_step_rollout_fits_80_columns_without_cutting_a_number():
    done = _ddrive("env", "rollout", "--steps", "200", env={"COLUMNS": "80"})
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert all(len(line) <= 80 for line in lines) and "…" not in done.stdout
    assert any(line.split()[:1] == ["200"] for line in lines)  # the last step's row is whole


def test_the_validation_table_fits_80_columns(tmp_path):
    assert runner.invoke(app, ["train", "--store", str(tmp_path), "--steps", "200"]).exit_code == 0
    done = _ddrive("eval", "latest", "--store", str(tmp_path), "--tests", "3", env={"COLUMNS": "80"})
    assert done.returncode == 0, done.stderr
    assert all(len(line) <= 80 for line in done.stdout.splitlines()) and "…" not in done.stdout
    assert "95 % CI from" in done.stdout and "[" not in done.stdout.split("95 % CI from")[1].splitlines()[0]
