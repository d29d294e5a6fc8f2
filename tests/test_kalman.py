"""KalmanFilter and UnscentedKalmanFilter: closed-form linear-Gaussian posteriors, the derived motion
moments, the measurement taken from a likelihood map, and where the UKF's grid boundary matters.

Tolerances. The likelihood maps here are Gaussians sampled at the pixel centres. By Poisson summation
the mean and covariance of a Gaussian sampled on the integer lattice differ from the continuous ones by
O(exp(-2 pi^2 sigma^2)), below 1e-16 for sigma >= 1.4 px, and the maps sit more than 8 sigma from every
edge, so truncation costs < 1e-14. What remains is float32: the filter receives the map in float32
(relative rounding 6e-8 of log-values that are O(10) where the mass is), which moves the moments by
~1e-6 px. 1e-4 px (and px^2) is therefore a bound with two orders of margin, and it would still catch a
missing Q, a wrong gain or a transposed coordinate, each an error of order 0.1 px or more.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.stats import multivariate_normal

from tactile_bayes.base import DegenerateLikelihoodError, Filter
from tactile_bayes.kalman import (
    KalmanFilter,
    UnscentedKalmanFilter,
    gaussian_log_grid,
    likelihood_measurement,
)

DELTAS = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])


class MapModel:
    """Observation model whose observation is the log-likelihood map itself, ``(B, H, W)``."""

    def __call__(self, observation, action, image):
        return observation


def gaussian_map(means, covs, h, w) -> torch.Tensor:
    """``log N(s; z_b, R_b)`` (unnormalised) at the pixel centres, float32 ``(B, H, W)``."""
    rr, cc = np.meshgrid(np.arange(h, dtype=float), np.arange(w, dtype=float), indexing="ij")
    out = []
    for z, r in zip(means, covs, strict=True):
        d = np.stack([rr - z[0], cc - z[1]], axis=-1)
        out.append(-0.5 * np.einsum("hwi,ij,hwj->hw", d, np.linalg.inv(r), d))
    return torch.tensor(np.stack(out), dtype=torch.float32)


def product_of_gaussians(m0, p0, z, r):
    """Posterior of prior N(m0, P0) and likelihood N(z; x, R): P = (P0^-1 + R^-1)^-1, m = P (P0^-1 m0 + R^-1 z)."""
    p = np.linalg.inv(np.linalg.inv(p0) + np.linalg.inv(r))
    return p @ (np.linalg.solve(p0, m0) + np.linalg.solve(r, z)), p


H, W = 64, 64
M0 = np.array([[30.2, 25.7], [40.0, 33.5]])
P0 = np.array([[[6.0, 1.5], [1.5, 4.0]], [[3.0, 0.0], [0.0, 5.0]]])
Z = np.array([[33.1, 23.4], [37.6, 36.0]])
R = np.array([[[3.0, -0.5], [-0.5, 2.0]], [[2.0, 0.7], [0.7, 2.5]]])


@pytest.mark.parametrize("cls", [KalmanFilter, UnscentedKalmanFilter])
@pytest.mark.parametrize("measurement", ["fit", "moments"])
def test_update_is_the_product_of_gaussians(cls, measurement):
    f = cls(MapModel(), measurement_floor=0.0, measurement=measurement).reset(torch.zeros(2, H, W))
    f.set_state(torch.tensor(M0), torch.tensor(P0))
    f.update(gaussian_map(Z, R, H, W), torch.tensor([0, 0]))
    for b in range(2):
        m, p = product_of_gaussians(M0[b], P0[b], Z[b], R[b])
        assert f.mean[b].numpy() == pytest.approx(m, abs=1e-4)
        assert f.covariance[b].numpy() == pytest.approx(p, abs=1e-4)


def test_measurement_recovers_the_gaussian():
    z, r = likelihood_measurement(gaussian_map(Z, R, H, W).double(), measurement_floor=0.0)
    assert z.numpy() == pytest.approx(Z, abs=1e-5)
    assert r.numpy() == pytest.approx(R, abs=1e-5)
    z, r = likelihood_measurement(gaussian_map(Z, R, H, W), measurement_floor=0.25)
    assert r.numpy() == pytest.approx(R + 0.25 * np.eye(2), abs=1e-4)


def test_measurement_cut_by_an_edge_or_flat():
    """The fit's reason to exist. A Gaussian likelihood centred one pixel inside the top edge (half its
    mass cut off) or off the grid: "fit" recovers it; the raw moments are biased inward. A flat map: the
    fit says nothing (R = max_variance), the moments give the uniform's (H^2 - 1)/12."""
    zs = np.array([[1.0, 30.0], [-2.0, 20.0]])
    rs = np.array([9.0 * np.eye(2), np.diag([4.0, 6.0])])
    maps = torch.cat([gaussian_map(zs, rs, H, W), torch.zeros(1, H, W)])
    z, r = likelihood_measurement(maps, measurement_floor=0.0)
    assert z[:2].numpy() == pytest.approx(zs, abs=1e-4)
    assert r[:2].numpy() == pytest.approx(rs, abs=1e-3)
    assert torch.allclose(r[2], 1e6 * torch.eye(2, dtype=torch.float64))
    zm, rm = likelihood_measurement(maps, measurement_floor=0.0, method="moments")
    assert (zm[:2, 0] > torch.tensor(zs[:, 0]) + 1.0).all()  # pulled into the grid
    assert (rm[:2, 0, 0] < torch.tensor(rs[:, 0, 0]) * 0.6).all()  # and overconfident
    assert rm[2].numpy() == pytest.approx(np.diag([(H**2 - 1) / 12, (W**2 - 1) / 12]), rel=1e-9)


