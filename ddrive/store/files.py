"""The artifact store: one directory per run, atomic writes, checksums and locks.

Layout (see docs/artifacts.md)::

    <store>/runs/<run_id>/run.json                 config, versions, status, timings, checksums
    <store>/runs/<run_id>/actor.safetensors        the trained actor (no pickle)
    <store>/runs/<run_id>/checkpoints/step-N.pt    the latest resumable state (tensors only)
    <store>/runs/<run_id>/train/episodes.parquet   one row per training episode
    <store>/runs/<run_id>/train/episodes.mcap      steps of every k-th training episode
    <store>/runs/<run_id>/eval/tests.parquet       one row per validation test
    <store>/runs/<run_id>/eval/tests.mcap          every step of every validation test

Every file is written to a temporary name in its own folder, flushed, and renamed into
place, so a reader sees the old file or the new one, never half of one. ``run.json``
records the sha256 of every artifact; a file whose checksum differs is reported, not trusted.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import logging
import math
import os
import re
import stat
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any

from ddrive import faults
from ddrive.errors import (
    BusyError,
    ConfigError,
    CorruptArtifactError,
    NotFoundError,
    WriteError,
)
from ddrive.store.untrusted import MAX_RECORD_BYTES, check_inside, read_json, read_regular, walk

RUN_FILE = "run.json"
LAYOUT_FILE = "foxglove-layout.json"
log = logging.getLogger(__name__)
LOCK_FILE = ".lock"
RUN_FORMAT = 1
TEMP_MARK = ".tmp-"
RUN_ID_MAX = 200
_RUN_ID = re.compile(rf"[A-Za-z0-9][A-Za-z0-9._+-]{{0,{RUN_ID_MAX - 1}}}")
MAX_ARTIFACT_BYTES = 8 << 30
"""A file the record vouches for without noting its size (a checkpoint) is read up to this size."""
UMASK = os.umask(0)
os.umask(UMASK)


def now_iso() -> str:
    return dt.datetime.now(dt.UTC).isoformat(timespec="seconds")


def sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def atomic_write_bytes(path: Path, data: bytes, root: Path | None = None) -> str:
    """Write ``data`` to ``path`` atomically (temp file, fsync, rename); return its sha256.

    A failed write (a full disk, a lost mount) leaves the previous file in place and no
    temporary file behind, and raises WriteError naming the file. With ``root`` (a run folder,
    the store), ``path`` must lie below it with no symlink on the way (``check_inside``).
    """
    kind = faults.artifact_kind(path)
    if root is not None:
        check_inside(root, path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, temp = tempfile.mkstemp(prefix=f".{path.name}{TEMP_MARK}", dir=path.parent)
    except OSError as error:
        raise WriteError(f"cannot write {path}: {error.strerror or error}") from None
    try:
        os.fchmod(fd, 0o666 & ~UMASK)
        with os.fdopen(fd, "wb") as f:
            view, half = memoryview(data), len(data) // 2
            f.write(view[:half])
            f.flush()
            faults.point(f"{kind}:partial")
            f.write(view[half:])
            f.flush()
            os.fsync(f.fileno())
        faults.point(f"{kind}:synced")
        os.replace(temp, path)
    except OSError as error:
        Path(temp).unlink(missing_ok=True)
        raise WriteError(f"cannot write {path}: {error.strerror or error}; the previous version and the last checkpoint are kept") from None
    except BaseException:
        Path(temp).unlink(missing_ok=True)
        raise
    faults.point(f"{kind}:renamed")
    fsync_dir(path.parent)
    return hashlib.sha256(data).hexdigest()


def plain_numbers(value: Any) -> Any:
    """``value`` with every NaN or infinity as None (an interval over one seed has no ends), so
    that it is strict JSON."""
    if isinstance(value, dict):
        return {k: plain_numbers(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain_numbers(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def atomic_write_json(path: Path, data: Any, root: Path | None = None) -> str:
    return atomic_write_bytes(path, (json.dumps(data, indent=2, sort_keys=False, allow_nan=False) + "\n").encode(), root)


def fsync_dir(folder: Path) -> None:
    """Flush a folder's entries (a rename into it) to disk, where the platform allows it."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def remove_temp_files(folder: Path, pattern: str = "*") -> list[tuple[Path, int]]:
    """Delete leftovers of interrupted atomic writes below ``folder`` (of files matching
    ``pattern``); return each one with its size. Call it only while holding the lock that
    guards those files' writers."""
    import fnmatch

    removed: list[tuple[Path, int]] = []
    if folder.is_symlink() or not folder.is_dir():
        return removed  # never walk into a link: its target is not the store's
    try:
        for parent, entry in walk(folder, MAX_WALK):
            if fnmatch.fnmatch(entry.name, f".{pattern}{TEMP_MARK}*") and entry.is_file(follow_symlinks=False):
                temp = parent / entry.name
                removed.append((temp, entry.stat(follow_symlinks=False).st_size))
                temp.unlink(missing_ok=True)
    except CorruptArtifactError as error:
        log.warning("%s; its temporary files are left alone", error)
    return removed


