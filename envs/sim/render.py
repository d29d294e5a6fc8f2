"""GL-free frames of an episode: the depth image with the belief, the gripper's trail, the goal and the
estimate drawn over it, as an ``(H * scale, W * scale, 3)`` uint8 array (what ``render_mode="rgb_array"``
returns, so gymnasium's RecordVideo can save episodes on a machine without OpenGL).
"""

from __future__ import annotations

import numpy as np

_BELIEF_RGB = np.array([255.0, 60.0, 30.0])
_TRAIL_RGB = np.array([70, 140, 255], dtype=np.uint8)
_GRIPPER_RGB = np.array([40, 230, 60], dtype=np.uint8)
_ESTIMATE_RGB = np.array([0, 230, 230], dtype=np.uint8)
_GOAL_RGB = np.array([255, 220, 0], dtype=np.uint8)


def render_frame(
    depth: np.ndarray,
    belief: np.ndarray | None = None,
    trail=(),
    pixel=None,
    estimate=None,
    goal=None,
    scale: int = 4,
) -> np.ndarray:
    """Draw one frame.

    Args:
        depth: ``(H, W)`` normalised depth in [0, 1] (grey: table dark, tall objects light).
        belief: ``(H, W)`` probabilities or None; blended in red with opacity ``0.75 sqrt(b / max b)``.
        trail: the gripper's past pixels ``(T, 2)`` (row, col), drawn in blue.
        pixel: the gripper's true pixel, a green square; estimate: the belief's argmax, a cyan cross;
            goal: the navigation goal, a yellow square outline. Points off the image are skipped.
        scale: each image pixel becomes ``scale x scale`` frame pixels (>= 3 so the markers are legible).

    Returns:
        ``(H * scale, W * scale, 3)`` uint8.
    """
    d = np.clip(np.asarray(depth, dtype=np.float64), 0.0, 1.0)
    h, w = d.shape
    rgb = np.repeat((40.0 + 190.0 * d)[..., None], 3, axis=-1)
    if belief is not None:
        b = np.asarray(belief, dtype=np.float64)
        peak = b.max()
        if peak > 0 and np.isfinite(peak):
            alpha = 0.75 * np.sqrt(np.clip(b / peak, 0.0, 1.0))[..., None]
            rgb = (1 - alpha) * rgb + alpha * _BELIEF_RGB
    img = np.clip(rgb, 0, 255).astype(np.uint8)
    s = max(3, int(scale))
    frame = np.repeat(np.repeat(img, s, axis=0), s, axis=1)

    def inside(p) -> bool:
        return p is not None and 0 <= int(p[0]) < h and 0 <= int(p[1]) < w

    for p in trail:
        if inside(p):
            r, c = int(p[0]) * s, int(p[1]) * s
            frame[r + s // 2 - 1 : r + s // 2 + 1, c + s // 2 - 1 : c + s // 2 + 1] = _TRAIL_RGB
    if inside(goal):
        r, c = int(goal[0]) * s, int(goal[1]) * s
        r0, r1, c0, c1 = max(r - s, 0), min(r + 2 * s, h * s) - 1, max(c - s, 0), min(c + 2 * s, w * s) - 1
        frame[r0, c0 : c1 + 1] = frame[r1, c0 : c1 + 1] = _GOAL_RGB
        frame[r0 : r1 + 1, c0] = frame[r0 : r1 + 1, c1] = _GOAL_RGB
    if inside(pixel):
        r, c = int(pixel[0]) * s, int(pixel[1]) * s
        frame[r : r + s, c : c + s] = _GRIPPER_RGB
    if inside(estimate):
        r, c = int(estimate[0]) * s + s // 2, int(estimate[1]) * s + s // 2
        frame[max(r - s, 0) : r + s + 1, c] = _ESTIMATE_RGB
        frame[r, max(c - s, 0) : c + s + 1] = _ESTIMATE_RGB
    return frame
