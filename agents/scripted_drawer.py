"""Scripted drawer reference: moves straight to where a GRASP holds the handle, then GRASP.

    python agents/scripted_drawer.py --episodes 500 --seed 20261216

Not an agent: it reads the truth (the drawer's displacement, hence the handle's pixel) from the
environment at the start of every episode, through ``oracle_actions`` (``envs.core``'s drawer task),
and plays that plan. It shows what an agent that localised the handle perfectly could reach, the
upper reference of the drawer table, as Random-Belief is the lower one. It never looks at its
observations, so it has no weights and no belief input.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

if __package__ in (None, ""):  # run as `python agents/scripted_drawer.py`: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

AGENT_NAME = "scripted"
GRASP = 4  # the drawer's fifth action; a plan that ran out (it never should) grasps and so ends


class ScriptedDrawerPolicy:
    """Plays ``env``'s ``oracle_actions`` plan of each episode: ``reset(num_envs)``, ``act(obs, episode_start)``.

    ``env`` is the drawer env the policy is evaluated on: a vector env from ``envs.make_vec`` (its
    ``oracle_actions(i)``) or a single ``gym.make("DrawerOpening-v0")`` env (``env.unwrapped``'s
    ``oracle_actions()``). ``episode_start`` marks the rows whose observation is an episode's first;
    the plan is read then, from the state the env has just reset to. ``act`` returns an ``(n,)`` int64
    array for a batched observation dict, an ``int`` for a single one.
    """

    recurrent = False

    def __init__(self, env):
        inner = getattr(env, "unwrapped", env)
        if not hasattr(inner, "oracle_actions"):
            raise TypeError(
                f"ScriptedDrawerPolicy: expected a DrawerOpening-v0 env (with oracle_actions), got "
                f"{type(env).__name__}"
            )
        self.env = inner
        self.vector = hasattr(inner, "num_envs")
        self.config = {"agent": AGENT_NAME, "task": "drawer", "num_actions": 5}
        self.plans: list[list[int]] = []

    def reset(self, num_envs: int = 1, seed: int | None = None) -> None:
        self.plans = [[] for _ in range(int(num_envs))]

    def _plan(self, i: int) -> list[int]:
        return list(self.env.oracle_actions(i) if self.vector else self.env.oracle_actions())

    def act(self, obs: dict, episode_start=None):
        depth = np.asarray(obs["depth"])
        n = 1 if depth.ndim == 2 else len(depth)
        if len(self.plans) != n:
            self.reset(n)
        start = np.ones(n, bool) if episode_start is None else np.asarray(episode_start, bool).reshape(n)
        out = np.empty(n, np.int64)
        for i in range(n):
            if start[i]:
                self.plans[i] = self._plan(i)
            out[i] = self.plans[i].pop(0) if self.plans[i] else GRASP
        return int(out[0]) if depth.ndim == 2 else out


@dataclass
class Args:
    episodes: int = 500
    """evaluation episodes"""
    seed: int = 0
    """seed of the episodes"""
    num_envs: int = 8
    """sub-environments of the vector env"""
    transition_noise: float = 0.0
    """probability that a pixel move goes in another direction than commanded"""
    json: str | None = None
    """write the result here (analysis.evaluate's JSON)"""


def main(argv: list[str] | None = None) -> dict:
    import tyro

    from analysis import evaluate as ev

    args = tyro.cli(Args, args=argv, description=__doc__.split("\n\n")[0])
    return ev.main_for(AGENT_NAME, "drawer", args, prog="python agents/scripted_drawer.py")


if __name__ == "__main__":
    main()