def test_flat_likelihood_leaves_the_belief_alone():
    kf = KalmanFilter(MapModel()).reset(torch.zeros(2, H, W))
    kf.set_state(torch.tensor(M0), torch.tensor(P0))
    kf.update(torch.zeros(2, H, W), torch.tensor([0, 0]))
    assert kf.mean.numpy() == pytest.approx(M0, abs=1e-4)
    assert kf.covariance.numpy() == pytest.approx(P0, rel=1e-4)
    # the raw moments would have treated "anywhere on the grid" as a measurement of the centre
    mom = KalmanFilter(MapModel(), measurement="moments").reset(torch.zeros(2, H, W))
    mom.set_state(torch.tensor(M0), torch.tensor(P0))
    mom.update(torch.zeros(2, H, W), torch.tensor([0, 0]))
    assert (mom.covariance[:, 0, 0] < torch.tensor(P0[:, 0, 0])).all()


def test_sharp_likelihood_uses_the_floor():
    ll = torch.full((1, H, W), -math.inf)
    ll[0, 10, 50] = 0.0
    z, r = likelihood_measurement(ll)
    assert z.tolist() == [[10.0, 50.0]]
    assert r[0].numpy() == pytest.approx(np.eye(2) / 12, abs=1e-12)


@pytest.mark.parametrize("noise", [0.0, 0.2, 0.75])
def test_predict_adds_the_displacement_and_q(noise):
    """x += E[d], P += Q + Cov[d], with E[d], Cov[d] enumerated here from the four outcomes."""
    q = np.array([[0.3, 0.1], [0.1, 0.2]])
    kf = KalmanFilter(MapModel(), process_noise=q, transition_noise=noise).reset(torch.zeros(4, H, W))
    m0 = np.array([[30.0, 30.0], [10.0, 40.0], [20.5, 20.5], [50.0, 5.0]])
    p0 = np.stack([np.eye(2) * (1 + b) for b in range(4)])
    kf.set_state(torch.tensor(m0), torch.tensor(p0))
    kf.predict(torch.tensor([0, 1, 2, 3]))
    for a in range(4):
        probs = np.full(4, noise / 3)
        probs[a] = 1 - noise
        mean = probs @ DELTAS
        cov = (probs[:, None, None] * np.einsum("ki,kj->kij", DELTAS - mean, DELTAS - mean)).sum(0)
        assert kf.mean[a].numpy() == pytest.approx(m0[a] + mean, abs=1e-12)
        assert kf.covariance[a].numpy() == pytest.approx(p0[a] + q + cov, abs=1e-12)
    if noise == 0.75:  # uniformly random moves: no expected displacement
        assert kf.mean.numpy() == pytest.approx(m0, abs=1e-12)


def test_ukf_equals_kf_in_the_interior():
    q = 0.05
    kf = KalmanFilter(MapModel(), process_noise=q, transition_noise=0.1).reset(torch.zeros(2, H, W))
    ukf = UnscentedKalmanFilter(MapModel(), process_noise=q, transition_noise=0.1).reset(torch.zeros(2, H, W))
    for f in (kf, ukf):
        f.set_state(torch.tensor(M0), torch.tensor(P0))
    rng = np.random.default_rng(0)
    truth = M0.round()
    for _ in range(12):
        a = rng.integers(0, 4, size=2)
        truth = truth + DELTAS[a]
        obs = gaussian_map(truth, R, H, W)
        for f in (kf, ukf):
            f.step(obs, torch.tensor(a))
        assert ukf.mean.numpy() == pytest.approx(kf.mean.numpy(), abs=1e-8)
        assert ukf.covariance.numpy() == pytest.approx(kf.covariance.numpy(), abs=1e-8)
    assert kf.mean.numpy() == pytest.approx(truth, abs=1.0)


