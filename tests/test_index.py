"""The store's index tables, read by pandas, polars and duckdb: config columns that keep runs of
different budgets apart, units in the field metadata, and files written before the columns existed."""

from __future__ import annotations

import io
import json

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from ddrive.cli import app
from ddrive.learn.config import TrainConfig
from ddrive.pipeline import TrainOptions, evaluate_run, train
from ddrive.store.artifacts import write_artifact
from ddrive.store.files import Store
from ddrive.store.record import RunRecord
from ddrive.store.tables import FACTORS, TESTS_SCHEMA

runner = CliRunner()


@pytest.fixture(scope="module")
def indexed(tmp_path_factory):
    store = Store(tmp_path_factory.mktemp("indexed"))
    short = train(TrainConfig(steps=850, seed=1), store, TrainOptions(checkpoint_every=850))
    longer = train(TrainConfig(steps=900, seed=1), store, TrainOptions(checkpoint_every=900))
    for run in (short, longer):
        evaluate_run(run.run_id, store, 3)
    # the longer run's table as a release before the config columns wrote it
    record = RunRecord.read(longer.path)
    table = pq.read_table(io.BytesIO(record.verified_bytes(longer.path, "eval/tests.parquet")))
    old = table.select([name for name in table.column_names if name not in FACTORS[7:]])
    sink = pa.BufferOutputStream()
    pq.write_table(old, sink)
    write_artifact(longer.path, record, "eval/tests.parquet", sink.getvalue().to_pybytes())
    record.write(longer.path)
    out = runner.invoke(app, ["store", "index", "--store", str(store.root), "--json"])
    assert out.exit_code == 0, out.output
    return store, short, longer, json.loads(out.stdout)


def test_the_index_answers_a_group_by_with_pandas_polars_and_duckdb(indexed):
    import duckdb
    import pandas as pd
    import polars as pl

    store, short, longer, report = indexed
    assert report["runs"] == 2 and report["rows"]["tests"] == 6 and report["rows"]["episodes"] > 0
    path = str(store.root / "index" / "tests.parquet")
    by_pandas = pd.read_parquet(path).groupby("steps").size().to_dict()
    by_polars = dict(pl.read_parquet(path).group_by("steps").len().iter_rows())
    by_duckdb = dict(duckdb.sql(f"SELECT steps, count(*) FROM '{path}' GROUP BY steps").fetchall())
    assert by_pandas == by_polars == by_duckdb == {850: 3, 900: 3}  # the two budgets never mix
    runs = pd.read_parquet(store.root / "index" / "runs.parquet").set_index("run_id")
    assert runs.loc[short.run_id, "status"] == "done" and runs.loc[longer.run_id, "steps"] == 900
    assert runs.loc[short.run_id, "tests"] == 3 and 0 <= runs.loc[short.run_id, "success_rate"] <= 1


def test_every_row_has_every_config_column_even_from_an_old_file(indexed):
    store, short, longer, _ = indexed
    table = pq.read_table(store.root / "index" / "tests.parquet")
    rows = table.to_pylist()
    for name in FACTORS:
        assert all(row[name] is not None for row in rows), name
    old = [row for row in rows if row["run_id"] == longer.run_id]
    assert {row["recipe"] for row in old} == {"paper"} and {row["engine"] for row in old} == {"torch"} and {row["steps"] for row in old} == {900}


def test_fields_carry_their_units_and_the_index_verifies(indexed, tmp_path):
    store, *_ = indexed
    schema = pq.read_schema(store.root / "index" / "tests.parquet")
    assert schema.field("J_xy").metadata[b"unit"].decode() == "m²"
    assert schema.field("start_theta").metadata[b"unit"] == b"rad" and schema.field("steps").metadata[b"unit"] == b"transitions"
    assert TESTS_SCHEMA.field("J_a").metadata[b"unit"].decode() == "(rad/s)² + (m/s)²"
    assert runner.invoke(app, ["store", "verify", "--store", str(store.root)]).exit_code == 0
    damaged = store.root / "index" / "episodes.parquet"
    damaged.write_bytes(damaged.read_bytes()[:-5])
    verify = runner.invoke(app, ["store", "verify", "--store", str(store.root)])
    assert verify.exit_code == 4 and "rebuild it with ddrive store index" in verify.stderr
    assert runner.invoke(app, ["store", "index", "--store", str(store.root)]).exit_code == 0
    assert runner.invoke(app, ["store", "verify", "--store", str(store.root)]).exit_code == 0
