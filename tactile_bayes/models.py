"""Learned, image-conditioned observation models f_O(o_t, a_t, I) for the histogram filter.

Both models map a tactile reading ``o`` (``(tau, 2)`` finger-joint velocity samples of one pixel move),
the commanded move ``a`` and the depth image ``I`` to an ``(H, W)`` map of log-likelihoods,

    L(s) = log p(o | s, a, I) + c(o, a, I)      for every pixel s,

the log of an *unnormalised* likelihood: the constant ``c`` cancels in the filter's normalisation
``bel_t = eta * exp(L) * f_T(bel_{t-1}, a)``. Training (``analysis.train_filter``) fits
``log_softmax_s L(s)`` to the true pixel after the move by cross-entropy, i.e. it learns the posterior
of a single move under a uniform prior, whose log is ``L`` up to that constant.

Each model has an image part run once per episode (:meth:`encode_image`, called by the filter at
``reset``) and a per-update part (:meth:`forward`), so a filter never repeats image work per step:

* :class:`UNetObservationModel`, the paper's f_O: the U-Net contracting path encodes the image (its
  skips and bottleneck are the encoding); an MLP encodes ``(o, one_hot(a))``; the code is tiled over the
  bottleneck, concatenated with it, and the U-Net expanding path (with the skips) decodes the map. Per
  update the whole decoder runs: a stack of convolutions at every resolution up to ``H x W``.
* :class:`FactorizedObservationModel` (ours): a U-Net over the image gives per-pixel features
  ``F(I)`` ``(d, H, W)`` and a bias map ``b(I)`` ``(H, W)`` once per episode; an MLP embeds
  ``(o, one_hot(a))`` to ``e`` in ``R^d`` and ``L(s) = F(I)[:, s] . e + b(I)[s]``: one batched
  matrix-vector product per update, ``O(H W d)``, no convolution.

Readings are compressed as ``x = asinh(o / obs_scale)`` before the MLPs. Why: contact makes the finger
velocities spike by orders of magnitude over free-space motion, and an MLP trained on raw spikes is
dominated by them; asinh is linear near 0 (free space keeps its resolution) and logarithmic in the tails.
``obs_scale`` (a constructor argument, so it is saved with the model) is set from the training data's
RMS reading by ``analysis.train_filter``.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from .actions import NUM_MOVES
from .checks import as_tensor, check_finite, check_float, check_shape
from .registry import register_model

__all__ = [
    "UNetObservationModel",
    "FactorizedObservationModel",
    "UNetEncoding",
    "FactorizedEncoding",
]


# -- encodings: what encode_image returns and every update receives --------------------------------
class UNetEncoding(NamedTuple):
    """Per-episode image encoding of :class:`UNetObservationModel`.

    ``skips[l]`` is the contracting path's output at level ``l``, ``(B, c 2^l, H / 2^l, W / 2^l)``;
    ``bottleneck`` is ``(B, c 2^depth, H / 2^depth, W / 2^depth)``.
    """

    skips: tuple[torch.Tensor, ...]
    bottleneck: torch.Tensor


class FactorizedEncoding(NamedTuple):
    """Per-episode image encoding of :class:`FactorizedObservationModel`.

    ``features`` is ``F(I)`` stored as ``(B, d, H*W)`` and ``bias`` as ``(B, 1, H*W)``: with the pixel
    index contiguous, the update ``e^T F`` is a row-vector-times-matrix product that streams each feature
    row once, measured 2-3x faster than the ``(B, H*W, d)`` layout (``F e``) at d = 16 and 32.
    """

    features: torch.Tensor
    bias: torch.Tensor
    grid_shape: tuple[int, int]


# -- building blocks -----------------------------------------------------------------------------
def _conv_block(c_in: int, c_out: int) -> nn.Sequential:
    """Two 3x3 convolutions, each followed by a leaky ReLU (the U-Net's unit); zero padding keeps the size.

    Leaky (slope 0.1) rather than plain ReLU: with plain ReLU, a small U-Net trained at a high learning rate
    sometimes lost every unit of its last block (1 of 10 seeds of the synthetic test run), after which the
    map is constant, the loss is exactly log(H W) and no gradient can revive it."""
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, padding=1),
        nn.LeakyReLU(0.1, inplace=True),
        nn.Conv2d(c_out, c_out, 3, padding=1),
        nn.LeakyReLU(0.1, inplace=True),
    )


def _mlp(d_in: int, hidden: int, d_out: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(d_in, hidden),
        nn.LeakyReLU(0.1, inplace=True),
        nn.Linear(hidden, hidden),
        nn.LeakyReLU(0.1, inplace=True),
        nn.Linear(hidden, d_out),
    )


def _max_pool_2x2(x: torch.Tensor) -> torch.Tensor:
    """``F.max_pool2d(x, 2)`` for even ``H, W``, as two pairwise maxima over strided views: the same values
    bit for bit (a max is exact) and several times faster than the CPU pooling kernel on the one-image
    batches an environment encodes at each reset (see BENCHMARKS.md). With autograd recording, the
    pooling kernel is kept: its gradient at ties (all to one input, where ``maximum`` splits it) is what
    training has always used."""
    if x.requires_grad and torch.is_grad_enabled():
        return F.max_pool2d(x, 2)
    b, c, h, w = x.shape
    rows = x.reshape(b, c, h // 2, 2, w)
    y = torch.maximum(rows[:, :, :, 0], rows[:, :, :, 1]).view(b, c, h // 2, w // 2, 2)
    return torch.maximum(y[..., 0], y[..., 1])


class _Contracting(nn.Module):
    """U-Net contracting path: ``depth`` levels of conv block + 2x2 max-pool, then a bottleneck block."""

    def __init__(self, base_channels: int, depth: int):
        super().__init__()
        chans = [base_channels * 2**i for i in range(depth + 1)]
        self.levels = nn.ModuleList(
            _conv_block(1 if i == 0 else chans[i - 1], chans[i]) for i in range(depth)
        )
        self.bottom = _conv_block(chans[depth - 1], chans[depth])

    def forward(self, x: torch.Tensor) -> UNetEncoding:
        skips = []
        for level in self.levels:
            x = level(x)
            skips.append(x)
            x = _max_pool_2x2(x)
        return UNetEncoding(tuple(skips), self.bottom(x))


class _Expanding(nn.Module):
    """U-Net expanding path: per level a 2x2 transposed convolution (x2 up, channels / 2), concatenation
    with the skip of that level, and a conv block; a final 1x1 convolution gives ``out_channels``."""

    def __init__(self, base_channels: int, depth: int, out_channels: int):
        super().__init__()
        chans = [base_channels * 2**i for i in range(depth + 1)]
        self.ups = nn.ModuleList(
            nn.ConvTranspose2d(chans[i + 1], chans[i], 2, stride=2) for i in reversed(range(depth))
        )
        self.blocks = nn.ModuleList(_conv_block(2 * chans[i], chans[i]) for i in reversed(range(depth)))
        self.head = nn.Conv2d(chans[0], out_channels, 1)

    def forward(self, x: torch.Tensor, skips: tuple[torch.Tensor, ...]) -> torch.Tensor:
        for up, block, skip in zip(self.ups, self.blocks, reversed(skips), strict=True):
            x = block(torch.cat([up(x), skip], dim=1))
        return self.head(x)


# -- shared validation and reading encoder -------------------------------------------------------
class _TactileModel(nn.Module):
    """What both models share: constructor checks, input validation and the reading transform."""

    def __init__(
        self, image_size: int, tau: int, base_channels: int, depth: int, hidden: int, obs_scale: float
    ):
        super().__init__()
        for name, v in (
            ("image_size", image_size),
            ("tau", tau),
            ("base_channels", base_channels),
            ("depth", depth),
            ("hidden", hidden),
        ):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name}: expected a positive integer, got {v!r}")
        if image_size % 2**depth:
            raise ValueError(
                f"image_size: {image_size} is not divisible by 2^depth = {2**depth}; the U-Net halves the "
                f"image {depth} times (choose depth so that 2^depth divides image_size)"
            )
        obs_scale = float(obs_scale)
        if not obs_scale > 0 or obs_scale == float("inf"):
            raise ValueError(f"obs_scale: expected a positive finite scale for the readings, got {obs_scale}")
        self.image_size, self.tau, self.base_channels = image_size, tau, base_channels
        self.depth, self.hidden, self.obs_scale = depth, hidden, obs_scale
        self.reading_dim = 2 * tau + NUM_MOVES

    @property
    def grid_shape(self) -> tuple[int, int]:
        return (self.image_size, self.image_size)

    def _param(self) -> torch.Tensor:
        return next(self.parameters())

    def _check_image(self, image) -> torch.Tensor:
        p = self._param()
        t = as_tensor(image, "image", device=p.device)
        check_float(t, "image")
        s = self.image_size
        check_shape(t, "image", (None, s, s), f"(B, {s}, {s}) (this model was built with image_size={s})")
        if t.shape[0] < 1:
            raise ValueError("image: expected at least one image, got B = 0")
        check_finite(t, "image")
        return t.to(p.dtype)

    def _check_moves(self, observation, action, batch: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``observation`` ``(B, M, tau, 2)`` and ``action`` ``(B, M)`` for ``M`` moves per image."""
        p = self._param()
        o = as_tensor(observation, "observation", device=p.device)
        check_float(o, "observation")
        check_shape(
            o,
            "observation",
            (batch, None, self.tau, 2),
            f"(B, M, tau, 2) = ({batch}, M, {self.tau}, 2): M moves for each of the B images",
        )
        check_finite(o, "observation")
        a = as_tensor(action, "action", device=p.device)
        if a.dtype == torch.bool or torch.is_floating_point(a) or torch.is_complex(a):
            raise TypeError(f"action: expected an integer (Long) tensor, got dtype {a.dtype}")
        check_shape(a, "action", tuple(o.shape[:2]), f"{tuple(o.shape[:2])}, one move per reading")
        if a.numel() and bool(((a < 0) | (a >= NUM_MOVES)).any()):
            raise ValueError(
                f"action: expected values in 0..{NUM_MOVES - 1} (NORTH, SOUTH, EAST, WEST), "
                f"got {a.flatten().tolist()[:16]}"
            )
        return o.to(p.dtype), a.long()

    def reading_features(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``(..., 2 tau + 4)``: ``[asinh(o / obs_scale) flattened, one_hot(a)]`` (see the module docstring)."""
        x = torch.asinh(observation * (1.0 / self.obs_scale)).flatten(-2)
        return torch.cat([x, F.one_hot(action, NUM_MOVES).to(x.dtype)], dim=-1)

    def _encoding_for(self, image_or_encoding, kind: type):
        """Accept the model's own encoding, or a raw ``(B, H, W)`` image (encoded here, for callers that
        do not go through a filter's ``reset``)."""
        if isinstance(image_or_encoding, kind):
            return image_or_encoding
        if isinstance(image_or_encoding, tuple):
            raise TypeError(
                f"{type(self).__name__}: expected a {kind.__name__} from this model's encode_image (or a raw "
                f"(B, H, W) image), got a {type(image_or_encoding).__name__}"
            )
        return self.encode_image(image_or_encoding)

    def forward(self, observation, action, encoding) -> torch.Tensor:
        """``(B, H, W)`` log-likelihood of ``observation`` ``(B, tau, 2)`` after move ``action`` ``(B,)``.

        ``encoding`` is :meth:`encode_image`'s result for the ``B`` images (a raw ``(B, H, W)`` image is
        encoded on the fly).
        """
        o = as_tensor(observation, "observation")
        check_shape(
            o,
            "observation",
            (None, self.tau, 2),
            f"(B, tau, 2) with tau={self.tau} (this model's tau), 2 fingers",
        )
        a = as_tensor(action, "action")
        if a.dim() == 0 and o.shape[0] == 1:
            a = a.reshape(1)
        check_shape(a, "action", (o.shape[0],), f"({o.shape[0]},), one move per reading")
        return self.log_likelihood(o[:, None], a[:, None], encoding)[:, 0]

    def log_likelihood(self, observation, action, encoding) -> torch.Tensor:
        """``(B, M, H, W)`` log-likelihoods of ``M`` moves per image: ``observation`` ``(B, M, tau, 2)``,
        ``action`` ``(B, M)``; move ``(i, m)`` is scored against image ``i``. Training uses this to
        encode each image once for several of its moves."""
        raise NotImplementedError


# -- the paper's model -----------------------------------------------------------------------------
@register_model
class UNetObservationModel(_TactileModel):
    """The paper's f_O: image encoder (U-Net contracting path), observation encoder (MLP), likelihood
    decoder (U-Net expanding path).

        z = MLP([asinh(o / obs_scale), one_hot(a)])                 in R^obs_dim
        L = Dec(concat(Enc(I).bottleneck, tile(z)), Enc(I).skips)   (H, W)

    Args:
        image_size: ``H = W`` of the depth images; divisible by ``2^depth``.
        tau: samples per finger in one reading.
        base_channels: channels ``c`` at full resolution; level ``l`` has ``c 2^l``.
        depth: number of 2x down-samplings (64 -> 8 at depth 3).
        obs_dim: size of the observation code concatenated to every bottleneck cell.
        hidden: width of the observation MLP.
        obs_scale: reading scale in ``asinh(o / obs_scale)``.
    """

    # Scoring a filter's several moves in one call (HistogramFilter.step_moves) runs the decoder on B M
    # maps at once, which is slower per map than M calls of B (measured at B = 50, M = 5: 118 against
    # 70 ms per move): the filter calls it once per move.
    batch_moves = False

    def __init__(
        self,
        image_size: int = 64,
        tau: int = 16,
        base_channels: int = 8,
        depth: int = 3,
        obs_dim: int = 32,
        hidden: int = 64,
        obs_scale: float = 1.0,
    ):
        super().__init__(image_size, tau, base_channels, depth, hidden, obs_scale)
        if isinstance(obs_dim, bool) or not isinstance(obs_dim, int) or obs_dim < 1:
            raise ValueError(f"obs_dim: expected a positive integer, got {obs_dim!r}")
        self.obs_dim = obs_dim
        c_bottom = base_channels * 2**depth
        self.image_encoder = _Contracting(base_channels, depth)
        self.observation_encoder = _mlp(self.reading_dim, hidden, obs_dim)
        self.fuse = _conv_block(c_bottom + obs_dim, c_bottom)
        self.decoder = _Expanding(base_channels, depth, 1)

    @property
    def config(self) -> dict:
        return {
            "image_size": self.image_size,
            "tau": self.tau,
            "base_channels": self.base_channels,
            "depth": self.depth,
            "obs_dim": self.obs_dim,
            "hidden": self.hidden,
            "obs_scale": self.obs_scale,
        }

    def encode_image(self, image) -> UNetEncoding:
        """Contracting path over ``image`` ``(B, H, W)`` (values in [0, 1]); run once per episode."""
        return self.image_encoder(self._check_image(image)[:, None])

    def log_likelihood(self, observation, action, encoding) -> torch.Tensor:
        enc = self._encoding_for(encoding, UNetEncoding)
        b = enc.bottleneck.shape[0]
        o, a = self._check_moves(observation, action, b)
        m = o.shape[1]
        z = self.observation_encoder(self.reading_features(o, a))  # (B, M, obs_dim)
        # every move needs its own decoder pass: repeat each image's encoding M times (a view when M = 1)
        bottom = enc.bottleneck[:, None].expand(-1, m, -1, -1, -1).flatten(0, 1)
        skips = tuple(s[:, None].expand(-1, m, -1, -1, -1).flatten(0, 1) for s in enc.skips)
        hb, wb = bottom.shape[-2:]
        x = torch.cat([bottom, z.flatten(0, 1)[:, :, None, None].expand(-1, -1, hb, wb)], dim=1)
        out = self.decoder(self.fuse(x), skips)  # (B M, 1, H, W)
        return out.view(b, m, *out.shape[-2:])


# -- ours -------------------------------------------------------------------------------------------
@register_model
class FactorizedObservationModel(_TactileModel):
    """Factorized f_O: per-pixel image features dotted with an embedding of the reading.

        [F(I); b(I)] = UNet(I)                           (d + 1, H, W), once per episode
        e = MLP([asinh(o / obs_scale), one_hot(a)])      in R^d, per update
        L(s) = sum_k F(I)[k, s] e[k] + b(I)[s]           one batched matrix-vector product, O(H W d)

    Args:
        image_size: ``H = W`` of the depth images; divisible by ``2^depth``.
        tau: samples per finger in one reading.
        feature_dim: ``d``.
        base_channels: U-Net channels ``c`` at full resolution; level ``l`` has ``c 2^l``.
        depth: number of 2x down-samplings.
        hidden: width of the reading MLP.
        obs_scale: reading scale in ``asinh(o / obs_scale)``.
    """

    def __init__(
        self,
        image_size: int = 64,
        tau: int = 16,
        feature_dim: int = 16,
        base_channels: int = 8,
        depth: int = 3,
        hidden: int = 64,
        obs_scale: float = 1.0,
    ):
        super().__init__(image_size, tau, base_channels, depth, hidden, obs_scale)
        if isinstance(feature_dim, bool) or not isinstance(feature_dim, int) or feature_dim < 1:
            raise ValueError(f"feature_dim: expected a positive integer, got {feature_dim!r}")
        self.feature_dim = feature_dim
        self.image_encoder = _Contracting(base_channels, depth)
        self.image_decoder = _Expanding(base_channels, depth, feature_dim + 1)
        self.observation_encoder = _mlp(self.reading_dim, hidden, feature_dim)

    @property
    def config(self) -> dict:
        return {
            "image_size": self.image_size,
            "tau": self.tau,
            "feature_dim": self.feature_dim,
            "base_channels": self.base_channels,
            "depth": self.depth,
            "hidden": self.hidden,
            "obs_scale": self.obs_scale,
        }

    def encode_image(self, image) -> FactorizedEncoding:
        """``F(I)`` ``(B, d, H*W)`` and ``b(I)`` ``(B, 1, H*W)`` for ``image`` ``(B, H, W)``; once per episode."""
        image = self._check_image(image)
        enc = self.image_encoder(image[:, None])
        out = self.image_decoder(enc.bottleneck, enc.skips).flatten(2)  # (B, d + 1, H W), contiguous
        d = self.feature_dim
        return FactorizedEncoding(out[:, :d].contiguous(), out[:, d:].contiguous(), tuple(image.shape[1:]))

    def log_likelihood(self, observation, action, encoding) -> torch.Tensor:
        enc = self._encoding_for(encoding, FactorizedEncoding)
        b = enc.features.shape[0]
        o, a = self._check_moves(observation, action, b)
        e = self.observation_encoder(self.reading_features(o, a))  # (B, M, d)
        # L[i, m, s] = b[i, s] + sum_k e[i, m, k] F[i, k, s]
        out = torch.baddbmm(enc.bias, e, enc.features)  # (B, M, H W)
        return out.view(b, o.shape[1], *enc.grid_shape)
