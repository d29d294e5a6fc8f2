"""The pretrained-directory format: a JSON config plus safetensors weights, written and read safely.

A pretrained directory holds ``config.json`` (what to build: registered class names and their
constructor arguments) and ``model.safetensors`` (the tensors). Loading only ever constructs classes
registered with :func:`tactile_bayes.register_model` and reads raw tensors: nothing is unpickled or
executed, so a file from an untrusted source can at worst fail to load.

Layout of ``config.json``::

    {"format": "tactile-bayes-pretrained", "format_version": 1,
     "kind": "filter" | "model",
     "filter": {"type": "HistogramFilter", "on_degenerate": "raise", "likelihood_scale": 1.0},  # filter
     "transition": {"type": "ConvTransition", "config": {...}},             # kind == "filter"
     "observation": {"type": "FactorizedObservationModel", "config": {...}},# kind == "filter"
     "model": {"type": "...", "config": {...}},                             # kind == "model"
     "weights_sha256": "...", "metadata": {...}}

This module knows no filter class: :func:`save_filter` reads a filter's parts and :func:`load_filter`
builds the class it is given, so ``tactile_bayes.histogram`` (whose ``HistogramFilter.save_pretrained``
and ``from_pretrained`` call these) and :mod:`tactile_bayes.pretrained` (the package-level
``save_pretrained`` / ``from_pretrained`` / ``load_pretrained``) both sit above it, without an import
circle.
"""

from __future__ import annotations

import hashlib
import inspect
import json
from pathlib import Path
from typing import Any

import torch
from torch import nn

from .atomic import atomic_write
from .checks import check_likelihood_scale, check_on_degenerate
from .cli import UserError
from .registry import MODEL_REGISTRY

FORMAT = "tactile-bayes-pretrained"
FORMAT_VERSION = 1
CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"


class PretrainedError(ValueError, UserError):
    """A pretrained directory that cannot be loaded: missing, truncated, of another model type or shape."""


# -- writing ------------------------------------------------------------------------------------------
def _spec(module: nn.Module, role: str) -> dict[str, Any]:
    if not isinstance(module, nn.Module):
        raise TypeError(f"{role}: only torch.nn.Module models can be saved, got {type(module).__name__}")
    name = type(module).__name__
    if MODEL_REGISTRY.get(name) is not type(module):
        raise TypeError(f"{role}: {name} is not registered; decorate it with tactile_bayes.register_model")
    config = getattr(module, "config", None)
    if not isinstance(config, dict):
        raise TypeError(f"{role}: {name} needs a `config` dict of its constructor arguments to be saved")
    json.dumps(config)  # fail now, not halfway through writing
    return {"type": name, "config": config}


def _write(path, config: dict[str, Any], tensors: dict[str, torch.Tensor], metadata: dict | None) -> Path:
    """Each file is written to a temporary name and renamed into place, and the config records the SHA-256
    of the weights, so a crash mid-write leaves either the old or the new state, never a mixed one that
    loads silently."""
    from safetensors.torch import save

    path = Path(path)
    blob = save(tensors)
    config["weights_sha256"] = hashlib.sha256(blob).hexdigest()
    config["metadata"] = metadata or {}
    atomic_write(path / WEIGHTS_NAME, blob)
    atomic_write(path / CONFIG_NAME, json.dumps(config, indent=2, sort_keys=True).encode())
    return path


def save_filter(filt, path, metadata: dict | None = None) -> Path:
    """Write a histogram filter (its ``transition``, ``observation_model``, ``on_degenerate`` and
    ``likelihood_scale``) to directory ``path``."""
    config: dict[str, Any] = {"format": FORMAT, "format_version": FORMAT_VERSION, "kind": "filter"}
    config["filter"] = {  # settings a user may have assigned: refuse now what could not be reloaded
        "type": FILTER_TYPE,
        "on_degenerate": check_on_degenerate(filt.on_degenerate),
        "likelihood_scale": check_likelihood_scale(filt.likelihood_scale),
    }
    tensors: dict[str, torch.Tensor] = {}
    for role, module in (("transition", filt.transition), ("observation", filt.observation_model)):
        config[role] = _spec(module, role)
        for k, v in module.state_dict().items():
            tensors[f"{role}.{k}"] = v.detach().cpu().contiguous()
    return _write(path, config, tensors, metadata)


