"""A recipe judged on what took no part in choosing it (``ddrive report --held-out``, ``--from``).

The recipe was chosen on training seeds 0–3 and on the robustness suite's default start states.
This report judges it on other training seeds and on a suite seed of its own (``ddrive eval
--suite robustness --suite-seed N``), on every engine the store trained it with, beside the
reference controller on the same held-out starts. It is built in two steps, so that anyone can
rebuild it from the committed tables alone:

1. ``export_tables``: the store's tests become ``tables/`` (Parquet, zstd, the indicators only:
   one row per test of every run and of the controller) and ``tables/manifest.json``;
2. ``build_from``: ``report.md`` and ``report.json`` from those tables, nothing else, byte for byte
   the same on every machine (``ddrive report --from FOLDER``).

Every figure rests on the seed as the unit (``ddrive.evaluate.stats``): success is the mean of
the seeds' rates with a t-interval over seeds, beside Wilson's interval over the pooled tests as
the test noise alone. A target is *met* when the mean reaches it and *shown* when the interval's
lower end does. The engines are compared seed by seed (their runs of a seed share its random
streams), Holm-corrected over every scenario and input.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np

from ddrive.errors import ConfigError, CorruptArtifactError, NotFoundError, choice_error
from ddrive.evaluate.controllers import CONTROLLERS
from ddrive.evaluate.indicators import INDICATORS
from ddrive.evaluate.stats import NON_NEGATIVE, holm, paired_difference, rate_interval, unit_interval, wilson_interval
from ddrive.evaluate.suites import MAX_SUITE_SEED, SUITE_SEED, scenarios, suite_key
from ddrive.learn.engines import ENGINES
from ddrive.store.artifacts import TESTS_PARQUET, read_table, table_from_bytes
from ddrive.store.files import Store, atomic_write_bytes, plain_numbers
from ddrive.store.sources import manifest_of, plain_command
from ddrive.store.untrusted import check_inside, read_json, read_regular

SUITE = "robustness"
TARGETS = {"nominal": 0.99}
"""Each scenario's success target; the others' is DEFAULT_TARGET (docs/results/robust-recipe)."""
DEFAULT_TARGET = 0.95
FORMAT = "ddrive-held-out/1"
TABLES = ("suite-tests.parquet", "validation-tests.parquet")
COLUMNS = ("kind", "label", "engine", "input_type", "delta", "seed", "scenario", "test", "success", "escaped", *INDICATORS)
MAX_MANIFEST_BYTES = 1 << 20
MAX_TABLE_FILE_BYTES = 256 << 20
SELECTION_SEEDS = range(4)
"""The training seeds the recipes were chosen on (docs/results/robust-recipe): never held out."""
LABEL = re.compile(r"[a-z0-9][a-z0-9+_-]{0,199}")
"""A recipe's canonical name or a controller's, as the tables may hold it."""
MAX_TESTS = 100_000


def target_of(scenario: str) -> float:
    return TARGETS.get(scenario, DEFAULT_TARGET)


# --- 1. the tables, from a store ------------------------------------------------------------------


def export_tables(store: Store, out: Path, suite_seed: int, commands: list[str], controller: str = "aicardi") -> Path:
    """Write ``out/tables``: every validated run's held-out suite tests (suite seed ``suite_seed``) and
    validation tests, and the controller's on the same starts; returns the tables' folder."""
    import pyarrow as pa

    from ddrive.evaluate.controllers import make_controller
    from ddrive.evaluate.indicators import validate
    from ddrive.evaluate.suites import run_scenario
    from ddrive.learn.recipes import canonical_name
    from ddrive.report.recipe_study import validated_runs
    from ddrive.runs.suite_runs import suite_file
    from ddrive.sim.env import RobotSpec
    from ddrive.sim.model import ROBOT_PRESETS, InputType

    if suite_seed == SUITE_SEED:
        raise ConfigError(f"--suite-seed {SUITE_SEED} is the seed the recipes were chosen on; a held-out report needs another")
    if controller not in CONTROLLERS:
        raise choice_error("controller", controller, list(CONTROLLERS))
    key = suite_key(SUITE, suite_seed)
    suite_rows: list[dict[str, Any]] = []
    validation_rows: list[dict[str, Any]] = []
    robots: set[tuple[str, float, str]] = set()
    n_tests = 0
    for folder, record, _ in validated_runs(store):
        if key not in record.suites:
            continue
        c = record.config
        if int(c["seed"]) in SELECTION_SEEDS:
            raise ConfigError(f"run {record.run_id} has training seed {c['seed']}, one of the seeds 0–3 the recipes were chosen on; a held-out report takes other seeds only")
        base = {"kind": "learned", "label": canonical_name(record.recipe), "engine": record.engine, "input_type": c["input_type"], "delta": float(c["delta"]), "seed": int(c["seed"])}
        suite = read_table(folder, record, suite_file(SUITE, suite_seed), ["scenario", "test", "success", "escaped", *INDICATORS])
        suite_rows += _rows(suite, base)
        validation_rows += _rows(read_table(folder, record, TESTS_PARQUET, ["test", "success", "escaped", *INDICATORS]), base | {"scenario": "validation"})
        robots.add((c["input_type"], float(c["delta"]), c.get("robot_preset", "paper")))
        n_tests = max(n_tests, int(record.suites[key]["tests_per_scenario"]))
    if not suite_rows:
        raise NotFoundError(f"no validated run of store {store.root} has the {SUITE} suite at suite seed {suite_seed}; run ddrive eval --suite {SUITE} --suite-seed {suite_seed} first")
    labels, deltas, presets = {r["label"] for r in suite_rows}, {r["delta"] for r in suite_rows}, {robot for _, _, robot in robots}
    if len(labels) > 1 or len(deltas) > 1 or len(presets) > 1:
        raise ConfigError(
            f"a held-out report judges one recipe at one δ on one robot; the store's runs with this suite have recipes {sorted(labels)}, "
            f"δ {sorted(deltas)} and robots {sorted(presets)}: use a store of one recipe"
        )
    n_validation = max(r["test"] for r in validation_rows) + 1
    for input_type, delta, robot in sorted(robots):
        kind, params = InputType.parse(input_type), ROBOT_PRESETS[robot]
        policy, spec = make_controller(controller, kind, params), RobotSpec(kind, "c1", delta)
        base = {"kind": "controller", "label": controller, "engine": "", "input_type": input_type, "delta": delta, "seed": -1}
        for scenario in scenarios(SUITE):
            _, (validation,) = run_scenario(policy, scenario, [spec], n_tests, 1, params, suite_seed)
            suite_rows += _validation_rows(validation, base | {"scenario": scenario.name})
        validation_rows += _validation_rows(validate(policy, spec, n_validation, params), base | {"scenario": "validation"})
    out.mkdir(parents=True, exist_ok=True)
    tables = check_inside(out, out / "tables")
    if tables.is_symlink():  # a planted link is refused, not written through
        raise CorruptArtifactError(f"{tables} is a symbolic link; ddrive never writes through one")
    tables.mkdir(exist_ok=True)
    for name, rows in zip(TABLES, (suite_rows, validation_rows), strict=True):
        atomic_write_bytes(tables / name, _parquet(pa, rows), root=out)  # never through a link below the output folder
    manifest = {"format": FORMAT, "suite": SUITE, "suite_seed": suite_seed, "tests_per_scenario": n_tests, "controller": controller, "robot": presets.pop(), "commands": commands}
    atomic_write_bytes(tables / "manifest.json", (json.dumps(manifest, indent=1, sort_keys=True) + "\n").encode(), root=out)
    return tables


def _rows(table: Any, base: dict[str, Any]) -> list[dict[str, Any]]:
    columns = {name: table[name].to_pylist() for name in ("test", "success", "escaped", *INDICATORS) if name in table.column_names}
    scenario = table["scenario"].to_pylist() if "scenario" in table.column_names else None
    return [
        base | ({"scenario": scenario[i]} if scenario is not None else {}) | {name: values[i] for name, values in columns.items()}
        for i in range(table.num_rows)
    ]


def _validation_rows(validation: Any, base: dict[str, Any]) -> list[dict[str, Any]]:
    rows = validation.rows()
    return [base | {"test": int(r["test"]), "success": bool(r["success"]), "escaped": bool(r["escaped"])} | {n: float(r[n]) for n in INDICATORS} for r in rows]


def _parquet(pa: Any, rows: list[dict[str, Any]]) -> bytes:
    """The rows as a zstd Parquet table with fixed column types, in a fixed order."""
    import io

    import pyarrow.parquet as pq

    rows = sorted(rows, key=lambda r: (r["kind"], r["label"], r["engine"], r["input_type"], r["delta"], r["seed"], r["scenario"], r["test"]))
    types = {"kind": pa.string(), "label": pa.string(), "engine": pa.string(), "input_type": pa.string(), "delta": pa.float64(), "seed": pa.int64(),
             "scenario": pa.string(), "test": pa.int64(), "success": pa.bool_(), "escaped": pa.bool_()} | {n: pa.float64() for n in INDICATORS}
    table = pa.table({name: pa.array([r[name] for r in rows], type=types[name]) for name in COLUMNS})
    sink = io.BytesIO()
    pq.write_table(table, sink, compression="zstd")
    return sink.getvalue()


# --- 2. the report, from the tables alone ----------------------------------------------------------


def read_tables(folder: Path) -> tuple[dict[str, Any], dict[str, dict[str, np.ndarray]]]:
    """The manifest and the two tables of ``folder/tables`` as NumPy columns. Every file is
    untrusted input: bounded reads, strict JSON, Parquet footers checked before reading, the
    exact column types, no nulls, and every text one of the values ddrive writes."""
    tables = folder / "tables"
    manifest = _manifest(tables / "manifest.json")
    data = {}
    for name in TABLES:
        try:
            raw = read_regular(tables / name, MAX_TABLE_FILE_BYTES)
        except FileNotFoundError:
            raise NotFoundError(f"{tables / name} does not exist") from None
        data[name] = _columns(table_from_bytes(raw, tables / name, COLUMNS), tables / name, validation=name.startswith("validation"))
    suite, validation = data["suite-tests.parquet"], data["validation-tests.parquet"]
    if not (suite["kind"] == "learned").any():
        raise CorruptArtifactError(f"{tables / 'suite-tests.parquet'} holds no learned policy's tests")
    learned = [(set(t["label"][t["kind"] == "learned"].tolist()), set(t["delta"][t["kind"] == "learned"].tolist())) for t in (suite, validation)]
    controllers = set(suite["label"][suite["kind"] == "controller"].tolist()) | set(validation["label"][validation["kind"] == "controller"].tolist())
    if (validation["kind"] == "learned").any() and learned[0] != learned[1] or not controllers <= {manifest["controller"]}:
        raise CorruptArtifactError(f"{tables}: the two tables are of different recipes, δ or controllers, or of another controller than the manifest's")
    return manifest, data


def is_held_out(folder: Path) -> bool:
    """Whether ``folder/tables`` is a held-out report's (else another report's, or nothing)."""
    try:
        manifest = read_json(folder / "tables" / "manifest.json", MAX_MANIFEST_BYTES)
    except FileNotFoundError:
        raise NotFoundError(f"{folder / 'tables' / 'manifest.json'} does not exist: not a folder of committed tables (ddrive report --tables or --held-out writes one)") from None
    return isinstance(manifest, dict) and manifest.get("format") == FORMAT


def _manifest(path: Path) -> dict[str, Any]:
    manifest = manifest_of(path, FORMAT, "a held-out report's manifest")
    seed, tests = manifest.get("suite_seed"), manifest.get("tests_per_scenario")
    commands = manifest.get("commands")
    problems = [
        (not _whole(seed, 0, MAX_SUITE_SEED) or seed == SUITE_SEED, "suite_seed: a whole number, not the default suite seed"),
        (not _whole(tests, 1, MAX_TESTS), f"tests_per_scenario: a whole number from 1 to {MAX_TESTS:,}"),
        (not isinstance(manifest.get("controller"), str) or manifest["controller"] not in CONTROLLERS, f"controller: one of {sorted(CONTROLLERS)}"),
        (not isinstance(manifest.get("robot", "paper"), str) or not LABEL.fullmatch(manifest.get("robot", "paper")), "robot: a preset's name"),
        (not isinstance(commands, list) or len(commands) > 20 or not all(plain_command(c) for c in commands), "commands: up to 20 plain command lines"),
    ]
    bad = [what for failed, what in problems if failed]
    if bad:
        raise CorruptArtifactError(f"{path} is not a held-out report's manifest: {bad[0]}")
    return manifest


def _whole(value: Any, low: int, high: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and low <= value <= high


def _columns(table: Any, path: Path, validation: bool) -> dict[str, np.ndarray]:
    """The table's columns, refused unless each has exactly the type ``_parquet`` writes, no
    nulls, and texts from ddrive's own vocabulary."""
    import pyarrow as pa

    expected = {"kind": pa.string(), "label": pa.string(), "engine": pa.string(), "input_type": pa.string(), "delta": pa.float64(), "seed": pa.int64(),
                "scenario": pa.string(), "test": pa.int64(), "success": pa.bool_(), "escaped": pa.bool_()} | {n: pa.float64() for n in INDICATORS}
    for name, kind in expected.items():
        column = table[name]
        if column.type != kind or column.null_count:
            raise CorruptArtifactError(f"{path}: column {name!r} is not {kind} without nulls")
    out = {name: np.asarray(table[name].to_numpy(zero_copy_only=False)) for name in COLUMNS}
    allowed = {
        "kind": {"learned", "controller"}, "engine": set(ENGINES) | {""}, "input_type": {"U", "Omega"},
        "scenario": {"validation"} if validation else {s.name for s in scenarios(SUITE)},
    }
    for name, values in allowed.items():
        unknown = set(out[name].tolist()) - values
        if unknown:
            raise CorruptArtifactError(f"{path}: column {name!r} holds {sorted(map(str, unknown))[0][:40]!r}, not one of ddrive's values")
    if not all(LABEL.fullmatch(label) for label in set(out["label"].tolist())):
        raise CorruptArtifactError(f"{path}: column 'label' holds a name that is not a recipe's or a controller's")
    learned = out["kind"] == "learned"
    if len(set(out["label"][learned].tolist())) > 1 or len(set(out["delta"][learned].tolist())) > 1:
        raise CorruptArtifactError(f"{path} holds more than one recipe or δ; a held-out report judges one")
    if np.isin(out["seed"][learned], list(SELECTION_SEEDS)).any():
        raise CorruptArtifactError(f"{path} holds tests of training seeds 0–3, the seeds the recipes were chosen on")
    if not np.isfinite(out["delta"]).all() or not all((np.isfinite(out[n]) & (out[n] >= 0)).all() for n in INDICATORS):
        raise CorruptArtifactError(f"{path} holds a δ that is not a finite number, or an indicator that is not a finite number ≥ 0")
    keys = np.rec.fromarrays([out["kind"], out["engine"], out["input_type"], out["seed"], out["scenario"], out["test"]])
    if len(np.unique(keys)) != len(keys):
        raise CorruptArtifactError(f"{path} holds one test twice (the same engine, input, seed, scenario and test)")
    return out


