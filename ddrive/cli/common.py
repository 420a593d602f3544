"""Parsing and output helpers shared by the CLI commands."""

from __future__ import annotations

import json
import math
import sys
from typing import Any

from rich.console import Console

from ddrive.errors import ConfigError

stderr_console = Console(stderr=True)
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


def print_json(data: Any) -> None:
    """One JSON document on stdout, nothing else."""
    sys.stdout.write(json.dumps(data, allow_nan=False, default=_jsonable) + "\n")


def _jsonable(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    if hasattr(value, "value"):
        return value.value
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
