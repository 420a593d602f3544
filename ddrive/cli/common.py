"""Parsing and output helpers shared by the CLI commands."""

from __future__ import annotations

import json
import logging
import math
import re
import sys
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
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


INT64_MAX = 2**63 - 1
"""The bound of the options that count steps or episodes without a tighter one: int64, as they are compared
with the step and episode counters."""


def parse_ints(text: str, what: str) -> tuple[int, ...]:
    """``"64,64"`` → ``(64, 64)``: one to ``HIDDEN_LAYERS_MAX`` (8) whole numbers from 1 to
    ``HIDDEN_WIDTH_MAX`` (4096), or a ConfigError."""
    from ddrive.learn.config import HIDDEN_LAYERS_MAX, HIDDEN_WIDTH_MAX

    if len(text) > 16 * HIDDEN_LAYERS_MAX:  # never parse a huge list only to refuse it
        raise ConfigError(f"{what} takes at most {HIDDEN_LAYERS_MAX} layer sizes, got {len(text.split(','))} of them")
    try:
        values = tuple(int(p.strip()) for p in text.split(","))
    except ValueError:
        raise ConfigError(f"{what} must be comma-separated whole numbers, got {text!r}") from None
    if not all(1 <= v <= HIDDEN_WIDTH_MAX for v in values):
        raise ConfigError(f"{what} sizes must be between 1 and {HIDDEN_WIDTH_MAX}, got {text!r}")
    if len(values) > HIDDEN_LAYERS_MAX:
        raise ConfigError(f"{what} takes at most {HIDDEN_LAYERS_MAX} layer sizes, got {len(values)}")
    return values


def check_int(option: str, value: int, low: int, high: int, why: str = "") -> int:
    """An integer option's value if it is in [low, high], else a ConfigError that names the option and its bounds."""
    if not low <= value <= high:
        raise ConfigError(f"{option} must be from {low} to {high}{why}, got {value}")
    return value


@contextmanager
def options_named(options: Mapping[str, str]) -> Iterator[None]:
    """ConfigErrors raised inside name the command-line options the user set, not the library's fields:
    ``options`` maps fields to options (``{"batch_size": "--batch-size"}``). A field with an
    underscore is renamed wherever it appears; a one-word field only as the message's subject."""
    try:
        yield
    except ConfigError as error:
        raise ConfigError(_renamed(str(error), options)) from None


def _renamed(message: str, options: Mapping[str, str]) -> str:
    def swap(match: re.Match[str]) -> str:
        word = match.group(0)
        return options[word] if word in options and ("_" in word or match.start() == 0) else word

    return re.sub(r"(?<![\w-])[a-z][a-z0-9_]*(?![\w-])", swap, message)


def print_json(data: Any) -> None:
    """One JSON document on stdout, nothing else. A number that is not finite (NaN, ±inf) has no
    JSON form: it is written as null, and a warning on stderr says where."""
    try:
        text = json.dumps(data, allow_nan=False, default=_jsonable)
    except ValueError:
        where: list[str] = []
        text = json.dumps(_finite(data, "", where), allow_nan=False, default=_jsonable)
        shown = ", ".join(where[:5]) + (f" and {len(where) - 5} more" if len(where) > 5 else "")
        logging.getLogger("ddrive").warning("%d value(s) are not finite numbers, written as null: %s", len(where), shown)
    sys.stdout.write(text + "\n")


def _finite(value: Any, path: str, where: list[str]) -> Any:
    """``value`` with every non-finite float replaced by None; ``where`` gets their JSON paths."""
    if hasattr(value, "tolist") and not isinstance(value, (str, bytes)):
        value = value.tolist()
    if isinstance(value, float):
        if math.isfinite(value):
            return value
        where.append(f"{path or '.'} = {value}")
        return None
    if isinstance(value, dict):
        return {k: _finite(v, f"{path}.{k}", where) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v, f"{path}[{i}]", where) for i, v in enumerate(value)]
    return value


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