def check_run_id(run_id: str) -> str:
    """A run id is a single safe path component: it can never leave the store, and it is safe
    to print and to write into generated code (letters, digits, ``._+-``, at most RUN_ID_MAX)."""
    if not isinstance(run_id, str) or not _RUN_ID.fullmatch(run_id) or ".." in run_id:
        shown = run_id[:80] + "…" if isinstance(run_id, str) and len(run_id) > 80 else run_id
        raise ConfigError(f"invalid run id {shown!r}: use letters, digits, '.', '_', '+' and '-' only, at most {RUN_ID_MAX} of them, starting with a letter or digit")
    return run_id


class Store:
    """A folder of runs, sweeps, exports and controller validations (docs/artifacts.md)."""

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)
        if self.root.exists() and not self.root.is_dir():
            raise ConfigError(f"store {self.root} exists and is not a folder")

    @property
    def runs_dir(self) -> Path:
        return self.root / "runs"

    def run_dir(self, run_id: str) -> Path:
        """``<store>/runs/<run_id>``; a run folder (or runs/) that is a symlink is CorruptArtifactError."""
        folder = self.runs_dir / check_run_id(run_id)
        check_inside(self.root, folder / RUN_FILE)
        return folder

    def folder(self, name: str) -> Path:
        """``<store>/<name>`` for ddrive's own folders (report, exports, sweeps, index); one that
        is a symlink is CorruptArtifactError, so nothing is written through it."""
        return check_inside(self.root, self.root / name / "x").parent

    def run_folders(self) -> tuple[list[Path], list[Path]]:
        """The real folders under ``runs/`` (whatever their state), and the entries that are
        symlinks or whose names are not run ids, which nothing may read or write through."""
        if not self.runs_dir.is_dir():
            return [], []
        check_inside(self.root, self.runs_dir / "x")
        folders, strays = [], []
        for entry in sorted(self.runs_dir.iterdir()):
            if entry.is_symlink() or not _RUN_ID.fullmatch(entry.name) or ".." in entry.name:
                strays.append(entry)
            elif entry.is_dir():
                folders.append(entry)
        return folders, strays

    def ensure_writable(self) -> None:
        try:
            self.runs_dir.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise ConfigError(f"cannot create the store at {self.root}: {error.strerror}") from None
        if not os.access(self.runs_dir, os.W_OK):
            raise ConfigError(f"the store at {self.root} is not writable")
        self._write_layout()

    def _write_layout(self) -> None:
        """Put ddrive's Foxglove layout beside the runs (``<store>/foxglove-layout.json``), for
        Foxglove's Layouts → Import from file (docs/artifacts.md); only when it is missing or old."""
        from importlib import resources

        layout = resources.files("ddrive.data").joinpath("foxglove", "layout.json").read_bytes()
        target = self.root / LAYOUT_FILE
        try:
            if read_regular(target, len(layout)) == layout:
                return
        except (OSError, CorruptArtifactError):
            pass  # missing, different, or not a plain file: written afresh
        with file_lock(self.root / f".{LAYOUT_FILE}.lock", True, "the store's Foxglove layout"):
            for leftover in self.root.glob(f".{LAYOUT_FILE}{TEMP_MARK}*"):  # of a write that was killed
                leftover.unlink(missing_ok=True)
            atomic_write_bytes(target, layout, self.root)

    def run_ids(self) -> list[str]:
        """The runs with a record file (not yet read); symlinked folders are left out."""
        return [folder.name for folder in self.run_folders()[0] if (folder / RUN_FILE).is_file()]

    def resolve(self, ref: str) -> Path:
        """A run directory from a run id, a path to a run directory, or ``latest``."""
        if ref == "latest":
            return self._latest()
        candidate = Path(ref)
        if (candidate / RUN_FILE).is_file():
            return candidate
        if "/" in ref or os.sep in ref:
            raise NotFoundError(f"no run at {ref}: the folder has no {RUN_FILE}")
        folder = self.run_dir(ref)
        if not (folder / RUN_FILE).is_file():
            if folder.is_dir() and any(p.name != LOCK_FILE for p in folder.iterdir()):
                raise CorruptArtifactError(f"{folder / RUN_FILE} is missing: the record of run {ref} is lost (ddrive sweep or train rebuilds it)")
            raise NotFoundError(f"no run {ref!r} in store {self.root}")
        return folder

    def _latest(self) -> Path:
        best: tuple[str, Path] | None = None
        for run_id in self.run_ids():
            folder = self.run_dir(run_id)
            try:
                record = read_run_json(folder)
            except (CorruptArtifactError, NotFoundError):
                continue
            key = record.get("updated", "")
            if not isinstance(key, str):
                continue  # not a record ddrive wrote; RunRecord.read says why
            if best is None or key > best[0]:
                best = (key, folder)
        if best is None:
            raise NotFoundError(f"no runs in store {self.root}")
        return best[1]


