"""One table per kind for a whole store: ``<store>/index/{runs,tests,episodes,suites}.parquet``.

``ddrive store index`` (and every ``ddrive sweep``, at its end) rebuilds them from the verified
files of every run, so pandas, polars and duckdb read a store with one call and every group-by
sees the config columns (steps, recipe, engine, …): ``pd.read_parquet("artifacts/index/tests.parquet")``.
Files written before a column existed get it from their run's record. ``index.json`` holds each
table's sha256, rows and the runs it covers; ``ddrive store verify`` checks it. The index is
derived data: deleting it loses nothing.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pyarrow as pa

from ddrive.errors import CorruptArtifactError, NotFoundError
from ddrive.store.artifacts import read_table
from ddrive.store.files import Store, atomic_write_bytes, atomic_write_json, file_lock, now_iso, read_verified, remove_temp_files
from ddrive.store.record import RunRecord, readable_records
from ddrive.store.tables import EPISODES_SCHEMA, FACTORS, SUITE_INDEX_SCHEMA, TESTS_SCHEMA, factor_values, table_bytes
from ddrive.store.untrusted import read_json

log = logging.getLogger("ddrive")

INDEX_DIR = "index"
INDEX_FORMAT = "ddrive-index-1"
KINDS = {"tests": TESTS_SCHEMA, "episodes": EPISODES_SCHEMA, "suites": SUITE_INDEX_SCHEMA}

RUNS_SCHEMA = pa.schema(
    [f for f in TESTS_SCHEMA if f.name in FACTORS]
    + [
        pa.field("status", pa.string()), pa.field("reason", pa.string()), pa.field("train_seconds", pa.float64()),
        pa.field("tests", pa.int64()), pa.field("success_rate", pa.float64()), pa.field("escape_rate", pa.float64()),
        pa.field("mean_J_xy", pa.float64()), pa.field("mean_J_q", pa.float64()), pa.field("mean_J_qk", pa.float64()), pa.field("mean_J_a", pa.float64()),
    ]
)
"""One row per run: its config columns, status and validation summary."""


@dataclass
class IndexReport:
    runs: int = 0
    rows: dict[str, int] = field(default_factory=dict)
    skipped: list[str] = field(default_factory=list)
    folder: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {"runs": self.runs, "rows": self.rows, "skipped": self.skipped, "folder": self.folder}


def _files(record: RunRecord, kind: str) -> list[str]:
    if kind == "tests":
        return ["eval/tests.parquet"] if "eval/tests.parquet" in record.artifacts else []
    if kind == "episodes":
        return ["train/episodes.parquet"] if "train/episodes.parquet" in record.artifacts else []
    return sorted(r for r in record.artifacts if r.startswith("eval/suite-"))


def _conformed(table: pa.Table, schema: pa.Schema, factors: dict[str, Any]) -> pa.Table:
    """``table`` in today's schema: columns a file written before them lacks come from the run's
    config (the factors), ``return`` is ``episode_return``."""
    if "return" in table.column_names and "episode_return" not in table.column_names:
        table = table.rename_columns(["episode_return" if n == "return" else n for n in table.column_names])
    columns = []
    for f in schema:
        if f.name in table.column_names:
            columns.append(table[f.name].cast(f.type))
        elif f.name in factors:
            columns.append(pa.array([factors[f.name]] * table.num_rows, type=f.type))
        else:
            columns.append(pa.nulls(table.num_rows, type=f.type))
    return pa.table(columns, schema=schema)


def _run_row(record: RunRecord) -> dict[str, Any]:
    evaluation = record.eval or {}
    try:
        factors = factor_values(record.config, record.run_id)
    except (KeyError, TypeError, ValueError):
        factors = {"run_id": record.run_id}
    return {f: factors.get(f) for f in FACTORS} | {
        "status": record.status, "reason": record.reason, "train_seconds": record.train_seconds, "tests": evaluation.get("tests"),
    } | {k: evaluation.get(k) for k in ("success_rate", "escape_rate", "mean_J_xy", "mean_J_q", "mean_J_qk", "mean_J_a")}


def build_index(store: Store) -> IndexReport:
    """Rebuild every index table of the store from its runs' verified files (damaged ones are left out, with a warning)."""
    if not store.runs_dir.is_dir():
        raise NotFoundError(f"no store at {store.root}: it has no runs/ folder")
    report = IndexReport(folder=str(store.root / INDEX_DIR))
    parts: dict[str, list[pa.Table]] = {kind: [] for kind in KINDS}
    runs = []
    for folder, record in readable_records(store):
        runs.append(_run_row(record))
        try:
            factors = factor_values(record.config, record.run_id)
        except (KeyError, TypeError, ValueError):
            report.skipped.append(record.run_id)
            continue
        for kind, schema in KINDS.items():
            for relative in _files(record, kind):
                try:
                    table = read_table(folder, record, relative)
                    suite = {"suite": relative.removeprefix("eval/suite-").removesuffix(".parquet")} if kind == "suites" else {}
                    parts[kind].append(_conformed(table, schema, factors | suite))
                except (CorruptArtifactError, NotFoundError, pa.ArrowException, OSError, ValueError, TypeError) as error:
                    log.warning("%s; left out of the store's index", str(error).splitlines()[0][:300] if str(error) else folder / relative)
                    report.skipped.append(f"{record.run_id}/{relative}")
    report.runs = len(runs)
    tables = {"runs": pa.Table.from_pylist(runs, schema=RUNS_SCHEMA)} | {k: pa.concat_tables(v) if v else KINDS[k].empty_table() for k, v in parts.items()}
    folder = store.root / INDEX_DIR
    with file_lock(store.root / f".{INDEX_DIR}.lock", True, "the store's index"):
        if folder.is_dir():
            remove_temp_files(folder)  # of a build that was killed
        entries = {}
        for name, table in tables.items():
            data = table_bytes(table)
            entries[f"{name}.parquet"] = {"sha256": atomic_write_bytes(folder / f"{name}.parquet", data, store.root), "bytes": len(data), "rows": table.num_rows}
            report.rows[name] = table.num_rows
        atomic_write_json(folder / "index.json", {"format": INDEX_FORMAT, "built": now_iso(), "runs": report.runs, "files": entries, "skipped": report.skipped}, store.root)
    return report


