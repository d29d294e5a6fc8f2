"""The one registry of tasks and agents: what ``agents.evaluation``, ``analysis.evaluate``,
``analysis.sweep`` and ``agents.pretrained`` know about them. Plain data (and its ``Literal`` types for
the command lines), importable without torch."""

from __future__ import annotations

from typing import Literal

# the agents' --task names and their gymnasium ids; the drawer has a fifth action, GRASP
TASK_IDS = {
    "localization": "TactileLocalization-v0",
    "navigation": "TactileNavigation-v0",
    "drawer": "DrawerOpening-v0",
}
NUM_ACTIONS = {"localization": 4, "navigation": 4, "drawer": 5}
SCENES = ("uncluttered", "cluttered", "mesh")

# agent name -> its training script (None: weightless, evaluated without a trained policy) and the tasks it
# exists for; every trained agent has a shipped policy "<agent>-<task>" per task (agents/pretrained/)
AGENTS = {
    "ppo-belief": {"script": "agents/ppo_belief.py", "tasks": tuple(TASK_IDS)},
    "ppo-predict": {"script": "agents/ppo_predict.py", "tasks": tuple(TASK_IDS)},
    "ppo-gru": {"script": "agents/ppo_gru.py", "tasks": tuple(TASK_IDS)},
    "random-belief": {"script": None, "tasks": tuple(TASK_IDS)},
    # the hand-written references: from the belief's argmax straight for the goal; reading the truth
    "greedy-belief": {"script": None, "tasks": ("navigation",)},
    "scripted": {"script": None, "tasks": ("drawer", "localization")},
}
TRAINED = tuple(a for a, spec in AGENTS.items() if spec["script"] is not None)
WEIGHTLESS = tuple(a for a, spec in AGENTS.items() if spec["script"] is None)
ONLY_TASKS = {a: spec["tasks"] for a, spec in AGENTS.items() if spec["tasks"] != tuple(TASK_IDS)}
SHIPPED_POLICIES = tuple(f"{a}-{t}" for a in TRAINED for t in AGENTS[a]["tasks"])

Agent = Literal[tuple(AGENTS)]
Task = Literal[tuple(TASK_IDS)]
Scene = Literal[SCENES]
