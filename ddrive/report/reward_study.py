"""The reward study: which cost teaches parking best, judged with rliable's aggregates (``ddrive report --rewards``).

For every recipe of a store (a native run's recipe is labeled ``recipe@native``), every cost
with runs of every input type gets a score per run: the success rate from the run's held-out
``nominal`` scenario of ``ddrive eval --suite robustness`` (1,000 starts by default) where every
run of the recipe has one, else from its validation tests. With the runs as rows and the input
types as tasks (``ddrive.evaluate.stats``):

- the IQM and the mean of the runs' success, with stratified-bootstrap 95 % intervals;
- success pooled over every test, with Wilson's interval, and the IQM of the runs' J̄_xy and
  J̄_qk (lower is better), with the same intervals;
- P(A > B) for every pair of costs, with its interval, as the size of a difference;
- whether a difference is *resolved*: a paired t-test over the seeds both costs have (a seed's
  score averaged over the tasks; the two costs' runs of a seed share its random streams),
  Holm-corrected over the family of every pair of the section;
- a ranking by IQM, and the groups of costs whose order the corrected tests do not resolve.
"""

from __future__ import annotations

import json
import logging
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ddrive.errors import CorruptArtifactError, NotFoundError
from ddrive.report.recipe_study import recipe_label, validated_runs
from ddrive.runs.suite_runs import suite_file
from ddrive.store.files import Store, atomic_write_bytes, plain_numbers
from ddrive.store.record import RunRecord
from ddrive.store.sources import RunSource, as_source

log = logging.getLogger("ddrive")

SCENARIO = "nominal"
SUITE = "robustness"


@dataclass(frozen=True)
class RunScore:
    """What the study uses of one run."""

    recipe: str
    input_type: str
    cost: str
    seed: int
    success: float
    tests: int
    J_xy: float
    J_qk: float
    source: str
    """``suite`` (the held-out nominal scenario) or ``validation``."""


def run_scores(source: RunSource) -> list[RunScore]:
    """Every validated run's score; each recipe's runs from their suite tests if all of them have them."""
    found: list[tuple[str, dict, dict, dict | None]] = []
    for folder, record, evaluated in validated_runs(source):
        found.append((recipe_label(record, robot=False), record.config, evaluated, _nominal(source, folder, record)))
    if not found:
        raise NotFoundError(f"no validated runs in {source.label}")
    with_suite = {label for label, *_ in found} - {label for label, _, _, nominal in found if nominal is None}
    scores = []
    for label, c, evaluated, nominal in found:
        chosen = nominal if label in with_suite and nominal is not None else evaluated
        scores.append(RunScore(
            label, c["input_type"], c["cost"], int(c["seed"]), float(chosen["success_rate"]), int(chosen["tests"]),
            float(chosen["mean_J_xy"]), float(chosen["mean_J_qk"]), "suite" if chosen is nominal else "validation",
        ))
    return scores


def _nominal(source: RunSource, folder: Path, record: RunRecord) -> dict[str, float] | None:
    """The run's success rate, tests and mean J_xy and J_qk on the suite's nominal scenario, from
    its tests; None if it has no such suite table (a damaged one is reported)."""
    if suite_file(SUITE) not in record.artifacts:
        return None
    try:
        table = source.table(folder, record, suite_file(SUITE), ["scenario", "success", "J_xy", "J_qk"])
        keep = np.asarray(table["scenario"].to_numpy(zero_copy_only=False)) == SCENARIO
        success = np.asarray(table["success"].to_numpy(zero_copy_only=False), dtype=bool)[keep]
        costs = {name: np.asarray(table[name].to_numpy(zero_copy_only=False), dtype=float)[keep] for name in ("J_xy", "J_qk")}
    except (CorruptArtifactError, NotFoundError, ValueError, TypeError) as error:
        log.warning("%s; the run is scored on its validation tests", error)
        return None
    if not keep.any():
        return None
    return {"success_rate": float(success.mean()), "tests": int(keep.sum()), "mean_J_xy": float(costs["J_xy"].mean()), "mean_J_qk": float(costs["J_qk"].mean())}


def score_matrix(scores: list[RunScore], cost: str, tasks: list[str], field: str = "success") -> np.ndarray:
    """[runs, tasks] of one cost: the seeds every task has, in seed order."""
    by_task = {t: {s.seed: s for s in scores if s.cost == cost and s.input_type == t} for t in tasks}
    seeds = sorted(set.intersection(*(set(v) for v in by_task.values())))
    return np.array([[getattr(by_task[t][seed], field) for t in tasks] for seed in seeds], dtype=float).reshape(len(seeds), len(tasks))


def study(scores: list[RunScore]) -> list[dict[str, Any]]:
    """Per recipe: one section over every input type, then one per input type alone."""
    sections = []
    for recipe in sorted({s.recipe for s in scores}):
        mine = [s for s in scores if s.recipe == recipe]
        tasks = sorted({s.input_type for s in mine})
        sections.append(_section(recipe, recipe, mine))
        if len(tasks) > 1:
            sections += [_section(f"{recipe}, {task} only", recipe, [s for s in mine if s.input_type == task]) for task in tasks]
    return sections


