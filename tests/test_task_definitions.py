"""The paper's task definitions, pinned with the registered default settings (no ``max_steps`` passed).

Localisation rewards depend on the filter's MAP cell, so they are tested with :class:`ScriptedFilter`:
a real ``tactile_bayes.Filter`` (passed through the env's ``filter=`` option) whose belief is a point
mass at a chosen offset from the true pixel. It dead-reckons the truth from the commanded moves, which
is exact with the default transition noise of 0; the test tells it the start pixel from ``info``.

Paper: localisation r = 1 iff ``|s - argmax bel|_1 <= 1``; navigation r = 1 iff ``|s - g|_1 <= 3``;
drawer r = 1 iff the drawer opened; an episode ends on success, on leaving the image, or at the horizon
(32 actions for localisation and navigation, 16 for the drawer).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from envs.tasks import drawer
from tactile_bayes import Filter
from tactile_bayes.actions import EAST, MOVE_DELTAS, NORTH, SOUTH, WEST

_DELTAS = torch.tensor(MOVE_DELTAS, dtype=torch.long)
LOCALIZATION_HORIZON = 32
DRAWER_HORIZON = 16


class ScriptedFilter(Filter):
    """A point-mass belief at ``truth + offset`` (``truth - offset`` where that would leave the image).

    ``place(pixel)`` tells it the true start pixel; ``predict`` then moves the truth with the commanded
    direction. Before ``place`` the belief is uniform.
    """

    def __init__(self, offset):
        self.offset = torch.as_tensor(offset, dtype=torch.long)
        self.observation_model = None
        self.truth: torch.Tensor | None = None

    def reset(self, image, prior=None):
        self.image = torch.as_tensor(image)
        self.truth = None
        return self

    def place(self, pixel) -> None:
        self.truth = (
            torch.as_tensor(np.asarray(pixel), dtype=torch.long).reshape(1, 2).repeat(self.image.shape[0], 1)
        )

    def predict(self, action):
        if self.truth is not None:
            self.truth = self.truth + _DELTAS[torch.as_tensor(action, dtype=torch.long)]
        return self

    def update(self, observation, action):
        return self

    @property
    def log_belief(self) -> torch.Tensor:
        b, h, w = self.image.shape
        if self.truth is None:
            return torch.full((b, h, w), -float(np.log(h * w)))
        size = torch.tensor([h, w])
        est = self.truth + self.offset
        outside = (est < 0) | (est >= size)
        est = torch.where(outside, self.truth - self.offset, est).clamp(min=0)
        est = torch.minimum(est, size - 1)
        lb = torch.full((b, h, w), -torch.inf)
        lb[torch.arange(b), est[:, 0], est[:, 1]] = 0.0
        return lb


def _toward_centre(pixel, n: int = 64) -> int:
    """An action whose 5 moves keep the pixel on the image (towards the centre along the farther axis)."""
    r, c = (int(v) for v in pixel)
    if abs(r - n / 2) >= abs(c - n / 2):
        return SOUTH if r < n / 2 else NORTH
    return EAST if c < n / 2 else WEST


def _scripted_localisation(offset, seed):
    filt = ScriptedFilter(offset)
    env = gym.make("TactileLocalization-v0", filter=filt)
    _, info = env.reset(seed=seed)
    filt.place(info["pixel"])
    return env, filt, info


@pytest.mark.parametrize("offset", [(1, 0), (0, -1), (-1, 0), (0, 1)])
def test_localisation_reward_1_and_terminates_at_l1_1(offset):
    env, filt, info = _scripted_localisation(offset, seed=0)
    _, reward, term, trunc, info = env.step(_toward_centre(info["pixel"]))
    assert int(np.abs(info["estimate"] - info["pixel"]).sum()) == 1  # the scripted MAP reached the env
    assert reward == 1.0 and term and not trunc and info["is_success"]


@pytest.mark.parametrize("offset", [(2, 0), (1, 1), (0, -2), (-1, 1)])
def test_localisation_reward_0_and_continues_at_l1_2(offset):
    env, filt, info = _scripted_localisation(offset, seed=1)
    _, reward, term, trunc, info = env.step(_toward_centre(info["pixel"]))
    assert int(np.abs(info["estimate"] - info["pixel"]).sum()) == 2
    assert reward == 0.0 and not term and not trunc and not info["is_success"]


def _bounce(env, first_pixel, steps):
    """Alternate between an on-image action and its opposite; yields each step's outputs."""
    a = _toward_centre(first_pixel)
    back = {NORTH: SOUTH, SOUTH: NORTH, EAST: WEST, WEST: EAST}[a]
    for k in range(steps):
        yield env.step(a if k % 2 == 0 else back)


def test_localisation_truncates_at_exactly_32_steps_by_default():
    env, filt, info = _scripted_localisation((6, 6), seed=2)
    outs = list(_bounce(env, info["pixel"], LOCALIZATION_HORIZON))
    assert not any(o[2] for o in outs) and not any(o[1] for o in outs)
    assert [o[3] for o in outs] == [False] * (LOCALIZATION_HORIZON - 1) + [True]
    with pytest.raises(RuntimeError, match="reset"):
        env.step(NORTH)


def test_localisation_terminates_with_reward_0_when_the_gripper_leaves_the_image():
    env, filt, info = _scripted_localisation((6, 6), seed=3)
    col = int(info["pixel"][1])
    needed = col // 5 + 1  # WEST actions until the column goes negative
    for k in range(needed):
        _, reward, term, trunc, info = env.step(WEST)
        assert reward == 0.0 and not trunc
        assert term == (k == needed - 1), (k, info["pixel"])
    assert info["pixel"][1] < 0 and not info["is_success"]


