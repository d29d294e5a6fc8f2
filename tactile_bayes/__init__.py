"""tactile-bayes: visually conditioned tactile localisation with Bayes filters.

A gripper that cannot see itself localises itself on a depth image of the scene by touch. The
library holds the grid (histogram) Bayes filter of Kelestemur, Padir and Platt with learned,
image-conditioned observation and transition models, and classical comparators (particle, Kalman,
unscented Kalman) that share its interface (:class:`tactile_bayes.base.Filter`).
"""

from . import actions, metrics, plotting
from .actions import EAST, NORTH, SOUTH, WEST
from .base import DegenerateLikelihoodError, Filter, ObservationModel
from .histogram import HistogramFilter
from .observation import GaussianHeightObservation, GivenLikelihood, TemperedObservation, UniformObservation
from .pretrained import (
    PretrainedError,
    available_pretrained,
    from_pretrained,
    load_pretrained,
    save_pretrained,
)
from .transitions import ConvTransition, KernelTransition, ShiftTransition

__all__ = [
    "actions",
    "metrics",
    "plotting",
    "NORTH",
    "SOUTH",
    "EAST",
    "WEST",
    "Filter",
    "ObservationModel",
    "DegenerateLikelihoodError",
    "HistogramFilter",
    "ShiftTransition",
    "ConvTransition",
    "KernelTransition",
    "GaussianHeightObservation",
    "GivenLikelihood",
    "UniformObservation",
    "TemperedObservation",
    "PretrainedError",
    "available_pretrained",
    "from_pretrained",
    "load_pretrained",
    "save_pretrained",
]
__version__ = "0.1.0"


def __getattr__(name):
    # The comparators import filterpy; load them on first use so `import tactile_bayes` stays light.
    if name == "ParticleFilter":
        from .particle import ParticleFilter

        return ParticleFilter
    if name in ("KalmanFilter", "UnscentedKalmanFilter"):
        from . import kalman

        return getattr(kalman, name)
    raise AttributeError(f"module 'tactile_bayes' has no attribute {name!r}")
