"""Training-time randomisation of the robot: what differs from the nominal robot, episode by episode.

A ``DomainSpec`` says how one robot's training episodes may differ: a latency from the
observation to the wheels, a true wheel radius and half-track off the nominal ones, and a range
of start radii. ``EpisodeDomains`` draws each robot's values for each of its episodes from the
robot's own stream (``ddrive.rng``, stream ``domain``, counter = the episode), so an episode's
draws depend on nothing but its seed and index: a member draws what it would draw alone, and a
resumed run draws them again. Observation noise and the last-action inputs are the trainer's
(what the networks see); this module is what the robot does.

The mechanisms are those of the robustness suite (``ddrive.suites``), so training and the suite
mean the same thing by a latency or a mismatch:

- latency d (whole steps of ΔT): the action computed at step t reaches the wheels at t + d;
  until the episode's first action arrives the robot stands still. With actions held for a
  period of R steps, period k's first d mod R steps run the command of period k − ⌈d/R⌉ and the
  rest that of period k − ⌊d/R⌋ (``schedule``);
- mismatch: wheel speeds move the robot through the true J; a U command (ω, v) goes to the
  wheels through the nominal J and comes out through the true one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ddrive import rng
from ddrive.errors import ConfigError
from ddrive.model import DiffDriveParams, Spawn

DOMAIN_STREAM = "domain"


@dataclass(frozen=True)
class DomainSpec:
    """How one robot's training episodes differ from the nominal robot; all off is the paper's."""

    latency_steps: tuple[int, int] = (0, 0)
    """The range of each episode's latency, in steps of ΔT (both ends included), at most an
    episode's steps (``EpisodeDomains`` refuses more)."""
    wheel_radius_spread: float = 0.0
    """Each episode's wheel radius is the nominal one × (1 + u·spread), u uniform in [−1, 1]."""
    half_track_spread: float = 0.0
    spawn_radius: tuple[float, float] | None = None
    """Each episode's start radius, uniform in [low, high] on the circle (over the disc of radius high); None: the robot's."""

    @property
    def active(self) -> bool:
        return self.latency_steps != (0, 0) or bool(self.wheel_radius_spread) or bool(self.half_track_spread) or self.spawn_radius is not None


class EpisodeDomains:
    """The current episode's latency, wheel radius and half-track of every robot, and the
    commands still on their way to its wheels."""

    def __init__(self, specs: Sequence[DomainSpec], seeds: Sequence[int], params: DiffDriveParams, is_omega: np.ndarray) -> None:
        self.params, self.is_omega = params, np.asarray(is_omega, dtype=bool)
        self._keys = rng.stream_keys(seeds, DOMAIN_STREAM)
        self._low = np.array([s.latency_steps[0] for s in specs], dtype=np.int64)
        latencies = [s.latency_steps for s in specs]
        bad = [(low, high) for low, high in latencies if not 0 <= low <= high <= params.max_episode_steps]
        if bad:  # the commands on their way are held per step of latency: beyond an episode they are only memory
            raise ConfigError(f"latency steps must satisfy 0 <= low <= high <= {params.max_episode_steps} (the episode's steps), got {bad[0]}")
        self._high = np.array([s.latency_steps[1] for s in specs], dtype=np.int64)
        self._wheel_spread = np.array([s.wheel_radius_spread for s in specs])
        self._track_spread = np.array([s.half_track_spread for s in specs])
        self._radius = [s.spawn_radius for s in specs]
        n = len(specs)
        self.delay = np.zeros(n, dtype=np.int64)
        self.wheel_radius = np.full(n, params.wheel_radius)
        self.half_track = np.full(n, params.half_track)
        self.sent: np.ndarray | None = None
        """[P, H, 2] the true body velocities commanded in the last H periods, newest first (zeros before the first)."""

    def begin(self, robots: np.ndarray, episodes: np.ndarray) -> None:
        """Draw the new episodes' latency, wheel radius and half-track; nothing is on its way yet."""
        if len(robots) == 0:
            return
        u = rng.uniforms(self._keys[robots], episodes, 3)
        span = self._high[robots] - self._low[robots] + 1
        self.delay[robots] = self._low[robots] + np.minimum((u[:, 0] * span).astype(np.int64), span - 1)
        self.wheel_radius[robots] = self.params.wheel_radius * (1.0 + (2.0 * u[:, 1] - 1.0) * self._wheel_spread[robots])
        self.half_track[robots] = self.params.half_track * (1.0 + (2.0 * u[:, 2] - 1.0) * self._track_spread[robots])
        if self.sent is not None:
            self.sent[robots] = 0.0

    def start_positions(self, robots: np.ndarray, unit: np.ndarray, spawn_u: np.ndarray, kinds: Sequence[Spawn]) -> np.ndarray:
        """Start states (len(robots), 3) from the nominal draws: the start on the unit circle
        (``unit``) moved to each episode's radius, drawn from the spawn stream's third uniform."""
        out = unit.copy()
        for i, r in enumerate(robots):
            radii = self._radius[r]
            if radii is None:
                continue
            low, high = radii
            if kinds[r] is Spawn.CIRCLE:
                radius = low + (high - low) * spawn_u[i, 2]
                out[i, 1:] = unit[i, 1:] / self.params.spawn_radius * radius
            else:  # the unit-disc start, stretched to the disc of radius high
                out[i, 1:] = unit[i, 1:] / self.params.spawn_radius * high
        return out

    def body_velocity(self, applied: np.ndarray) -> np.ndarray:
        """[ω, v] of the commands (P, 2) as the true wheels execute them."""
        r, b = self.wheel_radius, self.half_track
        nominal_r, nominal_b = self.params.wheel_radius, self.params.half_track
        omega, v = applied[:, 0], applied[:, 1]
        # U commands reach the wheels through the nominal J⁻¹ (model.body_to_wheels) …
        right_u, left_u = (omega * nominal_b + 2 * v) / (2 * nominal_r), (2 * v - omega * nominal_b) / (2 * nominal_r)
        right = np.where(self.is_omega, applied[:, 0], right_u)
        left = np.where(self.is_omega, applied[:, 1], left_u)
        # … and every wheel speed moves the robot through the true J (model.wheels_to_body).
        return np.stack([r / b * (right - left), r / 2 * (right + left)], axis=-1)

    def schedule(self, command: np.ndarray, repeat: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """This period's two segments: (the first segment's [ω, v], its length in steps, the
        second's [ω, v]), and the command recorded as sent."""
        repeat = np.asarray(repeat, dtype=np.int64)
        depth = int(max(1, math.ceil(int(self._high.max()) / int(repeat.min())))) if self._high.max() > 0 else 1
        if self.sent is None or self.sent.shape[1] < depth:
            self.sent = np.zeros((len(command), depth, 2))
        behind, switch = self.delay // repeat, self.delay % repeat  # periods back of the second segment; steps of the first
        history = np.concatenate([command[:, None, :], self.sent], axis=1)  # [P, 1 + H, 2]: periods k, k − 1, …
        rows = np.arange(len(command))
        second = history[rows, behind]
        first = history[rows, np.minimum(behind + 1, history.shape[1] - 1)]
        self.sent = history[:, : self.sent.shape[1]].copy()
        return first, switch, second
