"""Input validation with messages that say what was wrong and what was expected.

Every public entry point validates here, before anything reaches torch kernels, so a user sees
``expected image of shape (B, H, W)`` rather than a broadcasting error ten frames deep.
"""

from __future__ import annotations

import math
import numbers

import numpy as np
import torch

from .actions import NUM_MOVES


def as_tensor(x, name: str, *, dtype: torch.dtype | None = None, device=None) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        t = x
    else:
        try:
            t = torch.as_tensor(x)
        except (TypeError, ValueError, RuntimeError) as err:
            raise TypeError(f"{name}: expected a tensor or array, got {type(x).__name__}") from err
    if device is not None:
        t = t.to(device)
    if dtype is not None:
        t = t.to(dtype)
    return t


def check_float(t: torch.Tensor, name: str) -> None:
    if not torch.is_floating_point(t):
        raise TypeError(f"{name}: expected a floating-point tensor, got dtype {t.dtype}")


def check_shape(t: torch.Tensor, name: str, expected: tuple, description: str) -> None:
    """``expected`` holds ints (exact) or None (any) per dimension."""
    ok = t.dim() == len(expected) and all(e is None or s == e for s, e in zip(t.shape, expected, strict=True))
    if not ok:
        raise ValueError(f"{name}: expected shape {description}, got {tuple(t.shape)}")


def check_finite(t: torch.Tensor, name: str) -> None:
    if not torch.isfinite(t).all():
        bad = (~torch.isfinite(t)).nonzero()[0].tolist()
        raise ValueError(
            f"{name}: expected finite values, found {t[tuple(bad)].item()} at index {tuple(bad)}"
        )


def check_image(image, batch: int | None = None, name: str = "image") -> torch.Tensor:
    """A batch of depth images ``(B, H, W)``, floating point and finite."""
    t = as_tensor(image, name)
    check_float(t, name)
    check_shape(t, name, (batch, None, None), f"(B, H, W){'' if batch is None else f' with B={batch}'}")
    if t.shape[1] < 1 or t.shape[2] < 1 or t.shape[0] < 1:
        raise ValueError(f"{name}: expected non-empty (B, H, W), got {tuple(t.shape)}")
    check_finite(t, name)
    return t


def check_action(action, batch: int, num_actions: int = NUM_MOVES, device=None) -> torch.Tensor:
    """Integer actions ``(B,)`` in ``0 .. num_actions - 1``."""
    t = as_tensor(action, "action", device=device)
    if t.dtype == torch.bool or torch.is_floating_point(t) or torch.is_complex(t):
        raise TypeError(f"action: expected an integer (Long) tensor of shape ({batch},), got dtype {t.dtype}")
    if t.dim() == 0 and batch == 1:
        t = t.reshape(1)
    check_shape(t, "action", (batch,), f"({batch},)")
    if t.numel() and (t.min() < 0 or t.max() >= num_actions):
        raise ValueError(
            f"action: expected values in 0..{num_actions - 1} (NORTH, SOUTH, EAST, WEST), got {t.tolist()}"
        )
    return t.long()


def check_log_likelihood(loglik: torch.Tensor, shape: tuple[int, int, int]) -> torch.Tensor:
    """A log-likelihood map ``(B, H, W)``: -inf is allowed (impossible cells); NaN and +inf are not."""
    if not isinstance(loglik, torch.Tensor):
        raise TypeError(f"observation model must return a torch.Tensor, got {type(loglik).__name__}")
    check_float(loglik, "log-likelihood")
    check_shape(loglik, "log-likelihood", shape, f"(B, H, W) = {shape}")
    if torch.isnan(loglik).any():
        idx = torch.isnan(loglik).nonzero()[0].tolist()
        raise ValueError(f"log-likelihood: NaN at (filter, row, col) = {tuple(idx)}; expected finite or -inf")
    if (loglik == float("inf")).any():
        idx = (loglik == float("inf")).nonzero()[0].tolist()
        raise ValueError(
            f"log-likelihood: +inf at (filter, row, col) = {tuple(idx)}; expected finite or -inf"
        )
    return loglik


ON_DEGENERATE = ("raise", "reset")


def check_on_degenerate(value, name: str = "on_degenerate") -> str:
    """``"raise"`` or ``"reset"`` (what a histogram filter does when an update rules out every cell)."""
    if not isinstance(value, str) or value not in ON_DEGENERATE:
        raise ValueError(f"{name}: expected 'raise' or 'reset', got {value!r}")
    return value


def check_likelihood_scale(value, name: str = "likelihood_scale") -> float:
    """The likelihood temperature ``beta``: a positive finite number (a bool or a string is refused)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        if not (isinstance(value, torch.Tensor) and value.numel() == 1 and torch.is_floating_point(value)):
            raise ValueError(f"{name}: expected a positive finite number, got {value!r}")
    v = float(value)
    if not (0.0 < v < math.inf):
        raise ValueError(f"{name}: expected a positive finite number, got {v}")
    return v


def check_int(value, name: str, lo: int, hi: int | None = None) -> int:
    """An integer in ``[lo, hi]`` (``hi=None``: no upper bound); bools are refused."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name}: expected an integer, got {type(value).__name__}")
    value = int(value)
    if value < lo or (hi is not None and value > hi):
        raise ValueError(
            f"{name}: expected an integer in [{lo}, {hi}], got {value}"
            if hi is not None
            else f"{name}: expected an integer >= {lo}, got {value}"
        )
    return value


def check_prob(value, name: str) -> float:
    """A probability: a real number in ``[0, 1]``."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise TypeError(f"{name}: expected a number in [0, 1], got {type(value).__name__}")
    value = float(value)
    if not (0.0 <= value <= 1.0):
        raise ValueError(f"{name}: expected a probability in [0, 1], got {value}")
    return value


def check_sigma(value, name: str) -> float:
    """A standard deviation: a finite real number ``>= 0``."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise TypeError(f"{name}: expected a standard deviation >= 0, got {type(value).__name__}")
    value = float(value)
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(f"{name}: expected a finite standard deviation >= 0, got {value}")
    return value
