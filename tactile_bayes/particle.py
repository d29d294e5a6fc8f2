"""A batched particle filter on the pixel grid: the sampling comparator to the histogram filter.

``B`` independent filters of ``N`` particles each. A particle is a continuous position ``(row, col)``
in pixel units; pixel centres sit at integer coordinates, so cell ``(i, j)`` is the square
``[i - 1/2, i + 1/2) x [j - 1/2, j + 1/2)`` and the grid spans ``[-1/2, H - 1/2) x [-1/2, W - 1/2)``.
Each filter carries normalised log-weights ``log w`` ``(B, N)``:

    predict:   x_i <- move(x_i, a_i) + eps_i,   eps_i ~ N(0, motion_noise^2 I)
    update:    log w_i <- log w_i + log L(x_i) - logsumexp_j (log w_j + log L(x_j))
    resample:  when ESS / N < ess_threshold,   ESS = 1 / sum_i w_i^2

where ``L`` is the observation model's likelihood map, bilinearly interpolated between pixel centres.
Every random draw comes from one ``torch.Generator``, so the same seed gives bit-identical particles on
the CPU. The resampling schemes are public functions, batched over filters with no loop over
particles.
"""

from __future__ import annotations

import math
from typing import Any, Literal

import torch

from .actions import NUM_MOVES, move_deltas
from .base import DegenerateLikelihoodError, Filter, check_prior
from .checks import as_tensor, check_finite, check_float, check_log_likelihood, check_shape

# ---------------------------------------------------------------------------------------------------------
# Resampling: each takes log-weights (B, N) (or (N,)), not necessarily normalised, and returns the
# indices (B, N) (or (N,)) of the particles that survive, the number of copies of particle i having
# expectation N w_i under every scheme.
# ---------------------------------------------------------------------------------------------------------


def _uniform(shape: tuple[int, ...], generator: torch.Generator | None, device) -> torch.Tensor:
    """U[0, 1) float64 of ``shape``, drawn on the generator's device and moved to ``device``.

    Drawing where the generator lives lets one CPU generator drive a CUDA filter (same numbers as on
    the CPU), instead of failing on a device mismatch.
    """
    gen_device = generator.device if generator is not None else device
    u = torch.rand(shape, generator=generator, device=gen_device, dtype=torch.float64)
    return u if u.device == device else u.to(device)


def _normal(shape: tuple[int, ...], generator: torch.Generator | None, device, out=None) -> torch.Tensor:
    """N(0, 1) float32 of ``shape``, drawn as :func:`_uniform` draws; into ``out`` (on ``device``, of
    ``shape``) when given and the generator is on ``device`` too (the same numbers, without a fresh tensor)."""
    gen_device = torch.device(generator.device if generator is not None else device)
    if out is not None and gen_device == out.device:
        return torch.randn(shape, generator=generator, out=out)
    z = torch.randn(shape, generator=generator, device=gen_device, dtype=torch.float32)
    return z if z.device == device else z.to(device)


def _weights(log_weights, name: str = "log_weights") -> tuple[torch.Tensor, bool]:
    """Normalised weights ``(B, N)`` in float64 and whether the input was 1-D."""
    lw = as_tensor(log_weights, name)
    check_float(lw, name)
    squeeze = lw.dim() == 1
    if squeeze:
        lw = lw[None]
    check_shape(lw, name, (None, None), "(B, N) or (N,)")
    if lw.shape[1] < 1:
        raise ValueError(f"{name}: expected at least one particle, got shape {tuple(lw.shape)}")
    if torch.isnan(lw).any() or (lw == math.inf).any():
        raise ValueError(f"{name}: expected finite log-weights or -inf, found NaN or +inf")
    lw = lw.double()
    dead = torch.isneginf(lw).all(dim=1)
    if dead.any():
        raise ValueError(
            f"{name}: row(s) {dead.nonzero().flatten().tolist()} give every particle zero weight"
        )
    return torch.softmax(lw, dim=1), squeeze


