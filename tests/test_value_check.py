"""``analysis.value_check``: the task's returns by brute force, and the report of a real policy's critic."""

from __future__ import annotations

import json
from dataclasses import asdict

import numpy as np
import pytest
import torch

from agents import common
from agents import ppo_belief as pb
from analysis import value_check as vc


def test_discounted_returns_are_the_sums_over_the_rest_of_the_episode():
    rng = np.random.default_rng(0)
    for _ in range(20):
        r, gamma = rng.integers(0, 2, size=rng.integers(1, 12)).astype(float), float(rng.uniform(0.5, 1))
        want = [sum(gamma**k * r[t + k] for k in range(len(r) - t)) for t in range(len(r))]
        np.testing.assert_allclose(vc.discounted_returns(r, gamma), want, rtol=1e-12)


def test_explained_variance_and_its_bins():
    g = np.array([0.0, 1.0, 0.0, 1.0, 0.5, 0.25])
    assert vc.explained_variance(g, g) == 1.0
    assert vc.explained_variance(g, np.full(6, g.mean())) == pytest.approx(0.0)
    assert vc.explained_variance(np.ones(4), np.zeros(4)) is None  # nothing to explain
    rows = vc.binned(np.array([0, 0, 3, 4, 7, 9]), g, g, bins=(0, 1, 5, 10))
    assert [r["n"] for r in rows] == [2, 2, 2] and [r["steps"] for r in rows] == [[0, 1], [1, 5], [5, 10]]
    assert rows[2]["mean_return"] == pytest.approx(0.375)


def test_a_policys_report_covers_every_step_of_its_episodes(tmp_path):
    torch.manual_seed(0)
    config = pb.config_from_args(asdict(pb.Args(start_margin=16)), "ppo-belief")
    path = common.export_policy(pb.build_agent(config), config, tmp_path / "p")
    out = tmp_path / "v.json"
    report = vc.main(["--checkpoint", str(path), "--episodes", "3", "--seed", "1", "--json", str(out)])
    assert json.loads(out.read_text()) == json.loads(json.dumps(report))
    assert sum(r["n"] for r in report["by_step"]) == report["samples"] >= 3
    assert report["bootstrap_truncation"] is config["args"]["bootstrap_truncation"]
    assert 0.0 <= report["mean_return"] <= 1.0
