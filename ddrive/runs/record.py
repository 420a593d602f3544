"""The run record (``runs/<run_id>/run.json``) as a typed object: one reader, one writer.

``RunRecord.read`` parses and checks the JSON once, where it is read; everything else uses
attributes. ``RunRecord.write`` writes it atomically with its own checksum (``ddrive.store``).
The JSON layout is the one docs/artifacts.md describes; keys this version does not know are
kept as they were (``extra``), so a record written by a newer ddrive survives a rewrite.
"""

from __future__ import annotations

import logging
import os
import platform
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ddrive.errors import CorruptArtifactError, NotFoundError
from ddrive.store import RECORD_CHECKSUM, RUN_FILE, RUN_FORMAT, Store, now_iso, read_run_json, read_verified, write_run_json

if TYPE_CHECKING:
    from ddrive.ddpg.config import TrainConfig

log = logging.getLogger("ddrive")

RUNNING, DONE, FAILED = "running", "done", "failed"
STATUSES = (RUNNING, DONE, FAILED)


@dataclass
class Checkpoint:
    """The latest resumable state of a run, recorded only once it is on disk."""

    file: str
    """Relative to the run folder, e.g. ``checkpoints/step-000010000.pt``."""
    sha256: str
    step: int

    def to_json(self) -> dict[str, Any]:
        return {"file": self.file, "sha256": self.sha256, "step": self.step}


@dataclass
class Segment:
    """One process's training of the run, from ``from_step`` (0, or the checkpoint it resumed)."""

    from_step: int
    pid: int
    host: str
    started: str

    @classmethod
    def now(cls, from_step: int) -> Segment:
        return cls(from_step, os.getpid(), platform.node(), now_iso())

    def to_json(self) -> dict[str, Any]:
        return {"from_step": self.from_step, "pid": self.pid, "host": self.host, "started": self.started}


@dataclass
class Artifact:
    sha256: str
    bytes: int


