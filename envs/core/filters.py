"""The belief filters the environments run, looked up by name.

An environment calls ``filter.reset(depth (B, H, W))`` at the start of an episode and, after every
one-pixel move, ``filter.step(reading (B, tau, 2) float32, commanded direction (B,) long)``. The
``filter=`` argument of every environment is one of:

* a name registered here (``available_filters()``), built by :func:`make_filter`;
* a :class:`tactile_bayes.Filter` object, used as it is. Its batch size is whatever the environment
  resets it with: 1 for a single environment, ``num_envs`` for ``envs.make_vec``. Do not share one
  filter object between several environments;
* a callable ``factory(batch_size) -> Filter``.

A registered entry is a factory ``(batch_size, transition_noise, env_info) -> Filter``, where
``env_info`` is the environment's ``filter_env_info()`` (image size, tau, camera matrices, depth
mapping, finger geometry; the drawer's says ``task="drawer"``). With ``filter=None`` an environment
takes the first registered name of its task's preference that fits its settings: the shipped learned
filter of the task ("tabletop", "drawer"), else "uniform" (an exact motion model with a tactile model
that carries no information).

:func:`step_beliefs` and :func:`reset_rows` are how the environments step and restart some rows of a
batched filter while the other rows keep their beliefs.
"""

from __future__ import annotations

import contextlib
import inspect
import warnings
from collections.abc import Callable, Iterator
from typing import Any

import torch

from tactile_bayes import Filter, HistogramFilter, KernelTransition, ShiftTransition, UniformObservation
from tactile_bayes.base import torch_threads
from tactile_bayes.transitions import BOUNDARIES

FilterFactory = Callable[..., Filter]
# torch intra-op threads while the environments run their filter (None: leave torch's setting). A
# belief update is a handful of ops on (B, 64, 64) tensors; with 2 threads on a loaded 2-core machine
# each op waits ~1 ms for the pool (measured: exp of a (1, 64, 64) tensor 0.8 ms with 2 threads,
# 1.6 us with 1) and the spinning pool steals the cores from the MuJoCo rollout threads.
FILTER_THREADS: int | None = 1
_REGISTRY: dict[str, FilterFactory] = {}
DEFAULT_PREFERENCE = ("tabletop", "uniform")


