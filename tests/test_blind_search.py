"""``analysis.blind_search``: the beam search against enumerating every action sequence, and its scorer
against a start-by-start simulation written out plainly."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from analysis.blind_search import (
    best_blind_sequence,
    first_touch,
    free_starts,
    goal_region,
    main,
    start_weights,
)
from tactile_bayes.actions import MOVE_DELTAS, MOVES_PER_ACTION


def plain_first_touch(touches, free, actions, goal=None) -> np.ndarray:
    """One start pixel at a time, one action at a time: the rules as the module states them."""
    n = touches.shape[1]
    out = np.zeros((n, n), np.int64)
    for r in range(n):
        for c in range(n):
            if not free[r, c]:
                continue
            pr, pc = r, c
            for k, a in enumerate(actions, start=1):
                if touches[a, pr, pc]:
                    out[r, c] = k
                    break
                pr += MOVES_PER_ACTION * MOVE_DELTAS[a][0]
                pc += MOVES_PER_ACTION * MOVE_DELTAS[a][1]
                if not (0 <= pr < n and 0 <= pc < n):
                    break
                if goal is not None and goal[pr, pc]:
                    out[r, c] = k
                    break
    return out


def random_case(seed: int, n: int = 14, density: float = 0.12):
    rng = np.random.default_rng(seed)
    touches = rng.random((4, n, n)) < density
    free = rng.random((n, n)) < 0.9
    return touches, free


@pytest.mark.parametrize("seed", range(4))
def test_first_touch_matches_the_plain_simulation(seed):
    touches, free = random_case(seed)
    goal = goal_region((seed + 3, 9 - seed), touches.shape[1], 2)
    rng = np.random.default_rng(100 + seed)
    for _ in range(20):
        actions = rng.integers(0, 4, 12)
        np.testing.assert_array_equal(first_touch(touches, free, actions), plain_first_touch(touches, free, actions))
        np.testing.assert_array_equal(
            first_touch(touches, free, actions, goal), plain_first_touch(touches, free, actions, goal)
        )


@pytest.mark.parametrize("seed", range(3))
def test_exact_search_equals_enumerating_every_sequence(seed):
    touches, free = random_case(seed)
    horizon = 5
    total = free.sum()
    best = max(
        (plain_first_touch(touches, free, seq) > 0).sum() / total
        for seq in itertools.product(range(4), repeat=horizon)
    )
    found = best_blind_sequence(touches, free, horizon, width=None)
    assert found.share == pytest.approx(best, abs=1e-12)
    # the sequence it returns does what it says, and its curve ends at its share
    assert (plain_first_touch(touches, free, found.actions) > 0).sum() / total == pytest.approx(found.share)
    assert len(found.actions) == horizon and found.by_step[-1] == pytest.approx(found.share)
    assert np.all(np.diff(found.by_step) >= 0)
    # a narrow beam finds a sequence, never more than the best one
    assert best_blind_sequence(touches, free, horizon, width=3).share <= found.share + 1e-12


def test_exact_search_with_a_goal_and_start_weights_equals_enumeration():
    touches, free = random_case(7, density=0.05)
    n = touches.shape[1]
    goal = goal_region((4, 8), n, 3)
    weights = np.random.default_rng(8).random((n, n))
    horizon = 5
    total = (weights * free).sum()
    best = max(
        (weights * (plain_first_touch(touches, free, seq, goal) > 0)).sum() / total
        for seq in itertools.product(range(4), repeat=horizon)
    )
    found = best_blind_sequence(touches, free, horizon, width=None, goal=goal, weights=weights)
    assert found.share == pytest.approx(best, abs=1e-12)
    assert found.share > best_blind_sequence(touches, free, horizon, width=None, weights=weights).share


def test_start_weights_are_the_start_distribution_given_the_goal():
    from envs.tasks.navigation import reachable_goals

    n = 17
    free = np.random.default_rng(0).random((n, n)) < 0.8
    for goal in ((0, 0), (8, 11), (16, 3)):
        expected = np.zeros((n, n))
        for r, c in zip(*np.nonzero(free), strict=True):
            reach = reachable_goals((r, c), n)
            expected[r, c] = (goal[0] * n + goal[1] in reach) / len(reach)
        np.testing.assert_allclose(start_weights(free, goal), expected, rtol=0, atol=0)


def test_a_wall_across_the_image_is_found_from_every_start_that_can_reach_it():
    # EAST from any pixel left of column 12 touches; other moves never do. Playing EAST over and over,
    # every start in columns 0..11 reaches a column in 7..11 (five in a row catch every residue mod 5),
    # and the starts in columns 12.. leave. Going WEST first loses the starts that leave on the left.
    n = 20
    touches = np.zeros((4, n, n), bool)
    east = MOVE_DELTAS.index((0, 1))
    touches[east, :, 7:12] = True
    free = np.ones((n, n), bool)
    found = best_blind_sequence(touches, free, horizon=8, width=None)
    assert found.share == pytest.approx(12 / n)
    assert found.actions[0] == east


def test_free_starts_reads_both_fingertips():
    height = np.zeros((6, 6))
    height[2, 3] = 1.0
    tips = np.zeros((6, 6, 2, 2))
    rr, cc = np.meshgrid(np.arange(6), np.arange(6), indexing="ij")
    tips[..., 0, 0], tips[..., 0, 1] = rr, cc  # the first tip on the hand's pixel
    tips[..., 1, 0], tips[..., 1, 1] = rr, np.minimum(cc + 1, 5)  # the second one pixel east
    free = free_starts(height, tips, 0.5)
    assert not free[2, 3] and not free[2, 2] and free.sum() == 34


def test_bad_shapes_are_named():
    touches, free = random_case(0)
    with pytest.raises(ValueError, match="touches: expected shape"):
        best_blind_sequence(touches[:3], free)
    with pytest.raises(ValueError, match="free: expected shape"):
        first_touch(touches, free[:5], [0])
    with pytest.raises(ValueError, match="no start pixel"):
        best_blind_sequence(touches, np.zeros_like(free))


@pytest.mark.parametrize("task", ["localization", "navigation"])
def test_cli_on_two_real_scenes(tmp_path, task):
    out = main(["--task", task, "--scenes", "2", "--horizon", "8", "--width", "20", "--random-sequences", "5",
                "--json", str(tmp_path / "b.json"), "--no-progress"])  # fmt: skip
    assert 0.0 < out["random_share"]["mean"] <= out["best_share"]["mean"] <= 1.0
    assert (tmp_path / "b.json").exists()


def test_cli_rejects_bad_arguments(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--scenes", "0"])
    assert e.value.code != 0
    assert "--scenes: expected an integer >= 1" in capsys.readouterr().err


def test_a_start_margin_keeps_the_starts_in_the_envs_square():
    import envs
    from analysis.blind_search import episode_arrays

    env = envs.make_vec("TactileLocalization-v0", 1, filter="uniform", start_margin=16)
    touches, free, _, _ = episode_arrays(env, 3, start_margin=16)
    _, info = env.reset(seed=3)
    env.close()
    rows, cols = np.nonzero(free)
    assert rows.min() >= 16 and rows.max() <= 47 and cols.min() >= 16 and cols.max() <= 47
    assert free[tuple(info["pixel"][0])]  # the env's own start is one of them
