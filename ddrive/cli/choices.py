"""The enumerated option values of the CLI (Typer shows them in --help and validates them)."""

from __future__ import annotations

from enum import Enum


class InputChoice(str, Enum):
    U = "U"
    Omega = "Omega"


class ProfileChoice(str, Enum):
    bounded = "bounded"
    paper = "paper"


class NoiseChoice(str, Enum):
    gaussian = "gaussian"
    ou = "ou"


class SpawnChoice(str, Enum):
    circle = "circle"
    disk = "disk"
