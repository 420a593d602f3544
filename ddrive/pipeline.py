"""Train and validate runs in a store: the library functions behind ``ddrive train`` and ``ddrive eval``.

``train_population`` trains runs as one population, checkpointing each run in its own
folder; rerunning it after a kill resumes every run from its last checkpoint and ends with
the same actor an uninterrupted run gives. ``train`` is a population of one.
"""

from __future__ import annotations

import io
import json
import logging
import os
import platform
import struct
import time
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

import ddrive
from ddrive import faults
from ddrive.ddpg.config import TrainConfig
from ddrive.errors import BusyError, ConfigError, CorruptArtifactError, NotFoundError
from ddrive.evaluate import DEFAULT_TESTS, EVAL_SEED, Validation, validate_many
from ddrive.rollout import held_policy
from ddrive.store import (
    RUN_FILE,
    RUN_FORMAT,
    Store,
    atomic_write_bytes,
    atomic_write_json,
    now_iso,
    quarantine,
    read_run_json,
    read_verified,
    record_artifact,
    remove_temp_files,
    run_lock,
    verified_bytes,
    write_run_json,
)

log = logging.getLogger("ddrive")

ACTOR_FILE = "actor.safetensors"
ACTOR_FORMAT = "ddrive-actor-1"
EPISODES_PARQUET = "train/episodes.parquet"
EPISODES_MCAP = "train/episodes.mcap"
TESTS_PARQUET = "eval/tests.parquet"
TESTS_MCAP = "eval/tests.mcap"
CHECKPOINT_DIR = "checkpoints"
TRAINING_ARTIFACTS = (ACTOR_FILE, EPISODES_PARQUET, EPISODES_MCAP)
DEFAULT_CHECKPOINT_EVERY = 10_000
DEFAULT_LOG_EVERY = 10


@dataclass(frozen=True)
class TrainOptions:
    """How a training job runs (not part of the run's identity)."""

    checkpoint_every: int = DEFAULT_CHECKPOINT_EVERY
    """Save a resumable checkpoint every N steps (and at the end)."""
    log_every: int = DEFAULT_LOG_EVERY
    """Log every k-th training episode to MCAP; 1 logs all of them."""
    threads: int | None = 1
    """torch threads; None leaves torch's default."""

    def __post_init__(self) -> None:
        if self.checkpoint_every < 1:
            raise ConfigError(f"checkpoint_every must be >= 1, got {self.checkpoint_every}")
        if self.log_every < 1:
            raise ConfigError(f"log_every must be >= 1, got {self.log_every}")


@dataclass(frozen=True)
class RunResult:
    """What training a run produced."""

    run_id: str
    path: Path
    status: str
    reason: str | None = None
    resumed_from: int | None = None
    already_done: bool = False
    train_seconds: float = 0.0


@dataclass
class Progress:
    """A snapshot for progress displays."""

    step: int
    total: int
    episodes: int
    recent_mean_reward: float | None
    steps_per_second: float
    runs: int = 1


ProgressFn = Callable[[Progress], None]


def versions() -> dict[str, str]:
    import torch

    return {"ddrive": ddrive.__version__, "torch": torch.__version__, "numpy": np.__version__, "python": platform.python_version()}


# --- training -------------------------------------------------------------------------------


@dataclass
class _Member:
    config: TrainConfig
    folder: Path
    record: dict[str, Any]
    resume_state: dict | None = None
    resumed_from: int | None = None
    result: RunResult | None = None
    segment_start: float = field(default_factory=time.perf_counter)


def train(config: TrainConfig, store: Store, options: TrainOptions = TrainOptions(), on_progress: ProgressFn | None = None) -> RunResult:
    """Train one run (or resume it, or return it if it is already done)."""
    return train_population([config], store, options, on_progress)[0]


