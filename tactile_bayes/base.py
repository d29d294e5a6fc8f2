"""The one interface every filter in the library shares.

A filter tracks ``B`` independent beliefs over the pixels of an ``H x W`` depth image. Whatever its
internal representation (a histogram, particles, a Gaussian), it renders its belief as a ``(B, H, W)``
grid, so one set of metrics, plots and agents serves them all.

Observation models are any module or callable ``(observation, action, image) -> (B, H, W)``
log-likelihood. A model that also defines ``encode_image(image)`` has that called once per
``reset``; its result replaces ``image`` as the third argument of every update, so per-episode image
work (a U-Net over the depth image) is never repeated per step.
"""

from __future__ import annotations

import abc
import contextlib
import math
from collections.abc import Callable, Iterator
from typing import Any, Protocol, runtime_checkable

import torch

from .checks import as_tensor, check_action, check_image, check_log_likelihood


@runtime_checkable
class ObservationModel(Protocol):
    """``f_O(o_t, a_t, I)``: log p(o_t | s_t, a_t, I) for every pixel s_t, shape ``(B, H, W)``."""

    def __call__(self, observation: Any, action: torch.Tensor, image: Any) -> torch.Tensor: ...


def encode_for(observation_model: Callable, image: torch.Tensor) -> Any:
    """What the observation model receives as its image argument for a whole episode."""
    encode = getattr(observation_model, "encode_image", None)
    return encode(image) if callable(encode) else image


class DegenerateLikelihoodError(ValueError):
    """An update whose likelihood gives zero probability to every cell the belief allows."""

    def __init__(self, indices: list[int]):
        self.indices = indices
        super().__init__(
            f"filter(s) {indices}: the likelihood is -inf (probability 0) at every cell with nonzero "
            "predicted belief, so the posterior is undefined. Check the observation model, or build the "
            "filter with on_degenerate='reset' to restart such filters from their prior."
        )