def test_ukf_stays_on_the_grid_at_an_edge():
    """Half a pixel below the top edge with P = 4 I, moving NORTH: the KF's mean walks to row -0.5; the
    UKF's sigma points at x +- sqrt(3 P) are clamped at row 0, so its mean stays on the grid, above the
    KF's, and its row variance shrinks. Hand computation with alpha = 1, beta = 2, kappa = 1 (n + lambda = 3,
    weights 1/3 and 1/6): rows of the 5 sigma points 0.5, 0.5 + 2 sqrt 3, 0.5, 0.5 - 2 sqrt 3, 0.5 map to
    0, 2 sqrt 3 - 0.5, 0, 0, 0, so the predicted row is (2 sqrt 3 - 0.5) / 6."""
    q = 0.01
    kf = KalmanFilter(MapModel(), process_noise=q).reset(torch.zeros(1, H, W))
    ukf = UnscentedKalmanFilter(MapModel(), process_noise=q).reset(torch.zeros(1, H, W))
    for f in (kf, ukf):
        f.set_state(torch.tensor([[0.5, 30.0]]), torch.tensor([[[4.0, 0.0], [0.0, 4.0]]]))
        f.predict(torch.tensor([0]))
    s = 2 * math.sqrt(3)
    rows = np.array([0.0, s - 0.5, 0.0, 0.0, 0.0])
    wm = np.array([1 / 3, 1 / 6, 1 / 6, 1 / 6, 1 / 6])
    wc = wm + np.array([2.0, 0, 0, 0, 0])  # Wc_0 = Wm_0 + 1 - alpha^2 + beta
    row = wm @ rows
    assert kf.mean[0, 0].item() == pytest.approx(-0.5)
    assert ukf.mean[0, 0].item() == pytest.approx(row, abs=1e-12)
    assert ukf.mean[0, 0].item() > 0 > kf.mean[0, 0].item()
    assert ukf.covariance[0, 0, 0].item() == pytest.approx(wc @ (rows - row) ** 2 + q, abs=1e-12)
    assert ukf.covariance[0, 0, 0].item() < kf.covariance[0, 0, 0].item()
    assert ukf.mean[0, 1].item() == pytest.approx(30.0)  # the column is far from any edge
    assert ukf.covariance[0, 1, 1].item() == pytest.approx(kf.covariance[0, 1, 1].item())


def test_reset_moment_matches_the_prior():
    h, w = 16, 24
    kf = KalmanFilter(MapModel()).reset(torch.zeros(2, h, w))
    assert kf.mean.numpy() == pytest.approx(np.array([[(h - 1) / 2, (w - 1) / 2]] * 2))
    # discrete uniform (H^2 - 1)/12 plus the 1/12 floor = the continuous uniform's H^2/12
    assert kf.covariance[0].numpy() == pytest.approx(np.diag([h**2 / 12, w**2 / 12]))
    prior = torch.zeros(2, h, w)
    prior[0, 3, 5] = 1.0
    prior[1, 2, 2], prior[1, 6, 10] = 1.0, 1.0
    ukf = UnscentedKalmanFilter(MapModel()).reset(torch.zeros(2, h, w), prior)
    assert ukf.mean.numpy() == pytest.approx(np.array([[3.0, 5.0], [4.0, 6.0]]))
    assert ukf.covariance[0].numpy() == pytest.approx(np.eye(2) / 12)
    assert ukf.covariance[1].numpy() == pytest.approx(np.array([[4.0, 8.0], [8.0, 16.0]]) + np.eye(2) / 12)


def test_rendered_belief():
    kf = KalmanFilter(MapModel()).reset(torch.zeros(3, 12, 10))
    means = torch.tensor([[4.2, 6.7], [-30.0, 50.0], [5.0, 5.0]], dtype=torch.float64)
    covs = torch.tensor(
        [[[2.0, 0.6], [0.6, 1.0]], [[1.0, 0.0], [0.0, 1.0]], [[1e-6, 0.0], [0.0, 1e-6]]], dtype=torch.float64
    )
    kf.set_state(means, covs)
    lb = kf.log_belief
    assert lb.shape == (3, 12, 10) and lb.dtype == torch.float32
    assert torch.isfinite(lb).all()
    assert torch.allclose(kf.belief.sum(dim=(1, 2)), torch.ones(3), atol=1e-5)
    rr, cc = np.meshgrid(np.arange(12), np.arange(10), indexing="ij")
    pts = np.stack([rr, cc], -1).reshape(-1, 2)
    ref = multivariate_normal(means[0].numpy(), covs[0].numpy()).logpdf(pts)
    ref = ref - np.logaddexp.reduce(ref)
    assert lb[0].flatten().numpy() == pytest.approx(ref, abs=1e-5)
    assert kf.map_estimate().tolist() == [[4, 7], [0, 9], [5, 5]]
    assert torch.isfinite(kf.entropy()).all() and kf.entropy()[2].item() < 1e-3
    g = gaussian_log_grid(means, covs, 12, 10)
    assert torch.allclose(g.exp().sum(dim=(1, 2)), torch.ones(3, dtype=torch.float64))


