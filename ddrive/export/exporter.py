"""``ddrive export``: write the chosen formats of a run's actor, each proven against the torch actor.

Every format is built and checked (``ddrive.export.verify``) in a hidden staging folder beside
the output folder; only when every requested format passes is the staging folder renamed
into place, with ``export.json`` (every figure of the checks and each file's sha256). A refused
export (exit 7) or a killed one leaves the output folder as it was.

The run folder may come from someone else: its run id is checked before it names anything, and
the output folder is replaced only if it is missing, empty, or a ddrive export and nothing else
(``export_problem``); it is never the filesystem root, the current folder, the store or a symlink.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import stat
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ddrive.errors import ConfigError, CorruptArtifactError, choice_error
from ddrive.export.actor import PARITY_TOLERANCE, DeployableActor, ExportRefusedError
from ddrive.export.verify import FormatCheck, Verifier
from ddrive.store.files import RUN_FILE, TEMP_MARK, UMASK, Store, atomic_write_bytes, atomic_write_json, check_run_id, file_lock, fsync_dir
from ddrive.store.untrusted import read_json

FORMATS = ("onnx", "torchscript", "c")
MANIFEST = "export.json"
MANIFEST_FORMAT = "ddrive-export-2"
MANIFEST_FORMATS = (MANIFEST_FORMAT,)
"""The manifests of every ddrive export (the first exports had none)."""
MAX_MANIFEST_BYTES = 16 << 20
"""An ``export.json`` larger than this is no ddrive export's (a real one is about 100 kB)."""
EXPORTS_DIR = "exports"
"""Without ``--out``, a run's export goes to ``<store>/exports/<run_id>/``."""
_OLD_MARK = ".old-"

LABELS = {"onnx": "ONNX", "torchscript": "TorchScript", "c": "C"}


@dataclass
class ExportResult:
    run_id: str
    out: Path
    files: dict[str, list[str]] = field(default_factory=dict)
    checks: dict[str, FormatCheck] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)

    @property
    def parity(self) -> dict[str, float]:
        """The largest parity error of each format over all its state sets."""
        return {name: check.worst[1] for name, check in self.checks.items()}

    @property
    def states_checked(self) -> int:
        """States each format was checked on (the largest count, as every format sees the same sets but its own loop)."""
        return max((sum(int(p["states"]) for p in c.parity.values()) for c in self.checks.values()), default=0)

    def to_dict(self) -> dict[str, Any]:
        return {
            "run_id": self.run_id,
            "out": str(self.out),
            "files": self.files,
            "parity_max_error": self.parity,
            "states_checked": self.states_checked,
            "checks": {name: check.to_dict() for name, check in self.checks.items()},
        } | self.summary


def parse_formats(values: Sequence[str]) -> list[str]:
    """``["onnx", "c"]`` or ``["all"]`` → the formats, in a fixed order."""
    chosen = set()
    for value in values or ["onnx"]:
        for part in value.split(","):
            part = part.strip().lower()
            if part == "all":
                chosen |= set(FORMATS)
            elif part in FORMATS:
                chosen.add(part)
            else:
                raise choice_error("format", part, [*FORMATS, "all"])
    return [f for f in FORMATS if f in chosen]


def default_out(store: Store, run_id: str) -> Path:
    """``<store>/exports/<run_id>``: a run id that is no single safe name, or one whose folder
    leads outside ``<store>/exports`` (a symlink), is ConfigError."""
    exports = store.folder(EXPORTS_DIR)
    target = exports / check_run_id(run_id)
    real_exports, real = exports.resolve(), target.resolve()
    if real.parent != real_exports:
        raise ConfigError(f"the export folder of run {run_id} leads to {real}, outside {exports}; refused")
    return target