class Filter(abc.ABC):
    """Shared interface: ``reset / predict / update / step / belief / log_belief / map_estimate / entropy``.

    Subclasses implement :meth:`reset`, :meth:`predict`, :meth:`update` and :attr:`log_belief`.
    """

    observation_model: Callable
    image: torch.Tensor | None = None
    image_encoding: Any = None
    _given_loglik: torch.Tensor | None = None
    _likelihood_scale: float = 1.0
    #: True where ``step_moves(..., active=mask)`` leaves the rows outside ``mask`` exactly as they were
    #: (state and random stream of the other rows as in the unmasked step); the environments read it.
    supports_active: bool = False
    # the rows a masked step_moves is stepping ((B,) bool), None outside one
    _row_mask: torch.Tensor | None = None

    # -- to implement ---------------------------------------------------------------------------
    @abc.abstractmethod
    def reset(self, image: torch.Tensor, prior: torch.Tensor | None = None) -> Filter:
        """Start ``B`` beliefs on images ``(B, H, W)``; ``prior`` ``(B, H, W)`` or uniform."""

    @abc.abstractmethod
    def predict(self, action: torch.Tensor) -> Filter:
        """Motion update with ``action`` ``(B,)`` in 0..3."""

    @abc.abstractmethod
    def update(self, observation: Any, action: torch.Tensor) -> Filter:
        """Measurement update with ``observation`` taken after moving with ``action``."""

    @property
    @abc.abstractmethod
    def log_belief(self) -> torch.Tensor:
        """``(B, H, W)`` log-probabilities rendered on the pixel grid (``-inf`` where the probability is 0)."""

    # -- shared -----------------------------------------------------------------------------------
    @property
    def likelihood_scale(self) -> float:
        """``beta`` of the tempered update ``bel_t = eta * f_O^beta * f_T(bel_{t-1})``, the power applied to
        the likelihood (``beta * log f_O``); 1 (the default) is the exact Bayes filter. A learned f_O is
        fitted to single moves, and successive readings along a path are not independent given the
        pixel, so the product of 160 of them is overconfident; ``beta < 1`` fitted on held-out walks
        (``analysis.calibrate_filter``) corrects that. Give a comparator the histogram filter's value to
        compare belief representations under one likelihood."""
        return self._likelihood_scale

    @likelihood_scale.setter
    def likelihood_scale(self, value: float) -> None:
        try:
            value = float(value)
        except (TypeError, ValueError) as err:
            raise TypeError(f"likelihood_scale: expected a positive finite number, got {value!r}") from err
        if not (0.0 < value < math.inf):
            raise ValueError(f"likelihood_scale: expected a positive finite number, got {value}")
        self._likelihood_scale = value

    def step(self, observation: Any, action: torch.Tensor) -> Filter:
        """``bel_t = eta * f_O(o_t, a_t, I) * f_T(bel_{t-1}, a_t)``: :meth:`predict` then :meth:`update`."""
        self.predict(action)
        return self.update(observation, action)

    def step_moves(self, observations: Any, actions, *, active=None) -> Filter:
        """``M`` successive :meth:`step` calls: ``observations`` ``(B, M, ...)``, ``actions`` ``(B, M)``.

        An observation model with ``log_likelihood(observations (B, M, ...), actions (B, M), encoding)
        -> (B, M, H, W)`` (the learned models) is called once for all ``B M`` readings, unless it sets
        ``batch_moves = False``; each move's map then goes through the filter's own :meth:`update`,
        validated as a model's output is.

        ``active`` ``(B,)`` bool asks to leave the rows where it is False exactly as they are, whatever
        their observations and actions hold. A filter with :attr:`supports_active` does so: the whole
        batch is computed as the unmasked step computes it with zero readings and move 0 in those rows
        (so the other rows' results, random draws included, are the same to the bit), nothing there
        can raise (a map with NaN or +inf is made flat, a degenerate one is not an error), and their
        state is then restored or was never touched. One without it (this default) accepts only None
        or all True and raises ``TypeError`` otherwise."""
        self._require_reset()
        mask = self._check_active(active)
        if mask is not None and not self.supports_active:
            raise TypeError(
                f"{type(self).__name__}.step_moves: cannot leave some rows untouched (active has False "
                "entries); step the active rows' sub-batch, or use a filter with supports_active"
            )
        if not isinstance(actions, torch.Tensor) or actions.dim() != 2 or actions.shape[0] != self.batch_size:
            raise ValueError(
                f"actions: expected a (B, M) integer tensor with B={self.batch_size}, one move per column, got "
                f"{tuple(actions.shape) if isinstance(actions, torch.Tensor) else type(actions).__name__}"
            )
        if mask is None:
            return self._run_moves(observations, actions)
        rows = mask.to(actions.device)[:, None]
        actions = torch.where(rows, actions, torch.zeros_like(actions))
        if isinstance(observations, torch.Tensor):
            # a finished row's reading may be anything (NaN included): the model sees a zero one instead
            keep = mask.to(observations.device).view(-1, *([1] * (observations.dim() - 1)))
            observations = torch.where(keep, observations, torch.zeros_like(observations))
        snapshot = self._snapshot_rows()
        self._row_mask = mask
        try:
            return self._run_moves(observations, actions)
        finally:
            self._row_mask = None
            self._restore_rows(snapshot, mask)

    def _run_moves(self, observations: Any, actions: torch.Tensor) -> Filter:
        m = actions.shape[1]
        batched = getattr(self.observation_model, "log_likelihood", None)
        logliks = None
        if callable(batched) and m > 1 and getattr(self.observation_model, "batch_moves", True):
            for k in range(m):
                self._check_action(actions[:, k])
            logliks = batched(observations, actions, self.image_encoding)
        try:
            for k in range(m):
                self._given_loglik = None if logliks is None else logliks[:, k]
                self.step(observations[:, k], actions[:, k])
        finally:
            self._given_loglik = None
        return self

    def _check_active(self, active) -> torch.Tensor | None:
        """``active`` as a ``(B,)`` bool tensor on the filter's device, or None when every row is active."""
        if active is None:
            return None
        a = as_tensor(active, "active", device=self.image.device)
        if a.dtype != torch.bool:
            raise TypeError(f"active: expected a bool tensor of shape (B,), got dtype {a.dtype}")
        if tuple(a.shape) != (self.batch_size,):
            raise ValueError(f"active: expected shape (B,) = ({self.batch_size},), got {tuple(a.shape)}")
        return None if bool(a.all()) else a

    def _snapshot_rows(self) -> Any:
        """What :meth:`_restore_rows` needs to put the inactive rows back (a filter with supports_active)."""
        return None

    def _restore_rows(self, snapshot: Any, mask: torch.Tensor) -> None:
        """Give the rows where ``mask`` is False their state of ``snapshot`` back."""
        return None

    def _mask_log_likelihood(self, loglik):
        """During a masked :meth:`step_moves`, an inactive row's map (the model's answer to a zero reading,
        what the whole-batch step has always computed there) is kept where it is a valid map, so the
        computation is the unmasked one to the bit; one holding NaN or +inf is made flat (0 everywhere)
        so that nothing in an inactive row can fail a check."""
        mask = self._row_mask
        if mask is None or not isinstance(loglik, torch.Tensor) or loglik.dim() < 1:
            return loglik
        if loglik.shape[0] != mask.shape[0] or not loglik.is_floating_point():
            return loglik  # the check that follows names what is wrong
        valid = (loglik < math.inf).flatten(1).all(dim=1)  # NaN < inf is False too
        keep = (mask.to(loglik.device) | valid).view(-1, *([1] * (loglik.dim() - 1)))
        return torch.where(keep, loglik, torch.zeros_like(loglik))

    @property
    def batch_size(self) -> int:
        self._require_reset()
        return self.image.shape[0]

    @property
    def grid_shape(self) -> tuple[int, int]:
        self._require_reset()
        return tuple(self.image.shape[1:])

    @property
    def belief(self) -> torch.Tensor:
        """``(B, H, W)`` probabilities, each filter's summing to 1; always finite."""
        return exp_flush(self.log_belief)

    def map_estimate(self) -> torch.Tensor:
        """``(B, 2)`` long: the ``(row, col)`` of the most probable cell (first one on ties)."""
        lb = self.log_belief
        flat = lb.flatten(1).argmax(dim=1)
        w = lb.shape[-1]
        return torch.stack([flat // w, flat % w], dim=1)

    def entropy(self) -> torch.Tensor:
        """``(B,)`` Shannon entropy in nats of the gridded belief, ``-sum_s b(s) log b(s)`` (0 log 0 = 0)."""
        lb = self.log_belief
        p = exp_flush(lb)
        return -(p * torch.where(p > 0, lb, torch.zeros_like(lb))).flatten(1).sum(dim=1)

    # -- helpers for subclasses -------------------------------------------------------------------
    def _require_reset(self) -> None:
        if self.image is None:
            raise RuntimeError(f"{type(self).__name__}: call reset(image) before using the filter")

    def _begin_episode(self, image) -> torch.Tensor:
        image = check_image(image)
        self.image = image
        self.image_encoding = encode_for(self.observation_model, image)
        return image

    def _check_action(self, action) -> torch.Tensor:
        self._require_reset()
        return check_action(action, self.batch_size, device=self.image.device)

    def _log_likelihood(self, observation: Any, action: torch.Tensor) -> torch.Tensor:
        """Evaluate the observation model (or take the map :meth:`step_moves` computed for this move),
        validate it and temper it by :attr:`likelihood_scale`: ``beta log f_O``, ``(B, H, W)``."""
        action = self._check_action(action)
        given = getattr(self, "_given_loglik", None)
        loglik = (
            given if given is not None else self.observation_model(observation, action, self.image_encoding)
        )
        loglik = check_log_likelihood(self._mask_log_likelihood(loglik), (self.batch_size, *self.grid_shape))
        beta = self.likelihood_scale
        return loglik if beta == 1.0 else beta * loglik


# Below this, exp underflows float32's normal range (exp(-87.3) = 1.18e-38).
EXP_FLOOR = -87.0


def exp_flush(x: torch.Tensor) -> torch.Tensor:
    """``exp(x)``, with results below float32's smallest normal number flushed to exactly 0.

    Why: torch's vectorised ``exp`` leaves its fast path for arguments that underflow (-inf included):
    measured 6 us for a (8, 64, 64) tensor of ordinary values, 205 us when it is all -inf, 850 us when it
    is all -200. Log-space beliefs are full of such values. Clamping the argument and zeroing those
    entries changes no result by more than 1.2e-38 relative to the largest term it is summed with.
    """
    return torch.where(x < EXP_FLOOR, 0.0, torch.exp(x.clamp(min=EXP_FLOOR)))


def normalise_log(log_p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``log p - logsumexp(log p)`` per filter over the grid, and the log normaliser ``(B,)``.

    The maximum is subtracted first so the normalised values are computed at small magnitude: with
    log-likelihoods in the thousands, a single ``log p - logsumexp`` loses ~1e-5 of mass to float32
    rounding. A filter whose every cell is ``-inf`` has ``logsumexp = -inf`` and is left for the caller to
    handle (its values come back unchanged, not NaN).
    """
    flat = log_p.flatten(1)
    peak = flat.amax(dim=1)
    peak = torch.where(torch.isfinite(peak), peak, torch.zeros_like(peak))
    shifted = log_p - peak[:, None, None]
    # every shifted value is <= 0 with a 0 among them, so the plain sum of exps cannot overflow
    # (and is ~5x faster than torch.logsumexp on these shapes)
    log_z_rel = exp_flush(shifted.flatten(1)).sum(dim=1).log()
    safe = torch.where(torch.isfinite(log_z_rel), log_z_rel, torch.zeros_like(log_z_rel))
    return shifted - safe[:, None, None], log_z_rel + peak


def check_prior(prior, image: torch.Tensor) -> torch.Tensor:
    """A prior ``(B, H, W)`` of nonnegative finite values with positive mass; returned as log-probabilities."""
    from .checks import as_tensor, check_finite, check_float, check_shape

    p = as_tensor(prior, "prior", device=image.device)
    check_float(p, "prior")
    check_shape(p, "prior", tuple(image.shape), f"(B, H, W) = {tuple(image.shape)} like the image")
    check_finite(p, "prior")
    if (p < 0).any():
        raise ValueError("prior: expected nonnegative probabilities, found negative values")
    mass = p.flatten(1).sum(dim=1)
    if (mass <= 0).any():
        raise ValueError(f"prior: filter(s) {(mass <= 0).nonzero().flatten().tolist()} have zero total mass")
    p = p.to(image.dtype) / mass.to(image.dtype)[:, None, None]
    return p.log()


@contextlib.contextmanager
def torch_threads(n: int | None = 1) -> Iterator[None]:
    """Run the enclosed code with ``n`` torch intra-op threads and restore the caller's setting after it
    (``None``: leave it). The environments and the demo step their filters inside ``torch_threads(1)``.

    Why 1: a filter step is a few dozen ops on ``(B, 64, 64)`` tensors, microseconds each; with two threads
    on a busy 2-core machine each op waits for the pool (measured: the demo's updates ran at 18-20/s with
    torch's default of two threads, 292/s with one) and the spinning pool takes the cores the MuJoCo
    rollout threads need. Only ``torch.set_num_threads`` is touched, never the environment variables.
    """
    if n is None or torch.get_num_threads() == n:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)
