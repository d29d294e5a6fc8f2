"""Artefacts are never lost or poisoned: calibration swaps a filter only after the new one reloads, a
mistyped collection leaves nothing behind, a collection can grow, and a pretrained directory loads only
when every field and the checksum are right."""

from __future__ import annotations

import hashlib
import json
import shlex

import numpy as np
import pytest
import torch
import tyro

import tactile_bayes as tb
import tactile_bayes.pretrained as pretrained
from analysis import calibrate_filter, collect
from analysis.dataset import load_walks, read_meta
from tactile_bayes.cli import ArgumentError, UserError, run
from tactile_bayes.models import FactorizedObservationModel


def _digests(folder):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir()) if p.is_file()}


@pytest.fixture(scope="module")
def walks_and_filter(tmp_path_factory):
    root = tmp_path_factory.mktemp("calib")
    collect.main(collect.Args(out=root / "d", episodes=4, shard_size=4, actions=2, num_envs=4, seed=1))
    torch.manual_seed(0)
    model = FactorizedObservationModel(image_size=64, tau=16, feature_dim=4, base_channels=4, depth=2)
    tb.HistogramFilter(tb.ConvTransition(), model).save_pretrained(root / "f", metadata={"note": "trained"})
    (root / "f" / "train_summary.json").write_text('{"kept": true}')
    return root


@pytest.fixture
def filter_copy(walks_and_filter, tmp_path):
    import shutil

    shutil.copytree(walks_and_filter / "f", tmp_path / "f")
    return tmp_path / "f"


# -- calibrate_filter ----------------------------------------------------------------------------------
@pytest.mark.parametrize("scales", [(-1.0, 0.0), (0.0,), (float("nan"),), ()])
def test_calibration_refuses_bad_scales_before_touching_the_filter(walks_and_filter, filter_copy, scales):
    before = _digests(filter_copy)
    args = calibrate_filter.Args(
        filter=filter_copy, data=walks_and_filter / "d", likelihood_scales=scales, episodes=2
    )
    with pytest.raises(ArgumentError, match="--likelihood-scales"):
        calibrate_filter.main(args)
    assert _digests(filter_copy) == before
    assert tb.HistogramFilter.from_pretrained(filter_copy).likelihood_scale == 1.0


def test_calibration_keeps_the_filter_when_the_new_one_does_not_reload(
    walks_and_filter, filter_copy, monkeypatch
):
    before = _digests(filter_copy)
    real = tb.HistogramFilter.from_pretrained
    calls = []

    def refuse_the_second_load(cls, path, **kw):
        calls.append(path)
        if len(calls) == 2:  # the reload of the calibrated copy
            raise pretrained.PretrainedError(f"{path}: simulated unreadable result")
        return real(path, **kw)

    monkeypatch.setattr(tb.HistogramFilter, "from_pretrained", classmethod(refuse_the_second_load))
    args = calibrate_filter.Args(
        filter=filter_copy, data=walks_and_filter / "d", likelihood_scales=(0.1, 1.0), val_fraction=0.5
    )
    with pytest.raises(pretrained.PretrainedError, match="simulated"):
        calibrate_filter.main(args)
    assert len(calls) == 2 and calls[1] != filter_copy  # the reload was of a copy beside the filter
    assert calls[1].parent == filter_copy.parent
    assert _digests(filter_copy) == before
    assert sorted(p.name for p in filter_copy.parent.iterdir()) == ["f"], "staging directory left behind"


@pytest.mark.parametrize("flag", ["--likelihood-scales", "--scales"])  # --scales: the old spelling
def test_calibration_records_the_full_command_and_keeps_other_files(walks_and_filter, filter_copy, flag):
    argv = ["--filter", str(filter_copy), "--data", str(walks_and_filter / "d")]
    argv += [flag, "0.1", "1.0", "--val-fraction", "0.5", "--episodes", "3"]
    run(calibrate_filter.main, calibrate_filter.Args, prog="python -m analysis.calibrate_filter", argv=argv)
    rep = json.loads((filter_copy / "calibration.json").read_text())
    assert rep["command"] == shlex.join(["python", "-m", "analysis.calibrate_filter", *argv])
    filt = tb.HistogramFilter.from_pretrained(filter_copy)
    assert filt.likelihood_scale == rep["chosen_likelihood_scale"] in (0.1, 1.0)
    assert json.loads((filter_copy / "train_summary.json").read_text()) == {"kept": True}
    cfg = json.loads((filter_copy / "config.json").read_text())
    assert cfg["metadata"]["note"] == "trained" and cfg["metadata"]["likelihood_scale_calibration"]["episodes"]
    assert sorted(p.name for p in filter_copy.parent.iterdir()) == ["f"]


