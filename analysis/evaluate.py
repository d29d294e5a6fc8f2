"""Evaluate the paper's agents: shipped policies, exported policies or training checkpoints.

    python -m analysis.evaluate --agent ppo-belief --task localization --scene uncluttered \\
        --episodes 500 --seed 20261216 --json results/eval_ppo_belief_localization.json

Without ``--checkpoint`` the shipped policy ``<agent>-<task>`` (``agents/pretrained/``) is used;
``--checkpoint`` takes an exported policy directory (``runs/<run>/policy``), its ``config.json``, or a
training ``checkpoint.pt`` (read with ``torch.load(weights_only=True)``). ``random-belief`` needs no
weights: uniform random actions, the belief filter deciding success. ``scripted`` (drawer and
localisation) reads the truth and plays its task's plan (``agents/scripted.py``): straight to the true
handle position, or across the objects from the true start pixel;
``greedy-belief`` (navigation only) heads from the belief's argmax straight for the goal
(``agents/greedy_belief.py``).

Actions: a trained policy *samples* from its action distribution (with its own generator, seeded by
``--seed``, so a run is reproducible); ``--deterministic`` takes the argmax instead. A deterministic
policy can cycle forever where the belief does not change (moving back and forth in free space), which
the sampled one escapes; the paper's agents are stochastic PPO policies.

The JSON has ``agent, task, scene, episodes, seed, transition_noise, observation_noise, success_rate,
mean_reward`` (mean episodic reward x 100, as in the paper's tables), ``reward_se`` (its standard error),
``mean_length, length_se``, ``steps_per_s`` (agent steps per second, policy and environment) and
``action_frequency`` (the share of the episodes' actions per action index, in the env's order: NORTH,
SOUTH, EAST, WEST, and GRASP on the drawer), and on the drawer ``success_by_handle``.

In Python::

    from analysis.evaluate import load_policy, evaluate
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
import inspect
import json
import math
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Literal, get_args

import numpy as np

from agents.greedy_belief import GreedyBeliefPolicy
from agents.random_belief import RandomBeliefPolicy
from agents.scripted import ScriptedPolicy
from tactile_bayes.atomic import atomic_write
from tactile_bayes.cli import ArgumentError, require, run

PROG = "python -m analysis.evaluate"
Agent = Literal["ppo-belief", "ppo-predict", "ppo-gru", "random-belief", "greedy-belief", "scripted"]
Task = Literal["localization", "navigation", "drawer"]
Scene = Literal["uncluttered", "cluttered", "mesh"]
TASK_IDS = {
    "localization": "TactileLocalization-v0",
    "navigation": "TactileNavigation-v0",
    "drawer": "DrawerOpening-v0",
}
AGENTS = get_args(Agent)
WEIGHTLESS = ("random-belief", "greedy-belief", "scripted")  # agents evaluated without a trained policy
# the hand-written references and the tasks they exist for
ONLY_TASKS = {"greedy-belief": ("navigation",), "scripted": ("drawer", "localization")}
NUM_ACTIONS = {"localization": 4, "navigation": 4, "drawer": 5}
# An action touched something when its noise-free readings (info "peak_finger_speed") exceed this: in free
# space they stay below 1e-12 rad/s, a finger climbing an object's face reaches 1-15 rad/s, and grazes
# fall in between; 0.01 rad/s counts every contact whose readings stand out of the filter's noise floor.
CONTACT_SPEED = 0.01


def _policy_from_config(config: dict, state: dict, device, deterministic: bool, seed: int):
    agent = config.get("agent")
    if agent in ("ppo-belief", "ppo-predict"):
        from agents.ppo_belief import FeedForwardPolicy, build_agent

        model = build_agent(config)
        model.load_state_dict(state, strict=True)
        return FeedForwardPolicy(model, config, device=device, deterministic=deterministic, seed=seed)
    if agent == "ppo-gru":
        from agents.ppo_gru import RecurrentPolicy, build_agent

        model = build_agent(config)
        model.load_state_dict(state, strict=True)
        return RecurrentPolicy(model, config, device=device, deterministic=deterministic, seed=seed)
    raise ValueError(f"policy config names agent {agent!r}; expected one of {AGENTS[:3]}")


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
    from agents import pretrained
    from agents.ppo_belief import load_checkpoint, read_policy_files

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
        if agent == "ppo-gru":
            from agents.ppo_gru import config_from_args
        else:
            from agents.ppo_belief import config_from_args
        config = config_from_args(args, agent)
        return _policy_from_config(config, ckpt["model"], device, deterministic, seed)
    config, state = read_policy_files(path)
    return _policy_from_config(config, state, device, deterministic, seed)


def _accepts_episode_start(policy) -> bool:
    try:
        return "episode_start" in inspect.signature(policy.act).parameters
    except (TypeError, ValueError):
        return False


def _summary(rewards, lengths, successes, steps: int, seconds: float) -> dict:
    n = len(rewards)
    r, ln = np.asarray(rewards, float), np.asarray(lengths, float)

    def se(x):  # undefined for one episode: None (JSON null), never NaN
        return float(x.std(ddof=1) / math.sqrt(n)) if n > 1 else None

    return {
        "episodes": n,
        "success_rate": float(np.mean(successes)),
        "mean_reward": float(100.0 * r.mean()),
        "reward_se": None if n < 2 else 100.0 * se(r),
        "mean_length": float(ln.mean()),
        "length_se": se(ln),
        "steps_per_s": float(steps / max(seconds, 1e-9)),
    }


def evaluate(policy, env, episodes: int, seed: int, *, progress: bool = True, **meta) -> dict:
    """Run exactly ``episodes`` episodes of ``policy`` on ``env`` and summarise them.

    Args:
        policy: anything with ``reset(num_envs)`` and ``act(obs)`` (see :func:`load_policy`).
        env: a vector env from ``envs.make_vec`` (next-step autoreset; sub-environment ``i`` plays
            ``episodes // n`` episodes, one more for the first ``episodes % n``), or a single gymnasium
            env (``reset(seed=seed)`` once, then ``reset()`` between episodes). A user ``envs.Scene``
            works through either.
        episodes: number of episodes (>= 1).
        seed: the episodes' seed (training used other seeds: see the agents' ``--eval-seed``).
        progress: show a tqdm bar.
        **meta: extra keys for the result (``agent``, ``task``, ``scene``, noise levels, ...).

    Returns:
        ``{"episodes", "seed", "success_rate", "mean_reward", "reward_se", "mean_length", "length_se",
        "steps_per_s", "action_frequency", "end_frequency", "contact", **meta}``; ``mean_reward`` is x 100;
        ``action_frequency[a]`` is the share of the episodes' actions that were action ``a`` (a collapsed
        policy shows here); ``end_frequency`` the shares of episodes that ended in ``"success"``, in
        ``"failure"`` (terminated without success: on the tabletop the hand left the image, on the drawer
        also a GRASP that did not open it) and in ``"truncation"`` (the horizon, or a MuJoCo instability). On
        the drawer (its info has ``handle_kind``) also ``"success_by_handle": {kind: {"episodes",
        "success_rate"}}``. Where the env's info has ``peak_finger_speed`` (the package's envs),
        ``contact`` tells whether an episode touched anything (an action whose noise-free finger speed
        exceeded :data:`CONTACT_SPEED`): ``{"threshold_rad_per_s", "share_touched", "ends_if_touched",
        "ends_if_untouched", "mean_first_touch_step"}``, the ends as in ``end_frequency`` (None where no
        episode is in the group); the step of the first touch counts from 1.
    """
    from gymnasium.vector import AutoresetMode, VectorEnv
    from tqdm.auto import tqdm

    if isinstance(episodes, bool) or not isinstance(episodes, (int, np.integer)) or episodes < 1:
        raise ValueError(f"episodes: expected an integer >= 1, got {episodes!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed: expected an integer, got {type(seed).__name__}")
    if not (hasattr(policy, "act") and hasattr(policy, "reset")):
        raise TypeError(
            f"policy: expected an object with reset(num_envs) and act(obs), got {type(policy).__name__}"
        )
    with_start = _accepts_episode_start(policy)
    rewards, lengths, successes, handles, ends, first_touch = [], [], [], [], [], []
    action_counts = np.zeros(int(getattr(env, "single_action_space", env.action_space).n), np.int64)
    bar = tqdm(total=int(episodes), unit="ep", desc="evaluate", disable=not progress, dynamic_ncols=True)
    t0, steps = time.perf_counter(), 0
    if isinstance(env, VectorEnv):
        mode = env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
        if mode != AutoresetMode.NEXT_STEP:
            raise ValueError(f"evaluate: the vector env must use AutoresetMode.NEXT_STEP, not {mode}")
        n = env.num_envs
        quota = np.array([episodes // n + (i < episodes % n) for i in range(n)])
        count = np.zeros(n, np.int64)
        ep_ret, ep_len = np.zeros(n), np.zeros(n, np.int64)
        ep_touch = np.zeros(n, np.int64)  # the step of the episode's first touch, 0 before it
        policy.reset(n)
        obs, _ = env.reset(seed=int(seed))
        start, pending = np.ones(n, bool), np.zeros(n, bool)
        while (count < quota).any():
            actions = np.asarray(
                policy.act(obs, episode_start=start) if with_start else policy.act(obs), dtype=np.int64
            )
            obs, r, term, trunc, info = env.step(actions)
            live = ~pending  # a pending row's step was the autoreset after its done: no transition
            counted = live & (count < quota)
            steps += int(counted.sum())
            action_counts += np.bincount(actions[counted], minlength=len(action_counts))
            ep_ret += np.where(live, r, 0.0)
            ep_len += live
            if "peak_finger_speed" in info:
                hit = live & (ep_touch == 0) & (np.asarray(info["peak_finger_speed"]) > CONTACT_SPEED)
                ep_touch[hit] = ep_len[hit]
            done = (term | trunc) & live
            for i in np.flatnonzero(done):
                if count[i] < quota[i]:
                    rewards.append(float(ep_ret[i]))
                    lengths.append(int(ep_len[i]))
                    successes.append(bool(info["is_success"][i]))
                    ends.append(end_of(successes[-1], bool(term[i])))
                    first_touch.append(int(ep_touch[i]) if "peak_finger_speed" in info else None)
                    if "handle_kind" in info:
                        handles.append(str(info["handle_kind"][i]))
                    count[i] += 1
                    bar.update(1)
                ep_ret[i], ep_len[i], ep_touch[i] = 0.0, 0, 0
            start, pending = pending, done
    else:
        policy.reset(1)
        for k in range(int(episodes)):
            obs, info = env.reset(seed=int(seed)) if k == 0 else env.reset()
            if k > 0:
                policy.reset(1)
            total, length, first, touch = 0.0, 0, True, None
            while True:
                if with_start:
                    a = policy.act(obs, episode_start=np.array([first]))
                else:
                    a = policy.act(obs)
                first, a = False, int(np.asarray(a).reshape(()))
                action_counts[a] += 1
                obs, r, term, trunc, info = env.step(a)
                total, length, steps = total + float(r), length + 1, steps + 1
                if "peak_finger_speed" in info:
                    touch = touch or (length if info["peak_finger_speed"] > CONTACT_SPEED else 0)
                if term or trunc:
                    break
            rewards.append(total)
            lengths.append(length)
            successes.append(bool(info["is_success"]))
            ends.append(end_of(successes[-1], bool(term)))
            first_touch.append(touch)
            if "handle_kind" in info:
                handles.append(str(info["handle_kind"]))
            bar.update(1)
    bar.close()
    out = {"seed": int(seed), **meta}
    out.update(_summary(rewards, lengths, successes, steps, time.perf_counter() - t0))
    out["action_frequency"] = (action_counts / max(action_counts.sum(), 1)).tolist()
    out["end_frequency"] = {end: ends.count(end) / len(ends) for end in EPISODE_ENDS}
    if all(t is not None for t in first_touch):
        out["contact"] = contact_summary(first_touch, ends)
    if handles:
        kinds, ok = np.asarray(handles), np.asarray(successes)
        out["success_by_handle"] = {
            str(k): {"episodes": int((kinds == k).sum()), "success_rate": float(ok[kinds == k].mean())}
            for k in sorted(set(handles))
        }
    return out


EPISODE_ENDS = ("success", "failure", "truncation")


def contact_summary(first_touch: Sequence[int], ends: Sequence[str]) -> dict:
    """``evaluate``'s ``contact``: per episode the step of its first touch (0: none) and how it ended."""
    touched = [t > 0 for t in first_touch]

    def shares(group: bool):
        picked = [e for e, t in zip(ends, touched, strict=True) if t == group]
        return {end: picked.count(end) / len(picked) for end in EPISODE_ENDS} if picked else None

    steps = [t for t in first_touch if t > 0]
    return {
        "threshold_rad_per_s": CONTACT_SPEED,
        "share_touched": sum(touched) / len(touched),
        "ends_if_touched": shares(True),
        "ends_if_untouched": shares(False),
        "mean_first_touch_step": float(np.mean(steps)) if steps else None,
    }


