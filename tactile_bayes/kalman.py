"""Gaussian comparators: a Kalman and an unscented Kalman filter over pixel coordinates, on filterpy.

Each of the ``B`` filters holds a Gaussian belief ``N(x, P)`` over the continuous position
``x = (row, col)`` (pixel centres at integer coordinates), one ``filterpy`` object per filter.

Motion. A one-pixel move under ``transition_noise = n`` goes in the commanded direction ``d_a`` with
probability ``1 - n`` and in each of the other three with probability ``n / 3``. The four moves sum to
zero and ``sum_b d_b d_b^T = 2 I``, so the displacement ``d`` has

    E[d]   = (1 - n) d_a + (n / 3) (-d_a)                          = (1 - 4n/3) d_a
    Cov[d] = (1 - 4n/3) d_a d_a^T + (2n/3) I - E[d] E[d]^T          = (2n/3) I + (4n/3)(1 - 4n/3) d_a d_a^T

so noise shrinks the expected step and adds ``Cov[d]`` to the process noise:
``x <- x + E[d]``, ``P <- P + Q + Cov[d]``. The Kalman filter applies this everywhere (linear, it
ignores the grid's edges); the unscented filter pushes sigma points through the nonlinear motion
``f(x) = sum_b p_b clip(x + d_b, 0, (H-1, W-1))``, ShiftTransition's stay-on-the-grid rule (on integer
states clamping and staying put coincide), so near an edge its mean stays on the grid and its
variance shrinks where the KF's mean walks off.

Measurement. The observation model's log-likelihood map ``l(s)`` ``(H, W)`` becomes a linear-Gaussian
measurement ``z = s + v``, ``v ~ N(0, R)`` from its moments: ``p(s) = exp(l(s)) / sum exp(l)`` over the grid
(see :func:`likelihood_measurement` for how a flat map gets a huge ``R``).

Rendering. The belief on the grid is the Gaussian density evaluated at each pixel centre, normalised
over the grid in log space (a point evaluation, not a per-cell integral, which for a correlated
Gaussian would not factorise); it is finite everywhere.
"""

from __future__ import annotations

import functools
import math
from typing import Any, Literal

import numpy as np
import torch
from filterpy.kalman import KalmanFilter as _FilterpyKF
from filterpy.kalman import MerweScaledSigmaPoints
from filterpy.kalman import UnscentedKalmanFilter as _FilterpyUKF

from .actions import MOVE_DELTAS, NUM_MOVES
from .base import DegenerateLikelihoodError, Filter, check_prior
from .checks import as_tensor, check_finite, check_float, check_shape

# 1/12 px^2 is the variance of a position known only to the pixel (uniform over one cell).
PIXEL_VARIANCE = 1.0 / 12.0


def displacement_moments(transition_noise: float) -> tuple[np.ndarray, np.ndarray]:
    """``E[d]`` ``(4, 2)`` and ``Cov[d]`` ``(4, 2, 2)`` of one move per commanded action (module docstring)."""
    n = float(transition_noise)
    d = np.asarray(MOVE_DELTAS, dtype=np.float64)
    mean = (1.0 - 4.0 * n / 3.0) * d
    cov = (2.0 * n / 3.0) * np.eye(2)[None] + (4.0 * n / 3.0) * (1.0 - 4.0 * n / 3.0) * np.einsum(
        "ai,aj->aij", d, d
    )
    return mean, cov


