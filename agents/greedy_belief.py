"""Greedy-Belief: navigation by heading from the belief's most likely pixel straight for the goal.

    python agents/greedy_belief.py --scene uncluttered --episodes 500 --seed 20261216

A hand-written baseline for ``TactileNavigation-v0``, with no learning: at every step it takes the
belief's argmax as the hand's position and picks the action whose 5-pixel move brings that estimate
closest to the goal in L1 distance (ties, and the case where no move gets closer, broken uniformly at
random by its seeded generator). It reads only its observations (``belief`` and ``goal``), so it is
deployable like the PPO agents, and it tells how much of the navigation task the belief alone solves:
a learned agent should at least match it. It does not look for contact on purpose, so it localises only
by what the straight path touches.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

if __package__ in (None, ""):  # run as `python agents/greedy_belief.py`: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

AGENT_NAME = "greedy-belief"


class GreedyBeliefPolicy:
    """Greedy L1 steps from ``argmax belief`` towards the goal: ``reset(num_envs)``, ``act(obs)``.

    ``act`` takes a navigation observation dict (``belief`` and ``goal`` of shape ``(H, W)``, or
    ``(n, H, W)`` batched) and returns an ``int`` for a single one, an ``(n,)`` int64 array for a batch.
    """

    recurrent = False

    def __init__(self, seed: int = 0):
        # imported here: tactile_bayes.actions loads torch, which `analysis.evaluate --help` need not
        from tactile_bayes.actions import MOVE_DELTAS, MOVES_PER_ACTION

        self.steps = MOVES_PER_ACTION * np.asarray(MOVE_DELTAS, np.int64)  # (4, 2) pixels per action
        self.config = {"agent": AGENT_NAME, "task": "navigation", "num_actions": 4}
        self.rng = np.random.default_rng(seed)

    def reset(self, num_envs: int = 1, seed: int | None = None) -> None:
        if seed is not None:
            self.rng = np.random.default_rng(seed)

    def act(self, obs: dict, episode_start=None):
        if "goal" not in obs or "belief" not in obs:
            raise KeyError(f"GreedyBeliefPolicy: expected a navigation observation with 'belief' and 'goal', "
                           f"got keys {sorted(obs)}")  # fmt: skip
        belief, goal = np.asarray(obs["belief"]), np.asarray(obs["goal"])
        single = belief.ndim == 2
        if single:
            belief, goal = belief[None], goal[None]
        n, _, w = belief.shape
        est = np.stack(np.divmod(belief.reshape(n, -1).argmax(1), w), 1)
        target = np.stack(np.divmod(goal.reshape(n, -1).argmax(1), w), 1)
        d = target - est  # (n, 2)
        after = np.abs(d[:, None, :] - self.steps[None]).sum(-1)  # (n, 4) L1 to the goal after each move
        gain = np.abs(d).sum(1, keepdims=True) - after
        best = gain == gain.max(1, keepdims=True)
        best[gain.max(1) <= 0] = True  # nothing gets closer (already within reach): any move
        # a uniform choice among the best: the argmax of random keys restricted to them
        keys = np.where(best, self.rng.random((n, 4)), -1.0)
        actions = keys.argmax(1).astype(np.int64)
        return int(actions[0]) if single else actions


@dataclass
class Args:
    scene: Literal["uncluttered", "cluttered", "mesh"] = "uncluttered"
    """tabletop scene preset"""
    episodes: int = 500
    """evaluation episodes"""
    seed: int = 0
    """seed of the episodes and of the tie-breaking"""
    num_envs: int = 8
    """sub-environments of the vector env"""
    transition_noise: float = 0.0
    """probability that a pixel move goes in another direction than commanded"""
    observation_noise: float = 0.0
    """standard deviation of Gaussian noise on every tactile reading (rad/s)"""
    json: str | None = None
    """write the result here (agents.evaluation's JSON)"""


def main(argv: list[str] | None = None) -> dict:
    import tyro

    from agents.episodes import main_for

    args = tyro.cli(Args, args=argv, description=__doc__.split("\n\n")[0])

    def make_policy(env):
        return GreedyBeliefPolicy(seed=args.seed)

    return main_for(AGENT_NAME, "navigation", args, make_policy, prog="python agents/greedy_belief.py")


if __name__ == "__main__":
    main()
