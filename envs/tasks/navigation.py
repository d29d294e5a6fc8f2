"""``TactileNavigation-v0``: reach a goal pixel by touch, as :mod:`envs.tasks.localization` moves.

The goal is drawn at reset, uniformly over the pixels of the start square (``start_margin``, see
:mod:`envs.tasks.tabletop`) that the hand can reach without transition noise (those within ``L1 <= 3``
of the lattice ``start + 5 k``), and is observed as ``"goal"``, a one-hot
``(H, W)`` float32 map (and info ``"goal"``). Reward 1 and ``terminated`` when ``|s - g|_1 <= 3``;
leaving the image, truncation and the other observations and info as in localization.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from ..core.pipeline import MOVES_PER_ACTION
from .tabletop import TabletopTask, pixel_distance

EPSILON = 3


def reachable_goals(start, n: int, margin: int = 0) -> np.ndarray:
    """Flat indices (row-major, ascending) of the ``n x n`` pixels within ``L1 <= EPSILON`` of the lattice
    ``start + 5 k`` that a hand starting at pixel ``start`` ``(row, col)`` reaches without transition
    noise, kept to the square ``margin`` pixels inside every edge: where a goal is drawn."""
    axis = np.arange(n)
    d_row, d_col = (
        np.abs(axis[:, None] - axis[None, int(s) % MOVES_PER_ACTION :: MOVES_PER_ACTION]).min(axis=1)
        for s in start
    )
    near = d_row[:, None] + d_col[None, :] <= EPSILON
    inside = (axis >= margin) & (axis < n - margin)
    return np.flatnonzero(near & inside[:, None] & inside[None, :])


class NavigationTask(TabletopTask):
    name = "navigation"

    def place_goal(self, core, row, rng) -> None:
        # A uniform pixel would be 2 off the reachable lattice in both row and column 4 times in 25, out
        # of reach of any policy.
        n = core.image_size
        goals = reachable_goals(row.pixel, n, self.start_margin)
        row.goal = np.array(divmod(int(rng.choice(goals)), n), dtype=np.int64)

    def outcome(self, row) -> tuple[float, bool]:
        success = self.is_success(row)
        return float(success), success

    def is_success(self, row) -> bool:
        return (not row.left) and pixel_distance(row.pixel, row.goal) <= EPSILON

    def info(self, row) -> dict:
        return {"goal": row.goal.copy()}

    def observation_spaces(self, core) -> dict:
        n = core.image_size
        return {"goal": spaces.Box(0.0, 1.0, (n, n), np.float32)}

    def observation_extra(self, core, rows) -> dict:
        n = core.image_size
        goal = np.zeros((len(rows), n, n), np.float32)
        g = np.stack([r.goal for r in rows])
        goal[np.arange(len(rows)), g[:, 0], g[:, 1]] = 1.0
        return {"goal": goal}

    def render_goal(self, row):
        return row.goal
