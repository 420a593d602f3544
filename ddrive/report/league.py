"""The parking league (``ddrive report --league``, ``--from``): learned policies against the
controllers robots run, on every scenario of the robustness suite.

The competitors, on one robot:

- the store's runs of one recipe (the recommended one by default), judged as the artifact users
  deploy: each is exported (ONNX and C, parity-checked by ``ddrive export``) and its ONNX model
  drives the robot in onnxruntime, held for its control period, its last actions fed back;
- the reference controllers (``ddrive.evaluate.controllers``): ``aicardi``, ``graceful``, ``mppi``
  and ``nmpc`` with their documented defaults.

Every competitor runs every scenario from the same start states with the same noise draws (the
suite's seed: common random numbers), in the chosen simulator. It is built in two steps, so that
anyone can rebuild it from the committed tables alone:

1. ``export_tables``: one row per test of every competitor (``tables/league-tests.parquet``) and
   the compute per decision of each (``tables/league-costs.parquet``), and ``tables/manifest.json``;
2. ``build_from``: ``league.md`` and ``league.json`` from those tables, nothing else.

Per test: success, the time until the robot first enters the goal region, the final distance and
heading error, J_xy and J_qk, and the action smoothness: the mean absolute change of the action
from one decision to the next, as a fraction of its limit. Intervals (95 %) are over seeds for the
learned policies (a t-interval of the seeds' figures) and over tests for the deterministic
controllers (Wilson's for success, a t-interval for means). The compute per decision is timed on
this CPU, at batch 1 and for a batch of 1,000 tests per call; the learned policies as their ONNX
model in onnxruntime and as their C export compiled with gcc.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
import shutil
import sys
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from ddrive.errors import ConfigError, CorruptArtifactError, NotFoundError, choice_error
from ddrive.evaluate.controllers import CONTROLLERS, controller_options, controller_policy
from ddrive.evaluate.stats import rate_interval, unit_interval, wilson_interval
from ddrive.evaluate.suites import MAX_SUITE_SEED, SUITE_SEED, run_scenario, scenarios
from ddrive.runs.suite_runs import MAX_BATCH_TESTS
from ddrive.sim.model import ROBOT_PRESETS, InputType
from ddrive.sim.rewards import in_goal
from ddrive.sim.simulator import KINEMATIC, SIMULATORS, RobotSpec, simulator_factory
from ddrive.store.files import Store, atomic_write_bytes, plain_numbers
from ddrive.store.sources import manifest_of, parquet_bytes, plain_command
from ddrive.store.untrusted import check_inside, read_json, read_regular

SUITE = "robustness"
FORMAT = "ddrive-league/1"
DEFAULT_CONTROLLERS = ("aicardi", "graceful", "mppi", "nmpc")
DEFAULT_RECIPE = "recommended"
COST_BATCH = 1000
"""The batch of the compute figures' second column: a suite's 1,000 tests per call."""
METRICS = ("time_to_goal", "final_d", "final_alpha", "J_xy", "J_qk", "smoothness")
TEST_COLUMNS = ("kind", "label", "input_type", "seed", "scenario", "test", "period", "start_theta", "start_x", "start_y", "success", "escaped", *METRICS)
COST_COLUMNS = ("label", "input_type", "runtime", "batch", "seconds")
RUNTIMES = ("numpy", "casadi", "onnxruntime", "c")
LABEL = re.compile(r"[a-z0-9][a-z0-9+_-]{0,199}")
MAX_TESTS = MAX_BATCH_TESTS
"""Tests per scenario: one batched rollout each, in memory (as ``ddrive eval --suite`` bounds them)."""
MAX_MANIFEST_BYTES = 1 << 20
MAX_TABLE_FILE_BYTES = 256 << 20
MAX_LABELS = 64
"""Competitors a league's tables may hold (a table with more is refused, not analysed)."""
PARTS = ".league-parts"
"""The folder below OUT where each competitor's rows are kept as they are done, so that a killed
league resumes; removed once the tables are written."""
log = logging.getLogger("ddrive")
NOMINAL_TARGET = 0.99
"""What each model-based controller must park of the nominal tests before its row is published (issue 30)."""


