"""Classical reference controllers, behind the same interface as a trained actor.

Each is a policy: states (n, 3) → actions (n, 2) in the input type's units, within the robot's
limits, with ``reset()`` where it remembers anything between calls. ``make_controller`` builds one
by name for an input type and a robot preset, with its options (``key=value`` settings of its
frozen options dataclass), deciding every ``period`` seconds where it has one and holding its
command in between:

- ``aicardi``: the Lyapunov law of Aicardi et al. (1995), every step (``aicardi``);
- ``graceful``: Park and Kuipers' smooth law as Nav2's Graceful Controller parks (``graceful``);
- ``mppi``: model-predictive path integral control (Williams et al., 2017) as Nav2's MPPI
  controller, batched over the tests (``mppi``);
- ``nmpc``: nonlinear MPC solved by IPOPT through CasADi, the optional ``[mpc]`` extra (``nmpc``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict

from ddrive.errors import choice_error
from ddrive.evaluate.controllers.aicardi import AicardiController, AicardiGains
from ddrive.evaluate.controllers.graceful import GracefulController, GracefulOptions
from ddrive.evaluate.controllers.mppi import MppiController, MppiOptions
from ddrive.evaluate.controllers.nmpc import NmpcController, NmpcOptions
from ddrive.evaluate.controllers.shared import decision_steps, with_options
from ddrive.sim.model import DEFAULT_PARAMS, DiffDriveParams, InputType
from ddrive.sim.rollout import Policy, held_policy

CONTROLLERS = {
    "aicardi": (AicardiController, AicardiGains),
    "graceful": (GracefulController, GracefulOptions),
    "mppi": (MppiController, MppiOptions),
    "nmpc": (NmpcController, NmpcOptions),
}
"""Each controller's class and its options dataclass, by name."""

__all__ = ["CONTROLLERS", "AicardiController", "AicardiGains", "GracefulController", "GracefulOptions", "MppiController", "MppiOptions", "NmpcController", "NmpcOptions", "controller_options", "controller_policy", "make_controller"]


def controller_options(name: str, settings: Mapping[str, str] | None = None):
    """The options of controller ``name``: its defaults with ``settings`` applied."""
    if name not in CONTROLLERS:
        raise choice_error("controller", name, list(CONTROLLERS))
    return with_options(CONTROLLERS[name][1](), settings or {})


def controller_policy(name: str, input_type: InputType, params: DiffDriveParams = DEFAULT_PARAMS, settings: Mapping[str, str] | None = None) -> tuple[Policy, int]:
    """A reference controller by name, with ``settings`` (``key=value`` options), one decision per
    call, and its decision period in steps of ΔT: a rollout holds it as it holds a run's actor
    (``run_scenario``'s ``repeat``), so its c-th decision sees a scenario's c-th noise draw, as a run's does."""
    options = controller_options(name, settings)
    controller = CONTROLLERS[name][0](input_type, params, options)
    return controller, decision_steps(getattr(options, "period", None), params)


def make_controller(name: str, input_type: InputType, params: DiffDriveParams = DEFAULT_PARAMS, settings: Mapping[str, str] | None = None) -> Policy:
    """A reference controller by name, with ``settings``, called every ΔT step and held for its period."""
    return held_policy(*controller_policy(name, input_type, params, settings))


def changed_options(name: str, settings: Mapping[str, str] | None) -> dict:
    """The options ``settings`` change from controller ``name``'s defaults (flattened ``group.key``)."""
    flat = _flatten(asdict(controller_options(name, settings)))
    defaults = _flatten(asdict(controller_options(name)))
    return {key: value for key, value in flat.items() if value != defaults[key]}


def _flatten(values: dict, prefix: str = "") -> dict:
    out: dict = {}
    for key, value in values.items():
        out |= _flatten(value, f"{prefix}{key}.") if isinstance(value, dict) else {prefix + key: value}
    return out