def build_from(folder: Path, out: Path | None = None) -> dict[str, Any]:
    """Write ``report.md`` and ``report.json`` into ``out`` (default ``folder``) from ``folder/tables``."""
    manifest, data = read_tables(folder)
    result = plain_numbers(analyse(manifest, data["suite-tests.parquet"], data["validation-tests.parquet"]))
    text, page = json.dumps(result, indent=1, sort_keys=True, allow_nan=False) + "\n", render(manifest, result)  # everything computed before anything is written
    out = out or folder
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / "report.json", text.encode(), root=out)
    atomic_write_bytes(out / "report.md", page.encode(), root=out)
    return result


def _seed_rates(t: dict[str, np.ndarray], mask: np.ndarray, column: str) -> dict[int, float]:
    """Each seed's mean of ``column`` over the tests in ``mask``, in one pass."""
    seeds, where = np.unique(t["seed"][mask], return_inverse=True)
    means = np.bincount(where, weights=t[column][mask].astype(float), minlength=len(seeds)) / np.bincount(where, minlength=len(seeds))
    return {int(s): float(m) for s, m in zip(seeds, means, strict=True)}


def analyse(manifest: dict[str, Any], suite: dict[str, np.ndarray], validation: dict[str, np.ndarray]) -> dict[str, Any]:
    """Per engine, input and scenario: success over seeds against its target and the controller's;
    J̄_xy and J̄_qk against the controller's; and the engines seed by seed."""
    learned = suite["kind"] == "learned"
    engines = sorted(set(suite["engine"][learned].tolist()))
    inputs = sorted(set(suite["input_type"][learned].tolist()), key=lambda i: (i != "U", i))
    names = [s.name for s in scenarios(SUITE) if (suite["scenario"] == s.name).any()]
    labels = sorted(set(suite["label"][learned].tolist()))
    cells: list[dict[str, Any]] = []
    for engine in engines:
        for input_type in inputs:
            for name in names:
                here = learned & (suite["engine"] == engine) & (suite["input_type"] == input_type) & (suite["scenario"] == name)
                if not here.any():
                    continue
                per_seed = _seed_rates(suite, here, "success")
                mean, (lo, hi) = rate_interval(list(per_seed.values()), int(suite["success"][here].sum()), int(here.sum()))
                ctrl = (suite["kind"] == "controller") & (suite["input_type"] == input_type) & (suite["scenario"] == name)
                target = target_of(name)
                noise = wilson_interval(int(suite["success"][here].sum()), int(here.sum()))
                cells.append({
                    "engine": engine, "input_type": input_type, "scenario": name, "seeds": len(per_seed), "tests": int(here.sum()),
                    "success": mean, "ci95": [lo, hi], "worst_seed": min(per_seed.values()), "test_noise_ci95": list(noise),
                    "controller": float(suite["success"][ctrl].mean()) if ctrl.any() else None, "target": target,
                    "met": bool(mean >= target), "shown": bool(np.isfinite(lo) and lo >= target),
                })
    costs = []
    for engine in engines:
        for input_type in inputs:
            for source, table, name in (("validation", validation, "validation"), ("nominal suite", suite, "nominal")):
                here = (table["kind"] == "learned") & (table["engine"] == engine) & (table["input_type"] == input_type) & (table["scenario"] == name)
                ctrl = (table["kind"] == "controller") & (table["input_type"] == input_type) & (table["scenario"] == name)
                if not here.any() or not ctrl.any():
                    continue
                for indicator in ("J_xy", "J_qk"):
                    mean, (lo, hi) = unit_interval(list(_seed_rates(table, here, indicator).values()), bounds=NON_NEGATIVE)
                    theirs = float(table[indicator][ctrl].mean())
                    costs.append({
                        "engine": engine, "input_type": input_type, "tests": source, "indicator": indicator, "learned": mean, "ci95": [lo, hi],
                        "controller": theirs, "met": bool(mean <= theirs), "shown": bool(np.isfinite(hi) and hi <= theirs),
                    })
    engine_pairs = []
    if len(engines) == 2:
        a_name, b_name = engines
        for input_type in inputs:
            for name in names:
                pick = lambda e: learned & (suite["engine"] == e) & (suite["input_type"] == input_type) & (suite["scenario"] == name)  # noqa: E731,B023
                result = paired_difference(_seed_rates(suite, pick(a_name), "success"), _seed_rates(suite, pick(b_name), "success"))
                engine_pairs.append({"input_type": input_type, "scenario": name, "difference": result.difference, "ci95": list(result.interval), "p": result.p_value, "seeds": result.units[0]})
        for pair, p in zip(engine_pairs, holm([e["p"] for e in engine_pairs]), strict=True):
            pair["p_holm"] = float(p)
            pair["resolved"] = bool(np.isfinite(p) and p < 0.05)
    seeds = sorted(set(suite["seed"][learned].tolist()))
    return {
        "recipes": labels, "engines": engines, "inputs": inputs, "scenarios": names, "seeds": seeds, "suite_seed": manifest["suite_seed"],
        "success": cells, "costs": costs, "engine_differences": engine_pairs,
    }


