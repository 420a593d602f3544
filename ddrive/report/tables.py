"""Grouped means of the indicators beside the paper's values, with 95 % intervals, and the paper's
claims decided by the intervals of the differences they are about (``ddrive.stats``)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

import numpy as np
import pyarrow as pa

from ddrive.evaluate import INDICATORS
from ddrive.stats import CONTRADICTED, INCONCLUSIVE, SUPPORTED, combine, difference_interval, mean_with_interval, rate_with_interval, verdict

COSTS = [f"c{i}" for i in range(1, 9)]
INPUTS = ["U", "Omega"]
NOISES = ["gaussian", "ou"]
DELTAS = [0.8, 1.0, 1.2]
NOT_ENOUGH = "not enough data"


def paper_results() -> dict[str, Any]:
    """The paper's Tables 4–7, shipped with the package."""
    return json.loads(resources.files("ddrive.data").joinpath("paper_results.json").read_text())


class StoreTests:
    """The validation tests of a store as NumPy columns, to group and to resample by run."""

    def __init__(self, table: pa.Table, steps: dict[str, int] | None = None) -> None:
        self.columns = {name: np.asarray(table[name].to_numpy(zero_copy_only=False)) for name in table.column_names}
        self.n = table.num_rows
        self.steps = steps or {}
        """Training transitions of each run id (from the run records)."""

    def mask(self, **where: Any) -> np.ndarray:
        keep = np.ones(self.n, dtype=bool)
        for key, value in where.items():
            keep &= self.columns[key] == value
        return keep

    def per_run(self, mask: np.ndarray, column: str) -> list[np.ndarray]:
        """The values of ``column`` in ``mask``, one array per run: what the bootstrap resamples."""
        runs = self.columns["run_id"][mask]
        values = self.columns[column][mask].astype(float)
        return [values[runs == run] for run in dict.fromkeys(runs.tolist())]


@dataclass
class Row:
    """One group: its key, what it rests on, our means with intervals, the paper's values and the rates."""

    key: dict[str, Any]
    n: int
    """Tests."""
    ours: dict[str, float | None]
    paper: dict[str, float] | None = None
    success_rate: float | None = None
    escape_rate: float | None = None
    ours_ci: dict[str, tuple[float, float] | None] = field(default_factory=dict)
    success_ci: tuple[float, float] | None = None
    escape_ci: tuple[float, float] | None = None
    runs: int = 0
    seeds: int = 0
    steps: list[int] = field(default_factory=list)
    """The distinct training budgets (transitions) of the group's runs."""

    @property
    def ratio(self) -> dict[str, float | None]:
        if self.paper is None:
            return {name: None for name in INDICATORS}
        paper = self.paper
        return {name: (ours / paper[name] if (ours := self.ours[name]) is not None else None) for name in INDICATORS}

    def to_dict(self) -> dict[str, Any]:
        return {
            "key": self.key, "n": self.n, "runs": self.runs, "seeds": self.seeds, "steps": self.steps,
            "ours": self.ours, "ours_ci95": self.ours_ci, "paper": self.paper, "ratio": self.ratio,
            "success_rate": self.success_rate, "success_ci95": self.success_ci, "escape_rate": self.escape_rate, "escape_ci95": self.escape_ci,
        }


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


def group_row(tests: StoreTests, key: dict[str, Any], paper: list[float] | None = None) -> Row:
    """The row of the tests that match ``key``; a group without tests has n = 0 and no values."""
    mask = tests.mask(**key)
    row = Row(key=key, n=int(mask.sum()), ours={i: None for i in INDICATORS}, paper=dict(zip(INDICATORS, paper, strict=True)) if paper else None)
    if row.n == 0:
        return row
    for name in INDICATORS:
        mean, interval = mean_with_interval(tests.per_run(mask, name))
        row.ours[name], row.ours_ci[name] = mean, interval
    row.success_rate, row.success_ci = rate_with_interval(tests.columns["success"][mask])
    row.escape_rate, row.escape_ci = rate_with_interval(tests.columns["escaped"][mask])
    run_ids = set(tests.columns["run_id"][mask].tolist())
    row.runs, row.seeds = len(run_ids), len(set(tests.columns["seed"][mask].tolist()))
    row.steps = sorted({tests.steps[r] for r in run_ids if r in tests.steps})
    return row


def build_table(tests: StoreTests, name: str, title: str, columns: list[str], expected: list[tuple], paper: dict[tuple, list[float]] | None = None) -> Table:
    """One row per expected group (kept even without tests), then any other group in the data."""
    present = sorted(set(zip(*(tests.columns[c].tolist() for c in columns), strict=True))) if tests.n else []
    table = Table(name, title, columns)
    for key in expected + [k for k in present if k not in expected]:
        table.rows.append(group_row(tests, dict(zip(columns, key, strict=True)), (paper or {}).get(key)))
    return table


def paper_tables(tests: StoreTests) -> list[Table]:
    """Tables 4–7 of the paper, and one table per factor combination."""
    p = paper_results()
    omega = _subset(tests, input_type="Omega")
    u = _subset(tests, input_type="U")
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


def _subset(tests: StoreTests, **where: Any) -> StoreTests:
    subset = StoreTests.__new__(StoreTests)
    keep = tests.mask(**where)
    subset.columns = {k: v[keep] for k, v in tests.columns.items()}
    subset.n, subset.steps = int(keep.sum()), tests.steps
    return subset


