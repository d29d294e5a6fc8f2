"""The fast filter path gives the beliefs the original implementation gave, on recorded episodes.

``tests/data/fast_filter_reference.npz`` was written by the filter code as it was before the speed work
(``python tests/test_fast_filter.py --record``): short vector-env episodes of all three tasks with their
default (shipped, learned) filters, autoreset included, and one recorded walk replayed through the
learned filter and the comparators (particle, Kalman, UKF). Every belief must match it to 1e-5.
"""

from __future__ import annotations

import copy
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

FIXTURE = Path(__file__).parent / "data" / "fast_filter_reference.npz"
ENV_IDS = ("TactileLocalization-v0", "TactileNavigation-v0", "DrawerOpening-v0")
NUM_ENVS = 2
STEPS = 6
MAX_STEPS = 4  # short episodes, so the recording crosses an autoreset (reset_rows)
SEED = 7
WALK_ACTIONS = 4
ATOL = 1e-5  # the bar, on probabilities
# Beliefs here are diffuse (cells of ~2e-4), so 1e-5 alone would be loose: each cell must also agree to
# 1e-4 of its own value (float32 rounding of reordered but equal maths stays far below that).
RTOL = 1e-4


def env_actions(env_id: str) -> np.ndarray:
    rng = np.random.default_rng(123)
    hi = 5 if env_id == "DrawerOpening-v0" else 4
    acts = rng.integers(0, 4, size=(STEPS, NUM_ENVS))
    if hi == 5:
        acts[3, 1] = 4  # one GRASP: a row whose belief is frozen for a step
    return acts


def run_env(env_id: str) -> dict[str, np.ndarray]:
    import envs

    vec = envs.make_vec(env_id, NUM_ENVS, max_steps=MAX_STEPS, nthread=0)
    obs, info = vec.reset(seed=SEED)
    beliefs, tactile, rewards, term, trunc, est = (
        [obs["belief"]],
        [obs["tactile"]],
        [],
        [],
        [],
        [info["estimate"]],
    )
    for a in env_actions(env_id):
        obs, r, te, tr, info = vec.step(a)
        beliefs.append(obs["belief"])
        tactile.append(obs["tactile"])
        rewards.append(r)
        term.append(te)
        trunc.append(tr)
        est.append(info["estimate"])
    vec.close()
    return {
        "belief": np.stack(beliefs),
        "tactile": np.stack(tactile),
        "reward": np.stack(rewards),
        "terminated": np.stack(term),
        "truncated": np.stack(trunc),
        "estimate": np.stack(est),
    }


def walk_inputs() -> dict[str, np.ndarray]:
    from analysis.walks import generate_walks

    recs = list(generate_walks("uncluttered", 2, 900, actions=WALK_ACTIONS, num_envs=2))
    return {k: np.stack([r[k] for r in recs]) for k in ("depth", "actions", "tactile", "pixels")}


def walk_filters() -> dict:
    import tactile_bayes as tb

    learned = tb.load_pretrained("tabletop")
    obs = learned.observation_model
    filters = {
        "learned": learned,
        "particle": tb.ParticleFilter(
            obs, num_particles=200, generator=torch.Generator().manual_seed(3), on_degenerate="reset"
        ),
        "kalman": tb.KalmanFilter(obs, on_degenerate="reset"),
        "ukf": tb.UnscentedKalmanFilter(obs, on_degenerate="reset"),
    }
    for f in filters.values():  # the comparators get the learned filter's tempered likelihood
        f.likelihood_scale = learned.likelihood_scale
    return filters


def run_walk(name: str, filt, walk: dict[str, np.ndarray], moves: bool = False) -> np.ndarray:
    """Beliefs after every action of the replayed walk, stepped move by move or (``moves``) five moves
    per ``step_moves`` call, as ``analysis.filter_eval`` replays them."""
    depth = torch.from_numpy(walk["depth"])
    acts = torch.from_numpy(walk["actions"].astype(np.int64))
    tact = torch.from_numpy(walk["tactile"])
    out = []
    with torch.inference_mode():
        filt.reset(depth)
        for k in range(0, acts.shape[1], 5):
            if moves:
                filt.step_moves(tact[:, k : k + 5], acts[:, k : k + 5])
            else:
                for j in range(k, k + 5):
                    filt.step(tact[:, j], acts[:, j])
            out.append(filt.belief.numpy().copy())
    return np.stack(out)


def record() -> None:
    torch.manual_seed(0)
    data = {}
    for env_id in ENV_IDS:
        for k, v in run_env(env_id).items():
            data[f"{env_id}/{k}"] = v
    walk = walk_inputs()
    for k, v in walk.items():
        data[f"walk/{k}"] = v
    for name, filt in walk_filters().items():
        data[f"walk/belief/{name}"] = run_walk(name, filt, walk)
    FIXTURE.parent.mkdir(exist_ok=True)
    tmp = FIXTURE.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, **data)
    tmp.replace(FIXTURE)
    print(f"wrote {FIXTURE} ({FIXTURE.stat().st_size / 1e6:.2f} MB)")


