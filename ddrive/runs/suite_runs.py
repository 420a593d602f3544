"""Run scenario suites (``ddrive.evaluate.suites``) for trained runs of a store, or for a reference controller.

Every run of the command goes through each scenario in one batched rollout (runs that share a
robot, network and control period). Each run gets ``eval/suite-<suite>.parquet``, or
``eval/suite-<suite>-seed<N>.parquet`` at another suite seed (``--suite-seed``; one row per
test: the scenario, its parameters, the start, the indicators, success and escape; checksummed
in the run record) and a summary in its record under ``suites`` (``<suite>`` or ``<suite>-seed<N>``). The paper's validation
(``eval/tests.*``) is left exactly as it is. A controller's suite goes to
``<store>/controllers/<label>/suite-<suite>.parquet``, its checksum and summary into the
``controller.json`` beside it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ddrive.errors import ConfigError
from ddrive.evaluate.indicators import Validation
from ddrive.evaluate.suites import DEFAULT_SUITE_TESTS, SUITE_SEED, Scenario, check_suite_seed, run_scenario, scenario_rows, scenario_summary, scenarios, suite_key
from ddrive.sim.simulator import KINEMATIC, simulator_factory
from ddrive.store.artifacts import eval_file, trained_actor, write_artifact
from ddrive.store.files import Store, atomic_write_bytes, atomic_write_json, run_lock
from ddrive.store.inventory import warn_about_damage
from ddrive.store.record import RunRecord

MAX_SUITE_TESTS = 100_000
MAX_BATCH_TESTS = 32_000
"""Tests stepped in one batched rollout (runs × tests); about 3 GB of trajectories. Larger
commands go through in chunks of runs, with the same numbers (every draw is keyed per test)."""


def suite_file(suite: str, seed: int = SUITE_SEED, sim: str = KINEMATIC) -> str:
    """A run's table of a suite at a suite seed in a simulator, relative to its folder (``suite_key``)."""
    return f"eval/suite-{suite_key(suite, seed, sim)}.parquet"


@dataclass
class SuiteResult:
    """A suite over the runs (or the controller) of one command."""

    suite: str
    labels: list[str]
    """The run ids, or the controller's label."""
    tests_per_scenario: int
    scenarios: list[dict[str, Any]] = field(default_factory=list)
    """Per scenario: the summary over every run with 95 % intervals, and ``per_run`` summaries."""
    paths: list[Path] = field(default_factory=list)
    seed: int = SUITE_SEED
    """The suite seed of the start states and noise."""
    sim: str = KINEMATIC
    """The simulator the tests ran in."""

    def to_dict(self) -> dict[str, Any]:
        return {"suite": self.suite, "runs": self.labels, "tests_per_scenario": self.tests_per_scenario, "seed": self.seed, "sim": self.sim, "scenarios": self.scenarios}


def check_suite_tests(n_tests: int) -> int:
    if isinstance(n_tests, bool) or not isinstance(n_tests, int) or not 1 <= n_tests <= MAX_SUITE_TESTS:
        raise ConfigError(f"tests must be between 1 and {MAX_SUITE_TESTS}, got {n_tests}")
    return n_tests


def scenario_summaries(chosen: Sequence[Scenario], labels: list[str], results: dict[str, list[tuple[Scenario, Any]]]) -> list[dict[str, Any]]:
    """Per scenario: every run pooled (intervals resample runs, then tests), and each run alone."""
    out = []
    for scenario in chosen:
        validations = [dict((s.name, v) for s, v in results[label])[scenario.name] for label in labels]
        pooled = scenario_summary(scenario, validations)
        pooled["per_run"] = [{"run": label} | scenario_summary(scenario, [v]) for label, v in zip(labels, validations, strict=True)]
        out.append(pooled)
    return out


def _table_bytes(factors: dict[str, Any], results: list[tuple[Scenario, Validation]]) -> bytes:
    """One run's (or controller's) suite table: ``SUITE_SCHEMA``, or ``MOTOR_SUITE_SCHEMA`` with every
    scenario's motor parameters where any scenario of the suite has motors."""
    from ddrive.store.tables import MOTOR_FIELDS, MOTOR_SUITE_SCHEMA, SUITE_SCHEMA, build_table, tables_bytes

    if not any(s.actuators.active for s, _ in results):
        return tables_bytes([build_table(SUITE_SCHEMA, scenario_rows(s, v), factors) for s, v in results])
    tables = []
    for scenario, validation in results:
        rows = scenario_rows(scenario, validation)
        n = len(rows["scenario"])
        rows |= {f.name: [float(getattr(scenario, f.name))] * n for f in MOTOR_FIELDS}
        tables.append(build_table(MOTOR_SUITE_SCHEMA, rows, factors))
    return tables_bytes(tables)


def _record_summary(n_tests: int, results: Sequence[tuple[Scenario, Any]], seed: int, sim: str = KINEMATIC) -> dict[str, Any]:
    where = {} if sim == KINEMATIC else {"sim": sim}
    return {"tests_per_scenario": n_tests, "seed": seed} | where | {"scenarios": [scenario_summary(s, [v]) for s, v in results]}


def _chunks(groups: Any, size: int) -> list[list]:
    """Each group of runs split into pieces of at most ``size`` runs."""
    return [group[i : i + size] for group in groups for i in range(0, len(group), size)]


@dataclass(frozen=True)
class _Tests:
    """What summaries need of a run's tests of a scenario, without its trajectories."""

    indicators: dict[str, Any]
    success: Any
    escaped: Any


