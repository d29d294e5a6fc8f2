"""Random-walk episodes from the tabletop simulator: the data every filter is trained and judged on.

A walk is ``actions`` agent actions (default 32, the localisation horizon) of 5 one-pixel moves each,
with the actions drawn uniformly among those whose five moves keep the gripper's pixel on the image
(the policy sees the true pixel: it is a data-collection policy, not an agent). The episode's scene,
start pixel and noise come from ``envs``' own seeding, so walk ``i`` of seed ``S`` is the episode that
``gym.make(..., record=True).reset(seed=S + i)`` starts, and any walk can be replayed from its seed.

Walks are simulated ``num_envs`` at a time by the batched core behind ``envs.make_vec`` (one
``mujoco.rollout`` call per action for all of them). The environments' own belief filter is not
needed here, so it is the cheapest one ("uniform"); filters are run on the recorded walks afterwards.
"""

from __future__ import annotations

import functools
from collections.abc import Iterator

import numpy as np

MOVES_PER_ACTION = 5


@functools.cache
def _deltas() -> np.ndarray:
    # imported on first use: tactile_bayes.actions imports torch, and the scripts importing this module
    # must answer --help without it
    from tactile_bayes.actions import MOVE_DELTAS

    return np.array(MOVE_DELTAS, dtype=np.int64)


def on_table_actions(pixel: np.ndarray, image_size: int, margin: int = 0) -> np.ndarray:
    """Actions whose 5 one-pixel moves keep ``pixel`` inside ``[margin, image_size - 1 - margin]``."""
    end = pixel[None, :] + MOVES_PER_ACTION * _deltas()
    ok = ((end >= margin) & (end <= image_size - 1 - margin)).all(axis=1)
    return np.flatnonzero(ok)


def generate_walks(
    scene="uncluttered",
    episodes: int = 8,
    seed: int = 0,
    *,
    actions: int = 32,
    num_envs: int = 8,
    transition_noise: float = 0.0,
    observation_noise: float = 0.0,
    depth_noise=None,
    image_size: int = 64,
    tau: int = 16,
    first_episode: int = 0,
) -> Iterator[dict[str, np.ndarray]]:
    """Yield one record per episode, in episode order (see :mod:`analysis.dataset` for the arrays).

    ``scene`` is a tabletop preset or :class:`envs.Scene`, or ``"drawer"`` for walks over the drawer fronts
    of ``DrawerOpening-v0`` (:func:`envs.drawer.generate_drawer_walks`).

    Episode ``i`` (``first_episode <= i < episodes``) uses the environment seed ``seed + i`` and an
    action stream seeded by ``(seed, i)``. A walk that transition noise pushes off the image (the
    environment then ends it) is replaced by the next candidate seed ``seed + i + k * episodes``, so
    every yielded walk has exactly ``actions * 5`` moves.
    """
    if scene == "drawer":  # walks over drawer fronts, confined to the region the drawer task's prior covers
        from envs.drawer import generate_drawer_walks

        yield from generate_drawer_walks(
            episodes,
            seed,
            actions=actions,
            num_envs=num_envs,
            transition_noise=transition_noise,
            observation_noise=observation_noise,
            depth_noise=depth_noise,
            image_size=image_size,
            tau=tau,
            first_episode=first_episode,
        )
        return
    from envs.tabletop import TabletopCore
    from envs.walks import run_walks

    if episodes < 0 or first_episode < 0:
        raise ValueError(f"episodes and first_episode must be >= 0, got {episodes}, {first_episode}")
    core = TabletopCore(
        num_envs=max(1, min(num_envs, episodes - first_episode)),
        task="walk",
        scene=scene,
        filter="uniform",
        transition_noise=transition_noise,
        observation_noise=observation_noise,
        depth_noise=depth_noise,
        image_size=image_size,
        tau=tau,
        max_steps=actions,
        record=True,
    )
    yield from run_walks(
        core,
        episodes,
        seed,
        actions,
        first_episode,
        lambda core, r: lambda pixel: on_table_actions(pixel, image_size),
    )