def _pct(x: float | None) -> str:
    return "—" if x is None or not np.isfinite(x) else f"{100 * x:.1f}"


def _num(x: float | None) -> str:
    return "—" if x is None or not np.isfinite(x) else f"{x:.3g}"


def published_folder(manifest: dict[str, Any]) -> str:
    """The folder the tables were written to, as the command that wrote them names it (``--out``); FOLDER if it names none."""
    import shlex

    command = str((manifest.get("commands") or [""])[0])
    folder = command.split(" --out ", 1)[1].strip() if " --out " in command else ""  # --out comes last in the command that wrote the tables
    return shlex.quote(folder) if folder else "FOLDER"


def render(manifest: dict[str, Any], result: dict[str, Any]) -> str:
    """The report as Markdown; nothing in it depends on the machine or the time."""
    seeds = result["seeds"]
    seed_text = f"{seeds[0]}–{seeds[-1]}" if len(seeds) == seeds[-1] - seeds[0] + 1 else ", ".join(map(str, seeds))
    lines = [
        f"# {', '.join(result['recipes'])} on held-out seeds and starts", "",
        f"Training seeds {seed_text} ({len(seeds)} per input and engine) and the robustness suite at suite seed {result['suite_seed']}, "
        f"{manifest.get('tests_per_scenario', '?')} tests per scenario; neither took part in choosing the recipe (seeds 0–3, suite seed {SUITE_SEED}). "
        f"The controller ({manifest.get('controller', '?')}) runs on the same held-out starts.", "",
        "Rebuild this report from the committed tables alone (no training):", "", "```bash", f"ddrive report --from {published_folder(manifest)}", "```", "",
        "The tables came from:", "", "```bash", *manifest["commands"], "```", "",
        "Success in %: the mean of the seeds' rates with its 95 % t-interval over seeds, the worst seed, and Wilson's interval over the "
        "pooled tests (the test noise alone); **met** when the mean reaches the target, **shown** when the interval's lower end does.", "",
    ]
    for engine in result["engines"]:
        lines += [f"## Engine {engine}", "", "| scenario (target) | input | success [95 % CI over seeds] | worst seed | test noise (Wilson) | controller | met | shown |",
                  "|---|---|---|---:|---|---:|---|---|"]
        for cell in (c for c in result["success"] if c["engine"] == engine):
            lines.append(
                f"| {cell['scenario']} (≥ {100 * cell['target']:.0f}) | {cell['input_type']} | {_pct(cell['success'])} [{_pct(cell['ci95'][0])}, {_pct(cell['ci95'][1])}] | "
                f"{_pct(cell['worst_seed'])} | {_pct(cell['test_noise_ci95'][0])}–{_pct(cell['test_noise_ci95'][1])} | {_pct(cell['controller'])} | "
                f"{'**met**' if cell['met'] else 'no'} | {'**shown**' if cell['shown'] else 'no'} |"
            )
        lines.append("")
        for input_type in result["inputs"]:
            mine = [c for c in result["success"] if c["engine"] == engine and c["input_type"] == input_type]
            lines.append(f"- {input_type}: target met in {sum(c['met'] for c in mine)} of {len(mine)} scenarios, shown in {sum(c['shown'] for c in mine)}.")
        lines += ["", "| tests | input | indicator | learned [95 % CI over seeds] | controller | at or below the controller | shown |", "|---|---|---|---|---:|---|---|"]
        for cost in (c for c in result["costs"] if c["engine"] == engine):
            lines.append(
                f"| {cost['tests']} | {cost['input_type']} | J̄_{cost['indicator'][2:]} | {_num(cost['learned'])} [{_num(cost['ci95'][0])}, {_num(cost['ci95'][1])}] | "
                f"{_num(cost['controller'])} | {'**yes**' if cost['met'] else 'no'} | {'**shown**' if cost['shown'] else 'no'} |"
            )
        lines.append("")
    if result["engine_differences"]:
        a, b = result["engines"]
        lines += [f"## {a} − {b}, seed by seed", "",
                  f"Success of the same seeds on the two engines (paired t-test over seeds; Holm-corrected over the {len(result['engine_differences'])} scenarios and inputs):", "",
                  "| scenario | input | difference (points) [95 % CI] | Holm p | resolved |", "|---|---|---|---:|---|"]
        for pair in result["engine_differences"]:
            lines.append(
                f"| {pair['scenario']} | {pair['input_type']} | {_pct(pair['difference'])} [{_pct(pair['ci95'][0])}, {_pct(pair['ci95'][1])}] | "
                f"{_num(pair['p_holm'])} | {'**yes**' if pair['resolved'] else 'no'} |"
            )
        lines.append("")
    return "\n".join(lines)