def train_population(
    configs: Sequence[TrainConfig],
    store: Store,
    options: TrainOptions = TrainOptions(),
    on_progress: ProgressFn | None = None,
    skip_busy: bool = False,
) -> list[RunResult]:
    """Train every config that is not done yet, as populations of runs at the same step.

    A run locked by another process raises BusyError, or with ``skip_busy`` is left to that
    process and reported with status ``busy``.
    """
    if len({c.run_id for c in configs}) != len(configs):
        raise ConfigError("the same run appears twice in one population")
    store.ensure_writable()
    import torch

    if options.threads is not None:
        torch.set_num_threads(options.threads)
    if any(c.engine == "native" for c in configs):
        from ddrive.ddpg.native import library

        library()  # fails now, before any run is opened, if it cannot run here
    results: dict[str, RunResult] = {}
    with ExitStack() as locks:
        members = []
        for config in configs:
            folder = store.run_dir(config.run_id)
            try:
                locks.enter_context(run_lock(folder))
            except BusyError:
                if not skip_busy:
                    raise
                results[config.run_id] = RunResult(config.run_id, folder, "busy")
                continue
            members.append(_open_member(config, folder))
        pending = [m for m in members if m.result is None]
        for step in sorted({m.resumed_from or 0 for m in pending}):
            _train_group([m for m in pending if (m.resumed_from or 0) == step], options, on_progress)
        results |= {m.config.run_id: m.result for m in members}  # type: ignore[misc]
    return [results[c.run_id] for c in configs]


def _open_member(config: TrainConfig, folder: Path) -> _Member:
    """Read or create the run's record; decide whether it is done, failed or resumable.

    A done run whose training artifacts are damaged is rebuilt: from its final checkpoint if
    that verifies, else trained again from step 0 (training is deterministic). A run record
    that cannot be read is moved to ``<store>/quarantine/`` with everything beside it, and
    the run starts afresh. Each repair is logged as a warning that names the damaged file.
    """
    remove_temp_files(folder)
    if (folder / RUN_FILE).exists():
        try:
            record = read_run_json(folder)
        except CorruptArtifactError as error:
            moved = quarantine(folder)
            log.warning("%s; moved it to %s and training run %s afresh", error, moved, config.run_id)
        else:
            return _reopen_member(config, folder, record)
    record = {
        "format": RUN_FORMAT,
        "run_id": config.run_id,
        "config_hash": config.config_hash(),
        "config": config.to_dict(),
        "versions": versions(),
        "status": "running",
        "reason": None,
        "created": now_iso(),
        "timings": {"train_seconds": 0.0},
        "progress": {"step": 0, "checkpoint": None},
        "history": [],
        "artifacts": {},
    }
    _note_segment(folder, record, 0)
    return _Member(config, folder, record)


def _reopen_member(config: TrainConfig, folder: Path, record: dict[str, Any]) -> _Member:
    if record.get("config_hash") != config.config_hash():
        raise CorruptArtifactError(f"{folder / RUN_FILE} holds a different config than run {config.run_id}")
    member = _Member(config, folder, record)
    status = record.get("status")
    if status == "failed":
        member.result = RunResult(config.run_id, folder, "failed", reason=record.get("reason"))
        return member
    if status == "done":
        damage = damaged_artifacts(folder, record, TRAINING_ARTIFACTS)
        if not damage:
            member.result = RunResult(config.run_id, folder, "done", already_done=True, train_seconds=record["timings"].get("train_seconds", 0.0))
            return member
        log.warning("%s; rebuilding run %s", damage[0], config.run_id)
        _reopen_for_rebuild(record)
    member.resume_state = _load_checkpoint(folder, record)
    member.resumed_from = member.resume_state["step"] if member.resume_state else None
    _note_segment(folder, record, member.resumed_from or 0)
    return member


def _reopen_for_rebuild(record: dict[str, Any]) -> None:
    """Turn a done run back into a running one; its validation is dropped with its actor."""
    record["status"] = "running"
    record.pop("eval", None)
    record.pop("summary", None)
    for relative in (*TRAINING_ARTIFACTS, TESTS_PARQUET, TESTS_MCAP):
        record.get("artifacts", {}).pop(relative, None)


