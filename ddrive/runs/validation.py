"""Validate trained runs in a store: the library functions behind ``ddrive eval``.

Each run is validated on the same fixed start states (``ddrive.evaluate.indicators``), with its actions
held for its control period; the tests go to ``eval/tests.parquet`` and ``eval/tests.mcap``
and their means into the run record. Runs that share a robot, network and control period are
validated in one batched rollout.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ddrive import faults
from ddrive.errors import ConfigError, CorruptArtifactError, NotFoundError
from ddrive.evaluate.indicators import DEFAULT_TESTS, EVAL_SEED, Validation, validate_many
from ddrive.learn.config import TrainConfig
from ddrive.sim.model import DEFAULT_PARAMS, DiffDriveParams, InputType
from ddrive.sim.rollout import held_policy
from ddrive.sim.simulator import KINEMATIC, simulator_factory
from ddrive.store.artifacts import TESTS_MCAP, TESTS_PARQUET, VALIDATION_ARTIFACTS, eval_file, split_actor_ref, tests_mcap, tests_parquet, trained_actor, write_artifact
from ddrive.store.files import Store, atomic_write_bytes, atomic_write_json, lock_runs
from ddrive.store.inventory import warn_about_damage
from ddrive.store.record import RunRecord, controller_record

log = logging.getLogger("ddrive")

MAX_TESTS = 100_000
"""The most tests of a validation on any robot; the robot's episode length bounds them further
(``check_tests``): every test's steps go to eval/tests.mcap, built in memory."""


@dataclass(frozen=True)
class EvalResult:
    run_id: str
    path: Path
    rows: list[dict]
    means: dict[str, Any]
    validation: Validation


def max_tests(params: DiffDriveParams | None = DEFAULT_PARAMS) -> int:
    """The most validation tests on this robot: those whose steps (an episode's each) fit the
    in-memory MCAP log's budget, 1 GiB at 1 KiB a step (``ddrive.store.mcap_log``): 1,309 tests
    of the paper's 800-step episodes, 349 of the TurtleBot3 Burger's 3,000 (None: any robot's
    ``MAX_TESTS``)."""
    from ddrive.store.mcap_log import max_tests_in_memory

    return MAX_TESTS if params is None else min(MAX_TESTS, max_tests_in_memory(params.max_episode_steps))


def check_tests(n_tests: int, params: DiffDriveParams | None = DEFAULT_PARAMS) -> int:
    """``n_tests`` if a validation on this robot may run that many tests, else a ConfigError with the bound."""
    bound = max_tests(params)
    if isinstance(n_tests, bool) or not isinstance(n_tests, int) or not 1 <= n_tests <= bound:
        why = "" if params is None else f" (each test's {params.max_episode_steps + 1} states take 1 KiB each in memory, for its log in eval/tests.mcap: at most 1 GiB)"
        raise ConfigError(f"tests must be between 1 and {bound}, got {n_tests}{why}")
    return n_tests


def evaluate_run(ref: str, store: Store, n_tests: int = DEFAULT_TESTS) -> EvalResult:
    """Validate a trained run (``RUN``, or ``RUN:best`` for its best actor) on ``n_tests`` fixed
    start states and write eval/ into its folder."""
    name, actor = split_actor_ref(ref)
    result = evaluate_runs([store.resolve(name)], store, n_tests, actors=[actor])[0]
    assert result is not None  # not skipped: skip_busy is off
    return result


@dataclass
class _Run:
    index: int
    folder: Path
    record: RunRecord
    config: TrainConfig
    arrays: dict
    actor: str = "last"
    """Which actor is validated: the last, or the best of the evaluation during training."""

    @property
    def label(self) -> str:
        return self.record.run_id if self.actor == "last" else f"{self.record.run_id}:{self.actor}"