def end_of(success: bool, terminated: bool) -> str:
    """How an episode ended (:data:`EPISODE_ENDS`): a success, a termination without one, a truncation."""
    return "success" if success else ("failure" if terminated else "truncation")


def write_json_atomic(path: str | os.PathLike, data: dict) -> None:
    """Write ``data`` as indented JSON to ``path`` atomically (a crash leaves the old file or the new one)."""
    text = json.dumps(data, indent=2, sort_keys=False) + "\n"
    json.loads(text)  # what is written must load
    atomic_write(path, text.encode())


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
    None: the setting the policy was trained with (0 for the shipped ones and the weightless agents)"""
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
    require(a.episodes >= 1, f"--episodes: expected an integer >= 1, got {a.episodes}")
    require(a.num_envs >= 1, f"--num-envs: expected an integer >= 1, got {a.num_envs}")
    require(
        math.isfinite(a.transition_noise) and 0 <= a.transition_noise <= 1,
        f"--transition-noise: expected a probability in [0, 1], got {a.transition_noise}",
    )
    require(
        math.isfinite(a.observation_noise) and a.observation_noise >= 0,
        f"--observation-noise: expected a value >= 0, got {a.observation_noise}",
    )
    require(
        a.task != "drawer" or a.scene == "uncluttered",
        "--scene: the drawer task has no scene presets (leave --scene at its default)",
    )
    require(
        a.start_margin is None or (0 <= a.start_margin <= 31 and a.task != "drawer"),
        f"--start-margin: expected pixels in [0, 31] on a tabletop task, got {a.start_margin} on {a.task}",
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
    import envs

    if a.agent == "random-belief":
        policy = RandomBeliefPolicy(NUM_ACTIONS[a.task], seed=a.seed, task=a.task)
    elif a.agent == "greedy-belief":
        policy = GreedyBeliefPolicy(seed=a.seed)
    elif a.agent == "scripted":
        policy = None  # it reads its plans from the env, made below
    else:
        try:
            policy = load_policy(
                a.checkpoint or f"{a.agent}-{a.task}",
                device=a.device,
                deterministic=a.deterministic,
                seed=a.seed,
            )
        except (FileNotFoundError, ValueError) as err:
            raise ArgumentError(f"--checkpoint: {err}") from err
        cfg = policy.config
        require(
            cfg.get("agent") == a.agent and cfg.get("task") == a.task,
            f"--checkpoint is a {cfg.get('agent')} policy for {cfg.get('task')}, not {a.agent} for {a.task}",
        )
    kwargs = {"transition_noise": a.transition_noise, "observation_noise": a.observation_noise}
    if a.task != "drawer":
        kwargs["scene"] = a.scene
    # a policy trained with the belief's "exit" boundary rule is evaluated under the rule it learned on
    boundary = (getattr(policy, "config", None) or {}).get("args", {}).get("belief_boundary", "stay")
    if boundary != "stay":
        kwargs["belief_boundary"] = boundary
    margin = a.start_margin
    if margin is None:  # the task the policy learned
        margin = (getattr(policy, "config", None) or {}).get("args", {}).get("start_margin", 0)
    if margin:
        kwargs["start_margin"] = margin
    env = envs.make_vec(TASK_IDS[a.task], a.num_envs, **kwargs)
    if policy is None:
        policy = ScriptedPolicy(env)
    meta = {
        "agent": a.agent,
        "task": a.task,
        "scene": a.scene,
        "transition_noise": a.transition_noise,
        "observation_noise": a.observation_noise,
    }
    try:
        res = evaluate(policy, env, a.episodes, a.seed, progress=a.progress, **meta)
    finally:
        env.close()
    keys = (
        "agent",
        "task",
        "scene",
        "episodes",
        "seed",
        "transition_noise",
        "observation_noise",
        "success_rate",
        "mean_reward",
        "reward_se",
        "mean_length",
        "length_se",
        "steps_per_s",
        "action_frequency",
        "end_frequency",
    )
    out = {k: res[k] for k in keys}
    if boundary != "stay":
        out["belief_boundary"] = boundary
    if margin:
        out["start_margin"] = margin
    for extra in ("success_by_handle", "contact"):
        if extra in res:
            out[extra] = res[extra]
    if a.json is not None:
        write_json_atomic(a.json, out)
    print(json.dumps(out, indent=2))
    return out


def main_for(agent: str, task: str, options, prog: str = PROG) -> dict:
    """:func:`main` for one agent's own script (``agents/random_belief.py`` and the references): the
    fields of its ``options`` dataclass that are flags of :class:`Args` (``episodes``, ``seed``,
    ``scene``, noise levels, ``json``, ...) become those flags; a field left at None is not passed.
    ``prog`` names the script in a user error's one line."""
    flags = {f.name for f in dataclasses.fields(Args)} - {"agent", "task"}
    argv = ["--agent", agent, "--task", task]
    for field in dataclasses.fields(options):
        value = getattr(options, field.name)
        if field.name in flags and value is not None:
            argv += [f"--{field.name.replace('_', '-')}", str(value)]
    return run(run_evaluation, Args, prog=prog, argv=argv, description=__doc__.split("\n\n")[0])


def main(argv: Sequence[str] | None = None) -> dict:
    """The command line (``argv``, default ``sys.argv[1:]``): parse it into :class:`Args` and evaluate.

    A bad value is one line on stderr and exit status 2 (:func:`tactile_bayes.cli.run`)."""
    return run(run_evaluation, Args, prog=PROG, argv=argv, description=__doc__.split("\n\n")[0])


if __name__ == "__main__":
    main()