def read_run_json(folder: Path) -> dict[str, Any]:
    """The raw JSON of a run record, parsed strictly (``ddrive.store.untrusted``); ``RunRecord.read``
    checks every field."""
    path = folder / RUN_FILE
    try:
        data = read_json(path, MAX_RECORD_BYTES)
    except FileNotFoundError:
        raise NotFoundError(f"{path} does not exist") from None
    except CorruptArtifactError as error:
        raise CorruptArtifactError(f"{error}; the run record is corrupt") from None
    if not isinstance(data, dict) or data.get("format") != RUN_FORMAT or "run_id" not in data:
        raise CorruptArtifactError(f"{path} is not a ddrive run record")
    if RECORD_CHECKSUM in data and data[RECORD_CHECKSUM] != record_digest(data):
        raise CorruptArtifactError(f"{path} does not match its own checksum; the run record is corrupt")
    return data


def write_run_json(folder: Path, record: dict[str, Any]) -> None:
    """Write the run record atomically, with a checksum of its own content (``record_sha256``)."""
    record["updated"] = now_iso()
    record[RECORD_CHECKSUM] = record_digest(record)
    atomic_write_json(folder / RUN_FILE, record, folder)


RECORD_CHECKSUM = "record_sha256"
"""The run record's checksum of itself: damage that still parses as JSON (a flipped bit in a
key or a number) is detected too. Records written before it existed are read without it."""
BEST_ACTOR_FILE = "train/actor-best.safetensors"
"""The best actor of the evaluation during training (``TrainConfig.eval_every``), in a run folder."""


def record_digest(record: dict[str, Any]) -> str:
    """sha256 of the record's canonical JSON, its own checksum left out."""
    body = {k: v for k, v in record.items() if k != RECORD_CHECKSUM}
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()).hexdigest()


