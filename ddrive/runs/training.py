"""Train runs in a store: the library functions behind ``ddrive train`` and ``ddrive sweep``.

``train_population`` trains runs as one population, checkpointing each run in its own
folder; rerunning it after a kill resumes every run from its last checkpoint and ends with
the same actor an uninterrupted run gives. ``train`` is a population of one.
"""

from __future__ import annotations

import io
import logging
import pickle
import platform
import time
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

import ddrive
from ddrive.errors import ConfigError, CorruptArtifactError
from ddrive.learn.config import TrainConfig
from ddrive.store.artifacts import (
    ACTOR_FILE,
    BEST_ACTOR_FILE,
    BEST_ARTIFACTS,
    BEST_PREFIX,
    CHECKPOINT_DIR,
    EPISODES_MCAP,
    EPISODES_PARQUET,
    EVALUATIONS_PARQUET,
    TRAINING_ARTIFACTS,
    VALIDATION_ARTIFACTS,
    actor_bytes,
    damaged_artifacts,
    episodes_mcap,
    episodes_parquet,
    evaluations_parquet,
    training_artifacts,
    write_artifact,
)
from ddrive.store.files import RUN_FILE, Store, atomic_write_bytes, lock_runs, planted_links, quarantine, read_verified, remove_temp_files
from ddrive.store.record import DONE, FAILED, RUNNING, Checkpoint, RunRecord, Segment
from ddrive.store.untrusted import check_inside

if TYPE_CHECKING:
    from ddrive.evaluate.periodic import EvalPoint
    from ddrive.learn.trainer import PopulationTrainer

log = logging.getLogger("ddrive")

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
    tensorboard: str | None = None
    """A folder for live TensorBoard scalars (``ddrive.runs.live``); None writes none."""
    live_port: int | None = None
    """Serve the training live to Foxglove on 127.0.0.1 at this port (``ddrive.runs.live.FoxgloveLive``); None: no server."""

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