def evaluate_suite(
    folders: Sequence[Path], store: Store, suite: str, n_tests: int = DEFAULT_SUITE_TESTS, names: Sequence[str] | None = None,
    on_progress: Callable[[int, int], None] | None = None, seed: int = SUITE_SEED, actors: Sequence[str] | None = None, sim: str = KINEMATIC,
) -> SuiteResult:
    """Run ``suite`` (or the named scenarios of it) for trained runs, from the start states and
    noise of suite seed ``seed``, in simulator ``sim``; write each run's suite table (``suite_file``). ``actors[i]``:
    run i's ``last`` actor (the default) or its ``best``, whose table is ``eval/best-suite-…``
    and whose summary goes to the record's ``best.suites``.

    Runs go through in batches of at most ``MAX_BATCH_TESTS`` tests; each batch's tables are
    written before the next starts, and only the indicators are kept. ``on_progress(done,
    total)`` counts run-scenarios."""
    from ddrive.learn.policy import ActorPolicy
    from ddrive.runs.validation import check_one_actor
    from ddrive.store.tables import factor_values

    chosen = scenarios(suite, names)
    check_suite_tests(n_tests)
    check_suite_seed(seed)
    simulator = simulator_factory(sim)
    key = suite_key(suite, seed, sim)
    actors = list(actors or ["last"] * len(folders))
    check_one_actor(folders, actors)
    import torch

    torch.set_num_threads(1)
    with ExitStack() as locks:
        runs = []
        which: dict[str, str] = {}
        for folder, actor in zip(folders, actors, strict=True):
            locks.enter_context(run_lock(folder))
            record = RunRecord.read(folder)
            config, arrays = trained_actor(folder, record, "a suite", actor)
            warn_about_damage(folder, record, "a suite")
            runs.append((folder, record, config, arrays))
            which[record.run_id] = actor
        groups: dict[tuple, list] = {}
        for run in runs:
            c = run[2]
            groups.setdefault((c.robot, c.actor_hidden, c.action_repeat, c.observation, c.last_actions), []).append(run)
        results: dict[str, list[tuple[Scenario, Any]]] = {}
        paths: dict[str, Path] = {}
        done, total = 0, len(runs) * len(chosen)
        for batch in _chunks(groups.values(), max(1, MAX_BATCH_TESTS // n_tests)):
            configs = [c for _, _, c, _ in batch]
            policy = ActorPolicy(configs, [a for *_, a in batch])
            tests: dict[str, list[tuple[Scenario, Validation]]] = {}
            for scenario in chosen:
                _, validations = run_scenario(policy, scenario, [c.robot_spec for c in configs], n_tests, configs[0].action_repeat, configs[0].robot, seed, simulator)
                for (_, record, _, _), validation in zip(batch, validations, strict=True):
                    tests.setdefault(record.run_id, []).append((scenario, validation))
                done += len(batch)
                if on_progress is not None:
                    on_progress(done, total)
            for folder, record, config, _ in batch:
                relative = eval_file(suite_file(suite, seed, sim), which[record.run_id])
                write_artifact(folder, record, relative, _table_bytes(factor_values(config.to_dict(), record.run_id), tests[record.run_id]))
                summary = _record_summary(n_tests, tests[record.run_id], seed, sim)
                if which[record.run_id] == "best":
                    assert record.best is not None  # trained_actor refused a run without one
                    record.best.setdefault("suites", {})[key] = summary
                else:
                    record.suites[key] = summary
                record.write(folder)
                paths[record.run_id] = folder / relative
                results[record.run_id] = [(s, _Tests(v.indicators, v.success, v.escaped)) for s, v in tests[record.run_id]]
        ids = [record.run_id for _, record, _, _ in runs]
        results = {_label(run_id, which[run_id]): r for run_id, r in results.items()}
        paths = {_label(run_id, which[run_id]): p for run_id, p in paths.items()}
        labels = [_label(run_id, which[run_id]) for run_id in ids]
        return SuiteResult(suite, labels, n_tests, scenario_summaries(chosen, labels, results), [paths[label] for label in labels], seed, sim)


def _label(run_id: str, actor: str) -> str:
    return run_id if actor == "last" else f"{run_id}:{actor}"


def evaluate_controller_suite(
    name: str, input_type: str, delta: float, store: Store, suite: str, n_tests: int = DEFAULT_SUITE_TESTS, names: Sequence[str] | None = None, robot: str = "paper",
    seed: int = SUITE_SEED, sim: str = KINEMATIC, settings: Mapping[str, str] | None = None,
) -> SuiteResult:
    """Run a suite for a classical reference controller (with ``settings``, its ``key=value``
    options), on the same start states and noise (of suite seed ``seed``) as runs get, in
    simulator ``sim``."""
    import hashlib

    from ddrive.runs.validation import controller_setup

    chosen = scenarios(suite, names)
    check_suite_tests(n_tests)
    check_suite_seed(seed)
    simulator = simulator_factory(sim)
    key = suite_key(suite, seed, sim)
    setup = controller_setup(name, input_type, delta, store, robot, settings)
    label, folder = setup.label, setup.folder
    results = [(scenario, run_scenario(setup.decider, scenario, [setup.spec], n_tests, setup.repeat, setup.params, seed, simulator)[1][0]) for scenario in chosen]
    data = _table_bytes(setup.factors, results)
    relative = f"suite-{key}.parquet"
    atomic_write_bytes(folder / relative, data, store.root)
    record = setup.record()
    record.setdefault("suites", {})[key] = _record_summary(n_tests, results, seed, sim)
    record.setdefault("artifacts", {})[relative] = {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}
    atomic_write_json(folder / "controller.json", record, store.root)
    return SuiteResult(suite, [label], n_tests, scenario_summaries(chosen, [label], {label: results}), [folder / relative], seed, sim)
