"""Random-Belief: uniformly random actions, with the environment's belief filter deciding success.

    python agents/random_belief.py --task localization --episodes 500 --seed 20261216

The paper's lower baseline (reported there on localisation only; here on all three tasks). The agent
ignores its observations; the environment still runs the filter, whose argmax judges localisation, so
the success rate is what undirected touching achieves. The drawer's five actions include GRASP, which
ends the episode. Evaluation goes through ``analysis.evaluate`` (the same episode accounting as every
other agent); ``--json`` writes its result.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

if __package__ in (None, ""):  # run as `python agents/random_belief.py`: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

AGENT_NAME = "random-belief"


class RandomBeliefPolicy:
    """Uniformly random actions from a seeded generator: ``reset(num_envs)``, ``act(obs)``.

    ``act`` returns an ``(n,)`` int64 array for a batched observation dict, an ``int`` for a single one."""

    recurrent = False

    def __init__(self, num_actions: int = 4, seed: int = 0, task: str | None = None):
        if isinstance(num_actions, bool) or num_actions not in (4, 5):
            raise ValueError(f"num_actions: expected 4 (tabletop) or 5 (drawer), got {num_actions!r}")
        self.num_actions = int(num_actions)
        self.config = {"agent": AGENT_NAME, "task": task, "num_actions": self.num_actions}
        self.rng = np.random.default_rng(seed)

    def reset(self, num_envs: int = 1, seed: int | None = None) -> None:
        if seed is not None:
            self.rng = np.random.default_rng(seed)

    def act(self, obs: dict, episode_start=None):
        depth = np.asarray(obs["depth"])
        if depth.ndim == 2:
            return int(self.rng.integers(0, self.num_actions))
        return self.rng.integers(0, self.num_actions, size=len(depth)).astype(np.int64)


@dataclass
class Args:
    task: Literal["localization", "navigation", "drawer"] = "localization"
    """which task (the drawer has five actions)"""
    scene: Literal["uncluttered", "cluttered", "mesh"] = "uncluttered"
    """tabletop scene preset (ignored by the drawer)"""
    episodes: int = 500
    """evaluation episodes"""
    seed: int = 0
    """seed of the episodes and of the actions"""
    num_envs: int = 8
    """sub-environments of the vector env"""
    transition_noise: float = 0.0
    """probability that a pixel move goes in another direction than commanded"""
    observation_noise: float = 0.0
    """standard deviation of Gaussian noise on every tactile reading (rad/s)"""
    json: str | None = None
    """write the result here (analysis.evaluate's JSON)"""


def main(argv: list[str] | None = None) -> dict:
    import tyro

    from analysis import evaluate as ev

    args = tyro.cli(Args, args=argv, description=__doc__.split("\n\n")[0])
    if args.task == "drawer":
        args.scene = "uncluttered"  # the drawer has no scene presets: evaluate accepts only the default
    return ev.main_for(AGENT_NAME, args.task, args, prog="python agents/random_belief.py")


if __name__ == "__main__":
    main()