@dataclass(frozen=True)
class Competitor:
    """One entry of the league: how to make its policy and what it drives."""

    kind: str
    """``learned`` or ``controller``."""
    label: str
    input_type: InputType
    seed: int
    """The training seed of a learned policy; −1 for a controller."""
    repeat: int
    """Its decision period in steps of ΔT: the rollout holds its actions that long."""
    period: float
    """Its decision period (s)."""
    make: Callable[[], Any]
    """A fresh policy (states (n, 3) → actions (n, 2)), one per scenario."""
    tests: int
    identity: str
    """What its rows depend on beside the league's settings: a learned run's ONNX digest, a
    controller's revision and options (a saved part of another identity is computed again)."""


# --- 1. the tables, from a store and the controllers ------------------------------------------------


def test_rows(competitor: Competitor, scenario: Any, validation: Any, params: Any, delta: float) -> dict[str, np.ndarray]:
    """The per-test columns of one competitor in one scenario."""
    traj = validation.trajectories
    n = len(validation.success)
    reached = in_goal(traj.states, delta)  # NaN states after a test's end are never in the region
    first = np.where(reached.any(axis=1), reached.argmax(axis=1), -1)
    time_to_goal = np.where(first >= 0, first * params.dt, np.nan)
    limits = params.action_limits(competitor.input_type)
    changes = np.abs(np.diff(traj.actions, axis=1)) / limits  # zero within a held period
    decisions = np.maximum(traj.lengths / competitor.repeat, 1.0)
    smoothness = np.nansum(changes.mean(axis=2), axis=1) / decisions
    return {
        "kind": np.full(n, competitor.kind), "label": np.full(n, competitor.label), "input_type": np.full(n, competitor.input_type.value),
        "seed": np.full(n, competitor.seed), "scenario": np.full(n, scenario.name), "test": np.arange(n), "period": np.full(n, competitor.period),
        "start_theta": validation.start_states[:, 0], "start_x": validation.start_states[:, 1], "start_y": validation.start_states[:, 2],
        "success": validation.success.astype(bool), "escaped": validation.escaped.astype(bool), "time_to_goal": time_to_goal,
        "final_d": validation.final_d, "final_alpha": validation.final_alpha, "J_xy": validation.indicators["J_xy"], "J_qk": validation.indicators["J_qk"],
        "smoothness": smoothness,
    }


def learned_competitors(store: Store, robot: str, recipe: str, delta: float, folder: Path, tests: int) -> tuple[list[Competitor], dict[str, Path]]:
    """The store's done runs of ``recipe`` on ``robot`` at δ, each exported (ONNX and C) into
    ``folder`` (one per input type and seed); and each one's export folder by label, input and seed."""
    from ddrive.export.exporter import export_run
    from ddrive.export.model_policy import load_model
    from ddrive.learn.engines import label_suffix
    from ddrive.learn.recipes import canonical_name
    from ddrive.store.sources import as_source

    wanted = canonical_name(recipe)
    found: list[Competitor] = []
    exports: dict[str, Path] = {}
    for _, record in sorted(as_source(store).records(), key=lambda item: item[1].run_id):
        c = record.config
        if not record.done or record.recipe is None or canonical_name(record.recipe) != wanted or c.get("robot_preset", "paper") != robot or float(c["delta"]) != delta:
            continue
        target = folder / record.run_id
        export_run(record.run_id, store, ["onnx", "c"], target)
        model = load_model(target / "actor.onnx")
        label = recipe + label_suffix(record.engine)  # recommended@native, labelled recommended-native
        key = f"{model.input_type.value}/{int(c['seed'])}"
        if any(f"{x.label}/{x.input_type.value}/{x.seed}" == f"{_label(label)}/{key}" for x in found):
            log.warning("%s: another run of %s with input %s and seed %s plays already; this one is left out", record.run_id, label, model.input_type.value, c["seed"])
            continue  # one run per engine, input type and seed
        digest = hashlib.sha256((target / "actor.onnx").read_bytes()).hexdigest()
        found.append(Competitor("learned", _label(label), model.input_type, int(c["seed"]), model.repeat, model.repeat * model.params.dt, partial(_model_policy, model), tests, digest))
        exports[f"{_label(label)}/{key}"] = target
    if not found:
        raise NotFoundError(f"no done run of recipe {recipe} on robot {robot} at δ {delta} in {store.root}: train it first (ddrive sweep --recipes {recipe} --robot {robot} --deltas {delta})")
    return found, exports


