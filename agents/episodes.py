"""The one episode loop: :func:`evaluate` runs a policy for exactly N seeded episodes and summarises them.

Light to import (numpy; no torch): the weightless agents' scripts and ``analysis.evaluate --help`` run on it.

Training runs call it for their periodic and final evaluations (``agents/common.py``), ``agents.evaluation``
and ``python -m analysis.evaluate`` for every agent's, and the weightless agents' scripts through
:func:`main_for`. :class:`RandomBeliefPolicy` (the Random-Belief baseline's actions) is here because every
PPO run's final report compares its policy with it on the same episodes.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import math
import time
from collections.abc import Sequence

import numpy as np

from agents.registry import TASK_IDS
from tactile_bayes.atomic import atomic_write
from tactile_bayes.cli import call, require

# An action touched something when its noise-free readings (info "peak_finger_speed") exceed this: in free
# space they stay below 1e-12 rad/s, a finger climbing an object's face reaches 1-15 rad/s, and grazes
# fall in between; 0.01 rad/s counts every contact whose readings stand out of the filter's noise floor.
CONTACT_SPEED = 0.01
EPISODE_ENDS = ("success", "failure", "truncation")
# the keys of an evaluation's result JSON, in order (and, where they apply, the EXTRA_KEYS)
RESULT_KEYS = ("agent", "task", "scene", "episodes", "seed", "transition_noise", "observation_noise",
               "success_rate", "mean_reward", "reward_se", "mean_length", "length_se", "steps_per_s",
               "action_frequency", "end_frequency")  # fmt: skip
EXTRA_KEYS = ("success_by_handle", "contact")


class RandomBeliefPolicy:
    """Uniformly random actions from a seeded generator: ``reset(num_envs)``, ``act(obs)``.

    ``act`` returns an ``(n,)`` int64 array for a batched observation dict, an ``int`` for a single one."""

    recurrent = False

    def __init__(self, num_actions: int = 4, seed: int = 0, task: str | None = None):
        if isinstance(num_actions, bool) or num_actions not in (4, 5):
            raise ValueError(f"num_actions: expected 4 (tabletop) or 5 (drawer), got {num_actions!r}")
        self.num_actions = int(num_actions)
        self.config = {"agent": "random-belief", "task": task, "num_actions": self.num_actions}
        self.rng = np.random.default_rng(seed)

    def reset(self, num_envs: int = 1, seed: int | None = None) -> None:
        if seed is not None:
            self.rng = np.random.default_rng(seed)

    def act(self, obs: dict, episode_start=None):
        depth = np.asarray(obs["depth"])
        if depth.ndim == 2:
            return int(self.rng.integers(0, self.num_actions))
        return self.rng.integers(0, self.num_actions, size=len(depth)).astype(np.int64)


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
    space = env.single_action_space if hasattr(env, "single_action_space") else env.action_space
    action_counts = np.zeros(int(space.n), np.int64)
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


def env_kwargs(
    task: str,
    scene: str = "uncluttered",
    *,
    transition_noise: float = 0.0,
    observation_noise: float = 0.0,
    max_steps: int | None = None,
    env_filter: str | None = None,
    belief_boundary: str = "stay",
    start_margin: int | None = None,
) -> dict:
    """``envs.make_vec``'s keyword arguments for these settings; a None (or "stay") leaves the env's default."""
    kwargs: dict = {"transition_noise": transition_noise, "observation_noise": observation_noise}
    if task != "drawer":
        kwargs["scene"] = scene
    if max_steps is not None:
        kwargs["max_steps"] = max_steps
    if env_filter is not None:
        kwargs["filter"] = env_filter
    if belief_boundary != "stay":
        kwargs["belief_boundary"] = belief_boundary
    if start_margin is not None:
        kwargs["start_margin"] = start_margin
    return kwargs


def check_settings(task: str, scene: str, episodes: int, num_envs: int, transition_noise: float,
                   observation_noise: float, start_margin: int | None) -> None:  # fmt: skip
    """Raise :class:`tactile_bayes.cli.ArgumentError` naming the flag of a bad evaluation setting."""
    require(episodes >= 1, f"--episodes: expected an integer >= 1, got {episodes}")
    require(num_envs >= 1, f"--num-envs: expected an integer >= 1, got {num_envs}")
    require(
        math.isfinite(transition_noise) and 0 <= transition_noise <= 1,
        f"--transition-noise: expected a probability in [0, 1], got {transition_noise}",
    )
    require(
        math.isfinite(observation_noise) and observation_noise >= 0,
        f"--observation-noise: expected a value >= 0, got {observation_noise}",
    )
    require(
        task != "drawer" or scene == "uncluttered",
        "--scene: the drawer task has no scene presets (leave --scene at its default)",
    )
    require(
        start_margin is None or (0 <= start_margin <= 31 and task != "drawer"),
        f"--start-margin: expected pixels in [0, 31] on a tabletop task, got {start_margin} on {task}",
    )


def write_json_atomic(path, data: dict) -> None:
    """Write ``data`` as indented JSON to ``path`` atomically (a crash leaves the old file or the new one)."""
    text = json.dumps(data, indent=2, sort_keys=False) + "\n"
    json.loads(text)  # what is written must load
    atomic_write(path, text.encode())


def evaluate_and_report(policy, *, agent: str, task: str, scene: str = "uncluttered", episodes: int,
                        seed: int, num_envs: int = 8, transition_noise: float = 0.0,
                        observation_noise: float = 0.0, start_margin: int | None = None,
                        progress: bool = True, json_path: str | None = None) -> dict:  # fmt: skip
    """Evaluate ``policy`` (a policy object, or ``policy(env)`` making one) on the task's vector env, print
    the result JSON and write it to ``json_path``; returns it.

    ``start_margin`` None: for a trained policy, the setting it was trained with (its config's ``args``;
    0, the whole image, where the config predates the option, as the margin-0 policies' do); for the
    weightless agents, the env's default. A policy trained with the belief's "exit" boundary rule is
    evaluated under the rule it learned on."""
    import envs
    from envs.tasks.tabletop import DEFAULT_START_MARGIN

    config = getattr(policy, "config", None) or {}
    trained = config.get("args", {})  # a trained policy's Args; the weightless agents have none
    boundary = trained.get("belief_boundary", "stay")
    margin = start_margin
    if margin is None and "args" in config:
        margin = trained.get("start_margin", 0)
    if margin is None:
        margin = DEFAULT_START_MARGIN
    kwargs = env_kwargs(task, scene, transition_noise=transition_noise, observation_noise=observation_noise,
                        belief_boundary=boundary, start_margin=None if task == "drawer" else margin)  # fmt: skip
    env = envs.make_vec(TASK_IDS[task], num_envs, **kwargs)
    if not hasattr(policy, "act"):
        policy = policy(env)
    meta = {"agent": agent, "task": task, "scene": scene, "transition_noise": transition_noise,
            "observation_noise": observation_noise}  # fmt: skip
    try:
        res = evaluate(policy, env, episodes, seed, progress=progress, **meta)
    finally:
        env.close()
    out = {k: res[k] for k in RESULT_KEYS}
    if boundary != "stay":
        out["belief_boundary"] = boundary
    if task != "drawer":  # part of the tabletop task's definition, so always said
        out["start_margin"] = margin
    out.update({k: res[k] for k in EXTRA_KEYS if k in res})
    if json_path is not None:
        write_json_atomic(json_path, out)
    print(json.dumps(out, indent=2))
    return out


def main_for(agent: str, task: str, options, make_policy, prog: str) -> dict:
    """A weightless agent's script: ``options`` (its dataclass: ``episodes``, ``seed``, ``scene``, noise
    levels, ``num_envs``, ``json``, ...) checked and evaluated with ``make_policy(env)``; a bad value is one
    line on stderr and exit status 2 (``prog`` names the script there)."""
    given = {f.name: getattr(options, f.name) for f in dataclasses.fields(options)}
    settings = {"scene": "uncluttered", "num_envs": 8, "transition_noise": 0.0, "observation_noise": 0.0}
    settings.update({k: v for k, v in given.items() if k in settings})

    def run(_):
        check_settings(task, settings["scene"], given["episodes"], settings["num_envs"],
                       settings["transition_noise"], settings["observation_noise"], None)  # fmt: skip
        return evaluate_and_report(make_policy, agent=agent, task=task, episodes=given["episodes"],
                                   seed=given["seed"], json_path=given.get("json"), **settings)  # fmt: skip

    return call(run, None, prog=prog)