def save_model(model: nn.Module, path, metadata: dict | None = None) -> Path:
    """Write a registered ``nn.Module`` (``config`` dict and state dict) to directory ``path``."""
    config: dict[str, Any] = {"format": FORMAT, "format_version": FORMAT_VERSION, "kind": "model"}
    config["model"] = _spec(model, "model")
    tensors = {f"model.{k}": v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    return _write(path, config, tensors, metadata)


# -- reading ------------------------------------------------------------------------------------------
_JSON_KINDS = {bool: "a boolean", int: "an integer", float: "a number", str: "a string"}


def _check_value_types(cls: type, config: dict, where: str) -> None:
    """Each config value must have the JSON type of its constructor default: a ``"x"`` where a number
    belongs is named here (file, key, expected type), not by a float() deep in a constructor."""
    try:
        params = inspect.signature(cls.__init__).parameters
    except (TypeError, ValueError):
        return
    for key, value in config.items():
        p = params.get(key)
        if p is None or p.default is inspect.Parameter.empty or p.default is None:
            continue
        want = type(p.default)
        if want not in _JSON_KINDS:
            continue
        if want is float:
            ok = isinstance(value, int | float) and not isinstance(value, bool)
        elif want is int:
            ok = isinstance(value, int) and not isinstance(value, bool)
        else:
            ok = isinstance(value, want)
        if not ok:
            raise PretrainedError(f"{where}: key {key!r} must be {_JSON_KINDS[want]}, got {value!r}")


def _build(spec: Any, role: str, where: Path) -> nn.Module:
    where = where / CONFIG_NAME
    if (
        not isinstance(spec, dict)
        or not isinstance(spec.get("type"), str)
        or not isinstance(spec.get("config"), dict)
    ):
        raise PretrainedError(f"{where}: '{role}' must be {{'type': str, 'config': dict}}, got {spec!r}")
    name = spec["type"]
    cls = MODEL_REGISTRY.get(name)
    if cls is None:
        raise PretrainedError(
            f"{where}: unknown {role} type {name!r}; known types: {sorted(MODEL_REGISTRY)}. If {name} is "
            "your own model, import the module that defines it (its class decorated with "
            "tactile_bayes.register_model) before loading"
        )
    config = spec["config"]
    at = f"{where}: '{role}.config' of {name}"
    _check_value_types(cls, config, at)
    try:
        module = cls(**config)
    except (TypeError, ValueError) as err:
        raise PretrainedError(f"{at} does not match its constructor: {err}") from err
    saved = getattr(module, "config", None)
    if isinstance(saved, dict):
        missing = sorted(set(saved) - set(config))
        if missing:
            # a default silently standing in for a lost key would give another model than was trained
            raise PretrainedError(f"{at} is missing key(s) {missing} (it holds {sorted(config)})")
    return module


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
    sha = config.get("weights_sha256")
    if sha is not None and (not isinstance(sha, str) or len(sha) != 64):
        raise PretrainedError(f"{cfg_path}: key 'weights_sha256' must be a SHA-256 hex digest, got {sha!r}")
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


def _require_checksum(path: Path, config: dict) -> None:
    # Checked last so that a damaged file without a checksum still gets the most specific message (an
    # unreadable header, a wrong shape); either way nothing loads without it.
    if config.get("weights_sha256") is None:
        raise PretrainedError(
            f"{path / CONFIG_NAME}: no 'weights_sha256'; without it a damaged {WEIGHTS_NAME} would load "
            "silently. Write the directory with save_pretrained (it records the checksum)"
        )


FILTER_TYPE = "HistogramFilter"
FILTER_KEYS = ("type", "on_degenerate", "likelihood_scale")
FILTER_OVERRIDES = ("on_degenerate", "likelihood_scale")


def _filter_settings(fcfg: Any, where: Path, overrides: dict[str, Any]) -> dict[str, Any]:
    """The validated ``"filter"`` section with ``overrides`` applied (each named in any error)."""
    cfg_path = where / CONFIG_NAME
    if not isinstance(fcfg, dict):
        raise PretrainedError(f"{cfg_path}: key 'filter' must be an object {{{', '.join(FILTER_KEYS)}}}")
    if fcfg.get("type") != FILTER_TYPE:
        raise PretrainedError(
            f"{cfg_path}: key 'filter.type' is {fcfg.get('type')!r}; this version builds only {FILTER_TYPE!r}"
        )
    unknown = sorted(set(fcfg) - set(FILTER_KEYS))
    missing = sorted(set(FILTER_KEYS) - set(fcfg))
    if unknown or missing:
        raise PretrainedError(
            f"{cfg_path}: key 'filter' has unknown keys {unknown} / lacks keys {missing}; expected {list(FILTER_KEYS)}"
        )
    settings = {}
    for key in FILTER_OVERRIDES:
        given = key in overrides
        value = overrides[key] if given else fcfg[key]
        name = f"{key} (override)" if given else f"{cfg_path}: key 'filter.{key}'"
        try:
            settings[key] = (check_on_degenerate if key == "on_degenerate" else check_likelihood_scale)(
                value, name
            )
        except ValueError as err:
            raise (ValueError(str(err)) if given else PretrainedError(str(err))) from None
    return settings


def _set_trainable(modules, trainable: bool) -> None:
    for m in modules:
        m.requires_grad_(trainable)
        m.train(trainable)


def check_kind(path, config: dict, kind: str | None, overrides: dict) -> str:
    """The config's kind after checking it against ``kind`` (None: either) and the ``overrides`` names."""
    got = config.get("kind")
    if kind is not None and got != kind:
        raise PretrainedError(f"{path}: holds a {got!r}, expected a {kind!r}")
    bad = sorted(set(overrides) - set(FILTER_OVERRIDES if got == "filter" else ()))
    if bad:
        raise TypeError(
            f"unknown override(s) {bad}: a {got} accepts {list(FILTER_OVERRIDES) if got == 'filter' else 'none'}"
        )
    return got


def load_filter(
    path, filter_class: type, *, trainable: bool = False, config: dict | None = None, **overrides
):
    """``filter_class(transition, observation_model, on_degenerate=..., likelihood_scale=...)`` from a
    filter directory; ``config`` is its already read ``config.json`` (read here when None)."""
    if not isinstance(trainable, bool):
        raise TypeError(f"trainable: expected True or False, got {trainable!r}")
    path = Path(path)
    config = read_config(path) if config is None else config
    check_kind(path, config, "filter", overrides)
    settings = _filter_settings(config.get("filter"), path, overrides)
    tensors = _read_weights(path, config)
    transition = _build(config.get("transition"), "transition", path)
    observation = _build(config.get("observation"), "observation", path)
    _load_state(transition, tensors, "transition.", path)
    _load_state(observation, tensors, "observation.", path)
    _require_checksum(path, config)
    _set_trainable((transition, observation), trainable)
    return filter_class(transition, observation, **settings)


def load_model(path, *, trainable: bool = False, config: dict | None = None) -> nn.Module:
    """The registered model a ``kind == "model"`` directory holds."""
    if not isinstance(trainable, bool):
        raise TypeError(f"trainable: expected True or False, got {trainable!r}")
    path = Path(path)
    config = read_config(path) if config is None else config
    check_kind(path, config, "model", {})
    tensors = _read_weights(path, config)
    model = _build(config.get("model"), "model", path)
    _load_state(model, tensors, "model.", path)
    _require_checksum(path, config)
    _set_trainable((model,), trainable)
    return model


__all__ = [
    "CONFIG_NAME",
    "FORMAT",
    "FORMAT_VERSION",
    "PretrainedError",
    "WEIGHTS_NAME",
    "check_kind",
    "load_filter",
    "load_model",
    "read_config",
    "save_filter",
    "save_model",
]
