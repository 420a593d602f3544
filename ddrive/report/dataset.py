"""A store's validation tests and training episodes, read as Parquet datasets."""

from __future__ import annotations

import logging
import math
from collections import Counter
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as ds

from ddrive.errors import ConfigError, CorruptArtifactError, NotFoundError
from ddrive.store.artifacts import read_table
from ddrive.store.files import Store
from ddrive.store.record import readable_records
from ddrive.store.tables import EPISODES_SCHEMA, TESTS_SCHEMA

log = logging.getLogger("ddrive")

FILTERABLE = {"input_type": str, "cost": str, "noise": str, "delta": float, "seed": int, "profile": str}
ALIASES = {"input": "input_type"}


def parse_where(items: list[str]) -> dict[str, list]:
    """``["input=U", "cost=c8", "cost=c3"]`` → ``{"input_type": ["U"], "cost": ["c8", "c3"]}``."""
    where: dict[str, list] = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = ALIASES.get(key.strip(), key.strip())
        if not sep or key not in FILTERABLE:
            raise ConfigError(f"--where needs KEY=VALUE with KEY one of {', '.join(['input', *FILTERABLE])}; got {item!r}")
        try:
            parsed = FILTERABLE[key](value.strip())
            if key == "seed" and not 0 <= parsed < 2**63:
                raise ValueError
            if key == "delta" and not math.isfinite(parsed):
                raise ValueError
            where.setdefault(key, []).append(parsed)
        except ValueError:
            raise ConfigError(f"--where {key} needs a {'whole number from 0 to 2**63 - 1' if key == 'seed' else FILTERABLE[key].__name__}, got {value[:40]!r}") from None
    return where


def _filter(where: dict[str, list]):
    expression = None
    for key, values in where.items():
        term = pc.field(key).isin(values)
        expression = term if expression is None else expression & term
    return expression


def verified_files(store: Store, relative: str, tell: bool = True) -> list[Path]:
    """The ``relative`` file of every run of the paper's recipe that has it and whose checksum
    verifies; damaged ones are reported and left out, runs of other recipes are counted and
    left out (``ddrive report --recipes`` compares recipes). With ``tell``, says so in the log,
    and warns when the runs come from more than one engine."""
    files, other_recipes, engines = [], 0, Counter[str]()
    for folder, record in readable_records(store):
        if record.recipe != "paper":
            other_recipes += 1
            continue
        if relative not in record.artifacts:
            continue
        try:
            read_table(folder, record, relative)  # its checksum, a regular file, and a Parquet table
        except (CorruptArtifactError, NotFoundError) as error:
            log.warning("%s; the run is left out of the report", error)
            continue
        files.append(folder / relative)
        engines[record.engine] += 1
    if tell and other_recipes:
        log.info("%d runs of other recipes than paper are left out of the paper's tables (see ddrive report --recipes)", other_recipes)
    if tell and len(engines) > 1:
        counts = ", ".join(f"{n} of the {engine} engine" for engine, n in sorted(engines.items()))
        log.warning("the tables average runs of several engines (%s), which are different runs of the same configurations; keep one store per engine", counts)
    return files


def load_tests(store: Store, where: dict[str, list] | None = None) -> pa.Table:
    """Every validation test of the store (one row per test), as one table."""
    files = verified_files(store, "eval/tests.parquet")
    if not files:
        raise NotFoundError(f"no validated runs in store {store.root}: run ddrive eval or ddrive sweep first")
    return _scan(files, TESTS_SCHEMA, where)


def load_episodes(store: Store, where: dict[str, list] | None = None) -> pa.Table:
    """Every training episode of the store, as one table (empty if none)."""
    files = verified_files(store, "train/episodes.parquet", tell=False)
    if not files:
        return EPISODES_SCHEMA.empty_table()
    return _scan(files, EPISODES_SCHEMA, where)


def _scan(files: list[Path], schema: pa.Schema, where: dict[str, list] | None) -> pa.Table:
    """The rows of ``files`` in ``schema`` that ``where`` keeps. A file whose columns do not
    convert to the schema is left out with a warning (each file is tried alone only then)."""
    try:
        return ds.dataset([str(f) for f in files], format="parquet", schema=schema).to_table(filter=_filter(where or {}))
    except (pa.ArrowException, OSError, ValueError) as together:
        first = str(together).splitlines()[0][:200]
        good = []
        for f in files:
            try:
                ds.dataset([str(f)], format="parquet", schema=schema).to_table(filter=_filter(where or {}))
                good.append(f)
            except (pa.ArrowException, OSError, ValueError) as error:
                log.warning("%s is not a table of ddrive's (%s); the run is left out of the report", f, str(error).splitlines()[0][:200])
        if len(good) == len(files):
            raise CorruptArtifactError(f"the tables of the store's runs cannot be read together: {first}") from None
        return _scan(good, schema, where) if good else schema.empty_table()
