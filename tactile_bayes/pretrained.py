"""Saving and loading filters and models: a JSON config plus safetensors weights.

A pretrained directory holds ``config.json`` (what to build: registered class names and their
constructor arguments) and ``model.safetensors`` (the tensors). Loading only ever constructs classes
registered with :func:`register_model` and reads raw tensors: nothing is unpickled or executed, so a
file from an untrusted source can at worst fail to load.

Layout of ``config.json``::

    {"format": "tactile-bayes-pretrained", "format_version": 1,
     "kind": "filter" | "model",
     "filter": {"type": "HistogramFilter", "on_degenerate": "raise"},        # kind == "filter"
     "transition": {"type": "ConvTransition", "config": {...}},             # kind == "filter"
     "observation": {"type": "FactorizedObservationModel", "config": {...}},# kind == "filter"
     "model": {"type": "...", "config": {...}},                             # kind == "model"
     "weights_sha256": "...", "metadata": {...}}
"""

from __future__ import annotations

import hashlib
import json
from importlib import resources
from pathlib import Path
from typing import Any

import torch
from torch import nn

from ._io import atomic_write

FORMAT = "tactile-bayes-pretrained"
FORMAT_VERSION = 1
CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"

MODEL_REGISTRY: dict[str, type[nn.Module]] = {}


def register_model(cls: type[nn.Module]) -> type[nn.Module]:
    """Class decorator: allow ``cls`` to be rebuilt from a config. ``cls(**obj.config)`` must rebuild it."""
    MODEL_REGISTRY[cls.__name__] = cls
    return cls


def _register_builtin() -> None:
    from . import observation, transitions

    for cls in (
        transitions.ShiftTransition,
        transitions.ConvTransition,
        observation.GaussianHeightObservation,
        observation.GivenLikelihood,
        observation.UniformObservation,
    ):
        register_model(cls)
    try:  # the learned models register themselves on import
        from . import models  # noqa: F401
    except ImportError:
        pass


class PretrainedError(ValueError):
    """A pretrained directory that cannot be loaded: missing, truncated, of another model type or shape."""


# -- writing ------------------------------------------------------------------------------------------
def _spec(module: nn.Module, role: str) -> dict[str, Any]:
    if not isinstance(module, nn.Module):
        raise TypeError(f"{role}: only torch.nn.Module models can be saved, got {type(module).__name__}")
    name = type(module).__name__
    _register_builtin()
    if MODEL_REGISTRY.get(name) is not type(module):
        raise TypeError(
            f"{role}: {name} is not registered; decorate it with tactile_bayes.pretrained.register_model"
        )
    config = getattr(module, "config", None)
    if not isinstance(config, dict):
        raise TypeError(f"{role}: {name} needs a `config` dict of its constructor arguments to be saved")
    json.dumps(config)  # fail now, not halfway through writing
    return {"type": name, "config": config}


def save_pretrained(obj, path, metadata: dict | None = None) -> Path:
    """Write ``obj`` (a :class:`HistogramFilter` or a registered ``nn.Module``) to directory ``path``.

    Each file is written to a temporary name and renamed into place, and the config records the SHA-256
    of the weights, so a crash mid-write leaves either the old or the new state, never a mixed one that
    loads silently.
    """
    from safetensors.torch import save

    from .histogram import HistogramFilter

    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    tensors: dict[str, torch.Tensor] = {}
    config: dict[str, Any] = {"format": FORMAT, "format_version": FORMAT_VERSION}
    if isinstance(obj, HistogramFilter):
        config["kind"] = "filter"
        config["filter"] = {
            "type": "HistogramFilter",
            "on_degenerate": obj.on_degenerate,
            "likelihood_scale": obj.likelihood_scale,
        }
        for role, module in (("transition", obj.transition), ("observation", obj.observation_model)):
            config[role] = _spec(module, role)
            for k, v in module.state_dict().items():
                tensors[f"{role}.{k}"] = v.detach().cpu().contiguous()
    else:
        config["kind"] = "model"
        config["model"] = _spec(obj, "model")
        for k, v in obj.state_dict().items():
            tensors[f"model.{k}"] = v.detach().cpu().contiguous()
    blob = save(tensors)
    config["weights_sha256"] = hashlib.sha256(blob).hexdigest()
    config["metadata"] = metadata or {}
    atomic_write(path / WEIGHTS_NAME, blob)
    atomic_write(path / CONFIG_NAME, json.dumps(config, indent=2, sort_keys=True).encode())
    return path


# -- reading ------------------------------------------------------------------------------------------
def _build(spec: Any, role: str, where: Path) -> nn.Module:
    _register_builtin()
    if (
        not isinstance(spec, dict)
        or not isinstance(spec.get("type"), str)
        or not isinstance(spec.get("config"), dict)
    ):
        raise PretrainedError(f"{where}: '{role}' must be {{'type': str, 'config': dict}}, got {spec!r}")
    cls = MODEL_REGISTRY.get(spec["type"])
    if cls is None:
        raise PretrainedError(
            f"{where}: unknown {role} type {spec['type']!r}; known types: {sorted(MODEL_REGISTRY)}"
        )
    try:
        return cls(**spec["config"])
    except TypeError as err:
        raise PretrainedError(
            f"{where}: config for {spec['type']} does not match its constructor: {err}"
        ) from err