def _invert_cdf(w: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """Indices ``i`` with ``cdf[i-1] <= u < cdf[i]``: the inverse CDF of weights ``w`` (B, N) at ``u`` (B, M).

    ``right=True`` returns the first index whose cumulative weight exceeds ``u``, which is never a
    zero-weight particle; a ``u`` beyond the last cumulative value (float rounding leaves ``cdf[-1]``
    a hair under 1) is given to the last particle with positive weight.
    """
    cdf = w.cumsum(dim=1)
    idx = torch.searchsorted(cdf, u.contiguous(), right=True)
    n = w.shape[1]
    last_positive = torch.where(w > 0, torch.arange(n, device=w.device), -1).amax(dim=1)
    return torch.minimum(idx, last_positive.clamp_min(0)[:, None])


def multinomial_resample(log_weights, generator: torch.Generator | None = None) -> torch.Tensor:
    """``N`` independent draws from the categorical distribution ``w``: ``idx_k = F^{-1}(u_k)``, ``u_k ~ U[0,1)``.

    Copies of particle ``i``: Binomial(N, w_i), mean ``N w_i``, variance ``N w_i (1 - w_i)``.
    """
    w, squeeze = _weights(log_weights)
    idx = _multinomial(w, generator)
    return idx[0] if squeeze else idx


def _multinomial(w: torch.Tensor, generator) -> torch.Tensor:
    return _invert_cdf(w, _uniform(tuple(w.shape), generator, w.device))


def stratified_resample(log_weights, generator: torch.Generator | None = None) -> torch.Tensor:
    """One draw per stratum: ``idx_k = F^{-1}((k + u_k) / N)``, ``u_k ~ U[0,1)`` independent, ``k = 0..N-1``.

    Unbiased (each stratum point is uniform on ``[k/N, (k+1)/N)``, so ``P(particle i in stratum k)``
    sums to ``N w_i`` over ``k``), with variance no larger than multinomial's.
    """
    w, squeeze = _weights(log_weights)
    idx = _stratified(w, generator)
    return idx[0] if squeeze else idx


def _stratified(w: torch.Tensor, generator) -> torch.Tensor:
    b, n = w.shape
    k = torch.arange(n, device=w.device, dtype=torch.float64)
    return _invert_cdf(w, (k + _uniform((b, n), generator, w.device)) / n)


def systematic_resample(
    log_weights, generator: torch.Generator | None = None, *, offset=None
) -> torch.Tensor:
    """One offset for all strata: ``idx_k = F^{-1}((k + u) / N)``, ``u ~ U[0,1)``, ``k = 0..N-1``.

    The points are exactly ``1/N`` apart, so particle ``i`` gets ``floor(N w_i)`` or ``ceil(N w_i)``
    copies, the latter with probability ``frac(N w_i)``: mean ``N w_i``. ``offset`` (a number or ``(B,)``
    values in ``[0, 1)``) gives ``u`` instead of drawing it, e.g. to compare with another implementation
    on the same points.
    """
    w, squeeze = _weights(log_weights)
    if offset is not None:
        # float64 from the start: a float32 tensor would round 1 - 2^-53 up to 1
        u = torch.as_tensor(offset, dtype=torch.float64, device=w.device).reshape(-1, 1)
        if u.shape[0] not in (1, w.shape[0]) or not ((u >= 0) & (u < 1)).all():
            raise ValueError(f"offset: expected a number or {w.shape[0]} values in [0, 1), got {offset!r}")
        idx = _systematic(w, None, u.expand(w.shape[0], 1))
    else:
        idx = _systematic(w, generator)
    return idx[0] if squeeze else idx


# subtracted from N cdf - u before its ceil in _systematic: far more than its rounding error (a few ulps of N
# for N < 2^28), far less than 1
_SHIFT = 2.0**-20


def _normalised(e: torch.Tensor) -> torch.Tensor:
    """Weights ``e / sum(e)`` per row in float64, from non-negative ``e`` ``(B, N)`` with positive row sums."""
    w = e.double()
    return w.div_(w.sum(dim=1, keepdim=True))


def _systematic(
    w: torch.Tensor, generator, u: torch.Tensor | None = None, work=None, cdf: torch.Tensor | None = None
) -> torch.Tensor:
    """``F^{-1}((k + u) / N)`` for all ``k``, without a binary search per point.

    The points are sorted, so the inverse CDF is a count: slot ``k`` gets particle ``#{i : C_i <= k}``, with
    ``C_i = #{k : (k + u) / N < cdf_i}`` the number of points below ``cdf_i``. ``C_i`` is
    ``ceil(N cdf_i - u)`` up to rounding; taken at most one low, it is corrected by one exact comparison with
    the points as :func:`_invert_cdf` computes them, so the indices equal ``torch.searchsorted``'s
    (right=True) bit for bit, at a fraction of the cost of a binary search per point
    (``torch.searchsorted`` of 8 x 1,000 points took longer on this CPU than the whole rest of the filter's
    step).

    ``work`` (:class:`_Workspace` of the same ``(B, N)``) lends the buffers; the indices are then a view of
    one of them, valid until the next call with the same ``work``. ``cdf`` (float64 ``(B, N)``), when given,
    is taken as the cumulative sum of ``w``'s normalised weights (``w`` then need only be positive where they
    are).
    """
    b, n = w.shape
    if u is None:
        u = _uniform((b, 1), generator, w.device)
    if work is None:
        work = _Workspace(b, n, w.device, bilinear=False)
    if cdf is None:
        cdf = torch.cumsum(w, dim=1, out=work.cdf)
    # N cdf_i - u is C_i up to a few ulps of N (far below _SHIFT): ceil(N cdf_i - u - _SHIFT) is then C_i or
    # C_i - 1, and one exact test of the point (count + u) / N, computed as the strata points are, tells
    # which (the point below cdf_i: one more). One test instead of one each way: four ops fewer.
    count = torch.mul(cdf, n, out=work.count).sub_(u + _SHIFT).ceil_()
    point = torch.add(count, u, out=work.point).div_(n)
    # the correction [point < cdf_i] is ceil(cdf_i - point): both lie in [0, 1 + 1/N], and a difference in
    # (0, 1) has ceil 1, one in (-1, 0] ceil 0 (in float arithmetic: adding a bool tensor to a float one
    # converts it first, an op as costly as the comparison). The clamp: a count of -1 (ceil(-u - _SHIFT))
    # below, and cdf a hair over 1 (a softmax's rounding) above.
    count.add_(torch.sub(cdf, point, out=point).ceil_()).clamp_(0, n)
    slot_of = work.slot_of
    slot_of.copy_(count)
    slots = work.slots.zero_()
    slots.scatter_add_(1, slot_of, work.ones)
    idx = slots.cumsum_(dim=1)[:, :n]
    if bool((idx[:, -1] >= n).any()):  # points at or past cdf[-1] < 1 (rounding): the last positive weight
        last_positive = torch.where(w > 0, torch.arange(n, device=w.device), -1).amax(dim=1)
        idx = torch.minimum(idx, last_positive.clamp_min(0)[:, None])
    return idx


def residual_resample(log_weights, generator: torch.Generator | None = None) -> torch.Tensor:
    """``floor(N w_i)`` deterministic copies of each particle, the ``R = N - sum_i floor(N w_i)`` others
    drawn multinomially from the residual weights ``r_i = (N w_i - floor(N w_i)) / R``.

    Copies of particle ``i``: ``floor(N w_i) + Binomial(R, r_i)``, mean ``N w_i``. Batched: output slot
    ``k`` holds the particle whose cumulative deterministic count first exceeds ``k`` when
    ``k < sum floor(N w)``, and a residual draw otherwise.
    """
    w, squeeze = _weights(log_weights)
    idx = _residual(w, generator)
    return idx[0] if squeeze else idx


def _residual(w: torch.Tensor, generator) -> torch.Tensor:
    b, n = w.shape
    nw = w * n
    base = nw.floor()
    n_det = base.sum(dim=1)  # (B,), <= N since sum_i floor(N w_i) <= N sum_i w_i
    k = torch.arange(n, device=w.device, dtype=torch.float64).expand(b, n)
    det_idx = torch.searchsorted(base.cumsum(dim=1), k.contiguous(), right=True).clamp_max(n - 1)
    resid = nw - base
    resid_sum = resid.sum(dim=1, keepdim=True)
    # A row whose N w_i are all integers has no residual slots; any valid weights keep the division finite.
    resid_w = torch.where(resid_sum > 0, resid / resid_sum.clamp_min(1e-300), w)
    res_idx = _invert_cdf(resid_w, _uniform((b, n), generator, w.device))
    return torch.where(k < n_det[:, None], det_idx, res_idx)


RESAMPLERS = {
    "systematic": systematic_resample,
    "stratified": stratified_resample,
    "residual": residual_resample,
    "multinomial": multinomial_resample,
}
# the same schemes on weights the filter has already normalised (its own update needs no input checks)
_FROM_WEIGHTS = {
    "systematic": _systematic,
    "stratified": _stratified,
    "residual": _residual,
    "multinomial": _multinomial,
}


def effective_sample_size(log_weights: torch.Tensor) -> torch.Tensor:
    """``ESS = (sum_i w_i)^2 / sum_i w_i^2`` ``(B,)`` from log-weights ``(B, N)``, computed in log space."""
    return torch.exp(2 * torch.logsumexp(log_weights, dim=-1) - torch.logsumexp(2 * log_weights, dim=-1))


# ---------------------------------------------------------------------------------------------------------
# Reading a likelihood map at continuous positions.
# ---------------------------------------------------------------------------------------------------------


def _corners(positions: torch.Tensor, h: int, w: int):
    """The 4 neighbouring pixel centres of each position and their bilinear weights.

    Positions are clamped to the centre lattice ``[0, H-1] x [0, W-1]`` first, so a particle in the
    outer half-pixel of an edge cell reads that cell (edge replication).
    """
    r = positions[..., 0].clamp(0, h - 1)
    c = positions[..., 1].clamp(0, w - 1)
    r0 = r.floor().clamp(0, h - 1)
    c0 = c.floor().clamp(0, w - 1)
    fr, fc = r - r0, c - c0
    r0, c0 = r0.long(), c0.long()
    r1, c1 = (r0 + 1).clamp_max(h - 1), (c0 + 1).clamp_max(w - 1)
    idx = torch.stack([r0 * w + c0, r0 * w + c1, r1 * w + c0, r1 * w + c1], dim=-1)  # (B, N, 4)
    wts = torch.stack([(1 - fr) * (1 - fc), (1 - fr) * fc, fr * (1 - fc), fr * fc], dim=-1)
    return idx, wts


def bilinear_log_likelihood(log_likelihood: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
    """``log L(x)`` ``(B, N)`` at continuous ``positions`` ``(B, N, 2)`` from a map ``(B, H, W)``.

        L(x) = sum_{k in 4 corners} beta_k(x) L(c_k),
        log L(x) = m(x) + log sum_k beta_k(x) exp(log L(c_k) - m(x)),   m(x) = max_{k: beta_k(x) > 0} log L(c_k)

    with ``beta_k`` the bilinear weights of the pixel centres ``c_k`` around ``x``. The *likelihood*
    is interpolated (not its log): a -inf cell then only zeroes the likelihood of positions that lie
    at its centre, instead of making every particle within a pixel of it impossible, and the shift by
    ``m`` keeps maps of -1e4 from underflowing. At a pixel centre it returns the map's value exactly.
    """
    b, h, w = log_likelihood.shape
    return _bilinear_planar(log_likelihood.reshape(b, h * w), positions.transpose(1, 2), h, w)


def _bilinear_planar(flat: torch.Tensor, planar: torch.Tensor, h: int, w: int, work=None) -> torch.Tensor:
    """:func:`bilinear_log_likelihood` of a map flattened to ``(B, H W)`` at positions given as ``(B, 2, N)``
    (row plane, column plane).

    The four corners are planes of one ``(B, 2, 2, N)`` tensor (row corner, column corner) read by one
    gather: with the corner axes in front of ``N`` every op runs over whole contiguous planes. The far
    corner along an axis is one cell on only where that axis' fraction ``f`` is positive (``ceil(f)`` is 1
    there, 0 at a centre line or on the last row or column of centres): elsewhere it has weight 0 and
    reads the near corner's cell again. Every corner read is then a cell of positive weight or a copy of
    one, so the plain maximum over the four is ``m``, no cell past the map is read, and a zero-weight
    corner's term is ``0 * exp(<= 0) = 0``. That spares the log of every corner weight (the log-sum-exp
    of ``log beta_k + log L(c_k)`` this replaced took one log per corner per particle, the costliest op
    of the read).

    ``work`` (:class:`_Workspace`) holds preallocated buffers for the ``(B, 2, 2, N)`` intermediates: at
    ``(8, 4, 1000)`` and beyond they are 128 KB and more, and fresh memory of that size for every update
    (pages the allocator takes from the OS and gives back) cost more than some of the ops that fill it.
    """
    b, _, n = planar.shape
    if work is None:
        work = _Workspace(b, n, planar.device)
    if flat.dtype != torch.float32:
        flat = flat.float()
    # outside the centre lattice: the edge cell (edge replication)
    q = work.plane
    if h == w:
        torch.clamp(planar, 0, h - 1, out=q)
    else:
        torch.clamp(planar[:, 0], 0, h - 1, out=work.plane_rows)
        torch.clamp(planar[:, 1], 0, w - 1, out=work.plane_cols)
    q0 = torch.floor(q, out=work.plane0)
    f = torch.sub(q, q0, out=work.frac)  # (B, 2, N) fractional row and column, into (1 - f, f) per axis
    torch.sub(work.one, f, out=work.one_minus_frac)
    # cell numbers in float32 (exact: integers below 2^24), one conversion to long at the end.
    # near[:, i]: the first cell of the row-i corners; far[:, j]: the column offset of the column-j ones.
    # ceil(f) is the step to the far corner: 1 where f > 0 (f < 1 always), else 0
    torch.ceil(work.frac_rows, out=work.step_rows)
    torch.ceil(work.frac_cols, out=work.far_right)  # far[:, 0] stays 0
    torch.add(work.floor_cols, work.floor_rows, alpha=w, out=work.near_top)
    torch.addcmul(work.near_top, work.step_rows, work.one, value=w, out=work.near_bottom)
    torch.add(work.near_b, work.far_b, out=work.cells_f)  # (B, 2, 2, N): rows x columns
    work.cells.copy_(work.cells_f)
    torch.gather(flat, 1, work.cells_flat, out=work.vals)
    # beta[b, i, j] = g[b, row, i] * g[b, col, j]: (1-fr)(1-fc), (1-fr) fc, fr (1-fc), fr fc
    torch.mul(work.row_weights, work.col_weights, out=work.corner_weights)
    # all four -inf: the clamp keeps m finite, so the result is log 0 = -inf, not NaN
    peak = torch.amax(work.vals_corners, dim=1, out=work.scratch).clamp_(-_FLOAT_MAX, _FLOAT_MAX)
    terms = work.vals_corners.sub_(peak[:, None]).exp_().mul_(work.corners)
    # a fresh (B, N) result: the filter's update makes it the new log-weights in place
    return terms.sum(dim=1).log_().add_(peak)


_FLOAT_MAX = torch.finfo(torch.float32).max


class _Workspace:
    """Buffers for the intermediates of one update of ``B`` filters of ``N`` particles, reused by every
    update of the episode: at ``(8, 4, 1000)`` and beyond they are 128 KB and more, and fresh memory of that
    size for every update (pages the allocator takes from the OS and gives back) cost more than some of the
    ops that fill them. Nothing in here outlives the call that fills it: the filter's state is always fresh
    tensors, so a reference a user keeps to ``positions`` or ``log_weights`` never changes under them."""

    def __init__(self, b: int, n: int, device, bilinear: bool = True):
        f32, f64 = torch.float32, torch.float64
        # systematic resampling, (B, N) in float64 as the weights, and the (B, N + 1) slot counts
        self.cdf = torch.empty(b, n, dtype=f64, device=device)
        self.count = torch.empty(b, n, dtype=f64, device=device)
        self.point = torch.empty(b, n, dtype=f64, device=device)
        self.slot_of = torch.empty(b, n, dtype=torch.long, device=device)
        self.slots = torch.empty(b, n + 1, dtype=torch.long, device=device)
        self.ones = torch.ones(b, n, dtype=torch.long, device=device)
        if not bilinear:
            return
        self.one = torch.ones(1, dtype=f32, device=device)
        self.plane = torch.empty(b, 2, n, dtype=f32, device=device)
        self.plane0 = torch.empty(b, 2, n, dtype=f32, device=device)
        self.step_rows = torch.empty(b, n, dtype=f32, device=device)
        self.near = torch.empty(b, 2, n, dtype=f32, device=device)  # (B, row corner, N)
        self.far = torch.zeros(b, 2, n, dtype=f32, device=device)  # (B, column corner, N); plane 0 stays 0
        self.cells_f = torch.empty(b, 2, 2, n, dtype=f32, device=device)
        self.cells = torch.empty(b, 2, 2, n, dtype=torch.long, device=device)
        self.vals = torch.empty(b, 4 * n, dtype=f32, device=device)
        self.axis_weights = torch.empty(b, 2, 2, n, dtype=f32, device=device)  # (B, axis, (1 - f, f), N)
        self.corner_weights = torch.empty(b, 2, 2, n, dtype=f32, device=device)
        self.scratch = torch.empty(b, n, dtype=f32, device=device)
        # the views the bilinear read takes of them, made once (each view is an op of its own per call)
        self.plane_rows, self.plane_cols = self.plane[:, 0], self.plane[:, 1]
        self.floor_rows, self.floor_cols = self.plane0[:, 0], self.plane0[:, 1]
        self.one_minus_frac, self.frac = self.axis_weights[:, :, 0], self.axis_weights[:, :, 1]
        self.frac_rows, self.frac_cols = self.axis_weights[:, 0, 1], self.axis_weights[:, 1, 1]
        self.near_top, self.near_bottom = self.near[:, 0], self.near[:, 1]
        self.far_right = self.far[:, 1]
        self.near_b, self.far_b = self.near[:, :, None], self.far[:, None]
        self.row_weights, self.col_weights = self.axis_weights[:, 0, :, None], self.axis_weights[:, 1, None]
        self.cells_flat = self.cells.view(b, 4 * n)
        self.vals_corners = self.vals.view(b, 4, n)
        self.corners = self.corner_weights.view(b, 4, n)
        # where each (B, 2, N) plane starts in the flattened planes, and their flat indices after resampling
        self.plane_start = (torch.arange(2 * b, device=device) * n).view(b, 2, 1)
        self.flat_index = torch.empty(b, 2, n, dtype=torch.long, device=device)
        # the prediction's (B, 2, N) planes and its (B, N, 2) jitter, drawn in that order
        self.cell = torch.empty(b, 2, n, dtype=f32, device=device)
        self.edge = torch.empty(b, 2, n, dtype=f32, device=device)
        self.noise = torch.empty(b, n, 2, dtype=f32, device=device)


# ---------------------------------------------------------------------------------------------------------
# The filter.
# ---------------------------------------------------------------------------------------------------------


def _clamp_to_grid(pos: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """Clamp ``(..., 2)`` positions into ``[-1/2, H - 1/2) x [-1/2, W - 1/2)``.

    The upper bound sits 1e-3 inside the edge, so ``floor(x + 1/2)`` is always a valid cell index even
    after float32 rounding (a float64 uniform just under 1 can round up to 1.0).
    """
    hi = torch.tensor([h - 0.5 - 1e-3, w - 0.5 - 1e-3], device=pos.device, dtype=pos.dtype)
    return torch.minimum(pos.clamp_min(-0.5), hi)


def _planar(positions: torch.Tensor) -> torch.Tensor:
    """A copy of ``(B, N, 2)`` positions stored as ``(B, 2, N)``: the filter works on the rows and columns
    as two contiguous planes, and ``positions`` is their ``(B, N, 2)`` transpose (a view)."""
    return positions.transpose(1, 2).contiguous().transpose(1, 2)


class ParticleFilter(Filter):
    """Batched bootstrap particle filter over the ``H x W`` pixel grid.

    Args:
        observation_model: f_O, a callable ``(observation, action, image) -> (B,H,W)`` log-likelihood.
        num_particles: ``N`` per filter.
        motion_noise: standard deviation (pixels) of the Gaussian jitter added to every particle at each
            predict. The true one-pixel motion is exact; the jitter keeps resampled copies of a particle
            from staying identical forever (sample impoverishment), so the cloud can drift onto the
            truth. Default 0.3 px: on 64 x 64 with N = 1000 and a sigma = 2 px Gaussian likelihood,
            0.1 px still left a mean L1 error of 0.94 px after 20 updates, 0.3 px none; more jitter
            blurs the belief faster while observations are uninformative (0.3 sqrt(160) = 3.8 px over
            an episode's 160 moves). 0 disables it.
        transition_noise: probability that a move goes in one of the other three directions (uniformly),
            as in :class:`~tactile_bayes.ShiftTransition`.
        resampling: ``"systematic"`` (default), ``"stratified"``, ``"residual"`` or ``"multinomial"``.
        ess_threshold: resample a filter when ``ESS / N < ess_threshold``; 0 never, 1 after every update
            that leaves the weights non-uniform.
        generator: the ``torch.Generator`` behind every random draw (on the CPU or the filter's device);
            ``None`` uses torch's global generator for the filter's device.
        render: how the particle cloud becomes a grid belief, ``"nearest"`` (default: each particle's
            weight goes to the cell containing it, a Monte-Carlo estimate of the cell's probability,
            consistent with how the prior is sampled) or ``"bilinear"`` (weight split among the 4 nearest
            pixel centres).
        belief_floor: ``eps`` in ``bel(s) = (1 - eps) hist(s) + eps / (H W)``. A cell no particle reaches has
            histogram mass 0, so the NLL of a true cell there would be infinite; mixing in ``eps`` of the
            uniform distribution keeps the gridded belief strictly positive and summing to 1, and caps
            that NLL at ``log(H W / eps)`` (15.2 nats on 64 x 64 with the default 1e-3). The particles
            themselves are not changed.
        on_degenerate: an update whose likelihood is 0 at every particle of a filter ``"raise"``s a
            :class:`DegenerateLikelihoodError` naming it (the state is left as before the update), or
            ``"reset"``s that filter to fresh particles from its prior, ignoring the update, as
            :class:`~tactile_bayes.HistogramFilter` does. The particle filter can meet this when the
            histogram filter would not: all of its particles may sit where the likelihood is 0.

    Boundary rule (ShiftTransition's): a one-pixel move whose destination cell ``round(x + d)`` is off the
    grid leaves the particle where it is. The jitter is then clamped to the grid's extent, so every
    particle stays in ``[-1/2, H - 1/2) x [-1/2, W - 1/2)``.
    """

    def __init__(
        self,
        observation_model,
        num_particles: int = 1000,
        motion_noise: float = 0.3,
        transition_noise: float = 0.0,
        resampling: Literal["systematic", "stratified", "residual", "multinomial"] = "systematic",
        ess_threshold: float = 0.5,
        generator: torch.Generator | None = None,
        render: Literal["nearest", "bilinear"] = "nearest",
        belief_floor: float = 1e-3,
        *,
        on_degenerate: Literal["raise", "reset"] = "raise",
    ):
        if not callable(observation_model):
            raise TypeError(
                "observation_model: expected a callable (observation, action, image) -> (B,H,W), "
                f"got {type(observation_model).__name__}"
            )
        if isinstance(num_particles, bool) or not isinstance(num_particles, int) or num_particles < 1:
            raise ValueError(f"num_particles: expected a positive integer, got {num_particles!r}")
        motion_noise = float(motion_noise)
        if not (math.isfinite(motion_noise) and motion_noise >= 0):
            raise ValueError(f"motion_noise: expected a finite standard deviation >= 0, got {motion_noise}")
        transition_noise = float(transition_noise)
        if not 0.0 <= transition_noise <= 1.0:
            raise ValueError(f"transition_noise: expected a probability in [0, 1], got {transition_noise}")
        if resampling not in RESAMPLERS:
            raise ValueError(f"resampling: expected one of {sorted(RESAMPLERS)}, got {resampling!r}")
        ess_threshold = float(ess_threshold)
        if not 0.0 <= ess_threshold <= 1.0:
            raise ValueError(f"ess_threshold: expected a fraction in [0, 1], got {ess_threshold}")
        if generator is not None and not isinstance(generator, torch.Generator):
            raise TypeError(f"generator: expected a torch.Generator or None, got {type(generator).__name__}")
        if render not in ("nearest", "bilinear"):
            raise ValueError(f"render: expected 'nearest' or 'bilinear', got {render!r}")
        belief_floor = float(belief_floor)
        if not 0.0 < belief_floor < 1.0:
            raise ValueError(f"belief_floor: expected a mixing weight in (0, 1), got {belief_floor}")
        if on_degenerate not in ("raise", "reset"):
            raise ValueError(f"on_degenerate: expected 'raise' or 'reset', got {on_degenerate!r}")
        self.observation_model = observation_model
        self.num_particles = num_particles
        self.motion_noise = motion_noise
        self.transition_noise = transition_noise
        self.resampling = resampling
        self.ess_threshold = ess_threshold
        self.generator = generator
        self.render = render
        self.belief_floor = belief_floor
        self.on_degenerate = on_degenerate
        self.positions: torch.Tensor | None = None  # (B, N, 2) float32 (row, col), a view of (B, 2, N) planes
        self.log_weights: torch.Tensor | None = None  # (B, N) float32, logsumexp over N = 0
        self.num_resamples: torch.Tensor | None = None  # (B,) long, resampling events since reset
        self.last_degenerate: torch.Tensor | None = None  # (B,) bool, filters reset by the last update
        self._log_prior: torch.Tensor | None = None
        self._cache: torch.Tensor | None = None

    supports_active = True

    # -- the interface ----------------------------------------------------------------------------------
    def reset(self, image, prior=None) -> ParticleFilter:
        """Draw ``N`` particles per filter from the prior: uniform over the grid, or from ``prior`` ``(B,H,W)``
        by sampling a cell ``s ~ prior`` and then a uniform position inside that cell. Weights ``1/N``."""
        image = self._begin_episode(image)
        self._log_prior = None if prior is None else check_prior(prior, image)
        self._episode_constants(image)
        b = image.shape[0]
        self.positions = _planar(self._sample_prior(torch.arange(b, device=image.device)))
        self.log_weights = torch.full(
            (b, self.num_particles), -math.log(self.num_particles), dtype=torch.float32, device=image.device
        )
        self.num_resamples = torch.zeros(b, dtype=torch.long, device=image.device)
        self.last_degenerate = torch.zeros(b, dtype=torch.bool, device=image.device)
        self._cache = None
        return self

    def _episode_constants(self, image: torch.Tensor) -> None:
        """What every predict and update of the episode reuses, built once per ``reset`` (or ``to``)."""
        device = image.device
        self._deltas = move_deltas(device, torch.float32)
        self._work = _Workspace(image.shape[0], self.num_particles, device)

    def predict(self, action) -> ParticleFilter:
        """``x_i <- move(x_i, d_i) + eps_i``: ``d_i`` is the commanded move, or with probability
        ``transition_noise`` one of the other three; a move off the grid stays put; ``eps_i`` is the jitter.

        Computed on the ``(B, 2, N)`` view of the particles (``positions`` is its ``(B, N, 2)`` transpose):
        there every per-axis constant broadcasts along contiguous rows of N values.
        """
        return self._predict(self._action(action))

    def step(self, observation: Any, action) -> ParticleFilter:
        """``bel_t = eta * f_O(o_t, a_t, I) * f_T(bel_{t-1}, a_t)``: :meth:`predict` then :meth:`update`, with
        the action checked once for both."""
        action = self._action(action)
        self._predict(action)
        return self._update(observation, action)

    def _predict(self, action: torch.Tensor) -> ParticleFilter:
        """:meth:`predict` of an action :meth:`_action` has checked."""
        b, n = self.log_weights.shape
        h, w = self.image.shape[1:]
        device = self.positions.device
        planar = self.positions.transpose(1, 2)
        work = self._work
        if self.transition_noise > 0:
            direction = action[:, None].expand(b, n)
            slip = _uniform((b, n), self.generator, device) < self.transition_noise
            # (a + k) mod 4 for k uniform in {1, 2, 3} is each of the other three moves with probability 1/3.
            k = (_uniform((b, n), self.generator, device) * 3).floor().long().clamp_max(2) + 1
            direction = torch.where(slip, (direction + k) % NUM_MOVES, direction)
            delta = self._deltas[direction].transpose(1, 2)
        else:  # every particle of a filter moves alike: one (B, 2, 1) offset, no (B, N) table lookup
            delta = self._deltas.index_select(0, action)[:, :, None]  # index_select: no advanced indexing
        # A move changes one axis; its destination cell floor(x + d + 1/2) is on the grid iff it equals its
        # clamp to 0..size-1, and the move is then taken: x + d * inside, inside = 1 - (cell - clamp(cell))^2
        # in {0, 1} (the cell is at most one off the grid). The other axis has d = 0 and keeps its value.
        # Float arithmetic, not comparisons and torch.where: on the CPU, ops that make or read bool
        # tensors of this size run several times slower than float arithmetic on the same elements.
        # Every product here is of values in {-1, 0, 1}, so exact: addcmul's fused form rounds as the
        # separate multiply and add did.
        cell = torch.add(planar, delta, out=work.cell).add_(0.5).floor_()
        edge = work.edge
        if h == w:
            torch.clamp(cell, 0, h - 1, out=edge)
        else:
            torch.clamp(cell[:, 0], 0, h - 1, out=edge[:, 0])
            torch.clamp(cell[:, 1], 0, w - 1, out=edge[:, 1])
        off = cell.sub_(edge)
        inside = torch.addcmul(work.one, off, off, value=-1, out=edge)
        pos = torch.addcmul(planar, delta, inside)  # a fresh tensor: the new state
        if self.motion_noise > 0:
            # the same draws as a (B, N, 2) tensor, so a seed gives the particles it always gave
            noise = _normal((b, n, 2), self.generator, device, out=work.noise).transpose(1, 2)
            # x + (noise * sigma) * 1: the product rounded once, as the separate multiply and add did
            pos.addcmul_(noise, work.one, value=self.motion_noise)
            if h == w:  # _clamp_to_grid, with scalar bounds where both axes share them
                pos.clamp_(-0.5, h - 0.5 - 1e-3)
            else:
                pos[:, 0].clamp_(-0.5, h - 0.5 - 1e-3)
                pos[:, 1].clamp_(-0.5, w - 0.5 - 1e-3)
        self.positions = pos.transpose(1, 2)
        self._cache = None
        return self

    def _action(self, action) -> torch.Tensor:
        """The action check of :meth:`_check_action` at the cost of one small copy in the common case (a
        ``(B,)`` long tensor on the filter's device, values in 0..3); anything else takes the full check,
        which raises the error that says what was wrong."""
        self._require_reset()
        if (
            isinstance(action, torch.Tensor)
            and action.dtype == torch.long
            and action.shape == (self.image.shape[0],)
            and action.device == self.image.device
        ):
            values = action.tolist()
            if min(values) >= 0 and max(values) < NUM_MOVES:
                return action
        return self._check_action(action)

    def _checked_log_likelihood(self, observation: Any, action: torch.Tensor) -> torch.Tensor:
        """What :meth:`_log_likelihood` returns (the observation model's map, or the one :meth:`step_moves`
        computed for this move, validated, times ``likelihood_scale``), validated by one reduction: the map's
        maximum is NaN or +inf exactly when it holds a NaN or a +inf (-inf cells are allowed), and only then
        does the full check run, to name the offending cell."""
        given = self._given_loglik
        loglik = (
            given if given is not None else self.observation_model(observation, action, self.image_encoding)
        )
        shape = (self.image.shape[0], *self.image.shape[1:])
        if self._row_mask is not None:
            loglik = self._mask_log_likelihood(loglik)
        if not (
            isinstance(loglik, torch.Tensor)
            and loglik.is_floating_point()
            and tuple(loglik.shape) == shape
            and float(loglik.amax()) < math.inf
        ):
            loglik = check_log_likelihood(loglik, shape)
        beta = getattr(self, "likelihood_scale", 1.0)
        return loglik if beta == 1.0 else beta * loglik

    def update(self, observation: Any, action) -> ParticleFilter:
        """``log w_i <- log w_i + log L(x_i) - logsumexp_j (log w_j + log L(x_j))``; then resample where
        ``ESS / N < ess_threshold``, ``ESS = exp(2 logsumexp_i log w_i - logsumexp_i 2 log w_i)``."""
        return self._update(observation, self._action(action))

    def _update(self, observation: Any, action: torch.Tensor) -> ParticleFilter:
        """:meth:`update` for an action :meth:`_action` has checked."""
        loglik = self._checked_log_likelihood(observation, action)
        b, h, w = self.image.shape
        n = self.num_particles
        work = self._work
        planar = self.positions.transpose(1, 2)  # (B, 2, N); contiguous when the filter wrote it
        # read in float32, as the particles (a copy only where the map is not already float32, contiguous)
        flat = loglik.reshape(b, h * w)
        log_w = _bilinear_planar(flat, planar, h, w, work).add_(self.log_weights)
        peak = log_w.amax(dim=1, keepdim=True)
        # a row's maximum is -inf (every particle impossible) exactly when its log_z is: one reduction tells
        if not bool(peak.amin() > -math.inf):
            return self._update_degenerate(log_w, peak, planar)
        # One exp per particle serves the normaliser, the ESS and the resampling weights:
        #   e_i = exp(log w_i - max_j log w_j),  S1 = sum_i e_i,  log_z = max + log S1,  w_i = e_i / S1,
        #   ESS = (sum_i w_i)^2 / sum_i w_i^2 = S1^2 / sum_i e_i^2.
        # The largest e_i is 1, so S1 >= 1 and sum e_i^2 >= 1: nothing underflows. (This replaced a
        # logsumexp, two more for the ESS and a float64 softmax, an exp per particle each.)
        e = torch.sub(log_w, peak, out=work.scratch).exp_()
        s1 = e.sum(dim=1)
        self.last_degenerate = torch.zeros(b, dtype=torch.bool, device=log_w.device)
        n_need = 0
        if self.ess_threshold > 0:  # (ESS < 0 never holds)
            # ESS < threshold N, multiplied out: equal weights (e_i = 1) give S1^2 = N^2 = N sum e_i^2 exactly
            need = (s1 * s1) < torch.linalg.vecdot(e, e, dim=1) * (self.ess_threshold * n)
            n_need = int(need.sum())
        if n_need == b:  # every filter resamples (the common case): no row selection, and no log_z needed
            if self.resampling == "systematic":
                # the cumulative weights straight from e, summed in float64 and divided by their own total
                # (so the last is exactly 1)
                cdf = torch.cumsum(e, dim=1, dtype=torch.float64, out=work.cdf)
                idx = _systematic(e, self.generator, work=work, cdf=cdf.div_(cdf[:, -1:].clone()))
            else:
                idx = _FROM_WEIGHTS[self.resampling](_normalised(e), self.generator)
            # new[b, a, k] = old[b, a, idx[b, k]], read as one 1-D index_select of the flattened planes
            # (a gather along N with the index expanded over the two planes took twice as long)
            flat = torch.add(idx[:, None, :], work.plane_start, out=work.flat_index)
            planar = planar.reshape(-1).index_select(0, flat.view(-1)).view(b, 2, n)
            log_w = torch.full_like(log_w, -math.log(n))
            self.num_resamples = self.num_resamples + 1
        else:
            log_w.sub_(s1.log_().add_(peak[:, 0])[:, None])  # log w_i - log_z
            if n_need:
                rows = need.nonzero().flatten()
                planar = planar.clone()
                self._resample_rows(planar, log_w, need, _normalised(e[rows]))
        self.positions = planar.transpose(1, 2)
        self.log_weights = log_w
        self._cache = None
        return self

    def _resample_rows(self, planar: torch.Tensor, log_w: torch.Tensor, need: torch.Tensor, weights) -> None:
        """Resample, in place, the filters ``need`` marks (``weights``: theirs, normalised, ``(R, N)``):
        their particles ``planar`` ``(B, 2, N)`` drawn by the filter's scheme, their weights reset to 1/N."""
        n = log_w.shape[1]
        rows = need.nonzero().flatten()
        idx = _FROM_WEIGHTS[self.resampling](weights, self.generator)  # (R, N)
        planar[rows] = planar[rows].gather(2, idx[:, None, :].expand(-1, 2, n))
        log_w[rows] = -math.log(n)
        self.num_resamples = self.num_resamples + need.long()

    def _update_degenerate(self, log_w: torch.Tensor, peak: torch.Tensor, planar: torch.Tensor):
        """The rest of :meth:`_update` when some filter's every particle has likelihood 0 (``peak`` -inf):
        raise, or reset those filters to their prior (``on_degenerate``)."""
        b, n = log_w.shape
        # torch.logsumexp takes 0 for an infinite maximum; any finite value gives the same -inf
        peak.clamp_(-_FLOAT_MAX, _FLOAT_MAX)
        log_z = torch.sub(log_w, peak).exp_().sum(dim=1).log_().add_(peak[:, 0])
        bad = torch.isneginf(log_z)
        if self.on_degenerate == "raise":
            # an inactive row of a masked step_moves is no error: it is reset here (drawing what a reset
            # draws, so the stream is the unmasked one) and then restored
            raising = bad if self._row_mask is None else bad & self._row_mask
            if bool(raising.any()):
                raise DegenerateLikelihoodError(raising.nonzero().flatten().tolist())
        # on_degenerate == "reset", or only inactive rows are degenerate
        log_w = log_w - torch.where(bad, torch.zeros_like(log_z), log_z)[:, None]
        rows = bad.nonzero().flatten()
        planar = planar.clone()
        planar[rows] = self._sample_prior(rows).transpose(1, 2)
        log_w[rows] = -math.log(n)
        self.last_degenerate = bad
        if self.ess_threshold > 0:
            need = (effective_sample_size(log_w) < self.ess_threshold * n) & ~bad
            if bool(need.any()):
                rows = need.nonzero().flatten()
                self._resample_rows(planar, log_w, need, torch.softmax(log_w[rows].double(), dim=1))
        self.positions = planar.transpose(1, 2)
        self.log_weights = log_w
        self._cache = None
        return self

    def _snapshot_rows(self):
        return (self.positions, self.log_weights, self.num_resamples)

    def _restore_rows(self, snapshot, mask: torch.Tensor) -> None:
        """The inactive rows' particles, weights and resampling count as they were, on the ``(B, 2, N)``
        layout the filter keeps (``positions`` stays its transpose); their ``last_degenerate`` False."""
        positions, log_weights, num_resamples = snapshot
        m = mask.to(self.log_weights.device)
        planar = torch.where(m[:, None, None], self.positions.transpose(1, 2), positions.transpose(1, 2))
        self.positions = planar.contiguous().transpose(1, 2)
        self.log_weights = torch.where(m[:, None], self.log_weights, log_weights)
        self.num_resamples = torch.where(m, self.num_resamples, num_resamples)
        self.last_degenerate = self.last_degenerate & m
        self._cache = None

    @property
    def log_belief(self) -> torch.Tensor:
        """``(B, H, W)`` ``log((1 - eps) hist + eps / (H W))``: strictly positive, summing to 1."""
        self._require_reset()
        if self._cache is None:
            b, n = self.log_weights.shape
            h, w = self.grid_shape
            weights = self.log_weights.exp()
            if self.render == "nearest":
                r = (self.positions[..., 0] + 0.5).floor().clamp(0, h - 1).long()
                c = (self.positions[..., 1] + 0.5).floor().clamp(0, w - 1).long()
                idx, mass = r * w + c, weights
            else:
                idx, wts = _corners(self.positions, h, w)
                idx, mass = idx.flatten(1), (wts * weights[..., None]).flatten(1)
            hist = torch.zeros(b, h * w, dtype=torch.float32, device=weights.device)
            hist.scatter_add_(1, idx, mass)
            hist = hist / hist.sum(dim=1, keepdim=True)
            bel = (1 - self.belief_floor) * hist + self.belief_floor / (h * w)
            self._cache = bel.log().view(b, h, w)
        return self._cache

    # -- extras ----------------------------------------------------------------------------------------
    @property
    def weights(self) -> torch.Tensor:
        """``(B, N)`` normalised particle weights."""
        self._require_reset()
        return self.log_weights.exp()

    def effective_sample_size(self) -> torch.Tensor:
        """``(B,)`` ``1 / sum_i w_i^2``."""
        self._require_reset()
        return effective_sample_size(self.log_weights)

    def mean_estimate(self) -> torch.Tensor:
        """``(B, 2)`` float ``sum_i w_i x_i``, the posterior mean position ``(row, col)``."""
        self._require_reset()
        return (self.weights[..., None] * self.positions).sum(dim=1)

    def set_particles(self, positions, log_weights=None) -> ParticleFilter:
        """Replace the particles: ``positions`` ``(B, N, 2)`` on the grid, ``log_weights`` ``(B, N)`` (any
        scale, normalised here; uniform if omitted). For restoring a saved state or seeding a test."""
        self._require_reset()
        b, n = self.log_weights.shape
        h, w = self.grid_shape
        pos = as_tensor(positions, "positions", device=self.image.device)
        check_float(pos, "positions")
        check_shape(pos, "positions", (b, n, 2), f"(B, N, 2) = ({b}, {n}, 2)")
        check_finite(pos, "positions")
        if (pos < -0.5).any() or (pos[..., 0] >= h - 0.5).any() or (pos[..., 1] >= w - 0.5).any():
            raise ValueError(f"positions: expected (row, col) in [-0.5, {h} - 0.5) x [-0.5, {w} - 0.5)")
        if log_weights is None:
            lw = torch.full((b, n), -math.log(n), dtype=torch.float32, device=pos.device)
        else:
            lw = as_tensor(log_weights, "log_weights", device=pos.device)
            check_float(lw, "log_weights")
            check_shape(lw, "log_weights", (b, n), f"(B, N) = ({b}, {n})")
            if torch.isnan(lw).any() or (lw == math.inf).any():
                raise ValueError("log_weights: expected finite values or -inf, found NaN or +inf")
            log_z = torch.logsumexp(lw.float(), dim=1, keepdim=True)
            if not torch.isfinite(log_z).all():
                raise ValueError("log_weights: a filter has every particle at zero weight")
            lw = lw.float() - log_z
        self.positions = _planar(pos.float())
        self.log_weights = lw
        self._cache = None
        return self

    def to(self, device) -> ParticleFilter:
        """Move the observation model and any current state to ``device`` (the generator stays where it is)."""
        if isinstance(self.observation_model, torch.nn.Module):
            self.observation_model.to(device)
        if self.image is not None:
            self.image = self.image.to(device)
            self._begin_episode(self.image)
            self._episode_constants(self.image)
            self.positions = self.positions.to(device)
            self.log_weights = self.log_weights.to(device)
            self.num_resamples = self.num_resamples.to(device)
            self.last_degenerate = self.last_degenerate.to(device)
            if self._log_prior is not None:
                self._log_prior = self._log_prior.to(device)
            self._cache = None
        return self

    def _sample_prior(self, rows: torch.Tensor) -> torch.Tensor:
        """``(len(rows), N, 2)`` positions from the prior of filters ``rows``."""
        h, w = self.grid_shape
        device = self.image.device
        m, n = rows.numel(), self.num_particles
        if self._log_prior is None:
            u = _uniform((m, n, 2), self.generator, device)
            return _clamp_to_grid((u * torch.tensor([h, w], device=device) - 0.5).float(), h, w)
        probs = self._log_prior[rows].flatten(1).double().exp()
        cells = _invert_cdf(probs / probs.sum(dim=1, keepdim=True), _uniform((m, n), self.generator, device))
        centre = torch.stack([cells // w, cells % w], dim=-1).double()
        return _clamp_to_grid((centre + _uniform((m, n, 2), self.generator, device) - 0.5).float(), h, w)

    def __repr__(self) -> str:
        return (
            f"ParticleFilter(num_particles={self.num_particles}, motion_noise={self.motion_noise}, "
            f"transition_noise={self.transition_noise}, resampling={self.resampling!r}, "
            f"ess_threshold={self.ess_threshold}, render={self.render!r}, belief_floor={self.belief_floor}, "
            f"on_degenerate={self.on_degenerate!r})"
        )


__all__ = [
    "ParticleFilter",
    "systematic_resample",
    "stratified_resample",
    "residual_resample",
    "multinomial_resample",
    "effective_sample_size",
    "bilinear_log_likelihood",
    "RESAMPLERS",
]
