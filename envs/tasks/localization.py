"""``TactileLocalization-v0``: find where the hand is, by touch, on a table seen once from above.

Actions 0..3 = NORTH, SOUTH, EAST, WEST (row - 1, row + 1, col + 1, col - 1): five one-pixel moves at
constant velocity, with a belief update per move on that move's reading ``(tau, 2)`` (the two fingers'
joint velocities, rad/s, ``tau`` samples) and the commanded direction. Observation ``Dict``: ``"depth"``
``(H, W)`` float32 in [0, 1] (:func:`envs.sim.normalise_depth`), ``"belief"`` ``(H, W)`` float32 (sums
to 1), ``"tactile"`` ``(5, tau, 2)`` float32 (the last action's readings, saturating at
+-:data:`envs.core.pipeline.TACTILE_LIMIT`; zeros after reset).

Reward 1 and ``terminated`` when ``|s - argmax belief|_1 <= 1`` (judged at the end of each action, on the
belief the agent receives); ``terminated`` with reward 0 when the gripper's pixel leaves the image
during an action; ``truncated`` after ``max_steps`` (32) actions, or on a MuJoCo instability (info
``"sim_error"``). Transition noise acts per pixel move (as :class:`tactile_bayes.ShiftTransition`
models it): with probability ``transition_noise`` a move goes in one of the three other directions.

info: ``"pixel"`` (true ``(row, col)``), ``"estimate"`` (argmax of the belief), ``"is_success"``,
``"max_tracking_error_px"`` (the hand's largest distance from its commanded path during the action),
``"peak_finger_speed"`` (rad/s, the largest finger speed of the action's noise-free readings: 0 in free
space, so a record of contact that observation noise does not blur; ``analysis.evaluate`` counts touches
with it).

:meth:`LocalizationTask.oracle_actions` is the task's scripted reference (``--agent scripted``): it
reads the truth (the start pixel and the scene's true heights) and plans moves that sweep the fingertips
across objects, so that it measures how well the *filter* localises once the hand touches on purpose;
an agent must find the objects without knowing where it is.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from tactile_bayes.actions import MOVE_DELTAS, MOVES_PER_ACTION

from ..sim import tabletop as sim
from .tabletop import TabletopTask, pixel_distance

EPSILON = 1
REVERSE = (1, 0, 3, 2)  # NORTH <-> SOUTH, EAST <-> WEST
ORIENTATIONS = ((2, 3), (0, 1))  # the plan alternates: east-west crossings, then north-south ones
TIP_SAMPLES = 11  # points per fingertip path of a move: 0.5 px apart over the 5-pixel move


def touching_moves(height: np.ndarray, tip_pixels: np.ndarray, threshold: float) -> np.ndarray:
    """``(4, H, W)`` bool: action ``a`` from hand pixel ``s`` ends on the image and sweeps a fingertip
    over a pixel of ``height`` (normalised, ``(H, W)``) above ``threshold``.

    ``tip_pixels`` ``(H, W, 2, 2)`` are the fingertips' ``(row, col)`` per hand pixel (the env's
    ``finger_geometry``); each tip is taken to travel straight from its pixel at ``s`` to its pixel at
    ``s + 5 d_a``, sampled at :data:`TIP_SAMPLES` points rounded to the nearest pixel.
    """
    n = height.shape[0]
    tall = height > threshold
    rr, cc = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    out = np.zeros((len(MOVE_DELTAS), n, n), bool)
    for a, (dr, dc) in enumerate(MOVE_DELTAS):
        end_r, end_c = rr + MOVES_PER_ACTION * dr, cc + MOVES_PER_ACTION * dc
        stays = (end_r >= 0) & (end_r < n) & (end_c >= 0) & (end_c < n)
        t0 = tip_pixels[rr, cc]  # (H, W, 2 tips, 2)
        t1 = tip_pixels[end_r.clip(0, n - 1), end_c.clip(0, n - 1)]
        for f in np.linspace(0.0, 1.0, TIP_SAMPLES):
            q = np.rint(t0 + f * (t1 - t0)).astype(np.int64)
            on = ((q >= 0) & (q < n)).all(-1)
            q = q.clip(0, n - 1)
            out[a] |= (on & tall[q[..., 0], q[..., 1]]).any(-1)
        out[a] &= stays
    return out


def touch_plan(touches: np.ndarray, start, steps: int) -> list[int]:
    """``steps`` actions from pixel ``start`` that cross objects, alternately east-west and north-south,
    never leaving the image. ``touches`` is :func:`touching_moves`'s ``(4, H, W)``.

    Repeatedly: a breadth-first search over the pixels the hand can reach (``start + 5 k``) for the
    nearest one with a touching move of the wanted orientation not yet made (nor its reverse, which
    sweeps the same edge); go there by a shortest path, make the move and keep going while the moves
    touch (across the object), one move more if it stays on the image; switch orientation. When nothing
    is left to touch in either orientation, the hand steps back and forth on the image.
    """
    n = touches.shape[1]
    step = MOVES_PER_ACTION * np.asarray(MOVE_DELTAS, np.int64)

    def inside(p) -> bool:
        return 0 <= p[0] < n and 0 <= p[1] < n

    p = tuple(int(x) for x in start)
    plan: list[int] = []
    made: set[tuple[tuple[int, int], int]] = set()
    want, idle = 0, 0
    while len(plan) < steps and idle < len(ORIENTATIONS):
        parent: dict = {p: None}
        queue, found = deque([p]), None
        while queue and found is None:
            u = queue.popleft()
            found = next(((u, a) for a in ORIENTATIONS[want] if (u, a) not in made and touches[a][u]), None)
            for a in range(len(step)):
                v = (u[0] + int(step[a, 0]), u[1] + int(step[a, 1]))
                if inside(v) and v not in parent:
                    parent[v] = (u, a)
                    queue.append(v)
        want = 1 - want
        if found is None:
            idle += 1
            continue
        idle = 0
        u, a = found
        path = []
        while parent[u] is not None:
            u, b = parent[u]
            path.append(b)
        plan += path[::-1]
        p = found[0]
        while touches[a][p]:
            nxt = (p[0] + int(step[a, 0]), p[1] + int(step[a, 1]))
            made |= {(p, a), (nxt, REVERSE[a])}
            plan.append(a)
            p = nxt
        beyond = (p[0] + int(step[a, 0]), p[1] + int(step[a, 1]))
        if inside(beyond):
            plan.append(a)
            p = beyond
    while len(plan) < steps:  # nothing (more) to touch: back and forth without leaving the image
        a = next(a for a in range(len(step)) if inside((p[0] + step[a, 0], p[1] + step[a, 1])))
        plan += [a, REVERSE[a]]
    return plan[:steps]


class LocalizationTask(TabletopTask):
    name = "localization"

    def outcome(self, row) -> tuple[float, bool]:
        success = self.is_success(row)
        return float(success), success

    def is_success(self, row) -> bool:
        return (not row.left) and pixel_distance(row.pixel, row.estimate) <= EPSILON

    def configure(self, core) -> None:
        super().configure(core)
        self.plan_steps = core.max_steps
        self._tip_pixels = None  # the fingertips per hand pixel, computed on the first plan

    def oracle_actions(self, row) -> list[int]:
        """A plan of ``max_steps`` moves from ``row``'s true pixel across the objects of its scene
        (:func:`touch_plan`; uses the truth). Not an agent: the reference that shows how far the filter
        localises when the hand touches on purpose, as the drawer's shows that every handle opens."""
        if self._tip_pixels is None:
            self._tip_pixels = self._finger_geometry(self.camera.image_size)["tip_pixels"]
        height = sim.normalise_depth(row.depth_m)
        threshold = float(sim.height_to_normalised(sim.TIP_HEIGHT - sim.TIP_RADIUS))
        touches = touching_moves(height, self._tip_pixels, threshold)
        return touch_plan(touches, row.pixel, self.plan_steps)