def evaluate_runs(
    folders: Sequence[Path], store: Store, n_tests: int = DEFAULT_TESTS, skip_busy: bool = False, actors: Sequence[str] | None = None,
    sim: str = KINEMATIC,
) -> list[EvalResult | None]:
    """Validate many trained runs in one batched rollout per group; each gets its own eval/ artifacts.

    ``actors[i]`` says which actor of run i: ``last`` (the default; ``eval/tests.*`` and the
    record's ``eval``) or ``best`` (``eval/best-tests.*`` and the record's ``best.eval``). With
    ``skip_busy`` a run locked by another process is skipped (None in the result). In another
    simulator than the kinematic one (``sim``) the figures are returned and nothing is written:
    a run's validation is its training simulator's.
    """

    actors = list(actors or ["last"] * len(folders))
    check_one_actor(folders, actors)
    simulator = simulator_factory(sim)
    from ddrive.learn.policy import ActorPolicy

    check_tests(n_tests, None)  # and each run's robot's bound below, once the runs are read
    import torch

    torch.set_num_threads(1)
    results: list[EvalResult | None] = [None] * len(folders)
    with lock_runs(folders, skip_busy) as held:
        runs = []
        for i, folder in enumerate(folders):
            if not held[i]:
                continue
            record = RunRecord.read(folder)
            config, arrays = trained_actor(folder, record, "validation", actors[i])
            warn_about_damage(folder, record, "validation")
            runs.append(_Run(i, folder, record, config, arrays, actors[i]))
        for robot in dict.fromkeys(run.config.robot for run in runs):  # each robot's bound, before any test runs
            check_tests(n_tests, robot)
        groups: dict[tuple, list[_Run]] = {}
        for run in runs:
            groups.setdefault((run.config.robot, run.config.actor_hidden, run.config.action_repeat, run.config.observation, run.config.last_actions), []).append(run)
        for group in groups.values():
            started = time.perf_counter()
            configs = [run.config for run in group]
            policy = ActorPolicy(configs, [run.arrays for run in group])
            validations = validate_many(held_policy(policy, configs[0].action_repeat), [c.robot_spec for c in configs], n_tests, configs[0].robot, simulator)
            seconds = (time.perf_counter() - started) / len(group)
            faults.point("validation")
            for run, validation in zip(group, validations, strict=True):
                if sim != KINEMATIC:
                    results[run.index] = EvalResult(run.label, run.folder, validation.rows(), validation.means(), validation)
                    continue
                write_artifact(run.folder, run.record, eval_file(TESTS_PARQUET, run.actor), tests_parquet(run.config, validation))
                write_artifact(run.folder, run.record, eval_file(TESTS_MCAP, run.actor), tests_mcap(run.config, validation, EVAL_SEED))
                means = validation.means() | {"eval_seed": EVAL_SEED}
                if run.actor == "best":
                    assert run.record.best is not None  # trained_actor refused a run without one
                    run.record.best["eval"] = means
                else:
                    run.record.eval_seconds = seconds
                    run.record.eval = means
                run.record.write(run.folder)
                results[run.index] = EvalResult(run.label, run.folder, validation.rows(), validation.means(), validation)
    return results


def check_one_actor(folders: Sequence[Path], actors: Sequence[str]) -> None:
    """One actor of each run per command: RUN and RUN:best write the same record, so they are two commands."""
    chosen: dict[Path, str] = {}
    for folder, actor in zip(folders, actors, strict=True):
        if chosen.setdefault(folder.resolve(), actor) != actor:
            raise ConfigError(f"run {folder.name} is given as RUN and as RUN:best: evaluate its two actors in two commands")


def is_evaluated(folder: Path, record: RunRecord, n_tests: int = DEFAULT_TESTS) -> bool:
    """The run has validation artifacts for ``n_tests`` tests that match their checksums."""
    if (record.eval or {}).get("tests") != n_tests:
        return False
    try:
        for relative in VALIDATION_ARTIFACTS:
            record.verified_bytes(folder, relative)
    except (CorruptArtifactError, NotFoundError):
        return False
    return True


@dataclass(frozen=True)
class ControllerSetup:
    """A classical controller made ready to test: its robot, policy and folder in the store."""

    name: str
    robot: str
    spec: Any
    """The ``RobotSpec`` it is tested as (its cost is irrelevant)."""
    params: Any
    """The robot's ``DiffDriveParams``."""
    decider: Any
    """The controller, one decision per call."""
    repeat: int
    """Its decision period in steps of ΔT."""
    label: str
    folder: Path
    factors: dict[str, Any]
    """The config columns of its tables."""
    options: dict[str, Any] = field(default_factory=dict)
    """The options it runs with that differ from its defaults."""

    @property
    def policy(self) -> Any:
        """The controller as a rollout calls it every ΔT step, held for its period."""
        return held_policy(self.decider, self.repeat)

    def record(self) -> dict[str, Any]:
        """``controller.json`` as it is (its validation and suites), with what the controller is."""
        record = read_controller_record(self.folder)
        record |= {"controller": self.name, "input_type": self.spec.input_type.value, "delta": self.spec.delta}
        if self.robot != "paper":
            record["robot"] = self.robot
        if self.options:
            record["options"] = self.options
        return record


