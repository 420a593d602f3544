"""ddrive: DDPG for parking a differential-drive robot, after Bernat et al. (2022).

Importing ddrive registers the Gymnasium environment ``ddrive/DiffDrive-v0``.
"""

from __future__ import annotations

__version__ = "0.1.0"


def _register_gymnasium_env() -> None:
    try:
        import ddrive.gym_env  # noqa: F401  (registers on import)
    except ImportError:  # gymnasium is a dependency, but keep the core importable without it
        pass


_register_gymnasium_env()
