"""Fault injection for the test suite: kill the process, or fail a write, at a named moment.

Off unless the environment variable ``DDRIVE_FAULTS`` is set, and then it only acts at the
points the store and the pipeline mark with :func:`point`. ``DDRIVE_FAULTS`` holds one action:

- ``trace:FILE`` appends the name of every point reached to FILE (one per line);
- ``kill:NAME:N`` SIGKILLs the whole process group at the N-th time point NAME is reached,
  as ``kill -9`` of a command and its workers would;
- ``enospc:NAME:N`` makes that write fail as a full disk does (``OSError(ENOSPC)``).

Point names are ``<artifact>:<stage>`` for writes, where artifact is ``checkpoint``,
``run.json``, ``actor.safetensors``, ``episodes.parquet``, ``episodes.mcap``,
``tests.parquet``, ``tests.mcap``, ``sweep.json`` or ``index`` (the store's index tables), and stage is ``partial`` (half the
bytes are in the temporary file), ``synced`` (all of them, not yet renamed) or ``renamed``
(in place, not yet recorded); and ``validation`` (a validation has been computed, nothing of
it written yet). Counters are per process.
"""

from __future__ import annotations

import errno
import os
import signal
from collections import Counter
from pathlib import Path

ENV = "DDRIVE_FAULTS"
_hits: Counter[str] = Counter()


def artifact_kind(path: Path) -> str:
    """The point-name prefix of a file the store writes."""
    if path.parent.name == "checkpoints":
        return "checkpoint"
    if path.parent.name == "sweeps":
        return "sweep.json"
    if path.parent.name == "index":
        return "index"
    return path.name


def point(name: str) -> None:
    """Mark a moment where a fault may be injected; a no-op unless ``DDRIVE_FAULTS`` asks for one."""
    spec = os.environ.get(ENV)
    if not spec:
        return
    action, _, rest = spec.partition(":")
    if action == "trace":
        with open(rest, "a") as trace:
            trace.write(name + "\n")
        return
    target, _, count = rest.rpartition(":")
    if target != name:
        return
    _hits[name] += 1
    if _hits[name] != int(count):
        return
    if action == "kill":
        try:
            os.killpg(os.getpgid(0), signal.SIGKILL)
        finally:
            os.kill(os.getpid(), signal.SIGKILL)
    if action == "enospc":
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