def assert_beliefs_close(got: np.ndarray, ref: np.ndarray, what: str) -> None:
    assert got.shape == ref.shape, what
    err = np.abs(got.astype(np.float64) - ref)
    assert err.max() <= ATOL, f"{what}: beliefs differ by {err.max():.3g} > {ATOL}"
    np.testing.assert_allclose(got, ref, rtol=RTOL, atol=1e-9, err_msg=what)


@pytest.fixture(scope="module")
def reference():
    if not FIXTURE.exists():
        pytest.fail(f"{FIXTURE} is missing; it is committed with the tests")
    with np.load(FIXTURE) as z:
        return {k: z[k] for k in z.files}


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_env_beliefs_match_the_reference(reference, env_id):
    got = run_env(env_id)
    for key in ("tactile", "reward", "terminated", "truncated", "estimate"):
        np.testing.assert_array_equal(got[key], reference[f"{env_id}/{key}"], err_msg=f"{env_id} {key}")
    ref = reference[f"{env_id}/belief"]
    assert np.isfinite(got["belief"]).all()
    assert_beliefs_close(got["belief"], ref, env_id)
    # a comparison against a uniform belief would prove nothing: the recorded beliefs moved
    assert np.abs(ref[-1] - 1.0 / ref.shape[-1] ** 2).max() > 1e-4


@pytest.mark.parametrize("moves", [False, True], ids=["step", "step_moves"])
@pytest.mark.parametrize("name", ["learned", "particle", "kalman", "ukf"])
def test_replayed_walk_matches_the_reference(reference, name, moves):
    walk = {k: reference[f"walk/{k}"] for k in ("depth", "actions", "tactile", "pixels")}
    got = run_walk(name, walk_filters()[name], walk, moves=moves)
    assert_beliefs_close(got, reference[f"walk/belief/{name}"], name)


if __name__ == "__main__":
    if "--record" in sys.argv:
        record()


# -- the fast paths against the general ones ------------------------------------------------------------
def pruned_conv(num_actions: int = 4):
    import tactile_bayes as tb

    t = tb.ConvTransition(num_actions=num_actions, min_prob=1e-4)
    with torch.no_grad():
        t.logits.copy_(torch.log_softmax(t.logits.flatten(1) * 40, 1).reshape_as(t.logits))
    return t


@pytest.mark.parametrize("shape", [(5, 7), (1, 6), (6, 1), (8, 8)])
def test_single_tap_prediction_matches_the_general_log_sum_exp(shape):
    t = pruned_conv()
    h, w = shape
    assert t.single_tap_plan(h, w) is not None
    g = torch.Generator().manual_seed(0)
    lb = torch.log_softmax(torch.randn(6, h * w, generator=g) * 3, 1).reshape(6, h, w)
    lb[0, 0, :2] = -math.inf  # cells already at probability 0
    lb[1] = -math.inf
    lb[1, -1, -1] = 0.0  # all mass in a corner
    lb = torch.log_softmax(lb.flatten(1), 1).reshape(6, h, w)
    act = torch.tensor([0, 1, 2, 3, 1, 2])
    with torch.no_grad():
        fast = t.predict_log(lb, act)
    with torch.enable_grad():  # a kernel being trained takes the general, differentiable path
        slow = t(lb, act).detach()
    assert torch.equal(torch.isinf(fast), torch.isinf(slow))
    torch.testing.assert_close(fast, slow, rtol=0, atol=1e-6)
    # probability mass is conserved: a move off the grid stays
    torch.testing.assert_close(fast.exp().flatten(1).sum(1), torch.ones(6), rtol=0, atol=1e-5)


def test_single_tap_plan_follows_the_parameters():
    t = pruned_conv()
    assert t.single_tap_plan(4, 4) is not None
    with torch.no_grad():
        t.logits.zero_()  # every tap equally likely: no longer single-tap
    assert t.single_tap_plan(4, 4) is None
    t.min_prob = 0.5
    with torch.no_grad():
        t.logits.copy_(pruned_conv().logits)
    assert t.single_tap_plan(4, 4) is not None


