"""The scripted localisation reference's geometry (``envs.tasks.localization``): which moves touch an
object, checked against the closed form for a box, and the plans it makes from them."""

import numpy as np
import pytest

import envs
from envs.tasks.localization import REVERSE, touch_plan, touching_moves
from tactile_bayes.actions import EAST, MOVE_DELTAS, NORTH, SOUTH, WEST

N = 64
STEP = 5 * np.asarray(MOVE_DELTAS)
BOX = (slice(20, 30), slice(30, 40))  # rows 20..29, cols 30..39


def _box_height():
    h = np.zeros((N, N))
    h[BOX] = 0.5
    return h


def _tips_at_hand(offsets=((0, 0), (0, 0))):
    rr, cc = np.meshgrid(np.arange(N), np.arange(N), indexing="ij")
    hand = np.stack([rr, cc], -1).astype(float)
    return np.stack([hand + np.asarray(o, float) for o in offsets], axis=2)  # (N, N, 2, 2)


def _closed_form(a, r, c, off=(0, 0)):
    """A tip at ``(r, c) + off`` moving 5 pixels along ``a`` meets the box iff its segment crosses it."""
    end = np.array([r, c]) + STEP[a]
    if not (0 <= end[0] < N and 0 <= end[1] < N):
        return False
    (r0, c0), (r1, c1) = np.array([r, c]) + off, end + off
    rows = range(min(r0, r1), max(r0, r1) + 1)
    cols = range(min(c0, c1), max(c0, c1) + 1)
    return any(20 <= i <= 29 for i in rows) and any(30 <= j <= 39 for j in cols)


@pytest.mark.parametrize("offsets", [((0, 0), (0, 0)), ((-2, 2), (2, -2))])
def test_touching_moves_are_the_moves_whose_fingertip_paths_cross_the_box(offsets):
    touches = touching_moves(_box_height(), _tips_at_hand(offsets), threshold=0.1)
    for a in range(4):
        want = np.array(
            [[any(_closed_form(a, r, c, o) for o in offsets) for c in range(N)] for r in range(N)]
        )
        assert np.array_equal(touches[a], want), f"action {a}"


def _walk(start, plan):
    p, path = np.array(start), [tuple(start)]
    for a in plan:
        p = p + STEP[a]
        path.append(tuple(p))
    return path


@pytest.mark.parametrize("start", [(2, 1), (33, 3), (61, 62), (24, 50)])
def test_a_plan_crosses_the_box_both_ways_and_never_leaves_the_image(start):
    touches = touching_moves(_box_height(), _tips_at_hand(), threshold=0.1)
    plan = touch_plan(touches, start, 32)
    path = _walk(start, plan)
    assert len(plan) == 32
    assert all(0 <= r < N and 0 <= c < N for r, c in path)
    touched = {a for p, a in zip(path[:-1], plan, strict=True) if touches[a][p]}
    assert touched & {EAST, WEST} and touched & {NORTH, SOUTH}


def test_a_plan_without_anything_to_touch_steps_back_and_forth_on_the_image():
    touches = touching_moves(np.zeros((N, N)), _tips_at_hand(), threshold=0.1)
    plan = touch_plan(touches, (0, 0), 31)
    assert len(plan) == 31 and not touches.any()
    assert plan[1] == REVERSE[plan[0]]
    assert all(0 <= r < N and 0 <= c < N for r, c in _walk((0, 0), plan))


def test_the_env_plan_is_an_episode_long_and_stays_on_the_image():
    env = envs.make_vec("TactileLocalization-v0", 2, max_steps=20)
    _, info = env.reset(seed=4)
    for i in range(2):
        plan = env.oracle_actions(i)
        assert len(plan) == 20
        assert all(0 <= r < N and 0 <= c < N for r, c in _walk(info["pixel"][i], plan))
    env.close()
