"""The learned observation models: shapes, the factorized product, gradients, filter use, save/load."""

from __future__ import annotations

import hashlib
import json
import math
import re

import pytest
import torch

from tactile_bayes import ConvTransition, HistogramFilter
from tactile_bayes.models import (
    FactorizedEncoding,
    FactorizedObservationModel,
    UNetEncoding,
    UNetObservationModel,
)
from tactile_bayes.pretrained import (
    CONFIG_NAME,
    WEIGHTS_NAME,
    PretrainedError,
    from_pretrained,
    save_pretrained,
)

SIZE, TAU = 16, 4
SMALL = {"image_size": SIZE, "tau": TAU, "base_channels": 4, "depth": 2, "hidden": 16}
MODELS = {
    "factorized": lambda **kw: FactorizedObservationModel(**{**SMALL, "feature_dim": 6, **kw}),
    "unet": lambda **kw: UNetObservationModel(**{**SMALL, "obs_dim": 5, **kw}),
}


def inputs(b: int, seed: int = 0, m: int | None = None):
    g = torch.Generator().manual_seed(seed)
    image = torch.rand(b, SIZE, SIZE, generator=g)
    lead = (b,) if m is None else (b, m)
    obs = 2.0 * torch.randn(*lead, TAU, 2, generator=g)
    action = torch.randint(0, 4, lead, generator=g)
    return image, obs, action


@pytest.fixture(params=sorted(MODELS))
def model(request):
    torch.manual_seed(0)
    return MODELS[request.param]().eval()


@pytest.mark.parametrize("b", [1, 3])
def test_output_shapes_and_encoding_types(model, b):
    image, obs, action = inputs(b)
    enc = model.encode_image(image)
    assert isinstance(
        enc, FactorizedEncoding if isinstance(model, FactorizedObservationModel) else UNetEncoding
    )
    out = model(obs, action, enc)
    assert out.shape == (b, SIZE, SIZE) and out.dtype == torch.float32
    assert torch.isfinite(out).all()
    # the map depends on the reading and on the action, not only on the image
    assert not torch.allclose(out, model(obs * -3.0 + 1.0, action, enc))
    assert not torch.allclose(out, model(obs, (action + 1) % 4, enc))


def test_grouped_moves_equal_one_move_at_a_time(model):
    image, obs, action = inputs(2, seed=1, m=5)
    enc = model.encode_image(image)
    grouped = model.log_likelihood(obs, action, enc)
    assert grouped.shape == (2, 5, SIZE, SIZE)
    for j in range(5):
        torch.testing.assert_close(grouped[:, j], model(obs[:, j], action[:, j], enc), rtol=1e-5, atol=1e-5)


def test_raw_image_is_encoded_on_the_fly(model):
    image, obs, action = inputs(2, seed=2)
    torch.testing.assert_close(model(obs, action, image), model(obs, action, model.encode_image(image)))


def test_factorized_equals_explicit_per_pixel_dot_product():
    torch.manual_seed(3)
    model = MODELS["factorized"]()
    image, obs, action = inputs(3, seed=3)
    enc = model.encode_image(image)
    e = model.observation_encoder(model.reading_features(obs, action))  # (B, d)
    feats = enc.features.reshape(3, model.feature_dim, SIZE, SIZE)
    bias = enc.bias.reshape(3, SIZE, SIZE)
    explicit = torch.empty(3, SIZE, SIZE)
    for i in range(3):
        for r in range(SIZE):
            for c in range(SIZE):
                explicit[i, r, c] = (
                    sum(feats[i, k, r, c] * e[i, k] for k in range(model.feature_dim)) + bias[i, r, c]
                )
    torch.testing.assert_close(model(obs, action, enc), explicit, rtol=1e-5, atol=1e-5)
    # the layout the per-update product is fastest in: pixel index contiguous
    assert enc.features.shape == (3, model.feature_dim, SIZE * SIZE) and enc.features.is_contiguous()