def grid_moments(prob: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean ``(B, 2)`` and covariance ``(B, 2, 2)`` (float64) of distributions ``prob`` ``(B, H, W)`` over the
    pixel centres: ``mu = sum_s p(s) s``, ``Sigma = sum_s p(s) (s - mu)(s - mu)^T``."""
    b, h, w = prob.shape
    p = prob.double()
    rows = torch.arange(h, dtype=torch.float64, device=p.device)
    cols = torch.arange(w, dtype=torch.float64, device=p.device)
    pr, pc = p.sum(dim=2), p.sum(dim=1)  # marginals (B, H), (B, W)
    mr, mc = pr @ rows, pc @ cols
    dr, dc = rows[None] - mr[:, None], cols[None] - mc[:, None]
    vrr = (pr * dr * dr).sum(dim=1)
    vcc = (pc * dc * dc).sum(dim=1)
    vrc = torch.einsum("bhw,bh,bw->b", p, dr, dc)
    mean = torch.stack([mr, mc], dim=1)
    cov = torch.stack([torch.stack([vrr, vrc], 1), torch.stack([vrc, vcc], 1)], 1)
    return mean, cov


@functools.lru_cache(maxsize=16)
def _features(h: int, w: int, device: torch.device) -> tuple[torch.Tensor, torch.Tensor, float]:
    """Sufficient statistics ``T(u) = (u_r, u_c, -u_r^2/2, -u_r u_c, -u_c^2/2)`` ``(H W, 5)`` of the grid-restricted
    Gaussian family in scaled coordinates ``u = (s - centre) / scale``, for a well-conditioned Newton solve."""
    centre = torch.tensor([(h - 1) / 2.0, (w - 1) / 2.0], dtype=torch.float64, device=device)
    scale = max(h, w) / 2.0
    rr, cc = torch.meshgrid(
        torch.arange(h, dtype=torch.float64, device=device),
        torch.arange(w, dtype=torch.float64, device=device),
        indexing="ij",
    )
    u = (torch.stack([rr, cc], dim=-1).reshape(-1, 2) - centre) / scale
    t = torch.stack([u[:, 0], u[:, 1], -0.5 * u[:, 0] ** 2, -u[:, 0] * u[:, 1], -0.5 * u[:, 1] ** 2], dim=1)
    return t, centre, scale


def _fit_grid_gaussian(
    log_p: torch.Tensor, mean: torch.Tensor, cov: torch.Tensor, h: int, w: int, max_iter: int = 40
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Natural parameters of the grid-restricted Gaussian with the moments of ``p`` (float64, batched).

    Finds ``(eta, J)`` with ``q(s) ∝ exp(eta^T (s - c) - (s - c)^T J (s - c) / 2)`` over the pixel centres and
    ``E_q[s] = E_p[s]``, ``Cov_q[s] = Cov_p[s]``: the minimiser of the convex ``A(theta) - theta . E_p[T]``
    (``A`` the log-partition over the grid), by damped Newton from the moment estimate ``J = Sigma_p^-1``.
    Returns ``eta`` ``(B, 2)``, ``J`` ``(B, 2, 2)`` in pixel units about the grid centre ``c``, the centre, and
    which rows converged.
    """
    t, centre, scale = _features(h, w, log_p.device)
    p = log_p.exp()
    target = p @ t  # (B, 5)
    mu_u = (mean - centre) / scale
    cov_u = cov / scale**2 + 1e-9 * torch.eye(2, dtype=torch.float64, device=log_p.device)
    j0 = torch.linalg.inv(cov_u)
    h0 = (j0 @ mu_u[..., None])[..., 0]
    theta = torch.stack([h0[:, 0], h0[:, 1], j0[:, 0, 0], j0[:, 0, 1], j0[:, 1, 1]], dim=1)
    eye5 = torch.eye(5, dtype=torch.float64, device=log_p.device)

    def objective(th: torch.Tensor) -> torch.Tensor:
        return torch.logsumexp(th @ t.T, dim=1) - (th * target).sum(dim=1)

    # Every product runs over the whole batch (a row's values then never depend on which other rows are
    # still iterating, so the result is the same to the bit as one fit per call). A row whose line search
    # accepts no step keeps its theta, so each later round would repeat the same failed search (on noisy
    # maps the Armijo test can fail on round-off near the optimum): such a row is marked stuck and counted
    # out of the backtracking, and the rounds stop once every row has converged or is stuck.
    converged = torch.zeros(theta.shape[0], dtype=torch.bool, device=log_p.device)
    stuck = torch.zeros_like(converged)
    for _ in range(max_iter):
        logits = theta @ t.T
        q = torch.softmax(logits, dim=1)  # (B, HW)
        eq = q @ t
        grad = eq - target
        converged = grad.abs().amax(dim=1) < 1e-10
        if bool((converged | stuck).all()):
            break
        # Cov_q[T] = E_q[T T^T] - E_q[T] E_q[T]^T, the Hessian of the log-partition.
        hess = (q[:, :, None] * t).transpose(1, 2) @ t - eq[:, :, None] * eq[:, None, :]
        step = torch.linalg.solve(hess + 1e-12 * eye5, grad[..., None])[..., 0]
        step = torch.where(converged[:, None], torch.zeros_like(step), step)
        f0 = torch.logsumexp(logits, dim=1) - (theta * target).sum(dim=1)  # objective(theta)
        decrease = (grad * step).sum(dim=1)  # >= 0: the Newton direction is a descent direction
        lr = torch.ones_like(f0)
        accepted = converged.clone()
        for _ in range(30):  # backtracking (Armijo), all rows at once
            cand = theta - lr[:, None] * step
            ok = objective(cand) <= f0 - 1e-4 * lr * decrease
            accepted = accepted | ok
            if bool((accepted | stuck).all()):
                break
            lr = torch.where(accepted, lr, lr / 2)
        theta = torch.where(accepted[:, None], theta - lr[:, None] * step, theta)
        stuck = stuck | ~accepted
    finite = torch.isfinite(theta).all(dim=1)
    converged = converged & finite
    j_u = torch.stack(
        [torch.stack([theta[:, 2], theta[:, 3]], 1), torch.stack([theta[:, 3], theta[:, 4]], 1)], 1
    )
    return theta[:, :2] / scale, j_u / scale**2, centre, converged


def likelihood_measurement(
    log_likelihood: torch.Tensor,
    measurement_floor: float = PIXEL_VARIANCE,
    method: Literal["fit", "moments"] = "fit",
    max_variance: float = 1e6,
) -> tuple[torch.Tensor, torch.Tensor]:
    """A linear-Gaussian measurement ``z`` ``(B, 2)``, ``R`` ``(B, 2, 2)`` (float64) from a map ``(B, H, W)``.

    ``p(s) = exp(l(s)) / sum_s' exp(l(s'))`` over the grid, with mean ``mu_p`` and covariance ``Sigma_p``.

    * ``"moments"``: ``z = mu_p``, ``R = Sigma_p + floor I``. Because ``p`` is normalised over a bounded grid, a
      flat map gives the covariance of the uniform distribution, ``(H^2 - 1)/12`` per axis, which is
      *information* (it pulls the estimate toward the centre), and a likelihood cut by an edge gives a mean
      biased inward.
    * ``"fit"`` (default): ``z``, ``R`` are the parameters of the Gaussian likelihood ``N(s; z, R)`` whose
      restriction to the grid has exactly the moments of ``p``, i.e. the moment-matching projection of ``p``
      onto the grid-restricted Gaussian family ``q(s) ∝ exp(eta^T s - s^T J s / 2)``, ``R = J^-1``,
      ``z = J^-1 eta``. For a discretised Gaussian map it recovers the Gaussian's own mean and covariance
      (anywhere, even cut by an edge or centred off the grid), so interior maps give ``z = mu_p``,
      ``R = Sigma_p`` as the moments do; a flat map gives ``J = 0``, no information. Directions in which
      ``J`` is below ``1 / max_variance`` (flat, or spread wider than uniform) get variance ``max_variance``
      and ``z`` there is set to ``mu_p``. Maps so sharp that the fit is ill-posed (an eigenvalue of
      ``Sigma_p`` below 0.05 px^2, e.g. -inf off one cell) or where Newton does not converge use the moments,
      and so do maps whose moment Gaussian lies more than 6 standard deviations inside every edge (the grid
      does not cut them, so the fit would return the moments anyway). Then ``R += floor I``.

    ``floor`` (default 1/12 px^2, the variance of a position known to the pixel) keeps ``R`` positive definite.
    Raises ``ValueError`` for a filter whose map is -inf everywhere.
    """
    if method not in ("fit", "moments"):
        raise ValueError(f"method: expected 'fit' or 'moments', got {method!r}")
    check_shape(log_likelihood, "log_likelihood", (None, None, None), "(B, H, W)")
    flat = log_likelihood.double().flatten(1)
    log_z = torch.logsumexp(flat, dim=1)
    if not torch.isfinite(log_z).all():
        raise ValueError(
            f"log_likelihood: filter(s) {(~torch.isfinite(log_z)).nonzero().flatten().tolist()} are -inf "
            "everywhere (or NaN/+inf); a measurement needs some cell with nonzero likelihood"
        )
    return _measurement(flat, log_z, log_likelihood.shape, measurement_floor, method, max_variance)


def _measurement(flat, log_z, shape, measurement_floor, method, max_variance):
    """:func:`likelihood_measurement` of the float64 flattened maps ``flat`` ``(B, H W)`` with their finite
    log-normalisers ``log_z`` (the filters' update has computed both to find degenerate maps)."""
    b, h, w = shape
    log_p = flat - log_z[:, None]
    mean, cov = grid_moments(log_p.exp().view(b, h, w))
    eye = torch.eye(2, dtype=torch.float64, device=flat.device)
    z, r = mean, cov
    if method == "fit":
        sharp = torch.linalg.eigvalsh(cov)[:, 0] < 0.05
        # A map whose moment Gaussian lies 6 sigma inside every edge is not cut by the grid: the fit would
        # return its moments (to < 1e-8), so skip the Newton solve.
        sd = torch.diagonal(cov, dim1=1, dim2=2).sqrt()
        size = torch.tensor([h, w], dtype=torch.float64, device=flat.device)
        interior = (torch.minimum(mean + 0.5, size - 0.5 - mean) > 6 * sd).all(dim=1)
        fit_rows = (~sharp & ~interior).nonzero().flatten()
        if fit_rows.numel():
            eta, j, centre, ok = _fit_grid_gaussian(log_p[fit_rows], mean[fit_rows], cov[fit_rows], h, w)
            lam, vec = torch.linalg.eigh(j)
            informative = lam > 1.0 / max_variance
            v_eta = (vec.transpose(1, 2) @ eta[..., None])[..., 0]
            v_mu = (vec.transpose(1, 2) @ (mean[fit_rows] - centre)[..., None])[..., 0]
            z_eig = torch.where(informative, v_eta / lam.where(informative, torch.ones_like(lam)), v_mu)
            z_fit = centre + (vec @ z_eig[..., None])[..., 0]
            r_fit = vec @ torch.diag_embed(1.0 / lam.clamp_min(1.0 / max_variance)) @ vec.transpose(1, 2)
            z, r = z.clone(), r.clone()
            z[fit_rows] = torch.where(ok[:, None], z_fit, mean[fit_rows])
            r[fit_rows] = torch.where(ok[:, None, None], r_fit, cov[fit_rows])
    r = 0.5 * (r + r.transpose(1, 2)) + measurement_floor * eye
    return z, r


def gaussian_log_grid(mean: torch.Tensor, cov: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """``log N(s; mean, cov)`` at every pixel centre, normalised over the grid: ``(B, H, W)`` float64.

    ``log b(s) = -q(s)/2 - logsumexp_s' (-q(s')/2)``, ``q(s) = (s - mean)^T cov^-1 (s - mean)``, with the 2x2
    precision written out so the quadratic form is a broadcast over rows and columns.
    """
    mean, cov = mean.double(), cov.double()
    a, b, c = cov[:, 0, 0], cov[:, 0, 1], cov[:, 1, 1]
    det = a * c - b * b
    p_rr, p_rc, p_cc = c / det, -b / det, a / det
    dr = torch.arange(h, dtype=torch.float64, device=mean.device)[None] - mean[:, :1]  # (B, H)
    dc = torch.arange(w, dtype=torch.float64, device=mean.device)[None] - mean[:, 1:]  # (B, W)
    q = (
        (p_rr[:, None] * dr * dr)[:, :, None]
        + 2 * p_rc[:, None, None] * dr[:, :, None] * dc[:, None, :]
        + (p_cc[:, None] * dc * dc)[:, None, :]
    )
    log_p = -0.5 * q.flatten(1)
    log_p = log_p - torch.logsumexp(log_p, dim=1, keepdim=True)
    return log_p.view(-1, h, w)


class _GaussianFilter(Filter):
    """Shared machinery of the Kalman comparators; subclasses build and step the filterpy objects."""

    def __init__(
        self,
        observation_model,
        process_noise: float | Any = 0.01,
        measurement_floor: float = PIXEL_VARIANCE,
        transition_noise: float = 0.0,
        measurement: Literal["fit", "moments"] = "fit",
        max_measurement_variance: float = 1e6,
        *,
        on_degenerate: Literal["raise", "reset"] = "raise",
    ):
        if not callable(observation_model):
            raise TypeError(
                "observation_model: expected a callable (observation, action, image) -> (B,H,W), "
                f"got {type(observation_model).__name__}"
            )
        q = np.asarray(process_noise, dtype=np.float64)
        if q.ndim == 0:
            q = float(q) * np.eye(2)
        if q.shape != (2, 2) or not np.isfinite(q).all() or not np.allclose(q, q.T):
            raise ValueError(
                f"process_noise: expected a variance (px^2) or a symmetric 2x2 matrix, got {process_noise!r}"
            )
        if np.linalg.eigvalsh(q)[0] < 0:
            raise ValueError(f"process_noise: expected a positive semi-definite covariance, got {q.tolist()}")
        transition_noise = float(transition_noise)
        if not 0.0 <= transition_noise <= 1.0:
            raise ValueError(f"transition_noise: expected a probability in [0, 1], got {transition_noise}")
        measurement_floor = float(measurement_floor)
        if not (math.isfinite(measurement_floor) and measurement_floor >= 0):
            raise ValueError(f"measurement_floor: expected a variance >= 0 (px^2), got {measurement_floor}")
        if measurement not in ("fit", "moments"):
            raise ValueError(f"measurement: expected 'fit' or 'moments', got {measurement!r}")
        max_measurement_variance = float(max_measurement_variance)
        if not max_measurement_variance > 0:
            raise ValueError(f"max_measurement_variance: expected > 0, got {max_measurement_variance}")
        if on_degenerate not in ("raise", "reset"):
            raise ValueError(f"on_degenerate: expected 'raise' or 'reset', got {on_degenerate!r}")
        self.observation_model = observation_model
        self.process_noise = q
        self.measurement_floor = measurement_floor
        self.transition_noise = transition_noise
        self.measurement = measurement
        self.max_measurement_variance = max_measurement_variance
        self.on_degenerate = on_degenerate
        self._step_mean, step_cov = displacement_moments(transition_noise)
        self._step_q = q[None] + step_cov  # (4, 2, 2) total process noise per action
        self._filters: list = []
        self._prior: tuple[np.ndarray, np.ndarray] | None = None
        self.last_degenerate: torch.Tensor | None = None
        self._cache: torch.Tensor | None = None

    # -- subclass hooks --------------------------------------------------------------------------------
    def _make(self, x: np.ndarray, p: np.ndarray):
        raise NotImplementedError

    def _predict_one(self, f, action: int) -> None:
        raise NotImplementedError

    def _update_one(self, f, z: np.ndarray, r: np.ndarray) -> None:
        f.update(z, R=r)

    supports_active = True

    # -- the interface ----------------------------------------------------------------------------------
    def reset(self, image, prior=None):
        """``x_0, P_0``: the mean and covariance of the prior over pixel centres (uniform: the grid centre
        and ``(H^2 - 1)/12``, ``(W^2 - 1)/12``), plus ``measurement_floor * I`` (which for the uniform prior
        makes ``P_0`` the continuous uniform's ``H^2/12``, and keeps a one-cell prior positive definite)."""
        image = self._begin_episode(image)
        b, h, w = image.shape
        if prior is None:
            prob = torch.full((b, h, w), 1.0 / (h * w), dtype=torch.float64, device=image.device)
        else:
            prob = check_prior(prior, image).double().exp()
        mean, cov = grid_moments(prob)
        cov = cov + self.measurement_floor * torch.eye(2, dtype=torch.float64, device=image.device)
        if torch.linalg.eigvalsh(cov)[:, 0].min() <= 0:
            raise ValueError(
                "prior: a one-cell prior needs measurement_floor > 0 for a positive definite P_0"
            )
        self._prior = (mean.cpu().numpy(), cov.cpu().numpy())
        self._filters = [self._make(self._prior[0][i].copy(), self._prior[1][i].copy()) for i in range(b)]
        self.last_degenerate = torch.zeros(b, dtype=torch.bool, device=image.device)
        self._cache = None
        return self

    def predict(self, action):
        """``x <- E[f(x)]``, ``P <- Cov + Q + Cov[d]`` per filter (linear for the KF, sigma points for the UKF)."""
        action = self._check_action(action)
        rows = None if self._row_mask is None else self._row_mask.tolist()
        for i, (f, a) in enumerate(zip(self._filters, action.tolist(), strict=True)):
            if rows is None or rows[i]:
                self._predict_one(f, a)
        self._cache = None
        return self

    def update(self, observation: Any, action):
        """Kalman update with the measurement ``z, R`` of :func:`likelihood_measurement` (``H = I``)."""
        loglik = self._log_likelihood(observation, action)
        flat = loglik.double().flatten(1)
        log_z = torch.logsumexp(flat, dim=1)
        bad = ~torch.isfinite(log_z)
        rows = None if self._row_mask is None else self._row_mask.to(bad.device)
        if rows is not None:
            bad = bad & rows  # an inactive row's map is measured below (only its update is skipped)
        if bad.any() and self.on_degenerate == "raise":
            raise DegenerateLikelihoodError(bad.nonzero().flatten().tolist())
        # The measurement is computed for the same rows as in the unmasked step, inactive ones included:
        # its batched products round differently with another number of rows. An inactive row's filterpy
        # object is then left as it is.
        good = (torch.isfinite(log_z) if rows is not None else ~bad).nonzero().flatten()
        if good.numel():
            all_good = good.numel() == flat.shape[0]
            z, r = _measurement(
                flat if all_good else flat[good],
                log_z if all_good else log_z[good],
                (good.numel(), *loglik.shape[1:]),
                self.measurement_floor,
                self.measurement,
                self.max_measurement_variance,
            )
            z, r = z.cpu().numpy(), r.cpu().numpy()
            stepped = None if rows is None else rows.tolist()
            for k, i in enumerate(good.tolist()):
                if stepped is None or stepped[i]:
                    self._update_one(self._filters[i], z[k], r[k])
        for i in bad.nonzero().flatten().tolist():
            self._filters[i] = self._make(self._prior[0][i].copy(), self._prior[1][i].copy())
        self.last_degenerate = bad
        self._cache = None
        return self

    @property
    def log_belief(self) -> torch.Tensor:
        """``(B, H, W)`` float32: the Gaussian at the pixel centres, normalised over the grid; finite."""
        self._require_reset()
        if self._cache is None:
            h, w = self.grid_shape
            lb = gaussian_log_grid(self._mean64(), self._cov64(), h, w)
            # exp underflows long before this; the clamp only keeps float32 from rounding to -inf.
            self._cache = lb.clamp_min(-1e30).to(torch.float32)
        return self._cache

    # -- state access ------------------------------------------------------------------------------------
    def _mean64(self) -> torch.Tensor:
        xs = np.stack([np.asarray(f.x, dtype=np.float64).reshape(2) for f in self._filters])
        return torch.from_numpy(xs).to(self.image.device)

    def _cov64(self) -> torch.Tensor:
        ps = np.stack([np.asarray(f.P, dtype=np.float64) for f in self._filters])
        return torch.from_numpy(ps).to(self.image.device)

    @property
    def mean(self) -> torch.Tensor:
        """``(B, 2)`` float64 Gaussian means ``(row, col)`` in pixels."""
        self._require_reset()
        return self._mean64()

    @property
    def covariance(self) -> torch.Tensor:
        """``(B, 2, 2)`` float64 covariances in px^2."""
        self._require_reset()
        return self._cov64()

    def mean_estimate(self) -> torch.Tensor:
        """``(B, 2)`` the posterior mean position ``(row, col)``."""
        return self.mean

    def to(self, device):
        """Move the observation model and the image to ``device`` (the filterpy state lives in numpy);
        the rendered belief then comes out on ``device``."""
        if isinstance(self.observation_model, torch.nn.Module):
            self.observation_model.to(device)
        if self.image is not None:
            self._begin_episode(self.image.to(device))
            self.last_degenerate = self.last_degenerate.to(device)
            self._cache = None
        return self

    def set_state(self, mean, covariance):
        """Replace every filter's ``x`` ``(B, 2)`` and ``P`` ``(B, 2, 2)`` (symmetric positive definite)."""
        self._require_reset()
        b = self.batch_size
        m = as_tensor(mean, "mean")
        c = as_tensor(covariance, "covariance")
        for t, name, shape in ((m, "mean", (b, 2)), (c, "covariance", (b, 2, 2))):
            check_float(t, name)
            check_shape(t, name, shape, str(shape))
            check_finite(t, name)
        c = c.double()
        if not torch.allclose(c, c.transpose(1, 2)) or (torch.linalg.eigvalsh(c)[:, 0] <= 0).any():
            raise ValueError("covariance: expected symmetric positive definite 2x2 matrices")
        m, c = m.double().cpu().numpy(), c.cpu().numpy()
        self._filters = [self._make(m[i].copy(), c[i].copy()) for i in range(b)]
        self._cache = None
        return self


class KalmanFilter(_GaussianFilter):
    """Linear Kalman filter (``filterpy.kalman.KalmanFilter``, ``F = H = I``) over ``(row, col)``.

        predict:  x <- x + (1 - 4n/3) d_a,            P <- P + Q + Cov[d]
        update:   K = P (P + R)^-1,  x <- x + K (z - x),  P <- (I - K) P

    Args:
        observation_model: f_O, a callable ``(observation, action, image) -> (B,H,W)`` log-likelihood.
        process_noise: ``Q``, a variance in px^2 per one-pixel move (or a 2x2 matrix); >= 0.
        measurement_floor: added to ``R`` (and to the prior's covariance), px^2; default 1/12.
        transition_noise: ``n``, the probability a move goes in one of the other three directions.
        measurement: ``"fit"`` or ``"moments"``, see :func:`likelihood_measurement`.
        max_measurement_variance: ``R``'s cap (px^2) along directions the map says nothing about.
        on_degenerate: a map that is -inf everywhere ``"raise"``s :class:`DegenerateLikelihoodError` naming
            the filter, or ``"reset"``s that filter to its prior.

    The KF ignores the grid's edges (its mean can walk off the grid; the rendered belief is still
    normalised over it). See :class:`UnscentedKalmanFilter` for the version that respects them.
    """

    def _make(self, x: np.ndarray, p: np.ndarray):
        f = _FilterpyKF(dim_x=2, dim_z=2)
        f.x = x.reshape(2, 1)
        f.P = p
        f.F = np.eye(2)
        f.H = np.eye(2)
        return f

    def _predict_one(self, f, action: int) -> None:
        f.predict(u=self._step_mean[action].reshape(2, 1), B=np.eye(2), Q=self._step_q[action])

    def __repr__(self) -> str:
        return (
            f"KalmanFilter(process_noise={self.process_noise.tolist()}, measurement_floor={self.measurement_floor}, "
            f"transition_noise={self.transition_noise}, measurement={self.measurement!r})"
        )


class UnscentedKalmanFilter(_GaussianFilter):
    """Unscented Kalman filter (``filterpy.kalman.UnscentedKalmanFilter``) with the grid-boundary motion model.

        f(x) = sum_b p_b clip(x + d_b, (0, 0), (H-1, W-1)),   p_b = 1 - n (b = a), n / 3 (otherwise)
        predict:  sigma points chi_i of N(x, P);  x <- sum_i Wm_i f(chi_i),
                  P <- sum_i Wc_i (f(chi_i) - x)(f(chi_i) - x)^T + Q + Cov[d]
        update:   as the KF (``h(x) = x`` is linear, so the unscented transform is exact there)

    In the interior, where no sigma point is clamped, ``f`` is the KF's linear motion and the two filters
    agree; near an edge the clamped sigma points keep the mean on the grid and shrink the variance across
    the edge. ``Q + Cov[d]`` is the interior's (a boundary-aware process noise would shrink further).

    Sigma points: Van der Merwe's scaled points with ``alpha = 1, beta = 2, kappa = 1`` by default, i.e.
    ``n + lambda = 3`` (Julier's choice for a Gaussian: it matches the fourth moment), so the points sit at
    ``x ± sqrt(3 P)`` and the filter feels an edge within about 1.7 standard deviations. (filterpy's usual
    ``alpha = 1e-3`` would put them at the mean and make the UKF a mere linearisation.) The process noise
    must be positive definite here (the Cholesky factor of ``P`` has to exist after a clamp collapses the
    sigma points). Other arguments as :class:`KalmanFilter`.
    """

    def __init__(
        self,
        observation_model,
        process_noise: float | Any = 0.01,
        measurement_floor: float = PIXEL_VARIANCE,
        transition_noise: float = 0.0,
        measurement: Literal["fit", "moments"] = "fit",
        max_measurement_variance: float = 1e6,
        *,
        alpha: float = 1.0,
        beta: float = 2.0,
        kappa: float = 1.0,
        on_degenerate: Literal["raise", "reset"] = "raise",
    ):
        super().__init__(
            observation_model,
            process_noise,
            measurement_floor,
            transition_noise,
            measurement,
            max_measurement_variance,
            on_degenerate=on_degenerate,
        )
        if np.linalg.eigvalsh(self._step_q).min() <= 0:
            raise ValueError(
                "process_noise: the UKF needs a positive definite process noise (Q + Cov[d] > 0), got "
                f"{self.process_noise.tolist()}"
            )
        self.alpha, self.beta, self.kappa = float(alpha), float(beta), float(kappa)
        self._step_probs = np.empty((NUM_MOVES, NUM_MOVES))
        for a in range(NUM_MOVES):
            self._step_probs[a] = transition_noise / 3.0
            self._step_probs[a, a] = 1.0 - transition_noise
        self._deltas = np.asarray(MOVE_DELTAS, dtype=np.float64)
        self._motion_hi: tuple | None = None

    def motion(self, x: np.ndarray, action: int) -> np.ndarray:
        """``f(x)`` ``(2,)``: the expected next position from ``x`` under ``action`` with the boundary clamp."""
        h, w = self.image.shape[1:] if self.image is not None else self.grid_shape
        if self._motion_hi is None or self._motion_hi[0] != (h, w):  # once per grid size, not per sigma point
            self._motion_hi = ((h, w), np.array([h - 1.0, w - 1.0]))
        nxt = np.clip(np.asarray(x, dtype=np.float64)[None] + self._deltas, 0.0, self._motion_hi[1])  # (4, 2)
        return self._step_probs[action] @ nxt

    def _make(self, x: np.ndarray, p: np.ndarray):
        points = MerweScaledSigmaPoints(2, alpha=self.alpha, beta=self.beta, kappa=self.kappa)
        f = _FilterpyUKF(
            dim_x=2,
            dim_z=2,
            dt=1.0,
            hx=lambda s: np.asarray(s, dtype=np.float64),
            fx=lambda s, dt, action: self.motion(s, action),
            points=points,
        )
        f.x = x.reshape(2)
        f.P = p
        return f

    def _predict_one(self, f, action: int) -> None:
        f.Q = self._step_q[action]
        f.predict(action=action)

    def _update_one(self, f, z: np.ndarray, r: np.ndarray) -> None:
        # filterpy's update reuses the sigma points of the last predict; rebuild them from the current
        # (x, P) so an update straight after reset, or a second update without a predict, is right.
        f.sigmas_f = f.points_fn.sigma_points(f.x, f.P)
        f.update(z, R=r)

    def __repr__(self) -> str:
        return (
            f"UnscentedKalmanFilter(process_noise={self.process_noise.tolist()}, "
            f"measurement_floor={self.measurement_floor}, transition_noise={self.transition_noise}, "
            f"measurement={self.measurement!r}, alpha={self.alpha}, beta={self.beta}, kappa={self.kappa})"
        )


__all__ = [
    "KalmanFilter",
    "UnscentedKalmanFilter",
    "likelihood_measurement",
    "gaussian_log_grid",
    "grid_moments",
    "displacement_moments",
    "PIXEL_VARIANCE",
]
