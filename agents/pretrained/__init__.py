"""Shipped policies: one directory per name, ``<name>/config.json`` + ``<name>/model.safetensors``.

Load one with ``agents.evaluation.load_policy(name)``; the names are ``agents.registry.SHIPPED_POLICIES``.
The directory of a run's exported policy (``runs/<run>/policy``) is copied here under its shipped name;
``config.json`` records the weights' SHA-256 and the training steps, wall time and SPS.
"""

from __future__ import annotations

from pathlib import Path

from agents.registry import SHIPPED_POLICIES

__all__ = ["SHIPPED_POLICIES", "available", "policy_dir"]
ROOT = Path(__file__).resolve().parent


def available() -> list[str]:
    """Shipped names whose files are present in this installation."""
    return [n for n in SHIPPED_POLICIES if (ROOT / n / "config.json").is_file()]


def policy_dir(name: str) -> Path:
    """The directory of shipped policy ``name``; a clear error for an unknown or not yet shipped name."""
    if name not in SHIPPED_POLICIES:
        raise ValueError(f"unknown shipped policy {name!r}; expected one of {list(SHIPPED_POLICIES)}")
    path = ROOT / name
    if not (path / "config.json").is_file():
        raise FileNotFoundError(
            f"shipped policy {name!r} is not in this installation (no {path / 'config.json'}); "
            f"available: {available() or 'none yet'}. Train it with agents/ or pass a policy directory."
        )
    return path
