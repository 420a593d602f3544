"""The robot one front end drives, parsed once.

``DiffDriveEnv``, ``DiffDriveVectorEnv`` and the demo behind ``ddrive env rollout`` take the same
options: the input type, the cost, δ, the profile, the spawn and the robot's parameters. Each
builds one ``RobotOptions`` from them, which checks them, and reads everything it needs from it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ddrive.errors import ConfigError
from ddrive.sim.env import RobotSpec
from ddrive.sim.model import DEFAULT_PARAMS, DiffDriveParams, effective_limits


@dataclass(frozen=True)
class RobotOptions:
    """What a robot is asked to do (``spec``: input type, cost, δ, profile, spawn) and what it is (``params``)."""

    spec: RobotSpec = field(default_factory=RobotSpec)
    params: DiffDriveParams = DEFAULT_PARAMS

    def __post_init__(self) -> None:
        if not isinstance(self.spec, RobotSpec):
            raise ConfigError(f"spec must be a RobotSpec, got {type(self.spec).__name__}")
        if not isinstance(self.params, DiffDriveParams):
            raise ConfigError(f"params must be a DiffDriveParams, got {type(self.params).__name__}")

    @classmethod
    def parse(cls, params: DiffDriveParams = DEFAULT_PARAMS, **options: Any) -> RobotOptions:
        """The options as a front end takes them: ``options`` are ``RobotSpec``'s fields, as names
        (``"U"``, ``"bounded"``) or values, which ``RobotSpec`` parses and checks; the rest its defaults."""
        return cls(RobotSpec(**options), params)

    @property
    def limits(self) -> np.ndarray:
        """The action bound that is enforced, shape (2,): the robot's limits, or infinity for the paper profile."""
        return effective_limits(self.spec.input_type, self.spec.profile, self.params)
