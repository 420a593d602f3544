"""The Ray backend of ``ddrive sweep``: the same worker chunks as Ray tasks on a cluster.

Every node must see the store at the same path (a shared file system). Ray is an optional
extra (``pip install "ddrive[ray]"``) and is imported only here.
"""

from __future__ import annotations

from ddrive.errors import ConfigError


def _task(config_dicts: list[dict], store_root: str, options: dict, n_tests: int) -> list[tuple[str, str]]:
    from ddrive.sweep.runner import work_chunk

    return work_chunk(config_dicts, store_root, options | {"threads": 1}, n_tests, report=lambda event: None)


def run_chunks(payload: list[tuple], address: str | None, tracker) -> None:
    """Run every chunk as a Ray task of one CPU and report each run as its chunk finishes."""
    try:
        import ray
    except ImportError:
        raise ConfigError("the ray backend needs Ray, which is not installed: pip install 'ddrive[ray]'") from None
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False, configure_logging=False)
    remote = ray.remote(num_cpus=1)(_task)
    pending = [remote.remote(*item) for item in payload]
    while pending:
        finished, pending = ray.wait(pending, timeout=1.0)
        for ref in finished:
            for run_id, status in ray.get(ref):
                if status != "busy":
                    tracker.event(("finished", run_id, status))