# -- collect ---------------------------------------------------------------------------------------------
def _small(out, **kw):
    return collect.Args(**{"out": out, "episodes": 4, "shard_size": 3, "actions": 2, "num_envs": 2, "seed": 5, **kw})


def test_a_mistyped_collection_leaves_nothing_and_the_corrected_command_runs(tmp_path):
    out = tmp_path / "walks"
    with pytest.raises(ArgumentError, match="kitchen"):
        collect.main(_small(out, scene="kitchen"))
    for bad in ({"episodes": 0}, {"transition_noise": 1.5}, {"observation_noise": -1.0}, {"tau": 0}):
        with pytest.raises(ArgumentError):
            collect.main(_small(out, **bad))
    assert not out.exists()
    collect.main(_small(out))
    assert load_walks(out).num_episodes == 4


def test_a_collection_failing_before_its_first_shard_leaves_no_directory(tmp_path, monkeypatch):
    import analysis.walks

    real = analysis.walks.generate_walks

    def interrupted(*a, **kw):
        gen = real(*a, **kw)
        yield next(gen)
        raise KeyboardInterrupt

    monkeypatch.setattr(analysis.walks, "generate_walks", interrupted)
    monkeypatch.setattr(collect, "generate_walks", interrupted, raising=False)  # if imported at module level
    with pytest.raises(KeyboardInterrupt):
        collect.main(_small(tmp_path / "w"))  # shard_size 3: interrupted after 1 episode
    assert not (tmp_path / "w").exists()
    with pytest.raises(KeyboardInterrupt):
        collect.main(_small(tmp_path / "v", shard_size=1))  # one complete shard: it is kept, resumable
    assert read_meta(tmp_path / "v")["episodes"] == 4 and len(list((tmp_path / "v").glob("shard_*"))) == 1


def test_a_collection_extends_to_the_same_data_as_one_collected_at_once(tmp_path):
    collect.main(_small(tmp_path / "once", episodes=6))
    grown = tmp_path / "grown"
    collect.main(_small(grown, episodes=4))
    collect.main(_small(grown, episodes=6))
    a, b = load_walks(tmp_path / "once"), load_walks(grown)
    for k in ("depth", "pixels", "actions", "moved", "tactile", "seeds"):
        assert np.array_equal(getattr(a, k), getattr(b, k)), k
    meta = read_meta(grown)
    assert meta["episodes"] == 6 and meta["extended"][0]["from"] == 4
    with pytest.raises(UserError, match="shrink"):
        collect.main(_small(grown, episodes=5))
    with pytest.raises(UserError, match="other settings"):
        collect.main(_small(grown, episodes=8, seed=6))
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "notes.txt").write_text("mine")
    with pytest.raises(UserError, match="not empty"):
        collect.main(_small(tmp_path / "busy"))


def test_collect_records_the_readme_collection_size_by_default(tmp_path):
    assert tyro.cli(collect.Args, args=["--out", str(tmp_path / "x")]).episodes == 4000


# -- loaded filters and gradients --------------------------------------------------------------------------
def _steps(filt, n=3, b=2):
    filt.reset(torch.rand(b, 64, 64))
    for k in range(n):
        filt.step(torch.randn(b, 16, 2) * 0.1, torch.full((b,), k % 4))
    return filt


def test_a_loaded_filter_builds_no_autograd_graph_unless_asked_to_train(tmp_path):
    filt = _steps(tb.load_pretrained("tabletop"))  # outside torch.no_grad(), as research code runs it
    params = [*filt.observation_model.parameters(), *filt.transition.parameters()]
    assert params and not any(p.requires_grad for p in params)
    assert not filt.log_belief.requires_grad and filt.log_belief.grad_fn is None
    assert not filt.observation_model.training

    trainable = _steps(tb.load_pretrained("tabletop", trainable=True))
    assert trainable.log_belief.requires_grad
    loss = -trainable.log_belief[:, 30, 30].sum()
    loss.backward()
    grads = [p.grad for p in trainable.observation_model.parameters()]
    assert all(g is not None for g in grads) and any(bool(g.abs().sum() > 0) for g in grads)

    filt.save_pretrained(tmp_path / "f")
    again = tb.HistogramFilter.from_pretrained(tmp_path / "f")
    assert not any(p.requires_grad for p in again.observation_model.parameters())
    model = tb.from_pretrained(tmp_path / "f", kind="filter", trainable=True).observation_model
    assert all(p.requires_grad for p in model.parameters())