def index_problems(store: Store) -> list[dict[str, str]]:
    """Index tables that are missing or do not match their checksum in index.json, and an
    index.json that is not one (strict JSON, entries named ``<kind>.parquet`` with a sha256)."""
    folder = store.root / INDEX_DIR
    path = folder / "index.json"
    if not path.exists() and not path.is_symlink():
        return []
    try:
        files = _index_entries(read_json(path), path)
    except CorruptArtifactError as error:
        return [{"run_id": "", "file": str(path), "problem": f"{error}; rebuild it with ddrive store index"}]
    problems = []
    for name, (sha256, size) in files.items():
        try:
            read_verified(folder / name, sha256, size)
        except CorruptArtifactError as error:
            problems.append({"run_id": "", "file": str(folder / name), "problem": f"{error}; rebuild it with ddrive store index"})
    return problems


_INDEX_TABLE = re.compile(r"[a-z]{1,20}\.parquet")


def _index_entries(data: Any, path: Path) -> dict[str, tuple[str, int]]:
    """``files`` of an index.json: table name → (sha256, bytes); anything else is CorruptArtifactError."""
    files = data.get("files") if isinstance(data, dict) and data.get("format") == INDEX_FORMAT else None
    if not isinstance(files, dict):
        raise CorruptArtifactError(f"{path} is not a ddrive index")
    entries = {}
    for name, entry in files.items():
        sha256 = entry.get("sha256") if isinstance(entry, dict) else None
        size = entry.get("bytes") if isinstance(entry, dict) else None
        if not _INDEX_TABLE.fullmatch(name) or not isinstance(sha256, str) or not re.fullmatch(r"[0-9a-f]{64}", sha256):
            raise CorruptArtifactError(f"{path} is not a ddrive index: its entry {str(name)[:40]!r} is not a table with a sha256")
        if isinstance(size, bool) or not isinstance(size, int) or size < 0:
            raise CorruptArtifactError(f"{path} is not a ddrive index: its entry {name!r} has no size")
        entries[name] = (sha256, size)
    return entries