def read_verified(path: Path, sha256: str, limit: int = MAX_ARTIFACT_BYTES) -> bytes:
    """The file's bytes if they match ``sha256``; a missing or different file, or one that is no
    regular file or is larger than ``limit``, is CorruptArtifactError."""
    try:
        data = read_regular(path, limit, exact=limit != MAX_ARTIFACT_BYTES)
    except FileNotFoundError:
        raise CorruptArtifactError(f"{path} is missing") from None
    if hashlib.sha256(data).hexdigest() != sha256:
        raise CorruptArtifactError(f"{path} does not match its checksum in {RUN_FILE}: the file is corrupt")
    return data


MAX_WALK = 10_000
"""Entries a run folder is searched through for planted links (a real one holds about ten)."""


def planted_links(folder: Path) -> list[Path]:
    """Entries below a run folder that are symlinks or neither files nor folders (a FIFO, a
    device): ddrive never makes them, so they were planted. The folder itself is not followed
    if it is a link; the search stops after MAX_WALK entries."""
    if folder.is_symlink():
        return [folder]
    found = []
    try:
        for parent, entry in walk(folder, MAX_WALK):
            mode = entry.stat(follow_symlinks=False).st_mode
            if stat.S_ISLNK(mode) or not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
                found.append(parent / entry.name)
    except CorruptArtifactError:
        found.append(folder)  # more entries or deeper folders than ddrive ever makes
    return found


def quarantine(folder: Path) -> Path:
    """Move everything in a run folder but its lock to ``<store>/quarantine/<run>-<time>/``; return that folder.

    Used when a run record cannot be read: nothing in the folder can be verified any more,
    but nothing is deleted either.
    """
    stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%S%f")
    root = folder.parent.parent
    target = check_inside(root, root / "quarantine" / f"{folder.name}-{stamp}" / RUN_FILE).parent
    target.mkdir(parents=True)
    if folder.is_symlink():  # a planted link: move the link itself, never what it points to
        os.replace(folder, target / "link")
        return target
    for entry in folder.iterdir():
        if entry.name != LOCK_FILE:
            os.replace(entry, target / entry.name)
    return target


@contextmanager
def run_lock(folder: Path, wait: bool = False) -> Iterator[None]:
    """Hold the run's lock; if another process holds it, raise BusyError (or, with ``wait``, wait for it)."""
    with file_lock(folder / LOCK_FILE, wait, f"run {folder.name}"):
        yield


@contextmanager
def lock_runs(folders: Sequence[Path], skip_busy: bool = False) -> Iterator[list[bool]]:
    """Hold the lock of every run of ``folders`` until the block ends, and yield, folder by
    folder, whether it is held. A run another process holds raises BusyError (no lock is kept),
    or with ``skip_busy`` is left to that process: False in its place."""
    with ExitStack() as locks:
        held = []
        for folder in folders:
            try:
                locks.enter_context(run_lock(folder))
            except BusyError:
                if not skip_busy:
                    raise
                held.append(False)
            else:
                held.append(True)
        yield held


@contextmanager
def file_lock(path: Path, wait: bool, what: str) -> Iterator[None]:
    """Hold the lock file ``path``; if another process holds it, raise BusyError (or wait)."""
    from filelock import FileLock, Timeout

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise WriteError(f"cannot lock {what}: {error.strerror or error}: {path.parent}") from None
    if path.is_symlink():  # planted: the lock would truncate what it points to, so only the link goes
        log.warning("%s is a symbolic link, which ddrive never makes; removed the link", path)
        path.unlink(missing_ok=True)
    elif path.exists() and not path.is_file():
        raise CorruptArtifactError(f"{path} is not a regular file; {what} cannot be locked")
    lock = FileLock(path)
    try:
        lock.acquire(timeout=-1 if wait else 0)
    except Timeout:
        raise BusyError(f"{what} is being written by another process") from None
    except OSError as error:  # a read-only or full file system: a failed write, as every other
        raise WriteError(f"cannot lock {what}: {error.strerror or error}: {path}") from None
    try:
        yield
    finally:
        lock.release()