def _model_policy(model: Any) -> Any:
    """An exported model's policy (the same object for every scenario: it resets at each rollout's start)."""
    return model.policy


def _label(text: str) -> str:
    """A competitor's label as the tables hold it: lower case, ``+``, ``_`` and ``-`` only."""
    return re.sub(r"[^a-z0-9+_-]", "-", text.lower())


def controller_competitors(names: Sequence[str], input_types: Sequence[InputType], robot: str, tests: dict[str, int]) -> list[Competitor]:
    """Each controller on each input type, with its defaults."""
    params = ROBOT_PRESETS[robot]
    out = []
    for name in names:
        if name not in CONTROLLERS:
            raise choice_error("controller", name, list(CONTROLLERS))
        for kind in input_types:
            controller, repeat = controller_policy(name, kind, params)
            revision = getattr(sys.modules[type(controller).__module__], "REVISION", 0)
            identity = json.dumps({"revision": revision, "options": asdict(controller_options(name))}, sort_keys=True)
            out.append(Competitor("controller", name, kind, -1, repeat, repeat * params.dt, partial(_unheld, name, kind, params), tests[name], identity))
    return out


def decision_costs(competitors: Sequence[Competitor], exports: dict[str, Path], robot: str) -> list[dict[str, Any]]:
    """The compute per decision of every competitor on this CPU (one row per runtime and batch)."""
    from ddrive.export.timing import c_export_seconds, onnx_seconds, policy_seconds

    params = ROBOT_PRESETS[robot]
    states = scenarios(SUITE, ["nominal"])[0].start_states(COST_BATCH)
    rows = []
    for c in competitors:
        if c.kind == "controller":
            runtime = "casadi" if c.label == "nmpc" else "numpy"
            for batch in (1, COST_BATCH):
                seconds = policy_seconds(partial(_unheld, c.label, c.input_type, params), states[:batch])
                rows.append({"label": c.label, "input_type": c.input_type.value, "runtime": runtime, "batch": batch, "seconds": seconds})
            continue
        folder = exports[f"{c.label}/{c.input_type.value}/{c.seed}"]
        if any(r["label"] == c.label and r["input_type"] == c.input_type.value for r in rows):
            continue  # one learned run per input type is timed: its seeds share the network's shape
        from ddrive.export.model_policy import load_model

        model = load_model(folder / "actor.onnx")
        model_bytes = (folder / "actor.onnx").read_bytes()
        for batch in (1, COST_BATCH):
            rows.append({"label": c.label, "input_type": c.input_type.value, "runtime": "onnxruntime", "batch": batch, "seconds": onnx_seconds(model_bytes, states[:batch], model.last_actions)})
        single, many = c_export_seconds(folder / "c", COST_BATCH)
        rows += [{"label": c.label, "input_type": c.input_type.value, "runtime": "c", "batch": 1, "seconds": single},
                 {"label": c.label, "input_type": c.input_type.value, "runtime": "c", "batch": COST_BATCH, "seconds": many}]
    return rows


def _unheld(name: str, kind: InputType, params: Any) -> Any:
    """The controller itself, one decision per call (the rollout holds it for its period)."""
    return controller_policy(name, kind, params)[0]


