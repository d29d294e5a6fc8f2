"""The grid (histogram) Bayes filter of the paper, batched over ``B`` independent filters.

    bel_t(s) = eta * f_O(o_t, a_t, I)(s) * f_T(bel_{t-1}, a_t)(s)

over the ``H x W`` pixels of the depth image ``I``. Everything is carried in log space:
``log bel_t = log f_O + log f_T(bel_{t-1}) - logsumexp(...)``, so a likelihood of -1e4, or -inf in all
but one cell, leaves a valid belief rather than an underflow to 0/0.
"""

from __future__ import annotations

import math
from typing import Any, Literal

import torch

from ._checks import check_image
from .base import DegenerateLikelihoodError, Filter, check_prior, encode_for, normalise_log
from .transitions import KernelTransition


class HistogramFilter(Filter):
    """Histogram filter over the pixel grid.

    Args:
        transition: the motion model f_T, a :class:`~tactile_bayes.transitions.KernelTransition`
            (``ShiftTransition`` for the exact model, ``ConvTransition`` for the learned one) or any
            callable ``(log_belief (B,H,W), action (B,)) -> predicted log_belief (B,H,W)``.
        observation_model: f_O, a callable ``(observation, action, image) -> (B,H,W)`` log-likelihood;
            see :mod:`tactile_bayes.base` for ``encode_image``.
        on_degenerate: what an update whose likelihood is -inf on every cell the prediction allows does:
            ``"raise"`` a :class:`DegenerateLikelihoodError` naming the filters (default), or ``"reset"``
            those filters to their prior (the others are updated normally).
        likelihood_scale: ``beta`` of a tempered update ``bel_t = eta * f_O^beta * f_T(bel_{t-1})``
            (default 1: the exact Bayes filter). A learned f_O is fitted to single moves; successive
            readings along a path are not independent given the pixel, so multiplying 160 of them makes
            the belief overconfident. ``beta < 1`` fitted on held-out walks (``analysis.calibrate_filter``)
            corrects that; it is saved with the filter.
    """

    def __init__(
        self,
        transition,
        observation_model,
        *,
        on_degenerate: Literal["raise", "reset"] = "raise",
        likelihood_scale: float = 1.0,
    ):
        if on_degenerate not in ("raise", "reset"):
            raise ValueError(f"on_degenerate: expected 'raise' or 'reset', got {on_degenerate!r}")
        if not callable(transition):
            raise TypeError(f"transition: expected a callable motion model, got {type(transition).__name__}")
        if not callable(observation_model):
            raise TypeError(
                f"observation_model: expected a callable (observation, action, image) -> (B,H,W), "
                f"got {type(observation_model).__name__}"
            )
        likelihood_scale = float(likelihood_scale)
        if not (0.0 < likelihood_scale < math.inf):
            raise ValueError(f"likelihood_scale: expected a positive finite number, got {likelihood_scale}")
        self.transition = transition
        self.observation_model = observation_model
        self.on_degenerate = on_degenerate
        self.likelihood_scale = likelihood_scale
        self._log_belief: torch.Tensor | None = None
        self._log_prior: torch.Tensor | None = None
        self.last_degenerate: torch.Tensor | None = None

    @property
    def num_actions(self) -> int:
        return getattr(self.transition, "num_actions", 4)

    def reset(self, image, prior=None) -> HistogramFilter:
        """Start on images ``(B, H, W)``; uniform ``1 / (H W)`` prior unless ``prior`` ``(B, H, W)`` is given."""
        image = self._begin_episode(image)
        b, h, w = image.shape
        if prior is None:
            self._log_prior = torch.full((b, h, w), -math.log(h * w), dtype=image.dtype, device=image.device)
        else:
            self._log_prior = check_prior(prior, image)
        self._log_belief = self._log_prior.clone()
        self.last_degenerate = torch.zeros(b, dtype=torch.bool, device=image.device)
        return self

    def reset_rows(self, rows, image, prior=None) -> HistogramFilter:
        """Restart only filters ``rows`` on ``image[rows]``; the other filters keep their beliefs bit for bit.

        Args:
            rows: indices of the filters to restart.
            image: ``(B, H, W)`` for the whole batch (the continuing rows' images must be the ones they
                were reset with; only ``image[rows]`` is encoded).
            prior: ``(B, H, W)`` (only ``prior[rows]`` is used) or None for uniform.

        A vector environment whose episodes end at different times needs this. Only the new rows'
        images are encoded; their encodings are written into the batch's (tensors, and tuples or dicts
        of tensors, with the batch as the leading dimension).
        """
        self._require_reset()
        image = check_image(image, batch=self.batch_size)
        if tuple(image.shape[1:]) != self.grid_shape:
            raise ValueError(f"image: expected grid {self.grid_shape}, got {tuple(image.shape[1:])}")
        idx = torch.as_tensor(sorted({int(r) for r in rows}), dtype=torch.long, device=image.device)
        if idx.numel() == 0:
            return self
        if idx.min() < 0 or idx.max() >= self.batch_size:
            raise ValueError(f"rows: expected indices in 0..{self.batch_size - 1}, got {idx.tolist()}")
        new_prior = (
            torch.full_like(image[idx], -math.log(image.shape[1] * image.shape[2]))
            if prior is None
            else check_prior(check_image(prior, batch=self.batch_size, name="prior")[idx], image[idx])
        )
        encode = getattr(self.observation_model, "encode_image", None)
        if callable(encode):
            self.image_encoding = _scatter_rows(self.image_encoding, encode(image[idx]), idx)
        else:
            self.image_encoding = image
        self.image = image
        self._log_prior = self._log_prior.clone()
        self._log_prior[idx] = new_prior.to(self._log_prior.dtype)
        self._log_belief = self._log_belief.clone()
        self._log_belief[idx] = self._log_prior[idx]
        self.last_degenerate = self.last_degenerate.clone()
        self.last_degenerate[idx] = False
        return self

    def predict(self, action) -> HistogramFilter:
        """``log bel' = log f_T(bel, a)``."""
        action = self._check_action(action)
        predicted = self.transition(self._log_belief, action)
        # A motion model is a stochastic matrix: renormalising only removes float rounding drift.
        self._log_belief, _ = normalise_log(predicted)
        return self

    def update(self, observation: Any, action) -> HistogramFilter:
        """``log bel = beta log f_O(o, a, I) + log bel' - logsumexp(beta log f_O + log bel')``."""
        loglik = self._log_likelihood(observation, action).to(self._log_belief.dtype)
        if self.likelihood_scale != 1.0:
            loglik = loglik * self.likelihood_scale
        posterior, log_z = normalise_log(loglik + self._log_belief)
        bad = ~torch.isfinite(log_z)
        self.last_degenerate = bad
        if bad.any():
            if self.on_degenerate == "raise":
                raise DegenerateLikelihoodError(bad.nonzero().flatten().tolist())
            posterior = torch.where(bad[:, None, None], self._log_prior, posterior)
        self._log_belief = posterior
        return self

    @property
    def log_belief(self) -> torch.Tensor:
        self._require_reset()
        return self._log_belief

    def set_log_belief(self, log_belief: torch.Tensor) -> None:
        """Replace the belief (e.g. restoring a saved state); it is validated and renormalised."""
        self._require_reset()
        if log_belief.shape != self._log_belief.shape:
            raise ValueError(
                f"log_belief: expected shape {tuple(self._log_belief.shape)}, got {tuple(log_belief.shape)}"
            )
        if torch.isnan(log_belief).any() or (log_belief == math.inf).any():
            raise ValueError("log_belief: expected finite values or -inf, found NaN or +inf")
        normed, log_z = normalise_log(log_belief.to(self._log_belief))
        if not torch.isfinite(log_z).all():
            raise ValueError("log_belief: a filter has zero total probability")
        self._log_belief = normed

    def to(self, device) -> HistogramFilter:
        """Move the models (and any current state) to ``device``."""
        for m in (self.transition, self.observation_model):
            if isinstance(m, torch.nn.Module):
                m.to(device)
        if self._log_belief is not None:
            self._log_belief = self._log_belief.to(device)
            self._log_prior = self._log_prior.to(device)
            self.image = self.image.to(device)
            self.image_encoding = encode_for(self.observation_model, self.image)
        return self

    def save_pretrained(self, path, metadata: dict | None = None):
        """Write ``config.json`` + ``model.safetensors`` to directory ``path`` (see :mod:`tactile_bayes.pretrained`)."""
        from .pretrained import save_pretrained

        return save_pretrained(self, path, metadata)

    @classmethod
    def from_pretrained(cls, path) -> HistogramFilter:
        """Rebuild a filter written by :meth:`save_pretrained`; never unpickles anything."""
        from .pretrained import from_pretrained

        return from_pretrained(path, kind="filter")

    def __repr__(self) -> str:
        return (
            f"HistogramFilter(transition={type(self.transition).__name__}, "
            f"observation_model={type(self.observation_model).__name__}, on_degenerate={self.on_degenerate!r})"
        )


def _scatter_rows(old, new, idx: torch.Tensor):
    """``old`` with its batch rows ``idx`` replaced by ``new``, through tensors, (named) tuples, lists, dicts."""
    if isinstance(old, torch.Tensor):
        out = old.clone()
        out[idx] = new.to(out.dtype)
        return out
    if isinstance(old, tuple) and hasattr(old, "_fields"):
        return type(old)(*(_scatter_rows(o, n, idx) for o, n in zip(old, new, strict=True)))
    if isinstance(old, tuple | list):
        return type(old)(_scatter_rows(o, n, idx) for o, n in zip(old, new, strict=True))
    if isinstance(old, dict):
        return {k: _scatter_rows(old[k], new[k], idx) for k in old}
    if old == new:  # shared, non-batched parts (e.g. a grid shape)
        return old
    raise TypeError(
        f"reset_rows: cannot merge an image encoding of type {type(old).__name__}; "
        "use reset() on the whole batch instead"
    )


__all__ = ["HistogramFilter", "KernelTransition"]
