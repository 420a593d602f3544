"""Grouped means of the indicators beside the paper's values, and the paper's claims checked."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

import pyarrow as pa

from ddrive.evaluate import INDICATORS

COSTS = [f"c{i}" for i in range(1, 9)]
INPUTS = ["U", "Omega"]
NOISES = ["gaussian", "ou"]
DELTAS = [0.8, 1.0, 1.2]


def paper_results() -> dict[str, Any]:
    """The paper's Tables 4–7, shipped with the package."""
    return json.loads(resources.files("ddrive.data").joinpath("paper_results.json").read_text())


@dataclass
class Row:
    """One group: its key, the number of tests, our means, the paper's values and the rates."""

    key: dict[str, Any]
    n: int
    ours: dict[str, float | None]
    paper: dict[str, float] | None = None
    success_rate: float | None = None
    escape_rate: float | None = None

    @property
    def ratio(self) -> dict[str, float | None]:
        if self.paper is None:
            return {name: None for name in INDICATORS}
        paper = self.paper
        return {name: (ours / paper[name] if (ours := self.ours[name]) is not None else None) for name in INDICATORS}

    def to_dict(self) -> dict[str, Any]:
        return {"key": self.key, "n": self.n, "ours": self.ours, "paper": self.paper, "ratio": self.ratio, "success_rate": self.success_rate, "escape_rate": self.escape_rate}


@dataclass
class Table:
    name: str
    title: str
    columns: list[str]
    rows: list[Row] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "title": self.title, "columns": self.columns, "rows": [r.to_dict() for r in self.rows]}

    def row(self, **key: Any) -> Row | None:
        return next((r for r in self.rows if all(r.key.get(k) == v for k, v in key.items())), None)


def group_means(tests: pa.Table, columns: list[str]) -> dict[tuple, dict[str, Any]]:
    """{group key: {"n", the indicator means, "success_rate", "escape_rate"}} over the tests."""
    if tests.num_rows == 0:
        return {}
    table = tests.append_column("success_i", tests["success"].cast(pa.int8())).append_column("escaped_i", tests["escaped"].cast(pa.int8()))
    aggregates = [(name, "mean") for name in INDICATORS] + [("success_i", "mean"), ("escaped_i", "mean"), ("test", "count")]
    grouped = table.group_by(columns).aggregate(aggregates).to_pylist()
    out = {}
    for g in grouped:
        key = tuple(g[c] for c in columns)
        out[key] = {"n": g["test_count"], "success_rate": g["success_i_mean"], "escape_rate": g["escaped_i_mean"]} | {name: g[f"{name}_mean"] for name in INDICATORS}
    return out


def build_table(tests: pa.Table, name: str, title: str, columns: list[str], expected: list[tuple], paper: dict[tuple, list[float]] | None = None) -> Table:
    """A table with one row per expected group; a group without tests is kept, with n = 0 and no values."""
    means = group_means(tests, columns)
    table = Table(name, title, columns)
    for key in expected + sorted(k for k in means if k not in expected):
        m = means.get(key)
        values = paper.get(key) if paper else None
        table.rows.append(
            Row(
                key=dict(zip(columns, key, strict=True)),
                n=m["n"] if m else 0,
                ours={i: (m[i] if m else None) for i in INDICATORS},
                paper=dict(zip(INDICATORS, values, strict=True)) if values else None,
                success_rate=m["success_rate"] if m else None,
                escape_rate=m["escape_rate"] if m else None,
            )
        )
    return table


def paper_tables(tests: pa.Table) -> list[Table]:
    """Tables 4–7 of the paper, and one table per factor combination."""
    p = paper_results()
    omega = tests.filter(pa.compute.equal(tests["input_type"], "Omega"))
    u = tests.filter(pa.compute.equal(tests["input_type"], "U"))
    return [
        build_table(tests, "table4", "Table 4 — by input type", ["input_type"], [(i,) for i in INPUTS], {(k,): v for k, v in p["table4_by_input"].items()}),
        build_table(omega, "table5", "Table 5 — input Ω, by cost", ["cost"], [(c,) for c in COSTS], {(k,): v for k, v in p["table5_omega_by_cost"].items()}),
        build_table(u, "table6", "Table 6 — input U, by cost", ["cost"], [(c,) for c in COSTS], {(k,): v for k, v in p["table6_u_by_cost"].items()}),
        build_table(tests, "table7", "Table 7 — by noise", ["noise"], [(n,) for n in NOISES], {(k,): v for k, v in p["table7_by_noise"].items()}),
        build_table(
            tests, "combinations", "Every factor combination", ["input_type", "cost", "noise", "delta"],
            [(i, c, n, d) for i in INPUTS for c in COSTS for n in NOISES for d in DELTAS],
        ),
    ]