def export_tables(
    store: Store, out: Path, robot: str = "paper", delta: float = 1.0, tests: int = 1000, controller_tests: dict[str, int] | None = None,
    controllers: Sequence[str] = DEFAULT_CONTROLLERS, recipe: str = DEFAULT_RECIPE, sim: str = KINEMATIC, seed: int = SUITE_SEED,
    commands: Sequence[str] = (), progress: Callable[[str], None] | None = None,
) -> Path:
    """Run the league on ``robot`` and write ``out/tables``; returns the tables' folder."""
    import pyarrow as pa

    if robot not in ROBOT_PRESETS:
        raise choice_error("robot", robot, list(ROBOT_PRESETS))
    if sim not in SIMULATORS:
        raise choice_error("simulator", sim, list(SIMULATORS))
    if not 1 <= tests <= MAX_TESTS:
        raise ConfigError(f"tests must be from 1 to {MAX_TESTS:,}, got {tests}")
    per_controller = {name: tests for name in controllers} | (controller_tests or {})
    unknown = set(per_controller) - set(controllers)
    if unknown:
        raise ConfigError(f"test counts given for controllers not in the league: {sorted(unknown)}")
    for name, count in per_controller.items():
        if not 1 <= count <= MAX_TESTS:
            raise ConfigError(f"tests of {name} must be from 1 to {MAX_TESTS:,}, got {count}")
    check_recipe(recipe)
    params, simulator = ROBOT_PRESETS[robot], simulator_factory(sim)
    out.mkdir(parents=True, exist_ok=True)
    columns: dict[str, list[np.ndarray]] = {name: [] for name in TEST_COLUMNS}
    with tempfile.TemporaryDirectory(prefix="ddrive-league-") as folder:
        learned, exports = learned_competitors(store, robot, recipe, delta, Path(folder), tests)
        kinds = sorted({c.input_type for c in learned}, key=lambda k: k.value)
        competitors = learned + controller_competitors(controllers, kinds, robot, per_controller)
        parts = check_inside(out, out / PARTS)
        for c in competitors:
            for name, values in _competitor_rows(c, parts, {"robot": robot, "sim": sim, "seed": seed, "delta": delta}, params, simulator, progress).items():
                columns[name].append(values)
        if progress is not None:
            progress("compute per decision")
        costs = decision_costs(competitors, exports, robot)
    test_types, cost_types = _types()
    tests_table = pa.table({name: pa.array(np.concatenate(values).tolist(), type=test_types[name]) for name, values in columns.items()})
    costs_table = pa.table({name: pa.array([r[name] for r in costs], type=cost_types[name]) for name in COST_COLUMNS})
    out.mkdir(parents=True, exist_ok=True)
    tables = check_inside(out, out / "tables")
    if tables.is_symlink():
        raise CorruptArtifactError(f"{tables} is a symbolic link; ddrive never writes through one")
    tables.mkdir(exist_ok=True)
    atomic_write_bytes(tables / "league-tests.parquet", parquet_bytes(tests_table), root=out)
    atomic_write_bytes(tables / "league-costs.parquet", parquet_bytes(costs_table), root=out)
    manifest = {"format": FORMAT, "suite": SUITE, "suite_seed": seed, "robot": robot, "delta": delta, "sim": sim, "recipe": recipe, "tests": tests, "commands": list(commands)}
    atomic_write_bytes(tables / "manifest.json", (json.dumps(manifest, indent=1, sort_keys=True) + "\n").encode(), root=out)
    if parts.is_dir() and not parts.is_symlink():
        shutil.rmtree(parts)
    return tables


def check_recipe(recipe: str) -> str:
    """``recipe`` if it names a recipe the tables can hold (ConfigError otherwise)."""
    from ddrive.learn.recipes import canonical_name

    canonical_name(recipe)  # an unknown recipe is a ConfigError that lists the known ones
    if not LABEL.fullmatch(recipe):
        raise ConfigError(f"--recipe must be a recipe's name in lower case without spaces, e.g. recommended, got {recipe!r}")
    return recipe


def part_path(c: Competitor, parts: Path, league: dict[str, Any]) -> Path:
    """Where ``c``'s rows are kept while a league runs: named by everything they depend on."""
    key = json.dumps(league | {"kind": c.kind, "label": c.label, "input": c.input_type.value, "seed": c.seed, "tests": c.tests, "repeat": c.repeat, "identity": c.identity}, sort_keys=True)
    return parts / f"{hashlib.sha256(key.encode()).hexdigest()[:32]}.parquet"


