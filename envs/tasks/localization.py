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
``"max_tracking_error_px"`` (the hand's largest distance from its commanded path during the action).
"""

from __future__ import annotations

from .tabletop import TabletopTask, pixel_distance

EPSILON = 1


class LocalizationTask(TabletopTask):
    name = "localization"

    def outcome(self, row) -> tuple[float, bool]:
        success = self.is_success(row)
        return float(success), success

    def is_success(self, row) -> bool:
        return (not row.left) and pixel_distance(row.pixel, row.estimate) <= EPSILON