def read_controller_record(folder: Path) -> dict[str, Any]:
    """``controller.json`` checked like a run record (strict JSON, plain values, artifacts named
    as ddrive names them); a missing one is ``{}``, a damaged one is logged and started afresh,
    since the validation that reads it writes it again whole."""
    try:
        return controller_record(folder)
    except NotFoundError:
        return {}
    except CorruptArtifactError as error:
        log.warning("%s; it is written afresh", error)
        return {}




def controller_setup(name: str, input_type: str, delta: float, store: Store, robot: str = "paper", settings: Mapping[str, str] | None = None) -> ControllerSetup:
    """The controller ``name`` for ``input_type`` and δ on the robot preset ``robot``, with ``settings``
    (``key=value`` options; changed ones give it a label of its own), in ``store``."""
    from ddrive.evaluate.controllers import changed_options, controller_policy
    from ddrive.sim.env import RobotSpec
    from ddrive.store.tables import controller_factors

    spec = RobotSpec(InputType.parse(input_type), "c1", delta)
    params = robot_params(robot)
    decider, repeat = controller_policy(name, spec.input_type, params, settings)
    changed = changed_options(name, settings)
    store.ensure_writable()
    named = name if not changed else f"{name}-{hashlib.sha256(json.dumps(changed, sort_keys=True).encode()).hexdigest()[:8]}"
    label = controller_label(named, spec.input_type.value, spec.delta, robot)
    factors = controller_factors(label, spec.input_type.value, spec.delta, robot)
    return ControllerSetup(name, robot, spec, params, decider, repeat, label, store.root / "controllers" / label, factors, changed)


def evaluate_controller(
    name: str, input_type: str, delta: float, store: Store, n_tests: int = DEFAULT_TESTS, robot: str = "paper", sim: str = KINEMATIC,
    settings: Mapping[str, str] | None = None,
) -> EvalResult:
    """Validate a classical reference controller like a run, into ``<store>/controllers/<name>-<input>-d<δ>/``
    (in another simulator than the kinematic one, ``sim``: nothing is written)."""
    from ddrive.store.tables import TESTS_SCHEMA, build_table, table_bytes

    check_tests(n_tests, robot_params(robot))
    simulator = simulator_factory(sim)
    setup = controller_setup(name, input_type, delta, store, robot, settings)
    validation = validate_many(setup.policy, [setup.spec], n_tests, setup.params, simulator)[0]
    if sim != KINEMATIC:
        return EvalResult(setup.label, setup.folder, validation.rows(), validation.means(), validation)
    rows = validation.rows()
    columns = {key: [row[key] for row in rows] for key in rows[0]}
    data = table_bytes(build_table(TESTS_SCHEMA, columns, setup.factors))
    atomic_write_bytes(setup.folder / TESTS_PARQUET, data, store.root)
    record = setup.record() | {"eval": validation.means() | {"eval_seed": EVAL_SEED}}
    record.setdefault("artifacts", {})[TESTS_PARQUET] = {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}
    atomic_write_json(setup.folder / "controller.json", record, store.root)
    return EvalResult(setup.label, setup.folder, rows, validation.means(), validation)


def controller_label(name: str, input_type: str, delta: float, robot: str = "paper") -> str:
    """The folder name of a controller's validation: ``aicardi-U-d1.0``, ``aicardi-turtlebot3_burger-U-d1.0``."""
    prefix = "" if robot == "paper" else robot.replace("-", "_") + "-"
    return f"{name}-{prefix}{input_type}-d{delta}"


def robot_params(robot: str):
    """A robot preset's parameters (``ddrive.sim.model.ROBOT_PRESETS``); an unknown name is a ConfigError."""
    from ddrive.errors import choice_error
    from ddrive.sim.model import ROBOT_PRESETS

    if robot not in ROBOT_PRESETS:
        raise choice_error("robot", robot, ROBOT_PRESETS)
    return ROBOT_PRESETS[robot]