@dataclass
class RunRecord:
    """What ``run.json`` holds; see docs/artifacts.md for each key."""

    run_id: str
    config_hash: str
    config: dict[str, Any]
    """The whole ``TrainConfig`` as saved (``TrainConfig.to_dict``); ``train_config`` parses it."""
    versions: dict[str, str]
    status: str = RUNNING
    reason: str | None = None
    created: str = field(default_factory=now_iso)
    updated: str | None = None
    train_seconds: float = 0.0
    eval_seconds: float | None = None
    step: int = 0
    """The step of the latest checkpoint (0 before the first)."""
    checkpoint: Checkpoint | None = None
    history: list[Segment] = field(default_factory=list)
    artifacts: dict[str, Artifact] = field(default_factory=dict)
    summary: dict[str, Any] | None = None
    """After training: ``episodes`` and ``steps``."""
    eval: dict[str, Any] | None = None
    """After validation: the means, the success and escape rates (with intervals), ``tests`` and ``eval_seed``."""
    suites: dict[str, Any] = field(default_factory=dict)
    """After ``ddrive eval --suite``: per suite, its seed, tests per scenario and each scenario's summary."""
    extra: dict[str, Any] = field(default_factory=dict)
    """Keys of the JSON this version does not know, written back unchanged."""

    # --- reading and writing ------------------------------------------------------------

    @classmethod
    def read(cls, folder: Path) -> RunRecord:
        """The run's record; a missing one is NotFoundError, a damaged one CorruptArtifactError."""
        return cls.from_json(read_run_json(folder), folder / RUN_FILE)

    def write(self, folder: Path) -> None:
        """Write the record atomically, with its own checksum, and note the time."""
        data = self.to_json()
        write_run_json(folder, data)
        self.updated = data["updated"]

    @classmethod
    def from_json(cls, data: dict[str, Any], path: Path) -> RunRecord:
        try:
            progress = data.get("progress") or {}
            checkpoint = progress.get("checkpoint")
            timings = data.get("timings") or {}
            record = cls(
                run_id=_text(data["run_id"]),
                config_hash=_text(data["config_hash"]),
                config=dict(data["config"]),
                versions=dict(data.get("versions") or {}),
                status=_text(data["status"]),
                reason=data.get("reason"),
                created=_text(data.get("created", "")),
                updated=data.get("updated"),
                train_seconds=float(timings.get("train_seconds", 0.0)),
                eval_seconds=None if timings.get("eval_seconds") is None else float(timings["eval_seconds"]),
                step=int(progress.get("step") or 0),
                checkpoint=None if not checkpoint else Checkpoint(_text(checkpoint["file"]), _text(checkpoint["sha256"]), int(checkpoint["step"])),
                history=[Segment(int(s["from_step"]), int(s["pid"]), str(s["host"]), str(s["started"])) for s in data.get("history") or []],
                artifacts={_text(k): Artifact(_text(v["sha256"]), int(v["bytes"])) for k, v in (data.get("artifacts") or {}).items()},
                summary=data.get("summary"),
                eval=data.get("eval"),
                suites=dict(data.get("suites") or {}),
                extra={k: v for k, v in data.items() if k not in _KNOWN},
            )
        except (KeyError, TypeError, ValueError, AttributeError) as error:
            raise CorruptArtifactError(f"{path} is not a valid ddrive run record ({error.__class__.__name__}: {error})") from None
        if record.status not in STATUSES:
            raise CorruptArtifactError(f"{path} holds an unknown status {record.status!r}")
        return record

    def to_json(self) -> dict[str, Any]:
        """The JSON object of run.json (its checksum and time stamp are added when it is written)."""
        timings: dict[str, Any] = {"train_seconds": self.train_seconds}
        if self.eval_seconds is not None:
            timings["eval_seconds"] = self.eval_seconds
        data: dict[str, Any] = {
            "format": RUN_FORMAT,
            "run_id": self.run_id,
            "config_hash": self.config_hash,
            "config": self.config,
            "versions": self.versions,
            "status": self.status,
            "reason": self.reason,
            "created": self.created,
            "timings": timings,
            "progress": {"step": self.step, "checkpoint": self.checkpoint.to_json() if self.checkpoint else None},
            "history": [s.to_json() for s in self.history],
            "artifacts": {k: {"sha256": a.sha256, "bytes": a.bytes} for k, a in self.artifacts.items()},
        }
        if self.summary is not None:
            data["summary"] = self.summary
        if self.eval is not None:
            data["eval"] = self.eval
        if self.suites:
            data["suites"] = self.suites
        if self.updated is not None:
            data["updated"] = self.updated
        return data | self.extra

    # --- what the record says -----------------------------------------------------------

    @property
    def train_config(self) -> TrainConfig:
        """The run's config, parsed; an invalid one is CorruptArtifactError."""
        from ddrive.ddpg.config import TrainConfig
        from ddrive.errors import ConfigError

        try:
            return TrainConfig.from_dict(self.config)
        except (KeyError, TypeError, ValueError, ConfigError) as error:
            raise CorruptArtifactError(f"the run record of {self.run_id} holds an invalid config: {error}") from None

    @property
    def recipe(self) -> str:
        return str(self.config.get("recipe", "paper"))

    @property
    def engine(self) -> str:
        return str(self.config.get("engine", "torch"))

    @property
    def done(self) -> bool:
        return self.status == DONE

    @property
    def failed(self) -> bool:
        return self.status == FAILED

    def status_text(self) -> str:
        """``done``, or ``failed (reason)``: for messages."""
        return f"{self.status} ({self.reason})" if self.reason else self.status

    def add_artifact(self, folder: Path, relative: str, sha256: str) -> None:
        """Note an artifact's checksum and size (the record is not written yet)."""
        self.artifacts[relative] = Artifact(sha256, (folder / relative).stat().st_size)

    def verified_bytes(self, folder: Path, relative: str) -> bytes:
        """The artifact's content, read once and checked against its recorded checksum."""
        entry = self.artifacts.get(relative)
        if entry is None:
            raise NotFoundError(f"run {self.run_id} has no {relative}")
        return read_verified(folder / relative, entry.sha256)

    def checked_files(self) -> dict[str, str]:
        """Every file the record vouches for, with its sha256: the artifacts and the checkpoint."""
        files = {relative: a.sha256 for relative, a in self.artifacts.items()}
        if self.checkpoint:
            files[self.checkpoint.file] = self.checkpoint.sha256
        return files


def readable_records(store: Store) -> Iterator[tuple[Path, RunRecord]]:
    """(folder, record) of every run of the store whose record can be read; an unreadable record
    is logged as a warning naming it, and its run is left out."""
    for run_id in store.run_ids():
        folder = store.run_dir(run_id)
        try:
            yield folder, RunRecord.read(folder)
        except CorruptArtifactError as error:
            log.warning("%s; the run is left out", error)


_KNOWN = {
    "format", "run_id", "config_hash", "config", "versions", "status", "reason", "created", "updated", "timings",
    "progress", "history", "artifacts", "summary", "eval", "suites", RECORD_CHECKSUM,
}


def _text(value: Any) -> str:
    if not isinstance(value, str):
        raise TypeError(f"expected text, got {value!r}")
    return value
