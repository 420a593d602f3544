"""Looking after a store: list its runs, show one, verify every checksum, collect garbage."""

from __future__ import annotations

import logging
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ddrive.errors import BusyError, CorruptArtifactError, NotFoundError
from ddrive.store.artifacts import ACTOR_FILE
from ddrive.store.files import RUN_FILE, TEMP_MARK, Store, planted_links, read_verified, remove_temp_files, run_lock, sha256_file
from ddrive.store.record import DONE, FAILED, RunRecord, controller_record
from ddrive.store.untrusted import check_inside

log = logging.getLogger("ddrive")


def list_runs(store: Store) -> list[dict[str, Any]]:
    """One summary per run folder; a run whose record cannot be read is listed as ``corrupt``
    with its reason, and an entry of runs/ that is a symlink as ``refused``."""
    rows: list[dict[str, Any]] = []
    folders, strays = store.run_folders()
    for folder in folders:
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
    rows += [{"run_id": _shown(stray), "status": "refused", "reason": _stray_problem(stray)} for stray in strays]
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
    busy: list[str] = field(default_factory=list)
    """Runs another process holds locked (training, validating): not checked now."""
    in_progress: list[str] = field(default_factory=list)
    """Run folders without a record yet, which a lock or a fresh temporary file shows are being made."""

    def to_dict(self) -> dict[str, Any]:
        return {
            "runs": self.runs, "files_checked": self.files, "problems": self.problems, "ok": not self.problems,
            "skipped_busy": self.busy, "in_progress": self.in_progress,
        }


def verify_store(store: Store) -> VerifyReport:
    """Check every run record, every recorded checksum, the controllers' records and the index.

    Runs that another process holds locked are skipped and listed as busy, since their files
    change under the check; a problem found in a run that became locked meanwhile counts as busy too.
    """
    if not store.root.is_dir():
        raise NotFoundError(f"no store at {store.root}")
    report = VerifyReport()
    folders, strays = store.run_folders()
    report.problems += [{"run_id": _shown(s), "file": str(s), "problem": _stray_problem(s)} for s in strays]
    for folder in folders:
        if _locked(folder):
            report.busy.append(folder.name)
            continue
        report.runs += 1
        problems, files = _folder_problems(folder)
        if problems and _locked(folder):
            report.busy.append(folder.name)
            report.runs -= 1
            continue
        if problems and problems[0]["problem"] == IN_PROGRESS:
            report.in_progress.append(folder.name)
            continue
        report.files += files
        report.problems += problems
    report.problems += controller_problems(store)
    from ddrive.store.index import index_problems

    report.problems += index_problems(store)
    return report


IN_PROGRESS = "being created by another process"


def _folder_problems(folder: Path) -> tuple[list[dict[str, str]], int]:
    """The problems of one run folder and the number of files checked."""
    links = planted_links(folder)
    if links:
        return [{"run_id": folder.name, "file": str(p), "problem": "a symbolic link or special file, which ddrive never makes; refused"} for p in links], 0
    try:
        record = RunRecord.read(folder)
    except NotFoundError as error:
        if _fresh_temp(folder):
            return [{"run_id": folder.name, "file": str(folder / RUN_FILE), "problem": IN_PROGRESS}], 0
        return [{"run_id": folder.name, "file": str(folder / RUN_FILE), "problem": str(error)}], 1
    except CorruptArtifactError as error:
        return [{"run_id": folder.name, "file": str(folder / RUN_FILE), "problem": str(error)}], 1
    return run_problems(folder, record), len(record.checked_files()) + 1


FRESH_SECONDS = 600.0
"""A temporary file younger than this shows that a writer is at work in its folder."""


def _fresh_temp(folder: Path) -> bool:
    import time

    now = time.time()
    try:
        return any(p.lstat().st_mtime > now - FRESH_SECONDS for p in folder.glob(f".*{TEMP_MARK}*"))
    except OSError:
        return True  # it vanished while we looked: a rename by its writer


def _locked(folder: Path) -> bool:
    """Whether another process holds the run's lock (probed, and released at once)."""
    try:
        with run_lock(folder):
            return False
    except BusyError:
        return True


