"""Metrics on gridded beliefs, shared by every filter (all take ``(B, H, W)`` beliefs).

``true_pixel`` is always ``(B, 2)`` integer ``(row, col)``.
"""

from __future__ import annotations

import torch

from .checks import as_tensor, check_shape

DEFAULT_LEVELS = (0.5, 0.9, 0.95)


def _pixels(true_pixel, b: int, hw: tuple[int, int], name="true_pixel") -> torch.Tensor:
    t = as_tensor(true_pixel, name)
    if torch.is_floating_point(t):
        raise TypeError(f"{name}: expected integer (row, col) pixels, got dtype {t.dtype}")
    check_shape(t, name, (b, 2), f"({b}, 2)")
    h, w = hw
    if (t[:, 0] < 0).any() or (t[:, 0] >= h).any() or (t[:, 1] < 0).any() or (t[:, 1] >= w).any():
        raise ValueError(f"{name}: expected pixels inside the {h}x{w} grid, got {t.tolist()}")
    return t.long()


def _grid(belief, name="belief") -> torch.Tensor:
    t = as_tensor(belief, name)
    check_shape(t, name, (None, None, None), "(B, H, W)")
    if torch.is_floating_point(t) and torch.isnan(t).any():
        # a NaN belief has no argmax, entropy or NLL: every metric of it would be a silent wrong number
        b = torch.isnan(t).flatten(1).any(dim=1).nonzero().flatten().tolist()
        raise ValueError(f"{name}: NaN in filter(s) {b[:16]}; expected probabilities (log-probabilities: -inf allowed)")
    return t


def map_estimate(belief) -> torch.Tensor:
    """``(B, 2)``: argmax cell (row, col) of each belief."""
    b = _grid(belief)
    flat = b.flatten(1).argmax(dim=1)
    return torch.stack([flat // b.shape[-1], flat % b.shape[-1]], dim=1)


def l1_error(estimate, true_pixel) -> torch.Tensor:
    """``(B,)`` Manhattan distance ``|r - r*| + |c - c*|`` in pixels between estimate and truth."""
    est = as_tensor(estimate, "estimate").long()
    tru = as_tensor(true_pixel, "true_pixel").long()
    check_shape(est, "estimate", (None, 2), "(B, 2)")
    check_shape(tru, "true_pixel", (est.shape[0], 2), f"({est.shape[0]}, 2)")
    return (est - tru).abs().sum(dim=1)


def success(estimate, true_pixel, epsilon: int = 1) -> torch.Tensor:
    """``(B,)`` bool: ``|s - s_hat|_1 <= epsilon`` (the paper's reward: epsilon 1 localisation, 3 navigation)."""
    return l1_error(estimate, true_pixel) <= epsilon


def nll(log_belief, true_pixel, max_nll: float = 50.0) -> torch.Tensor:
    """``(B,)`` negative log-belief of the true cell, ``-log b(s*)``, in nats.

    Capped at ``max_nll`` (default 50 nats, a probability of 2e-22) so a filter that rules out the truth
    gets a large finite penalty instead of an ``inf`` that would swallow every mean it enters.
    """
    lb = _grid(log_belief, "log_belief")
    t = _pixels(true_pixel, lb.shape[0], tuple(lb.shape[1:]))
    val = -lb[torch.arange(lb.shape[0]), t[:, 0], t[:, 1]]
    return val.clamp(max=max_nll)


def entropy(belief) -> torch.Tensor:
    """``(B,)`` Shannon entropy in nats, ``-sum_s b(s) log b(s)``, with ``0 log 0 = 0``."""
    p = _grid(belief).flatten(1)
    return -(p * torch.where(p > 0, p.log(), torch.zeros_like(p))).sum(dim=1)


def credible_mass_of_truth(belief, true_pixel) -> torch.Tensor:
    """``(B,)`` total mass of the cells strictly more probable than the true cell.

    The true cell lies in the level-``q`` highest-density credible region (the smallest set of most
    probable cells holding mass ``q``) exactly when this is ``< q``.
    """
    p = _grid(belief)
    t = _pixels(true_pixel, p.shape[0], tuple(p.shape[1:]))
    flat = p.flatten(1)
    p_true = p[torch.arange(p.shape[0]), t[:, 0], t[:, 1]]
    return (flat * (flat > p_true[:, None])).sum(dim=1)


def calibration(belief, true_pixel, levels=DEFAULT_LEVELS) -> dict[float, torch.Tensor]:
    """For each level q, a ``(B,)`` bool: is the true cell inside the q highest-density credible region?

    For a calibrated filter the mean over episodes is q (a frequentist check of the posterior).
    """
    above = credible_mass_of_truth(belief, true_pixel)
    return {float(q): above < q for q in levels}


def summarise(belief, log_belief, true_pixel, epsilon: int = 1, levels=DEFAULT_LEVELS) -> dict[str, float]:
    """Means over the batch of every metric, as plain floats (what evaluation scripts write to JSON)."""
    est = map_estimate(belief)
    out = {
        "success": success(est, true_pixel, epsilon).float().mean().item(),
        "l1_error": l1_error(est, true_pixel).float().mean().item(),
        "nll": nll(log_belief, true_pixel).mean().item(),
        "entropy": entropy(belief).mean().item(),
    }
    for q, inside in calibration(belief, true_pixel, levels).items():
        out[f"coverage@{q:g}"] = inside.float().mean().item()
    return out
