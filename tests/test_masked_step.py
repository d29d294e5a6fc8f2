"""Masked ``step_moves(..., active=mask)`` of the comparators (particle, Kalman, unscented Kalman).

Brute force: the same ``B`` rows are stepped twice from one seed, once masked (the inactive rows'
readings NaN or -inf everywhere, their moves out of range) and once unmasked (those rows reading a flat
map, the state a masked row is promised to be computed with). After every call the active rows must be
equal to the bit in both runs, later unmasked steps included (so the masked step drew the same random
numbers), and the inactive rows' whole state must be what it was before the masked call.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch

from envs.core.filters import masks_rows, step_beliefs
from tactile_bayes import HistogramFilter, ParticleFilter, ShiftTransition, UniformObservation
from tactile_bayes.base import Filter
from tactile_bayes.kalman import KalmanFilter, UnscentedKalmanFilter

B, H, W, M = 5, 24, 24, 3


def _bump() -> torch.Tensor:
    rr = torch.arange(H, dtype=torch.float32)[:, None]
    cc = torch.arange(W, dtype=torch.float32)[None, :]
    return -0.5 * ((rr - 6.0) ** 2 + (cc - 17.0) ** 2) / 1.5**2


class MapModel:
    """The observation plus a fixed sharp bump is the log-likelihood map, ``(B, H, W)``: a zero reading (what
    a masked row is computed with) is informative, as a tactile model's "no contact" is, so the reference
    run's inactive rows update, resample and draw random numbers."""

    bump = _bump()

    def __call__(self, observation, action, image):
        return observation + self.bump


class BatchedMapModel(MapModel):
    """The same, scoring all ``M`` moves in one call as the learned models do."""

    def log_likelihood(self, observations, actions, encoding):
        return observations + self.bump


class BadOnZeroModel(MapModel):
    """A model that answers a zero reading with ``fill`` everywhere (NaN: an invalid map, -inf: a degenerate
    one): a masked row must make neither an error nor a reset."""

    def __init__(self, fill: float):
        self.fill = fill

    def __call__(self, observation, action, image):
        zero = (observation == 0).flatten(1).all(dim=1)[:, None, None]
        return torch.where(zero, self.fill, observation + self.bump)


def gaussian_maps(gen: torch.Generator, sigma: float = 2.5) -> torch.Tensor:
    """``(B, M, H, W)`` float32 Gaussian log-likelihood maps around random centres."""
    centres = torch.rand((B, M, 2), generator=gen, dtype=torch.float64) * torch.tensor([H - 1.0, W - 1.0])
    rr = torch.arange(H, dtype=torch.float64)[:, None]
    cc = torch.arange(W, dtype=torch.float64)[None, :]
    d2 = (rr - centres[..., 0, None, None]) ** 2 + (cc - centres[..., 1, None, None]) ** 2
    return (-0.5 * d2 / sigma**2).float()


def make(kind: str, model, on_degenerate: str = "raise") -> Filter:
    if kind == "particle":
        return ParticleFilter(
            model, num_particles=200, transition_noise=0.1, generator=torch.Generator().manual_seed(3),
            on_degenerate=on_degenerate,
        )
    if kind == "kalman":
        return KalmanFilter(model, transition_noise=0.1, on_degenerate=on_degenerate)
    return UnscentedKalmanFilter(model, transition_noise=0.1, on_degenerate=on_degenerate)


def state(filt: Filter) -> dict[str, torch.Tensor]:
    """Everything the filter holds per row, as ``(B, ...)`` tensors."""
    if isinstance(filt, ParticleFilter):
        out = {
            "positions": filt.positions.clone(),
            "log_weights": filt.log_weights.clone(),
            "num_resamples": filt.num_resamples.clone(),
        }
    else:
        out = {"mean": filt.mean.clone(), "covariance": filt.covariance.clone()}
        # every filterpy attribute the step writes, not only x and P
        for name in ("x_prior", "P_prior", "x_post", "P_post"):
            out[name] = torch.from_numpy(np.stack([np.asarray(getattr(f, name)) for f in filt._filters]))
    out["log_belief"] = filt.log_belief.clone()
    return out


