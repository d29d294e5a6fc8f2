"""``start_margin``: tabletop starts away from the image edges, and a belief that starts where they can be."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import envs

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("env_id", ["TactileLocalization-v0", "TactileNavigation-v0"])
def test_starts_keep_the_margin_and_the_belief_starts_uniform_over_that_square(env_id):
    m, n = 12, 64
    env = envs.make_vec(env_id, 4, start_margin=m, filter="uniform")
    inside = np.zeros((n, n), bool)
    inside[m : n - m, m : n - m] = True
    pixels = []
    for seed in range(0, 1200, 100):
        obs, info = env.reset(seed=seed)
        pixels.append(info["pixel"])
        b = obs["belief"]
        assert np.all(b[:, ~inside] == 0.0)
        np.testing.assert_allclose(b[:, inside], 1.0 / inside.sum(), rtol=1e-6)
    env.close()
    p = np.concatenate(pixels)
    assert p.min() >= m and p.max() <= n - 1 - m
    assert p.min() < m + 6 and p.max() > n - 1 - m - 6  # the whole square is drawn from, not its middle


@pytest.mark.parametrize("env_id", ["TactileLocalization-v0", "TactileNavigation-v0"])
def test_the_default_starts_on_the_table_16_px_inside_with_the_prior_over_that_square(env_id):
    from envs.tasks.tabletop import DEFAULT_START_MARGIN

    assert DEFAULT_START_MARGIN == 16
    m, n = 16, 64
    inside = np.zeros((n, n), bool)
    inside[m : n - m, m : n - m] = True
    env = envs.make_vec(env_id, 8, filter="uniform")
    pixels = []
    for seed in range(40):
        obs, info = env.reset(seed=seed)
        pixels.append(info["pixel"])
        b = obs["belief"]
        assert np.all(b[:, ~inside] == 0.0), "the default prior has mass outside the start square"
        np.testing.assert_allclose(b[:, inside], 1.0 / inside.sum(), rtol=1e-6)
    env.close()
    p = np.concatenate(pixels)  # 320 starts
    assert p.min() >= m and p.max() <= n - 1 - m
    assert p.min() < m + 4 and p.max() > n - 1 - m - 4  # the whole square is drawn from, not its middle
    # every row and column band of 8 holds starts (not exactly a quarter: objects on the table take
    # pixels, and a start is drawn again where a finger would be inside one)
    for axis in (0, 1):
        counts = np.bincount((p[:, axis] - m) // 8, minlength=4)
        assert counts.min() > 0.05 * len(p), counts


def test_margin_zero_is_the_whole_image_variant():
    env = envs.make_vec("TactileLocalization-v0", 8, filter="uniform", start_margin=0)
    pixels = []
    for seed in range(30):
        obs, info = env.reset(seed=seed)
        pixels.append(info["pixel"])
        np.testing.assert_allclose(obs["belief"], 1.0 / 64**2, rtol=1e-6)  # prior over the whole image
    env.close()
    p = np.concatenate(pixels)
    assert p.min() < 8 and p.max() > 55  # starts reach the image's edge bands


def test_navigation_goals_lie_in_the_square_and_are_reachable_from_the_start():
    from envs.tasks.navigation import EPSILON, reachable_goals

    m, n = 16, 64
    env = envs.make_vec("TactileNavigation-v0", 8, filter="uniform")
    for seed in range(40):
        _, info = env.reset(seed=seed)
        for start, goal in zip(info["pixel"], info["goal"], strict=True):
            assert np.all((goal >= m) & (goal <= n - 1 - m)), (start, goal)
            # reachable without transition noise: within L1 <= EPSILON of the lattice start + 5k
            offsets = (goal - start) % 5
            d = np.minimum(offsets, 5 - offsets)
            assert d.sum() <= EPSILON, (start, goal)
            assert int(goal[0]) * n + int(goal[1]) in set(reachable_goals(start, n, m).tolist())
    env.close()


def test_reachable_goals_with_a_margin_is_the_whole_image_rule_cut_to_the_square():
    from envs.tasks.navigation import reachable_goals

    n, m = 64, 16
    rr, cc = np.divmod(np.arange(n * n), n)
    inside = (rr >= m) & (rr < n - m) & (cc >= m) & (cc < n - m)
    for start in [(20, 31), (16, 16), (47, 47), (33, 18)]:
        whole = reachable_goals(start, n)
        cut = reachable_goals(start, n, m)
        np.testing.assert_array_equal(cut, whole[inside[whole]])


@pytest.mark.parametrize(("value", "error", "match"), [
    (32, ValueError, r"start_margin: expected an integer in \[0, 31\], got 32"),
    (-1, ValueError, "start_margin"),
    (2.0, TypeError, "start_margin: expected an integer"),
])  # fmt: skip
def test_bad_margins_are_named(value, error, match):
    with pytest.raises(error, match=match):
        envs.make_vec("TactileLocalization-v0", 1, start_margin=value, filter="uniform")


def test_the_agents_refuse_a_margin_on_the_drawer():
    import agents.ppo_belief as pb
    from agents import common
    from tactile_bayes.cli import ArgumentError

    with pytest.raises(ArgumentError, match="--start-margin"):
        common.check_args(pb.Args(task="drawer", start_margin=4))
    with pytest.raises(ArgumentError, match="--start-margin"):
        common.check_args(pb.Args(start_margin=40))
    with pytest.raises(ArgumentError, match="--known-start"):
        common.check_args(pb.Args(task="drawer", known_start=True))
    common.check_args(pb.Args(start_margin=16))


@pytest.mark.parametrize("env_id", ["TactileLocalization-v0", "TactileNavigation-v0"])
def test_known_start_with_exact_motion_keeps_the_belief_on_the_true_pixel(env_id):
    # the fully observed control: a one-hot prior on the true start, moved by exact shifts and weighted by
    # an uninformative likelihood, is the true position's one-hot at every step of every episode
    env = envs.make_vec(env_id, 4, filter="uniform", known_start=True)
    obs, info = env.reset(seed=3)
    rng = np.random.default_rng(0)
    checked = 0
    pending = np.zeros(4, bool)
    for _ in range(40):
        b = obs["belief"]
        r, c = info["pixel"][:, 0], info["pixel"][:, 1]
        live = ~pending
        np.testing.assert_allclose(b[live, r[live], c[live]], 1.0, atol=1e-6)
        np.testing.assert_allclose(b[live].sum(axis=(1, 2)), 1.0, atol=1e-6)
        checked += live.sum()
        obs, _, term, trunc, info = env.step(rng.integers(0, 4, 4))
        pending = term | trunc  # the final observation's pixel may be off the image
    env.close()
    assert checked > 60  # localisation ends at its first step: the estimate is already right


def test_known_start_must_be_a_bool():
    with pytest.raises(TypeError, match="known_start: expected a bool"):
        envs.make_vec("TactileLocalization-v0", 1, filter="uniform", known_start="yes")


def test_evaluation_plays_each_agent_on_its_own_start_square(capsys):
    # weightless agents: the env's default square; a shipped policy whose config predates the option: the
    # whole image it learned on; an explicit --start-margin: that
    import analysis.evaluate as ev

    def margin(argv):
        tail = " --task localization --episodes 2 --seed 5 --num-envs 2 --no-progress"
        return ev.main((argv + tail).split())["start_margin"]

    assert margin("--agent random-belief") == 16
    assert margin("--agent ppo-belief") == 16  # agents/pretrained/ppo-belief-localization: trained at the default
    # the whole image's former shipped policy, whose config predates the option
    old = "results/sweep/train/ppo-belief/localization/s1/policy"
    assert "start_margin" not in json.loads((ROOT / old / "config.json").read_text())["args"]
    assert margin(f"--agent ppo-belief --checkpoint {ROOT / old}") == 0
    assert margin("--agent random-belief --start-margin 4") == 4
    capsys.readouterr()


def test_the_agents_known_start_flag_reaches_the_env():
    import agents.ppo_belief as pb
    from agents import common

    args = pb.Args(task="navigation", known_start=True, env_filter="uniform")
    env = common.make_env(args, 2)
    obs, info = env.reset(seed=1)
    env.close()
    for b, (r, c) in zip(obs["belief"], info["pixel"], strict=True):
        assert b[r, c] == pytest.approx(1.0) and b.sum() == pytest.approx(1.0)