def test_step_moves_equals_successive_steps():
    import tactile_bayes as tb

    f1, f2 = tb.load_pretrained("tabletop"), tb.load_pretrained("tabletop")
    g = torch.Generator().manual_seed(1)
    img = torch.rand(3, 64, 64, generator=g)
    obs = torch.randn(3, 5, 16, 2, generator=g) * 3
    act = torch.randint(0, 4, (3, 5), generator=g)
    with torch.inference_mode():
        f1.reset(img)
        f2.reset(img)
        for _ in range(3):
            f1.step_moves(obs, act)
            for m in range(5):
                f2.step(obs[:, m], act[:, m])
        torch.testing.assert_close(f1.belief, f2.belief, rtol=1e-4, atol=1e-9)
        # and the separate predict / update calls give the same belief as the fused step
        f2.reset(img)
        f1.reset(img)
        f1.step(obs[:, 0], act[:, 0])
        f2.predict(act[:, 0]).update(obs[:, 0], act[:, 0])
        torch.testing.assert_close(f1.log_belief, f2.log_belief, rtol=0, atol=1e-5)


class _BadTransition(torch.nn.Module):
    def __init__(self, mode):
        super().__init__()
        self.mode = mode

    def forward(self, log_belief, action):
        if self.mode == "shape":
            return log_belief[:, :-1]
        out = log_belief.clone()
        out[0, 0, 0] = math.nan
        return out


def test_a_transition_with_a_wrong_shape_gets_a_clear_error():
    import tactile_bayes as tb
    from tactile_bayes.observation import GivenLikelihood

    f = tb.HistogramFilter(_BadTransition("shape"), GivenLikelihood()).reset(torch.zeros(2, 4, 5))
    with pytest.raises(
        ValueError, match=r"transition _BadTransition: expected a predicted log-belief of shape"
    ):
        f.step(torch.zeros(2, 4, 5), torch.tensor([0, 1]))


def test_a_transition_returning_nan_is_blamed_not_the_observation_model():
    import tactile_bayes as tb
    from tactile_bayes.observation import GivenLikelihood

    f = tb.HistogramFilter(_BadTransition("nan"), GivenLikelihood(), on_degenerate="reset")
    f.reset(torch.zeros(2, 4, 5))
    with pytest.raises(ValueError, match=r"transition _BadTransition: returned NaN or \+inf"):
        f.step(torch.zeros(2, 4, 5), torch.tensor([0, 1]))
    with pytest.raises(ValueError, match=r"transition _BadTransition: returned NaN"):
        f.predict(torch.tensor([0, 1]))


def test_nan_likelihood_and_degenerate_update_are_still_caught_on_the_fast_path():
    import tactile_bayes as tb
    from tactile_bayes.observation import GivenLikelihood

    f = tb.HistogramFilter(pruned_conv(), GivenLikelihood()).reset(torch.zeros(2, 4, 5))
    ll = torch.zeros(2, 4, 5)
    ll[1, 2, 3] = math.nan
    with pytest.raises(ValueError, match="log-likelihood: NaN at"):
        f.step(ll, torch.tensor([0, 1]))
    ll = torch.zeros(2, 4, 5)
    ll[1] = -math.inf
    with pytest.raises(tb.DegenerateLikelihoodError) as err:
        f.step(ll, torch.tensor([0, 1]))
    assert err.value.indices == [1]
    f = tb.HistogramFilter(pruned_conv(), GivenLikelihood(), on_degenerate="reset").reset(
        torch.zeros(2, 4, 5)
    )
    f.step_moves(torch.stack([ll, ll], 1), torch.tensor([[0, 2], [1, 3]]))
    assert f.last_degenerate.tolist() == [False, True]
    torch.testing.assert_close(f.belief[1], torch.full((4, 5), 1 / 20))


def test_likelihood_scale_is_validated_when_set():
    import tactile_bayes as tb

    f = tb.load_pretrained("tabletop")
    for bad in (math.nan, 0.0, -1.0, math.inf):
        with pytest.raises(ValueError, match="likelihood_scale: expected a positive finite number"):
            f.likelihood_scale = bad


def test_step_moves_with_one_action_per_filter_equals_successive_steps():
    """An environment's agent step repeats one action five times: the move maps are then selected once
    for all five moves, and the beliefs must be those of five step() calls."""
    import tactile_bayes as tb

    f1, f2 = tb.load_pretrained("tabletop"), tb.load_pretrained("tabletop")
    g = torch.Generator().manual_seed(2)
    img = torch.rand(4, 64, 64, generator=g)
    obs = torch.randn(4, 5, 16, 2, generator=g) * 3
    act = torch.tensor([0, 1, 2, 3])[:, None].expand(4, 5)
    with torch.inference_mode():
        f1.reset(img)
        f2.reset(img)
        for _ in range(4):  # long enough for the belief to reach the grid's edges
            f1.step_moves(obs, act)
            for m in range(5):
                f2.step(obs[:, m], act[:, m])
        torch.testing.assert_close(f1.belief, f2.belief, rtol=1e-4, atol=1e-9)