def _load_state(module: nn.Module, tensors: dict[str, torch.Tensor], prefix: str, where: Path) -> None:
    expected = module.state_dict()
    got = {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}
    missing = sorted(set(expected) - set(got))
    extra = sorted(set(got) - set(expected))
    if missing or extra:
        raise PretrainedError(
            f"{where}: weights do not match {type(module).__name__}: missing {missing[:5]}, unexpected {extra[:5]}"
        )
    for k, v in expected.items():
        if tuple(got[k].shape) != tuple(v.shape):
            raise PretrainedError(
                f"{where}: weight {prefix}{k} has shape {tuple(got[k].shape)}, "
                f"{type(module).__name__} expects {tuple(v.shape)}"
            )
    module.load_state_dict({k: got[k].to(v.dtype) for k, v in expected.items()})


def read_config(path) -> dict[str, Any]:
    path = Path(path)
    cfg_path = path / CONFIG_NAME
    if not cfg_path.is_file():
        raise PretrainedError(f"{path}: no {CONFIG_NAME} (expected a directory written by save_pretrained)")
    try:
        config = json.loads(cfg_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise PretrainedError(
            f"{cfg_path}: not valid JSON ({err}); the file is truncated or corrupt"
        ) from err
    if not isinstance(config, dict) or config.get("format") != FORMAT:
        raise PretrainedError(f"{cfg_path}: not a tactile-bayes pretrained config (format != {FORMAT!r})")
    if config.get("format_version") != FORMAT_VERSION:
        raise PretrainedError(
            f"{cfg_path}: format_version {config.get('format_version')!r}, this version reads {FORMAT_VERSION}"
        )
    return config


def _read_weights(path: Path, config: dict) -> dict[str, torch.Tensor]:
    from safetensors.torch import load

    w_path = path / WEIGHTS_NAME
    if not w_path.is_file():
        raise PretrainedError(f"{path}: no {WEIGHTS_NAME}")
    blob = w_path.read_bytes()
    digest = hashlib.sha256(blob).hexdigest()
    if config.get("weights_sha256") not in (None, digest):
        raise PretrainedError(
            f"{w_path}: checksum mismatch (the file is truncated, corrupt or does not belong to this config)"
        )
    try:
        return load(blob)
    except Exception as err:  # safetensors raises its own error types for malformed headers
        raise PretrainedError(f"{w_path}: not a readable safetensors file ({err})") from err


def from_pretrained(path, *, kind: str | None = None):
    """Rebuild what :func:`save_pretrained` wrote: a :class:`HistogramFilter` or a model.

    Args:
        kind: ``"filter"`` or ``"model"`` to insist on one (a clear error otherwise); None accepts either.
    """
    from .histogram import HistogramFilter

    path = Path(path)
    config = read_config(path)
    got = config.get("kind")
    if kind is not None and got != kind:
        raise PretrainedError(f"{path}: holds a {got!r}, expected a {kind!r}")
    tensors = _read_weights(path, config)
    if got == "filter":
        transition = _build(config.get("transition"), "transition", path)
        observation = _build(config.get("observation"), "observation", path)
        _load_state(transition, tensors, "transition.", path)
        _load_state(observation, tensors, "observation.", path)
        fcfg = config.get("filter") or {}
        try:
            return HistogramFilter(
                transition.eval(),
                observation.eval(),
                on_degenerate=fcfg.get("on_degenerate", "raise"),
                likelihood_scale=fcfg.get("likelihood_scale", 1.0),
            )
        except (TypeError, ValueError) as err:
            raise PretrainedError(f"{path}: bad 'filter' settings {fcfg}: {err}") from err
    if got == "model":
        model = _build(config.get("model"), "model", path)
        _load_state(model, tensors, "model.", path)
        return model.eval()
    raise PretrainedError(f"{path}: unknown kind {got!r}, expected 'filter' or 'model'")


def available_pretrained() -> list[str]:
    """Names of the filters shipped inside the package."""
    root = resources.files("tactile_bayes") / "pretrained"
    return sorted(p.name for p in root.iterdir() if p.is_dir() and (p / CONFIG_NAME).is_file())


def load_pretrained(name: str, **overrides):
    """A ready filter shipped inside the package, e.g. ``load_pretrained("tabletop")``.

    ``overrides`` are set as attributes of the returned filter (e.g. ``on_degenerate="reset"``).
    """
    names = available_pretrained()
    if name not in names:
        raise PretrainedError(f"no shipped pretrained filter {name!r}; available: {names or 'none yet'}")
    root = resources.files("tactile_bayes") / "pretrained" / name
    with resources.as_file(root) as p:
        obj = from_pretrained(p)
    for k, v in overrides.items():
        if not hasattr(obj, k):
            raise AttributeError(f"{type(obj).__name__} has no attribute {k!r} to override")
        setattr(obj, k, v)
    return obj