def _section(title: str, recipe: str, mine: list[RunScore]) -> dict[str, Any]:
    """Every cost's aggregates over the runs ``mine``, the pairwise P(A > B), the ranking."""
    from ddrive.evaluate.stats import holm, iqm, mean_score, paired_difference, probability_of_improvement, rate_with_interval, stratified_bootstrap_interval

    tasks = sorted({s.input_type for s in mine})
    costs = sorted(c for c in {s.cost for s in mine} if all(any(s.cost == c and s.input_type == t for s in mine) for t in tasks))
    matrices = {c: score_matrix(mine, c, tasks) for c in costs}
    costs = [c for c in costs if len(matrices[c])]
    rows: list[dict[str, Any]] = []
    for cost in costs:
        m = matrices[cost]
        point, interval = stratified_bootstrap_interval(iqm, m)
        mean, mean_interval = stratified_bootstrap_interval(mean_score, m)
        runs = [s for s in mine if s.cost == cost]
        flags = np.concatenate([np.r_[np.ones(round(s.success * s.tests)), np.zeros(s.tests - round(s.success * s.tests))] for s in runs])
        pooled, pooled_interval = rate_with_interval(flags.astype(bool))
        per_task = {t: [float(x) for x in m[:, i]] for i, t in enumerate(tasks)}
        rows.append({
            "cost": cost, "seeds": int(m.shape[0]), "tests_per_run": int(np.median([s.tests for s in runs])),
            "iqm": point, "iqm_ci95": list(interval), "mean": mean, "mean_ci95": list(mean_interval),
            "pooled": pooled, "pooled_ci95": list(pooled_interval), "per_task": per_task,
        })
        for name in ("J_xy", "J_qk"):  # lower is better
            value, band = stratified_bootstrap_interval(iqm, score_matrix(mine, cost, tasks, name))
            rows[-1] |= {f"iqm_{name}": value, f"iqm_{name}_ci95": list(band)}
    rows.sort(key=lambda r: (-float(r["iqm"]), -float(r["mean"]), float(r["iqm_J_xy"])))
    order: list[str] = [str(r["cost"]) for r in rows]
    by_seed = {c: _seed_scores(mine, c, tasks) for c in order}
    family = [(a, b) for i, a in enumerate(order) for b in order[i + 1 :]]
    tests = {(a, b): paired_difference(by_seed[a], by_seed[b]) for a, b in family}
    adjusted = dict(zip(family, holm([tests[f].p_value for f in family]), strict=True))
    pairs = {}
    for a in order:
        for b in order:
            if a != b:
                p, (lo, hi) = stratified_bootstrap_interval(probability_of_improvement, matrices[a], matrices[b])
                key = (a, b) if (a, b) in tests else (b, a)
                sign = 1.0 if key == (a, b) else -1.0
                p_holm = float(adjusted[key])
                pairs[f"{a}>{b}"] = {
                    "p": p, "ci95": [lo, hi], "difference": sign * tests[key].difference, "seeds": tests[key].units[0],
                    "p_value": tests[key].p_value, "p_holm": p_holm, "resolved": bool(np.isfinite(p_holm) and p_holm < 0.05),
                }
    sources = sorted({s.source for s in mine})
    return {
        "title": title, "recipe": recipe, "tasks": tasks, "score_source": sources, "rows": rows, "pairs": pairs, "family": len(family),
        "tiers": tiers(order, pairs),
    }


def _seed_scores(scores: list[RunScore], cost: str, tasks: list[str]) -> dict[int, float]:
    """Each seed's success of ``cost``, averaged over the tasks, for the seeds every task has."""
    by_task = {t: {s.seed: s.success for s in scores if s.cost == cost and s.input_type == t} for t in tasks}
    seeds = sorted(set.intersection(*(set(v) for v in by_task.values())))
    return {seed: float(np.mean([by_task[t][seed] for t in tasks])) for seed in seeds}


def tiers(order: list[str], pairs: dict[str, dict]) -> list[list[str]]:
    """The ranking cut where the corrected tests resolve it: a new tier starts at the first cost
    that every cost of the current tier beats, resolved after Holm's correction; and tiers merge
    until every cost of an earlier tier beats every cost of a later one, so that no cut claims an
    order the tests did not resolve."""

    def beats(a: str, b: str) -> bool:
        return bool(pairs[f"{a}>{b}"]["resolved"] and pairs[f"{a}>{b}"]["difference"] > 0)

    out: list[list[str]] = []
    for cost in order:
        if out and all(beats(a, cost) for a in out[-1]):
            out.append([cost])
        elif out:
            out[-1].append(cost)
        else:
            out.append([cost])
        while len(out) > 1 and not all(beats(a, b) for earlier in out[:-1] for a in earlier for b in out[-1]):
            out[-2:] = [out[-2] + out[-1]]
    return out


