"""Same seeds and actions give the same episodes as before the ``envs`` redesign.

``tests/data/recorded_episodes.npz`` was recorded by ``tests/data/record_episodes.py`` from the code
before the redesign (issue 8); here the same script replays its seeds and actions on the current code
and every array (observations, rewards, terminated, truncated, info fields, depth digests) must be
equal, dtype and all. The beliefs are torch's float32 arithmetic, whose rounding depends on the CPU's
instruction set (torch picks its kernels for the CPU at run time): the fixture was recorded on another
machine, and on an AVX-512 one (2026-12-17) the same code gave beliefs that differ by up to 2.1e-7. So the beliefs
stored in full (every ``FULL_EVERY``-th step) must agree to 1e-6, and their per-step digests are not
compared; the estimates (the belief's argmax, in ``info``) still are, at every step. Same seed, same
bits on one machine, shipped filter included: ``test_envs_api.py::test_same_seed_same_episode_bit_for_bit``.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import mujoco
import numpy as np
import pytest

DATA = Path(__file__).parent / "data"
FIXTURE = DATA / "recorded_episodes.npz"
BELIEF_DIGEST, BELIEF_FULL = "/belief#sha", "/belief#full"
# info fields added after the recording: new data, not a change to the recorded episodes (each has its
# own tests: peak_finger_speed in test_envs_physics.py)
ADDED_AFTER_RECORDING = ("peak_finger_speed",)
# The recording's physics is MuJoCo 4.0.1's, which 4.1.0 reproduces bit for bit (pyproject.toml keeps
# mujoco below 4.2): 4.2.0 moves the drawer's contacts off these bits (seen 2026-12-22), not the tabletop's
_MUJOCO_NOTE = f" (MuJoCo {mujoco.__version__} installed; recorded with 4.0.1, reproduced by 4.1.0)"


def _recorded_field(key: str) -> bool:
    """Whether ``key`` (a leaf name, ``.../info/x``, the vector env's mask ``.../info/_x``, ``...@t``) is a
    field the recording has."""
    leaf = key.removesuffix("@t").rsplit("/", 1)[-1].lstrip("_")
    return leaf not in ADDED_AFTER_RECORDING


def _recorder():
    spec = importlib.util.spec_from_file_location("record_episodes", DATA / "record_episodes.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


REC = _recorder()
RUNS = [("single", e, f) for e in REC.ENV_IDS for f in (None, "uniform")]
RUNS += [("vector", e, m) for e in REC.ENV_IDS for m in REC.MODES]
RUNS += [("vector_uniform", e, "next_step") for e in REC.ENV_IDS]
RUNS += [("walks", s, None) for s in REC.WALK_SCENES]


@pytest.fixture(scope="module")
def recorded():
    with np.load(FIXTURE) as z:
        return {k: z[k] for k in z.files}


def _replay(kind: str, a, b) -> dict[str, np.ndarray]:
    if kind == "single":
        return REC.single_run(a, b)
    if kind == "vector":
        return REC.vector_run(a, b)
    if kind == "vector_uniform":
        return REC.vector_run(a, b, "uniform")
    return REC.walk_run(a)


@pytest.mark.parametrize(("kind", "a", "b"), RUNS, ids=[f"{k}-{a}-{b}" for k, a, b in RUNS])
def test_replay_matches_recording(recorded, kind, a, b):
    now = _replay(kind, a, b)
    now = {k: v for k, v in now.items() if _recorded_field(k)}
    prefix = next(iter(now)).split("|")[0]
    old = {k: v for k, v in recorded.items() if k.split("|")[0] == prefix}
    assert old, f"no recording for {prefix}"
    assert sorted(now) == sorted(old), (
        f"{prefix}: fields differ; missing {sorted(set(old) - set(now))}, new {sorted(set(now) - set(old))}"
    )
    for k in sorted(old):
        assert now[k].dtype == old[k].dtype, f"{k}: dtype {now[k].dtype}, recorded {old[k].dtype}"
        if BELIEF_DIGEST in k and not k.endswith("@t"):
            continue  # a digest of float32 bits: comparable only on the recording's instruction set
        if BELIEF_FULL in k and not k.endswith("@t"):
            np.testing.assert_allclose(
                now[k], old[k], rtol=0, atol=1e-6, err_msg=f"{k}: differs from the recording"
            )
            continue
        assert np.array_equal(now[k], old[k]), f"{k}: differs from the recording{_MUJOCO_NOTE}"


def test_recording_covers_every_ending(recorded):
    """The recording is worth checking against: it has early ends, truncations, GRASPs and autoresets."""

    def total(suffix):
        return sum(int(v.sum()) for k, v in recorded.items() if k.endswith(suffix))

    assert total("|terminated") >= 10 and total("|truncated") >= 10
    assert total("|info/grasped") >= 5 and total("|reward") >= 2
    assert any("final_obs" in k for k in recorded)
    assert any(k.endswith("|mask") for k in recorded)  # DISABLED rows restarted by reset_mask
