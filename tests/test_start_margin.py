"""``start_margin``: tabletop starts away from the image edges, and a belief that starts where they can be."""

from __future__ import annotations

import numpy as np
import pytest

import envs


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


def test_margin_zero_is_the_default_task_bit_for_bit():
    a = envs.make_vec("TactileLocalization-v0", 2, filter="uniform")
    b = envs.make_vec("TactileLocalization-v0", 2, filter="uniform", start_margin=0)
    oa, ia = a.reset(seed=5)
    ob, ib = b.reset(seed=5)
    np.testing.assert_array_equal(ia["pixel"], ib["pixel"])
    np.testing.assert_array_equal(oa["belief"], ob["belief"])
    a.close()
    b.close()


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
    common.check_args(pb.Args(start_margin=16))