def controller_problems(store: Store) -> list[dict[str, str]]:
    """Controller records (``<store>/controllers/*/controller.json``) that do not parse as one,
    and their tables that are missing or do not match their checksum."""
    root = store.root / "controllers"
    if not root.is_dir() or root.is_symlink():
        return [{"run_id": "", "file": str(root), "problem": "a symbolic link; refused"}] if root.is_symlink() else []
    problems = []
    for folder in sorted(root.iterdir()):
        if folder.is_symlink() or not folder.is_dir():
            problems.append({"run_id": folder.name, "file": str(folder), "problem": "not a folder ddrive made; refused"})
            continue
        try:
            record = controller_record(folder)
        except (CorruptArtifactError, NotFoundError) as error:
            problems.append({"run_id": folder.name, "file": str(folder / "controller.json"), "problem": str(error)})
            continue
        for relative, entry in sorted((record.get("artifacts") or {}).items()):
            try:
                read_verified(folder / relative, entry["sha256"], entry["bytes"])
            except CorruptArtifactError as error:
                problems.append({"run_id": folder.name, "file": str(folder / relative), "problem": str(error)})
    return problems


def _shown(path: Path) -> str:
    return repr(path.name)[1:-1][:100]


def _stray_problem(path: Path) -> str:
    if path.is_symlink():
        return "a symbolic link in runs/, which ddrive never makes; nothing reads or writes through it"
    return "a name that is not a run id; left alone"


def run_problems(folder: Path, record: RunRecord) -> list[dict[str, str]]:
    """Every file the record vouches for (gc forgets a finished run's checkpoint when it deletes
    it) that is missing or does not match its checksum."""
    problems = []
    sizes = {relative: a.bytes for relative, a in record.artifacts.items()}
    for relative, sha256 in sorted(record.checked_files().items()):
        path = folder / relative
        try:
            check_inside(folder, path)
        except CorruptArtifactError as error:
            problems.append({"run_id": record.run_id, "file": str(path), "problem": str(error)})
            continue
        if relative in sizes and path.is_file() and not path.is_symlink() and path.stat().st_size != sizes[relative]:
            problems.append({"run_id": record.run_id, "file": str(path), "problem": "size differs from its record"})
        elif path.is_symlink() or (path.exists() and not path.is_file()):
            problems.append({"run_id": record.run_id, "file": str(path), "problem": "not a regular file; refused"})
        elif not path.is_file():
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
    return sum(p.lstat().st_size for p in folder.rglob("*") if not p.is_symlink() and p.is_file())


def collect_garbage(store: Store) -> GcReport:
    """Remove the checkpoints of finished (done or failed) runs and every leftover temporary file.

    Runs another process is writing are skipped. Running runs keep their checkpoints.
    """
    report = GcReport()
    folders, strays = store.run_folders()
    for stray in strays:
        log.warning("%s: %s", stray, _stray_problem(stray))
    for folder in folders:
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
    checkpoints = folder / "checkpoints"
    if checkpoints.is_symlink():
        log.warning("%s is a symbolic link, which ddrive never makes; left alone", checkpoints)
        return
    if record.status in (DONE, FAILED) and checkpoints.is_dir():
        report.bytes_freed += drop_checkpoints(folder, record)
        report.removed.append(str(folder / "checkpoints"))


def drop_checkpoints(folder: Path, record: RunRecord) -> int:
    """Delete a finished run's checkpoints and forget them in its record; return the bytes freed.
    Hold the run's lock."""
    checkpoints = folder / "checkpoints"
    freed = 0
    if checkpoints.is_symlink():  # planted: remove the link, never what it points to
        checkpoints.unlink()
    elif checkpoints.is_dir():
        freed = _size(checkpoints)
        try:
            shutil.rmtree(checkpoints, ignore_errors=True)
        except RecursionError:
            raise CorruptArtifactError(f"{checkpoints} nests deeper than ddrive ever makes; left alone") from None
    record.checkpoint = None
    record.write(folder)
    return freed


def warn_about_damage(folder: Path, record: RunRecord, doing: str) -> None:
    """Log every damaged file of the run that ``doing`` does not need (the actor it needs raises
    when it is read): the command goes on, and says which file to rebuild."""
    for problem in run_problems(folder, record):
        if Path(problem["file"]).name == ACTOR_FILE:
            continue
        if Path(problem["file"]).parent.name == "eval":
            advice = "this validation writes it again" if doing == "validation" else "rerun ddrive eval to rebuild it"
        else:
            advice = "rerun the run's training command to rebuild it"
        log.warning("%s: %s; %s does not need it (%s)", problem["file"], problem["problem"], doing, advice)