def _competitor_rows(c: Competitor, parts: Path, league: dict[str, Any], params: Any, simulator: Any, progress: Callable[[str], None] | None) -> dict[str, np.ndarray]:
    """Every scenario's test rows of ``c``: from its saved part when one of the same identity and
    league settings is there (a killed league resumes), else run and saved."""
    import pyarrow as pa

    path = part_path(c, parts, league)
    test_types, _ = _types()
    if path.is_file() and not path.is_symlink():
        try:
            from ddrive.store.artifacts import table_from_bytes

            table = table_from_bytes(read_regular(path, MAX_TABLE_FILE_BYTES), path, TEST_COLUMNS)
            if all(table[n].type == test_types[n] for n in TEST_COLUMNS):
                return {n: np.asarray(table[n].to_numpy(zero_copy_only=False)) for n in TEST_COLUMNS}
        except (CorruptArtifactError, OSError) as error:
            log.warning("%s is damaged (%s); its rows are computed again", path, error)
    columns: dict[str, list[np.ndarray]] = {name: [] for name in TEST_COLUMNS}
    for scenario in scenarios(SUITE):
        if progress is not None:
            progress(f"{c.label} {c.input_type.value}{'' if c.seed < 0 else f' seed {c.seed}'}: {scenario.name}")
        _, (validation,) = run_scenario(c.make(), scenario, [RobotSpec(c.input_type, "c1", league["delta"])], c.tests, c.repeat, params, league["seed"], simulator)
        for name, values in test_rows(c, scenario, validation, params, league["delta"]).items():
            columns[name].append(values)
    rows = {name: np.concatenate(values) for name, values in columns.items()}
    parts.mkdir(parents=True, exist_ok=True)
    table = pa.table({name: pa.array(values.tolist(), type=test_types[name]) for name, values in rows.items()})
    atomic_write_bytes(path, parquet_bytes(table), root=parts.parent)
    return {n: np.asarray(table[n].to_numpy(zero_copy_only=False)) for n in TEST_COLUMNS}


def _types() -> tuple[dict[str, Any], dict[str, Any]]:
    import pyarrow as pa

    tests = {"kind": pa.string(), "label": pa.string(), "input_type": pa.string(), "seed": pa.int64(), "scenario": pa.string(), "test": pa.int64(),
             "success": pa.bool_(), "escaped": pa.bool_()} | {name: pa.float64() for name in ("period", "start_theta", "start_x", "start_y", *METRICS)}
    costs = {"label": pa.string(), "input_type": pa.string(), "runtime": pa.string(), "batch": pa.int64(), "seconds": pa.float64()}
    return tests, costs


# --- 2. the report, from the tables alone ------------------------------------------------------------


def is_league(folder: Path) -> bool:
    """Whether ``folder/tables`` holds a league's tables."""
    try:
        manifest = read_json(folder / "tables" / "manifest.json", MAX_MANIFEST_BYTES)
    except FileNotFoundError:
        return False
    return isinstance(manifest, dict) and manifest.get("format") == FORMAT


def read_tables(folder: Path) -> tuple[dict[str, Any], dict[str, np.ndarray], dict[str, np.ndarray]]:
    """The manifest and both tables of ``folder/tables``, validated as untrusted input."""
    from ddrive.store.artifacts import table_from_bytes

    tables = folder / "tables"
    manifest = manifest_of(tables / "manifest.json", FORMAT, "a league's manifest")
    problems = [
        (not isinstance(manifest.get("robot"), str) or manifest["robot"] not in ROBOT_PRESETS, f"robot: one of {sorted(ROBOT_PRESETS)}"),
        (not isinstance(manifest.get("sim"), str) or manifest["sim"] not in SIMULATORS, f"sim: one of {sorted(SIMULATORS)}"),
        (not isinstance(manifest.get("suite_seed"), int) or isinstance(manifest.get("suite_seed"), bool) or not 0 <= manifest["suite_seed"] <= MAX_SUITE_SEED, "suite_seed: a whole number"),
        (not isinstance(manifest.get("delta"), float) or manifest["delta"] not in (0.8, 1.0, 1.2), "delta: 0.8, 1.0 or 1.2"),
        (not isinstance(manifest.get("recipe"), str) or not LABEL.fullmatch(manifest["recipe"]), "recipe: a recipe's name"),
        (not isinstance(manifest.get("commands"), list) or len(manifest["commands"]) > 20 or not all(plain_command(c) for c in manifest["commands"]), "commands: up to 20 plain command lines"),
    ]
    bad = [what for failed, what in problems if failed]
    if bad:
        raise CorruptArtifactError(f"{tables / 'manifest.json'} is not a league's manifest: {bad[0]}")
    test_types, cost_types = _types()
    loaded = []
    for name, types in (("league-tests.parquet", test_types), ("league-costs.parquet", cost_types)):
        try:
            raw = read_regular(tables / name, MAX_TABLE_FILE_BYTES)
        except FileNotFoundError:
            raise NotFoundError(f"{tables / name} does not exist") from None
        table = table_from_bytes(raw, tables / name, tuple(types))
        for column, kind in types.items():
            if table[column].type != kind or table[column].null_count:
                raise CorruptArtifactError(f"{tables / name}: column {column!r} is not {kind} without nulls")
        loaded.append({column: np.asarray(table[column].to_numpy(zero_copy_only=False)) for column in types})
    tests, costs = loaded
    _check_tests(tests, tables / "league-tests.parquet")
    _check_costs(costs, tables / "league-costs.parquet")
    return manifest, tests, costs


