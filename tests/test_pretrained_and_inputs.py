"""Save/load of filters, bad-input errors, plotting and the demo."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest
import torch

import tactile_bayes as tb
from tactile_bayes import ConvTransition, HistogramFilter, PretrainedError, ShiftTransition
from tactile_bayes.observation import GaussianHeightObservation, GivenLikelihood


def _trained_like_filter():
    torch.manual_seed(0)
    conv = ConvTransition(kernel_size=5)
    with torch.no_grad():
        conv.logits.normal_()
    return HistogramFilter(conv, GaussianHeightObservation(0.1), on_degenerate="reset")


def test_round_trip_gives_identical_beliefs(tmp_path):
    f = _trained_like_filter()
    f.save_pretrained(tmp_path / "f", metadata={"note": "test"})
    g = HistogramFilter.from_pretrained(tmp_path / "f")
    assert g.on_degenerate == "reset"
    img = torch.rand(2, 8, 9)
    for flt in (f, g):
        flt.reset(img)
        for t in range(4):
            flt.step(torch.tensor([0.3, 0.7]), torch.tensor([t % 4, (t + 1) % 4]))
    assert torch.equal(f.log_belief, g.log_belief)
    cfg = json.loads((tmp_path / "f" / "config.json").read_text())
    assert cfg["transition"]["type"] == "ConvTransition" and cfg["metadata"] == {"note": "test"}


def _refresh_checksum(d):
    """Record the current weights file's SHA-256, so loading gets past the checksum to the next check."""
    cfg_path = d / "config.json"
    cfg = json.loads(cfg_path.read_text())
    cfg["weights_sha256"] = hashlib.sha256((d / "model.safetensors").read_bytes()).hexdigest()
    cfg_path.write_text(json.dumps(cfg))


def test_truncated_weights_give_clear_error(tmp_path, error_text):
    _trained_like_filter().save_pretrained(tmp_path / "f")
    w = tmp_path / "f" / "model.safetensors"
    w.write_bytes(w.read_bytes()[:-10])
    with pytest.raises(PretrainedError) as ei:
        HistogramFilter.from_pretrained(tmp_path / "f")
    assert "checksum mismatch" in error_text(ei)


def test_truncated_weights_with_a_matching_checksum_still_clear(tmp_path, error_text):
    _trained_like_filter().save_pretrained(tmp_path / "f")
    w = tmp_path / "f" / "model.safetensors"
    w.write_bytes(w.read_bytes()[:-10])
    _refresh_checksum(tmp_path / "f")  # the checksum cannot catch it: the safetensors parser must
    with pytest.raises(PretrainedError) as ei:
        HistogramFilter.from_pretrained(tmp_path / "f")
    assert "not a readable safetensors file" in error_text(ei)


def test_wrong_shape_and_wrong_type(tmp_path, error_text):
    _trained_like_filter().save_pretrained(tmp_path / "f")
    cfg_path = tmp_path / "f" / "config.json"
    cfg = json.loads(cfg_path.read_text())
    cfg["transition"]["config"]["kernel_size"] = 3
    cfg_path.write_text(json.dumps(cfg))
    with pytest.raises(PretrainedError) as ei:
        HistogramFilter.from_pretrained(tmp_path / "f")
    assert "shape" in error_text(ei)
    cfg["transition"]["type"] = "os.system"
    cfg_path.write_text(json.dumps(cfg))
    with pytest.raises(PretrainedError, match="unknown transition type"):
        HistogramFilter.from_pretrained(tmp_path / "f")
    tb.save_pretrained(ConvTransition(), tmp_path / "m")
    with pytest.raises(PretrainedError, match="expected a 'filter'"):
        HistogramFilter.from_pretrained(tmp_path / "m")
    assert isinstance(tb.from_pretrained(tmp_path / "m"), ConvTransition)


def test_missing_and_unknown_pretrained(tmp_path):
    with pytest.raises(PretrainedError, match="config.json"):
        HistogramFilter.from_pretrained(tmp_path)
    with pytest.raises(PretrainedError, match="available"):
        tb.load_pretrained("no-such-filter")


@pytest.mark.parametrize(
    "call, exc, match",
    [
        (lambda f: f.reset(torch.zeros(8, 8)), ValueError, r"\(B, H, W\)"),
        (lambda f: f.reset(torch.zeros(1, 8, 8, dtype=torch.long)), TypeError, "floating"),
        (lambda f: f.reset(torch.full((1, 8, 8), float("nan"))), ValueError, "finite"),
        (lambda f: f.reset(torch.zeros(1, 8, 8), prior=torch.zeros(1, 8, 8)), ValueError, "zero total mass"),
        (lambda f: f.reset(torch.zeros(1, 8, 8), prior=torch.ones(2, 8, 8)), ValueError, "like the image"),
        (lambda f: f.reset(torch.zeros(1, 8, 8), prior=-torch.ones(1, 8, 8)), ValueError, "nonnegative"),
    ],
)
def test_bad_reset(call, exc, match):
    with pytest.raises(exc, match=match):
        call(HistogramFilter(ShiftTransition(), GivenLikelihood()))


def test_bad_steps():
    f = HistogramFilter(ShiftTransition(), GivenLikelihood())
    with pytest.raises(RuntimeError, match="reset"):
        f.predict(torch.tensor([0]))
    f.reset(torch.zeros(2, 4, 4))
    with pytest.raises(ValueError, match="0..3"):
        f.predict(torch.tensor([0, 4]))
    with pytest.raises(ValueError, match="0..3"):
        f.predict(torch.tensor([-1, 0]))
    with pytest.raises(TypeError, match="integer"):
        f.predict(torch.tensor([0.0, 1.0]))
    with pytest.raises(ValueError, match=r"\(2,\)"):
        f.predict(torch.tensor([0, 1, 2]))
    ll = torch.zeros(2, 4, 4)
    ll[1, 2, 3] = float("nan")
    with pytest.raises(ValueError, match=r"NaN at \(filter, row, col\) = \(1, 2, 3\)"):
        f.update(ll, torch.tensor([0, 0]))
    ll[1, 2, 3] = float("inf")
    with pytest.raises(ValueError, match=r"\+inf"):
        f.update(ll, torch.tensor([0, 0]))
    with pytest.raises(ValueError, match=r"\(2, 4, 4\)"):  # the expected shape is named
        f.update(torch.zeros(2, 4, 5), torch.tensor([0, 0]))
    with pytest.raises(ValueError, match="probability"):
        ShiftTransition(1.5)
    with pytest.raises(ValueError, match="odd"):
        ConvTransition(kernel_size=4)


def test_plot_belief_and_sequence(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    bel = torch.softmax(torch.randn(3, 16 * 16), 1).reshape(3, 16, 16)
    ax = tb.plotting.plot_belief(bel[0], np.zeros((16, 16)), true_pixel=(3, 4), estimate=(5, 6))
    assert ax.figure is not None
    fig = tb.plotting.plot_belief_sequence(bel, np.zeros((16, 16)), np.zeros((3, 2)), path=tmp_path / "s.png")
    assert (tmp_path / "s.png").stat().st_size > 1000
    assert len(fig.axes) == 3
    with pytest.raises(ValueError, match="same"):
        tb.plotting.plot_belief(bel[0], np.zeros((8, 8)))


def test_demo_localises(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    from tactile_bayes.demo import Args, main

    summary = main(Args(steps=32, seed=2, out=tmp_path / "demo.png"))
    assert (tmp_path / "demo.png").exists()
    assert summary["l1_error"] <= 1
