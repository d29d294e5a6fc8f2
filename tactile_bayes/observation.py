"""Observation models with a known, closed-form likelihood.

The learned, image-conditioned models live in :mod:`tactile_bayes.models`; the ones here are exact
references for tests, for the synthetic demo, and for users who already hold a likelihood map.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .checks import as_tensor, check_finite, check_float
from .registry import register_model


@register_model
class GaussianHeightObservation(nn.Module):
    """A probe that reads the image value under the state, with Gaussian noise.

        log p(o | s, I) = -(o - I[s])^2 / (2 sigma^2) - log(sigma sqrt(2 pi))

    ``observation`` is ``(B,)`` (or ``(B, 1)``); the image is ``(B, H, W)``. Not tactile, but a likelihood
    whose posterior can be computed by hand, which is what a demo and a test need.
    """

    def __init__(self, sigma: float = 0.05):
        super().__init__()
        if not sigma > 0 or not math.isfinite(sigma):
            raise ValueError(f"sigma: expected a positive finite standard deviation, got {sigma}")
        self.sigma = float(sigma)

    def forward(self, observation, action: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
        o = as_tensor(observation, "observation", device=image.device)
        check_float(o, "observation")
        o = o.reshape(-1)
        if o.shape[0] != image.shape[0]:
            raise ValueError(
                f"observation: expected one reading per filter, shape ({image.shape[0]},), "
                f"got {tuple(as_tensor(observation, 'observation').shape)}"
            )
        check_finite(o, "observation")
        z = (o.to(image.dtype)[:, None, None] - image) / self.sigma
        return -0.5 * z * z - math.log(self.sigma * math.sqrt(2 * math.pi))

    @property
    def config(self) -> dict:
        return {"sigma": self.sigma}


@register_model
class GivenLikelihood(nn.Module):
    """The observation *is* the log-likelihood map ``(B, H, W)``: for likelihoods computed elsewhere."""

    def forward(self, observation, action: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
        return as_tensor(observation, "observation", device=image.device)

    @property
    def config(self) -> dict:
        return {}


@register_model
class UniformObservation(nn.Module):
    """A sensor that carries no information: the log-likelihood is 0 everywhere (the no-touch baseline)."""

    def forward(self, observation, action: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
        return torch.zeros_like(image)

    @property
    def config(self) -> dict:
        return {}