def register_filter(name: str, factory: FilterFactory, *, overwrite: bool = False) -> None:
    """Register ``factory(batch_size=..., transition_noise=..., env_info=...) -> Filter`` under ``name``."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"register_filter: name must be a non-empty string, got {name!r}")
    if not callable(factory):
        raise TypeError(f"register_filter: factory must be callable, got {type(factory).__name__}")
    if name in _REGISTRY and not overwrite:
        raise ValueError(
            f"register_filter: {name!r} is already registered (pass overwrite=True to replace it)"
        )
    _REGISTRY[name] = factory


def available_filters() -> list[str]:
    return sorted(_REGISTRY)


def default_filter_name(preference: tuple[str, ...] = DEFAULT_PREFERENCE) -> str:
    """The first of ``preference`` (default: the tabletop tasks' :data:`DEFAULT_PREFERENCE`) that is registered."""
    for name in preference:
        if name in _REGISTRY:
            return name
    raise RuntimeError(f"no default filter registered (looked for {preference})")


def make_filter(name: str, *, batch_size: int, transition_noise: float, env_info: dict[str, Any]) -> Filter:
    """Build the registered filter ``name`` for ``batch_size`` environments."""
    if name not in _REGISTRY:
        raise ValueError(f"filter: unknown name {name!r}; registered filters are {available_filters()}")
    filt = _REGISTRY[name](batch_size=batch_size, transition_noise=transition_noise, env_info=env_info)
    if not isinstance(filt, Filter):
        raise TypeError(
            f"filter factory {name!r} returned {type(filt).__name__}, expected a tactile_bayes.Filter"
        )
    return filt


class IncompatibleFilterError(ValueError):
    """A registered filter that cannot serve this environment's settings (e.g. another image size)."""


def resolve_filter(
    spec,
    *,
    batch_size: int,
    transition_noise: float,
    env_info: dict[str, Any],
    preference: tuple[str, ...] = DEFAULT_PREFERENCE,
) -> Filter:
    """The ``filter=`` argument of an environment (None, a name, a Filter, or a factory) as a Filter.

    With None, the first registered name of ``preference`` (the task's) that fits the environment's
    settings is used; one that does not (the shipped learned filter at another image size or tau) is
    skipped with a warning, so a non-default environment still runs, with a weaker default filter.
    """
    if spec is None:
        for name in preference:
            if name not in _REGISTRY:
                continue
            try:
                return make_filter(
                    name, batch_size=batch_size, transition_noise=transition_noise, env_info=env_info
                )
            except IncompatibleFilterError as err:
                warnings.warn(f"default filter skipped: {err}", stacklevel=3)
        raise RuntimeError(f"no default filter fits this environment (looked for {preference})")
    if isinstance(spec, str):
        return make_filter(spec, batch_size=batch_size, transition_noise=transition_noise, env_info=env_info)
    if isinstance(spec, Filter):
        return spec
    if callable(spec):
        filt = spec(batch_size)
        if not isinstance(filt, Filter):
            raise TypeError(f"filter factory returned {type(filt).__name__}, expected a tactile_bayes.Filter")
        return filt
    raise TypeError(
        f"filter: expected a registered name {available_filters()}, a tactile_bayes.Filter or a factory "
        f"callable(batch_size) -> Filter, got {type(spec).__name__}"
    )


def _uniform(*, batch_size: int, transition_noise: float, env_info: dict[str, Any]) -> Filter:
    return HistogramFilter(
        ShiftTransition(noise=transition_noise), UniformObservation(), on_degenerate="reset"
    )


register_filter("uniform", _uniform)


def _shipped(name: str) -> FilterFactory:
    def factory(*, batch_size: int, transition_noise: float, env_info: dict[str, Any]) -> Filter:
        from tactile_bayes import ShiftTransition as Shift
        from tactile_bayes import load_pretrained

        filt = load_pretrained(name, on_degenerate="reset")
        cfg = getattr(filt.observation_model, "config", {})
        for key in ("image_size", "tau"):
            if key in cfg and cfg[key] != env_info[key]:
                raise IncompatibleFilterError(
                    f"filter {name!r} was trained for {key}={cfg[key]}, the environment has {key}={env_info[key]}; "
                    f"pass filter='uniform' or a filter of your own for this setting"
                )
        if transition_noise > 0:
            # The shipped f_T was fitted on noise-free moves; with a known transition noise the exact
            # motion model is the right one (the learned likelihood is kept).
            filt.transition = Shift(noise=transition_noise)
        return filt

    return factory


def register_shipped_filters() -> None:
    """Register every filter shipped inside tactile_bayes (``tactile_bayes.available_pretrained()``)."""
    from tactile_bayes import available_pretrained

    for name in available_pretrained():
        if name not in _REGISTRY:
            register_filter(name, _shipped(name))


register_shipped_filters()


def set_belief_boundary(filt: Filter, boundary: str | None) -> None:
    """Set ``filt``'s rule for a move off the image (an environment's ``belief_boundary``): None leaves
    the filter as it is; ``"stay"`` or ``"exit"`` sets its transition's
    :attr:`tactile_bayes.KernelTransition.boundary`, which only a filter with such a transition (the
    histogram filters, learned or exact) has."""
    if boundary is None:
        return
    if boundary not in BOUNDARIES:
        raise ValueError(f"belief_boundary: expected None or one of {BOUNDARIES}, got {boundary!r}")
    transition = getattr(filt, "transition", None)
    if not isinstance(transition, KernelTransition):
        raise ValueError(
            f"belief_boundary={boundary!r}: the filter {type(filt).__name__} has no KernelTransition to "
            "apply it to (a histogram filter has one; leave belief_boundary=None for other filters)"
        )
    transition.boundary = boundary


@contextlib.contextmanager
def filter_threads() -> Iterator[None]:
    """Run the enclosed filter calls without autograd (an environment's belief is data, and a learned
    filter would otherwise build a graph over the whole episode) and with :data:`FILTER_THREADS` torch
    threads, then restore the settings."""
    with torch.no_grad(), torch_threads(FILTER_THREADS):
        yield


# --------------------------------------------------------------------------------------------------
# Stepping and restarting some rows of a batched filter


_warned_inexact = False


def masks_rows(filt: Filter) -> bool:
    """Whether ``filt.step_moves(..., active=mask)`` leaves the rows outside ``mask`` exactly as they are.

    Read from the filter's declaration, not its signature: a :class:`~tactile_bayes.Filter` with
    ``supports_active = True`` (:class:`~tactile_bayes.ParticleFilter`, :class:`~tactile_bayes.KalmanFilter`,
    :class:`~tactile_bayes.UnscentedKalmanFilter`) or a :class:`~tactile_bayes.HistogramFilter`. A user's
    filter that masks rows says so by setting that attribute (a subclass that replaces the histogram
    filter's ``step_moves`` does too)."""
    if getattr(filt, "supports_active", False) is True:
        return True
    return getattr(type(filt), "step_moves", None) is HistogramFilter.step_moves


def step_beliefs(
    filt: Filter, observations: torch.Tensor, actions: torch.Tensor, active, masked: bool
) -> None:
    """Step the rows ``active`` (a ``(B,)`` bool numpy array) of a batched filter by ``M`` moves.

    ``observations`` ``(B, M, ...)`` and ``actions`` ``(B, M)`` hold zeros in the other rows. The batch
    keeps its size: computing only the active rows' sub-batch would not give the same bits (the
    learned models' kernels differ at batch size 1, the U-Net's at every size). With ``masked`` (see
    :func:`masks_rows`: every filter of the library) the filter's own ``step_moves(..., active=)`` leaves
    the other rows exactly as they are and ignores what they hold. Only a user's filter without masking
    support takes the fallback: the whole batch is stepped, the other rows on their zero readings, and
    only the environment's copy of their belief (which it never refreshes from an inactive row) stays
    right, so that filter object's own rows of a finished episode are not to be read.
    """
    if masked and not active.all():
        filt.step_moves(observations, actions, active=torch.from_numpy(active).to(actions.device))
    else:
        filt.step_moves(observations, actions)


def reset_rows(
    filt: Filter, rows: list[int], images: torch.Tensor, priors: torch.Tensor | None = None
) -> None:
    """Restart filters ``rows`` of a batched filter on ``images[rows]`` (and ``priors[rows]``, or uniform),
    leaving the other rows as they were.

    ``images`` (and ``priors``) are ``(B, H, W)`` for the whole batch (the continuing rows' images are
    unchanged). A vector environment whose sub-environments end at different times needs this. In
    order of preference:

    1. the filter's own ``reset_rows(rows, images[, prior=priors])`` if it has one (taking a prior when
       one is given); :class:`~tactile_bayes.HistogramFilter`'s re-encodes only the new rows and leaves
       the others bit for bit;
    2. otherwise ``reset(images, prior=...)`` with the continuing rows' current beliefs as their prior,
       which is exact only up to float rounding (a warning says so once).
    """
    global _warned_inexact
    rows = sorted(int(r) for r in rows)
    if not rows:
        return
    fn = getattr(filt, "reset_rows", None)
    if fn is not None and (priors is None or "prior" in inspect.signature(fn).parameters):
        if priors is None:
            fn(rows, images)
        else:
            fn(rows, images, prior=priors)
        return
    mask = torch.zeros(images.shape[0], dtype=torch.bool, device=images.device)
    mask[rows] = True
    if not _warned_inexact:
        warnings.warn(
            f"{type(filt).__name__} has no reset_rows(); restarting some rows of the batch through "
            "reset(prior=belief) changes the other rows' beliefs by float rounding",
            stacklevel=2,
        )
        _warned_inexact = True
    belief = filt.belief
    fresh = torch.ones_like(belief) if priors is None else priors.to(belief.dtype)
    filt.reset(images, prior=torch.where(mask[:, None, None], fresh, belief))