@pytest.mark.parametrize("cls", [KalmanFilter, UnscentedKalmanFilter])
def test_degenerate_likelihood(cls):
    ll = torch.zeros(3, 8, 8)
    ll[2] = -math.inf
    f = cls(MapModel()).reset(torch.zeros(3, 8, 8))
    with pytest.raises(DegenerateLikelihoodError, match=r"\[2\]") as err:
        f.update(ll, torch.tensor([0, 0, 0]))
    assert err.value.indices == [2]
    g = cls(MapModel(), on_degenerate="reset").reset(torch.zeros(3, 8, 8))
    prior_mean, prior_cov = g.mean.clone(), g.covariance.clone()
    g.set_state(torch.full((3, 2), 2.0), torch.eye(2).expand(3, 2, 2) * 3)
    g.update(ll, torch.tensor([0, 0, 0]))
    assert g.last_degenerate.tolist() == [False, False, True]
    assert torch.allclose(g.mean[2], prior_mean[2]) and torch.allclose(g.covariance[2], prior_cov[2])
    assert not torch.allclose(g.mean[0], prior_mean[0])
    assert torch.isfinite(g.log_belief).all()


@pytest.mark.parametrize("cls", [KalmanFilter, UnscentedKalmanFilter])
def test_extreme_likelihoods_stay_finite(cls):
    f = cls(MapModel()).reset(torch.zeros(2, 16, 16))
    ll = torch.full((2, 16, 16), -1e4)
    ll[0, 3, 4] = 0.0
    ll[1] = -math.inf
    ll[1, 12, 1] = 0.0
    for _ in range(50):
        f.update(ll, torch.tensor([0, 0]))
        assert torch.isfinite(f.log_belief).all()
    assert torch.allclose(f.belief.sum(dim=(1, 2)), torch.ones(2), atol=1e-5)
    assert f.map_estimate().tolist() == [[3, 4], [12, 1]]


def test_interface_and_bad_input():
    for cls in (KalmanFilter, UnscentedKalmanFilter):
        f = cls(MapModel())
        assert isinstance(f, Filter)
        with pytest.raises(RuntimeError, match="reset"):
            _ = f.log_belief
        f.reset(torch.zeros(2, 8, 8))
        with pytest.raises(ValueError, match="0..3"):
            f.predict(torch.tensor([0, 5]))
        with pytest.raises(TypeError, match="integer"):
            f.predict(torch.tensor([0.0, 1.0]))
        nan = torch.zeros(2, 8, 8)
        nan[0, 1, 1] = math.nan
        with pytest.raises(ValueError, match="NaN"):
            f.update(nan, torch.tensor([0, 0]))
        with pytest.raises(ValueError, match="shape"):
            f.update(torch.zeros(2, 8, 7), torch.tensor([0, 0]))
        with pytest.raises(ValueError, match="prior"):
            f.reset(torch.zeros(2, 8, 8), -torch.ones(2, 8, 8))
        with pytest.raises(ValueError, match="positive definite"):
            f.set_state(torch.zeros(2, 2), torch.zeros(2, 2, 2))
    with pytest.raises(ValueError, match="process_noise"):
        KalmanFilter(MapModel(), process_noise=-1.0)
    with pytest.raises(ValueError, match="process_noise"):
        UnscentedKalmanFilter(MapModel(), process_noise=0.0)
    with pytest.raises(ValueError, match="transition_noise"):
        KalmanFilter(MapModel(), transition_noise=2.0)
    with pytest.raises(ValueError, match="measurement"):
        KalmanFilter(MapModel(), measurement="median")
    with pytest.raises(ValueError, match="-inf everywhere"):
        likelihood_measurement(torch.full((1, 4, 4), -math.inf))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@pytest.mark.parametrize("cls", [KalmanFilter, UnscentedKalmanFilter])
def test_cuda_tensors(cls):
    def run(device):
        f = cls(MapModel()).reset(torch.zeros(2, H, W, device=device))
        f.step(gaussian_map(Z, R, H, W).to(device), torch.tensor([0, 2], device=device))
        return f

    cpu, gpu = run("cpu"), run("cuda")
    assert gpu.log_belief.device.type == "cuda"
    assert torch.allclose(cpu.mean, gpu.mean, atol=1e-6)
    assert torch.allclose(cpu.belief, gpu.belief.cpu(), atol=1e-5)