def rows_equal(a: dict, b: dict, rows) -> bool:
    return all(torch.equal(a[k][rows], b[k][rows]) for k in a)


MASKS = [
    torch.tensor([True, False, True, True, False]),
    torch.tensor([False, True, True, False, True]),
    torch.tensor([True, True, True, True, True]),
    torch.tensor([False, False, False, False, False]),
    torch.tensor([True, False, False, False, False]),
]


@pytest.mark.parametrize("model_cls", [MapModel, BatchedMapModel])
@pytest.mark.parametrize("kind", ["particle", "kalman", "ukf"])
def test_masked_rows_are_left_and_active_rows_match_unmasked(kind, model_cls):
    gen = torch.Generator().manual_seed(11)
    image = torch.zeros(B, H, W)
    masked, plain = make(kind, model_cls()), make(kind, model_cls())
    masked.reset(image)
    plain.reset(image)
    for call, mask in enumerate(MASKS):
        maps = gaussian_maps(gen)
        actions = torch.randint(0, 4, (B, M), generator=gen)
        inactive = ~mask
        # what the masked run gets in its inactive rows: garbage of every kind
        garbage = maps.clone()
        garbage[inactive] = math.nan if call % 2 else -math.inf
        bad_actions = torch.where(mask[:, None], actions, torch.full_like(actions, 7 - 9 * (call % 2)))
        # what the unmasked run gets there: what the environments have always fed such rows, zero
        # readings and move 0
        zeros = torch.where(mask[:, None, None, None], maps, torch.zeros_like(maps))
        before = state(masked)
        masked.step_moves(garbage, bad_actions, active=mask)
        plain.step_moves(zeros, torch.where(mask[:, None], actions, torch.zeros_like(actions)))
        after, ref = state(masked), state(plain)
        assert rows_equal(after, ref, mask), f"call {call}: active rows differ from the unmasked step"
        assert rows_equal(after, before, inactive), f"call {call}: an inactive row changed"
        assert not masked.last_degenerate[inactive].any()
        assert torch.isfinite(masked.log_belief).all()
        # bring the unmasked run's inactive rows back to the masked run's state for the next call
        sync(plain, masked, inactive)
    # later unmasked steps: same random stream, so the same results everywhere
    for _ in range(3):
        maps, actions = gaussian_maps(gen), torch.randint(0, 4, (B, M), generator=gen)
        masked.step_moves(maps, actions)
        plain.step_moves(maps, actions)
    assert rows_equal(state(masked), state(plain), torch.ones(B, dtype=torch.bool))


def sync(dst: Filter, src: Filter, rows: torch.Tensor) -> None:
    """Copy rows ``rows`` of ``src``'s state into ``dst`` (a test helper; touches no random stream)."""
    if isinstance(dst, ParticleFilter):
        r = rows[:, None, None]
        planar = torch.where(r, src.positions.transpose(1, 2), dst.positions.transpose(1, 2)).contiguous()
        dst.positions = planar.transpose(1, 2)
        dst.log_weights = torch.where(rows[:, None], src.log_weights, dst.log_weights)
        dst.num_resamples = torch.where(rows, src.num_resamples, dst.num_resamples)
        dst._cache = None
    else:
        for i in rows.nonzero().flatten().tolist():
            dst._filters[i] = copy.deepcopy(src._filters[i])
        dst._cache = None


