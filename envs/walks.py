"""Random walks through a batched core (tabletop or drawer), recorded for filter training and evaluation.

Walk ``i`` of a run with base seed ``S`` is the episode the environment starts from seed ``S + i``; its
actions are drawn uniformly, from a stream seeded by ``(S, i, attempt)``, among the actions a task
allows from the current pixel (on the image for the tabletop, inside the reachable region for the
drawer). A walk that transition noise pushes out (the environment then ends it) is replaced by the
candidate seed ``S + i + attempt * episodes``, so every walk has exactly ``5 * actions`` moves.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np
from gymnasium.utils import seeding

from tactile_bayes.actions import NUM_MOVES

# allowed(core, row) -> (pixel (2,) -> actions array): built once per walk, after the row's reset
AllowedActions = Callable[[object, int], Callable[[np.ndarray], np.ndarray]]


def run_walks(
    core, episodes: int, seed: int, actions: int, first_episode: int, allowed: AllowedActions
) -> Iterator[dict[str, np.ndarray]]:
    """Yield the records of walks ``first_episode .. episodes - 1`` in order, ``core.num_envs`` at a time;
    closes ``core`` at the end."""
    try:
        todo = list(range(first_episode, episodes))
        while todo:
            batch, todo = todo[: core.num_envs], todo[core.num_envs :]
            yield from _walk_batch(core, batch, seed, episodes, actions, allowed)
    finally:
        core.close()


def _walk_batch(core, batch: list[int], seed: int, episodes: int, actions: int, allowed: AllowedActions):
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
        choose = {r: allowed(core, r) for r in pending}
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
