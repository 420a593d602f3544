"""ddrive: DDPG for parking a differential-drive robot, after Bernat et al. (2022).

Importing ddrive registers the Gymnasium environment ``ddrive/DiffDrive-v0``.
"""

from __future__ import annotations

import contextlib

__version__ = "0.1.0"


def _register_gymnasium_env() -> None:
    # gymnasium is a dependency, but the core stays importable without it
    with contextlib.suppress(ImportError):
        import ddrive.integrations.gym_env  # noqa: F401  (registers on import)


_register_gymnasium_env()