@pytest.mark.parametrize("kind", ["particle", "kalman", "ukf"])
@pytest.mark.parametrize("fill", [math.nan, -math.inf])
@pytest.mark.parametrize("on_degenerate", ["raise", "reset"])
def test_garbage_in_inactive_rows_neither_raises_nor_resets(kind, on_degenerate, fill):
    filt = make(kind, BadOnZeroModel(fill), on_degenerate=on_degenerate)
    filt.reset(torch.zeros(B, H, W))
    gen = torch.Generator().manual_seed(2)
    filt.step_moves(gaussian_maps(gen), torch.randint(0, 4, (B, M), generator=gen))
    mask = torch.tensor([True, True, False, False, False])
    maps = gaussian_maps(gen)
    maps[2] = math.nan
    maps[3] = -math.inf
    maps[4] = math.inf
    actions = torch.randint(0, 4, (B, M), generator=gen)
    actions[2:] = torch.tensor([-3, 4, 99])
    before = state(filt)
    filt.step_moves(maps, actions, active=mask)
    assert rows_equal(state(filt), before, ~mask)
    assert not filt.last_degenerate.any()
    # the same garbage in an active row is still an error at the boundary
    with pytest.raises(ValueError):
        filt.step_moves(maps, actions, active=torch.tensor([True, True, True, False, False]))


@pytest.mark.parametrize("kind", ["particle", "kalman", "ukf"])
def test_active_argument_is_checked(kind):
    filt = make(kind, MapModel())
    filt.reset(torch.zeros(B, H, W))
    maps, actions = torch.zeros(B, M, H, W), torch.zeros(B, M, dtype=torch.long)
    with pytest.raises(TypeError, match="bool"):
        filt.step_moves(maps, actions, active=torch.ones(B))
    with pytest.raises(ValueError, match="shape"):
        filt.step_moves(maps, actions, active=torch.ones(B + 1, dtype=torch.bool))


class NoMaskFilter(HistogramFilter):
    """A user's filter whose step_moves does not take a mask (the base class's)."""

    supports_active = False
    step_moves = Filter.step_moves


def test_env_uses_the_filters_own_masked_step():
    model = MapModel()
    for filt in (ParticleFilter(model), KalmanFilter(model), UnscentedKalmanFilter(model),
                 HistogramFilter(ShiftTransition(), UniformObservation())):
        assert masks_rows(filt), type(filt).__name__
    plain = NoMaskFilter(ShiftTransition(), UniformObservation())
    plain.reset(torch.zeros(B, H, W))
    with pytest.raises(TypeError, match="cannot leave some rows untouched"):
        plain.step_moves(torch.zeros(B, M, 4, 2), torch.zeros(B, M, dtype=torch.long),
                         active=torch.tensor([True, False, True, True, True]))

    # through the environments' entry point: the inactive rows (zeros in the env, NaN here) are untouched
    filt = make("particle", MapModel())
    filt.reset(torch.zeros(B, H, W))
    gen = torch.Generator().manual_seed(9)
    active = np.array([True, False, True, False, True])
    maps = gaussian_maps(gen)
    maps[~torch.from_numpy(active)] = math.nan
    before = state(filt)
    step_beliefs(filt, maps, torch.randint(0, 4, (B, M), generator=gen), active, masks_rows(filt))
    assert rows_equal(state(filt), before, ~torch.from_numpy(active))


@pytest.mark.parametrize("kind", ["particle", "kalman"])
def test_core_steps_only_the_active_rows_of_a_comparator(kind):
    """Through the environments' pipeline (real MuJoCo): a row left out of a step keeps the comparator's
    whole state, and the core reads its belief from the filter, which is now right for every row."""
    from envs.core import make_core
    from tactile_bayes import UniformObservation as Uniform

    def factory(batch_size):
        if kind == "particle":
            return ParticleFilter(Uniform(), num_particles=100, generator=torch.Generator().manual_seed(0))
        return KalmanFilter(Uniform())

    core = make_core("localization", num_envs=3, filter=factory, max_steps=6)
    assert core.filter_masks
    core.reset([0, 1, 2], [np.random.default_rng(i) for i in range(3)])
    core.step(np.array([0, 1, 2]), active=[0, 1, 2])
    before = state(core.filter)
    core.step(np.array([2, 3, 1]), active=[0, 2])
    after = state(core.filter)
    idle = torch.tensor([False, True, False])
    assert rows_equal(after, before, idle)
    moved = ~idle
    if kind == "particle":  # every particle of a stepped row moved
        assert not torch.equal(after["positions"][moved], before["positions"][moved])
    core.close()
