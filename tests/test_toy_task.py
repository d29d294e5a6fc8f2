"""A new task is one module of hooks: a toy task defined here alone runs through every public entry.

"Touch": the tabletop scene (composition with the shared tabletop hooks), success as soon as any
finger reading of an action exceeds a threshold, i.e. the hand touched an object. Registered through
``envs.register_task`` and then used by ``gym.make``, ``envs.make_vec`` and gymnasium's ``check_env``.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs
from envs.tasks.tabletop import TabletopTask

THRESHOLD = 1.0  # rad/s: free-space readings are ~0, a touch gives several rad/s


class TouchTask(TabletopTask):
    """Touch any object: reward 1 and terminated when a reading of the action exceeds ``threshold``."""

    name = "touch"
    default_max_steps = 12

    def __init__(self, scene="cluttered", threshold: float = THRESHOLD):
        super().__init__(scene)
        self.threshold = float(threshold)

    def outcome(self, row) -> tuple[float, bool]:
        touched = self.is_success(row)
        return float(touched), touched

    def is_success(self, row) -> bool:
        return (not row.left) and bool(np.abs(row.tactile).max() > self.threshold)


ENV_ID = "TactileTouch-v0"
if ENV_ID not in envs.ENV_IDS:
    envs.register_task("touch", TouchTask, env_id=ENV_ID)


def test_the_toy_task_passes_check_env():
    env = gym.make(ENV_ID, filter="uniform", disable_env_checker=True)
    check_env(env.unwrapped, skip_render_check=True)
    assert env.action_space.n == 4 and "goal" not in env.observation_space.spaces


def _episodes(env, seeds, steps=12):
    out = []
    for s in seeds:
        obs, _ = env.reset(seed=s)
        rng = np.random.default_rng(s)
        for _ in range(steps):
            obs, r, term, trunc, info = env.step(int(rng.integers(4)))
            if term or trunc:
                break
        out.append((r, term, trunc, float(np.abs(obs["tactile"]).max()), info["is_success"]))
    return out


def test_touching_ends_the_episode_with_reward_one():
    env = gym.make(ENV_ID, filter="uniform")
    rows = _episodes(env, range(12))
    for r, term, trunc, peak, success in rows:
        # the reward follows from the observation alone: the last action's readings
        touched = peak > THRESHOLD and term and not trunc
        assert (r == 1.0) == touched == success
    assert sum(r for r, *_ in rows) >= 2, "a cluttered table is touched within 12 random actions"
    assert any(r == 0.0 for r, *_ in rows)


def test_make_vec_runs_the_toy_task_as_the_single_env():
    vec = envs.make_vec(ENV_ID, 3, filter="uniform", autoreset_mode="same_step", nthread=0)
    obs, _ = vec.reset(seed=5)
    single = [gym.make(ENV_ID, filter="uniform").unwrapped for _ in range(3)]
    for i, e in enumerate(single):
        for k, v in e.reset(seed=5 + i)[0].items():
            np.testing.assert_array_equal(obs[k][i], v)
    rng = np.random.default_rng(0)
    ended = np.zeros(3, bool)
    for _ in range(12):
        a = rng.integers(0, 4, 3)
        obs, r, term, trunc, info = vec.step(a)
        for i, e in enumerate(single):
            if ended[i]:
                continue
            so, sr, st, stt, _ = e.step(int(a[i]))
            assert sr == r[i] and st == term[i] and stt == trunc[i]
            got = info["final_obs"][i] if (term[i] or trunc[i]) else {k: v[i] for k, v in obs.items()}
            for k in so:
                np.testing.assert_array_equal(got[k], so[k])
            ended[i] = st or stt
    assert isinstance(vec, envs.TaskVectorEnv) and vec.task.name == "touch"
    vec.close()


def test_register_task_refuses_a_taken_name():
    with pytest.raises(ValueError, match="already registered"):
        envs.register_task("touch", TouchTask, env_id=ENV_ID)
    with pytest.raises(TypeError, match="Task subclass"):
        envs.register_task("touch2", object())