# --- the paper's claims ---------------------------------------------------------------------------


@dataclass
class Claim:
    text: str
    verdict: str
    """supported, contradicted or inconclusive (95 % intervals of the differences), or not enough data."""
    evidence: str
    comparisons: list[dict[str, Any]] = field(default_factory=list)

    @property
    def supported(self) -> bool | None:
        """True, False (contradicted), or None (inconclusive or not enough data)."""
        return {SUPPORTED: True, CONTRADICTED: False}.get(self.verdict)

    def to_dict(self) -> dict[str, Any]:
        return {"claim": self.text, "verdict": self.verdict, "supported": self.supported, "evidence": self.evidence, "comparisons": self.comparisons}


def _compare(tests: StoreTests, indicator: str, better: dict[str, Any], worse: dict[str, Any], expect_lower: bool = True) -> dict[str, Any] | None:
    """One difference a claim rests on: mean(better) − mean(worse) of ``indicator``, its interval, its verdict."""
    a, b = tests.per_run(tests.mask(**better), indicator), tests.per_run(tests.mask(**worse), indicator)
    if not a or not b:
        return None
    difference, interval = difference_interval(a, b)
    return {
        "indicator": indicator, "group": better, "other": worse, "difference": difference, "ci95": list(interval),
        "verdict": verdict(interval, expect_negative=expect_lower), "expect_lower": expect_lower,
    }


def _claim(text: str, comparisons: Sequence[dict[str, Any] | None], needs: str) -> Claim:
    if not comparisons or any(c is None for c in comparisons):
        return Claim(text, NOT_ENOUGH, f"needs {needs}")
    found = [c for c in comparisons if c is not None]
    outcome = combine([c["verdict"] for c in found])
    # the evidence: each indicator's least favourable comparison (the one nearest to failing)
    shown: dict[str, tuple[tuple[int, float], dict[str, Any]]] = {}
    for c in found:
        sign = 1 if c["verdict"] != CONTRADICTED else 2
        score = (sign, c["ci95"][1] if c["expect_lower"] else -c["ci95"][0])  # the interval's end nearest the wrong side
        if c["indicator"] not in shown or score > shown[c["indicator"]][0]:
            shown[c["indicator"]] = (score, c)
    parts = [f"{i}: {_label(c['group'])} − {_label(c['other'])} = {c['difference']:.3g} [{c['ci95'][0]:.3g}, {c['ci95'][1]:.3g}] ({c['verdict']})" for i, (_, c) in shown.items()]
    return Claim(text, outcome, "; ".join(parts), found)


def _label(group: dict[str, Any]) -> str:
    return "/".join(str(v) for v in group.values())


def _against_others(tests: StoreTests, base: dict[str, Any], column: str, winners: Sequence[str], indicators: Sequence[str], expect_lower: bool = True) -> list[dict[str, Any] | None]:
    """Each winner against every other value of ``column`` present in the tests, for each indicator."""
    values = sorted(set(tests.columns[column][tests.mask(**base)].tolist())) if tests.n else []
    others = [v for v in values if v not in winners]
    if not others or any(w not in values for w in winners):
        return [None]
    return [_compare(tests, i, base | {column: w}, base | {column: o}, expect_lower) for i in indicators for w in winners for o in others]


def check_claims(tests: StoreTests) -> list[Claim]:
    """Each claim of the paper (SPEC §5), decided by the 95 % intervals of the differences it is about."""
    on_all = ("J_xy", "J_q", "J_qk", "J_a")
    return [
        _claim("U is better than Ω on every indicator (Table 4)", [_compare(tests, i, {"input_type": "U"}, {"input_type": "Omega"}) for i in on_all], "tests of both input types"),
        _claim("With U, c8 has the lowest J̄_xy, J̄_q and J̄_qk (Table 6)", _against_others(tests, {"input_type": "U"}, "cost", ["c8"], ("J_xy", "J_q", "J_qk")), "U tests of c8 and another cost"),
        _claim("With U, c3 and c8 have the lowest J̄_a (Table 6)", _against_others(tests, {"input_type": "U"}, "cost", ["c3", "c8"], ("J_a",)), "U tests of c3, c8 and another cost"),
        _claim("With Ω, c7 has the lowest J̄_q and J̄_qk (Table 5)", _against_others(tests, {"input_type": "Omega"}, "cost", ["c7"], ("J_q", "J_qk")), "Ω tests of c7 and another cost"),
        _claim("With Ω, c7 has the highest J̄_a (Table 5)", _against_others(tests, {"input_type": "Omega"}, "cost", ["c7"], ("J_a",), expect_lower=False), "Ω tests of c7 and another cost"),
        _claim("Gaussian noise beats OU on J̄_xy, J̄_q and J̄_qk (Table 7)", [_compare(tests, i, {"noise": "gaussian"}, {"noise": "ou"}) for i in ("J_xy", "J_q", "J_qk")], "tests of both noises"),
        _claim("OU noise has the lower J̄_a (Table 7)", [_compare(tests, "J_a", {"noise": "ou"}, {"noise": "gaussian"})], "tests of both noises"),
    ]


VERDICTS = (SUPPORTED, CONTRADICTED, INCONCLUSIVE, NOT_ENOUGH)
