"""tactile_bayes.replay_walks: exact against a dense-matrix Bayes filter, and bit for bit against the
replay loops it replaced, run here, and to 1e-6 against those loops' metrics as the tree before the
change gave them (``tests/data/replay_reference.json``, written by ``tests/data/record_replay_reference.py``
on another machine, where torch's float32 kernels may round differently)."""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import tactile_bayes as tb
from tactile_bayes.actions import MOVE_DELTAS
from tactile_bayes.replay import METRICS

DATA = Path(__file__).parent / "data"
sys.path.insert(0, str(DATA))
import record_replay_reference as recorded  # noqa: E402

H, W, B, T = 5, 6, 3, 7
SIGMA, NOISE, BETA = 0.3, 0.3, 0.6


# -- the exact reference ------------------------------------------------------------------------------
def dense_transition(action: int, noise: float) -> np.ndarray:
    """``M[s, s']`` = p(s' | s, a) of ShiftTransition, written out cell by cell: the commanded move with
    1 - noise, each other move with noise / 3, and a move off the grid stays."""
    m = np.zeros((H * W, H * W))
    for r, c in itertools.product(range(H), range(W)):
        for b, (dr, dc) in enumerate(MOVE_DELTAS):
            p = 1.0 - noise if b == action else noise / 3.0
            r2, c2 = r + dr, c + dc
            if not (0 <= r2 < H and 0 <= c2 < W):
                r2, c2 = r, c
            m[r * W + c, r2 * W + c2] += p
    return m


def brute_force(image, prior, obs, acts, beta) -> np.ndarray:
    """``(B, T + 1, H, W)`` beliefs of the Bayes filter bel_t ∝ N(o_t; I(s), sigma)^beta (M_a^T bel_{t-1})."""
    out = np.zeros((B, T + 1, H * W))
    for i in range(B):
        bel = prior[i].reshape(-1) / prior[i].sum()
        out[i, 0] = bel
        for t in range(T):
            pred = dense_transition(int(acts[i, t]), NOISE).T @ bel
            lik = np.exp(-((obs[i, t] - image[i].reshape(-1)) ** 2) / (2 * SIGMA**2)) ** beta
            bel = lik * pred / (lik * pred).sum()
            out[i, t + 1] = bel
    return out.reshape(B, T + 1, H, W)


@pytest.fixture
def walk():
    g = np.random.default_rng(4)
    image = g.uniform(0, 1, (B, H, W))
    prior = g.uniform(0.1, 1, (B, H, W))
    prior[0, :2] = 0.0  # cells ruled out by the prior stay at -inf until the motion reaches them
    acts = g.integers(0, 4, (B, T))
    obs = g.uniform(0, 1, (B, T))
    states = np.stack([g.integers(0, H, (B, T + 1)), g.integers(0, W, (B, T + 1))], axis=-1)
    return image, prior, obs, acts, states


def filt(beta=BETA) -> tb.HistogramFilter:
    return tb.HistogramFilter(
        tb.ShiftTransition(NOISE), tb.GaussianHeightObservation(SIGMA), likelihood_scale=beta
    )


@pytest.mark.parametrize("k", [1, 3])
@pytest.mark.parametrize("beta", [1.0, BETA])
def test_beliefs_equal_the_dense_matrix_bayes_filter(walk, k, beta):
    image, prior, obs, acts, _ = walk
    t = torch.as_tensor
    out = tb.replay_walks(filt(beta), t(image), t(obs), t(acts), prior=t(prior), moves_per_step=k)
    exact = brute_force(image, prior, obs, acts, beta)
    assert out.moves.tolist() == sorted({*range(0, T, k), T})
    assert out.log_beliefs.shape == (B, len(out.moves), H, W) and out.log_beliefs.dtype == torch.float64
    assert not torch.isnan(out.log_beliefs).any()
    got = out.log_beliefs.exp().numpy()
    # ShiftTransition keeps its kernel in float32: the log-probabilities agree to float32 rounding
    np.testing.assert_allclose(got, exact[:, out.moves.numpy()], rtol=1e-6, atol=1e-12)
    assert np.isneginf(out.log_beliefs[0, 0, :2].numpy()).all()  # zero prior mass stays exactly 0
    assert out.seconds.shape == (len(out.moves) - 1,) and (out.seconds >= 0).all()


