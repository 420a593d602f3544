"""The Ray backend of ``ddrive sweep``: the same worker chunks as Ray tasks on a cluster.

Every node must see the store at the same path (a shared file system). Each chunk is a task of
one CPU, and there are as many chunks as the cluster has CPUs (unless ``--jobs`` says
otherwise). Tasks send their progress events to the driver through a queue that lives on the
driver's node. A task on a node that dies is run again by Ray on another node: it skips the runs
that are finished and resumes the others from their checkpoints, so no run is trained twice.
Ray is an optional extra (``pip install "ddrive[ray]"``) and is imported only here.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Callable
from typing import Any

from ddrive.errors import ConfigError, DDriveError

log = logging.getLogger("ddrive")

TASK_RETRIES = 3
"""How often Ray runs a task again after its node or worker died."""


def _ray() -> Any:
    try:
        import ray
    except ImportError:
        raise ConfigError("the ray backend needs Ray, which is not installed: pip install 'ddrive[ray]'") from None
    return ray


def connect(address: str | None) -> int:
    """Join the cluster at ``address`` (or start a local Ray instance); return its CPUs."""
    ray = _ray()
    if not ray.is_initialized():
        try:
            ray.init(address=address, include_dashboard=False, log_to_driver=False, configure_logging=False)
        except (ConnectionError, RuntimeError, ValueError) as error:
            raise ConfigError(f"cannot connect to the Ray cluster at {address}: {error}") from None
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


def _task(work: Callable[..., list[tuple[str, str]]], config_dicts: list[dict], store_root: str, options: dict, n_tests: int, events: Any) -> list[tuple[str, str]]:
    def report(event: tuple) -> None:
        with contextlib.suppress(Exception):  # progress is best effort: a full or lost queue must not stop training
            events.put_nowait(event)

    return work(config_dicts, store_root, options | {"threads": 1}, n_tests, report=report)


def run_chunks(work: Callable[..., list[tuple[str, str]]], payload: list[tuple], address: str | None, tracker: Any) -> None:
    """Run ``work`` on every chunk as a Ray task of one CPU (``ddrive.sweep.runner.work_chunk``:
    passed in, as this module sits below the runner), forwarding their progress events to ``tracker``."""
    ray = _ray()
    from ray.util.queue import Empty, Queue
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    connect(address)
    here = NodeAffinitySchedulingStrategy(node_id=ray.get_runtime_context().get_node_id(), soft=False)
    events = Queue(actor_options={"num_cpus": 0, "scheduling_strategy": here})
    remote = ray.remote(num_cpus=1, max_retries=TASK_RETRIES)(_task)
    pending = [remote.remote(work, *item, events) for item in payload]
    try:
        while pending:
            finished, pending = ray.wait(pending, timeout=0.5)
            _drain(events, Empty, tracker)
            for ref in finished:
                try:
                    ray.get(ref)
                except ray.exceptions.RayError as error:  # a task that failed for good: its runs are left for a rerun
                    log.warning("a sweep task failed on the Ray cluster (%s); rerun the sweep to finish its runs", type(error).__name__)
                except DDriveError:
                    raise
        _drain(events, Empty, tracker)
    finally:
        ray.kill(events.actor)


def _drain(events: Any, empty: type[Exception], tracker: Any) -> None:
    while True:
        try:
            tracker.event(events.get_nowait())
        except empty:
            return
