"""The run record (``runs/<run_id>/run.json``) as a typed object: one reader, one writer.

``RunRecord.read`` parses and checks the JSON once, where it is read; everything else uses
attributes. ``RunRecord.write`` writes it atomically with its own checksum (``ddrive.store.files``).
The JSON layout is the one docs/artifacts.md describes; keys this version does not know are
kept as they were (``extra``), so a record written by a newer ddrive survives a rewrite.
"""

from __future__ import annotations

import logging
import os
import platform
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ddrive.errors import CorruptArtifactError, NotFoundError
from ddrive.store.files import BEST_ACTOR_FILE, RECORD_CHECKSUM, RUN_FILE, RUN_FORMAT, Store, now_iso, read_run_json, read_verified, write_run_json
from ddrive.store.untrusted import INT64_MAX, check_inside, read_json

if TYPE_CHECKING:
    from ddrive.learn.config import TrainConfig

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
    best: dict[str, Any] | None = None
    """With the evaluation during training: the best actor's ``file``, ``step`` and scores, the
    evaluation set (``tests``, ``seed``), and the validation (``eval``) and ``suites`` of ``RUN:best``."""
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
        """The record of a run.json that ``read_run_json`` parsed: every field is checked for its
        type and range, and the run id against its pattern, its folder's name and its config
        (docs/artifacts.md#security). Anything else is CorruptArtifactError naming the field."""
        try:
            record = cls._parse(data)
            record._check(path)
        except (KeyError, TypeError, ValueError, AttributeError) as error:
            raise CorruptArtifactError(f"{path} is not a valid ddrive run record ({error.__class__.__name__}: {error})") from None
        return record

    @classmethod
    def _parse(cls, data: dict[str, Any]) -> RunRecord:
        progress = _mapping(data.get("progress") or {}, "progress")
        checkpoint = progress.get("checkpoint")
        timings = _mapping(data.get("timings") or {}, "timings")
        history = data.get("history") or []
        if not isinstance(history, list) or len(history) > MAX_HISTORY:
            raise ValueError(f"history must be a list of at most {MAX_HISTORY} segments")
        artifacts = _mapping(data.get("artifacts") or {}, "artifacts")
        return cls(
            run_id=_text(data["run_id"], "run_id"),
            config_hash=_sha256(data["config_hash"], "config_hash"),
            config=_mapping(data["config"], "config"),
            versions={_text(k, "a version's name", 40): _text(v, f"version {k}", 100) for k, v in _mapping(data.get("versions") or {}, "versions").items()},
            status=_text(data["status"], "status"),
            reason=_optional_text(data.get("reason"), "reason", MAX_REASON),
            created=_stamp(data.get("created", ""), "created"),
            updated=None if data.get("updated") is None else _stamp(data["updated"], "updated"),
            train_seconds=_seconds(timings.get("train_seconds", 0.0), "train_seconds"),
            eval_seconds=None if timings.get("eval_seconds") is None else _seconds(timings["eval_seconds"], "eval_seconds"),
            step=_count(progress.get("step") or 0, "progress.step"),
            checkpoint=None if not checkpoint else _checkpoint(_mapping(checkpoint, "checkpoint")),
            history=[_segment(_mapping(s, "a history segment")) for s in history],
            artifacts={_artifact_name(k): _artifact(_mapping(v, f"artifact {k}"), k) for k, v in artifacts.items()},
            summary=None if data.get("summary") is None else _plain(_mapping(data["summary"], "summary"), "summary"),
            eval=None if data.get("eval") is None else _evaluation(_mapping(data["eval"], "eval")),
            suites=_suites(_mapping(data.get("suites") or {}, "suites")),
            best=None if data.get("best") is None else _best(_mapping(data["best"], "best")),
            extra={k: _plain(v, k) for k, v in data.items() if k not in _KNOWN},
        )

    def _check(self, path: Path) -> None:
        """The run id, the status and the config agree with each other and with the folder."""
        from ddrive.errors import ConfigError
        from ddrive.store.files import check_run_id

        if self.status not in STATUSES:
            raise ValueError(f"unknown status {self.status!r}")
        try:
            check_run_id(self.run_id)
        except ConfigError as error:
            raise ValueError(str(error)) from None
        if path.parent.name != self.run_id:
            raise ValueError(f"its run id {self.run_id!r} is not the name of its folder {path.parent.name!r}")
        _plain(self.config, "config")
        config = self.train_config
        if config.config_hash() != self.config_hash or config.run_id != self.run_id:
            raise ValueError(f"its config is not the config of run {self.run_id} (its hash gives {config.run_id})")
        self.config = config.to_dict()  # every field, typed as the run trained it: readers need no defaults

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
        if self.best is not None:
            data["best"] = self.best
        if self.updated is not None:
            data["updated"] = self.updated
        return data | self.extra

    # --- what the record says -----------------------------------------------------------

    @property
    def train_config(self) -> TrainConfig:
        """The run's config, parsed; an invalid one is CorruptArtifactError."""
        from ddrive.errors import ConfigError
        from ddrive.learn.config import TrainConfig

        try:
            return TrainConfig.from_dict(self.config)
        except (KeyError, TypeError, ValueError, AttributeError, OverflowError, ConfigError) as error:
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
        return read_verified(check_inside(folder, folder / relative), entry.sha256, entry.bytes)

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
    "progress", "history", "artifacts", "summary", "eval", "suites", "best", RECORD_CHECKSUM,
}


