"""The model registry: which classes a pretrained directory may name, and so rebuild.

A model class (a ``torch.nn.Module`` with a ``config`` dict of its constructor arguments) is made
saveable and loadable by decorating it where it is defined, in the library or in your own file::

    @tactile_bayes.register_model
    class MyObservation(torch.nn.Module): ...

Loading builds only registered classes, so a ``config.json`` cannot name arbitrary code. This module
imports nothing from the rest of the package, so any module can register its classes without an import
circle.
"""

from __future__ import annotations

MODEL_REGISTRY: dict[str, type] = {}
"""Registered class name -> class (the ``"type"`` a ``config.json`` names)."""


def register_model(cls: type) -> type:
    """Class decorator: allow ``cls`` to be rebuilt from a config. ``cls(**obj.config)`` must rebuild it.

    A second class of the same name replaces the first (re-running a notebook cell redefines it)."""
    if not isinstance(cls, type):
        raise TypeError(f"register_model: expected a class, got {type(cls).__name__}")
    MODEL_REGISTRY[cls.__name__] = cls
    return cls


__all__ = ["MODEL_REGISTRY", "register_model"]
