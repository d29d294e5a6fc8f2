"""The agents' image encoders: shapes, the coordinate planes, and a policy that round-trips its files."""

from __future__ import annotations

from dataclasses import asdict

import pytest
import torch

import agents.ppo_belief as pb
from agents import common
from agents.evaluation import load_policy
from agents.ppo_core import ENCODERS, CoordinatePlanes


@pytest.mark.parametrize("name", sorted(ENCODERS))
def test_every_encoder_maps_a_batch_to_its_feature_width(name):
    net, width = ENCODERS[name](3, 64)
    assert net(torch.zeros(4, 3, 64, 64)).shape == (4, width)


def test_the_coordinate_planes_are_row_and_column_scaled_to_minus_one_one():
    x = torch.rand(2, 3, 5, 5)
    out = CoordinatePlanes(5)(x)
    assert out.shape == (2, 5, 5, 5) and torch.equal(out[:, :3], x)
    axis = torch.tensor([-1.0, -0.5, 0.0, 0.5, 1.0])
    assert torch.equal(out[0, 3], axis[:, None].expand(5, 5))  # row
    assert torch.equal(out[1, 4], axis[None, :].expand(5, 5))  # column
    assert not CoordinatePlanes(5).state_dict()  # fixed, so not in the policy's weights


def test_a_coordinate_encoder_policy_round_trips_its_files(tmp_path):
    torch.manual_seed(0)
    args = pb.Args(task="navigation", encoder="nature-coord")
    config = pb.config_from_args(asdict(args), "ppo-belief")
    model = pb.build_agent(config)
    path = common.export_policy(model, config, tmp_path / "p")
    loaded = load_policy(path, deterministic=True).model
    x = torch.rand(3, len(config["channels"]), 64, 64)
    with torch.no_grad():
        assert torch.equal(model.get_value(x), loaded.get_value(x))