MAX_HISTORY = 100_000
MAX_REASON = 4_000
MAX_TEXT = 10_000
_SHA256 = re.compile(r"[0-9a-f]{64}")
_STAMP = re.compile(r"[0-9]{4}-[0-9]{2}-[0-9]{2}T[0-9:.]{8,15}(Z|[+-][0-9]{2}:[0-9]{2})?")
_ARTIFACT = re.compile(r"actor\.safetensors|(train|eval)/[A-Za-z0-9][A-Za-z0-9._+-]{0,99}")
_CHECKPOINT = re.compile(r"checkpoints/step-[0-9]{9,19}\.pt")
_CONTROL = re.compile(r"[\x00-\x1f\x7f-\x9f]")
"""Characters that could move a terminal's cursor or forge a line when a field is printed."""


def _text(value: Any, what: str = "a field", limit: int = 200) -> str:
    if not isinstance(value, str):
        raise TypeError(f"{what}: expected text, got {type(value).__name__}")
    if len(value) > limit:
        raise ValueError(f"{what} is longer than {limit} characters")
    if _CONTROL.search(value):
        raise ValueError(f"{what} holds control characters")
    return value


def _optional_text(value: Any, what: str, limit: int) -> str | None:
    return None if value is None else _text(value, what, limit)


def _mapping(value: Any, what: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise TypeError(f"{what}: expected an object, got {type(value).__name__}")
    return value


def _count(value: Any, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= INT64_MAX:
        raise ValueError(f"{what} must be a whole number from 0 to 2**63 - 1, got {value!r}")
    return value


def _seconds(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0 <= value < 1e12:
        raise ValueError(f"{what} must be a number of seconds >= 0, got {value!r}")
    return float(value)


def _sha256(value: Any, what: str) -> str:
    if not isinstance(value, str) or not _SHA256.fullmatch(value):
        raise ValueError(f"{what} must be 64 lowercase hex digits")
    return value


def _stamp(value: Any, what: str) -> str:
    if value == "":
        return value
    if not isinstance(value, str) or not _STAMP.fullmatch(value):
        raise ValueError(f"{what} must be an ISO 8601 time, got {str(value)[:40]!r}")
    return value


def _checkpoint(data: dict[str, Any]) -> Checkpoint:
    file = _text(data["file"], "checkpoint.file")
    if not _CHECKPOINT.fullmatch(file):
        raise ValueError(f"checkpoint.file {file!r} is not checkpoints/step-N.pt")
    return Checkpoint(file, _sha256(data["sha256"], "checkpoint.sha256"), _count(data["step"], "checkpoint.step"))


def _segment(data: dict[str, Any]) -> Segment:
    return Segment(_count(data["from_step"], "history.from_step"), _count(data["pid"], "history.pid"), _text(data["host"], "history.host", 255), _stamp(data["started"], "history.started"))


def _artifact_name(name: Any) -> str:
    name = _text(name, "an artifact's name")
    if not _ARTIFACT.fullmatch(name) or ".." in name:
        raise ValueError(f"artifact name {name!r} is not one of ddrive's files (actor.safetensors, train/…, eval/…)")
    return name


def _artifact(data: dict[str, Any], name: str) -> Artifact:
    size = _count(data["bytes"], f"the size of artifact {name}")
    limit = MAX_ACTOR_BYTES if name.endswith(".safetensors") else MAX_ARTIFACT_BYTES
    if size > limit:
        raise ValueError(f"artifact {name} claims {size} bytes, more than the {limit} a ddrive artifact may hold")
    return Artifact(_sha256(data["sha256"], f"artifact {name}"), size)


MAX_ARTIFACT_BYTES = 2 << 30
"""A table or log of one run: the largest validation log (1,309 tests) is about 1 GiB."""
MAX_ACTOR_BYTES = 1 << 30
"""An actor's weights: 8 hidden layers of 4,096 are 0.5 GB."""


MAX_TESTS = 100_000
"""Tests of one validation (``ddrive eval --tests`` allows far fewer)."""


def _evaluation(data: dict[str, Any]) -> dict[str, Any]:
    """A validation summary: ``tests`` (1 to MAX_TESTS), rates in [0, 1], means and intervals
    as numbers, their intervals as pairs; other keys plain values."""
    tests = data.get("tests")
    if isinstance(tests, bool) or not isinstance(tests, int) or not 1 <= tests <= MAX_TESTS:
        raise ValueError(f"eval.tests must be a whole number from 1 to {MAX_TESTS}, got {str(tests)[:40]}")
    for key, value in data.items():
        if value is None:
            continue
        if key.endswith("_ci95"):
            if not isinstance(value, list) or len(value) != 2 or not all(_number(v) for v in value):
                raise ValueError(f"eval.{key[:40]} must be a pair of numbers")
        elif key.endswith("_rate") and not (_number(value) and 0 <= value <= 1):
            raise ValueError(f"eval.{key[:40]} must be a number in [0, 1], got {str(value)[:40]}")
        elif key.startswith("mean_") and not _number(value):
            raise ValueError(f"eval.{key[:40]} must be a number, got {str(value)[:40]}")
    return _plain(data, "eval")


def _number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _suites(data: dict[str, Any]) -> dict[str, Any]:
    """Per suite: ``tests_per_scenario`` and a list of scenario summaries (objects)."""
    for name, suite in data.items():
        suite = _mapping(suite, f"suites.{str(name)[:40]}")
        tests = suite.get("tests_per_scenario")
        if isinstance(tests, bool) or not isinstance(tests, int) or not 1 <= tests <= MAX_TESTS:
            raise ValueError(f"suites.{name}.tests_per_scenario must be a whole number from 1 to {MAX_TESTS}")
        scenarios = suite.get("scenarios")
        if not isinstance(scenarios, list) or not all(isinstance(s, dict) for s in scenarios):
            raise ValueError(f"suites.{name}.scenarios must be a list of objects")
    return _plain(data, "suites")


def _best(data: dict[str, Any]) -> dict[str, Any]:
    """The best actor's entry: its file (ddrive's name for it), step, counts and scores as
    numbers, and its validation and suites checked as the last actor's are."""
    if data.get("file") != BEST_ACTOR_FILE:
        raise ValueError(f"best.file must be {BEST_ACTOR_FILE}")
    for key in ("step", "evaluations", "tests", "seed"):
        _count(data.get(key), f"best.{key}")
    for key in ("success_rate", "escape_rate"):
        if not (_number(data.get(key)) and 0 <= data[key] <= 1):
            raise ValueError(f"best.{key} must be a number in [0, 1]")
    for key, value in data.items():
        if key.startswith("mean_") and value is not None and not _number(value):
            raise ValueError(f"best.{key[:40]} must be a number or null")
    if data.get("eval") is not None:
        _evaluation(_mapping(data["eval"], "best.eval"))
    _suites(_mapping(data.get("suites") or {}, "best.suites"))
    return _plain(data, "best")


def checked_plain_record(data: Any, path: Path) -> dict[str, Any]:
    """A record of plain values beside a run's (``controller.json``): an object whose texts are
    short and plain and whose ``artifacts`` are named as ddrive names them, each with its sha256
    and size. Anything else is CorruptArtifactError."""
    try:
        record = _plain(_mapping(data, "the record"), path.name)
        _suites(_mapping(record.get("suites") or {}, "suites"))
        if record.get("eval") is not None:
            _evaluation(_mapping(record["eval"], "eval"))
        for name, entry in _mapping(record.get("artifacts") or {}, "artifacts").items():
            if not isinstance(name, str) or not _CONTROLLER_ARTIFACT.fullmatch(name):
                raise ValueError(f"artifact name {name!r} is not one of ddrive's files")
            _artifact(_mapping(entry, f"artifact {name}"), name)
    except (KeyError, TypeError, ValueError) as error:
        raise CorruptArtifactError(f"{path} is not a valid ddrive record ({error})") from None
    return record


_CONTROLLER_ARTIFACT = re.compile(r"(eval/)?[A-Za-z0-9][A-Za-z0-9_+-]{0,99}\.parquet")


def _plain(value: Any, what: str) -> Any:
    """JSON made of plain values whose texts are short and free of control characters."""
    stack = [value]
    while stack:
        item = stack.pop()
        if isinstance(item, dict):
            for key, child in item.items():
                _text(key, f"a key in {what}")
                stack.append(child)
        elif isinstance(item, list):
            stack.extend(item)
        elif isinstance(item, str):
            _text(item, f"a text in {what}", MAX_TEXT)
    return value


def controller_record(folder: Path) -> dict[str, Any]:
    """The checked ``controller.json`` of a controller folder; NotFoundError or CorruptArtifactError."""
    path = folder / "controller.json"
    try:
        data = read_json(path)
    except FileNotFoundError:
        raise NotFoundError(f"{path} does not exist") from None
    return checked_plain_record(data, path)