def _check_tests(t: dict[str, np.ndarray], path: Path) -> None:
    allowed = {"kind": {"learned", "controller"}, "input_type": {"U", "Omega"}, "scenario": {s.name for s in scenarios(SUITE)}}
    for name, values in allowed.items():
        if set(t[name].tolist()) - values:
            raise CorruptArtifactError(f"{path}: column {name!r} holds a value that is not one of ddrive's")
    if len(set(t["label"].tolist())) > MAX_LABELS:
        raise CorruptArtifactError(f"{path} holds more than {MAX_LABELS} competitors")
    if (t["seed"] < -1).any() or (t["test"] >= MAX_TESTS).any():
        raise CorruptArtifactError(f"{path} holds a seed below −1 or a test index beyond {MAX_TESTS:,}")
    if not all(LABEL.fullmatch(label) for label in set(t["label"].tolist())):
        raise CorruptArtifactError(f"{path}: column 'label' holds a name that is not a recipe's or a controller's")
    controllers = set(t["label"][t["kind"] == "controller"].tolist())
    if controllers - set(CONTROLLERS):
        raise CorruptArtifactError(f"{path}: a controller row names no controller of ddrive")
    finite = [n for n in ("period", "start_theta", "start_x", "start_y", "final_d", "final_alpha", "J_xy", "J_qk", "smoothness") if not np.isfinite(t[n]).all()]
    if finite or (t["period"] <= 0).any() or (t["test"] < 0).any() or not (np.isnan(t["time_to_goal"]) | (np.isfinite(t["time_to_goal"]) & (t["time_to_goal"] >= 0))).all():
        raise CorruptArtifactError(f"{path} holds a value that is not finite (or negative) where it must be")
    keys = np.rec.fromarrays([t["kind"], t["label"], t["input_type"], t["seed"], t["scenario"], t["test"]])
    if len(np.unique(keys)) != len(keys):
        raise CorruptArtifactError(f"{path} holds one test twice")


def _check_costs(c: dict[str, np.ndarray], path: Path) -> None:
    if len(set(c["label"].tolist())) > MAX_LABELS or len(c["label"]) > 4 * MAX_LABELS * len(RUNTIMES):
        raise CorruptArtifactError(f"{path} holds more rows than {MAX_LABELS} competitors have")
    if set(c["runtime"].tolist()) - set(RUNTIMES) or set(c["input_type"].tolist()) - {"U", "Omega"} or not all(LABEL.fullmatch(x) for x in set(c["label"].tolist())):
        raise CorruptArtifactError(f"{path} holds a runtime, input type or label that is not one of ddrive's")
    if not (np.isfinite(c["seconds"]) & (c["seconds"] > 0)).all() or not np.isin(c["batch"], [1, COST_BATCH]).all():
        raise CorruptArtifactError(f"{path} holds a time that is not a finite number > 0, or a batch other than 1 and {COST_BATCH}")


