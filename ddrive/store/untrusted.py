"""Files of a store read as untrusted input: bounded reads, strict JSON, paths that stay inside.

A run folder may come from someone else (docs/artifacts.md#security). Its self-checksum is no
signature, so everything read from it is checked here before anything else sees it:

- ``read_regular`` reads a regular file only (never a symlink, FIFO or device), up to a limit;
- ``parse_json`` refuses NaN, infinities, integers beyond 64 bits, deep nesting and bad UTF-8;
- ``check_inside`` refuses a path that leaves its root or passes through a symlink below it,
  so writes and deletes never follow a link planted in a store.

Each refusal is a ``CorruptArtifactError`` (exit 4) that names the file and the reason.
"""

from __future__ import annotations

import errno
import json
import math
import os
import stat
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from ddrive.errors import CorruptArtifactError

MAX_RECORD_BYTES = 16 << 20
"""A run record, controller record, store index or export manifest: far above any real one."""
MAX_JSON_DEPTH = 32
"""Nesting of objects and lists; ddrive's own records nest at most 5 deep."""
MAX_INT_DIGITS = 19
"""Integers in records fit in 64 bits (a seed is below 2**63)."""
INT64_MAX = 2**63 - 1


def read_regular(path: Path, limit: int, exact: bool = False) -> bytes:
    """The bytes of ``path`` if it is a regular file (not a symlink) of at most ``limit`` bytes
    (with ``exact``, of exactly ``limit``: an artifact's recorded size).

    A missing file raises FileNotFoundError (the caller knows whether that is damage); a symlink,
    FIFO, device or folder, or a file of another size, is CorruptArtifactError. Opening never
    blocks, and the file is read into one buffer of its size, never more than ``limit``.
    """
    flags = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        raise
    except OSError as error:
        if error.errno == errno.ELOOP:
            raise CorruptArtifactError(f"{path} is a symbolic link; ddrive reads only regular files in a store") from None
        if error.errno in (errno.EISDIR, errno.ENXIO):
            raise CorruptArtifactError(f"{path} is not a regular file") from None
        raise CorruptArtifactError(f"{path} cannot be read: {error.strerror or error}") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise CorruptArtifactError(f"{path} is not a regular file; refused")
        if exact and info.st_size != limit:
            raise CorruptArtifactError(f"{path} does not match its checksum in its record: it holds {info.st_size} bytes, not {limit}; the file is corrupt")
        if info.st_size > limit:
            raise CorruptArtifactError(f"{path} holds {info.st_size} bytes, more than the {limit} it may; refused")
        buffer = bytearray(info.st_size + 1)
        view, filled = memoryview(buffer), 0
        while filled < len(buffer):
            got = os.readv(fd, [view[filled:]])
            if not got:
                break
            filled += got
    finally:
        os.close(fd)
    if filled != info.st_size:
        raise CorruptArtifactError(f"{path} changed size while it was read; refused")
    del view
    del buffer[filled:]
    return bytes(buffer)


def parse_json(data: bytes, path: Path | str) -> Any:
    """Strict JSON: UTF-8, finite numbers, integers within 64 bits, nesting within MAX_JSON_DEPTH."""
    try:
        text = data.decode("utf-8")
        value = json.loads(text, parse_constant=_refuse_constant, parse_float=_finite_float, parse_int=_int64)
    except _Refused as refused:
        raise CorruptArtifactError(f"{path} holds {refused}; refused") from None
    except RecursionError:
        raise CorruptArtifactError(f"{path} nests deeper than JSON records may; refused") from None
    except (UnicodeDecodeError, ValueError) as error:
        raise CorruptArtifactError(f"{path} is not valid JSON ({error.__class__.__name__}); it is damaged") from None
    if _depth(value) > MAX_JSON_DEPTH:
        raise CorruptArtifactError(f"{path} nests more than {MAX_JSON_DEPTH} levels deep; refused")
    return value


def read_json(path: Path, limit: int = MAX_RECORD_BYTES) -> Any:
    """``parse_json(read_regular(path, limit))``."""
    return parse_json(read_regular(path, limit), path)


def check_inside(root: Path, path: Path) -> Path:
    """``path`` if it lies below ``root`` with no symlink between them; else CorruptArtifactError.

    ``root`` itself may be a link (a store on another disk); below it, every existing folder on
    the way to ``path`` must be a real folder. The last component may be missing, a file, or a
    link: an atomic rename replaces a link and an unlink removes only the link.
    """
    try:
        relative = Path(os.path.normpath(path)).relative_to(os.path.normpath(root))
    except ValueError:
        raise CorruptArtifactError(f"{path} lies outside {root}; refused") from None
    if ".." in relative.parts:
        raise CorruptArtifactError(f"{path} leaves {root}; refused")
    current = Path(root)
    for part in relative.parts[:-1]:
        current = current / part
        if current.is_symlink():
            raise CorruptArtifactError(f"{current} is a symbolic link; ddrive never writes or deletes through one")
    return path


MAX_DEPTH = 64
"""Folders below a run folder: ddrive makes one level (train/, eval/, checkpoints/)."""


def walk(folder: Path, limit: int) -> Iterator[tuple[Path, os.DirEntry[str]]]:
    """(parent, entry) of every entry below ``folder``, without following links or recursing in
    Python: at most ``limit`` entries and MAX_DEPTH levels, past which it is CorruptArtifactError."""
    pending, seen = [(folder, 0)], 0
    while pending:
        parent, depth = pending.pop()
        try:
            listing = os.scandir(parent)
        except (FileNotFoundError, NotADirectoryError):
            continue  # not there (yet), or gone meanwhile: nothing below it
        with listing as entries:
            for entry in entries:
                seen += 1
                if seen > limit or depth >= MAX_DEPTH:
                    raise CorruptArtifactError(f"{folder} holds more than {limit} entries or {MAX_DEPTH} levels of folders, which ddrive never makes; refused")
                yield parent, entry
                if entry.is_dir(follow_symlinks=False):
                    pending.append((Path(entry.path), depth + 1))


class _Refused(ValueError):
    pass


def _refuse_constant(name: str) -> Any:
    raise _Refused(f"the non-finite number {name}")


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise _Refused(f"the number {text[:40]}, which is not finite in float64")
    return value


def _int64(text: str) -> int:
    if len(text.lstrip("-")) > MAX_INT_DIGITS:
        raise _Refused(f"an integer of {len(text.lstrip('-'))} digits")
    value = int(text)
    if not -INT64_MAX - 1 <= value <= INT64_MAX:
        raise _Refused(f"the integer {text}, beyond 64 bits")
    return value


def _depth(value: Any) -> int:
    """The nesting depth of parsed JSON, without recursion."""
    deepest, stack = 0, [(value, 1)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, dict | list):
            deepest = max(deepest, depth)
            if depth <= MAX_JSON_DEPTH:
                stack.extend((child, depth + 1) for child in (item.values() if isinstance(item, dict) else item))
    return deepest
