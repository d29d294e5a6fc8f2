"""HistogramFilter against exact references: a dense-matrix Bayes filter and filterpy's 1-D discrete_bayes."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from filterpy import discrete_bayes
from hypothesis import given, settings
from hypothesis import strategies as st

from tactile_bayes import ConvTransition, DegenerateLikelihoodError, HistogramFilter, ShiftTransition
from tactile_bayes.actions import MOVE_DELTAS
from tactile_bayes.observation import GivenLikelihood


def dense_transition(h: int, w: int, action: int, noise: float, boundary: str = "stay") -> np.ndarray:
    """T[s', s] = p(s' | s, a) built cell by cell from the model's definition, float64; under the "exit"
    boundary a move off the grid takes its probability with it (the columns no longer sum to 1)."""
    t = np.zeros((h * w, h * w))
    for r in range(h):
        for c in range(w):
            for b, (dr, dc) in enumerate(MOVE_DELTAS):
                p = 1 - noise if b == action else noise / 3
                rr, cc = r + dr, c + dc
                if not (0 <= rr < h and 0 <= cc < w):
                    if boundary == "exit":
                        continue
                    rr, cc = r, c
                t[rr * w + cc, r * w + c] += p
    return t


def brute_force(prior, logliks, actions, noise, boundary="stay"):
    h, w = prior.shape
    bel = prior.reshape(-1).astype(np.float64)
    out = []
    for ll, a in zip(logliks, actions, strict=True):
        bel = dense_transition(h, w, a, noise, boundary) @ bel
        bel = bel * np.exp(ll.reshape(-1).astype(np.float64))
        bel /= bel.sum()
        out.append(bel.reshape(h, w))
    return out


@pytest.mark.parametrize("shape", [(4, 5), (6, 6), (1, 7)])
@pytest.mark.parametrize("noise", [0.0, 0.1, 0.5])
def test_matches_dense_bayes_filter(shape, noise):
    rng = np.random.default_rng(0)
    h, w = shape
    b, steps = 3, 12
    prior = rng.random((b, h, w)) + 0.01
    prior[0] = 0
    prior[0, 0, 0] = 1.0  # a corner
    prior[1] = 0
    prior[1, h - 1, w // 2] = 1.0  # an edge
    prior /= prior.sum(axis=(1, 2), keepdims=True)
    logliks = rng.normal(0, 2, (steps, b, h, w))
    actions = rng.integers(0, 4, (steps, b))
    f = HistogramFilter(ShiftTransition(noise), GivenLikelihood())
    f.reset(torch.zeros(b, h, w), prior=torch.tensor(prior, dtype=torch.float32))
    got = []
    for t in range(steps):
        f.step(torch.tensor(logliks[t], dtype=torch.float32), torch.tensor(actions[t]))
        got.append(f.belief.numpy())
    for i in range(b):
        ref = brute_force(prior[i], logliks[:, i], actions[:, i], noise)
        for t in range(steps):
            np.testing.assert_allclose(got[t][i], ref[t], atol=1e-5)


@pytest.mark.parametrize("noise", [0.0, 0.1])
def test_exit_boundary_matches_a_dense_filter_that_drops_what_leaves_the_grid(noise):
    # noise 0 runs the single-tap fast path, noise > 0 the general one; step_moves is the envs' path
    rng = np.random.default_rng(3)
    b, h, w, steps = 3, 5, 6, 10
    prior = rng.random((b, h, w)) + 0.05
    prior /= prior.sum(axis=(1, 2), keepdims=True)
    logliks = rng.normal(0, 1, (steps, b, h, w))
    actions = rng.integers(0, 4, (steps, b))
    transition = ShiftTransition(noise)
    transition.boundary = "exit"
    f = HistogramFilter(transition, GivenLikelihood())
    f.reset(torch.zeros(b, h, w), prior=torch.tensor(prior, dtype=torch.float32))
    moves = HistogramFilter(transition, GivenLikelihood())
    moves.reset(torch.zeros(b, h, w), prior=torch.tensor(prior, dtype=torch.float32))
    for t in range(steps):
        f.step(torch.tensor(logliks[t], dtype=torch.float32), torch.tensor(actions[t]))
    moves.step_moves(torch.tensor(logliks.transpose(1, 0, 2, 3), dtype=torch.float32), torch.tensor(actions.T))
    for i in range(b):
        ref = brute_force(prior[i], logliks[:, i], actions[:, i], noise, "exit")[-1]
        np.testing.assert_allclose(f.belief[i].numpy(), ref, atol=1e-5)
        np.testing.assert_allclose(moves.belief[i].numpy(), ref, atol=1e-5)
        assert not np.allclose(ref, brute_force(prior[i], logliks[:, i], actions[:, i], noise)[-1], atol=1e-3)


def test_exit_boundary_empties_the_edge_the_hand_walked_towards_and_detects_a_belief_that_left():
    transition = ShiftTransition(0.0)
    transition.boundary = "exit"
    f = HistogramFilter(transition, GivenLikelihood(), on_degenerate="raise")
    f.reset(torch.zeros(1, 4, 4))
    f.predict(torch.tensor([0]))  # NORTH from uniform: the bottom row had no one to come from
    np.testing.assert_allclose(f.belief[0, 3].numpy(), 0.0)
    np.testing.assert_allclose(f.belief[0, :3].numpy(), 1 / 12, atol=1e-6)
    prior = torch.zeros(1, 4, 4)
    prior[0, 0, 2] = 1.0
    f.reset(torch.zeros(1, 4, 4), prior=prior)
    with pytest.raises(DegenerateLikelihoodError):
        f.step(torch.zeros(1, 4, 4), torch.tensor([0]))  # all of it left through the top
    with pytest.raises(ValueError, match="boundary: expected one of"):
        transition.boundary = "wrap"


def test_predict_alone_matches_dense_matrix_and_conserves_mass():
    rng = np.random.default_rng(1)
    h, w = 5, 4
    prior = rng.random((4, h, w))
    prior /= prior.sum(axis=(1, 2), keepdims=True)
    f = HistogramFilter(ShiftTransition(0.2), GivenLikelihood())
    f.reset(torch.zeros(4, h, w), prior=torch.tensor(prior, dtype=torch.float32))
    f.predict(torch.arange(4))
    for a in range(4):
        ref = dense_transition(h, w, a, 0.2) @ prior[a].reshape(-1)
        np.testing.assert_allclose(f.belief[a].numpy().reshape(-1), ref, atol=1e-6)
    np.testing.assert_allclose(f.belief.sum(dim=(1, 2)).numpy(), 1.0, atol=1e-6)


def test_action_directions_in_image_coordinates():
    f = HistogramFilter(ShiftTransition(0.0), GivenLikelihood())
    prior = torch.zeros(4, 5, 5)
    prior[:, 2, 2] = 1
    f.reset(torch.zeros(4, 5, 5), prior=prior)
    f.predict(torch.tensor([0, 1, 2, 3]))
    assert f.map_estimate().tolist() == [[1, 2], [3, 2], [2, 3], [2, 1]]


def test_move_off_grid_stays():
    f = HistogramFilter(ShiftTransition(0.0), GivenLikelihood())
    prior = torch.zeros(1, 3, 3)
    prior[0, 0, 0] = 1
    f.reset(torch.zeros(1, 3, 3), prior=prior)
    f.predict(torch.tensor([0]))
    assert f.belief[0, 0, 0].item() == pytest.approx(1.0)


def test_matches_filterpy_discrete_bayes_1d():
    """On a 1 x W grid, EAST with noise is filterpy's predict with kernel [noise/3, 0, 1-noise] away from the edges;
    the boundary differs (filterpy wraps or truncates), so compare on a prior whose mass stays interior."""
    rng = np.random.default_rng(2)
    w, noise = 30, 0.15
    prior = np.zeros(w)
    prior[10:15] = rng.random(5) + 0.1
    prior /= prior.sum()
    f = HistogramFilter(ShiftTransition(noise), GivenLikelihood())
    f.reset(torch.zeros(1, 1, w), prior=torch.tensor(prior[None, None], dtype=torch.float32))
    ref = prior.copy()
    for _ in range(5):
        lik = rng.random(w) + 0.05
        # NORTH/SOUTH leave the row in place on a 1-row grid: their 2 * noise / 3 joins the "stay" tap.
        ref = discrete_bayes.predict(ref, offset=0, kernel=[noise / 3, 2 * noise / 3, 1 - noise])
        ref = discrete_bayes.update(lik, ref)
        f.step(torch.tensor(np.log(lik)[None, None], dtype=torch.float32), torch.tensor([2]))
        np.testing.assert_allclose(f.belief[0, 0].numpy(), ref, atol=1e-5)


def test_extreme_likelihoods_stay_finite_and_normalised():
    h = w = 8
    f = HistogramFilter(ShiftTransition(0.05), GivenLikelihood())
    f.reset(torch.zeros(2, h, w))
    ll = torch.full((2, h, w), -1e4)
    ll[0, 3, 3] = 0.0
    ll[1] = -math.inf
    ll[1, 5, 2] = 0.0
    f.step(ll, torch.tensor([0, 1]))
    bel = f.belief
    assert torch.isfinite(bel).all()
    torch.testing.assert_close(bel.sum(dim=(1, 2)), torch.ones(2))
    assert f.map_estimate()[1].tolist() == [5, 2]
    assert bel[1, 5, 2].item() == pytest.approx(1.0)


def test_cells_below_float32_range_survive_in_log_space():
    """A cell at relative probability e^-1e4 underflows to 0 in probability space, but the next sharp
    likelihood that rules out every other cell must find it: only log space can."""
    f = HistogramFilter(ShiftTransition(0.0), GivenLikelihood())
    f.reset(torch.zeros(1, 4, 4))
    ll = torch.zeros(1, 4, 4)
    ll[0, 1, 1] = -1e4
    f.update(ll, torch.tensor([0]))
    assert f.belief[0, 1, 1].item() == 0.0
    ll2 = torch.full((1, 4, 4), -math.inf)
    ll2[0, 1, 1] = 0.0
    f.update(ll2, torch.tensor([0]))
    assert f.belief[0, 1, 1].item() == pytest.approx(1.0)


def test_degenerate_likelihood_raises_with_index():
    f = HistogramFilter(ShiftTransition(0.0), GivenLikelihood())
    f.reset(torch.zeros(3, 4, 4))
    ll = torch.zeros(3, 4, 4)
    ll[2] = -math.inf
    with pytest.raises(DegenerateLikelihoodError, match=r"\[2\]"):
        f.update(ll, torch.tensor([0, 0, 0]))


def test_degenerate_likelihood_reset_option():
    prior = torch.rand(2, 4, 4)
    f = HistogramFilter(ShiftTransition(0.0), GivenLikelihood(), on_degenerate="reset")
    f.reset(torch.zeros(2, 4, 4), prior=prior)
    ll = torch.randn(2, 4, 4)
    ll[1] = -math.inf
    f.update(ll, torch.tensor([0, 0]))
    assert f.last_degenerate.tolist() == [False, True]
    torch.testing.assert_close(f.belief[1], prior[1] / prior[1].sum())
    expected0 = torch.softmax((ll[0] + (prior[0] / prior[0].sum()).log()).flatten(), 0).reshape(4, 4)
    torch.testing.assert_close(f.belief[0], expected0)


def test_degenerate_when_likelihood_only_allows_zero_probability_cells():
    f = HistogramFilter(ShiftTransition(0.0), GivenLikelihood())
    prior = torch.zeros(1, 4, 4)
    prior[0, 0, 0] = 1
    f.reset(torch.zeros(1, 4, 4), prior=prior)
    ll = torch.full((1, 4, 4), -math.inf)
    ll[0, 3, 3] = 0
    with pytest.raises(DegenerateLikelihoodError):
        f.update(ll, torch.tensor([0]))


@settings(max_examples=40, deadline=None)
@given(
    scale=st.floats(min_value=0.0, max_value=1e4),
    seed=st.integers(0, 2**31 - 1),
    noise=st.floats(min_value=0.0, max_value=1.0),
    neg_inf_frac=st.floats(min_value=0.0, max_value=0.95),
)
def test_property_finite_and_normalised(scale, seed, noise, neg_inf_frac):
    g = torch.Generator().manual_seed(seed)
    f = HistogramFilter(ShiftTransition(noise), GivenLikelihood(), on_degenerate="reset")
    f.reset(torch.zeros(2, 6, 7))
    for _ in range(5):
        ll = torch.randn(2, 6, 7, generator=g) * scale
        ll[torch.rand(2, 6, 7, generator=g) < neg_inf_frac] = -math.inf
        f.step(ll, torch.randint(0, 4, (2,), generator=g))
        bel = f.belief
        assert torch.isfinite(bel).all()
        assert not torch.isnan(f.log_belief).any()
        torch.testing.assert_close(bel.sum(dim=(1, 2)), torch.ones(2), atol=1e-5, rtol=0)
        assert torch.isfinite(f.entropy()).all()


def test_ten_thousand_sharp_steps_stay_finite():
    """A long run with sharp likelihoods that track a moving state."""
    g = torch.Generator().manual_seed(0)
    h = w = 16
    f = HistogramFilter(ShiftTransition(0.1), GivenLikelihood())
    f.reset(torch.zeros(4, h, w))
    rows, cols = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    state = torch.randint(0, h, (4, 2), generator=g)
    deltas = torch.tensor(MOVE_DELTAS)
    for _ in range(10_000):
        a = torch.randint(0, 4, (4,), generator=g)
        state = (state + deltas[a]).clamp(0, h - 1)
        d2 = (rows[None] - state[:, 0, None, None]) ** 2 + (cols[None] - state[:, 1, None, None]) ** 2
        f.step(-50.0 * d2.float(), a)
    assert torch.isfinite(f.belief).all()
    torch.testing.assert_close(f.belief.sum(dim=(1, 2)), torch.ones(4))
    assert (f.map_estimate() == state).all()


def test_conv_transition_conserves_mass_and_matches_dense_kernel():
    torch.manual_seed(0)
    t = ConvTransition(kernel_size=5)
    with torch.no_grad():
        t.logits.normal_()
    h, w = 6, 7
    prior = torch.rand(4, h, w, dtype=torch.float64)
    prior /= prior.sum(dim=(1, 2), keepdim=True)
    pred = t(prior.log(), torch.arange(4)).exp()
    torch.testing.assert_close(pred.sum(dim=(1, 2)), torch.ones(4, dtype=torch.float64))
    kern = t.kernel().double()
    for a in range(4):
        ref = torch.zeros(h, w, dtype=torch.float64)
        for r in range(h):
            for c in range(w):
                for i in range(5):
                    for j in range(5):
                        rr, cc = r + i - 2, c + j - 2
                        if not (0 <= rr < h and 0 <= cc < w):
                            rr, cc = r, c
                        ref[rr, cc] += kern[a, i, j] * prior[a, r, c]
        torch.testing.assert_close(pred[a], ref)


def test_conv_transition_log_prob_matches_prediction_and_has_finite_grads():
    torch.manual_seed(0)
    t = ConvTransition(kernel_size=3)
    h, w = 5, 5
    pix = torch.tensor([[0, 0], [2, 2], [4, 1], [0, 3]])
    act = torch.tensor([0, 1, 1, 3])
    nxt = torch.tensor([[0, 0], [3, 2], [4, 1], [1, 2]])
    lp = t.log_prob(pix, act, nxt, (h, w))
    one_hot = torch.full((4, h, w), -math.inf)
    one_hot[torch.arange(4), pix[:, 0], pix[:, 1]] = 0
    with torch.no_grad():
        pred = t(one_hot, act)
    torch.testing.assert_close(lp.detach(), pred[torch.arange(4), nxt[:, 0], nxt[:, 1]])
    lp.sum().backward()
    assert torch.isfinite(t.logits.grad).all()


def test_shift_transition_is_a_conv_transition_special_case():
    shift = ShiftTransition(0.3)
    conv = ConvTransition()
    with torch.no_grad():
        conv.logits.copy_(shift.log_kernel().clamp_min(-1e4))
    lb = torch.log_softmax(torch.randn(4, 6, 6).flatten(1), 1).reshape(4, 6, 6)
    torch.testing.assert_close(conv(lb, torch.arange(4)), shift(lb, torch.arange(4)), atol=1e-5, rtol=0)


def test_reset_rows_restarts_only_those_rows():
    from tactile_bayes.models import FactorizedObservationModel

    torch.manual_seed(0)
    model = FactorizedObservationModel(image_size=16, tau=4, feature_dim=4, base_channels=4, depth=2).eval()
    f = HistogramFilter(ShiftTransition(0.1), model)
    img = torch.rand(3, 16, 16)
    obs = torch.randn(3, 4, 2)
    with torch.no_grad():
        f.reset(img)
        for t in range(3):
            f.step(obs, torch.tensor([t % 4, 1, 2]))
        before = f.log_belief.clone()
        enc_before = f.image_encoding.features.clone()
        img2 = img.clone()
        img2[1] = torch.rand(16, 16)
        prior = torch.rand(3, 16, 16)
        f.reset_rows([1], img2, prior=prior)
        assert torch.equal(f.log_belief[[0, 2]], before[[0, 2]])
        assert torch.equal(f.image_encoding.features[[0, 2]], enc_before[[0, 2]])
        torch.testing.assert_close(f.belief[1], prior[1] / prior[1].sum())
        fresh = model.encode_image(img2[1:2]).features
        torch.testing.assert_close(f.image_encoding.features[1:2], fresh)
    with pytest.raises(ValueError, match="rows"):
        f.reset_rows([5], img2)


def test_tempered_update_matches_dense_filter_with_powered_likelihood():
    rng = np.random.default_rng(5)
    h, w, beta = 4, 5, 0.3
    prior = rng.random((1, h, w))
    prior /= prior.sum()
    logliks = rng.normal(0, 3, (6, 1, h, w))
    actions = rng.integers(0, 4, (6, 1))
    f = HistogramFilter(ShiftTransition(0.2), GivenLikelihood(), likelihood_scale=beta)
    f.reset(torch.zeros(1, h, w), prior=torch.tensor(prior, dtype=torch.float32))
    for t in range(6):
        f.step(torch.tensor(logliks[t], dtype=torch.float32), torch.tensor(actions[t]))
    ref = brute_force(prior[0], beta * logliks[:, 0], actions[:, 0], 0.2)[-1]
    np.testing.assert_allclose(f.belief[0].numpy(), ref, atol=1e-5)
    with pytest.raises(ValueError, match="likelihood_scale"):
        HistogramFilter(ShiftTransition(), GivenLikelihood(), likelihood_scale=0.0)


def test_conv_transition_pruning_drops_small_taps_and_renormalises():
    conv = ConvTransition(min_prob=1e-3)
    with torch.no_grad():
        conv.logits.copy_(
            torch.log(torch.tensor([0.9, 0.0995, 0.0005] + [1e-9] * 6)).repeat(4, 1).reshape(4, 3, 3)
        )
    k = conv.kernel().flatten(1)
    torch.testing.assert_close(k[:, :2], torch.tensor([[0.9, 0.0995]]).expand(4, 2) / 0.9995)
    assert (k[:, 2:] == 0).all()
    lb = torch.log_softmax(torch.randn(4, 6, 6).flatten(1), 1).reshape(4, 6, 6)
    torch.testing.assert_close(conv(lb, torch.arange(4)).exp().sum(dim=(1, 2)), torch.ones(4))
    with pytest.raises(ValueError, match="min_prob"):
        ConvTransition(min_prob=1.0)


def _masked_setup(b=4, h=6, w=5, m=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    lik = torch.randn(b, m, h, w, generator=g, dtype=torch.float64) * 3
    acts = torch.randint(0, 4, (b, m), generator=g)
    prior = torch.rand(b, h, w, generator=g, dtype=torch.float64)
    image = torch.zeros(b, h, w, dtype=torch.float64)
    return lik, acts, prior, image


@pytest.mark.parametrize("likelihood_scale", [1.0, 0.4])
def test_step_moves_with_active_leaves_inactive_rows_exactly_and_steps_the_others_as_usual(likelihood_scale):
    lik, acts, prior, image = _masked_setup()
    active = torch.tensor([True, False, True, False])
    full = HistogramFilter(ShiftTransition(0.2), GivenLikelihood(), likelihood_scale=likelihood_scale)
    masked = HistogramFilter(ShiftTransition(0.2), GivenLikelihood(), likelihood_scale=likelihood_scale)
    full.reset(image, prior).step_moves(lik, acts)
    masked.reset(image, prior)
    before = masked.log_belief.clone()
    junk = lik.clone()
    junk[~active] = -math.inf  # an inactive row's reading is ignored, even one that rules out every cell
    junk[1, 0, 0, 0] = math.nan
    masked.step_moves(junk, acts, active=active)
    assert torch.equal(masked.log_belief[active], full.log_belief[active])
    assert torch.equal(masked.log_belief[~active], before[~active])
    assert not masked.last_degenerate.any()
    # all True is the unmasked step, bit for bit
    again = HistogramFilter(ShiftTransition(0.2), GivenLikelihood(), likelihood_scale=likelihood_scale)
    again.reset(image, prior).step_moves(lik, acts, active=torch.ones(4, dtype=torch.bool))
    assert torch.equal(again.log_belief, full.log_belief)


def test_step_moves_active_keeps_inactive_rows_when_an_active_row_is_degenerate():
    lik, acts, prior, image = _masked_setup()
    lik[0] = -math.inf  # active row 0: degenerate
    f = HistogramFilter(ShiftTransition(), GivenLikelihood(), on_degenerate="reset").reset(image, prior)
    start = f.log_belief.clone()
    active = torch.tensor([True, True, False, True])
    f.step_moves(lik, acts, active=active)
    assert torch.equal(f.log_belief[2], start[2]) and f.last_degenerate.tolist() == [
        True,
        False,
        False,
        False,
    ]
    strict = HistogramFilter(ShiftTransition(), GivenLikelihood()).reset(image, prior)
    with pytest.raises(DegenerateLikelihoodError, match=r"\[0\]"):
        strict.step_moves(lik, acts, active=active)
    assert torch.equal(strict.log_belief[2], start[2])


@pytest.mark.parametrize(
    "active, error, match",
    [
        (torch.tensor([1, 0, 1, 1]), TypeError, "active: expected a bool tensor"),
        (torch.tensor([True, False]), ValueError, r"active: expected shape \(B,\) = \(4,\)"),
    ],
)
def test_step_moves_active_is_validated(active, error, match):
    lik, acts, prior, image = _masked_setup()
    f = HistogramFilter(ShiftTransition(), GivenLikelihood()).reset(image, prior)
    with pytest.raises(error, match=match):
        f.step_moves(lik, acts, active=active)


def test_a_filter_that_cannot_mask_rows_says_so():
    from tactile_bayes import KalmanFilter

    class NoMask(KalmanFilter):  # a user filter that does not declare masking support
        supports_active = False

    lik, acts, prior, image = _masked_setup()
    f = NoMask(GivenLikelihood()).reset(image.float(), prior.float())
    with pytest.raises(TypeError, match="cannot leave some rows untouched"):
        f.step_moves(lik.float(), acts, active=torch.tensor([True, False, True, True]))


def test_step_moves_active_with_a_model_scoring_all_moves_in_one_call():
    from tactile_bayes.models import FactorizedObservationModel

    torch.manual_seed(0)
    model = FactorizedObservationModel(image_size=16, tau=4, feature_dim=4, base_channels=4, depth=2)
    g = torch.Generator().manual_seed(1)
    image, obs = torch.rand(3, 16, 16, generator=g), torch.randn(3, 5, 4, 2, generator=g)
    acts = torch.randint(0, 4, (3, 5), generator=g)
    active = torch.tensor([False, True, True])
    with torch.inference_mode():
        full = HistogramFilter(ConvTransition(), model).reset(image)
        masked = HistogramFilter(ConvTransition(), model).reset(image)
        start = masked.log_belief.clone()
        full.step_moves(obs, acts)
        masked.step_moves(obs, acts, active=active)
    assert torch.equal(masked.log_belief[active], full.log_belief[active])
    assert torch.equal(masked.log_belief[0], start[0])


def test_set_log_belief_restores_a_saved_belief_and_refuses_bad_ones():
    lik, acts, prior, image = _masked_setup()
    f = HistogramFilter(ShiftTransition(0.1), GivenLikelihood()).reset(image, prior).step_moves(lik, acts)
    saved = f.log_belief.clone()
    f.reset(image).set_log_belief(saved + 3.0)  # an unnormalised copy is renormalised
    torch.testing.assert_close(f.log_belief, saved, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="expected shape"):
        f.set_log_belief(saved[:2])
    with pytest.raises(ValueError, match="NaN or \\+inf"):
        f.set_log_belief(torch.full_like(saved, math.nan))
    with pytest.raises(ValueError, match="zero total probability"):
        f.set_log_belief(torch.full_like(saved, -math.inf))
