"""The evaluation library: :func:`load_policy` (shipped, exported or checkpointed policies), the one
episode loop :func:`evaluate` (from ``agents/episodes.py``) and :func:`run_evaluation`, what
``python -m analysis.evaluate`` runs. The agents and tasks it knows are ``agents/registry.py``'s.

In Python::

    from agents.evaluation import load_policy, evaluate
    import envs
    policy = load_policy("ppo-belief-localization")            # or a path to an exported policy
    env = envs.make_vec("TactileLocalization-v0", 8, scene=my_scene)   # or gym.make(...) / a single env
    print(evaluate(policy, env, episodes=100, seed=0))

``policy.reset(num_envs)`` then ``policy.act(obs)`` take the observation dicts of ``envs.make_vec``
(batched: an ``(n,)`` array of actions) or of a single environment (an ``int``); a recurrent policy is
told where episodes start with ``act(obs, episode_start=mask)`` (``evaluate`` does this).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from agents import pretrained
from agents.episodes import (  # noqa: F401  (the library's public names)
    CONTACT_SPEED,
    EPISODE_ENDS,
    RandomBeliefPolicy,
    check_settings,
    contact_summary,
    end_of,
    evaluate,
    evaluate_and_report,
    write_json_atomic,
)
from agents.greedy_belief import GreedyBeliefPolicy
from agents.registry import (  # noqa: F401
    AGENTS,
    NUM_ACTIONS,
    ONLY_TASKS,
    TASK_IDS,
    TRAINED,
    WEIGHTLESS,
    Agent,
    Scene,
    Task,
)
from agents.scripted import ScriptedPolicy
from tactile_bayes.cli import ArgumentError, require


def network_module(agent: str):
    """The module of a trained agent's network, policy class and checkpoint config (imported on first use:
    it loads torch)."""
    if agent in ("ppo-belief", "ppo-predict"):
        from agents import ppo_belief

        return ppo_belief
    if agent == "ppo-gru":
        from agents import ppo_gru

        return ppo_gru
    raise ValueError(f"policy config names agent {agent!r}; expected one of {list(TRAINED)}")


def _policy_from_config(config: dict, state: dict, device, deterministic: bool, seed: int):
    agent = config.get("agent")
    module = network_module(agent)
    model = module.build_agent(config)
    model.load_state_dict(state, strict=True)
    policy = module.RecurrentPolicy if agent == "ppo-gru" else module.FeedForwardPolicy
    return policy(model, config, device=device, deterministic=deterministic, seed=seed)


def load_policy(name_or_path, *, device: str = "cpu", deterministic: bool = False, seed: int = 0):
    """A policy object with ``reset(num_envs)`` and ``act(obs) -> actions``.

    Args:
        name_or_path: a shipped name (``agents.pretrained.SHIPPED_POLICIES``, e.g.
            ``"ppo-belief-localization"``), ``"random-belief-<task>"``, an exported policy directory or
            its ``config.json`` (JSON + safetensors, the SHA-256 checked; never unpickled), or a training
            ``checkpoint.pt`` (``torch.load(weights_only=True)``).
        device: torch device of the network.
        deterministic: take the argmax action instead of sampling (see the module docstring).
        seed: seed of the policy's sampling generator.
    """
    from agents.common import load_checkpoint, read_policy_files

    name = str(name_or_path)
    if name.startswith("random-belief"):
        task = name[len("random-belief-") :] if name.startswith("random-belief-") else "localization"
        if task not in NUM_ACTIONS:
            raise ValueError(
                f"load_policy: {name!r}: expected random-belief-<task>, task in {list(NUM_ACTIONS)}"
            )
        return RandomBeliefPolicy(NUM_ACTIONS[task], seed=seed, task=task)
    if name in pretrained.SHIPPED_POLICIES:
        path = pretrained.policy_dir(name)
    else:
        path = Path(name_or_path)
        if not path.exists():
            raise FileNotFoundError(
                f"load_policy: {name!r} is neither a shipped policy {list(pretrained.SHIPPED_POLICIES)} "
                "nor an existing path"
            )
    if path.is_file() and path.suffix == ".pt":
        ckpt = load_checkpoint(path)
        args = ckpt["args"]
        agent = ckpt["agent"]
        config = network_module(agent).config_from_args(args, agent)
        return _policy_from_config(config, ckpt["model"], device, deterministic, seed)
    config, state = read_policy_files(path)
    return _policy_from_config(config, state, device, deterministic, seed)


@dataclasses.dataclass
class Args:
    agent: Agent
    """which agent: a trained PPO variant, random-belief (no weights), greedy-belief (navigation only: from
    the belief's argmax straight for the goal), or scripted (drawer, localisation: reads the truth)"""
    task: Task
    """which task (the drawer has five actions)"""
    episodes: int
    """evaluation episodes (>= 1)"""
    seed: int
    """seed of the episodes and of the policy's action sampling"""
    scene: Scene = "uncluttered"
    """tabletop scene preset (the drawer task has none: only 'uncluttered' is accepted)"""
    checkpoint: str | None = None
    """policy directory, its config.json, or a training checkpoint.pt; None: the shipped policy"""
    transition_noise: float = 0.0
    """probability in [0, 1] that a pixel move goes in another direction than commanded"""
    observation_noise: float = 0.0
    """standard deviation (>= 0) of Gaussian noise on every tactile reading, rad/s"""
    start_margin: int | None = None
    """tabletop: start pixels at least this many pixels from every image edge (envs' ``start_margin``);
    None: a policy's training setting (0 for the margin-0 shipped ones), the env's 16 for weightless agents"""
    num_envs: int = 8
    """sub-environments of the vector env"""
    device: str = "cpu"
    """torch device of the policy network"""
    deterministic: bool = False
    """take the argmax action instead of sampling"""
    progress: bool = True
    """show a progress bar"""
    json: str | None = None
    """where the result JSON is written (atomically)"""


def check_args(a: Args) -> None:
    """Raise :class:`tactile_bayes.cli.ArgumentError` naming the flag of a bad value."""
    check_settings(
        a.task, a.scene, a.episodes, a.num_envs, a.transition_noise, a.observation_noise, a.start_margin
    )
    require(a.agent not in WEIGHTLESS or a.checkpoint is None, f"--checkpoint: {a.agent} has no weights")
    only = ONLY_TASKS.get(a.agent, (a.task,))
    require(
        a.task in only,
        f"--agent {a.agent}: this reference exists for the {' and '.join(only)} task only, not {a.task}",
    )


def run_evaluation(a: Args) -> dict:
    """Evaluate the policy ``a`` names, print the result JSON and write it to ``a.json``; returns it."""
    check_args(a)
    if a.agent == "random-belief":
        policy = RandomBeliefPolicy(NUM_ACTIONS[a.task], seed=a.seed, task=a.task)
    elif a.agent == "greedy-belief":
        policy = GreedyBeliefPolicy(seed=a.seed)
    elif a.agent == "scripted":
        policy = ScriptedPolicy  # it reads its plans from the env: made there
    else:
        try:
            name = a.checkpoint or f"{a.agent}-{a.task}"
            policy = load_policy(name, device=a.device, deterministic=a.deterministic, seed=a.seed)
        except (FileNotFoundError, ValueError) as err:
            raise ArgumentError(f"--checkpoint: {err}") from err
        cfg = policy.config
        require(
            cfg.get("agent") == a.agent and cfg.get("task") == a.task,
            f"--checkpoint is a {cfg.get('agent')} policy for {cfg.get('task')}, not {a.agent} for {a.task}",
        )
    return evaluate_and_report(policy, agent=a.agent, task=a.task, scene=a.scene, episodes=a.episodes, seed=a.seed,
                               num_envs=a.num_envs, transition_noise=a.transition_noise,
                               observation_noise=a.observation_noise, start_margin=a.start_margin,
                               progress=a.progress, json_path=a.json)  # fmt: skip