def build_reward_report(store: Store | RunSource, out: Path, rebuild: str | None = None) -> dict[str, Any]:
    """Write rewards.md, rewards.json and one figure per recipe into ``out``; return the study.
    ``rebuild``: the command the page names to rebuild it (default: from the store)."""
    source = as_source(store)
    sections = study(run_scores(source))
    out.mkdir(parents=True, exist_ok=True)
    figures = {s["title"]: _figure(s, out) for s in sections}
    result = {"sections": sections}
    atomic_write_bytes(out / "rewards.json", (json.dumps(plain_numbers(result), indent=1, allow_nan=False) + "\n").encode())
    command = rebuild or f"ddrive report --rewards --store {source.label} --out {out}"
    atomic_write_bytes(out / "rewards.md", _markdown(sections, figures, source.label, command).encode())
    return result


def _figure(section: dict[str, Any], out: Path) -> Path:
    from ddrive.report.figures import pyplot, save_figure

    plt = pyplot()
    rows = section["rows"]
    fig, ax = plt.subplots(figsize=(6, 0.45 * len(rows) + 1.2), dpi=110)
    y = np.arange(len(rows))[::-1]
    for yi, row in zip(y, rows, strict=True):
        lo, hi = row["iqm_ci95"]
        ax.plot([lo, hi], [yi, yi], color="tab:blue", lw=6, alpha=0.35, solid_capstyle="butt")
        ax.plot([row["iqm"]], [yi], "o", color="tab:blue")
    ax.set_yticks(y, [r["cost"] for r in rows])
    ax.set_xlim(-0.02, 1.02)
    ax.set_xlabel("IQM of the runs' success (95 % stratified-bootstrap interval)")
    ax.set_title(f"{section['recipe']}: {' and '.join(section['tasks'])}, {rows[0]['seeds'] if rows else 0} seeds")
    slug = re.sub(r"[^A-Za-z0-9]+", "_", section["title"]).strip("_")
    return save_figure(fig, out / f"rewards-{slug}.png", dpi=None)


def _pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def _markdown(sections: list[dict[str, Any]], figures: dict[str, Path], label: str, command: str) -> str:
    lines = ["# Reward study", "", f"From `{label}`; regenerate with `{command}`.", ""]
    for s in sections:
        source = "the held-out nominal scenario of `ddrive eval --suite robustness`" if s["score_source"] == ["suite"] else "the validation tests"
        lines += [f"## {s['title']}", "", f"Each run's score is its success rate on {source}; tasks: {', '.join(s['tasks'])}.", ""]
        lines += ["| rank | cost | seeds | IQM of success | mean of success | success, all tests | " + " | ".join(f"{t} per seed" for t in s["tasks"]) + " | IQM J̄_xy | IQM J̄_qk |",
                  "|---:|---|---:|---|---|---|" + "---|" * len(s["tasks"]) + "---:|---:|"]
        for rank, r in enumerate(s["rows"], 1):
            per_task = " | ".join(" ".join(f"{100 * x:.0f}" for x in r["per_task"][t]) for t in s["tasks"])
            lines.append(
                f"| {rank} | {r['cost']} | {r['seeds']} | {_pct(r['iqm'])} [{_pct(r['iqm_ci95'][0])}, {_pct(r['iqm_ci95'][1])}] | "
                f"{_pct(r['mean'])} [{_pct(r['mean_ci95'][0])}, {_pct(r['mean_ci95'][1])}] | "
                f"{_pct(r['pooled'])} [{_pct(r['pooled_ci95'][0])}, {_pct(r['pooled_ci95'][1])}] | {per_task} | "
                f"{r['iqm_J_xy']:.3f} [{r['iqm_J_xy_ci95'][0]:.3f}, {r['iqm_J_xy_ci95'][1]:.3f}] | {r['iqm_J_qk']:.0f} [{r['iqm_J_qk_ci95'][0]:.0f}, {r['iqm_J_qk_ci95'][1]:.0f}] |"
            )
        order = [r["cost"] for r in s["rows"]]
        lines += ["", f"P(row beats column), stratified-bootstrap 95 % interval; **bold** where the difference is resolved: a paired t-test over "
                  f"seeds, Holm-corrected over the family of the section's {s['family']} pairs:", "",
                  "| | " + " | ".join(order) + " |", "|---|" + "---|" * len(order)]
        for a in order:
            cells = []
            for b in order:
                if a == b:
                    cells.append("—")
                    continue
                pair = s["pairs"][f"{a}>{b}"]
                text = f"{pair['p']:.2f} [{pair['ci95'][0]:.2f}, {pair['ci95'][1]:.2f}]"
                cells.append(f"**{text}**" if pair["resolved"] else text)
            lines.append(f"| {a} | " + " | ".join(cells) + " |")
        tiers_text = " > ".join("{" + ", ".join(t) + "}" if len(t) > 1 else t[0] for t in s["tiers"])
        lines += ["", f"Ranking, cut only where every cost of a tier beats the next cost, resolved after the correction: {tiers_text}.", ""]
        if s["title"] in figures:
            lines += [f"![IQM of success per cost, {s['title']}]({figures[s['title']].name})", ""]
    return "\n".join(lines)
