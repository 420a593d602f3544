"""Looking after a store: list its runs, show one, verify every checksum, collect garbage."""

from __future__ import annotations

import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ddrive.errors import BusyError, CorruptArtifactError, NotFoundError
from ddrive.runs.record import DONE, FAILED, RunRecord
from ddrive.store import RUN_FILE, Store, remove_temp_files, run_lock, sha256_file


def list_runs(store: Store) -> list[dict[str, Any]]:
    """One summary per run folder; a run whose record cannot be read is listed as ``corrupt``."""
    rows: list[dict[str, Any]] = []
    for folder in sorted(store.runs_dir.iterdir()) if store.runs_dir.is_dir() else []:
        if not folder.is_dir():
            continue
        try:
            record = RunRecord.read(folder)
        except (CorruptArtifactError, NotFoundError) as error:
            rows.append({"run_id": folder.name, "status": "corrupt", "reason": str(error)})
            continue
        evaluation = record.eval or {}
        rows.append(
            {
                "run_id": record.run_id,
                "status": record.status,
                "reason": record.reason,
                "step": record.step,
                "steps": record.config.get("steps"),
                "success_rate": evaluation.get("success_rate"),
                "mean_J_xy": evaluation.get("mean_J_xy"),
                "updated": record.updated,
            }
        )
    return rows


def show_run(store: Store, ref: str) -> dict[str, Any]:
    """The run's record, with the verification of each of its artifacts."""
    folder = store.resolve(ref)
    record = RunRecord.read(folder)
    return record.to_json() | {"path": str(folder), "problems": run_problems(folder, record)}


@dataclass
class VerifyReport:
    runs: int = 0
    files: int = 0
    problems: list[dict[str, str]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"runs": self.runs, "files_checked": self.files, "problems": self.problems, "ok": not self.problems}


def verify_store(store: Store) -> VerifyReport:
    """Check every run record and every recorded checksum of the store."""
    report = VerifyReport()
    for folder in sorted(store.runs_dir.iterdir()) if store.runs_dir.is_dir() else []:
        if not folder.is_dir():
            continue
        report.runs += 1
        try:
            record = RunRecord.read(folder)
        except (CorruptArtifactError, NotFoundError) as error:
            report.problems.append({"run_id": folder.name, "file": str(folder / RUN_FILE), "problem": str(error)})
            continue
        report.files += len(record.artifacts) + 1
        report.problems += run_problems(folder, record)
    from ddrive.store_index import index_problems

    report.problems += index_problems(store)
    return report


def run_problems(folder: Path, record: RunRecord) -> list[dict[str, str]]:
    """Every file the record vouches for (gc forgets a finished run's checkpoint when it deletes
    it) that is missing or does not match its checksum."""
    problems = []
    for relative, sha256 in sorted(record.checked_files().items()):
        path = folder / relative
        if not path.is_file():
            problems.append({"run_id": record.run_id, "file": str(path), "problem": "missing"})
        elif sha256_file(path) != sha256:
            problems.append({"run_id": record.run_id, "file": str(path), "problem": "checksum mismatch"})
    return problems


@dataclass
class GcReport:
    removed: list[str] = field(default_factory=list)
    bytes_freed: int = 0
    busy: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"removed": self.removed, "bytes_freed": self.bytes_freed, "skipped_busy": self.busy}


def _size(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())


def collect_garbage(store: Store) -> GcReport:
    """Remove the checkpoints of finished (done or failed) runs and every leftover temporary file.

    Runs another process is writing are skipped. Running runs keep their checkpoints.
    """
    report = GcReport()
    for folder in sorted(store.runs_dir.iterdir()) if store.runs_dir.is_dir() else []:
        if not folder.is_dir():
            continue
        try:
            with run_lock(folder):
                _collect_run(folder, report)
        except BusyError:
            report.busy.append(folder.name)
    return report


def _collect_run(folder: Path, report: GcReport) -> None:
    for temp, size in remove_temp_files(folder):
        report.bytes_freed += size
        report.removed.append(str(temp))
    try:
        record = RunRecord.read(folder)
    except (CorruptArtifactError, NotFoundError):
        return  # never delete what a damaged record might still need
    if record.status in (DONE, FAILED) and (folder / "checkpoints").is_dir():
        report.bytes_freed += drop_checkpoints(folder, record)
        report.removed.append(str(folder / "checkpoints"))


def drop_checkpoints(folder: Path, record: RunRecord) -> int:
    """Delete a finished run's checkpoints and forget them in its record; return the bytes freed.
    Hold the run's lock."""
    checkpoints = folder / "checkpoints"
    freed = _size(checkpoints) if checkpoints.is_dir() else 0
    shutil.rmtree(checkpoints, ignore_errors=True)
    record.checkpoint = None
    record.write(folder)
    return freed