def warn_about_damage(folder: Path, record: dict[str, Any], doing: str) -> None:
    """Log every damaged file of the run that ``doing`` does not need (the actor it needs raises
    when it is read): the command goes on, and says which file to rebuild."""
    from ddrive.inventory import run_problems

    for problem in run_problems(folder, record):
        if Path(problem["file"]).name == ACTOR_FILE:
            continue
        if Path(problem["file"]).parent.name == "eval":
            advice = "this validation writes it again" if doing == "validation" else "rerun ddrive eval to rebuild it"
        else:
            advice = "rerun the run's training command to rebuild it"
        log.warning("%s: %s; %s does not need it (%s)", problem["file"], problem["problem"], doing, advice)


def damaged_artifacts(folder: Path, record: dict[str, Any], relatives: Sequence[str]) -> list[str]:
    """One message per listed artifact that is missing or does not match its checksum."""
    problems = []
    for relative in relatives:
        try:
            verified_bytes(folder, record, relative)
        except (CorruptArtifactError, NotFoundError) as error:
            problems.append(str(error))
    return problems


def _note_segment(folder: Path, record: dict[str, Any], from_step: int) -> None:
    """Record that a process starts training the run from ``from_step``: the audit trail of resumes."""
    record.setdefault("history", []).append({"from_step": from_step, "pid": os.getpid(), "host": platform.node(), "started": now_iso()})
    write_run_json(folder, record)


def _load_checkpoint(folder: Path, record: dict[str, Any]) -> dict | None:
    """The recorded checkpoint's state, or None (with a warning) if there is none or it is damaged."""
    import torch

    entry = (record.get("progress") or {}).get("checkpoint")
    if not entry:
        return None
    try:
        data = read_verified(folder / entry["file"], entry["sha256"])
        return torch.load(io.BytesIO(data), weights_only=True)
    except CorruptArtifactError as error:
        log.warning("%s; training run %s again from step 0", error, record["run_id"])
    except Exception as error:  # a damaged file that still matches cannot exist; anything else is refused
        log.warning("checkpoint %s cannot be loaded (%s); training run %s again from step 0", entry["file"], error, record["run_id"])
    return None