@dataclass
class _Member:
    config: TrainConfig
    folder: Path
    record: RunRecord
    resume_state: dict | None = None
    resumed_from: int | None = None
    result: RunResult | None = None
    segment_start: float = field(default_factory=time.perf_counter)
    evaluations: list[EvalPoint] = field(default_factory=list)
    """The evaluations during training so far (``TrainConfig.eval_every``)."""
    best_arrays: dict[str, np.ndarray] | None = None
    """The actor of the best of them."""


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

    A run locked by another process raises BusyError before any run is opened, or with
    ``skip_busy`` is left to that process and reported with status ``busy``.
    """
    if len({c.run_id for c in configs}) != len(configs):
        raise ConfigError("the same run appears twice in one population")
    store.ensure_writable()
    import torch

    if options.threads is not None:
        torch.set_num_threads(options.threads)
    from ddrive.learn.engines import prepare_engines

    prepare_engines(c.engine for c in configs)  # fails now, before any run is opened, if an engine cannot run here
    results: dict[str, RunResult] = {}
    folders = [_run_folder(store, config.run_id) for config in configs]
    with lock_runs(folders, skip_busy) as held:
        members = []
        for config, folder, locked in zip(configs, folders, held, strict=True):
            if locked:
                members.append(_open_member(config, folder))
            else:
                results[config.run_id] = RunResult(config.run_id, folder, "busy")
        pending = [m for m in members if m.result is None]
        for step in sorted({m.resumed_from or 0 for m in pending}):
            _train_group([m for m in pending if (m.resumed_from or 0) == step], options, on_progress)
        for m in members:
            assert m.result is not None
            results[m.config.run_id] = m.result
    return [results[c.run_id] for c in configs]


def _run_folder(store: Store, run_id: str) -> Path:
    """The run's folder; a symlink planted in its place is moved to the quarantine (the link,
    never what it points to), with a warning, so that training never writes through it."""
    link = store.runs_dir / run_id
    if link.is_symlink():
        moved = quarantine(link)
        log.warning("%s was a symbolic link; moved the link to %s and training run %s afresh", link, moved, run_id)
    return store.run_dir(run_id)


def _open_member(config: TrainConfig, folder: Path) -> _Member:
    """Read or create the run's record; decide whether it is done, failed or resumable.

    A done run whose training artifacts are damaged is rebuilt: from its final checkpoint if
    that verifies, else trained again from step 0 (training is deterministic). A run record
    that cannot be read is moved to ``<store>/quarantine/`` with everything beside it, and
    the run starts afresh. Each repair is logged as a warning that names the damaged file.
    """
    remove_temp_files(folder)
    links = planted_links(folder)
    if links:
        moved = quarantine(folder)
        log.warning("%s is a symbolic link or special file; moved the run's files to %s and training run %s afresh", links[0], moved, config.run_id)
    elif (folder / RUN_FILE).exists() or (folder / RUN_FILE).is_symlink():
        try:
            record = RunRecord.read(folder)
        except CorruptArtifactError as error:
            moved = quarantine(folder)
            log.warning("%s; moved it to %s and training run %s afresh", error, moved, config.run_id)
        else:
            return _reopen_member(config, folder, record)
    record = RunRecord(run_id=config.run_id, config_hash=config.config_hash(), config=config.to_dict(), versions=versions())
    _note_segment(folder, record, 0)
    return _Member(config, folder, record)


def _reopen_member(config: TrainConfig, folder: Path, record: RunRecord) -> _Member:
    if record.config_hash != config.config_hash():
        raise CorruptArtifactError(f"{folder / RUN_FILE} holds a different config than run {config.run_id}")
    member = _Member(config, folder, record)
    if record.failed:
        member.result = RunResult(config.run_id, folder, FAILED, reason=record.reason)
        return member
    if record.done:
        damage = damaged_artifacts(folder, record, training_artifacts(config))
        if not damage:
            member.result = RunResult(config.run_id, folder, DONE, already_done=True, train_seconds=record.train_seconds)
            return member
        log.warning("%s; rebuilding run %s", damage[0], config.run_id)
        _reopen_for_rebuild(record)
    member.resume_state = _load_checkpoint(folder, record)
    member.resumed_from = member.resume_state["step"] if member.resume_state else None
    _note_segment(folder, record, member.resumed_from or 0)
    return member


def _reopen_for_rebuild(record: RunRecord) -> None:
    """Turn a done run back into a running one; its validation is dropped with its actor."""
    record.status = RUNNING
    record.eval = None
    record.summary = None
    record.suites = {}
    record.best = None
    for relative in [*TRAINING_ARTIFACTS, *BEST_ARTIFACTS, *VALIDATION_ARTIFACTS, *(r for r in record.artifacts if r.startswith(("eval/suite-", "eval/" + BEST_PREFIX)))]:
        record.artifacts.pop(relative, None)


def _note_segment(folder: Path, record: RunRecord, from_step: int) -> None:
    """Record that a process starts training the run from ``from_step``: the audit trail of resumes."""
    record.history.append(Segment.now(from_step))
    record.write(folder)


CHECKPOINT_DAMAGE = (pickle.UnpicklingError, zipfile.BadZipFile, EOFError, RuntimeError, ValueError, KeyError)
"""What ``torch.load(weights_only=True)`` raises on a file that is not a checkpoint it may load:
a damaged archive, or a pickle that asks for anything but tensors and plain values."""


def _load_checkpoint(folder: Path, record: RunRecord) -> dict | None:
    """The recorded checkpoint's state, or None (with a warning) if there is none or it is damaged."""
    import torch

    entry = record.checkpoint
    if entry is None:
        return None
    try:
        data = read_verified(folder / entry.file, entry.sha256)
        return torch.load(io.BytesIO(data), weights_only=True)
    except CorruptArtifactError as error:
        log.warning("%s; training run %s again from step 0", error, record.run_id)
    except CHECKPOINT_DAMAGE as error:  # matches its checksum, yet refused: written by something else than ddrive
        log.warning("checkpoint %s cannot be loaded (%s); training run %s again from step 0", entry.file, error, record.run_id)
    return None