def test_image_encoding_without_autograd_equals_the_training_path_bit_for_bit():
    """Without autograd the encoder pools with pairwise maxima; with autograd (training) it runs the
    pooling kernel. Both must give the same encoding, bit for bit."""
    import tactile_bayes as tb

    model = copy.deepcopy(tb.load_pretrained("tabletop").observation_model).requires_grad_(True)
    g = torch.Generator().manual_seed(0)
    img = torch.rand(3, 64, 64, generator=g)
    img[0, :8, :8] = 0.0  # flat patches: ties inside pooling windows
    img[1, 10:20, 10:20] = 0.5
    with torch.no_grad():
        fast = model.encode_image(img)
    with torch.enable_grad():
        slow = model.encode_image(img)
    assert slow.features.requires_grad and not fast.features.requires_grad
    assert torch.equal(fast.features, slow.features.detach())
    assert torch.equal(fast.bias, slow.bias.detach())


def _bilinear_brute_force(ll: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
    """log of the bilinear interpolation of exp(ll), one particle at a time, in float64."""
    b, h, w = ll.shape
    out = torch.empty(pos.shape[:2], dtype=torch.float64)
    for i in range(b):
        for j in range(pos.shape[1]):
            r = min(max(float(pos[i, j, 0]), 0.0), h - 1.0)
            c = min(max(float(pos[i, j, 1]), 0.0), w - 1.0)
            r0, c0 = math.floor(r), math.floor(c)
            fr, fc = r - r0, c - c0
            total = 0.0
            corners = ((0, 0, (1 - fr) * (1 - fc)), (0, 1, (1 - fr) * fc), (1, 0, fr * (1 - fc)), (1, 1, fr * fc))
            for dr, dc, wt in corners:
                if wt > 0:
                    total += wt * math.exp(float(ll[i, min(r0 + dr, h - 1), min(c0 + dc, w - 1)]))
            out[i, j] = math.log(total) if total > 0 else -math.inf
    return out


def test_bilinear_likelihood_matches_a_brute_force_per_particle():
    from tactile_bayes.particle import bilinear_log_likelihood

    g = torch.Generator().manual_seed(0)
    ll = torch.randn(2, 6, 7, generator=g) * 2
    ll[0, 2, 3] = -math.inf
    ll[1, :, 0] = -math.inf  # a whole column impossible
    pos = torch.rand(2, 60, 2, generator=g) * torch.tensor([7.0, 8.0]) - 0.6
    pos[:, :10] = pos[:, :10].round()  # on pixel centres (zero-weight corners)
    pos[:, 10:15, 0] = -0.5  # clamped at the top edge
    pos[:, 15:20, 1] = 6.4  # clamped at the right edge
    fast = bilinear_log_likelihood(ll, pos).double()
    ref = _bilinear_brute_force(ll, pos)
    assert torch.equal(torch.isneginf(fast), torch.isneginf(ref))
    finite = torch.isfinite(ref)
    torch.testing.assert_close(fast[finite], ref[finite], rtol=0, atol=1e-5)


def test_particle_filter_fast_paths_keep_the_draws():
    """All filters resampling at once (one gather) or some of them (row selection): the same particles as
    the public systematic resampler gives on the resampled filters, with the same generator."""
    import tactile_bayes as tb
    from tactile_bayes.observation import GivenLikelihood
    from tactile_bayes.particle import bilinear_log_likelihood, effective_sample_size, systematic_resample

    b, n = 3, 50
    for threshold, uniform_first in ((1.0, False), (0.9, True)):
        g1, g2 = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
        pf = tb.ParticleFilter(
            GivenLikelihood(), num_particles=n, motion_noise=0.0, ess_threshold=threshold, generator=g1
        )
        pf.reset(torch.zeros(b, 8, 8))
        torch.rand((b, n, 2), generator=g2, dtype=torch.float64)  # the prior's draw
        ll = torch.randn(b, 8, 8, generator=torch.Generator().manual_seed(1))
        if uniform_first:
            ll[0] = 0.0  # filter 0 keeps uniform weights: it does not resample
        pos0 = pf.positions.clone()
        lw = pf.log_weights + bilinear_log_likelihood(ll, pos0)
        lw = lw - torch.logsumexp(lw, dim=1)[:, None]
        pf.update(ll, torch.zeros(b, dtype=torch.long))
        need = effective_sample_size(lw) < threshold * n
        assert need.all() != uniform_first
        rows = need.nonzero().flatten()
        expected = pos0.clone()
        idx = systematic_resample(lw[rows], generator=g2)
        expected[rows] = pos0[rows].gather(1, idx[..., None].expand(-1, -1, 2))
        assert torch.equal(pf.positions, expected)
        assert pf.num_resamples.tolist() == need.long().tolist()
        assert torch.equal(pf.log_weights[rows], torch.full((len(rows), n), -math.log(n)))