def output_folder(out: Path, store: Store) -> Path:
    """The folder an export writes, as an absolute path by its real name: ``.``, ``..`` and
    symlinked parents resolved. Refused (ConfigError): a target that is itself a symlink, the
    filesystem root, the current folder or one containing it (it cannot be replaced while it is
    the current folder), the store's root, and any folder that contains or lies in its runs."""
    raw = Path(out)
    if raw.name in ("", "..", "."):
        target = raw.resolve()
    else:
        if raw.is_symlink():
            raise ConfigError(f"the output folder {raw} is a symlink; refused: pass the folder itself, or a new one")
        target = raw.parent.resolve() / raw.name
    if target.parent == target:
        raise ConfigError(f"the output folder {target} is the filesystem root; pass a named folder with --out")
    try:
        here = Path.cwd().resolve()
    except OSError:
        here = None
    if here is not None and (target == here or here.is_relative_to(target)):
        raise ConfigError(
            f"the output folder {target} is the current folder or contains it, which an export cannot replace; "
            "pass a named folder instead, e.g. --out export"
        )
    root, runs = store.root.resolve(), store.runs_dir.resolve()
    if target == root or runs.is_relative_to(target) or target.is_relative_to(runs):
        raise ConfigError(f"the output folder {target} is the store at {store.root}, contains its runs or lies among them; pass another folder with --out")
    return target


def export_run(ref: str, store: Store, formats: Sequence[str], out: Path | None = None) -> ExportResult:
    """Export a trained run's actor in ``formats`` into ``out`` (default ``<store>/exports/<run_id>``);
    ``RUN:best`` exports its best actor of the evaluation during training (default ``<store>/exports/<run_id>-best``)."""
    from ddrive.learn.policy import ActorPolicy
    from ddrive.store.artifacts import split_actor_ref, trained_actor
    from ddrive.store.inventory import warn_about_damage
    from ddrive.store.record import RunRecord

    formats = parse_formats(formats)
    name, which = split_actor_ref(ref)
    folder = store.resolve(name)
    record = RunRecord.read(folder)
    try:
        check_run_id(record.run_id)  # it names the default folder and is written into every format
    except ConfigError as error:
        raise CorruptArtifactError(f"{folder / RUN_FILE} is not a valid run record: {error}") from None
    config, arrays = trained_actor(folder, record, "export", which)
    target = output_folder(Path(out) if out is not None else default_out(store, record.run_id + ("" if which == "last" else f"-{which}")), store)
    warn_about_damage(folder, record, "export")
    best_step = int(record.best["step"]) if which == "best" and record.best is not None else None
    actor = DeployableActor.from_arrays(record.run_id, config, arrays, best_step)
    stored_eval = (record.eval if which == "last" else (record.best or {}).get("eval")) or {}
    result = ExportResult(record.run_id, target)
    with _staged(target) as staging:
        verifier = Verifier(actor, ActorPolicy(config, arrays).observe_physical, _validation_tests(record, config, stored_eval))
        result.summary = verifier.summary() | {"matches_ddrive_eval": verifier.matches_means(stored_eval)}
        for fmt in formats:
            check, written = _WRITERS[fmt](actor, verifier, staging)
            result.checks[fmt] = check
            result.files[fmt] = [str(target / p.relative_to(staging)) for p in written]
        atomic_write_json(staging / MANIFEST, _manifest(actor, result, staging))
    return result


def _validation_tests(record: Any, config: Any, stored_eval: dict[str, Any]) -> int:
    """The tests the actor was validated on (``stored_eval``: the last actor's or the best's), which
    the closed-loop replay repeats; more than any validation of its robot may hold is a damaged
    record (CorruptArtifactError)."""
    from ddrive.runs.validation import max_tests

    tests = int(stored_eval.get("tests", 10))
    if tests > max_tests(config.robot):
        raise CorruptArtifactError(f"the run record of {record.run_id} claims {tests} validation tests, more than {max_tests(config.robot)} on its robot; refused")
    return tests


def _refuse(check: FormatCheck, run_id: str) -> ExportRefusedError:
    where, _ = check.worst
    figures = check.parity[where]
    loop = check.closed_loop
    changed = f"; its closed loop changed the outcome of test(s) {', '.join(str(d['test']) for d in loop['outcome_differences'])}" if loop["outcome_differences"] else ""
    return ExportRefusedError(
        f"the {LABELS[check.name]} export of run {run_id} differs from the actor by {figures['max_error']:.3g} on the {where.replace('_', ' ')} states, "
        f"{figures['allowance_used']:.3g} times what float32 rounding allows (tolerance {PARITY_TOLERANCE:g}){changed}; nothing was written"
    )


