"""A structured-light depth sensor's errors, and the preprocessing such a sensor's images need.

:class:`DepthNoise` corrupts the simulator's exact metric depth image the way a structured-light
camera (Kinect, Structure sensor) does, then :func:`preprocess` cleans it the way the authors' robot
code cleaned real images (outlier rejection, then hole filling with the table's depth), so the
environment's observation is what a filter would see on a real robot.

The corruption, applied to depth ``z`` (metres along the optical axis) per pixel:

1. axial noise ``z + N(0, sigma^2)``;
2. random dropouts: the pixel is missing (NaN) with probability ``missing_prob``;
3. shadow / edge dropouts: where the depth jumps by more than ``edge_threshold`` within the pixel's
   3 x 3 neighbourhood (an object's silhouette, where the projector's pattern is occluded) the pixel
   is missing with probability ``edge_missing_prob``;
4. outliers ("flying pixels"): with probability ``outlier_prob`` the pixel reads a uniform depth up to
   ``outlier_range`` from the truth.

:func:`preprocess`: a pixel further than ``reject_threshold`` from the median of its valid 3 x 3
neighbours is rejected (made missing); missing pixels are then filled, repeatedly, with the median of
their valid neighbours (``fill_iterations`` sweeps), and any still missing with the table's depth.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, fields, replace

import numpy as np

# Axial noise at or above the height of the shortest preset object (envs.scene.MIN_OBJECT_HEIGHT, 3 cm)
# hides that object in noise: the image no longer says where anything is.
MAX_SIGMA = 0.03


@dataclass(frozen=True)
class DepthNoise:
    """Parameters of the depth corruption (metres and probabilities; see the module docstring)."""

    sigma: float = 0.003
    missing_prob: float = 0.01
    edge_missing_prob: float = 0.5
    edge_threshold: float = 0.01
    outlier_prob: float = 0.005
    outlier_range: float = 0.1
    reject_threshold: float = 0.02
    fill_iterations: int = 4

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"DepthNoise.{f.name}: expected a finite number >= 0, got {v!r}")
        for name in ("missing_prob", "edge_missing_prob", "outlier_prob"):
            if getattr(self, name) > 1:
                raise ValueError(
                    f"DepthNoise.{name}: expected a probability in [0, 1], got {getattr(self, name)}"
                )
        # Settings that leave no information in the image: every pixel missing (the hole filling then
        # paints the whole image with the table), every pixel an outlier, or noise taller than the objects.
        for name in ("missing_prob", "outlier_prob"):
            if getattr(self, name) >= 1:
                raise ValueError(
                    f"DepthNoise.{name}: {getattr(self, name)} would make every pixel "
                    f"{'missing' if name == 'missing_prob' else 'an outlier'} and the image meaningless; "
                    "expected a probability below 1"
                )
        if self.sigma >= MAX_SIGMA:
            raise ValueError(
                f"DepthNoise.sigma: {self.sigma} m of noise buries objects {MAX_SIGMA * 100:g} cm tall, so the "
                f"image is meaningless; expected sigma < {MAX_SIGMA} m"
            )

    def scaled(self, factor: float) -> DepthNoise:
        """The same sensor with its noise and error rates multiplied by ``factor`` (probabilities capped at 1)."""
        if not (isinstance(factor, (int, float)) and math.isfinite(factor) and factor >= 0):
            raise ValueError(f"depth_noise: expected a scale factor >= 0, got {factor!r}")
        limit = self.max_scale()
        if factor >= limit:
            raise ValueError(
                f"depth_noise: a scale factor of {factor:g} makes the depth image meaningless (sigma "
                f"{self.sigma * factor:g} m, missing probability {min(1.0, self.missing_prob * factor):g}); "
                f"expected a factor below {limit:g} for this sensor"
            )
        return replace(
            self,
            sigma=self.sigma * factor,
            missing_prob=min(1.0, self.missing_prob * factor),
            edge_missing_prob=min(1.0, self.edge_missing_prob * factor),
            outlier_prob=min(1.0, self.outlier_prob * factor),
        )

    def max_scale(self) -> float:
        """The smallest :meth:`scaled` factor whose result is refused as meaningless (see ``__post_init__``)."""
        bounds = [MAX_SIGMA / self.sigma if self.sigma > 0 else math.inf]
        bounds += [1.0 / p for p in (self.missing_prob, self.outlier_prob) if p > 0]
        return min(bounds)

    def corrupt(self, depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """``(H, W)`` metric depth -> a raw sensor image ``(H, W)`` with NaN where the sensor has no reading."""
        z = np.asarray(depth, dtype=np.float64)
        h, w = z.shape
        noisy = z + rng.normal(0.0, 1.0, size=(h, w)) * self.sigma
        win = _windows(z)
        jump = np.nanmax(win, axis=-1) - np.nanmin(win, axis=-1)
        edge = jump > self.edge_threshold
        u_missing, u_edge, u_out = rng.random((3, h, w))
        offsets = rng.uniform(-self.outlier_range, self.outlier_range, size=(h, w))
        outlier = u_out < self.outlier_prob
        noisy = np.where(outlier, z + offsets, noisy)
        missing = (u_missing < self.missing_prob) | (edge & (u_edge < self.edge_missing_prob))
        return np.where(missing, np.nan, noisy)


def _windows(img: np.ndarray) -> np.ndarray:
    """``(H, W, 9)`` 3 x 3 neighbourhoods (edge pixels padded with NaN)."""
    padded = np.pad(img, 1, constant_values=np.nan)
    return np.lib.stride_tricks.sliding_window_view(padded, (3, 3)).reshape(*img.shape, 9)


def _neighbour_median(img: np.ndarray) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN neighbourhoods give NaN, handled by callers
        return np.nanmedian(_windows(img), axis=-1)


def preprocess(raw: np.ndarray, params: DepthNoise, fill_depth: float) -> np.ndarray:
    """Outlier rejection and hole filling of a raw depth image (NaN = missing) -> ``(H, W)`` finite depth.

    A pixel is rejected when ``|z - median_3x3(z)| > reject_threshold``; holes are filled with the
    median of their valid 3 x 3 neighbours, ``fill_iterations`` times, and what is left with
    ``fill_depth`` (the table's depth, as the authors filled invalid pixels with the table height).
    """
    z = np.array(raw, dtype=np.float64)
    med = _neighbour_median(z)
    reject = np.isfinite(z) & np.isfinite(med) & (np.abs(z - med) > params.reject_threshold)
    z[reject] = np.nan
    for _ in range(int(params.fill_iterations)):
        holes = ~np.isfinite(z)
        if not holes.any():
            break
        med = _neighbour_median(z)
        z = np.where(holes & np.isfinite(med), med, z)
    return np.where(np.isfinite(z), z, fill_depth)


def check_depth_noise(value) -> DepthNoise | None:
    """The ``depth_noise=`` argument: None/False/0 (off), True (defaults), a scale factor, a dict or a DepthNoise."""
    if value is None or value is False:
        return None
    if value is True:
        return DepthNoise()
    if isinstance(value, DepthNoise):
        return value
    if isinstance(value, dict):
        try:
            return DepthNoise(**value)
        except TypeError as err:
            raise ValueError(
                f"depth_noise: {err}; fields are {[f.name for f in fields(DepthNoise)]}"
            ) from err
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if value == 0:
            return None
        return DepthNoise().scaled(float(value))
    raise TypeError(
        f"depth_noise: expected None, a bool, a scale factor, a dict or an envs.DepthNoise, got {type(value).__name__}"
    )