def test_metrics_are_those_of_the_recorded_beliefs(walk):
    image, prior, obs, acts, states = walk
    t = torch.as_tensor
    args = (t(image), t(obs), t(acts))
    beliefs = tb.replay_walks(filt(), *args, prior=t(prior)).log_beliefs
    own = {"peak": lambda lb, s: lb.flatten(1).amax(dim=1)}
    out = tb.replay_walks(filt(), *args, prior=t(prior), states=t(states), metrics=[*METRICS])
    mine = tb.replay_walks(filt(), *args, prior=t(prior), metrics=own)
    assert out.log_beliefs is None and set(out.metrics) == set(METRICS)
    for j in range(T + 1):
        lb, s = beliefs[:, j], t(states[:, j])
        exact = torch.as_tensor(brute_force(image, prior, obs, acts, BETA)[:, j])
        assert torch.equal(out.metrics["map"][:, j], tb.metrics.map_estimate(lb))
        assert torch.equal(out.metrics["nll"][:, j], tb.metrics.nll(lb, s))
        assert torch.equal(out.metrics["log_belief_of_truth"][:, j], lb[torch.arange(B), s[:, 0], s[:, 1]])
        np.testing.assert_allclose(out.metrics["entropy"][:, j], tb.metrics.entropy(exact), rtol=1e-6)
        assert torch.equal(mine.metrics["peak"][:, j], lb.flatten(1).amax(dim=1))
    assert out.metrics["map"].shape == (B, T + 1, 2) and out.metrics["success"].dtype == torch.bool


# -- the old loops, bit for bit -----------------------------------------------------------------------
@pytest.fixture(scope="module")
def reference():
    return json.loads((DATA / "replay_reference.json").read_text())


def digest(t: torch.Tensor) -> str:
    a = np.ascontiguousarray(t.numpy())
    return hashlib.sha256(str(a.dtype).encode() + str(a.shape).encode() + a.tobytes()).hexdigest()


def close_to_reference(got: dict, ref: dict) -> bool:
    """``got == ref`` with floats equal to 1e-6 relative: the reference was written on another machine,
    where torch's float32 kernels (picked by the CPU's instruction set) round differently."""
    return got.keys() == ref.keys() and all(
        v == pytest.approx(ref[k], rel=1e-6, abs=1e-9) if isinstance(v, float) else v == ref[k]
        for k, v in got.items()
    )


@pytest.mark.parametrize("k", [1, 5])
@pytest.mark.parametrize("name", ["tabletop", "tabletop-unet"])
def test_recorded_walk_log_beliefs_equal_the_old_loops(reference, name, k):
    """Bit for bit against the loop the old scripts ran (``record_replay_reference.loop_digests``: one
    ``step`` per move, or ``step_moves`` per action), both run here on this machine. The digests in the
    JSON were recorded on another machine; after the first (the uniform prior) they are comparable only on
    a CPU whose instruction set gives torch's float32 kernels the same rounding, so only their number and
    the first are checked. Closeness to the old code across machines: ``test_fast_filter.py`` (1e-5)."""
    w = recorded.load_walk()
    with torch.inference_mode():
        out = tb.replay_walks(
            tb.load_pretrained(name),
            torch.from_numpy(w["depth"]),
            torch.from_numpy(w["tactile"]),
            torch.from_numpy(w["actions"].astype(np.int64)),
            moves_per_step=k,
        )
    per_action = out.log_beliefs[:, out.moves % 5 == 0]
    got = [digest(per_action[:, j].contiguous()) for j in range(per_action.shape[1])]
    assert got == recorded.loop_digests(tb.load_pretrained(name), w, per_move=k == 1)
    old = reference["digests"][f"{name}/{'step' if k == 1 else 'step_moves'}"]
    assert len(got) == len(old) and got[0] == old[0]  # the uniform prior: no kernel rounding in it


