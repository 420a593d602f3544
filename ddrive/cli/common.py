"""Parsing and output helpers shared by the CLI commands."""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable
from typing import Any

from rich.console import Console

from ddrive.errors import ConfigError

stderr_console = Console(stderr=True, highlight=False, soft_wrap=True)  # no colours inside run ids; long paths never broken
stdout_console = Console()


def parse_floats(text: str, count: int, what: str) -> list[float]:
    """``"0.5,0.2"`` → ``[0.5, 0.2]``; exactly ``count`` finite numbers or a ConfigError."""
    parts = [p.strip() for p in text.split(",")]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise ConfigError(f"{what} must be {count} comma-separated numbers, got {text!r}") from None
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise ConfigError(f"{what} must be {count} comma-separated finite numbers, got {text!r}")
    return values


def parse_ints(text: str, what: str) -> tuple[int, ...]:
    """``"64,64"`` → ``(64, 64)``: one or more whole numbers from 1 to 4096, or a ConfigError."""
    try:
        values = tuple(int(p.strip()) for p in text.split(","))
    except ValueError:
        raise ConfigError(f"{what} must be comma-separated whole numbers, got {text!r}") from None
    if not all(1 <= v <= 4096 for v in values):
        raise ConfigError(f"{what} sizes must be between 1 and 4096, got {text!r}")
    return values


def print_json(data: Any) -> None:
    """One JSON document on stdout, nothing else."""
    sys.stdout.write(json.dumps(data, allow_nan=False, default=_jsonable) + "\n")


def _jsonable(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    if hasattr(value, "value"):
        return value.value
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


class _PlainLines:
    """Progress as one plain line every ``every`` seconds, for logs that are not a terminal."""

    def __init__(self, every: float = 30.0) -> None:
        import time

        self._clock = time.monotonic
        self.every = every
        self._last = -every

    def maybe_print(self, text: str, force: bool = False) -> None:
        now = self._clock()
        if force or now - self._last >= self.every:
            self._last = now
            print(text, file=sys.stderr, flush=True)


class _Bar:
    """A rich progress bar on stderr, built at its first update (after any early error)."""

    def __init__(self, *columns: str) -> None:
        self.columns = columns
        self._progress: Any = None
        self._task: Any = None

    def show(self, description: str, completed: int, total: int, **fields: str) -> None:
        if self._progress is None:
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

            self._progress = Progress(
                TextColumn("[bold]{task.description}"), BarColumn(bar_width=20), *(TextColumn(c) for c in self.columns),
                TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(), console=stderr_console,
            )
            self._progress.start()
            self._task = self._progress.add_task(description, total=total, **fields)
        self._progress.update(self._task, completed=completed, total=total, **fields)

    def stop(self) -> None:
        if self._progress is not None:
            self._progress.stop()


class training_progress:
    """Training progress on stderr: a bar on a terminal, a line every 30 s otherwise.

    The context value is the progress callback that the library calls.
    """

    def __init__(self, label: str = "train") -> None:
        self.label = label
        self._bar = _Bar("{task.completed}/{task.total}", "{task.fields[rate]}", "{task.fields[episodes]}", "{task.fields[reward]}")
        self._plain = _PlainLines()

    def __enter__(self) -> Callable[[Any], None]:
        return self.update

    def update(self, p: Any) -> None:
        reward = "" if p.recent_mean_reward is None else f"r̄ {p.recent_mean_reward:.3g}"
        runs = f"{p.runs} runs, " if p.runs > 1 else ""
        if not stderr_console.is_terminal:
            line = f"{self.label}: step {p.step}/{p.total}, {runs}{p.steps_per_second:,.0f} steps/s, {p.episodes} episodes {reward}"
            self._plain.maybe_print(line, force=p.step >= p.total)
            return
        self._bar.show(self.label, p.step, p.total, rate=f"{runs}{p.steps_per_second:,.0f} steps/s", episodes=f"{p.episodes} ep.", reward=reward)

    def __exit__(self, *exc: object) -> None:
        self._bar.stop()


class suite_progress:
    """Suite progress on stderr: run-scenarios done out of the total."""

    def __init__(self) -> None:
        self._bar = _Bar("{task.completed}/{task.total} run-scenarios")
        self._plain = _PlainLines()

    def __enter__(self) -> Callable[[int, int], None]:
        return self.update

    def update(self, done: int, total: int) -> None:
        if not stderr_console.is_terminal:
            self._plain.maybe_print(f"suite: {done}/{total} run-scenarios", force=done >= total)
            return
        self._bar.show("suite", done, total)

    def __exit__(self, *exc: object) -> None:
        self._bar.stop()


class sweep_progress:
    """Sweep progress on stderr: runs done, run-steps/s and the ETA."""

    def __init__(self) -> None:
        self._bar = _Bar("{task.fields[runs]}", "{task.fields[rate]}")
        self._plain = _PlainLines()

    def __enter__(self) -> Callable[[Any], None]:
        return self.update

    def update(self, p: Any) -> None:
        if not stderr_console.is_terminal:
            share = p.run_steps_done / max(p.run_steps_total, 1)
            line = f"sweep: {p.runs_done}/{p.runs_total} runs, {share:.1%} of run-steps, {p.run_steps_per_second:,.0f} run-steps/s"
            self._plain.maybe_print(line, force=p.runs_done >= p.runs_total)
            return
        self._bar.show("sweep", p.run_steps_done, max(p.run_steps_total, 1), runs=f"{p.runs_done}/{p.runs_total} runs", rate=f"{p.run_steps_per_second:,.0f} run-steps/s")

    def __exit__(self, *exc: object) -> None:
        self._bar.stop()
