"""Random walks through any task's core, recorded for filter training and evaluation.

Walk ``i`` of a run with base seed ``S`` is the episode the task's environment starts from seed
``S + i``; its actions are drawn uniformly, from a stream seeded by ``(S, i, attempt)``, among the moves
the task allows from the current pixel (:meth:`envs.core.pipeline.Task.walk_actions`: on the image for
the tabletop, inside the reachable region for the drawer), with the true pixel in view (a
data-collection policy, not an agent). A walk that transition noise pushes off the image (the
environment then ends it) is replaced by the candidate seed ``S + i + attempt * episodes``, so every
walk has exactly ``5 * actions`` moves. Walks run ``num_envs`` at a time, on the cheapest filter
(``"uniform"``): filters are run on the recorded walks afterwards.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
from gymnasium.utils import seeding

from tactile_bayes.actions import NUM_MOVES

from .env import make_core


def generate_walks(
    task: str = "localization",
    episodes: int = 8,
    seed: int = 0,
    *,
    actions: int = 32,
    num_envs: int = 8,
    first_episode: int = 0,
    **kwargs,
) -> Iterator[dict[str, np.ndarray]]:
    """Yield the records of walks ``first_episode .. episodes - 1`` of the registered task ``task``, in order.

    Each record: ``depth`` (H, W) float32, ``pixels`` (T + 1, 2) int16, ``actions`` (T,) int8,
    ``moved`` (T,) int8, ``tactile`` (T, tau, 2) float32 (``T = 5 * actions``), ``seeds`` int64 (the
    environment seed of the walk). ``kwargs``: the environment's arguments (noise, ``image_size``,
    ``tau``) and the task's (``scene``; ``handles``, ``max_displacement``).
    """
    if episodes < 0 or first_episode < 0:
        raise ValueError(f"episodes and first_episode must be >= 0, got {episodes}, {first_episode}")
    if first_episode >= episodes:
        return
    core = make_core(
        task,
        num_envs=max(1, min(num_envs, episodes - first_episode)),
        walk=True,
        filter="uniform",
        max_steps=actions,
        record=True,
        **kwargs,
    )
    try:
        todo = list(range(first_episode, episodes))
        while todo:
            batch, todo = todo[: core.num_envs], todo[core.num_envs :]
            yield from _walk_batch(core, batch, seed, episodes, actions)
    finally:
        core.close()


def _walk_batch(core, batch: list[int], seed: int, episodes: int, actions: int):
    rows = list(range(len(batch)))
    attempt = dict.fromkeys(rows, 0)
    done: dict[int, dict] = {}
    # the batched filter needs every row started: rows beyond a short last batch idle on a dummy episode
    idle = list(range(len(batch), core.num_envs))
    first = True
    while len(done) < len(batch):
        pending = [r for r in rows if r not in done]
        env_seeds = {r: seed + batch[r] + attempt[r] * episodes for r in pending}
        reset_rows = pending + (idle if first else [])
        core.reset(reset_rows, [seeding.np_random(env_seeds.get(r, seed))[0] for r in reset_rows])
        first = False
        policy = {r: np.random.default_rng([seed, batch[r], attempt[r]]) for r in pending}
        choose = {r: core.task.walk_actions(core, core.rows[r]) for r in pending}
        left = set()
        for _ in range(actions):
            live = [r for r in pending if r not in left]
            if not live:
                break
            act = np.zeros(core.num_envs, np.int64)
            for r in live:
                choices = choose[r](core.rows[r].pixel)
                act[r] = policy[r].choice(choices) if len(choices) else policy[r].integers(NUM_MOVES)
            out = core.step(act, active=live)
            for r in live:
                if out["terminated"][r] or "sim_error" in out["infos"][r]:
                    left.add(r)
        for r in pending:
            if r in left:
                attempt[r] += 1
                continue
            rec = core.episode_record(r)
            rec["seeds"] = np.int64(env_seeds[r])
            done[r] = rec
    for r in rows:
        yield done[r]
