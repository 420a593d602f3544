"""The exceptions ddrive raises on purpose. The CLI turns each into a one-line message and an exit code."""

from __future__ import annotations

from collections.abc import Iterable


class DDriveError(Exception):
    """Base class: an expected failure with a message meant for the user."""

    exit_code = 1


class ConfigError(DDriveError, ValueError):
    """A bad value for a parameter: names the value and the allowed ones."""

    exit_code = 2


class NotFoundError(DDriveError, LookupError):
    """A run, file or store that does not exist."""

    exit_code = 3


class CorruptArtifactError(DDriveError):
    """An artifact whose checksum or format does not verify; it is never trusted."""

    exit_code = 4


class RunFailedError(DDriveError):
    """Training stopped because the run diverged (NaN or inf)."""

    exit_code = 5


class BusyError(DDriveError):
    """Another process holds the lock on a run."""

    exit_code = 6


class WriteError(DDriveError):
    """A file of the store could not be written (a full disk, a read-only or lost mount).
    The previous version of the file and the last good checkpoint are kept."""

    exit_code = 8


def choice_error(what: str, value: object, allowed: Iterable[object]) -> ConfigError:
    """A ConfigError that names the bad value and lists the allowed ones."""
    allowed_text = ", ".join(repr(a) for a in allowed)
    return ConfigError(f"unknown {what} {value!r}; allowed: {allowed_text}")


def printable(text: str) -> str:
    """``text`` with every control character (C0, DEL, C1: what moves a terminal's cursor or
    forges a line) shown as ``\\xNN``: messages may quote a store's files, which are untrusted."""
    return "".join(ch if ch == "\n" or not (ord(ch) < 32 or 127 <= ord(ch) < 160) else f"\\x{ord(ch):02x}" for ch in text)
