"""``ddrive export``: write the chosen formats of a run's actor, each proven against the torch actor.

Every format is built and checked (``ddrive.export.verify``) in a hidden staging folder beside
the output folder; only when every requested format passes is the staging folder renamed
into place, with ``export.json`` (every figure of the checks and each file's sha256). A refused
export (exit 7) or a killed one leaves the output folder as it was.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ddrive.errors import ConfigError, choice_error
from ddrive.export.actor import PARITY_TOLERANCE, DeployableActor, ExportRefusedError
from ddrive.export.verify import FormatCheck, Verifier
from ddrive.store import TEMP_MARK, UMASK, Store, atomic_write_bytes, atomic_write_json, file_lock, fsync_dir

FORMATS = ("onnx", "torchscript", "c")
MANIFEST = "export.json"
MANIFEST_FORMAT = "ddrive-export-2"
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
    return store.root / EXPORTS_DIR / run_id


def export_run(ref: str, store: Store, formats: Sequence[str], out: Path | None = None) -> ExportResult:
    """Export a trained run's actor in ``formats`` into ``out`` (default ``<store>/exports/<run_id>``)."""
    from ddrive.ddpg.policy import ActorPolicy
    from ddrive.runs.artifacts import trained_actor, warn_about_damage
    from ddrive.runs.record import RunRecord

    formats = parse_formats(formats)
    folder = store.resolve(ref)
    record = RunRecord.read(folder)
    config, arrays = trained_actor(folder, record, "export")
    warn_about_damage(folder, record, "export")
    actor = DeployableActor.from_arrays(record.run_id, config, arrays)
    target = Path(out) if out is not None else default_out(store, record.run_id)
    stored_eval = record.eval or {}
    result = ExportResult(record.run_id, target)
    with _staged(target) as staging:
        verifier = Verifier(actor, ActorPolicy(config, arrays).observe_physical, int(stored_eval.get("tests", 10)))
        result.summary = verifier.summary() | {"matches_ddrive_eval": verifier.matches_means(stored_eval)}
        for fmt in formats:
            check, written = _WRITERS[fmt](actor, verifier, staging)
            result.checks[fmt] = check
            result.files[fmt] = [str(target / p.relative_to(staging)) for p in written]
        atomic_write_json(staging / MANIFEST, _manifest(actor, result, staging))
    return result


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
    and removed when it fails. ``target`` may be missing, empty, or an earlier ddrive export
    (replaced); anything else is refused. Exports of one target take turns (a lock file)."""
    parent = target.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise ConfigError(f"cannot create the output folder {target}: {error.strerror}") from None
    if not os.access(parent, os.W_OK):
        raise ConfigError(f"cannot create the output folder {target}: {parent} is not writable")
    with file_lock(parent / f".{target.name}.lock", True, f"export folder {target}"):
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
    if target.exists() and not target.is_dir():
        raise ConfigError(f"cannot create the output folder {target}: it exists and is not a folder")
    if target.is_dir() and any(target.iterdir()) and not (target / MANIFEST).is_file():
        raise ConfigError(f"the output folder {target} exists and is not a ddrive export; choose an empty or new folder with --out")


def _remove_leftovers(parent: Path, name: str) -> None:
    """Staging and replaced folders of exports that were killed (we hold the target's lock)."""
    for mark in (TEMP_MARK, _OLD_MARK):
        for leftover in parent.glob(f".{name}{mark}*"):
            shutil.rmtree(leftover, ignore_errors=True)


def _move_into_place(staging: Path, target: Path) -> None:
    """Rename ``staging`` to ``target``; an earlier export there is moved aside first, then removed."""
    old = None
    if target.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{target.name}{_OLD_MARK}", dir=target.parent))
        os.replace(target, old / "export")
    os.replace(staging, target)
    fsync_dir(target.parent)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
