"""``metrics.summarise`` against values worked out by hand on three 3x3 beliefs.

belief 0: 0.5 at (0,0), 0.3 at (1,1), 0.2 at (0,1); truth (0,1): MAP (0,0), L1 1, -log 0.2, mass above
          the truth 0.8.
belief 1: 0.5 at (2,2), 0.4 at (1,1), 0.1 at (0,0); truth (1,1): MAP (2,2), L1 2, -log 0.4, mass above
          the truth exactly 0.5 (so it is *not* inside the 50 % region: the test is strict).
belief 2: 1.0 at (1,0); truth (1,0): L1 0, nll 0, entropy 0, nothing above the truth.
"""

from __future__ import annotations

import math

import pytest
import torch

from tactile_bayes import metrics


def _beliefs():
    p = torch.zeros(3, 3, 3, dtype=torch.float64)
    p[0, 0, 0], p[0, 1, 1], p[0, 0, 1] = 0.5, 0.3, 0.2
    p[1, 2, 2], p[1, 1, 1], p[1, 0, 0] = 0.5, 0.4, 0.1
    p[2, 1, 0] = 1.0
    truth = torch.tensor([[0, 1], [1, 1], [1, 0]])
    return p, p.log(), truth


def _h(*ps):
    return -sum(q * math.log(q) for q in ps)


def test_summarise_default_epsilon_is_the_localisation_reward():
    p, lp, truth = _beliefs()
    out = metrics.summarise(p, lp, truth)
    assert set(out) == {
        "success",
        "l1_error",
        "nll",
        "entropy",
        "coverage@0.5",
        "coverage@0.9",
        "coverage@0.95",
    }
    assert out["success"] == pytest.approx(2 / 3)  # L1 = 1, 2, 0 with epsilon 1
    assert out["l1_error"] == pytest.approx(1.0)
    assert out["nll"] == pytest.approx((-math.log(0.2) - math.log(0.4) + 0.0) / 3)
    assert out["entropy"] == pytest.approx((_h(0.5, 0.3, 0.2) + _h(0.5, 0.4, 0.1) + 0.0) / 3)
    assert out["coverage@0.5"] == pytest.approx(1 / 3)  # mass above the truth 0.8, 0.5, 0: only belief 2
    assert out["coverage@0.9"] == pytest.approx(1.0)
    assert out["coverage@0.95"] == pytest.approx(1.0)
    assert all(isinstance(v, float) for v in out.values())


@pytest.mark.parametrize("epsilon, expected", [(0, 1 / 3), (1, 2 / 3), (2, 1.0)])
def test_summarise_epsilon(epsilon, expected):
    p, lp, truth = _beliefs()
    assert metrics.summarise(p, lp, truth, epsilon=epsilon)["success"] == pytest.approx(expected)


def test_summarise_levels():
    p, lp, truth = _beliefs()
    out = metrics.summarise(p, lp, truth, levels=(0.6,))
    assert out["coverage@0.6"] == pytest.approx(2 / 3)  # mass above the truth 0.8, 0.5, 0 against 0.6
    assert "coverage@0.9" not in out


def test_summarise_caps_nll_of_a_truth_ruled_out():
    p, lp, truth = _beliefs()
    truth = truth.clone()
    truth[2] = torch.tensor([2, 2])  # belief 2 gives it probability 0
    out = metrics.summarise(p, lp, truth)
    assert out["nll"] == pytest.approx((-math.log(0.2) - math.log(0.4) + 50.0) / 3)  # capped at 50 nats