def _single_file_writer(module_name: str, filename: str):
    """The writer of a one-file format whose module has ``to_bytes(actor, extra_metadata)`` and ``Policy(bytes)``."""

    def write(actor: DeployableActor, verifier: Verifier, staging: Path) -> tuple[FormatCheck, list[Path]]:
        import importlib

        module = importlib.import_module(f"ddrive.export.{module_name}")
        name = module_name.removesuffix("_format")
        candidate = module.to_bytes(actor)
        check = verifier.check(name, module.Policy(candidate))
        if not check.passed:
            raise _refuse(check, actor.run_id)
        final = module.to_bytes(actor, {"verification": json.dumps(check.to_dict() | {"torch_one_ulp": verifier.torch_one_ulp}, allow_nan=False)})
        _same_actions(name, module.Policy(candidate), module.Policy(final), verifier)
        path = staging / filename
        atomic_write_bytes(path, final)
        return check, [path]

    return write


def _same_actions(name: str, verified, written, verifier: Verifier) -> None:
    """The written file (the verified model plus its verification in the metadata) acts exactly like the verified one."""
    import numpy as np

    for states in verifier.states.values():
        if not np.array_equal(verified(states), written(states)):
            raise ExportRefusedError(f"the {LABELS[name]} model changed when its metadata was added; nothing was written")


def _write_c(actor: DeployableActor, verifier: Verifier, staging: Path) -> tuple[FormatCheck, list[Path]]:
    from ddrive.export import c_format

    sources = c_format.files(actor)
    with c_format.CPolicy(sources) as policy:
        check = verifier.check("c", policy)
    if not check.passed:
        raise _refuse(check, actor.run_id)
    paths = []
    for name, text in sources.items():
        atomic_write_bytes(staging / "c" / name, text.encode())
        paths.append(staging / "c" / name)
    return check, paths


_WRITERS = {
    "onnx": _single_file_writer("onnx_format", "actor.onnx"),
    "torchscript": _single_file_writer("torchscript_format", "actor.torchscript.pt"),
    "c": _write_c,
}


def _manifest(actor: DeployableActor, result: ExportResult, staging: Path) -> dict[str, Any]:
    files = {}
    for path in sorted(p for p in staging.rglob("*") if p.is_file()):
        files[str(path.relative_to(staging))] = {"sha256": hashlib.sha256(path.read_bytes()).hexdigest(), "bytes": path.stat().st_size}
    return {
        "format": MANIFEST_FORMAT,
        "contract": actor.contract(),
        "metadata": actor.metadata,
        "files": files,
    } | {k: v for k, v in result.to_dict().items() if k not in ("files", "out")}


# --- the staging folder ---------------------------------------------------------------------


@contextmanager
def _staged(target: Path) -> Iterator[Path]:
    """A hidden staging folder beside ``target``, renamed to ``target`` when the block succeeds
    and removed when it fails. ``target`` (absolute, see ``output_folder``) may be missing, empty,
    or an earlier ddrive export (replaced); anything else is refused before anything is written.
    Exports of one target take turns (a lock file)."""
    _check_replaceable(target)
    parent = target.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise ConfigError(f"cannot create the output folder {target}: {error.strerror}") from None
    if not os.access(parent, os.W_OK):
        raise ConfigError(f"cannot create the output folder {target}: {parent} is not writable")
    lock = parent / f".{target.name}.lock"
    if lock.is_symlink():
        raise ConfigError(f"the lock file {lock} of the output folder is a symlink; refused")
    with file_lock(lock, True, f"export folder {target}"):
        _check_replaceable(target)
        _remove_leftovers(parent, target.name)
        staging = Path(tempfile.mkdtemp(prefix=f".{target.name}{TEMP_MARK}", dir=parent))
        staging.chmod(0o777 & ~UMASK)  # mkdtemp makes it private; an export is an ordinary folder
        try:
            yield staging
            _move_into_place(staging, target)
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise


def _check_replaceable(target: Path) -> None:
    """Refuse (ConfigError) a target that exists and is not an empty folder or a ddrive export."""
    try:
        info = os.lstat(target)
    except (FileNotFoundError, NotADirectoryError):
        return
    except OSError as error:
        raise ConfigError(f"cannot use the output folder {target}: {error.strerror}") from None
    if stat.S_ISLNK(info.st_mode):
        raise ConfigError(f"the output folder {target} is a symlink; refused: pass the folder itself, or a new one")
    if not stat.S_ISDIR(info.st_mode):
        raise ConfigError(f"cannot create the output folder {target}: it exists and is not a folder")
    problem = export_problem(target)
    if problem is not None:
        raise ConfigError(f"the output folder {target} exists and is not a ddrive export ({problem}); choose an empty or new folder with --out")


