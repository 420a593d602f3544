"""A top-down drawing of the robot in its world, as an RGB uint8 array (``render_mode="rgb_array"``).

Pure NumPy and fast enough for video (a frame is a copy of a cached background plus a few
hundred pixels): the world and its walls, a 1 m grid, the goal region Q_s and the goal heading,
the robot's trail, the robot and its heading. Kept out of the environment, which only calls it.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from ddrive.sim.model import DiffDriveParams
from ddrive.sim.rewards import vicinity

RENDER_SIZE = 256
"""Pixels of the square frame."""
MARGIN = 0.1
"""Metres of floor drawn beyond the walls."""

FLOOR = (236, 236, 236)
GRID = (215, 215, 215)
WALL = (60, 60, 60)
GOAL = (40, 160, 60)
TRAIL = (70, 110, 200)
ROBOT = (200, 50, 40)


def _scale(params: DiffDriveParams, size: int) -> tuple[float, float]:
    half = max(params.x_max, params.y_max) + MARGIN
    return half, size / (2 * half)


def _pixels(x: np.ndarray, y: np.ndarray, params: DiffDriveParams, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Image columns and rows of world points (y up)."""
    half, per_metre = _scale(params, size)
    return (np.asarray(x) + half) * per_metre, (half - np.asarray(y)) * per_metre


def _disk(image: np.ndarray, col: float, row: float, radius: float, colour: tuple[int, int, int]) -> None:
    size = image.shape[0]
    r0, r1 = max(0, int(row - radius - 1)), min(size, int(row + radius + 2))
    c0, c1 = max(0, int(col - radius - 1)), min(size, int(col + radius + 2))
    if r0 >= r1 or c0 >= c1:
        return
    rows, cols = np.ogrid[r0:r1, c0:c1]
    inside = (rows - row) ** 2 + (cols - col) ** 2 <= radius**2
    image[r0:r1, c0:c1][inside] = colour


def _segment(image: np.ndarray, start: tuple[float, float], end: tuple[float, float], colour: tuple[int, int, int], width: float = 1.0) -> None:
    length = math.hypot(end[0] - start[0], end[1] - start[1])
    for t in np.linspace(0.0, 1.0, max(2, int(length * 2))):
        _disk(image, start[0] + t * (end[0] - start[0]), start[1] + t * (end[1] - start[1]), width / 2, colour)


@functools.lru_cache(maxsize=8)
def _background(params: DiffDriveParams, delta: float, size: int) -> np.ndarray:
    image = np.empty((size, size, 3), dtype=np.uint8)
    image[:] = FLOOR
    half, per_metre = _scale(params, size)
    for metre in range(-math.floor(half), math.floor(half) + 1):
        col, row = _pixels(np.array(metre), np.array(metre), params, size)
        image[:, int(np.clip(col, 0, size - 1))] = GRID
        image[int(np.clip(row, 0, size - 1)), :] = GRID
    (left, right), (top, bottom) = _pixels(np.array([-params.x_max, params.x_max]), np.array([params.y_max, -params.y_max]), params, size)
    for a, b in (((left, top), (right, top)), ((right, top), (right, bottom)), ((right, bottom), (left, bottom)), ((left, bottom), (left, top))):
        _segment(image, a, b, WALL, 2.0)
    goal = vicinity(delta)
    centre = _pixels(np.array(0.0), np.array(0.0), params, size)
    _disk(image, float(centre[0]), float(centre[1]), max(3.0, goal.d_s * per_metre), GOAL)
    for side in (-goal.alpha_s, goal.alpha_s):  # the goal heading's tolerance, as a wedge along +x
        tip = _pixels(np.array(0.25 * math.cos(side)), np.array(0.25 * math.sin(side)), params, size)
        _segment(image, (float(centre[0]), float(centre[1])), (float(tip[0]), float(tip[1])), GOAL, 1.0)
    image.flags.writeable = False
    return image


def draw(state: np.ndarray, trail: np.ndarray, delta: float, params: DiffDriveParams, size: int = RENDER_SIZE) -> np.ndarray:
    """The frame of ``state`` [θ, x, y] with its ``trail`` of positions (n, 2), (size, size, 3) uint8."""
    image = _background(params, float(delta), size).copy()
    if len(trail):
        cols, rows = _pixels(trail[:, 0], trail[:, 1], params, size)
        keep = (cols >= 0) & (cols < size) & (rows >= 0) & (rows < size)
        image[rows[keep].astype(int), cols[keep].astype(int)] = TRAIL
    theta, x, y = (float(v) for v in state)
    _, per_metre = _scale(params, size)
    col, row = _pixels(np.array(x), np.array(y), params, size)
    nose = _pixels(np.array(x + 0.15 * math.cos(theta)), np.array(y + 0.15 * math.sin(theta)), params, size)
    _segment(image, (float(col), float(row)), (float(nose[0]), float(nose[1])), ROBOT, 2.0)
    _disk(image, float(col), float(row), max(4.0, params.half_track * per_metre), ROBOT)
    return image
