"""Random-walk episodes: the data every filter is trained and judged on (see :mod:`envs.core.walks`).

A walk is ``actions`` agent actions (default 32, the localisation horizon) of 5 one-pixel moves each,
drawn uniformly among the moves that keep the gripper's pixel where the task allows (on the image;
for the drawer, where the gripper can be). Walk ``i`` of seed ``S`` is the episode that the task's
environment starts with ``reset(seed=S + i)``, so any walk can be replayed from its seed.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np


def on_table_actions(pixel: np.ndarray, image_size: int, margin: int = 0) -> np.ndarray:
    """Actions whose 5 one-pixel moves keep ``pixel`` inside ``[margin, image_size - 1 - margin]``."""
    from envs.core.pipeline import on_image_actions

    lo, hi = margin, image_size - 1 - margin
    return on_image_actions(np.asarray(pixel), np.array([[lo, hi], [lo, hi]]))


def generate_walks(
    scene="uncluttered", episodes: int = 8, seed: int = 0, **kwargs
) -> Iterator[dict[str, np.ndarray]]:
    """Yield one record per episode, in episode order (see :mod:`analysis.dataset` for the arrays).

    ``scene`` is a tabletop preset or :class:`envs.Scene`, or ``"drawer"`` for walks over the drawer fronts
    of ``DrawerOpening-v0`` (:func:`envs.tasks.walk_task` says which task a scene is). ``kwargs``:
    ``actions`` (32), ``num_envs`` (8), ``first_episode`` (0), ``transition_noise``, ``observation_noise``,
    ``depth_noise``, ``image_size`` (64), ``tau`` (16), as :func:`envs.core.walks.generate_walks` takes them.

    Episode ``i`` (``first_episode <= i < episodes``) uses the environment seed ``seed + i`` and an action
    stream seeded by ``(seed, i)``; a walk that transition noise pushes off the image is replaced by the
    next candidate seed ``seed + i + k * episodes``, so every yielded walk has exactly ``actions * 5`` moves.
    """
    from envs.core.walks import generate_walks as walks
    from envs.tasks import walk_task

    task, task_kwargs = walk_task(scene)
    yield from walks(task, episodes, seed, **kwargs, **task_kwargs)