def export_problem(folder: Path) -> str | None:
    """Why the existing folder ``folder`` is not one ``ddrive export`` may replace (None: it may).

    It may if it is empty, or if it is a ddrive export and nothing else: its ``export.json`` is a
    regular file of at most MAX_MANIFEST_BYTES, strict JSON (no NaN or infinities), of a
    MANIFEST_FORMATS format, whose ``files`` maps relative paths inside the folder; and the
    folder holds nothing but that manifest, files it lists and the folders above them (no
    symlinks, no other entries). A listed file may be missing: nothing of anyone else's is lost."""
    try:
        if not os.listdir(folder):
            return None
    except OSError as error:
        return f"it cannot be read: {error.strerror}"
    manifest = _read_manifest(folder / MANIFEST)
    if isinstance(manifest, str):
        return manifest
    files = manifest.get("files")
    if not isinstance(files, dict):
        return f"its {MANIFEST} lists no files"
    listed: set[str] = set()
    parents: set[str] = set()
    for name in files:
        parts = name.split("/")
        if name == MANIFEST or any(part in ("", ".", "..") or "\0" in part for part in parts):
            return f"its {MANIFEST} lists {name[:100]!r}, which is no file inside the folder"
        listed.add(name)
        parents.update("/".join(parts[:i]) for i in range(1, len(parts)))
    pending = [(folder, "")]
    while pending:
        where, prefix = pending.pop()
        try:
            with os.scandir(where) as entries:
                found = [(entry, prefix + entry.name) for entry in entries]
        except OSError as error:
            return f"{prefix or '.'} cannot be read: {error.strerror}"
        for entry, relative in found:
            if entry.is_symlink():
                return f"{relative[:100]!r} is a symlink"
            if entry.is_dir(follow_symlinks=False):
                if relative not in parents:
                    return f"it holds the folder {relative[:100]!r}, which its {MANIFEST} does not list"
                pending.append((Path(entry.path), relative + "/"))
            elif not entry.is_file(follow_symlinks=False):
                return f"{relative[:100]!r} is not a regular file"
            elif relative != MANIFEST and relative not in listed:
                return f"it holds {relative[:100]!r}, which its {MANIFEST} does not list"
    return None


def _read_manifest(path: Path) -> dict[str, Any] | str:
    """The manifest, or why it is no ddrive export's manifest (a string): read as every record
    of a store is (``ddrive.store.untrusted``: a regular file of at most MAX_MANIFEST_BYTES, strict JSON)."""
    try:
        manifest = read_json(path, MAX_MANIFEST_BYTES)
    except FileNotFoundError:
        return f"no {MANIFEST}"
    except CorruptArtifactError as error:
        return f"its {MANIFEST} is refused: {error}"
    if not isinstance(manifest, dict) or manifest.get("format") not in MANIFEST_FORMATS:
        return f"its {MANIFEST} is not a ddrive export manifest"
    return manifest


def _leftover(name: str) -> re.Pattern[str]:
    """The names mkdtemp gives the staging and replaced folders of ``name`` (8 random characters)."""
    return re.compile(rf"\.{re.escape(name)}(?:{re.escape(TEMP_MARK)}|{re.escape(_OLD_MARK)})[a-z0-9_]{{8}}")


def _remove_leftovers(parent: Path, name: str) -> None:
    """Staging and replaced folders of exports that were killed (we hold the target's lock). A
    symlink of such a name is removed itself, never followed; other files are left alone."""
    pattern = _leftover(name)
    with os.scandir(parent) as entries:
        leftovers = [entry for entry in entries if pattern.fullmatch(entry.name)]
    for entry in leftovers:
        if entry.is_symlink():
            Path(entry.path).unlink(missing_ok=True)
        elif entry.is_dir(follow_symlinks=False):
            shutil.rmtree(entry.path, ignore_errors=True)  # never follows the links inside


def _move_into_place(staging: Path, target: Path) -> None:
    """Rename ``staging`` to ``target``; an earlier export there is moved aside first, then removed.
    A target that is a symlink is refused (ConfigError): neither it nor what it points to is touched."""
    if target.is_symlink():
        raise ConfigError(f"the output folder {target} is a symlink; refused: pass the folder itself, or a new one")
    old = None
    if target.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{target.name}{_OLD_MARK}", dir=target.parent))
        os.replace(target, old / "export")
    os.replace(staging, target)
    fsync_dir(target.parent)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