def _entry(t: dict[str, np.ndarray], mask: np.ndarray, learned: bool) -> dict[str, Any]:
    """One competitor in one scenario: rates and means with intervals over seeds or over tests."""
    success = t["success"][mask]
    seeds = t["seed"][mask]
    out: dict[str, Any] = {"tests": int(mask.sum()), "seeds": int(len(set(seeds.tolist()))) if learned else 0}
    if learned:
        per_seed = [float(success[seeds == s].mean()) for s in sorted(set(seeds.tolist()))]
        rate, interval = rate_interval(per_seed, int(success.sum()), len(success))
    else:
        rate, interval = float(success.mean()), wilson_interval(int(success.sum()), len(success))
    out["success"], out["success_ci95"] = rate, list(interval)
    for name in METRICS:
        values = t[name][mask]
        units = _units(values, seeds, learned)
        if len(units) >= 2:
            mean, ci = unit_interval(units)
            out[name], out[f"{name}_ci95"] = mean, list(ci)
        else:
            out[name], out[f"{name}_ci95"] = (units[0] if units else None), None
    out["period"] = float(t["period"][mask][0])
    return out


def _units(values: np.ndarray, seeds: np.ndarray, learned: bool) -> list[float]:
    """The units of a mean's interval: each seed's mean (learned) or each test (controllers); NaN (never reached) left out."""
    if not learned:
        return [float(v) for v in values if np.isfinite(v)]
    return [float(np.nanmean(values[seeds == s])) for s in sorted(set(seeds.tolist())) if np.isfinite(values[seeds == s]).any()]


def analyse(manifest: dict[str, Any], t: dict[str, np.ndarray], costs: dict[str, np.ndarray]) -> dict[str, Any]:
    """Every competitor's entry per input type and scenario, and its compute per decision."""
    sections = []
    for input_type in ("U", "Omega"):
        here = t["input_type"] == input_type
        if not here.any():
            continue
        competitors = sorted({(str(k), str(label)) for k, label in zip(t["kind"][here], t["label"][here], strict=True)}, key=lambda x: (x[0] != "learned", x[1]))
        rows: list[dict[str, Any]] = []
        for scenario in (s.name for s in scenarios(SUITE)):
            for kind, label in competitors:
                mask = here & (t["scenario"] == scenario) & (t["kind"] == kind) & (t["label"] == label)
                if mask.any():
                    rows.append({"scenario": scenario, "kind": kind, "label": label} | _entry(t, mask, kind == "learned"))
        starts_agree = _common_starts(t, here)
        cost_rows = []
        for kind, label in competitors:
            mask = (costs["label"] == label) & (costs["input_type"] == input_type)
            entry: dict[str, Any] = {"label": label, "kind": kind}
            for runtime, batch, seconds in zip(costs["runtime"][mask], costs["batch"][mask], costs["seconds"][mask], strict=True):
                entry[f"{runtime}_batch{int(batch)}_s"] = float(seconds)
            cost_rows.append(entry)
        c_reference = next((r.get("c_batch1_s") for r in cost_rows if r.get("c_batch1_s")), None)
        for entry in cost_rows:
            fastest = min((v for k, v in entry.items() if k.endswith("_batch1_s") and not k.startswith("c_")), default=None)
            entry["ratio_to_c_batch1"] = fastest / c_reference if fastest is not None and c_reference else None
        nominal = [r for r in rows if r["scenario"] == "nominal" and r["kind"] == "controller"]
        flagged = [r["label"] for r in nominal if r["success"] < NOMINAL_TARGET]
        sections.append({"input_type": input_type, "rows": rows, "costs": cost_rows, "common_starts": starts_agree, "below_nominal_target": flagged})
    return {"robot": manifest["robot"], "sim": manifest["sim"], "suite_seed": manifest["suite_seed"], "delta": manifest["delta"], "recipe": manifest["recipe"],
            "sections": sections, "commands": manifest["commands"]}


def _common_starts(t: dict[str, np.ndarray], here: np.ndarray) -> bool:
    """Whether every competitor's test i of a scenario started at the same state."""
    for scenario in set(t["scenario"][here].tolist()):
        mask = here & (t["scenario"] == scenario)
        starts: dict[int, tuple[float, float, float]] = {}
        for i, theta, x, y in zip(t["test"][mask], t["start_theta"][mask], t["start_x"][mask], t["start_y"][mask], strict=True):
            if starts.setdefault(int(i), (theta, x, y)) != (theta, x, y):
                return False
    return True


def _pct(value: float | None, interval: list[float] | None = None) -> str:
    if value is None:
        return "–"
    text = f"{100 * value:.1f} %"
    return text + (f" [{100 * interval[0]:.1f}, {100 * interval[1]:.1f}]" if interval and None not in interval else "")


