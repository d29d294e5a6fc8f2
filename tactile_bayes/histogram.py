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

from .base import EXP_FLOOR, DegenerateLikelihoodError, Filter, check_prior, encode_for, normalise_log
from .checks import as_tensor, check_image, check_log_likelihood
from .pretrained_format import load_filter, save_filter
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
            (default 1: the exact Bayes filter); see :attr:`Filter.likelihood_scale`. It is saved with
            the filter.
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
        self.likelihood_scale = likelihood_scale
        self.transition = transition
        self.observation_model = observation_model
        self.on_degenerate = on_degenerate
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
            # Without a graph to keep, the new rows are written into the encoding the filter owns: a copy
            # of a (B, d, H*W) encoding per reset cost more than a vector env's belief update (BENCHMARKS.md).
            in_place = not torch.is_grad_enabled()
            self.image_encoding = _scatter_rows(self.image_encoding, encode(image[idx]), idx, in_place)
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
        # A motion model is a stochastic matrix: renormalising only removes float rounding drift.
        predicted = self._predict(self._log_belief, action)
        self._log_belief = self._normalised(predicted, predicted, None)
        return self

    def update(self, observation: Any, action) -> HistogramFilter:
        """``log bel = beta log f_O(o, a, I) + log bel' - logsumexp(beta log f_O + log bel')``."""
        action = self._check_action(action)
        loglik = self._likelihood(observation, action)
        self._log_belief = self._posterior(self._log_belief, loglik, action)
        return self

    def step(self, observation: Any, action) -> HistogramFilter:
        """:meth:`predict` then :meth:`update`, fused: the prediction is not renormalised on its own (the
        update's normalisation is invariant to it), so a step is one shift and one normalisation."""
        action = self._check_action(action)
        loglik = self._likelihood(observation, action)
        self._log_belief = self._posterior(self._predict(self._log_belief, action), loglik, action)
        return self

    def step_moves(self, observations: Any, actions, *, active=None) -> HistogramFilter:
        """``M`` successive :meth:`step` calls, one per move, with the likelihoods of all ``M`` moves in
        one observation-model call where the model offers it.

        Args:
            observations: ``(B, M, ...)``, move ``m``'s observation at ``[:, m]``.
            actions: ``(B, M)`` integer moves.
            active: ``(B,)`` bool, or None for every filter. A filter with ``active[i]`` False is left
                exactly as it was (its belief bit for bit, ``last_degenerate[i]`` False), whatever its
                observations and actions hold: a finished or idle row of a vector environment.

        A model with ``log_likelihood(observations (B, M, ...), actions (B, M), encoding) -> (B, M, H, W)``
        (the learned models) is called once for the ``B M`` readings, unless it sets
        ``batch_moves = False`` (the U-Net model, whose decoder is faster one move at a time); any other
        model once per move. The beliefs equal ``M`` calls of :meth:`step` up to float rounding;
        :attr:`last_degenerate` is the last move's, as after those calls. The active filters' beliefs do
        not depend on the inactive ones (the whole batch is computed, then masked).
        """
        self._require_reset()
        acts = self._check_moves(actions)
        mask = self._check_active(active)
        m = acts.shape[1]
        batched = getattr(self.observation_model, "log_likelihood", None)
        logliks = None
        if callable(batched) and m > 1 and getattr(self.observation_model, "batch_moves", True):
            logliks = batched(observations, acts, self.image_encoding)
            self._check_loglik_shape(logliks, (self.batch_size, m, *self.grid_shape))
        else:
            logliks = [self._likelihood(observations[:, k], acts[:, k]) for k in range(m)]
        start = self._log_belief
        try:
            # Every op of the fast path is row by row, so the inactive rows' likelihoods are left as they
            # are there (their results are dropped below) and only the active rows' normalisers are tested.
            if logliks[0].dtype == start.dtype and self._fast_moves(start, logliks, acts, mask):
                return self
            if mask is not None:
                # an inactive row's reading is no evidence: a flat likelihood there cannot fail a check
                if isinstance(logliks, list):
                    logliks = [torch.where(mask[:, None, None], ll, 0.0) for ll in logliks]
                else:
                    logliks = torch.where(mask[:, None, None, None], logliks, 0.0)
            # a non-finite normaliser somewhere (or a dtype to convert): replay move by move with every
            # check, which raises or resets exactly as M calls of step() do
            lb = start
            for k in range(m):
                a = acts[:, k]
                try:
                    lb = self._posterior(
                        self._predict(lb, a), logliks[k] if isinstance(logliks, list) else logliks[:, k], a
                    )
                finally:
                    self._log_belief = lb
            return self
        finally:
            if mask is not None:
                self._log_belief = torch.where(mask[:, None, None], self._log_belief, start)
                self.last_degenerate = self.last_degenerate & mask

    def _fast_moves(self, start: torch.Tensor, logliks, acts: torch.Tensor, rows=None) -> bool:
        """The ``M`` moves with one finiteness test for all of them at the end: True (and the belief
        updated) when every normaliser of the filters ``rows`` (a ``(B,)`` bool mask; None: all) was
        finite, else False with the belief left at ``start``."""
        b, h, w = start.shape
        m = acts.shape[1]
        maps = None
        if isinstance(self.transition, KernelTransition):
            maps = self.transition.move_maps(acts, h, w, start.device, start.dtype)
        beta = self.likelihood_scale
        lb, norms = start, []
        for k in range(m):
            a = acts[:, k]
            pred = self.transition.predict_log(lb, a, maps[k]) if maps is not None else self._predict(lb, a)
            loglik = logliks[k] if isinstance(logliks, list) else logliks[:, k]
            joint = (pred + loglik if beta == 1.0 else pred.add(loglik, alpha=beta)).reshape(b, -1)
            peak = joint.amax(dim=1, keepdim=True)
            shifted = joint - peak
            log_z = shifted.clamp(min=EXP_FLOOR).exp().sum(dim=1, keepdim=True).log()
            norms.append(log_z + peak)
            lb = (shifted - log_z).view(b, h, w)
        norm = torch.cat(norms, dim=1).detach()  # (B, M)
        if not math.isfinite(float((norm if rows is None else norm[rows]).sum())):
            return False
        self._log_belief = lb
        self.last_degenerate = torch.zeros(b, dtype=torch.bool, device=start.device)
        return True

    # -- the fused mathematics (inputs validated by the public methods above) --------------------------
    def _check_moves(self, actions) -> torch.Tensor:
        a = as_tensor(actions, "actions", device=self.image.device)
        if a.dtype == torch.bool or torch.is_floating_point(a) or torch.is_complex(a):
            raise TypeError(
                f"actions: expected an integer (Long) tensor of shape (B, M), got dtype {a.dtype}"
            )
        if a.dim() != 2 or a.shape[0] != self.batch_size:
            raise ValueError(f"actions: expected shape (B, M) with B={self.batch_size}, got {tuple(a.shape)}")
        if a.numel() and (a.min() < 0 or a.max() >= self.num_actions):
            raise ValueError(
                f"actions: expected values in 0..{self.num_actions - 1} (NORTH, SOUTH, EAST, WEST), "
                f"got {a.flatten().tolist()[:16]}"
            )
        return a.long()

    def _predict(self, log_belief: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        fast = getattr(self.transition, "predict_log", None)
        if isinstance(self.transition, KernelTransition) and callable(fast):
            return fast(log_belief, action)
        predicted = self.transition(log_belief, action)
        if not isinstance(predicted, torch.Tensor) or tuple(predicted.shape) != tuple(log_belief.shape):
            got = tuple(predicted.shape) if isinstance(predicted, torch.Tensor) else type(predicted).__name__
            raise ValueError(
                f"transition {type(self.transition).__name__}: expected a predicted log-belief of shape "
                f"{tuple(log_belief.shape)} (B, H, W) like its input, got {got}"
            )
        if not torch.is_floating_point(predicted):
            raise TypeError(f"transition: expected a floating-point log-belief, got dtype {predicted.dtype}")
        return predicted.to(log_belief.dtype)

    def _likelihood(self, observation: Any, action: torch.Tensor) -> torch.Tensor:
        loglik = self.observation_model(observation, action, self.image_encoding)
        self._check_loglik_shape(loglik, (self.batch_size, *self.grid_shape))
        return loglik

    @staticmethod
    def _check_loglik_shape(loglik, shape: tuple) -> None:
        if not isinstance(loglik, torch.Tensor):
            raise TypeError(f"observation model must return a torch.Tensor, got {type(loglik).__name__}")
        if not torch.is_floating_point(loglik):
            raise TypeError(f"log-likelihood: expected a floating-point tensor, got dtype {loglik.dtype}")
        if tuple(loglik.shape) != shape:
            raise ValueError(f"log-likelihood: expected shape {shape}, got {tuple(loglik.shape)}")

    def _posterior(self, predicted: torch.Tensor, loglik: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``beta loglik + predicted``, normalised. NaN or +inf from either model and a degenerate update
        all make the ``(B,)`` normaliser non-finite, so one test of it stands for every per-cell check."""
        if loglik.dtype != predicted.dtype:
            loglik = loglik.to(predicted.dtype)
        beta = self.likelihood_scale
        joint = predicted + loglik if beta == 1.0 else predicted.add(loglik, alpha=beta)
        return self._normalised(joint, predicted, loglik)

    def _normalised(self, log_p: torch.Tensor, predicted: torch.Tensor, loglik) -> torch.Tensor:
        b = log_p.shape[0]
        flat = log_p.reshape(b, -1)
        peak = flat.amax(dim=1, keepdim=True)
        shifted = flat - peak
        # every shifted value is <= 0 with a 0 among them, so the sum cannot overflow; the clamp keeps exp
        # off its slow path for -inf and sub-normal results (it adds < 1e-34 to a sum >= 1)
        log_z = shifted.clamp(min=EXP_FLOOR).exp().sum(dim=1, keepdim=True).log()
        out = (shifted - log_z).view_as(log_p)
        log_norm = log_z + peak
        # one reduction to a Python float finds any non-finite row (NaN or inf propagates through the sum);
        # the per-row mask is only built when there is one
        if math.isfinite(float(log_norm.detach().sum())):
            self.last_degenerate = torch.zeros(b, dtype=torch.bool, device=log_p.device)
            return out
        bad = ~torch.isfinite(log_norm.view(b))
        self.last_degenerate = bad
        return self._handle_bad(out, bad, predicted, loglik)

    def _handle_bad(
        self, out: torch.Tensor, bad: torch.Tensor, predicted: torch.Tensor, loglik
    ) -> torch.Tensor:
        """A non-finite normaliser: name the input that was invalid, else handle a degenerate update."""
        invalid = torch.isnan(predicted) | (predicted == math.inf)
        if invalid.any():
            raise ValueError(
                f"transition {type(self.transition).__name__}: returned NaN or +inf at (filter, row, col) = "
                f"{tuple(invalid.nonzero()[0].tolist())}; expected a log-belief of finite values or -inf"
            )
        rows = bad.nonzero().flatten().tolist()
        if loglik is None:
            raise ValueError(
                f"transition {type(self.transition).__name__}: the predicted belief of filter(s) {rows} has "
                "zero total probability; a motion model must conserve probability mass"
            )
        check_log_likelihood(loglik, tuple(loglik.shape))
        if self.on_degenerate == "raise":
            raise DegenerateLikelihoodError(rows)
        return torch.where(bad[:, None, None], self._log_prior, out)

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
        """Write ``config.json`` + ``model.safetensors`` to directory ``path`` (see
        :mod:`tactile_bayes.pretrained_format`)."""
        return save_filter(self, path, metadata)

    @classmethod
    def from_pretrained(cls, path, *, trainable: bool = False, **overrides) -> HistogramFilter:
        """Rebuild a filter written by :meth:`save_pretrained` (as ``cls``); never unpickles anything.
        ``trainable`` and the overrides (``on_degenerate``, ``likelihood_scale``) are those of
        :func:`tactile_bayes.from_pretrained`."""
        return load_filter(path, cls, trainable=trainable, **overrides)

    def __repr__(self) -> str:
        return (
            f"HistogramFilter(transition={type(self.transition).__name__}, "
            f"observation_model={type(self.observation_model).__name__}, on_degenerate={self.on_degenerate!r})"
        )


def _scatter_rows(old, new, idx: torch.Tensor, in_place: bool = False):
    """``old`` with its batch rows ``idx`` replaced by ``new``, through tensors, (named) tuples, lists, dicts.

    ``in_place``: write into ``old``'s tensors (those that need no gradient) instead of copies of them."""
    if isinstance(old, torch.Tensor):
        if in_place and old.is_contiguous() and not old.requires_grad and not new.requires_grad:
            return old.index_copy_(0, idx, new.to(old.dtype))
        out = old.clone()
        out[idx] = new.to(out.dtype)
        return out
    if isinstance(old, tuple) and hasattr(old, "_fields"):
        return type(old)(*(_scatter_rows(o, n, idx, in_place) for o, n in zip(old, new, strict=True)))
    if isinstance(old, tuple | list):
        return type(old)(_scatter_rows(o, n, idx, in_place) for o, n in zip(old, new, strict=True))
    if isinstance(old, dict):
        return {k: _scatter_rows(old[k], new[k], idx, in_place) for k in old}
    if old == new:  # shared, non-batched parts (e.g. a grid shape)
        return old
    raise TypeError(
        f"reset_rows: cannot merge an image encoding of type {type(old).__name__}; "
        "use reset() on the whole batch instead"
    )


__all__ = ["HistogramFilter", "KernelTransition"]