@dataclass
class Claim:
    text: str
    supported: bool | None
    evidence: str

    def to_dict(self) -> dict[str, Any]:
        return {"claim": self.text, "supported": self.supported, "evidence": self.evidence}


def _values(table: Table, column: str, indicator: str) -> dict[str, float]:
    return {r.key[column]: value for r in table.rows if (value := r.ours[indicator]) is not None}


def _fmt(values: dict[str, float]) -> str:
    return ", ".join(f"{k} {v:.3g}" for k, v in values.items())


def check_claims(tables: list[Table]) -> list[Claim]:
    """Each claim of the paper (SPEC §5): supported, contradicted, or None where the store lacks the groups."""
    by_name = {t.name: t for t in tables}
    claims = []

    t4 = by_name["table4"]
    pairs = {i: _values(t4, "input_type", i) for i in INDICATORS}
    if all(len(v) == 2 for v in pairs.values()):
        ok = all(v["U"] < v["Omega"] for v in pairs.values())
        claims.append(Claim("U is better than Ω on every indicator (Table 4)", ok, "; ".join(f"{i}: {_fmt(v)}" for i, v in pairs.items())))
    else:
        claims.append(Claim("U is better than Ω on every indicator (Table 4)", None, "needs tests of both input types"))

    t6 = by_name["table6"]
    for indicators, text in ((("J_xy", "J_q", "J_qk"), "With U, c8 has the lowest J̄_xy, J̄_q and J̄_qk (Table 6)"),):
        claims.append(_lowest(t6, indicators, "c8", text))
    values = _values(t6, "cost", "J_a")
    if len(values) >= 3 and {"c3", "c8"} <= set(values):
        lowest_two = sorted(values, key=values.__getitem__)[:2]
        claims.append(Claim("With U, c3 and c8 have the lowest J̄_a (Table 6)", set(lowest_two) == {"c3", "c8"}, f"J_a: {_fmt(values)}"))
    else:
        claims.append(Claim("With U, c3 and c8 have the lowest J̄_a (Table 6)", None, "needs U tests of c3, c8 and another cost"))

    t5 = by_name["table5"]
    claims.append(_lowest(t5, ("J_q", "J_qk"), "c7", "With Ω, c7 has the lowest J̄_q and J̄_qk (Table 5)"))
    values = _values(t5, "cost", "J_a")
    if len(values) >= 2 and "c7" in values:
        claims.append(Claim("With Ω, c7 has the highest J̄_a (Table 5)", max(values, key=values.__getitem__) == "c7", f"J_a: {_fmt(values)}"))
    else:
        claims.append(Claim("With Ω, c7 has the highest J̄_a (Table 5)", None, "needs Ω tests of c7 and another cost"))

    t7 = by_name["table7"]
    pairs = {i: _values(t7, "noise", i) for i in INDICATORS}
    if all(len(v) == 2 for v in pairs.values()):
        ok = all(pairs[i]["gaussian"] < pairs[i]["ou"] for i in ("J_xy", "J_q", "J_qk"))
        claims.append(Claim("Gaussian noise beats OU on J̄_xy, J̄_q and J̄_qk (Table 7)", ok, "; ".join(f"{i}: {_fmt(pairs[i])}" for i in ("J_xy", "J_q", "J_qk"))))
        claims.append(Claim("OU noise has the lower J̄_a (Table 7)", pairs["J_a"]["ou"] < pairs["J_a"]["gaussian"], f"J_a: {_fmt(pairs['J_a'])}"))
    else:
        for text in ("Gaussian noise beats OU on J̄_xy, J̄_q and J̄_qk (Table 7)", "OU noise has the lower J̄_a (Table 7)"):
            claims.append(Claim(text, None, "needs tests of both noises"))
    return claims


def _lowest(table: Table, indicators: tuple[str, ...], cost: str, text: str) -> Claim:
    parts, ok = [], True
    for indicator in indicators:
        values = _values(table, "cost", indicator)
        if len(values) < 2 or cost not in values:
            return Claim(text, None, f"needs tests of {cost} and another cost")
        ok &= min(values, key=values.__getitem__) == cost
        parts.append(f"{indicator}: {_fmt(values)}")
    return Claim(text, ok, "; ".join(parts))
