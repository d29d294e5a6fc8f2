"""Random-Belief: uniformly random actions, with the environment's belief filter deciding success.

    python agents/random_belief.py --task localization --episodes 500 --seed 20261216

The paper's lower baseline (reported there on localisation only; here on all three tasks). The agent
ignores its observations; the environment still runs the filter, whose argmax judges localisation, so
the success rate is what undirected touching achieves. The drawer's five actions include GRASP, which
ends the episode. Evaluation goes through ``agents.episodes`` (the same episode accounting as every
other agent); ``--json`` writes its result.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

if __package__ in (None, ""):  # run as `python agents/random_belief.py`: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.episodes import RandomBeliefPolicy  # noqa: E402, F401  (the policy lives with the episode loop)
from agents.registry import NUM_ACTIONS  # noqa: E402

AGENT_NAME = "random-belief"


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
    """write the result here (agents.evaluation's JSON)"""


def main(argv: list[str] | None = None) -> dict:
    import tyro

    from agents.episodes import main_for

    args = tyro.cli(Args, args=argv, description=__doc__.split("\n\n")[0])
    if args.task == "drawer":
        args.scene = "uncluttered"  # the drawer has no scene presets: evaluate accepts only the default

    def make_policy(env):
        return RandomBeliefPolicy(NUM_ACTIONS[args.task], seed=args.seed, task=args.task)

    return main_for(AGENT_NAME, args.task, args, make_policy, prog="python agents/random_belief.py")


if __name__ == "__main__":
    main()
