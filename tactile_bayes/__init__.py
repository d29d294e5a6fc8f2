"""tactile-bayes: visually conditioned tactile localisation with Bayes filters.

A gripper that cannot see itself localises itself on a depth image of the scene by touch. The
library holds the grid (histogram) Bayes filter of Kelestemur, Padir and Platt with learned,
image-conditioned observation and transition models, and classical comparators (particle, Kalman,
unscented Kalman) that share its interface (:class:`tactile_bayes.base.Filter`).
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

# Every public name is loaded on first use (PEP 562): `import tactile_bayes` and its light modules
# (tactile_bayes.cli) must not pull in torch, or a script's `--help` waits seconds for it.
_LAZY = {
    "actions": ("actions", None),
    "metrics": ("metrics", None),
    "plotting": ("plotting", None),
    "replay": ("replay", None),
    "NORTH": ("actions", "NORTH"),
    "SOUTH": ("actions", "SOUTH"),
    "EAST": ("actions", "EAST"),
    "WEST": ("actions", "WEST"),
    "Filter": ("base", "Filter"),
    "ObservationModel": ("base", "ObservationModel"),
    "DegenerateLikelihoodError": ("base", "DegenerateLikelihoodError"),
    "HistogramFilter": ("histogram", "HistogramFilter"),
    "ShiftTransition": ("transitions", "ShiftTransition"),
    "ConvTransition": ("transitions", "ConvTransition"),
    "KernelTransition": ("transitions", "KernelTransition"),
    "GaussianHeightObservation": ("observation", "GaussianHeightObservation"),
    "GivenLikelihood": ("observation", "GivenLikelihood"),
    "UniformObservation": ("observation", "UniformObservation"),
    "PretrainedError": ("pretrained", "PretrainedError"),
    "available_pretrained": ("pretrained", "available_pretrained"),
    "from_pretrained": ("pretrained", "from_pretrained"),
    "load_pretrained": ("pretrained", "load_pretrained"),
    "save_pretrained": ("pretrained", "save_pretrained"),
    "register_model": ("registry", "register_model"),
    "replay_walks": ("replay", "replay_walks"),
    "Replay": ("replay", "Replay"),
    "ParticleFilter": ("particle", "ParticleFilter"),
    "KalmanFilter": ("kalman", "KalmanFilter"),
    "UnscentedKalmanFilter": ("kalman", "UnscentedKalmanFilter"),
}

__all__ = [n for n in _LAZY if n not in ("ParticleFilter", "KalmanFilter", "UnscentedKalmanFilter")]


def __getattr__(name: str):
    try:
        module, attr = _LAZY[name]
    except KeyError:
        raise AttributeError(f"module 'tactile_bayes' has no attribute {name!r}") from None
    mod = importlib.import_module(f".{module}", __name__)
    value = mod if attr is None else getattr(mod, attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
