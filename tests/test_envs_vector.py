"""envs.make_vec: batched stepping agrees exactly with separate environments; autoreset modes."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.vector import AutoresetMode

import envs
from tactile_bayes import HistogramFilter, ShiftTransition, UniformObservation

N = 4
# the default prior: uniform over the start square, 16 px inside every edge of the 64 x 64 image
START_PRIOR = np.zeros((64, 64))
START_PRIOR[16:48, 16:48] = 1 / 32**2


def _singles(env_id, n, **kwargs):
    cls = envs.TactileLocalizationEnv if "Localization" in env_id else envs.TactileNavigationEnv
    return [cls(**kwargs) for _ in range(n)]


@pytest.mark.parametrize(
    "env_id, kwargs",
    [
        ("TactileLocalization-v0", dict(scene="cluttered", transition_noise=0.1, observation_noise=0.05)),
        ("TactileNavigation-v0", dict(scene="mesh", depth_noise=True)),
    ],
)
def test_vector_env_agrees_exactly_with_separate_envs(env_id, kwargs):
    # "uniform": a filter whose arithmetic is elementwise, so B = 1 and B = N round identically and the
    # comparison is bit for bit (physics, readings, rewards, resets and beliefs)
    kwargs = {**kwargs, "max_steps": 4, "filter": "uniform"}
    vec = envs.make_vec(env_id, N, **kwargs)
    singles = _singles(env_id, N, **kwargs)
    obs, infos = vec.reset(seed=100)
    single_obs = [e.reset(seed=100 + i) for i, e in enumerate(singles)]
    for i in range(N):
        for k in obs:
            np.testing.assert_array_equal(obs[k][i], single_obs[i][0][k])
        np.testing.assert_array_equal(infos["pixel"][i], single_obs[i][1]["pixel"])
    rng = np.random.default_rng(0)
    pending = [False] * N
    n_resets = 0
    for _ in range(14):
        actions = rng.integers(0, 4, N)
        obs, rew, term, trunc, infos = vec.step(actions)
        for i, e in enumerate(singles):
            if pending[i]:  # NEXT_STEP: this step resets sub-env i and ignores its action
                s_obs, s_info = e.reset()
                s_rew, s_term, s_trunc = 0.0, False, False
                pending[i] = False
                n_resets += 1
            else:
                s_obs, s_rew, s_term, s_trunc, s_info = e.step(int(actions[i]))
                pending[i] = s_term or s_trunc
            for k in obs:
                np.testing.assert_array_equal(obs[k][i], s_obs[k], err_msg=f"env {i} key {k}")
            assert (rew[i], term[i], trunc[i]) == (s_rew, s_term, s_trunc)
            np.testing.assert_array_equal(infos["pixel"][i], s_info["pixel"])
            np.testing.assert_array_equal(infos["estimate"][i], s_info["estimate"])
    assert n_resets >= N  # every sub-env went through at least one autoreset
    vec.close()


def test_spaces_and_gym_make_vec():
    vec = gym.make_vec("TactileNavigation-v0", num_envs=3, vectorization_mode="vector_entry_point", tau=4)
    assert vec.num_envs == 3
    obs, _ = vec.reset(seed=0)
    assert vec.observation_space.contains(obs)
    assert obs["tactile"].shape == (3, 5, 4, 2) and obs["goal"].shape == (3, 64, 64)
    assert vec.action_space == gym.spaces.MultiDiscrete([4, 4, 4])
    assert vec.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    obs, *_ = vec.step(vec.action_space.sample())
    assert vec.observation_space.contains(obs)
    assert vec.filter.belief.shape == (3, 64, 64)
    vec.close()


def test_same_step_autoreset():
    vec = envs.make_vec("TactileLocalization-v0", 2, max_steps=2, autoreset_mode="same_step")
    vec.reset(seed=3)
    vec.step(np.array([0, 1]))
    obs, rew, term, trunc, infos = vec.step(np.array([2, 3]))
    assert trunc.any() or term.any()
    done = np.flatnonzero(term | trunc)
    assert infos["_final_obs"][done].all()
    for i in done:
        assert infos["final_obs"][i]["belief"].shape == (64, 64)
        np.testing.assert_allclose(obs["belief"][i], START_PRIOR, rtol=1e-5)  # already reset
        assert not obs["tactile"][i].any()


def test_disabled_autoreset_and_reset_mask():
    vec = envs.make_vec("TactileLocalization-v0", 2, max_steps=1, autoreset_mode=AutoresetMode.DISABLED)
    vec.reset(seed=3)
    obs, _, term, trunc, infos = vec.step(np.array([0, 1]))
    assert (term | trunc).all()  # max_steps=1
    again, rew, term2, trunc2, _ = vec.step(np.array([0, 1]))
    np.testing.assert_array_equal(term2 | trunc2, True)
    done = np.flatnonzero(term | trunc)
    for i in done:  # finished sub-envs repeat their last observation until reset
        np.testing.assert_array_equal(again["belief"][i], obs["belief"][i])
        assert rew[i] == 0.0
    pixel_before = infos["pixel"].copy()
    obs2, infos2 = vec.reset(options={"reset_mask": np.array([True, False])})
    np.testing.assert_allclose(obs2["belief"][0], START_PRIOR, rtol=1e-5)
    np.testing.assert_array_equal(infos2["pixel"][1], pixel_before[1])


def test_partial_filter_reset_leaves_other_rows_bit_identical():
    vec = envs.make_vec("TactileLocalization-v0", 3, scene="uncluttered")
    vec.reset(seed=0)
    vec.step(np.array([0, 1, 2]))
    before = vec.filter.log_belief.clone()
    vec.reset(options={"reset_mask": np.array([False, True, False])})
    after = vec.filter.log_belief
    assert (after[0] == before[0]).all() and (after[2] == before[2]).all()
    np.testing.assert_allclose(after[1].exp().numpy(), START_PRIOR, rtol=1e-5)


def test_vector_env_accepts_a_filter_object_or_factory():
    filt = HistogramFilter(ShiftTransition(0.0), UniformObservation())
    vec = envs.make_vec("TactileLocalization-v0", 2, filter=filt)
    vec.reset(seed=0)
    assert vec.filter is filt and filt.batch_size == 2
    made = []

    def factory(batch_size):
        made.append(batch_size)
        return HistogramFilter(ShiftTransition(0.0), UniformObservation())

    envs.make_vec("TactileLocalization-v0", 3, filter=factory).reset(seed=0)
    assert made == [3]


def test_vector_bad_input():
    with pytest.raises(ValueError, match="unknown env_id"):
        envs.make_vec("CartPole-v1", 2)
    vec = envs.make_vec("TactileLocalization-v0", 2)
    with pytest.raises(RuntimeError, match="reset"):
        vec.step(np.array([0, 0]))
    vec.reset(seed=0)
    with pytest.raises(ValueError, match="actions"):
        vec.step(np.array([0, 0, 0]))
    with pytest.raises(ValueError, match="actions"):
        vec.step(np.array([0, 7]))
    with pytest.raises(ValueError, match="actions"):
        vec.step(np.array([0.0, 1.0]))
    with pytest.raises(ValueError, match="reset_mask"):
        vec.reset(options={"reset_mask": np.array([1, 0])})
    with pytest.raises(ValueError, match="autoreset_mode"):
        envs.make_vec("TactileLocalization-v0", 2, autoreset_mode="sometimes")


def test_vector_record_and_render():
    vec = envs.make_vec("TactileNavigation-v0", 2, record=True, render_mode="rgb_array")
    vec.reset(seed=0)
    vec.step(np.array([0, 2]))
    rec = vec.episode_record(1)
    assert rec["pixels"].shape[0] == rec["actions"].shape[0] + 1 <= 6
    frames = vec.render()
    assert len(frames) == 2 and frames[0].shape == (256, 256, 3)


def test_walk_core_never_ends_an_episode_on_success():
    from envs.core import make_core

    core = make_core("localization", num_envs=2, walk=True, max_steps=4, record=True)
    core.reset([0, 1], [np.random.default_rng(0), np.random.default_rng(1)])
    for _ in range(4):
        live = [i for i in range(2) if not core.rows[i].done]
        out = core.step(np.array([0, 1]), active=live)
        for i in live:
            assert out["reward"][i] == 0.0
            assert not out["terminated"][i] or core.rows[i].left
    assert all(r.done for r in core.rows)
    core.close()


def test_vector_env_with_the_learned_filter_agrees_to_float_rounding():
    """The shipped learned filter's convolutions and matrix products round differently at batch 1 and
    batch N, so its beliefs agree to float32 rounding, not bit for bit; everything else is exact."""
    vec = envs.make_vec("TactileLocalization-v0", N, max_steps=3)
    singles = _singles("TactileLocalization-v0", N, max_steps=3)
    obs, _ = vec.reset(seed=7)
    single = [e.reset(seed=7 + i)[0] for i, e in enumerate(singles)]
    for i in range(N):
        np.testing.assert_allclose(obs["belief"][i], single[i]["belief"], rtol=1e-3, atol=1e-7)
    actions = np.random.default_rng(1).integers(0, 4, N)
    obs, *_ = vec.step(actions)  # one step: no sub-env can have ended before it
    single = [e.step(int(a))[0] for e, a in zip(singles, actions, strict=True)]
    for i in range(N):
        np.testing.assert_array_equal(obs["tactile"][i], single[i]["tactile"])
        np.testing.assert_allclose(obs["belief"][i], single[i]["belief"], rtol=1e-3, atol=1e-7)


@pytest.mark.parametrize("env_id", ["TactileLocalization-v0", "DrawerOpening-v0"])
def test_an_inactive_row_is_masked_not_stepped(env_id):
    """A finished row (DISABLED autoreset) keeps its belief in the filter itself, the very same values,
    while the other rows step and restart; what the agent sees is that belief, nothing substituted."""
    vec = envs.make_vec(env_id, 3, autoreset_mode="disabled", nthread=0)
    assert vec._core.filter_masks  # the shipped HistogramFilter masks rows
    vec.reset(seed=11)
    rng = np.random.default_rng(0)
    frozen, after = None, 0
    for _ in range(30):
        a = rng.integers(0, 4, 3)
        a[0] = 4 if env_id == "DrawerOpening-v0" else envs.WEST  # GRASP, or walk off the image
        obs, _, term, trunc, _ = vec.step(a)
        if frozen is not None:
            after += 1
        elif term[0] or trunc[0]:
            frozen = (vec.filter.log_belief[0].clone(), obs["belief"][0].copy(), obs["tactile"][0].copy())
        finished = term | trunc
        if frozen is not None and finished[1:].any():  # restart the others, never row 0
            obs, _ = vec.reset(options={"reset_mask": np.array([False, *finished[1:]])})
        if frozen is not None:
            assert torch.equal(vec.filter.log_belief[0], frozen[0])
            np.testing.assert_array_equal(obs["belief"][0], frozen[1])
            np.testing.assert_array_equal(obs["tactile"][0], frozen[2])
            np.testing.assert_array_equal(obs["belief"], vec.filter.belief.numpy())  # nothing hidden
    assert frozen is not None and after >= 10
    vec.close()
