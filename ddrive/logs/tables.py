"""The Parquet tables of a run, with fixed schemas. Each row carries the run's id and factors,
so that the files of a whole store read as one dataset."""

from __future__ import annotations

from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

FACTOR_FIELDS = [
    pa.field("run_id", pa.string()),
    pa.field("input_type", pa.string()),
    pa.field("cost", pa.string()),
    pa.field("noise", pa.string()),
    pa.field("delta", pa.float64()),
    pa.field("seed", pa.int64()),
    pa.field("profile", pa.string()),
]

EPISODES_SCHEMA = pa.schema(
    FACTOR_FIELDS
    + [
        pa.field("episode", pa.int64()),
        pa.field("first_step", pa.int64()),
        pa.field("length", pa.int64()),
        pa.field("return", pa.float64()),
        pa.field("mean_reward", pa.float64()),
        pa.field("terminated", pa.bool_()),
        pa.field("truncated", pa.bool_()),
        pa.field("final_d", pa.float64()),
        pa.field("final_alpha", pa.float64()),
        pa.field("in_goal", pa.bool_()),
    ]
)

TESTS_SCHEMA = pa.schema(
    FACTOR_FIELDS
    + [
        pa.field("test", pa.int64()),
        pa.field("start_theta", pa.float64()),
        pa.field("start_x", pa.float64()),
        pa.field("start_y", pa.float64()),
        pa.field("N", pa.int64()),
        pa.field("J_xy", pa.float64()),
        pa.field("J_q", pa.float64()),
        pa.field("J_qk", pa.float64()),
        pa.field("J_a", pa.float64()),
        pa.field("final_d", pa.float64()),
        pa.field("final_alpha", pa.float64()),
        pa.field("success", pa.bool_()),
        pa.field("escaped", pa.bool_()),
    ]
)


TEST_FIELDS = [f for f in TESTS_SCHEMA if f.name not in {g.name for g in FACTOR_FIELDS}]

SUITE_SCHEMA = pa.schema(
    FACTOR_FIELDS
    + [
        pa.field("scenario", pa.string()),
        pa.field("starts", pa.string()),
        pa.field("radius", pa.float64()),
        pa.field("wheel_radius_scale", pa.float64()),
        pa.field("half_track_scale", pa.float64()),
        pa.field("obs_noise_xy", pa.float64()),
        pa.field("obs_noise_theta", pa.float64()),
        pa.field("latency", pa.float64()),
    ]
    + TEST_FIELDS
)
"""One row per test of a scenario suite (``ddrive eval --suite``): the scenario and its parameters, then
the columns of the validation tests."""


def factor_values(config_dict: dict[str, Any], run_id: str) -> dict[str, Any]:
    return {
        "run_id": run_id,
        "input_type": config_dict["input_type"],
        "cost": config_dict["cost"],
        "noise": config_dict["noise"],
        "delta": float(config_dict["delta"]),
        "seed": int(config_dict["seed"]),
        "profile": config_dict["profile"],
    }


def build_table(schema: pa.Schema, columns: dict[str, Any], factors: dict[str, Any]) -> pa.Table:
    """A table of ``schema`` from per-row ``columns`` and the run's constant ``factors``."""
    n = len(next(iter(columns.values()))) if columns else 0
    arrays = {}
    for field in schema:
        if field.name in factors:
            arrays[field.name] = pa.array([factors[field.name]] * n, type=field.type)
        else:
            arrays[field.name] = pa.array(np.asarray(columns[field.name]), type=field.type)
    return pa.table(arrays, schema=schema)


def table_bytes(table: pa.Table) -> bytes:
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink, compression="zstd")
    return sink.getvalue().to_pybytes()


def tables_bytes(tables: list[pa.Table]) -> bytes:
    """Tables of one schema as one Parquet file."""
    return table_bytes(pa.concat_tables(tables))
