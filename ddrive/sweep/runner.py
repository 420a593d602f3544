"""Run a sweep: train and validate every run of a grid (or of one shard of it) in a store.

Runs are split among ``jobs`` worker processes; each trains its share as one population per
``TrainConfig.population_key`` and validates every run as soon as it is trained. Each run is
locked while a process works on it, so sweeps started at once on one store share the work
and never train a run twice; a rerun skips finished runs (after checking their checksums)
and resumes interrupted ones from their checkpoints.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import os
import platform
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ddrive.errors import (
    BusyError,
    ConfigError,
    CorruptArtifactError,
    DDriveError,
    NotFoundError,
)
from ddrive.evaluate.indicators import DEFAULT_TESTS
from ddrive.learn.config import TrainConfig
from ddrive.runs.training import TrainOptions, train_population
from ddrive.runs.validation import evaluate_runs, is_evaluated
from ddrive.store.artifacts import damaged_artifacts, training_artifacts
from ddrive.store.files import Store, atomic_write_json, file_lock, now_iso, read_verified, remove_temp_files, run_lock
from ddrive.store.inventory import drop_checkpoints
from ddrive.store.record import DONE, RunRecord
from ddrive.sweep.grid import SweepSpec, shard, sweep_id

log = logging.getLogger("ddrive")

SWEEP_LOG_EVERY = 50
"""Sweeps log every 50th training episode to MCAP by default (4 of a paper run's 200)."""


@dataclass
class SweepProgress:
    """A snapshot for progress displays, across all workers."""

    runs_total: int
    runs_done: int
    run_steps_total: int
    run_steps_done: int
    run_steps_per_second: float


@dataclass
class SweepResult:
    sweep_id: str
    record_path: Path
    runs: list[dict[str, Any]]
    wall_seconds: float
    counts: dict[str, int] = field(default_factory=dict)


ProgressFn = Callable[[SweepProgress], None]


def run_sweep(
    spec: SweepSpec,
    store: Store,
    jobs: int | None = None,
    shard_index: int = 0,
    shard_count: int = 1,
    n_tests: int = DEFAULT_TESTS,
    options: TrainOptions | None = None,
    backend: str = "local",
    address: str | None = None,
    on_progress: ProgressFn | None = None,
) -> SweepResult:
    """Train and validate the shard's runs; return what each run ended as."""
    if backend not in ("local", "ray"):
        raise ConfigError(f"unknown backend {backend!r}; allowed: 'local', 'ray'")
    if jobs is not None and jobs < 1:
        raise ConfigError(f"jobs must be >= 1, got {jobs}")
    cores = available_cores()
    if jobs is None:
        jobs = cores
        if backend == "ray":  # one chunk per CPU of the cluster, not of this machine
            from ddrive.sweep.ray_backend import connect

            jobs = connect(address)
    options = options or TrainOptions(log_every=SWEEP_LOG_EVERY)
    options = TrainOptions(options.checkpoint_every, options.log_every, threads=max(1, cores // jobs), tensorboard=options.tensorboard)
    store.ensure_writable()
    configs = shard(spec.configs(), shard_index, shard_count)
    from ddrive.learn.engines import prepare_engines

    prepare_engines(c.engine for c in configs)  # fails now, before any worker starts, if an engine cannot run here; builds it once
    identity = sweep_id(spec, shard_index, shard_count)
    record_path = store.folder("sweeps") / f"{identity}.json"
    started_at, started = now_iso(), time.perf_counter()
    _write_record(record_path, identity, spec, shard_index, shard_count, configs, store, started_at, None)
    pending = [c for c in configs if not _finished(store, c, n_tests)]
    for config in configs:
        if config not in pending:
            _drop_damaged_checkpoint(store.run_dir(config.run_id))
    tracker = _Tracker(len(configs), len(configs) - len(pending), configs[0].steps if configs else 0, on_progress)
    chunks = [pending[i::jobs] for i in range(jobs) if pending[i::jobs]]
    payload = [([c.to_dict() for c in chunk], str(store.root), asdict(options), n_tests) for chunk in chunks]
    if backend == "ray":
        from ddrive.sweep.ray_backend import run_chunks

        run_chunks(work_chunk, payload, address, tracker)
    elif len(payload) <= 1:
        for item in payload:
            work_chunk(*item, report=tracker.event)
    else:
        _run_processes(payload, tracker)
    # Runs that another sweep held: wait for it to release them, then finish what is left.
    leftovers = [c for c in configs if not _finished(store, c, n_tests) and _status(store, c) != "failed"]
    for config in leftovers:
        with run_lock(store.run_dir(config.run_id), wait=True):
            pass
    leftovers = [c for c in leftovers if not _finished(store, c, n_tests)]
    if leftovers:
        work_chunk([c.to_dict() for c in leftovers], str(store.root), asdict(options), n_tests, report=tracker.event)
    runs = _write_record(record_path, identity, spec, shard_index, shard_count, configs, store, started_at, time.perf_counter() - started)
    from ddrive.store.index import build_index

    build_index(store)  # one table per kind for pandas, polars and duckdb
    counts: dict[str, int] = {}
    for run in runs:
        counts[run["status"]] = counts.get(run["status"], 0) + 1
    return SweepResult(identity, record_path, runs, time.perf_counter() - started, counts)


def available_cores() -> int:
    """The cores this process may run on: its CPU affinity (taskset, Slurm, cgroups), not the machine's count."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def work_chunk(config_dicts: list[dict], store_root: str, options: dict, n_tests: int, report: Callable[[tuple], None]) -> list[tuple[str, str]]:
    """Train and validate some runs of a sweep (one worker's share); report events as they happen."""
    configs = [TrainConfig.from_dict(d) for d in config_dicts]
    store = Store(store_root)
    train_options = TrainOptions(**options)
    groups: dict[tuple, list[TrainConfig]] = {}
    for config in configs:
        groups.setdefault(config.population_key(), []).append(config)
    outcome = []
    for group in groups.values():
        results = train_population(group, store, train_options, functools.partial(_report_progress, report, len(group)), skip_busy=True)
        trained_steps = sum(group[i].steps for i, r in enumerate(results) if r.status != "busy" and not r.already_done)
        report(("trained", _worker(), trained_steps))
        trained = [r for r in results if r.status == DONE]
        to_evaluate = [r.path for r in trained if not is_evaluated(r.path, RunRecord.read(r.path), n_tests)]
        evaluate_runs(to_evaluate, store, n_tests, skip_busy=True)
        for result in results:
            if result.status != "busy":
                report(("finished", result.run_id, result.status))
            outcome.append((result.run_id, result.status))
    return outcome


def _worker() -> str:
    """This process, unique across the nodes of a cluster."""
    return f"{platform.node()}:{os.getpid()}"


def _report_progress(report: Callable[[tuple], None], runs: int, progress) -> None:
    report(("progress", _worker(), progress.step, runs))


class _Tracker:
    """Adds up progress events from every worker.

    Events: ("progress", worker, step, runs) while a population trains; ("trained", worker,
    run-steps) when it has finished; ("finished", run_id, status) when a run is validated.
    """

    def __init__(self, runs_total: int, runs_done: int, steps: int, on_progress: ProgressFn | None) -> None:
        self.runs_total, self.runs_initially_done, self.steps = runs_total, runs_done, steps
        self.on_progress = on_progress
        self.finished: set[str] = set()  # a task run again after its node died reports its runs again
        self.current: dict[str, int] = {}  # run-steps of the population a worker is training now
        self.completed: dict[str, int] = {}  # run-steps of the populations it has finished
        self.started = time.perf_counter()
        self.initial_steps = runs_done * steps

    def event(self, event: tuple) -> None:
        kind, *rest = event
        if kind == "progress":
            worker, step, runs = rest
            self.current[worker] = step * runs
        elif kind == "trained":
            worker, run_steps = rest
            self.completed[worker] = self.completed.get(worker, 0) + run_steps
            self.current[worker] = 0
        elif kind == "finished":
            self.finished.add(rest[0])
        if self.on_progress is not None:
            self.on_progress(self.snapshot())

    def snapshot(self) -> SweepProgress:
        done_here = sum(self.current.values()) + sum(self.completed.values())
        elapsed = max(time.perf_counter() - self.started, 1e-9)
        runs_done = min(self.runs_total, self.runs_initially_done + len(self.finished))
        return SweepProgress(self.runs_total, runs_done, self.runs_total * self.steps, self.initial_steps + done_here, done_here / elapsed)


_EVENTS = None
"""The worker's queue of progress events to the sweep process (set by ``_worker_init``)."""


def _worker_init(events=None) -> None:
    """Workers die with the sweep process, so a killed sweep leaves no orphan holding locks."""
    global _EVENTS
    _EVENTS = events
    try:
        import ctypes
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _process_entry(*item):
    return work_chunk(*item, report=_EVENTS.put)


def _run_processes(payload: list[tuple], tracker: _Tracker) -> None:
    import multiprocessing as mp
    import queue as queue_module
    from concurrent.futures import ProcessPoolExecutor

    context = mp.get_context("spawn")
    events = context.Queue()  # handed to the workers at start: no manager process to outlive a killed sweep
    with ProcessPoolExecutor(max_workers=len(payload), mp_context=context, initializer=_worker_init, initargs=(events,)) as pool:
        futures = [pool.submit(_process_entry, *item) for item in payload]
        while not all(f.done() for f in futures):
            with contextlib.suppress(queue_module.Empty):
                tracker.event(events.get(timeout=0.2))
        errors = [f.exception() for f in futures if f.exception() is not None]
    while True:
        try:
            tracker.event(events.get_nowait())
        except queue_module.Empty:
            break
    if errors:
        error = errors[0]
        raise error if isinstance(error, DDriveError) else DDriveError(f"a sweep worker failed: {error!r}")


def _status(store: Store, config: TrainConfig) -> str | None:
    try:
        return RunRecord.read(store.run_dir(config.run_id)).status
    except (NotFoundError, CorruptArtifactError):
        return None


def _finished(store: Store, config: TrainConfig, n_tests: int) -> bool:
    """Done and validated with every checksum verified; failed runs count as finished.

    A run with a damaged record or artifact is not finished: training rebuilds it (see
    ``pipeline._open_member``) and validation runs again.
    """
    folder = store.run_dir(config.run_id)
    try:
        record = RunRecord.read(folder)
    except (NotFoundError, CorruptArtifactError):
        return False
    if record.failed:
        return True
    if not record.done or damaged_artifacts(folder, record, training_artifacts(config)):
        return False
    return is_evaluated(folder, record, n_tests)


def _drop_damaged_checkpoint(folder: Path) -> None:
    """A finished run does not need its checkpoint: a damaged one is removed, as ``ddrive store gc`` would."""
    checkpoint = RunRecord.read(folder).checkpoint
    if checkpoint is None:
        return
    try:
        read_verified(folder / checkpoint.file, checkpoint.sha256)
    except CorruptArtifactError as error:
        try:
            with run_lock(folder):
                record = RunRecord.read(folder)  # again, under the lock: another process may have written it
                if record.checkpoint == checkpoint:
                    log.warning("%s; run %s is finished and does not need it: removed", error, record.run_id)
                    drop_checkpoints(folder, record)
        except BusyError:
            pass


def _write_record(path, identity, spec, shard_index, shard_count, configs, store, started_at, wall_seconds) -> list[dict]:
    runs = []
    for config in configs:
        try:
            record: RunRecord | None = RunRecord.read(store.run_dir(config.run_id))
        except (NotFoundError, CorruptArtifactError):
            record = None
        status, reason, evaluation = (record.status, record.reason, record.eval) if record else ("pending", None, None)
        runs.append({"run_id": config.run_id, "status": status, "reason": reason, "eval": evaluation})
    with file_lock(path.with_name(f".{path.name}.lock"), True, f"sweep record {path.name}"):
        remove_temp_files(path.parent, path.name)
        atomic_write_json(
            path,
            {
                "sweep_id": identity,
                "spec": spec.to_dict(),
                "shard": f"{shard_index}/{shard_count}",
                "started": started_at,
                "updated": now_iso(),
                "wall_seconds": wall_seconds,
                "runs": runs,
            },
            store.root,
        )
    return runs
