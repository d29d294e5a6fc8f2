"""PPO-Predict: PPO-Belief with the belief channel replaced by a one-hot image of its argmax.

    python agents/ppo_predict.py --task localization --total-timesteps 60000

The paper's ablation of the belief's uncertainty: the agent sees the depth image, the one-hot image of
the filter's most likely pixel (``argmax bel``) and, for navigation, the goal's one-hot image.

A belief-transform variant of PPO-Belief, openly: the environment, network, rollout, GAE, PPO update,
checkpoints and export are ``agents/ppo_belief.py``'s (read that file for the details), run with the
belief transform fixed to ``argmax`` and the agent name ``ppo-predict`` (its checkpoints, policies and
shipped files say so). Only the input differs, so both agents get exactly the same training budget and
hyper-parameters for the same command line. This is the one agent file that imports another: written
standalone it would be a second copy of PPO-Belief's 400 lines.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

if __package__ in (None, ""):  # run as `python agents/ppo_predict.py`: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents import ppo_belief  # noqa: E402

AGENT_NAME = "ppo-predict"


@dataclass
class Args(ppo_belief.Args):
    belief_transform: Literal["argmax"] = "argmax"
    """fixed: the belief is shown as the one-hot image of its most likely pixel"""


def train(args: Args) -> dict:
    return ppo_belief.train(args, agent_name=AGENT_NAME, belief_transform="argmax")


def main(argv: list[str] | None = None) -> dict | None:
    import tyro

    args = tyro.cli(Args, args=argv, description=__doc__.split("\n\n")[0])
    if args.bench_encoders:
        ppo_belief.bench_encoders(args)
        return None
    return train(args)


if __name__ == "__main__":
    from tactile_bayes.cli import call

    call(main, None, prog="python agents/ppo_predict.py")  # a user's mistake: one line and exit status 2
