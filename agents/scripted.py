"""Scripted references: plans that read the truth, for the drawer and for localisation.

    python agents/scripted.py --task drawer --episodes 500 --seed 20261216
    python agents/scripted.py --task localization --scene cluttered --episodes 500 --seed 20261216

Not agents: at every episode start they read the truth from the environment through its task's
``oracle_actions`` and play that plan.

* Drawer (``envs.tasks.drawer``): the true displacement, hence the handle's pixel; the plan moves
  straight to where a GRASP holds the handle, then grasps. It shows what an agent that localised the
  handle perfectly could reach, the upper reference of the drawer table, as Random-Belief is the lower.
* Localisation (``envs.tasks.localization``): the true start pixel and the scene's true heights; the
  plan sweeps the fingertips across objects, east-west then north-south, without leaving the image.
  Success is still the belief filter's (its argmax within 1 pixel of the truth), so the reference tells
  how well the filter localises once the hand touches on purpose. An agent has to find the objects
  without knowing where it is, which this reference skips.

They never look at their observations, so they have no weights and no belief input.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

if __package__ in (None, ""):  # run as `python agents/scripted.py`: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

AGENT_NAME = "scripted"
TASKS = ("drawer", "localization")  # the tasks whose env has a scripted plan


class ScriptedPolicy:
    """Plays ``env``'s ``oracle_actions`` plan of each episode: ``reset(num_envs)``, ``act(obs, episode_start)``.

    ``env`` is the env the policy is evaluated on: a vector env from ``envs.make_vec`` (its
    ``oracle_actions(i)``) or a single ``gym.make`` env (``env.unwrapped``'s ``oracle_actions()``), of
    ``DrawerOpening-v0`` or ``TactileLocalization-v0``. ``episode_start`` marks the rows whose observation
    is an episode's first; the plan is read then, from the state the env has just reset to. A plan that
    runs out (a drawer plan ends with GRASP, which ends the episode; a localisation plan is as long as the
    episode) repeats its last action. ``act`` returns an ``(n,)`` int64 array for a batched observation
    dict, an ``int`` for a single one.
    """

    recurrent = False

    def __init__(self, env):
        inner = getattr(env, "unwrapped", env)
        task = getattr(inner, "task_name", None)
        if not hasattr(inner, "oracle_actions") or task not in TASKS:
            raise TypeError(
                f"ScriptedPolicy: expected a DrawerOpening-v0 or TactileLocalization-v0 env (with "
                f"oracle_actions), got {type(env).__name__}" + (f" of the {task!r} task" if task else "")
            )
        self.env = inner
        self.vector = hasattr(inner, "num_envs")
        space = inner.single_action_space if self.vector else inner.action_space
        self.config = {"agent": AGENT_NAME, "task": task, "num_actions": int(space.n)}
        self.plans: list[list[int]] = []
        self.last: list[int] = []

    def reset(self, num_envs: int = 1, seed: int | None = None) -> None:
        self.plans = [[] for _ in range(int(num_envs))]
        self.last = [0] * int(num_envs)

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
            if self.plans[i]:
                self.last[i] = self.plans[i].pop(0)
            out[i] = self.last[i]
        return int(out[0]) if depth.ndim == 2 else out


@dataclass
class Args:
    task: Literal["drawer", "localization"] = "drawer"
    """which task's scripted plan"""
    scene: Literal["uncluttered", "cluttered", "mesh"] = "uncluttered"
    """tabletop scene preset (localisation; the drawer has none)"""
    episodes: int = 500
    """evaluation episodes"""
    seed: int = 0
    """seed of the episodes"""
    num_envs: int = 8
    """sub-environments of the vector env"""
    transition_noise: float = 0.0
    """probability that a pixel move goes in another direction than commanded"""
    json: str | None = None
    """write the result here (agents.evaluation's JSON)"""


def main(argv: list[str] | None = None) -> dict:
    import tyro

    from agents.episodes import main_for

    args = tyro.cli(Args, args=argv, description=__doc__.split("\n\n")[0])
    return main_for(AGENT_NAME, args.task, args, ScriptedPolicy, prog="python agents/scripted.py")


if __name__ == "__main__":
    main()
