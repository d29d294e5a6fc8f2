"""The filter the environments use by default localises.

The first walks of the committed evaluation (``results/filters/filters_uncluttered.json``: same scene,
seed and length; walks are reproducible from their seed) are replayed through the default filter of
``TactileLocalization-v0`` exactly as the environment builds it. Against the uniform belief's NLL of
``log(64 * 64)`` it must win by a wide margin, and its success rate must be within a binomial tolerance
of the committed one, so a damaged weights file, a wrong default or a broken likelihood is caught.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import envs
from analysis.walks import generate_walks
from tactile_bayes import metrics

RESULTS = Path(__file__).resolve().parents[1] / "results" / "filters" / "filters_uncluttered.json"
WALKS = 50
NLL_MARGIN = 2.0  # nats below the uniform belief's log(4096) = 8.32; the committed mean is 4.37


@pytest.fixture(scope="module")
def committed():
    res = json.loads(RESULTS.read_text())
    assert res["transition_noise"] == 0.0 and res["observation_noise"] == 0.0
    return res


@pytest.fixture(scope="module")
def replay(committed):
    actions = committed["moves_per_episode"] // 5
    walks = generate_walks(
        committed["scene"], episodes=WALKS, seed=committed["seed"], actions=actions, num_envs=25
    )
    recs = list(walks)
    env = gym.make("TactileLocalization-v0")  # the registered default filter, as an agent gets it
    filt = env.unwrapped.filter
    depth = torch.from_numpy(np.stack([r["depth"] for r in recs]))
    pixels = torch.from_numpy(np.stack([r["pixels"] for r in recs]).astype(np.int64))
    acts = torch.from_numpy(np.stack([r["actions"] for r in recs]).astype(np.int64))
    tactile = torch.from_numpy(np.stack([r["tactile"] for r in recs]))
    with torch.inference_mode():
        filt.reset(depth)
        for k in range(acts.shape[1]):
            filt.step(tactile[:, k], acts[:, k])
        truth = pixels[:, -1]
        return {
            "success": metrics.success(filt.map_estimate(), truth).numpy(),
            "nll": metrics.nll(filt.log_belief, truth).numpy(),
            "grid": tuple(depth.shape[1:]),
        }


def test_the_default_filter_is_the_shipped_one():
    assert envs.default_filter_name() == "tabletop"


def test_the_default_filter_beats_the_uniform_belief_nll(replay):
    uniform = math.log(replay["grid"][0] * replay["grid"][1])
    nll = replay["nll"]
    assert np.isfinite(nll).all()
    assert nll.mean() < uniform - NLL_MARGIN, (nll.mean(), uniform)
    assert (nll < uniform).mean() >= 0.8, nll  # not a few lucky walks


def test_the_default_filter_success_matches_the_committed_evaluation(replay, committed):
    ref = committed["filters"]["learned-factorized"]
    p, e = ref["success"], committed["episodes"]
    # the walks are the first WALKS of the committed ones: the binomial spread of a subset's mean
    tol = 3.0 * math.sqrt(p * (1 - p) * (1 / WALKS - 1 / e))
    got = float(replay["success"].mean())
    assert abs(got - p) <= tol, (got, p, tol)
