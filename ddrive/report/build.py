"""``ddrive report``: the tables, claims and figures of a store, as Markdown, HTML and JSON."""

from __future__ import annotations

import base64
import html
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from ddrive.controllers import make_controller
from ddrive.env import RobotSpec
from ddrive.errors import CorruptArtifactError, NotFoundError
from ddrive.evaluate import INDICATORS, validate
from ddrive.inventory import verify_store
from ddrive.logs import mcap_log
from ddrive.report.dataset import load_episodes, load_tests, parse_where
from ddrive.report.tables import Claim, Table, check_claims, paper_tables
from ddrive.runs.record import RunRecord
from ddrive.store import Store, atomic_write_bytes

log = logging.getLogger("ddrive")

DEFAULT_FOCUS = {"input_type": "U", "cost": "c8", "noise": "gaussian", "delta": 0.8}
"""The configuration of Fig. 5–7 (the paper's)."""


@dataclass
class Report:
    tables: list[Table]
    claims: list[Claim]
    references: list[dict[str, Any]]
    figures: dict[str, Path]
    markdown: Path
    html: Path
    n_tests: int
    n_runs: int
    damaged: list[dict[str, str]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {
            "damaged": self.damaged,
            "tests": self.n_tests,
            "runs": self.n_runs,
            "tables": [t.to_dict() for t in self.tables],
            "claims": [c.to_dict() for c in self.claims],
            "references": self.references,
            "figures": {k: str(v) for k, v in self.figures.items()},
            "markdown": str(self.markdown),
            "html": str(self.html),
        }


def build_report(store: Store, out: Path, where_items: list[str] | None = None, focus: dict[str, Any] | None = None, controller: str = "aicardi") -> Report:
    """Read every validated run of the store (optionally filtered) and write the report into ``out``."""
    from ddrive.report.figures import draw_all

    where = parse_where(where_items or [])
    damaged = verify_store(store).problems
    for problem in damaged:
        log.warning("%s: %s (see ddrive store verify)", problem["file"], problem["problem"])
    tests = load_tests(store, where)
    if tests.num_rows == 0:
        raise NotFoundError(f"no validation tests in store {store.root} match --where {' '.join(where_items or [])}")
    episodes = load_episodes(store, where)
    tables = paper_tables(tests)
    claims = check_claims(tables)
    n_tests = int(pc.max(tests["test"]).as_py()) + 1 if tests.num_rows else 0
    references = reference_rows(tests, controller, n_tests)
    focus = focus or DEFAULT_FOCUS
    trajectories = {"label": _label(focus), "tests": focus_trajectories(store, tests, focus)}
    out.mkdir(parents=True, exist_ok=True)
    figures = draw_all(out, trajectories, episodes)
    n_runs = len(set(tests["run_id"].to_pylist()))
    meta = {"store": str(store.root), "where": where_items or [], "runs": n_runs, "tests": tests.num_rows, "focus": _label(focus)}
    markdown = out / "report.md"
    atomic_write_bytes(markdown, render_markdown(meta, tables, claims, references, figures, out).encode())
    page = out / "report.html"
    atomic_write_bytes(page, render_html(meta, tables, claims, references, figures).encode())
    return Report(tables, claims, references, figures, markdown, page, tests.num_rows, n_runs, damaged)


def _label(focus: dict[str, Any]) -> str:
    return ", ".join(f"{k.replace('_type', '')} {v}" for k, v in focus.items())


def reference_rows(tests: pa.Table, controller: str, n_tests: int) -> list[dict[str, Any]]:
    """The reference controller's indicators on the same start states, per input type and δ in the data."""
    rows: list[dict[str, Any]] = []
    if n_tests == 0:
        return rows
    combos = sorted(set(zip(tests["input_type"].to_pylist(), tests["delta"].to_pylist(), strict=True)))
    for input_type, delta in combos:
        validation = validate(make_controller(controller, input_type), RobotSpec(input_type, "c1", delta), n_tests)
        means = validation.means()
        rows.append({"controller": controller, "input_type": input_type, "delta": delta} | means)
    return rows


def focus_trajectories(store: Store, tests: pa.Table, focus: dict[str, Any]) -> list[dict[str, np.ndarray]]:
    """The validation trajectories of every run of the focus configuration, read from their MCAP logs."""
    mask = None
    for key, value in focus.items():
        term = pc.equal(tests[key], value)
        mask = term if mask is None else pc.and_(mask, term)
    run_ids = sorted(set(tests.filter(mask)["run_id"].to_pylist())) if mask is not None else []
    out = []
    for run_id in run_ids:
        folder = store.run_dir(run_id)
        try:
            data = RunRecord.read(folder).verified_bytes(folder, "eval/tests.mcap")
        except (CorruptArtifactError, NotFoundError) as error:
            log.warning("%s; its trajectories are left out of Fig. 5-7", error)
            continue
        per_test: dict[int, dict[str, list]] = {}
        for _topic, _, _, message in mcap_log.read_messages(data, topics=["/ddrive/step"]):
            t = per_test.setdefault(message["test"], {"x": [], "y": [], "theta": []})
            for key in ("x", "y", "theta"):
                t[key].append(message[key])
        out += [{k: np.array(v) for k, v in t.items()} for _, t in sorted(per_test.items())]
    return out


def _cell(value: float | None) -> str:
    return "—" if value is None else f"{value:.3g}"


def _rate(value: float | None) -> str:
    return "—" if value is None else f"{value:.0%}"


def _table_rows(table: Table) -> tuple[list[str], list[list[str]]]:
    header = [*table.columns, "tests"]
    for name in INDICATORS:
        header += [f"J̄_{name[2:]}", "paper", "ratio"] if table.name != "combinations" else [f"J̄_{name[2:]}"]
    header += ["success", "escaped"]
    rows = []
    for r in table.rows:
        cells = [str(r.key[c]) for c in table.columns] + [str(r.n) if r.n else "missing"]
        for name in INDICATORS:
            if table.name == "combinations":
                cells.append(_cell(r.ours[name]))
            else:
                cells += [_cell(r.ours[name]), _cell(r.paper[name]) if r.paper else "—", _cell(r.ratio[name])]
        cells += [_rate(r.success_rate), _rate(r.escape_rate)]
        rows.append(cells)
    return header, rows


def _reference_table(references: list[dict[str, Any]]) -> tuple[list[str], list[list[str]]]:
    header = ["controller", "input_type", "delta", "tests"] + [f"J̄_{n[2:]}" for n in INDICATORS] + ["success", "escaped"]
    rows = [[r["controller"], r["input_type"], str(r["delta"]), str(r["tests"])] + [_cell(r[f"mean_{n}"]) for n in INDICATORS] + [_rate(r["success_rate"]), _rate(r["escape_rate"])] for r in references]
    return header, rows


def _claim_mark(claim: Claim) -> str:
    return {True: "supported", False: "not supported", None: "not enough data"}[claim.supported]


def render_markdown(meta, tables, claims, references, figures, out: Path) -> str:
    lines = [
        "# ddrive report",
        "",
        f"Store `{meta['store']}`{' filtered by ' + ', '.join(meta['where']) if meta['where'] else ''}: {meta['runs']} runs, {meta['tests']} validation tests.",
        "Each cell is the mean over the tests of its group; `paper` is the paper's value and `ratio` ours / paper; a group without tests is `missing`.",
        "",
        "## The paper's claims",
        "",
    ]
    for claim in claims:
        lines.append(f"- **{_claim_mark(claim)}** — {claim.text}. {claim.evidence}")
    lines.append("")
    lines += ["## Reference controller (same start states, same limits)", ""]
    lines += _markdown_table(*_reference_table(references))
    for table in tables:
        lines += ["", f"## {table.title}", ""]
        lines += _markdown_table(*_table_rows(table))
    lines += ["", "## Figures", ""]
    for name, path in figures.items():
        lines.append(f"![{name}]({path.relative_to(out)})")
        lines.append("")
    return "\n".join(lines) + "\n"


def _markdown_table(header: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out


def render_html(meta, tables, claims, references, figures) -> str:
    """A self-contained page: inline CSS, images embedded as data URIs, no external references."""
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>ddrive report</title>",
        "<style>body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em}"
        "table{border-collapse:collapse;margin:1em 0;font-size:13px}td,th{border:1px solid #ccc;padding:3px 6px;text-align:right}"
        "th{background:#f3f3f3}.yes{color:#070}.no{color:#a00}.na{color:#777}img{max-width:100%}</style></head><body>",
        "<h1>ddrive report</h1>",
        f"<p>Store <code>{html.escape(meta['store'])}</code>: {meta['runs']} runs, {meta['tests']} validation tests. "
        "Each cell is the mean over the tests of its group; <em>paper</em> is the paper's value and <em>ratio</em> ours / paper.</p>",
        "<h2>The paper's claims</h2><ul>",
    ]
    for claim in claims:
        css = {True: "yes", False: "no", None: "na"}[claim.supported]
        parts.append(f"<li><b class='{css}'>{_claim_mark(claim)}</b> — {html.escape(claim.text)}. {html.escape(claim.evidence)}</li>")
    parts.append("</ul><h2>Reference controller (same start states, same limits)</h2>")
    parts.append(_html_table(*_reference_table(references)))
    for table in tables:
        parts.append(f"<h2>{html.escape(table.title)}</h2>")
        parts.append(_html_table(*_table_rows(table)))
    parts.append("<h2>Figures</h2>")
    for name, path in figures.items():
        data = base64.b64encode(path.read_bytes()).decode()
        parts.append(f"<p><img alt='{name}' src='data:image/png;base64,{data}'></p>")
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def _html_table(header: list[str], rows: list[list[str]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def report_json(report: Report) -> str:
    return json.dumps(report.to_dict(), allow_nan=False)
