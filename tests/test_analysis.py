"""The collection and evaluation scripts end to end, on a few short walks of the real simulator."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import tactile_bayes as tb
from analysis import collect, filter_eval
from analysis.dataset import load_walks
from analysis.walks import generate_walks, on_table_actions
from tactile_bayes.cli import UserError
from tactile_bayes.models import FactorizedObservationModel


def test_on_table_actions():
    assert on_table_actions(np.array([0, 0]), 64).tolist() == [1, 2]  # SOUTH, EAST
    assert on_table_actions(np.array([63, 63]), 64).tolist() == [0, 3]  # NORTH, WEST
    assert on_table_actions(np.array([30, 30]), 64).tolist() == [0, 1, 2, 3]


def test_walks_are_replayable_and_stay_on_the_table():
    a = list(generate_walks("uncluttered", 3, seed=7, actions=4, num_envs=2))
    b = list(generate_walks("uncluttered", 3, seed=7, actions=4, num_envs=3, first_episode=1))
    assert [int(r["seeds"]) for r in a] == [7, 8, 9]
    for ra, rb in zip(a[1:], b, strict=True):
        for k in ra:
            assert np.array_equal(ra[k], rb[k]), k
    for r in a:
        assert r["actions"].shape == (20,) and r["tactile"].shape == (20, 16, 2)
        assert ((r["pixels"] >= 0) & (r["pixels"] < 64)).all()


def test_collect_resumes_to_the_same_data(tmp_path):
    args = collect.Args(out=tmp_path / "a", episodes=5, shard_size=2, actions=3, num_envs=2, seed=3)
    collect.main(args)
    whole = load_walks(tmp_path / "a")
    # an interrupted collection: keep the first shard only, then run the same command again
    part = tmp_path / "b"
    collect.main(collect.Args(**{**vars(args), "out": part}))
    for p in sorted(part.glob("shard_*.npz"))[1:]:
        p.unlink()
    collect.main(collect.Args(**{**vars(args), "out": part}))
    resumed = load_walks(part)
    for k in ("depth", "pixels", "actions", "tactile", "seeds"):
        assert np.array_equal(getattr(whole, k), getattr(resumed, k)), k
    with pytest.raises(UserError, match="other settings"):
        collect.main(collect.Args(**{**vars(args), "seed": 4}))


def test_calibrate_filter_picks_a_scale_and_saves_it(tmp_path):
    from analysis import calibrate_filter

    collect.main(collect.Args(out=tmp_path / "d", episodes=4, shard_size=4, actions=3, num_envs=4, seed=1))
    torch.manual_seed(0)
    model = FactorizedObservationModel(image_size=64, tau=16, feature_dim=4, base_channels=4, depth=2)
    tb.HistogramFilter(tb.ConvTransition(), model).save_pretrained(tmp_path / "f")
    rep = calibrate_filter.main(
        calibrate_filter.Args(
            filter=tmp_path / "f", data=tmp_path / "d", likelihood_scales=(0.1, 1.0), val_fraction=0.5
        )
    )
    assert rep["chosen_likelihood_scale"] in (0.1, 1.0)
    best = min(rep["table"].values(), key=lambda r: r["mean_nll"])
    assert rep["table"][f"{rep['chosen_likelihood_scale']:g}"] == best
    assert (
        tb.HistogramFilter.from_pretrained(tmp_path / "f").likelihood_scale == rep["chosen_likelihood_scale"]
    )


def test_filter_eval_writes_the_results_table(tmp_path):
    torch.manual_seed(0)
    model = FactorizedObservationModel(image_size=64, tau=16, feature_dim=4, base_channels=4, depth=2)
    tb.HistogramFilter(tb.ConvTransition(), model).save_pretrained(tmp_path / "fact")
    out = tmp_path / "r.json"
    args = filter_eval.Args(
        scene="uncluttered",
        episodes=3,
        seed=5,
        actions=2,
        batch=2,
        json=out,
        filters="learned-factorized,particle,kalman,uniform",
        factorized=str(tmp_path / "fact"),
        particles=64,
    )
    filter_eval.main(args)
    res = json.loads(out.read_text())
    assert res["episodes"] == 3 and res["moves_per_episode"] == 10
    uni = res["filters"]["uniform"]
    assert uni["nll"] == pytest.approx(np.log(64 * 64), rel=1e-5) and uni["update_ms"] == 0.0
    for name in ("learned-factorized", "particle", "kalman"):
        r = res["filters"][name]
        assert 0 <= r["success"] <= 1 and np.isfinite(r["nll"]) and r["update_ms"] > 0
        assert len(r["success_curve"]) == 3 and set(r["calibration"]) == {"0.5", "0.9", "0.95"}
    with pytest.raises(UserError, match="unknown filters"):
        filter_eval.main(filter_eval.Args(filters="nope"))
