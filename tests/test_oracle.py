"""The oracle observation model (envs.oracle): sweeps of the real simulator, its likelihood; and its
analysis (analysis.oracle): a filter that uses it, the noise-model fit, the command line.

One module-scoped batch of uncluttered random walks (and the oracle built from their seeds) serves the
tests on recorded walks; the sweep of a scene is the expensive part (seconds per scene).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import tactile_bayes as tb
from analysis import oracle as oracle_analysis
from analysis.oracle import filter_scores, fit_noise_model
from analysis.walks import generate_walks
from envs import Primitive, Scene
from envs.oracle import (
    DEFAULT_NOISE,
    NULL_READING,
    NoiseModel,
    OracleEncoding,
    SimulatedObservationModel,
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
    e = torch.where(e.abs().amax(-1, keepdim=True) > NULL_READING, e, torch.zeros_like(e))
    flat = o.flatten(1)[:, None, None, None, :]

    def log_p(x):
        out = []
        for w, s in ((1 - nz.outlier_weight, nz.sigma), (nz.outlier_weight, nz.outlier_sigma)):
            v = s * s + var
            out.append(math.log(w) - 0.5 * math.log(2 * math.pi * v) - 0.5 * x * x / v)
        return torch.logaddexp(out[0], out[1]).sum(-1)

    s_pix, s_free = log_p(flat - e), log_p(flat)  # (B, 4, H, W), (B, 1, 1, 1)
    per_dir = nz.likelihood_scale * torch.logaddexp(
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


def _reachable(occupied: np.ndarray, direction: int, band: int = 4) -> np.ndarray:
    """``(H, W)`` bool: whether a sweep in ``direction`` arriving at each pixel can have met an object.

    A finger reaches ``band`` px either side of the hand's line and ahead of it; behind the hand it can
    still be dragging over (or ringing after) anything the line has passed, however far back.
    """
    # rotate so the sweep runs EAST (col + 1), then look at rows r +- band and cols <= c + band
    turns = {EAST: 0, SOUTH: 1, WEST: 2, NORTH: 3}[direction]  # np.rot90 turns counter-clockwise
    occ = np.rot90(occupied, turns)
    h, w = occ.shape
    rows = np.stack([occ[max(0, r - band) : r + band + 1].any(axis=0) for r in range(h)])
    reach = np.stack([rows[:, : min(w, c + band + 1)].any(axis=1) for c in range(w)], axis=1)
    return np.rot90(reach, -turns)


def test_readings_are_zero_in_free_space_and_large_where_a_finger_meets_an_edge(box_oracle):
    # (4, H, W) peak |reading| of each move
    e = box_oracle.expected_readings()[0].abs().amax(dim=(-1, -2)).numpy()
    occupied = box_oracle.depth[0].numpy() > 0.01
    rows, cols = np.flatnonzero(occupied.any(axis=1)), np.flatnonzero(occupied.any(axis=0))
    assert (rows.min(), rows.max(), cols.min(), cols.max()) == (28, 35, 28, 35)
    for a in range(4):
        reach = _reachable(occupied, a)
        assert e[a][~reach].max() < 1e-3, a  # where no finger can have met the box: free space reads ~0
        assert e[a][reach].max() > 2.0, a
    row = e[EAST, 31]  # sweeping EAST along the box's middle row
    first = int(np.flatnonzero(row > 0.2)[0])
    # the leading fingertip (1.5 px east of the hand, 0.65 px radius) meets the west face (col 27.5) at ~25
    assert 24 <= first <= 26, row
    # it rides over the top and snaps off behind the east face (col 35.5), trailing the hand by several px
    assert row[36:50].max() > 5.0 and 38 <= int(row[36:50].argmax()) + 36 <= 48, row
    col = e[SOUTH, :, 31]  # and SOUTH down its middle column: the north face is at row 27.5
    assert 24 <= int(np.flatnonzero(col > 0.2)[0]) <= 26, col


def test_preset_scenes_read_zero_where_no_finger_can_touch_and_large_somewhere(oracle, walks):
    e = oracle.expected_readings().abs().amax(dim=(-1, -2)).numpy()  # (B, 4, H, W)
    for b in range(oracle.batch_size):
        occupied = walks["depth"][b] > 0.01
        for a in range(4):
            reach = _reachable(occupied, a)
            assert e[b, a][~reach].max() < 1e-3, (b, a)
        assert e[b].max() > 2.0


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
        bound = DEFAULT_NOISE.likelihood_scale * -math.log(DEFAULT_NOISE.move_outlier)
        assert float(gap.max()) <= bound + 1e-4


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
        # the share of cells scored above the truth
        frac = (ll > true[:, None, None]).flatten(1).float().mean(dim=1)
        ranks.append(frac[contact])
    ranks = torch.cat(ranks)
    # most contact moves rank the truth in the top 3 %; the rest are path-dependent mismatches, which the
    # move outlier ranks just below the free-space cells (never far below: see the bound test above)
    assert len(ranks) >= 100
    top = float((ranks < 0.03).float().mean())
    assert float(ranks.median()) < 0.03 and top >= 0.5, (float(ranks.median()), top)


def test_histogram_filter_with_the_oracle_localises_walks_that_touch(walks, oracle):
    scores = filter_scores(oracle, walks)
    touched = np.abs(walks["tactile"]).max(axis=(1, 2, 3)) > 0.5
    ok = scores["final_l1"] <= 1
    # Conservative bounds: a walk that never touches an object cannot be placed by any tactile model, and
    # most that touch one are (REPRODUCTION.md, "The simulator oracle", has the scores on held-out walks).
    assert ok.mean() >= 0.5 and ok[touched].mean() >= 0.6, (scores["final_l1"], touched)
    assert scores["mean_nll"] < math.log(64 * 64)  # better than the uniform prior on average over all moves
    # not overconfident: the 90 % credible regions hold the truth in most moves
    assert scores["coverage"][0.9] >= 0.75, scores["coverage"]
    again = filter_scores(oracle, walks)  # same inputs, same result, bit for bit
    np.testing.assert_array_equal(again["final_nll_per_episode"], scores["final_nll_per_episode"])


def test_fitting_improves_a_badly_calibrated_noise_model(walks, oracle):
    # beta = 1 treats the 32 samples of a move as independent evidence: wildly overconfident
    start = NoiseModel(0.05, 0.05, 4.0, 0.05, 1.0)
    part = {k: v[:3] for k, v in walks.items()}
    model = SimulatedObservationModel(oracle.expected_readings()[:3], oracle.depth[:3], noise=start)
    before = filter_scores(model, part)["mean_nll"]
    fitted, info = fit_noise_model(model, part, start=start, max_evaluations=7)
    assert model.noise is start  # the model is left as it was
    assert info["evaluations"] == 7 and info["mean_nll"] < before - 0.5, (before, info)
    assert fitted != start


def test_the_evaluate_command_scores_the_walks_it_records_batch_by_batch(walks, oracle, capsys):
    # two walks, one oracle each: the same per-episode scores as one filter over both (the fixture's)
    out = oracle_analysis.main(["evaluate", "--episodes", "2", "--seed", str(WALK_SEED), "--batch", "1"])
    part = {k: v[:2] for k, v in walks.items()}
    both = SimulatedObservationModel(oracle.expected_readings()[:2], oracle.depth[:2])
    ref = filter_scores(both, part)
    assert out["episodes"] == 2 and out["noise"] == DEFAULT_NOISE.as_dict()
    assert out["final_l1"] == pytest.approx(float(ref["final_l1"].mean()))
    assert out["success"] == pytest.approx(ref["success"])
    assert out["mean_nll"] == pytest.approx(ref["mean_nll"], rel=1e-5)
    assert out["final_nll"] == pytest.approx(ref["final_nll"], rel=1e-5)
    assert '"mean_nll"' in capsys.readouterr().out  # and printed as JSON


def test_the_fit_command_reports_the_fit_it_made(capsys):
    out = oracle_analysis.main(["fit", "--episodes", "1", "--seed", str(WALK_SEED), "--max-evaluations", "7"])
    assert out["evaluations"] == 7 and out["mean_nll"] <= out["start"]["mean_nll"]
    fitted = NoiseModel(**out["fitted"])  # a valid noise model, in the dataclass's own field names
    assert set(out["fitted"]) == set(DEFAULT_NOISE.as_dict())
    assert fitted != NoiseModel(**oracle_analysis.FIT_START)
    assert '"fitted"' in capsys.readouterr().out


def test_the_command_line_refuses_bad_values_in_one_line(capsys):
    for argv, flag in ((["evaluate", "--episodes", "0"], "--episodes"), (["fit", "--max-evaluations", "0"], "--max"),
                       (["evaluate", "--batch", "0"], "--batch")):  # fmt: skip
        with pytest.raises(SystemExit) as exit_:
            oracle_analysis.main(argv)
        assert exit_.value.code == 2
        err = capsys.readouterr().err
        assert err.startswith("python -m analysis.oracle: error: " + flag) and err.count("\n") == 1, err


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