# -- pretrained integrity -----------------------------------------------------------------------------------
def _saved(tmp_path):
    torch.manual_seed(0)
    model = FactorizedObservationModel(image_size=16, tau=16, feature_dim=4, base_channels=4, depth=2)
    tb.HistogramFilter(tb.ConvTransition(min_prob=1e-4), model).save_pretrained(tmp_path / "f")
    return tmp_path / "f"


def _edit(path, edit):
    cfg = json.loads((path / "config.json").read_text())
    edit(cfg)
    (path / "config.json").write_text(json.dumps(cfg))


def test_weights_without_a_checksum_are_refused(tmp_path, error_text):
    path = _saved(tmp_path)
    _edit(path, lambda c: c.pop("weights_sha256"))
    w = path / "model.safetensors"
    blob = bytearray(w.read_bytes())
    blob[-3] ^= 0x40  # a flipped bit in the last tensor's data: still a readable file
    w.write_bytes(bytes(blob))
    with pytest.raises(tb.PretrainedError) as err:
        tb.HistogramFilter.from_pretrained(path)
    assert "no 'weights_sha256'" in error_text(err)


def test_a_filter_type_this_version_does_not_build_is_refused(tmp_path, error_text):
    path = _saved(tmp_path)
    _edit(path, lambda c: c["filter"].update(type="ParticleFilter"))
    with pytest.raises(tb.PretrainedError) as err:
        tb.from_pretrained(path)
    assert "'filter.type' is 'ParticleFilter'" in error_text(err)


@pytest.mark.parametrize(
    "edit, key",
    [
        (lambda c: c["filter"].update(on_degenerate="bogus"), "'filter.on_degenerate'"),
        (lambda c: c["filter"].update(likelihood_scale=-1.0), "'filter.likelihood_scale'"),
        (lambda c: c["filter"].update(likelihood_scale="0.5"), "'filter.likelihood_scale'"),
        (lambda c: c["filter"].pop("likelihood_scale"), "lacks keys ['likelihood_scale']"),
        (lambda c: c["observation"]["config"].pop("tau"), "missing key(s) ['tau']"),
        (lambda c: c["transition"]["config"].update(min_prob="x"), "key 'min_prob' must be a number"),
        (lambda c: c["observation"]["config"].update(feature_dim=4.5), "key 'feature_dim' must be an integer"),
    ],
)
def test_every_config_field_is_validated_with_file_and_key(tmp_path, edit, key):
    path = _saved(tmp_path)
    _edit(path, edit)
    with pytest.raises(tb.PretrainedError) as err:
        tb.HistogramFilter.from_pretrained(path)
    assert str(path / "config.json") in str(err.value) and key in str(err.value)


@pytest.mark.parametrize(
    "overrides, match",
    [
        ({"on_degenerate": "bogus"}, "on_degenerate"),
        ({"likelihood_scale": -1.0}, "likelihood_scale"),
        ({"likelihood_scale": float("nan")}, "likelihood_scale"),
        ({"on_degenerate": "reset", "likelihood_scale": 0.0}, "likelihood_scale"),
    ],
)
def test_bad_overrides_are_refused_when_loading(overrides, match):
    with pytest.raises(ValueError, match=match):
        tb.load_pretrained("tabletop", **overrides)
    with pytest.raises(TypeError, match="unknown override"):
        tb.load_pretrained("tabletop", temperature=0.5)
    ok = tb.load_pretrained("tabletop", on_degenerate="reset", likelihood_scale=0.2)
    assert ok.on_degenerate == "reset" and ok.likelihood_scale == 0.2


def test_a_nan_likelihood_scale_is_refused_at_assignment():
    filt = tb.load_pretrained("tabletop")
    for bad in (float("nan"), float("inf"), 0.0, -0.5):
        with pytest.raises(ValueError, match="likelihood_scale"):
            filt.likelihood_scale = bad
    assert filt.likelihood_scale == 0.12
