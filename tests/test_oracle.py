"""The oracle observation model: sweeps of the real simulator, its likelihood, and a filter that uses it.

One module-scoped batch of uncluttered random walks (and the oracle built from their seeds) serves the
tests on recorded walks; the sweep of a scene is the expensive part (~2-3 s per scene on 2 cores).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import tactile_bayes as tb
from analysis.walks import generate_walks
from envs import Primitive, Scene
from envs.oracle import (
    DEFAULT_NOISE,
    NoiseModel,
    OracleEncoding,
    SimulatedObservationModel,
    filter_scores,
    sweep_paths,
)
from tactile_bayes.actions import EAST, NORTH, SOUTH, WEST

WALK_SEED = 700_000
N_WALKS = 6
BOX = Primitive("box", (0.04, 0.04, 0.03), (0.0, 0.0))  # spans pixels 28..35 of a 64 x 64 image


@pytest.fixture(scope="module")
def walks() -> dict:
    recs = list(generate_walks("uncluttered", N_WALKS, WALK_SEED, num_envs=N_WALKS))
    return {k: np.stack([r[k] for r in recs]) for k in recs[0]}


@pytest.fixture(scope="module")
def oracle(walks) -> SimulatedObservationModel:
    return SimulatedObservationModel.from_seeds("uncluttered", walks["seeds"].tolist())


@pytest.fixture(scope="module")
def box_oracle() -> SimulatedObservationModel:
    return SimulatedObservationModel.from_scenes([Scene([BOX])])


def _tiny(b=2, n=6, tau=3, seed=0, **kw) -> SimulatedObservationModel:
    """A model from synthetic expected readings (no simulator): for the likelihood's algebra and input checks."""
    g = torch.Generator().manual_seed(seed)
    e = torch.randn(b, 4, n, n, tau, 2, generator=g) * 2.0
    e[:, :, : n // 2] = 0.0  # free-space pixels take the sparse path
    e[0, 1, -1, -1] = 1e-7  # below NULL_READING: treated as free space too
    return SimulatedObservationModel(e, torch.rand(b, n, n, generator=g), **kw)


def _dense_reference(model: SimulatedObservationModel, o: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """The module docstring's equation, evaluated densely at every pixel and direction."""
    nz = model.noise
    var = model.observation_noise**2
    e = model.expected_readings().flatten(-2)  # (B, 4, H, W, 2 tau)
    e = torch.where(e.abs().amax(-1, keepdim=True) > 1e-5, e, torch.zeros_like(e))
    flat = o.flatten(1)[:, None, None, None, :]

    def log_p(x):
        out = []
        for w, s in ((1 - nz.outlier_weight, nz.sigma), (nz.outlier_weight, nz.outlier_sigma)):
            v = s * s + var
            out.append(math.log(w) - 0.5 * math.log(2 * math.pi * v) - 0.5 * x * x / v)
        return torch.logaddexp(out[0], out[1]).sum(-1)

    s_pix, s_free = log_p(flat - e), log_p(flat)  # (B, 4, H, W), (B, 1, 1, 1)
    per_dir = nz.evidence_weight * torch.logaddexp(
        s_pix + math.log1p(-nz.move_outlier), s_free + math.log(nz.move_outlier)
    )
    n = model.transition_noise
    w = torch.full((o.shape[0], 4), n / 3)
    w[torch.arange(o.shape[0]), a] = 1 - n
    return torch.logsumexp(per_dir + torch.log(w)[:, :, None, None], dim=1)


# -- the sweep --------------------------------------------------------------------------------------
def test_rebuilt_depth_equals_the_walks_recorded_depth(walks, oracle):
    assert oracle.batch_size == N_WALKS and oracle.seeds == walks["seeds"].tolist()
    np.testing.assert_array_equal(oracle.depth.numpy(), walks["depth"])
    assert isinstance(oracle.encode_image(torch.from_numpy(walks["depth"])), OracleEncoding)
    with pytest.raises(ValueError, match=r"episode\(s\) \[0, 1"):
        oracle.encode_image(torch.from_numpy(walks["depth"][::-1].copy()))  # right scenes, wrong order
    assert oracle.sweep_seconds is not None and oracle.sweep_seconds > 0


def test_sweep_paths_enter_the_image_after_the_lead_in():
    paths = sweep_paths(8, lead_in=2)  # (4 directions, 8 lines, 8 + 3 points, 2)
    assert paths.shape == (4, 8, 11, 2)
    np.testing.assert_array_equal(paths[EAST, 5, :, 0], 5)
    np.testing.assert_array_equal(paths[EAST, 5, :, 1], np.arange(-3, 8))
    np.testing.assert_array_equal(paths[NORTH, 2, :, 0], np.arange(10, -1, -1))
    np.testing.assert_array_equal(paths[WEST, 0, 3:, 1], np.arange(7, -1, -1))
    np.testing.assert_array_equal(paths[SOUTH, 7, 3:, 0], np.arange(8))
    assert ((paths[:, :, :3] < 0) | (paths[:, :, :3] > 7)).any(axis=-1).all()  # the lead-in is off the image


def test_readings_are_zero_in_free_space_and_large_where_a_finger_meets_an_edge(box_oracle):
    e = box_oracle.expected_readings()[0].abs().amax(dim=(-1, -2))  # (4, H, W) peak |reading| per move
    # free space: far from the box in every direction (the fingertips reach ~2 px from the hand, and a
    # finger dragged over the top trails behind the hand, so stay 12 px clear) reads ~0
    far = torch.ones(64, 64, dtype=torch.bool)
    far[28 - 12 : 36 + 12, 28 - 12 : 36 + 12] = False
    assert float(e[:, far].max()) < 1e-3
    row = e[EAST, 31]  # sweeping EAST along the box's middle row
    assert float(row.max()) > 2.0
    first = int((row > 0.5).nonzero()[0])
    assert 22 <= first <= 28, row  # the leading fingertip (+1.5 px east of the hand) meets the west face at 27.5
    col = e[SOUTH, :, 31]  # and SOUTH down its middle column: the box's north face is at row 27.5
    assert float(col.max()) > 2.0 and 22 <= int((col > 0.5).nonzero()[0]) <= 28


def test_preset_scenes_read_zero_far_from_every_object_and_large_somewhere(oracle, walks):
    e = oracle.expected_readings().abs().amax(dim=(-1, -2))  # (B, 4, H, W)
    for b in range(oracle.batch_size):
        occupied = torch.from_numpy(walks["depth"][b] > 0)
        near = torch.nn.functional.max_pool2d(occupied[None, None].float(), 25, stride=1, padding=12)[0, 0] > 0
        assert float(e[b][:, ~near].max()) < 1e-3  # 12+ px from any object
        assert float(e[b].max()) > 2.0


def test_sweep_is_deterministic_across_thread_counts():
    scene = [Scene([Primitive("cylinder", (0.1, 0.03), (0.02, -0.01))])]
    one = SimulatedObservationModel.from_scenes(scene, image_size=16, tau=8, nthread=0)
    two = SimulatedObservationModel.from_scenes(scene, image_size=16, tau=8, nthread=2)
    assert torch.equal(one.expected, two.expected)
    assert float(one.expected.abs().max()) > 0.5  # the 10 cm cylinder is touched at this resolution too


# -- the likelihood -----------------------------------------------------------------------------------
@pytest.mark.parametrize("kw", [{}, {"observation_noise": 0.3}, {"transition_noise": 0.2}])
def test_likelihood_is_the_documented_equation(kw):
    model = _tiny(**kw)
    g = torch.Generator().manual_seed(1)
    o = torch.randn(2, 3, 2, generator=g)
    o[1] = model.expected_readings()[1, WEST, 4, 5]  # a reading that matches one pixel exactly
    a = torch.tensor([NORTH, WEST])
    got = model(o, a, model.encode_image(model.depth))
    torch.testing.assert_close(got, _dense_reference(model, o, a), rtol=1e-5, atol=1e-4)
    if not kw:  # the exact match is the most likely cell
        assert divmod(int(got[1].argmax()), 6) == (4, 5)


def test_likelihood_is_finite_for_extreme_readings_and_bounded_below_by_free_space():
    model = _tiny()
    for value in (0.0, 50.0, -50.0):
        o = torch.full((2, 3, 2), value)
        ll = model(o, torch.tensor([EAST, SOUTH]), model.depth)
        assert torch.isfinite(ll).all()
        # the move-level outlier: no pixel is more than beta * log(1 / rho) below the free-space value
        free = ll[:, 0, 0]  # row 0 is free space in _tiny
        gap = free[:, None, None] - ll
        assert float(gap.max()) <= DEFAULT_NOISE.evidence_weight * -math.log(DEFAULT_NOISE.move_outlier) + 1e-4


def test_true_pixel_ranks_high_on_contact_moves(walks, oracle):
    enc = oracle.encode_image(torch.from_numpy(walks["depth"]))
    pix = walks["pixels"][:, 1:]
    tact = torch.from_numpy(walks["tactile"])
    act = torch.from_numpy(walks["actions"].astype(np.int64))
    ranks = []
    for t in range(act.shape[1]):
        contact = tact[:, t].abs().amax(dim=(-1, -2)) > 0.5
        if not contact.any():
            continue
        ll = oracle(tact[:, t], act[:, t], enc)
        true = ll[torch.arange(N_WALKS), pix[:, t, 0], pix[:, t, 1]]
        frac = (ll > true[:, None, None]).flatten(1).float().mean(dim=1)  # share of cells scored above the truth
        ranks.append(frac[contact])
    ranks = torch.cat(ranks)
    assert len(ranks) >= 30
    assert float(ranks.median()) < 0.03, float(ranks.median())


def test_histogram_filter_with_the_oracle_localises_walks_that_touch(walks, oracle):
    scores = filter_scores(oracle, walks)
    touched = np.abs(walks["tactile"]).max(axis=(1, 2, 3)) > 0.5
    ok = scores["final_l1"] <= 1
    # measured on 200 uncluttered walks: see the module docstring of envs.oracle; here a conservative bound
    assert ok[touched].mean() >= 0.5, (scores["final_l1"], touched)
    assert scores["mean_nll"] < math.log(64 * 64)  # better than the uniform prior on average over all moves
    again = filter_scores(oracle, walks)  # same inputs, same result, bit for bit
    np.testing.assert_array_equal(again["final_nll_per_episode"], scores["final_nll_per_episode"])


# -- bad input ------------------------------------------------------------------------------------------
def test_bad_observations_and_actions_raise_clear_errors():
    model = _tiny()
    img, o, a = model.depth, torch.zeros(2, 3, 2), torch.tensor([0, 1])
    with pytest.raises(ValueError, match=r"observation: expected shape \(B, tau, 2\) = \(2, 3, 2\)"):
        model(torch.zeros(2, 4, 2), a, img)
    with pytest.raises(ValueError, match="observation: expected shape"):
        model(torch.zeros(3, 3, 2), torch.tensor([0, 1, 2]), img)
    with pytest.raises(TypeError, match="observation: expected a floating-point"):
        model(torch.zeros(2, 3, 2, dtype=torch.long), a, img)
    bad = o.clone()
    bad[1, 2, 0] = float("nan")
    with pytest.raises(ValueError, match="observation: expected finite"):
        model(bad, a, img)
    with pytest.raises(ValueError, match=r"action: expected values in 0..3"):
        model(o, torch.tensor([0, 4]), img)
    with pytest.raises(TypeError, match="action: expected an integer"):
        model(o, torch.tensor([0.0, 1.0]), img)
    with pytest.raises(ValueError, match=r"action: expected shape \(2,\)"):
        model(o, torch.tensor([0, 1, 2]), img)


def test_images_of_other_episodes_raise_clear_errors():
    model = _tiny()
    with pytest.raises(ValueError, match=r"holds the expected readings of 2 episode\(s\).*got B = 3"):
        model.encode_image(torch.zeros(3, 6, 6))
    with pytest.raises(ValueError, match=r"expected shape \(B, H, W\) = \(2, 6, 6\)"):
        model.encode_image(torch.zeros(2, 7, 6))
    with pytest.raises(ValueError, match=r"episode\(s\) \[1\] do not show the scene"):
        model.encode_image(torch.stack([model.depth[0], model.depth[1] + 0.1]))
    relaxed = _tiny(check_images=False)
    assert isinstance(relaxed.encode_image(relaxed.depth + 0.1), OracleEncoding)
    filt = tb.HistogramFilter(tb.ShiftTransition(), model)
    with pytest.raises(ValueError, match="got B = 1"):
        filt.reset(model.depth[:1])


def test_bad_construction_raises_clear_errors():
    with pytest.raises(ValueError, match=r"expected shape \(B, 4, H, W, tau, 2\)"):
        SimulatedObservationModel(torch.zeros(1, 3, 4, 4, 2, 2), torch.zeros(1, 4, 4))
    with pytest.raises(ValueError, match="depth: expected shape"):
        SimulatedObservationModel(torch.zeros(1, 4, 4, 4, 2, 2), torch.zeros(2, 4, 4))
    with pytest.raises(ValueError, match="transition_noise"):
        _tiny(transition_noise=1.5)
    with pytest.raises(ValueError, match="observation_noise"):
        _tiny(observation_noise=-0.1)
    with pytest.raises(ValueError, match=r"NoiseModel.move_outlier: expected a probability in \(0, 1\)"):
        NoiseModel(0.05, 0.05, 4.0, 0.0, 0.2)
    with pytest.raises(ValueError, match="outlier_sigma: expected a standard deviation > sigma"):
        NoiseModel(0.05, 0.05, 0.01, 0.1, 0.2)
    with pytest.raises(ValueError, match=r"seeds\[1\]: expected a non-negative integer"):
        SimulatedObservationModel.from_seeds("uncluttered", [3, -1])
    with pytest.raises(TypeError, match="seeds: expected a non-empty sequence"):
        SimulatedObservationModel.from_seeds("uncluttered", [])
    with pytest.raises(ValueError, match="unknown|expected one of|scene"):
        SimulatedObservationModel.from_seeds("tidy", [3])
    with pytest.raises(TypeError, match=r"models\[0\]: expected a mujoco.MjModel"):
        SimulatedObservationModel.from_models(["not a model"], torch.zeros(1, 8, 8))
