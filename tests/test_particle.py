"""ParticleFilter and its resampling schemes.

Resampling is checked statistically against the defining property (expected copies of particle i is
N w_i) and against filterpy.monte_carlo's reference implementations on the same weights; the filter
against a known Gaussian likelihood, extreme and degenerate likelihoods, and its own determinism.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from filterpy import monte_carlo

from tactile_bayes.base import DegenerateLikelihoodError, Filter
from tactile_bayes.particle import (
    RESAMPLERS,
    ParticleFilter,
    bilinear_log_likelihood,
    effective_sample_size,
    residual_resample,
    systematic_resample,
)

SCHEMES = ["systematic", "stratified", "residual", "multinomial"]
FILTERPY = {
    "systematic": monte_carlo.systematic_resample,
    "stratified": monte_carlo.stratified_resample,
    "residual": monte_carlo.residual_resample,
    "multinomial": monte_carlo.multinomial_resample,
}
N = 40  # particles in the resampling tests
M = 4000  # replicate resamplings of ours (one batched call)
M_FP = 1500  # replicate resamplings with filterpy (a Python loop each)


class MapModel:
    """Observation model whose observation is the log-likelihood map itself, ``(B, H, W)``."""

    def __call__(self, observation, action, image):
        return observation


def test_weights() -> np.ndarray:
    """Skewed weights: some particles worth several copies, many worth a fraction, one worth nothing."""
    rng = np.random.default_rng(0)
    w = rng.gamma(0.5, size=N)
    w[5] = 0.0
    w[11] = 0.12 * w.sum() / 0.88  # 12% of the mass: about 4.8 copies
    return w / w.sum()


test_weights.__test__ = False  # a helper, not a test


def our_counts(scheme: str, w: np.ndarray, seed: int = 0) -> np.ndarray:
    with np.errstate(divide="ignore"):  # log 0 = -inf for the zero-weight particle, on purpose
        logw = torch.from_numpy(np.log(w)).float().expand(M, N)
    idx = RESAMPLERS[scheme](logw, torch.Generator().manual_seed(seed))
    assert idx.shape == (M, N) and idx.dtype == torch.long
    counts = torch.zeros(M, N, dtype=torch.float64).scatter_add_(
        1, idx, torch.ones(M, N, dtype=torch.float64)
    )
    return counts.numpy()


def filterpy_counts(scheme: str, w: np.ndarray) -> np.ndarray:
    # filterpy draws from numpy's legacy global generator, so that is the one to seed (and restore)
    state = np.random.get_state()  # noqa: NPY002
    np.random.seed(1)  # noqa: NPY002
    try:
        return np.stack([np.bincount(FILTERPY[scheme](w), minlength=N) for _ in range(M_FP)]).astype(float)
    finally:
        np.random.set_state(state)  # noqa: NPY002


def fixed_residual_counts(w: np.ndarray) -> np.ndarray:
    """Residual resampling as Liu & Chen define it: floor(N w_i) copies, then R = N - sum floor draws from
    the residuals N w_i - floor(N w_i). filterpy 2.0's residual_resample takes the residuals as
    w_i - floor(N w_i) instead (rlabbe/filterpy#290, open), which is biased, so its random part is not
    a reference; this is its algorithm with that one term corrected."""
    copies = np.floor(N * w)
    resid = N * w - copies
    extra = np.random.default_rng(1).multinomial(int(N - copies.sum()), resid / resid.sum(), size=M_FP)
    return copies[None] + extra


@pytest.fixture(scope="module")
def counts():
    w = test_weights()
    out = {s: (our_counts(s, w), filterpy_counts(s, w)) for s in SCHEMES}
    out["filterpy_residual"] = out["residual"][1]
    out["residual"] = (out["residual"][0], fixed_residual_counts(w))
    return w, out


def test_filterpy_residual_is_biased_ours_is_not(counts):
    """Why the residual comparison uses the corrected reference: on these weights filterpy's residual
    resampler gives the heaviest particle far more than N w_i copies on average; its deterministic part
    (at least floor(N w_i) copies of each) is right, as is ours."""
    w, c = counts
    fp = c["filterpy_residual"]
    assert (fp >= np.floor(N * w - 1e-9)).all()
    tol = 5 * np.sqrt(N * w * (1 - w) / M_FP)
    assert (np.abs(fp.mean(axis=0) - N * w) > tol).any()
    assert np.abs(c["residual"][0].mean(axis=0) - N * w).max() < np.abs(fp.mean(axis=0) - N * w).max() / 10


@pytest.mark.parametrize("scheme", SCHEMES)
def test_resampling_is_unbiased(counts, scheme):
    """E[copies_i] = N w_i. Every scheme's copy-count variance is at most multinomial's N w (1 - w), so the
    mean of M replicates is within 5 sqrt(N w (1 - w) / M) of N w_i (per particle, fixed seed)."""
    w, c = counts
    ours, _ = c[scheme]
    assert (ours.sum(axis=1) == N).all()
    expected = N * w
    tol = 5 * np.sqrt(N * w * (1 - w) / M) + 1e-9
    assert np.all(np.abs(ours.mean(axis=0) - expected) <= tol), np.abs(ours.mean(axis=0) - expected) / tol
    assert (ours[:, 5] == 0).all()  # a zero-weight particle is never copied


@pytest.mark.parametrize("scheme", SCHEMES)
def test_copy_counts_match_filterpy(counts, scheme):
    """Same weights through filterpy's reference (residual: see fixed_residual_counts): the mean and the
    variance of each particle's copy count agree within 5 standard errors. For the sample variance the
    first-order SE^2 = (mu_4 - s^4) / M vanishes for a two-valued count with P = 1/2 (systematic), so
    the second-order term of the delta expansion, (xbar - mu)^2 <= (5 SE_mean)^2, is added."""
    w, c = counts
    ours, ref = c[scheme]

    def stats(x):
        mean, var = x.mean(axis=0), x.var(axis=0, ddof=1)
        mu4 = ((x - mean) ** 4).mean(axis=0)
        return mean, var, var / len(x), np.maximum(mu4 - var**2, 0) / len(x)

    m_o, v_o, se_m_o, se_v_o = stats(ours)
    m_f, v_f, se_m_f, se_v_f = stats(ref)
    assert np.all(np.abs(m_o - m_f) <= 5 * np.sqrt(se_m_o + se_m_f) + 1e-9)
    tol_v = 5 * np.sqrt(se_v_o + se_v_f) + 25 * (se_m_o + se_m_f) + 1e-9
    assert np.all(np.abs(v_o - v_f) <= tol_v), (np.abs(v_o - v_f) / tol_v).max()
    # The schemes differ where they should: multinomial is the noisiest, systematic the least noisy.
    total = ours.var(axis=0).sum()
    if scheme == "multinomial":
        assert total == pytest.approx((N * w * (1 - w)).sum(), rel=0.1)
    if scheme == "systematic":
        frac = N * w - np.floor(N * w)
        assert total == pytest.approx((frac * (1 - frac)).sum(), rel=0.1)


def test_copy_count_bounds(counts):
    """Structural guarantees, which filterpy's implementations satisfy too: systematic gives floor or ceil of
    N w_i; residual at least floor(N w_i); stratified within 2 of N w_i."""
    w, c = counts
    nw = N * w
    lo, hi = np.floor(nw - 1e-9), np.ceil(nw + 1e-9)
    for x in c["systematic"]:
        assert ((x >= lo) & (x <= hi)).all()
    for x in c["residual"]:
        assert (x >= lo).all()
    for x in c["stratified"]:
        assert (np.abs(x - nw) < 2).all()
    # multinomial has no such bound: some replicate gives particle 11 (4.8 expected copies) >= 8
    assert (c["multinomial"][0][:, 11] >= 8).any()


def test_resampling_inputs():
    g = torch.Generator().manual_seed(3)
    one = systematic_resample(torch.log(torch.tensor([0.5, 0.25, 0.25])), g)
    assert one.shape == (3,)
    # residual: integral N w gives the deterministic copies only (float64, so N w is exactly integral)
    w = torch.tensor([[0.5, 0.25, 0.25, 0.0]], dtype=torch.float64)
    assert residual_resample(w.log()).tolist() == [[0, 0, 1, 2]]
    for fn in RESAMPLERS.values():
        with pytest.raises(ValueError, match="zero weight"):
            fn(torch.tensor([[0.0, 1.0], [-math.inf, -math.inf]]))
        with pytest.raises(ValueError, match="NaN"):
            fn(torch.tensor([[0.0, math.nan]]))
        with pytest.raises(TypeError, match="floating"):
            fn(torch.tensor([[0, 1]]))
    lw = torch.randn(3, 50)
    for fn in RESAMPLERS.values():
        assert fn(lw).shape == (3, 50)
        assert torch.equal(fn(lw, torch.Generator().manual_seed(5)), fn(lw, torch.Generator().manual_seed(5)))


def _inverse_cdf_reference(w: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """``idx_k = min{i : cdf_i > u_k}`` by brute force (every point against every cumulative weight), a point
    at or past ``cdf_{N-1}`` given to the last particle of positive weight."""
    cdf = w.cumsum(dim=1)
    idx = (cdf[:, None, :] <= points[:, :, None]).sum(dim=2)
    last_positive = torch.stack([row.nonzero().max() for row in w > 0])
    return torch.minimum(idx, last_positive[:, None])


def test_systematic_is_the_inverse_cdf_bit_for_bit():
    """The count-based systematic resampler returns exactly the indices of the inverse CDF at the strata
    points ``(k + u) / N``, on skewed weights, zero weights, weights with integral ``N w_i`` (points falling
    on cumulative values) and a single particle carrying all the mass."""
    g = torch.Generator().manual_seed(7)
    cases = [torch.rand(5, 300, generator=g, dtype=torch.float64) ** 12]
    ints = torch.randint(0, 3, (4, 64), generator=g).double()
    ints[:, 0] += 1
    cases.append(ints)  # N w_i = 64 * count / total: many points land on cumulative values
    half = torch.rand(3, 101, generator=g, dtype=torch.float64)
    half[:, 50:] = 0
    cases.append(half)  # trailing zero weights
    one = torch.zeros(2, 17, dtype=torch.float64)
    one[0, 16], one[1, 0] = 1.0, 1.0
    cases.append(one)
    for raw in cases:
        lw = torch.log(raw / raw.sum(dim=1, keepdim=True))
        b, n = lw.shape
        w = torch.softmax(lw, dim=1)
        for seed in range(20):
            idx = systematic_resample(lw, torch.Generator().manual_seed(seed))
            u = torch.rand((b, 1), generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
            points = (torch.arange(n, dtype=torch.float64) + u) / n
            assert torch.equal(idx, _inverse_cdf_reference(w, points)), (raw.shape, seed)
    # offsets at the ends of [0, 1) on equal weights put points on (or a rounding error away from) every
    # cumulative value: ceil(N cdf - u) is off by one there and the exact comparisons must correct it
    for n in (3, 5, 7, 10, 13, 100, 999, 1000, 4096):
        w = torch.full((1, n), 1.0 / n, dtype=torch.float64)
        for u in (0.0, 2.0**-53, 0.5, 1 - 2.0**-53):
            points = (torch.arange(n, dtype=torch.float64) + u) / n
            idx = systematic_resample(w.log(), offset=u)
            assert torch.equal(idx, _inverse_cdf_reference(torch.softmax(w.log(), 1), points[None])), (n, u)
    with pytest.raises(ValueError, match="offset"):
        systematic_resample(torch.zeros(2, 4), offset=1.0)


def test_effective_sample_size():
    assert effective_sample_size(torch.zeros(2, 10)).tolist() == pytest.approx([10.0, 10.0])
    lw = torch.log(torch.tensor([[0.5, 0.5, 0.0, 0.0]]))
    assert effective_sample_size(lw).item() == pytest.approx(2.0)


# ---------------------------------------------------------------------------------------------------------
# Bilinear likelihood
# ---------------------------------------------------------------------------------------------------------


def test_bilinear_interpolates_the_likelihood():
    g = torch.Generator().manual_seed(0)
    ll = torch.randn(2, 5, 6, generator=g) * 3
    pos = torch.tensor([[[2.0, 3.0], [1.25, 4.5], [0.0, 5.0]], [[3.7, 0.2], [-0.4, 2.0], [4.4, 5.3]]])
    out = bilinear_log_likelihood(ll, pos)
    assert out[0, 0] == ll[0, 2, 3]  # exact at a pixel centre
    assert out[0, 2] == ll[0, 0, 5]
    lik = ll.double().exp()
    # (1.25, 4.5): rows 1,2 with weights .75,.25; cols 4,5 with .5,.5
    want = (0.75 * 0.5 * (lik[0, 1, 4] + lik[0, 1, 5]) + 0.25 * 0.5 * (lik[0, 2, 4] + lik[0, 2, 5])).log()
    assert out[0, 1].item() == pytest.approx(want.item(), abs=1e-5)
    # outside the centre lattice the edge cell is replicated: (-0.4, 2) reads (0, 2); (4.4, 5.3) reads (4, 5)
    assert out[1, 1].item() == pytest.approx(ll[1, 0, 2].item(), abs=1e-6)
    assert out[1, 2].item() == pytest.approx(ll[1, 4, 5].item(), abs=1e-6)
    # a -inf cell removes only its own share; -1e4 maps stay finite
    ll2 = torch.full((1, 3, 3), -1e4)
    ll2[0, 1, 1] = -math.inf
    out2 = bilinear_log_likelihood(ll2, torch.tensor([[[1.0, 1.0], [1.5, 1.0], [0.5, 0.5]]]))
    assert out2[0, 0] == -math.inf
    assert out2[0, 1].item() == pytest.approx(-1e4 + math.log(0.5), abs=1e-2)
    assert out2[0, 2].item() == pytest.approx(-1e4 + math.log(0.75), abs=1e-2)
    assert not torch.isnan(out2).any()


def test_bilinear_matches_brute_force():
    """Against the definition evaluated particle by particle in float64: random positions over and beyond
    the centre lattice, positions on centre lines and at centres, a non-square map with -inf cells."""
    g = torch.Generator().manual_seed(4)
    b, h, w, n = 3, 7, 11, 400
    ll = torch.randn(b, h, w, generator=g) * 4
    ll[torch.rand(b, h, w, generator=g) < 0.15] = -math.inf
    pos = torch.rand(b, n, 2, generator=g) * torch.tensor([h + 1.0, w + 1.0]) - 1.0
    pos[:, :40] = pos[:, :40].round()  # centres (and beyond-edge points clamped onto them)
    pos[:, 40:80, 1] = pos[:, 40:80, 1].round()  # column centre lines
    out = bilinear_log_likelihood(ll, pos)
    lik = ll.double().exp()
    want = torch.empty(b, n, dtype=torch.float64)
    for i in range(b):
        for k in range(n):
            r = min(max(pos[i, k, 0].item(), 0.0), h - 1.0)
            c = min(max(pos[i, k, 1].item(), 0.0), w - 1.0)
            r0, c0 = math.floor(r), math.floor(c)
            fr, fc = r - r0, c - c0
            total = 0.0
            for dr, wr in ((0, 1 - fr), (1, fr)):
                for dc, wc in ((0, 1 - fc), (1, fc)):
                    if wr * wc > 0:
                        total += wr * wc * lik[i, r0 + dr, c0 + dc].item()
            want[i, k] = math.log(total) if total > 0 else -math.inf
    assert torch.equal(torch.isinf(out), torch.isinf(want))
    fin = torch.isfinite(want)
    assert torch.allclose(out[fin].double(), want[fin], atol=1e-4, rtol=1e-5)


# ---------------------------------------------------------------------------------------------------------
# The filter
# ---------------------------------------------------------------------------------------------------------

DELTAS = torch.tensor([[-1, 0], [1, 0], [0, 1], [0, -1]])


def gaussian_map(true: torch.Tensor, h: int, w: int, sigma: float) -> torch.Tensor:
    rr, cc = torch.meshgrid(torch.arange(h).float(), torch.arange(w).float(), indexing="ij")
    d2 = (rr - true[:, 0, None, None]) ** 2 + (cc - true[:, 1, None, None]) ** 2
    return -d2 / (2 * sigma**2)


def make(seed=0, **kw) -> ParticleFilter:
    return ParticleFilter(MapModel(), generator=torch.Generator().manual_seed(seed), **kw)


def test_interface():
    pf = make()
    assert isinstance(pf, Filter)
    for name in ("reset", "predict", "update", "step", "map_estimate", "entropy"):
        assert callable(getattr(pf, name))
    with pytest.raises(RuntimeError, match="reset"):
        _ = pf.log_belief
    # the shared interface behaves: a uniform start, then one step onto a sharp likelihood
    b, h, w = 2, 8, 8
    assert pf.reset(torch.zeros(b, h, w)) is pf
    bel = pf.belief
    assert bel.shape == (b, h, w) and torch.allclose(bel.sum(dim=(1, 2)), torch.ones(b), atol=1e-5)
    assert (bel > 0).float().mean() > 0.9  # particles cover the grid
    h0 = pf.entropy()
    assert h0.shape == (b,) and (h0 <= math.log(h * w) + 1e-4).all() and (h0 > math.log(h * w) - 0.5).all()
    peak = torch.tensor([[3, 5], [6, 1]])
    assert pf.step(gaussian_map(peak, h, w, 0.3), torch.tensor([0, 2])) is pf
    assert torch.equal(pf.map_estimate(), peak)
    assert (pf.entropy() < h0 - 2).all()


@pytest.mark.parametrize("scheme", SCHEMES)
def test_converges_to_the_true_pixel(scheme):
    """A random walk observed through a sigma = 1.5 px Gaussian likelihood: after 30 moves the MAP cell of
    every filter is within L1 <= 1 of the truth and the posterior mean within 0.5 px."""
    b, h, w = 6, 32, 32
    pf = make(1, num_particles=1000, resampling=scheme).reset(torch.zeros(b, h, w))
    g = torch.Generator().manual_seed(2)
    true = torch.randint(4, 28, (b, 2), generator=g)
    for _ in range(30):
        a = torch.randint(0, 4, (b,), generator=g)
        true = (true + DELTAS[a]).clamp(0, h - 1)
        pf.step(gaussian_map(true, h, w, 1.5), a)
    l1 = (pf.map_estimate() - true).abs().sum(dim=1)
    assert (l1 <= 1).all(), l1
    assert ((pf.mean_estimate() - true).norm(dim=1) < 0.5).all()
    b_ = pf.belief
    assert torch.allclose(b_.sum(dim=(1, 2)), torch.ones(b), atol=1e-5)
    assert pf.num_resamples.min() >= 1


def test_same_seed_bit_identical_and_seed_matters():
    def run(seed):
        pf = make(seed, transition_noise=0.1, resampling="residual").reset(torch.zeros(3, 16, 16))
        g = torch.Generator().manual_seed(9)
        true = torch.tensor([[3, 4], [8, 8], [12, 2]])
        for _ in range(15):
            a = torch.randint(0, 4, (3,), generator=g)
            true = (true + DELTAS[a]).clamp(0, 15)
            pf.step(gaussian_map(true, 16, 16, 2.0), a)
        return pf

    a, b, c = run(0), run(0), run(1)
    assert torch.equal(a.positions, b.positions)
    assert torch.equal(a.log_weights, b.log_weights)
    assert torch.equal(a.log_belief, b.log_belief)
    assert not torch.equal(a.positions, c.positions)


def test_update_matches_the_equations_at_the_benchmark_size():
    """Updates of 8 filters of 1,000 particles on 64 x 64 maps (the benchmark's case, where the filter takes
    its fast paths: the shared exp for log_z, ESS and weights; every filter resampling at once, or some) against
    the equations evaluated with the public functions: ``log w + log L(x) - logsumexp`` (to 1e-5), the ESS
    decision, and on the resampled filters the positions ``systematic_resample`` picks with the same generator
    (exact). Run twice: bit for bit the same."""
    b, n = 8, 1000

    def run(threshold):
        g1, g2 = torch.Generator().manual_seed(11), torch.Generator().manual_seed(11)
        pf = ParticleFilter(MapModel(), num_particles=n, motion_noise=0.0, ess_threshold=threshold, generator=g1)
        pf.reset(torch.zeros(b, 64, 64))
        torch.rand((b, n, 2), generator=g2, dtype=torch.float64)  # the prior's draw
        gm = torch.Generator().manual_seed(12)
        for step in range(6):
            ll = torch.randn(b, 64, 64, generator=gm) * 2
            if step % 2:
                ll[::3] = 0.0  # flat: those filters keep their weights (uniform ones do not resample)
            pos0, lw0 = pf.positions.clone(), pf.log_weights.clone()
            lw = lw0 + bilinear_log_likelihood(ll, pos0)
            lw = lw - torch.logsumexp(lw, dim=1, keepdim=True)
            need = effective_sample_size(lw) < threshold * n
            before = pf.num_resamples.clone()
            pf.update(ll, torch.zeros(b, dtype=torch.long))
            assert torch.equal(pf.num_resamples - before, need.long())
            keep = ~need
            assert torch.equal(pf.positions[keep], pos0[keep])
            assert torch.allclose(pf.log_weights[keep], lw[keep], atol=1e-5, rtol=0)
            if need.any():
                rows = need.nonzero().flatten()
                idx = systematic_resample(lw[rows], generator=g2)
                assert torch.equal(pf.positions[rows], pos0[rows].gather(1, idx[..., None].expand(-1, -1, 2)))
                assert torch.equal(pf.log_weights[rows], torch.full((len(rows), n), -math.log(n)))
        return pf

    for threshold in (1.0, 0.5):
        a, c = run(threshold), run(threshold)
        assert torch.equal(a.positions, c.positions) and torch.equal(a.log_weights, c.log_weights)
        assert 0 < int(a.num_resamples.sum()) < 6 * b


def test_step_is_predict_then_update_and_the_state_is_never_reused():
    """``step`` checks the action once and draws what ``predict`` then ``update`` draw; the filter reuses work
    buffers between updates, but a state tensor a caller keeps is never written again."""

    def run(use_step: bool, resampling: str):
        pf = make(5, transition_noise=0.1, ess_threshold=0.7, resampling=resampling).reset(
            torch.zeros(3, 16, 12)
        )
        g = torch.Generator().manual_seed(4)
        kept = []
        for k in range(12):
            a = torch.randint(0, 4, (3,), generator=g)
            ll = gaussian_map(torch.tensor([[3 + k % 5, 4], [8, 8], [12, 2]]), 16, 12, 2.0)
            if use_step:
                pf.step(ll, a)
            else:
                pf.predict(a)
                kept.append((pf.positions, pf.positions.clone()))
                pf.update(ll, a)
            kept.append((pf.positions, pf.positions.clone()))
            kept.append((pf.log_weights, pf.log_weights.clone()))
        return pf, kept

    for resampling in ("systematic", "stratified"):
        (a, kept_a), (b, kept_b) = run(True, resampling), run(False, resampling)
        assert torch.equal(a.positions, b.positions) and torch.equal(a.log_weights, b.log_weights)
        assert torch.equal(a.num_resamples, b.num_resamples) and int(a.num_resamples.sum()) > 0
        for ref, copy in kept_a + kept_b:
            assert torch.equal(ref, copy)


def test_reset_samples_the_prior():
    h, w = 6, 7
    pf = make(num_particles=4000)
    pf.reset(torch.zeros(1, h, w))
    pos = pf.positions
    assert pos.shape == (1, 4000, 2) and pos.dtype == torch.float32
    assert (pos >= -0.5).all() and (pos[..., 0] < h - 0.5).all() and (pos[..., 1] < w - 0.5).all()
    assert pf.weights.sum().item() == pytest.approx(1.0)
    prior = torch.zeros(2, h, w)
    prior[0, 2, 3] = 1.0
    prior[1, 0, 0], prior[1, 5, 6] = 1.0, 3.0  # unnormalised: 1/4 and 3/4
    pf.reset(torch.zeros(2, h, w), prior)
    cell = (pf.positions + 0.5).floor().long()
    assert (cell[0] == torch.tensor([2, 3])).all()
    in_a = (cell[1] == torch.tensor([0, 0])).all(dim=1).sum().item()
    in_b = (cell[1] == torch.tensor([5, 6])).all(dim=1).sum().item()
    assert in_a + in_b == 4000
    assert in_a / 4000 == pytest.approx(0.25, abs=5 * math.sqrt(0.25 * 0.75 / 4000))
    # offsets are uniform inside the cell: the mean offset is 0, the variance 1/12
    off = pf.positions[0] - torch.tensor([2.0, 3.0])
    assert off.mean(dim=0).abs().max().item() < 5 * math.sqrt(1 / 12 / 4000)
    assert off.var(dim=0).tolist() == pytest.approx([1 / 12, 1 / 12], rel=0.1)
    assert pf.map_estimate()[0].tolist() == [2, 3]


def test_predict_moves_one_pixel_and_stays_on_the_grid():
    pf = make(num_particles=2, motion_noise=0.0).reset(torch.zeros(4, 5, 5))
    pf.set_particles(
        torch.tensor(
            [
                [[0.2, 2.0], [1.3, 2.4]],
                [[4.1, 1.0], [3.0, 0.0]],
                [[2.0, 4.4], [2.0, 3.49]],
                [[1.0, -0.3], [1.0, 0.6]],
            ]
        )
    )
    before = pf.positions.clone()
    pf.predict(torch.tensor([0, 1, 2, 3]))  # N, S, E, W
    want = torch.tensor(
        [
            [[0.2, 2.0], [0.3, 2.4]],  # cell 0 going north stays put; cell 1 moves
            [[4.1, 1.0], [4.0, 0.0]],  # cell 4 going south stays put
            [[2.0, 4.4], [2.0, 4.49]],  # col 4 going east stays; col 3 moves
            [[1.0, -0.3], [1.0, -0.4]],  # col 0 going west stays; col 1 moves
        ]
    )
    assert torch.allclose(pf.positions, want, atol=1e-6), (before, pf.positions)


def test_predict_on_a_non_square_grid_follows_the_stay_rule():
    """Particle by particle: a move is taken when the destination cell ``floor(x + d + 1/2)`` is on the
    7 x 11 grid, else the particle stays; ``positions`` stays a ``(B, N, 2)`` tensor."""
    g = torch.Generator().manual_seed(6)
    h, w, b, n = 7, 11, 4, 300
    pf = make(num_particles=n, motion_noise=0.0).reset(torch.zeros(b, h, w))
    start = torch.rand(b, n, 2, generator=g) * torch.tensor([h - 1e-2, w - 1e-2]) - 0.5
    start[:, :30] = torch.tensor([0.0, 0.0])
    start[:, 30:60] = torch.tensor([h - 1.0, w - 1.0])
    pf.set_particles(start)
    action = torch.tensor([0, 1, 2, 3])
    pf.predict(action)
    assert pf.positions.shape == (b, n, 2)
    for i in range(b):
        d = DELTAS[action[i]].float()
        for k in range(n):
            moved = start[i, k] + d
            cell = torch.floor(moved + 0.5)
            on = 0 <= cell[0] < h and 0 <= cell[1] < w
            assert torch.equal(pf.positions[i, k], moved if on else start[i, k]), (i, k)


def test_update_validates_cheaply_but_still_names_the_problem():
    pf = make().reset(torch.zeros(2, 5, 5))
    inf = torch.zeros(2, 5, 5)
    inf[0, 1, 3] = math.inf
    with pytest.raises(ValueError, match=r"\+inf at \(filter, row, col\) = \(0, 1, 3\)"):
        pf.update(inf, torch.tensor([0, 0]))
    with pytest.raises(TypeError, match="floating"):
        pf.update(torch.zeros(2, 5, 5, dtype=torch.long), torch.tensor([0, 0]))
    with pytest.raises(ValueError, match="0..3"):
        pf.update(torch.zeros(2, 5, 5), torch.tensor([0, 7]))
    # a list or an int32 tensor of actions is accepted and acts as the long tensor would
    a, b = make(3).reset(torch.zeros(2, 5, 5)), make(3).reset(torch.zeros(2, 5, 5))
    ll = gaussian_map(torch.tensor([[1, 1], [3, 2]]), 5, 5, 1.0)
    a.step(ll, [1, 2])
    b.step(ll.double(), torch.tensor([1, 2], dtype=torch.int32))
    assert torch.equal(a.positions, b.positions) and torch.equal(a.log_weights, b.log_weights)


def test_transition_noise_and_jitter_statistics():
    n, noise = 20000, 0.3
    pf = make(4, num_particles=n, motion_noise=0.0, transition_noise=noise).reset(torch.zeros(1, 64, 64))
    start = torch.full((1, n, 2), 32.0)
    pf.set_particles(start)
    pf.predict(torch.tensor([2]))  # EAST
    d = (pf.positions - start)[0].round().long()
    frac = [((d == DELTAS[k]).all(dim=1)).float().mean().item() for k in range(4)]
    sd = lambda p: 5 * math.sqrt(p * (1 - p) / n)  # noqa: E731
    assert frac[2] == pytest.approx(1 - noise, abs=sd(1 - noise))
    for k in (0, 1, 3):
        assert frac[k] == pytest.approx(noise / 3, abs=sd(noise / 3))
    pf = make(5, num_particles=n, motion_noise=0.25).reset(torch.zeros(1, 64, 64))
    pf.set_particles(start)
    pf.predict(torch.tensor([1]))  # SOUTH
    step = (pf.positions - start)[0]
    assert step.mean(dim=0).tolist() == pytest.approx([1.0, 0.0], abs=5 * 0.25 / math.sqrt(n))
    assert step.std(dim=0).tolist() == pytest.approx([0.25, 0.25], rel=0.05)


def test_belief_rendering():
    h, w = 4, 5
    eps = 1e-3
    pf = make(num_particles=3, belief_floor=eps).reset(torch.zeros(1, h, w))
    pf.set_particles(
        torch.tensor([[[0.0, 0.0], [2.4, 3.4], [2.6, 1.0]]]), torch.tensor([[5.0, 3.0, 2.0]]).log()
    )
    hist = torch.zeros(h, w)
    hist[0, 0], hist[2, 3], hist[3, 1] = 0.5, 0.3, 0.2
    want = (1 - eps) * hist + eps / (h * w)
    assert torch.allclose(pf.belief[0], want, atol=1e-7)
    assert pf.map_estimate().tolist() == [[0, 0]]
    pf = make(num_particles=3, belief_floor=eps, render="bilinear").reset(torch.zeros(1, h, w))
    pf.set_particles(
        torch.tensor([[[0.0, 0.0], [2.4, 3.4], [2.6, 1.0]]]), torch.tensor([[5.0, 3.0, 2.0]]).log()
    )
    bil = torch.zeros(h, w)
    bil[0, 0] = 0.5
    bil[2, 3], bil[3, 3], bil[2, 4], bil[3, 4] = 0.3 * 0.36, 0.3 * 0.24, 0.3 * 0.24, 0.3 * 0.16
    bil[2, 1], bil[3, 1] = 0.2 * 0.4, 0.2 * 0.6
    assert torch.allclose(pf.belief[0], (1 - eps) * bil + eps / (h * w), atol=1e-6)
    ent = pf.entropy()
    assert torch.isfinite(ent).all() and ent.item() > 0


@pytest.mark.parametrize("render", ["nearest", "bilinear"])
def test_extreme_likelihoods_stay_finite(render):
    b, h, w = 2, 8, 8
    pf = make(3, num_particles=1000, render=render).reset(torch.zeros(b, h, w))
    ll = torch.full((b, h, w), -1e4)
    ll[0, 3, 4] = 0.0
    ll[1] = -math.inf
    ll[1, 6, 1] = 0.0
    for _ in range(3):
        pf.update(ll, torch.tensor([0, 0]))
        lb = pf.log_belief
        assert torch.isfinite(lb).all()
        assert (pf.belief > 0).all()
        assert torch.allclose(pf.belief.sum(dim=(1, 2)), torch.ones(b), atol=1e-5)
    assert pf.map_estimate().tolist() == [[3, 4], [6, 1]]
    # a particle filter cannot represent the region the likelihood rules out: at most the floor is there
    far = pf.belief[1].clone()
    far[5:8, 0:3] = 0
    assert far.max().item() <= pf.belief_floor / (h * w) + 1e-9


def test_degenerate_raises_with_the_index():
    pf = make().reset(torch.zeros(3, 6, 6))
    ll = torch.zeros(3, 6, 6)
    ll[1] = -math.inf
    before = pf.positions.clone()
    with pytest.raises(DegenerateLikelihoodError, match=r"\[1\]") as err:
        pf.update(ll, torch.tensor([0, 1, 2]))
    assert err.value.indices == [1]
    assert torch.equal(pf.positions, before)  # the failed update changed nothing


def test_degenerate_reset_restarts_from_the_prior():
    h, w = 6, 6
    prior = torch.zeros(2, h, w)
    prior[:, 4, 1] = 1.0
    pf = make(on_degenerate="reset", motion_noise=0.0).reset(torch.zeros(2, h, w), prior)
    ll = gaussian_map(torch.tensor([[4, 1], [4, 1]]), h, w, 1.0)
    pf.predict(torch.tensor([2, 2]))  # both move east into cell (4, 2)
    ll[1] = -math.inf
    pf.update(ll, torch.tensor([2, 2]))
    assert pf.last_degenerate.tolist() == [False, True]
    cell = (pf.positions + 0.5).floor().long()
    assert (cell[1] == torch.tensor([4, 1])).all()  # back at the prior's cell
    assert (cell[0] == torch.tensor([4, 2])).all()  # the other filter moved on and was updated
    assert torch.allclose(pf.log_weights[1], torch.full((pf.num_particles,), -math.log(pf.num_particles)))
    assert torch.isfinite(pf.log_belief).all()


def test_ess_threshold_controls_resampling():
    ll = gaussian_map(torch.tensor([[5, 5]]), 12, 12, 2.0)
    never = make(ess_threshold=0.0).reset(torch.zeros(1, 12, 12))
    always = make(ess_threshold=1.0).reset(torch.zeros(1, 12, 12))
    for _ in range(3):
        never.update(ll, torch.tensor([0]))
        always.update(ll, torch.tensor([0]))
    assert never.num_resamples.item() == 0
    assert never.effective_sample_size().item() < 0.5 * never.num_particles
    assert always.num_resamples.item() == 3
    assert always.effective_sample_size().item() == pytest.approx(always.num_particles, rel=1e-4)


def test_bad_input():
    with pytest.raises(ValueError, match="resampling"):
        make(resampling="roulette")
    with pytest.raises(ValueError, match="num_particles"):
        make(num_particles=0)
    with pytest.raises(ValueError, match="transition_noise"):
        make(transition_noise=1.5)
    with pytest.raises(ValueError, match="ess_threshold"):
        make(ess_threshold=-0.1)
    with pytest.raises(ValueError, match="belief_floor"):
        make(belief_floor=0.0)
    with pytest.raises(TypeError, match="generator"):
        ParticleFilter(MapModel(), generator=0)
    with pytest.raises(TypeError, match="observation_model"):
        ParticleFilter(None)
    pf = make().reset(torch.zeros(2, 5, 5))
    with pytest.raises(ValueError, match="prior"):
        pf.reset(torch.zeros(2, 5, 5), torch.ones(2, 4, 5))
    with pytest.raises(ValueError, match="shape"):
        pf.reset(torch.zeros(5, 5))
    with pytest.raises(TypeError, match="floating"):
        pf.reset(torch.zeros(2, 5, 5, dtype=torch.long))
    with pytest.raises(ValueError, match="0..3"):
        pf.predict(torch.tensor([0, 4]))
    with pytest.raises(TypeError, match="integer"):
        pf.predict(torch.tensor([0.0, 1.0]))
    with pytest.raises(ValueError, match="shape"):
        pf.predict(torch.tensor([0, 1, 2]))
    nan = torch.zeros(2, 5, 5)
    nan[1, 2, 2] = math.nan
    with pytest.raises(ValueError, match="NaN"):
        pf.update(nan, torch.tensor([0, 0]))
    with pytest.raises(ValueError, match="shape"):
        pf.update(torch.zeros(2, 5, 4), torch.tensor([0, 0]))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_with_a_cpu_generator_matches_cpu():
    def run(device):
        pf = make(11, transition_noise=0.1).reset(torch.zeros(2, 16, 16, device=device))
        for t in range(10):
            a = torch.tensor([t % 4, (t + 1) % 4], device=device)
            pf.step(gaussian_map(torch.tensor([[8, 8], [3, 12]]), 16, 16, 2.0).to(device), a)
        return pf

    cpu, gpu = run("cpu"), run("cuda")
    assert gpu.positions.device.type == "cuda" and gpu.log_belief.device.type == "cuda"
    assert torch.allclose(cpu.positions, gpu.positions.cpu(), atol=1e-4)
    assert torch.allclose(cpu.belief, gpu.belief.cpu(), atol=1e-4)