def _num(value: float | None, scale: float = 1.0, digits: int = 3) -> str:
    return "–" if value is None else f"{value * scale:.{digits}g}"


def _micro(seconds: float | None) -> str:
    return "–" if seconds is None else f"{seconds * 1e6:,.1f} µs"


def render(result: dict[str, Any]) -> str:
    """league.md."""
    lines = [
        f"# The parking league: {result['robot']} robot, {result['sim']} simulator",
        "",
        f"Robustness suite, suite seed {result['suite_seed']}, δ = {result['delta']}; learned: the store's runs of `{result['recipe']}`, judged as their",
        "ONNX export in onnxruntime. Success: mean with a 95 % interval over seeds (learned) or Wilson's over tests (controllers).",
        "Time to goal: mean over the tests that reached the goal region. Δa: mean absolute change of the action per decision, % of its limit.",
        "",
    ]
    for section in result["sections"]:
        lines += [f"## Input {section['input_type']}", ""]
        if section["below_nominal_target"]:
            lines += [f"**Below {100 * NOMINAL_TARGET:.0f} % nominal:** {', '.join(section['below_nominal_target'])} (docs/league.md says why).", ""]
        lines += [f"Every competitor started each test from the same state: {'yes' if section['common_starts'] else '**no**'}.", ""]
        lines += ["| scenario | competitor | tests | period | success | time to goal (s) | final d (mm) | final α (°) | J̄_xy | J̄_qk | Δa (%) |",
                  "|---|---|---:|---:|---|---:|---:|---:|---:|---:|---:|"]
        for r in section["rows"]:
            who = r["label"] + (f" ({r['seeds']} seeds)" if r["kind"] == "learned" else "")
            lines.append(
                f"| {r['scenario']} | {who} | {r['tests']:,} | {r['period'] * 1000:g} ms | {_pct(r['success'], r['success_ci95'])} | {_num(r['time_to_goal'])} | "
                f"{_num(r['final_d'], 1000)} | {_num(r['final_alpha'], 180 / np.pi)} | {_num(r['J_xy'])} | {_num(r['J_qk'])} | {_num(r['smoothness'], 100)} |"
            )
        fewer = sorted({f"{r['label']} ({r['tests']:,})" for r in section["rows"] if r["kind"] == "controller" and r["tests"] < max(x["tests"] for x in section["rows"] if x["kind"] == "controller")})
        if fewer:
            lines += ["", f"Fewer tests per scenario, what their compute affords: {', '.join(fewer)}."]
        lines += ["", "Compute per decision on this CPU (batch 1; and one call for 1,000 tests):", "",
                  "| competitor | runtime | batch 1 | batch 1,000 | batch 1 vs C export |", "|---|---|---:|---:|---:|"]
        for entry in section["costs"]:
            for runtime in RUNTIMES:
                if f"{runtime}_batch1_s" in entry:
                    ratio = entry["ratio_to_c_batch1"] if runtime != "c" else 1.0
                    shown = "–" if ratio is None else f"{ratio:,.0f}×" if ratio >= 10 else f"{ratio:.2g}×"
                    lines.append(f"| {entry['label']} | {runtime} | {_micro(entry[f'{runtime}_batch1_s'])} | {_micro(entry.get(f'{runtime}_batch{COST_BATCH}_s'))} | {shown} |")
        lines.append("")
    lines += ["Rebuild: `ddrive report --from FOLDER`. Made by:", ""] + [f"    {c}" for c in result["commands"]] + [""]
    return "\n".join(lines)


def build_from(folder: Path, out: Path | None = None) -> dict[str, Any]:
    """Write ``league.md`` and ``league.json`` into ``out`` (default ``folder``) from ``folder/tables``."""
    manifest, tests, costs = read_tables(folder)
    result = plain_numbers(analyse(manifest, tests, costs))
    text, page = json.dumps(result, indent=1, sort_keys=True, allow_nan=False) + "\n", render(result)
    out = out or folder
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / "league.json", text.encode(), root=out)
    atomic_write_bytes(out / "league.md", page.encode(), root=out)
    return result