def _train_group(members: list[_Member], options: TrainOptions, on_progress: ProgressFn | None) -> None:
    from ddrive.ddpg.trainer import PopulationTrainer

    trainer = PopulationTrainer([m.config for m in members], log_every=options.log_every)
    if members[0].resume_state is not None:
        trainer.load_member_states([m.resume_state for m in members])
    for m in members:
        m.segment_start = time.perf_counter()
    started, start_step = time.perf_counter(), trainer.step
    total = trainer.total_steps

    def report(t: PopulationTrainer) -> None:
        if on_progress is None:
            return
        elapsed = max(time.perf_counter() - started, 1e-9)
        recent = [row[3] / row[2] for rows in t.recorder.rows for row in rows[-10:]]
        episodes = sum(len(rows) for rows in t.recorder.rows)
        on_progress(Progress(t.step, total, episodes, float(np.mean(recent)) if recent else None, (t.step - start_step) / elapsed, len(members)))

    report(trainer)
    while not trainer.done:
        next_checkpoint = min(total, (trainer.step // options.checkpoint_every + 1) * options.checkpoint_every)
        trainer.run(next_checkpoint, on_progress=report)
        for i, (member, state) in enumerate(zip(members, trainer.member_states())):
            if trainer.failed[i] is None:
                _write_checkpoint(member, trainer.step, state)
    step_tables = trainer.recorder.step_tables()
    for i, member in enumerate(members):
        if trainer.failed[i] is not None:
            _fail(member, trainer.failed[i])
        else:
            _finish(member, trainer, i, step_tables[i])


def _add_train_seconds(member: _Member) -> float:
    now = time.perf_counter()
    seconds = member.record["timings"].get("train_seconds", 0.0) + (now - member.segment_start)
    member.record["timings"]["train_seconds"] = seconds
    member.segment_start = now
    return seconds


def _write_checkpoint(member: _Member, step: int, state: dict) -> None:
    import torch

    buffer = io.BytesIO()
    torch.save(state, buffer)
    relative = f"{CHECKPOINT_DIR}/step-{step:09d}.pt"
    sha = atomic_write_bytes(member.folder / relative, buffer.getvalue())
    member.record["progress"] = {"step": step, "checkpoint": {"file": relative, "sha256": sha, "step": step}}
    _add_train_seconds(member)
    write_run_json(member.folder, member.record)
    for old in (member.folder / CHECKPOINT_DIR).glob("step-*.pt"):
        if old.name != Path(relative).name:
            old.unlink(missing_ok=True)


def _fail(member: _Member, reason: str) -> None:
    member.record.update(status="failed", reason=reason)
    seconds = _add_train_seconds(member)
    write_run_json(member.folder, member.record)
    log.warning("run %s failed: %s", member.config.run_id, reason)
    member.result = RunResult(member.config.run_id, member.folder, "failed", reason=reason, resumed_from=member.resumed_from, train_seconds=seconds)


def _finish(member: _Member, trainer, index: int, step_table: np.ndarray) -> None:
    """Write the actor, the episode table and the episode log, then mark the run done."""
    config, folder, record = member.config, member.folder, member.record
    record_artifact(folder, record, ACTOR_FILE, atomic_write_bytes(folder / ACTOR_FILE, actor_bytes(config, trainer.actor_arrays(index))))
    episodes = trainer.recorder.episode_table(index)
    record_artifact(folder, record, EPISODES_PARQUET, atomic_write_bytes(folder / EPISODES_PARQUET, _episodes_parquet(config, episodes)))
    record_artifact(folder, record, EPISODES_MCAP, atomic_write_bytes(folder / EPISODES_MCAP, _episodes_mcap(config, step_table)))
    record["status"] = "done"
    record["summary"] = {"episodes": int(len(episodes["episode"])), "steps": trainer.step}
    seconds = _add_train_seconds(member)
    write_run_json(folder, record)
    member.result = RunResult(config.run_id, folder, "done", resumed_from=member.resumed_from, train_seconds=seconds)


# --- artifacts ---------------------------------------------------------------------------------


def actor_bytes(config: TrainConfig, arrays: dict[str, np.ndarray]) -> bytes:
    """The actor as safetensors bytes, with what a deployment needs in its metadata."""
    from ddrive.model import effective_limits

    metadata = {
        "format": ACTOR_FORMAT,
        "run_id": config.run_id,
        "input_type": config.input_type.value,
        "action_names": json.dumps(config.input_type.action_names),
        "action_units": json.dumps(config.input_type.action_units),
        "profile": config.profile.value,
        "action_limits": json.dumps([float(v) for v in effective_limits(config.input_type, config.profile, config.robot)]),
        "state_layout": json.dumps(["theta", "x", "y"]),
        "observation": config.observation,
        "ddrive_version": ddrive.__version__,
    }
    return safetensors_bytes(arrays, metadata)


def safetensors_bytes(arrays: dict[str, np.ndarray], metadata: dict[str, str]) -> bytes:
    """float32 tensors in the safetensors format, byte for byte the same for the same input:
    names and metadata in sorted order (the safetensors library orders its header at random)."""
    header: dict[str, Any] = {"__metadata__": dict(sorted(metadata.items()))}
    chunks, offset = [], 0
    for name in sorted(arrays):
        data = np.ascontiguousarray(arrays[name], dtype="<f4")
        header[name] = {"dtype": "F32", "shape": list(data.shape), "data_offsets": [offset, offset + data.nbytes]}
        chunks.append(data.tobytes())
        offset += data.nbytes
    text = json.dumps(header, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)  # the tensor data starts 8-byte aligned
    return struct.pack("<Q", len(text)) + text + b"".join(chunks)


def load_actor(folder: Path, record: dict[str, Any]) -> dict[str, np.ndarray]:
    """The run's actor weights, verified against their checksum (never unpickled)."""
    from safetensors import SafetensorError
    from safetensors.numpy import load

    data = verified_bytes(folder, record, ACTOR_FILE)
    try:
        return load(data)
    except (SafetensorError, ValueError) as error:
        raise CorruptArtifactError(f"{folder / ACTOR_FILE} is not a valid safetensors file: {error}") from None


def _episodes_parquet(config: TrainConfig, episodes: dict[str, np.ndarray]) -> bytes:
    from ddrive.logs.tables import (
        EPISODES_SCHEMA,
        build_table,
        factor_values,
        table_bytes,
    )

    return table_bytes(build_table(EPISODES_SCHEMA, episodes, factor_values(config.to_dict(), config.run_id)))


def _episodes_mcap(config: TrainConfig, steps: np.ndarray) -> bytes:
    from ddrive.logs import mcap_log

    return mcap_log.write_steps(
        "episode",
        index=steps[:, 0],
        k=steps[:, 1],
        log_step=steps[:, 2],
        states=steps[:, 3:6],
        actions=steps[:, 6:8],
        omega_v=steps[:, 8:10],
        rewards=steps[:, 10],
        dt=config.robot.dt,
        metadata={"run_id": config.run_id, "kind": "training episodes"},
    )


# --- evaluation --------------------------------------------------------------------------------


@dataclass(frozen=True)
class EvalResult:
    run_id: str
    path: Path
    rows: list[dict]
    means: dict[str, float]


def run_config(record: dict[str, Any], folder: Path) -> TrainConfig:
    try:
        return TrainConfig.from_dict(record["config"])
    except (KeyError, TypeError, ValueError) as error:
        raise CorruptArtifactError(f"{folder / 'run.json'} holds an invalid config: {error}") from None


def evaluate_run(ref: str, store: Store, n_tests: int = DEFAULT_TESTS) -> EvalResult:
    """Validate a trained run on ``n_tests`` fixed start states and write eval/ into its folder."""
    return evaluate_runs([store.resolve(ref)], store, n_tests)[0]


def evaluate_runs(folders: Sequence[Path], store: Store, n_tests: int = DEFAULT_TESTS, skip_busy: bool = False) -> list[EvalResult | None]:
    """Validate many trained runs in one batched rollout; each gets its own eval/ artifacts.

    With ``skip_busy`` a run locked by another process is skipped (None in the result).
    """
    from ddrive.ddpg.policy import ActorPolicy

    if not 1 <= n_tests <= 100_000:
        raise ConfigError(f"tests must be between 1 and 100000, got {n_tests}")
    import torch

    torch.set_num_threads(1)
    results: list[EvalResult | None] = [None] * len(folders)
    with ExitStack() as locks:
        runs = []
        for i, folder in enumerate(folders):
            try:
                locks.enter_context(run_lock(folder))
            except BusyError:
                if not skip_busy:
                    raise
                continue
            record = read_run_json(folder)
            status = record.get("status")
            if status != "done":
                why = f" ({record.get('reason')})" if record.get("reason") else ""
                raise NotFoundError(f"run {record['run_id']} has no trained actor: its status is {status}{why}")
            warn_about_damage(folder, record, "validation")
            runs.append((i, folder, record, run_config(record, folder)))
        groups: dict[tuple, list] = {}
        for run in runs:
            groups.setdefault((run[3].robot, run[3].actor_hidden, run[3].action_repeat, run[3].observation), []).append(run)
        for group in groups.values():
            started = time.perf_counter()
            configs = [config for *_, config in group]
            policy = ActorPolicy(configs, [load_actor(folder, record) for _, folder, record, _ in group])
            validations = validate_many(held_policy(policy, configs[0].action_repeat), [c.robot_spec for c in configs], n_tests, configs[0].robot)
            seconds = (time.perf_counter() - started) / len(group)
            faults.point("validation")
            for (i, folder, record, config), validation in zip(group, validations):
                _write_validation(folder, record, config, validation)
                record["timings"]["eval_seconds"] = seconds
                record["eval"] = validation.means() | {"eval_seed": EVAL_SEED}
                write_run_json(folder, record)
                results[i] = EvalResult(record["run_id"], folder, validation.rows(), validation.means())
    return results


def is_evaluated(folder: Path, record: dict[str, Any], n_tests: int = DEFAULT_TESTS) -> bool:
    """The run has validation artifacts for ``n_tests`` tests that match their checksums."""
    if (record.get("eval") or {}).get("tests") != n_tests:
        return False
    try:
        for relative in (TESTS_PARQUET, TESTS_MCAP):
            verified_bytes(folder, record, relative)
    except (CorruptArtifactError, NotFoundError):
        return False
    return True


def _write_validation(folder: Path, record: dict[str, Any], config: TrainConfig, validation: Validation) -> None:
    from ddrive.logs import mcap_log
    from ddrive.logs.tables import TESTS_SCHEMA, build_table, factor_values, table_bytes

    rows = validation.rows()
    columns = {name: [row[name] for row in rows] for name in rows[0]}
    table = build_table(TESTS_SCHEMA, columns, factor_values(config.to_dict(), config.run_id))
    record_artifact(folder, record, TESTS_PARQUET, atomic_write_bytes(folder / TESTS_PARQUET, table_bytes(table)))
    traj = validation.trajectories
    n, horizon = traj.actions.shape[:2]
    test, k = np.meshgrid(np.arange(n), np.arange(horizon + 1), indexing="ij")
    keep = k <= traj.lengths[:, None]
    pad = np.full((n, 1, 2), np.nan)
    actions = np.concatenate([traj.actions, pad], axis=1)[keep]
    omega_v = np.concatenate([traj.omega_v, pad], axis=1)[keep]
    rewards = np.concatenate([traj.rewards, np.full((n, 1), np.nan)], axis=1)[keep]
    data = mcap_log.write_steps(
        "test",
        index=test[keep],
        k=k[keep],
        log_step=(test * (horizon + 1) + k)[keep],
        states=traj.states[keep],
        actions=actions,
        omega_v=omega_v,
        rewards=rewards,
        dt=config.robot.dt,
        metadata={"run_id": config.run_id, "kind": "validation tests", "eval_seed": str(EVAL_SEED)},
    )
    record_artifact(folder, record, TESTS_MCAP, atomic_write_bytes(folder / TESTS_MCAP, data))


def evaluate_controller(name: str, input_type: str, delta: float, store: Store, n_tests: int = DEFAULT_TESTS) -> EvalResult:
    """Validate a classical reference controller like a run, into ``<store>/controllers/<name>-<input>-d<δ>/``."""
    from ddrive.controllers import make_controller
    from ddrive.env import RobotSpec
    from ddrive.logs.tables import TESTS_SCHEMA, build_table, table_bytes

    if not 1 <= n_tests <= 100_000:
        raise ConfigError(f"tests must be between 1 and 100000, got {n_tests}")
    spec = RobotSpec(input_type, "c1", delta)
    controller = make_controller(name, spec.input_type)
    store.ensure_writable()
    label = f"{name}-{spec.input_type.value}-d{spec.delta}"
    folder = store.root / "controllers" / label
    validation = validate_many(controller, [spec], n_tests)[0]
    rows = validation.rows()
    factors = {"run_id": label, "input_type": spec.input_type.value, "cost": "", "noise": "", "delta": spec.delta, "seed": 0, "profile": "bounded"}
    columns = {key: [row[key] for row in rows] for key in rows[0]}
    atomic_write_bytes(folder / TESTS_PARQUET, table_bytes(build_table(TESTS_SCHEMA, columns, factors)))
    atomic_write_json(folder / "controller.json", {"controller": name, "input_type": spec.input_type.value, "delta": spec.delta, "eval": validation.means() | {"eval_seed": EVAL_SEED}})
    return EvalResult(label, folder, rows, validation.means())