def test_gradients_reach_every_parameter(model):
    model.train()
    image, obs, action = inputs(2, seed=4, m=3)
    ll = model.log_likelihood(obs, action, model.encode_image(image))
    target = torch.tensor([[0, 17, 255], [100, 3, 42]])
    loss = torch.nn.functional.cross_entropy(ll.flatten(2).flatten(0, 1), target.flatten())
    loss.backward()
    for name, p in model.named_parameters():
        assert p.grad is not None, name
        assert torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, f"no gradient reaches {name}"


def test_histogram_filter_encodes_once_per_reset(model):
    calls = []
    original = model.encode_image

    def counting(image):
        calls.append(image.shape[0])
        return original(image)

    model.encode_image = counting  # a spy on the real method
    filt = HistogramFilter(ConvTransition(), model)
    image, obs, action = inputs(2, seed=5, m=6)
    with torch.inference_mode():
        filt.reset(image)
        for t in range(6):
            filt.step(obs[:, t], action[:, t])
        assert calls == [2]
        bel = filt.belief
        assert torch.isfinite(bel).all()
        torch.testing.assert_close(bel.flatten(1).sum(1), torch.ones(2))
        assert filt.entropy().max() < math.log(SIZE * SIZE)  # the updates carried information
        filt.reset(image[:1])
        filt.step(obs[:1, 0], action[:1, 0])
    assert calls == [2, 1]


def test_config_rebuilds_the_same_architecture(model):
    config = json.loads(json.dumps(model.config))
    rebuilt = type(model)(**config)
    assert rebuilt.config == model.config
    assert [(k, v.shape) for k, v in rebuilt.state_dict().items()] == [
        (k, v.shape) for k, v in model.state_dict().items()
    ]


@pytest.mark.parametrize("cls", [FactorizedObservationModel, UNetObservationModel])
def test_default_models_are_small(cls):
    model = cls()
    assert model.config["image_size"] == 64 and model.config["tau"] == 16
    n = sum(p.numel() for p in model.parameters())
    assert n * 4 < 2_000_000, f"{cls.__name__}: {n} parameters = {n * 4 / 1e6:.2f} MB of float32"


# -- save / load -------------------------------------------------------------------------------
def test_model_round_trip_gives_identical_outputs(model, tmp_path):
    image, obs, action = inputs(2, seed=6)
    save_pretrained(model, tmp_path / "m")
    loaded = from_pretrained(tmp_path / "m", kind="model")
    assert type(loaded) is type(model) and loaded.config == model.config
    with torch.inference_mode():
        assert torch.equal(
            loaded(obs, action, loaded.encode_image(image)), model(obs, action, model.encode_image(image))
        )


def test_filter_round_trip_gives_identical_beliefs(model, tmp_path):
    image, obs, action = inputs(2, seed=7, m=4)
    filt = HistogramFilter(ConvTransition(kernel_size=5), model)
    filt.save_pretrained(tmp_path / "f")
    loaded = HistogramFilter.from_pretrained(tmp_path / "f")
    with torch.inference_mode():
        for f in (filt, loaded):
            f.reset(image)
            for t in range(4):
                f.step(obs[:, t], action[:, t])
    assert torch.equal(filt.log_belief, loaded.log_belief)


def _rewrite_config(path, edit):
    cfg = json.loads((path / CONFIG_NAME).read_text())
    edit(cfg)
    (path / CONFIG_NAME).write_text(json.dumps(cfg))


def _refresh_checksum(path):
    """Record the current weights file's SHA-256, so loading gets past the checksum to the next check."""
    digest = hashlib.sha256((path / WEIGHTS_NAME).read_bytes()).hexdigest()
    _rewrite_config(path, lambda c: c.update(weights_sha256=digest))