@pytest.mark.parametrize(
    "action, residue, last_inside",
    [(EAST, 3, 63), (EAST, 4, None), (WEST, 0, 0), (WEST, 4, None)],
)
def test_the_image_edge_is_columns_0_and_63(action, residue, last_inside):
    """Walk towards an edge from a start column with the given residue mod 5: an action ending on column
    0 or 63 continues; the first one ending past it (-5..-1 or 64..68) terminates."""
    for seed in range(200):
        filt = ScriptedFilter((6, 6))
        env = gym.make("TactileLocalization-v0", filter=filt)
        _, info = env.reset(seed=seed)
        if int(info["pixel"][1]) % 5 == residue:
            break
    filt.place(info["pixel"])
    col = int(info["pixel"][1])
    step = 5 if action == EAST else -5
    ends = []
    while True:
        col += step
        ends.append(col)
        if not 0 <= col <= 63:
            break
    for k, end in enumerate(ends):
        _, reward, term, trunc, info = env.step(action)
        assert int(info["pixel"][1]) == end and reward == 0.0 and not trunc
        assert term == (k == len(ends) - 1), (end, term)
    if last_inside is not None:
        assert ends[-2] == last_inside


# -- navigation --------------------------------------------------------------------------------------


def _plan_to_distance(start, goal, distance: int, n: int = 64):
    """Actions (rows first, then columns) to a cell of the start's 5-pixel lattice at exactly
    ``distance`` from the goal, every action ending on the image and, before the last, farther than 3
    from the goal; None if there is none."""
    best = None
    for a in range(-12, 13):
        for b in range(-12, 13):
            end = start + 5 * np.array([a, b])
            if not ((end >= 0) & (end < n)).all() or np.abs(end - goal).sum() != distance:
                continue
            acts = [SOUTH if a > 0 else NORTH] * abs(a) + [EAST if b > 0 else WEST] * abs(b)
            if not acts:
                continue
            p, ok = start.copy(), True
            for act in acts[:-1]:
                p = p + 5 * np.array(MOVE_DELTAS[act])
                ok &= bool(((p >= 0) & (p < n)).all() and np.abs(p - goal).sum() > 3)
            if ok and (best is None or len(acts) < len(best)):
                best = acts
    return best


@pytest.mark.parametrize("distance, rewarded", [(3, True), (4, False)])
def test_navigation_reward_at_distance_3_and_not_4(distance, rewarded):
    env = gym.make("TactileNavigation-v0", filter="uniform")  # the reward does not depend on the belief
    for seed in range(300):
        _, info = env.reset(seed=seed)
        plan = _plan_to_distance(info["pixel"], info["goal"], distance)
        if plan is not None and len(plan) <= 8:
            break
    else:
        pytest.fail(f"no goal in 300 seeds lets the 5-pixel lattice end at |s - g|_1 = {distance}")
    for k, a in enumerate(plan):
        _, reward, term, trunc, info = env.step(a)
        if k < len(plan) - 1:
            assert reward == 0.0 and not term and not trunc
    assert int(np.abs(info["pixel"] - info["goal"]).sum()) == distance
    assert reward == float(rewarded) and term == rewarded and info["is_success"] == rewarded
    assert not trunc


def test_navigation_truncates_at_exactly_32_steps_by_default():
    env = gym.make("TactileNavigation-v0", filter="uniform")
    for seed in range(50):  # a goal that the bounce never comes within 3 of
        _, info = env.reset(seed=seed)
        a = _toward_centre(info["pixel"])
        p1 = info["pixel"] + 5 * np.array(MOVE_DELTAS[a])
        if min(np.abs(info["pixel"] - info["goal"]).sum(), np.abs(p1 - info["goal"]).sum()) > 3:
            break
    outs = list(_bounce(env, info["pixel"], LOCALIZATION_HORIZON))
    assert not any(o[2] for o in outs)
    assert [o[3] for o in outs] == [False] * (LOCALIZATION_HORIZON - 1) + [True]


# -- drawer ------------------------------------------------------------------------------------------


def test_drawer_truncates_at_exactly_16_steps_by_default():
    env = gym.make("DrawerOpening-v0", filter="uniform")
    env.reset(seed=0)
    outs = [env.step(EAST if k % 2 == 0 else WEST) for k in range(DRAWER_HORIZON)]
    assert not any(o[2] for o in outs) and not any(o[1] for o in outs)
    assert [o[3] for o in outs] == [False] * (DRAWER_HORIZON - 1) + [True]


def _pull_phases(pull: float):
    return tuple(
        p if p[0] not in ("pull", "hold") else (p[0], -pull, p[2], p[3]) for p in drawer.GRASP_PHASES
    )


@pytest.mark.parametrize(
    "pull, opening_range, rewarded",
    [(0.0, (0.01, 0.045), False), (0.04, (0.055, 0.09), True)],
)
def test_drawer_reward_only_when_the_slide_travels_the_threshold(monkeypatch, pull, opening_range, rewarded):
    """A held handle follows the hand: pulling back only to the hand's plane (the grasp reaches ~2.7 cm
    in) leaves the drawer short of 5 cm, 4 cm further opens it past 5 cm. Same grasps, same handles."""
    monkeypatch.setattr(drawer, "GRASP_PHASES", _pull_phases(pull))  # read when the env is built
    env = gym.make("DrawerOpening-v0", filter="uniform")
    for seed in (3, 4):
        env.reset(seed=seed)
        for a in env.unwrapped.oracle_actions():
            _, reward, term, trunc, info = env.step(a)
        assert info["grasped"] and term and not trunc
        lo, hi = opening_range
        assert lo < info["drawer_opening"] < hi, (seed, info["drawer_opening"])
        assert reward == float(rewarded) and info["is_success"] == rewarded, (seed, info["drawer_opening"])
