"""Saving and loading filters and models: ``save_pretrained``, ``from_pretrained``, ``load_pretrained``.

A pretrained directory is ``config.json`` plus ``model.safetensors`` (the format, its checksum and
what loading refuses: :mod:`tactile_bayes.pretrained_format`). A filter directory rebuilds a
:class:`~tactile_bayes.HistogramFilter`; a model directory rebuilds any class registered with
:func:`tactile_bayes.register_model`, wherever it is defined (import its module before loading). The
library's own models are registered by importing their modules, which this module does.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from torch import nn

from . import models, observation, transitions  # noqa: F401  (importing them registers their classes)
from .histogram import HistogramFilter
from .pretrained_format import (
    CONFIG_NAME,
    FORMAT,
    FORMAT_VERSION,
    WEIGHTS_NAME,
    PretrainedError,
    check_kind,
    load_filter,
    load_model,
    read_config,
    save_filter,
    save_model,
)
from .registry import MODEL_REGISTRY, register_model


def save_pretrained(obj, path, metadata: dict | None = None) -> Path:
    """Write ``obj`` (a :class:`HistogramFilter` or a registered ``nn.Module``) to directory ``path``.

    Each file is written to a temporary name and renamed into place, and the config records the SHA-256
    of the weights, so a crash mid-write leaves either the old or the new state, never a mixed one that
    loads silently.
    """
    if isinstance(obj, HistogramFilter):
        return save_filter(obj, path, metadata)
    if not isinstance(obj, nn.Module):
        raise TypeError(f"model: only torch.nn.Module models can be saved, got {type(obj).__name__}")
    return save_model(obj, path, metadata)


def from_pretrained(path, *, kind: str | None = None, trainable: bool = False, **overrides):
    """Rebuild what :func:`save_pretrained` wrote: a :class:`HistogramFilter` or a model.

    Args:
        kind: ``"filter"`` or ``"model"`` to insist on one (a clear error otherwise); None accepts either.
        trainable: False (default): every parameter has ``requires_grad=False`` and the modules are in
            eval mode, so stepping the filter outside ``torch.no_grad()`` builds no autograd graph. True:
            parameters require gradients and the modules are in train mode, to fine-tune it.
        overrides: for a filter, ``on_degenerate`` and/or ``likelihood_scale`` replacing the saved ones
            (validated here: a bad value raises ``ValueError`` naming it).
    """
    if not isinstance(trainable, bool):
        raise TypeError(f"trainable: expected True or False, got {trainable!r}")
    path = Path(path)
    config = read_config(path)
    got = check_kind(path, config, kind, overrides)
    if got == "filter":
        return load_filter(path, HistogramFilter, trainable=trainable, config=config, **overrides)
    if got == "model":
        return load_model(path, trainable=trainable, config=config)
    raise PretrainedError(f"{path}: unknown kind {got!r}, expected 'filter' or 'model'")


def available_pretrained() -> list[str]:
    """Names of the filters shipped inside the package."""
    root = resources.files("tactile_bayes") / "pretrained"
    return sorted(p.name for p in root.iterdir() if p.is_dir() and (p / CONFIG_NAME).is_file())


def load_pretrained(name: str, *, trainable: bool = False, **overrides):
    """A ready filter shipped inside the package, e.g. ``load_pretrained("tabletop")``.

    Args:
        trainable: see :func:`from_pretrained`; the default (False) gives a filter for inference whose
            parameters do not require gradients.
        overrides: ``on_degenerate`` and/or ``likelihood_scale`` replacing the shipped settings, validated
            before anything is loaded, e.g. ``load_pretrained("tabletop", on_degenerate="reset")``.
    """
    names = available_pretrained()
    if name not in names:
        raise PretrainedError(f"no shipped pretrained filter {name!r}; available: {names or 'none yet'}")
    root = resources.files("tactile_bayes") / "pretrained" / name
    with resources.as_file(root) as p:
        return from_pretrained(p, kind="filter", trainable=trainable, **overrides)


__all__ = [
    "CONFIG_NAME",
    "FORMAT",
    "FORMAT_VERSION",
    "MODEL_REGISTRY",
    "WEIGHTS_NAME",
    "PretrainedError",
    "available_pretrained",
    "from_pretrained",
    "load_pretrained",
    "read_config",
    "register_model",
    "save_pretrained",
]