def _train_group(members: list[_Member], options: TrainOptions, on_progress: ProgressFn | None) -> None:
    from ddrive.learn.trainer import PopulationTrainer

    trainer = PopulationTrainer([m.config for m in members], log_every=options.log_every)
    if members[0].resume_state is not None:
        try:
            trainer.load_member_states([m.resume_state for m in members if m.resume_state is not None])
            for m in members:
                _restore_evaluations(m)
        except (KeyError, TypeError, ValueError, RuntimeError, AttributeError, OverflowError, IndexError) as error:
            # a checkpoint that matches its checksum but not its run (written by something else)
            log.warning("a checkpoint of runs %s does not fit its run (%s); training them again from step 0", ", ".join(m.config.run_id for m in members), repr(error)[:200])
            for m in members:
                m.resume_state, m.resumed_from = None, None
                m.evaluations, m.best_arrays = [], None
            _train_group(members, options, on_progress)
            return
    for m in members:
        m.segment_start = time.perf_counter()
    started, start_step = time.perf_counter(), trainer.step
    total = trainer.total_steps

    watchers = _watchers(members, options, [len(rows) for rows in trainer.recorder.rows])
    live = bool(watchers)

    def report(t: PopulationTrainer) -> None:
        for watcher in watchers:
            watcher.write(t, (t.step - start_step) / max(time.perf_counter() - started, 1e-9))
        if on_progress is None:
            return
        elapsed = max(time.perf_counter() - started, 1e-9)
        recent = [row[3] / row[2] for rows in t.recorder.rows for row in rows[-10:]]
        episodes = sum(len(rows) for rows in t.recorder.rows)
        on_progress(Progress(t.step, total, episodes, float(np.mean(recent)) if recent else None, (t.step - start_step) / elapsed, len(members)))

    report(trainer)
    try:
        while not trainer.done:
            next_checkpoint = min(total, (trainer.step // options.checkpoint_every + 1) * options.checkpoint_every)
            trainer.run(min(next_checkpoint, _next_evaluation(members, trainer.step, total)), on_progress=report if (on_progress or live) else None)
            _evaluate_due(members, trainer, watchers)
            if trainer.step < next_checkpoint and not trainer.done:
                continue
            for i, (member, state) in enumerate(zip(members, trainer.member_states(), strict=True)):
                if trainer.failed[i] is None:
                    _write_checkpoint(member, trainer.step, state | _evaluation_state(member))
    finally:
        for watcher in watchers:
            watcher.close()
    step_tables = trainer.recorder.step_tables()
    for i, member in enumerate(members):
        reason = trainer.failed[i]
        if reason is not None:
            _fail(member, reason)
        else:
            _finish(member, trainer, i, step_tables[i])


def _next_evaluation(members: list[_Member], step: int, total: int) -> int:
    """The next step after ``step`` at which a member evaluates its actor (``total`` if none does before)."""
    every = [m.config.eval_every for m in members if m.config.eval_every]
    return min([total, *((step // e + 1) * e for e in every)])


def _evaluate_due(members: list[_Member], trainer: PopulationTrainer, watchers: list[Any]) -> None:
    """Evaluate the actor of every member that is due at this step (every ``eval_every`` steps and
    at the last), in one batched rollout, and keep each one's best (``ddrive.evaluate.periodic``)."""
    step = trainer.step
    due = [
        i for i, m in enumerate(members)
        if m.config.eval_every and trainer.failed[i] is None and (step % m.config.eval_every == 0 or step == trainer.total_steps)
        and not (m.evaluations and m.evaluations[-1].step == step)
    ]
    if not due:
        return
    from ddrive.evaluate.periodic import evaluate_actors

    arrays = {i: trainer.actor_arrays(i) for i in due}
    points = evaluate_actors([members[i].config for i in due], [arrays[i] for i in due], step)
    for i, point in zip(due, points, strict=True):
        member = members[i]
        best = _best_point(member)
        member.evaluations.append(point)
        if point.better_than(best):
            member.best_arrays = arrays[i]
    for watcher in watchers:
        watcher.write_evaluations(step, {i: p for i, p in zip(due, points, strict=True)})


def _best_point(member: _Member) -> EvalPoint | None:
    from ddrive.evaluate.periodic import best_of

    best = best_of(member.evaluations)
    return None if best is None else member.evaluations[best]


def _evaluation_state(member: _Member) -> dict[str, Any]:
    """What a checkpoint keeps of the evaluations: every point so far and the best actor."""
    if not member.config.eval_every:
        return {}
    import torch

    from ddrive.evaluate.periodic import COLUMNS

    points = torch.tensor([p.to_row() for p in member.evaluations], dtype=torch.float64).reshape(-1, len(COLUMNS))
    best = {name: torch.from_numpy(a.copy()) for name, a in (member.best_arrays or {}).items()}
    return {"evaluation": {"points": points, "best_actor": best}}


def _restore_evaluations(member: _Member) -> None:
    """The evaluations and the best actor of a resumed member, from its checkpoint."""
    state = (member.resume_state or {}).get("evaluation")
    if not member.config.eval_every or state is None:
        return
    from ddrive.evaluate.periodic import COLUMNS, EvalPoint

    points = state["points"]
    if points.ndim != 2 or points.shape[1] != len(COLUMNS):
        raise ValueError(f"the checkpoint's evaluations have shape {tuple(points.shape)}")
    member.evaluations = [EvalPoint.from_row(row) for row in points.tolist()]
    member.best_arrays = {name: t.numpy().copy() for name, t in state["best_actor"].items()} or None
    if bool(member.evaluations) != (member.best_arrays is not None):
        raise ValueError("the checkpoint's evaluations and best actor do not fit together")
    if member.best_arrays is not None:
        from ddrive.store.artifacts import check_actor_layout

        try:
            check_actor_layout(member.best_arrays, member.config, member.folder / CHECKPOINT_DIR)
        except CorruptArtifactError as error:  # the fallback trains the run again from step 0
            raise ValueError(str(error)) from None


def _watchers(members: list[_Member], options: TrainOptions, episodes_before: list[int]) -> list[Any]:
    """What watches the population train: TensorBoard scalars, a Foxglove server (``ddrive.runs.live``)."""
    watchers: list[Any] = []
    if options.tensorboard is not None:
        from ddrive.runs.live import TensorBoardLog

        watchers.append(TensorBoardLog(Path(options.tensorboard), [m.config.run_id for m in members], episodes_before))
    if options.live_port is not None:
        from ddrive.runs.live import FoxgloveLive

        first = members[0].config
        watchers.append(FoxgloveLive(options.live_port, [m.config.run_id for m in members], first.delta, first.robot, episodes_before))
    return watchers


def _add_train_seconds(member: _Member) -> float:
    now = time.perf_counter()
    member.record.train_seconds += now - member.segment_start
    member.segment_start = now
    return member.record.train_seconds


def _write_checkpoint(member: _Member, step: int, state: dict) -> None:
    import torch

    buffer = io.BytesIO()
    torch.save(state, buffer)
    relative = f"{CHECKPOINT_DIR}/step-{step:09d}.pt"
    sha = atomic_write_bytes(member.folder / relative, buffer.getvalue(), member.folder)
    member.record.step, member.record.checkpoint = step, Checkpoint(relative, sha, step)
    _add_train_seconds(member)
    member.record.write(member.folder)
    for old in (member.folder / CHECKPOINT_DIR).glob("step-*.pt"):
        if old.name != Path(relative).name:
            check_inside(member.folder, old).unlink(missing_ok=True)


def _write_best(member: _Member) -> None:
    """The best actor, the table of every evaluation, and the best one's entry in the record."""
    from ddrive.evaluate.periodic import PERIODIC_SEED, best_of

    config, folder, record = member.config, member.folder, member.record
    best = best_of(member.evaluations)
    assert best is not None and member.best_arrays is not None  # the last step is always evaluated
    write_artifact(folder, record, BEST_ACTOR_FILE, actor_bytes(config, member.best_arrays))
    write_artifact(folder, record, EVALUATIONS_PARQUET, evaluations_parquet(config, member.evaluations, best))
    point = {k: (v if np.isfinite(v) else None) for k, v in member.evaluations[best].to_dict().items()}
    record.best = {"file": BEST_ACTOR_FILE, **point, "evaluations": len(member.evaluations), "tests": config.eval_tests, "seed": PERIODIC_SEED}


def _fail(member: _Member, reason: str) -> None:
    member.record.status, member.record.reason = FAILED, reason
    seconds = _add_train_seconds(member)
    member.record.write(member.folder)
    log.warning("run %s failed: %s", member.config.run_id, reason)
    member.result = RunResult(member.config.run_id, member.folder, FAILED, reason=reason, resumed_from=member.resumed_from, train_seconds=seconds)


def _finish(member: _Member, trainer: PopulationTrainer, index: int, step_table: np.ndarray) -> None:
    """Write the actor, the episode table and the episode log, then mark the run done."""
    config, folder, record = member.config, member.folder, member.record
    write_artifact(folder, record, ACTOR_FILE, actor_bytes(config, trainer.actor_arrays(index)))
    episodes = trainer.recorder.episode_table(index)
    write_artifact(folder, record, EPISODES_PARQUET, episodes_parquet(config, episodes))
    write_artifact(folder, record, EPISODES_MCAP, episodes_mcap(config, step_table))
    if config.eval_every:
        _write_best(member)
    record.status = DONE
    record.summary = {"episodes": int(len(episodes["episode"])), "steps": trainer.step}
    seconds = _add_train_seconds(member)
    record.write(folder)
    member.result = RunResult(config.run_id, folder, DONE, resumed_from=member.resumed_from, train_seconds=seconds)
