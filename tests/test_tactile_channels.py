"""The two tactile channels: a contact that only one finger meets deflects that finger alone, the way the
hinge geometry says.

The fingers hang from pivots on the hand's NE-SW diagonal (finger 0 north-east, finger 1 south-west of
the hand's pixel) and both swing about the same horizontal axis (1, -1, 0)/sqrt(2), so a positive joint
velocity swings a fingertip towards north-east. A thin upright post in one fingertip's path, with the
other fingertip passing 2.8 cm to the side of it, holds that tip back while the hand moves on: moving
EAST into it the touching finger swings towards west (negative), moving WEST into it towards east
(positive). The contact starts when the tip's centre is ``TIP_RADIUS + post radius`` from the post's.
"""

from __future__ import annotations

import numpy as np
import pytest

import envs
from envs import Primitive, Scene, sim
from tactile_bayes.actions import EAST, WEST

POST_RADIUS = 0.01
GAP = 0.04  # m between the touching fingertip's centre and the post's centre at the start
SEED = 0
TOUCH = 0.3  # rad/s: a reading this large is a deflection (free fingers read < 0.02)


def _start_pixel() -> np.ndarray:
    # with a fixed scene whose object is far away the first start draw is accepted, so the start pixel
    # depends on the seed only, and a post placed later (clear of the fingers) does not change it
    far = Scene([Primitive("sphere", (0.01,), (0.3, 0.3))])
    env = envs.TactileLocalizationEnv(scene=far, filter="uniform")
    _, info = env.reset(seed=SEED)
    return info["pixel"]


@pytest.fixture(scope="module")
def start():
    return _start_pixel()


def _readings_with_post(start, finger: int, action: int):
    probe = envs.TactileLocalizationEnv(
        scene=Scene([Primitive("sphere", (0.01,), (0.3, 0.3))]), filter="uniform"
    )
    hand = probe.unwrapped.pixel_to_world(np.asarray(start)[None])[0]
    tip = hand[:2] + sim.PIVOT_OFFSETS[finger][:2]  # the fingers hang straight down at rest
    direction = 1.0 if action == EAST else -1.0
    post = Primitive("cylinder", (POST_RADIUS, 0.03), (tip[0] + direction * GAP, tip[1]))
    env = envs.TactileLocalizationEnv(scene=Scene([post]), filter="uniform")
    _, info = env.reset(seed=SEED)
    np.testing.assert_array_equal(info["pixel"], start)
    obs, *_ = env.step(action)
    return obs["tactile"].reshape(-1, 2), env  # (5 * tau, 2) in time order


def test_finger_geometry_puts_finger_0_north_east_and_finger_1_south_west():
    env = envs.TactileLocalizationEnv(filter="uniform")
    off = env.unwrapped.finger_geometry["tip_offsets_px"]  # (d_row, d_col) per finger
    assert off[0, 0] < -1 and off[0, 1] > 1  # north (row - 1) and east (col + 1)
    assert off[1, 0] > 1 and off[1, 1] < -1
    np.testing.assert_allclose(off[0], -off[1])


@pytest.mark.parametrize(
    "finger, action, sign",
    [(0, EAST, -1.0), (1, WEST, +1.0)],
    ids=["finger0-moving-east", "finger1-moving-west"],
)
def test_a_contact_on_one_finger_deflects_only_that_finger_and_the_right_way(start, finger, action, sign):
    r, env = _readings_with_post(start, finger, action)
    other = 1 - finger
    touching, free = r[:, finger], r[:, other]
    assert np.abs(touching).max() > 1.0, touching
    assert np.abs(free).max() < 0.05, free  # the other finger swings by nothing
    assert not np.allclose(r[:, 0], r[:, 1], atol=0.5)  # the channels are not copies of each other

    first = int(np.flatnonzero(np.abs(touching) > TOUCH)[0])
    assert np.sign(touching[first]) == sign, touching[: first + 3]
    # while the tip is held against the post the finger keeps swinging the same way
    assert (np.sign(touching[first : first + 8]) == sign).all(), touching[first : first + 8]

    # geometry: the contact starts when the hand has travelled GAP - (tip + post radii)
    tau = env.unwrapped.filter_env_info()["tau"]
    pitch = env.unwrapped.filter_env_info()["pixel_pitch_m"]  # one pixel move, at the hand's height
    expected = (GAP - sim.TIP_RADIUS - POST_RADIUS) / pitch * tau  # in samples
    assert abs(first - expected) <= 3, (first, expected)


def test_no_contact_reads_zero_on_both_fingers(start):
    far = Scene([Primitive("sphere", (0.01,), (0.3, 0.3))])
    env = envs.TactileLocalizationEnv(scene=far, filter="uniform")
    env.reset(seed=SEED)
    obs, *_ = env.step(EAST)
    assert np.abs(obs["tactile"]).max() < 0.05