@pytest.mark.parametrize("batch", [1, 2])
@pytest.mark.parametrize("name", [n for n in recorded.FILTERS if n != "particle"] + ["particle"])
def test_filter_eval_metrics_equal_the_old_loop(reference, name, batch):
    from analysis import filter_eval

    w = recorded.load_walk()
    args = recorded.eval_args(batch)
    res = filter_eval.run_filter(name, filter_eval.build_filter(name, args, w), w, args)
    got = {k: v for k, v in res.items() if k not in recorded.TIMINGS}
    assert close_to_reference(got, reference["filter_eval"][f"{name}/batch{batch}"]), got
    assert (res["update_ms"] == 0.0) == (name == "uniform")


@pytest.mark.parametrize("window", recorded.PRIOR_WINDOWS)
def test_calibration_table_equals_the_old_loop(reference, window):
    from analysis import calibrate_filter

    w = recorded.load_walk()
    filt_ = tb.load_pretrained("tabletop")
    with torch.inference_mode():
        for beta in recorded.SCALES:
            filt_.likelihood_scale = beta
            got = calibrate_filter.evaluate_likelihood_scale(
                filt_, recorded.walks_view(w), np.arange(w["depth"].shape[0]), 1, window
            )
            assert close_to_reference(got, reference["calibrate"][f"{beta:g}/window{window}"]), got


# -- bad input, named at the boundary -------------------------------------------------------------------
@pytest.mark.parametrize(
    "change, error, match",
    [
        ({"filt": object()}, TypeError, "filt: expected a tactile_bayes Filter"),
        ({"actions": torch.zeros(B, T)}, TypeError, "actions: expected integer moves"),
        (
            {"actions": torch.zeros(B + 1, T, dtype=torch.long)},
            ValueError,
            r"actions: expected shape \(B, T\)",
        ),
        (
            {"observations": torch.zeros(B, T + 1)},
            ValueError,
            r"observations: expected shape \(B, T, \.\.\.\)",
        ),
        (
            {"states": torch.zeros(B, T, 2, dtype=torch.long)},
            ValueError,
            r"states: expected .*\(B, T \+ 1, 2\)",
        ),
        ({"states": torch.zeros(B, T + 1, 2)}, TypeError, "states: expected integer"),
        ({"states": torch.full((B, T + 1, 2), H, dtype=torch.long)}, ValueError, "inside the 5x6 grid"),
        ({"metrics": ["nll", "bogus"]}, ValueError, "unknown metric name.*bogus"),
        ({"metrics": []}, ValueError, "at least one metric"),
        ({"metrics": {"x": 3}}, TypeError, "callables"),
        ({"metrics": 3}, TypeError, "metrics: expected None"),
        ({"moves_per_step": 0}, ValueError, "moves_per_step: expected an integer >= 1"),
        ({"image": torch.zeros(B, H)}, ValueError, r"image: expected shape \(B, H, W\)"),
    ],
)
def test_bad_input_is_named(walk, change, error, match):
    image, _, obs, acts, _ = walk
    kwargs = {"filt": filt(), "image": torch.as_tensor(image), "observations": torch.as_tensor(obs)}
    kwargs |= {"actions": torch.as_tensor(acts)} | change
    with pytest.raises(error, match=match):
        tb.replay_walks(**kwargs)


def test_a_metric_of_the_truth_without_states_says_so(walk):
    image, _, obs, acts, _ = walk
    t = torch.as_tensor
    with pytest.raises(ValueError, match="pass states"):
        tb.replay_walks(filt(), t(image), t(obs), t(acts), metrics=["nll"])


def test_a_walk_of_no_moves_is_its_prior(walk):
    image, prior, obs, acts, _ = walk
    t = torch.as_tensor
    out = tb.replay_walks(filt(), t(image), t(obs)[:, :0], t(acts)[:, :0], prior=t(prior))
    assert out.moves.tolist() == [0] and out.seconds.numel() == 0
    np.testing.assert_allclose(out.log_beliefs[:, 0].exp(), prior / prior.sum(axis=(1, 2), keepdims=True))
    assert math.isclose(float(out.log_beliefs[1, 0].exp().sum()), 1.0, rel_tol=1e-12)