def test_truncated_weights_give_a_clear_error(tmp_path, error_text):
    save_pretrained(MODELS["factorized"](), tmp_path)
    w = tmp_path / WEIGHTS_NAME
    w.write_bytes(w.read_bytes()[: w.stat().st_size // 2])
    with pytest.raises(PretrainedError) as ei:
        from_pretrained(tmp_path)
    assert "checksum mismatch" in error_text(ei)
    # with a checksum that matches the damaged file, the safetensors parser must still refuse it clearly
    _refresh_checksum(tmp_path)
    with pytest.raises(PretrainedError) as ei:
        from_pretrained(tmp_path)
    assert "not a readable safetensors file" in error_text(ei)


def test_wrong_shape_weights_give_a_clear_error(tmp_path, error_text):
    save_pretrained(MODELS["factorized"](feature_dim=6), tmp_path / "a")
    save_pretrained(MODELS["factorized"](feature_dim=3), tmp_path / "b")
    (tmp_path / "a" / WEIGHTS_NAME).write_bytes((tmp_path / "b" / WEIGHTS_NAME).read_bytes())
    with pytest.raises(PretrainedError) as ei:
        from_pretrained(tmp_path / "a")
    assert "checksum mismatch" in error_text(ei)  # b's weights do not belong to a's config
    _refresh_checksum(tmp_path / "a")
    with pytest.raises(PretrainedError) as ei:
        from_pretrained(tmp_path / "a")
    assert re.search(r"has shape .* expects", error_text(ei))


def test_another_model_type_gives_a_clear_error(tmp_path):
    save_pretrained(MODELS["unet"](), tmp_path / "u")
    cfg = json.loads((tmp_path / "u" / CONFIG_NAME).read_text())
    factorized = MODELS["factorized"]()
    cfg["model"] = {"type": "FactorizedObservationModel", "config": factorized.config}
    (tmp_path / "u" / CONFIG_NAME).write_text(json.dumps(cfg))
    with pytest.raises(PretrainedError, match="do not match FactorizedObservationModel"):
        from_pretrained(tmp_path / "u")
    with pytest.raises(PretrainedError, match="expected a 'filter'"):
        HistogramFilter.from_pretrained(tmp_path / "u")


# -- bad input -----------------------------------------------------------------------------------
def test_bad_inputs_give_clear_errors(model):
    image, obs, action = inputs(2, seed=8)
    enc = model.encode_image(image)
    with pytest.raises(ValueError, match=rf"tau={TAU}"):
        model(obs[:, :-1], action, enc)
    with pytest.raises(ValueError, match="finite"):
        model(torch.where(obs > 1, torch.nan, obs), action, enc)
    with pytest.raises(ValueError, match="0..3"):
        model(obs, torch.tensor([0, 4]), enc)
    with pytest.raises(TypeError, match="integer"):
        model(obs, action.float(), enc)
    with pytest.raises(ValueError, match="action"):
        model(obs, action[:1], enc)
    with pytest.raises(ValueError, match="observation"):
        model(obs[:1], action[:1], enc)  # 1 reading for 2 images
    with pytest.raises(ValueError, match=f"image_size={SIZE}"):
        model.encode_image(torch.rand(2, SIZE * 2, SIZE * 2))
    with pytest.raises(ValueError, match="finite"):
        model.encode_image(torch.full((1, SIZE, SIZE), torch.inf))
    with pytest.raises(TypeError, match="floating"):
        model.encode_image(torch.ones(1, SIZE, SIZE, dtype=torch.long))
    other = (
        UNetEncoding((), torch.zeros(1))
        if isinstance(model, FactorizedObservationModel)
        else FactorizedEncoding(torch.zeros(1), torch.zeros(1), (SIZE, SIZE))
    )
    with pytest.raises(TypeError, match="encode_image"):
        model(obs, action, other)


@pytest.mark.parametrize("cls", [FactorizedObservationModel, UNetObservationModel])
def test_bad_constructor_arguments(cls):
    with pytest.raises(ValueError, match="divisible"):
        cls(image_size=20, depth=3)
    with pytest.raises(ValueError, match="tau"):
        cls(tau=0)
    with pytest.raises(ValueError, match="obs_scale"):
        cls(obs_scale=0.0)


def test_obs_scale_sets_the_reading_compression():
    torch.manual_seed(9)
    a = MODELS["factorized"](obs_scale=2.0)
    b = MODELS["factorized"](obs_scale=1.0)
    b.load_state_dict(a.state_dict())
    image, obs, action = inputs(1, seed=9)
    # asinh(o / 2) with scale 2 equals asinh((o / 2) / 1) with scale 1
    torch.testing.assert_close(a(obs, action, image), b(obs / 2.0, action, image))
    torch.testing.assert_close(
        a.reading_features(obs, action)[0, : 2 * TAU], torch.asinh(obs[0] / 2.0).flatten()
    )
