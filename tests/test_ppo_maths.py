"""The PPO update's maths against references written independently of the production code.

* GAE and returns: a brute-force reference that splits each environment's column of a rollout into
  episodes and sums ``(gamma lambda)^k delta_{t+k}`` directly (no backward recursion), on random rewards
  and values and random patterns of terminations, truncations (bootstrapped with the value of the final
  observation) and gymnasium's next-step autoreset rows. Both agents use this one function: PPO-GRU calls
  it on its ``(T, B)`` buffers and only re-indexes the result for its sequence minibatches, so it has no
  advantage computation of its own to test.
* The PPO loss: a hand computation on a four-sample batch (each sample's side of the clip stated), its
  gradients, and advantage normalisation.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

# the production functions under test (one import to repoint if they move)
from agents.ppo_belief import compute_gae, ppo_loss, scored_ends

# -- a rollout generator and the brute-force reference ----------------------------------------------


def random_rollout(rng: np.random.Generator, T: int, B: int, p_end: float = 0.25, autoreset: bool = True):
    """A ``(T, B)`` rollout as the agents' loop stores it, as float64 numpy arrays.

    Per column: row 0 is an autoreset row with probability 1/3 (the previous rollout ended on its last
    step); a valid row ends its episode with probability ``p_end``, by termination or truncation with
    equal odds; with ``autoreset`` the row after an end is the autoreset row (invalid, reward 0: the env
    ignores its action). Without it the next row is already the new episode's first step (a pattern the
    agents never produce, used to check that the chain stops at the end itself)."""
    rewards = rng.normal(size=(T, B))
    values = rng.normal(size=(T, B))
    next_value = rng.normal(size=B)
    term = np.zeros((T, B), bool)
    trunc = np.zeros((T, B), bool)
    valid = np.ones((T, B), bool)
    for b in range(B):
        pending = rng.random() < 1 / 3
        for t in range(T):
            if pending and autoreset:
                valid[t, b] = False
                rewards[t, b] = 0.0
                pending = False
                continue
            if rng.random() < p_end:
                (term if rng.random() < 0.5 else trunc)[t, b] = True
                pending = True
    return rewards, values, next_value, term, trunc, valid


def reference_gae(rewards, values, next_value, term, trunc, valid, gamma, lam):
    """Advantages and returns by the definition, episode by episode (float64 numpy).

    ``V(s')`` of step ``t`` is ``values[t + 1]`` (``next_value`` after the last row): the next step's
    observation, or on an episode's end its final observation (which the autoreset row holds). A
    terminated step has no ``gamma V(s')`` term; a truncated one keeps it. An episode's steps are the
    valid rows from its first up to its end (or the rollout's last row), and
    ``A_t = sum_{k=t}^{end} (gamma lambda)^(k - t) delta_k``. Autoreset rows: ``A = 0``, ``R = V``."""
    T, B = rewards.shape
    adv = np.zeros((T, B))
    for b in range(B):
        segments, current = [], []
        for t in range(T):
            if not valid[t, b]:
                assert not current, "an autoreset row inside an episode"
                continue
            current.append(t)
            if term[t, b] or trunc[t, b]:
                segments.append(current)
                current = []
        if current:
            segments.append(current)  # cut by the rollout's end: bootstrapped, like a truncation
        for seg in segments:
            delta = {}
            for k in seg:
                v_next = values[k + 1, b] if k + 1 < T else next_value[b]
                delta[k] = rewards[k, b] + (0.0 if term[k, b] else gamma * v_next) - values[k, b]
            for i, t in enumerate(seg):
                adv[t, b] = sum((gamma * lam) ** (j - i) * delta[k] for j, k in enumerate(seg) if j >= i)
    return adv, adv + values


def production(rollout, gamma, lam, dtype=torch.float64):
    rewards, values, next_value, term, trunc, valid = rollout
    f = lambda x: torch.as_tensor(x, dtype=dtype)  # noqa: E731
    adv, ret = compute_gae(
        f(rewards), f(values), f(next_value), f(term), f(trunc), torch.as_tensor(valid), gamma, lam
    )
    return adv.numpy(), ret.numpy()


def assert_close(got, ref, atol, what="advantages"):
    """``got`` within ``atol`` of ``ref`` everywhere, or one line naming the worst entry (``(t, b)``)."""
    got, ref = np.asarray(got), np.asarray(ref)
    err = np.abs(got - ref)
    at = np.unravel_index(int(err.argmax()), err.shape)
    assert err.max() <= atol, (
        f"{what}: production {got[at]:.6g} != reference {ref[at]:.6g} at {tuple(int(i) for i in at)}, "
        f"{int((err > atol).sum())} of {err.size} entries off"
    )


# -- GAE ------------------------------------------------------------------------------------------


def test_gae_and_the_reference_on_a_rollout_worked_by_hand():
    """One column, gamma 0.5, lambda 0.5: an episode truncated at step 1 (bootstrapped with V = 4 of its
    final observation, held by the autoreset row 2), then one cut by the rollout (next value 8). The
    reference and the production function must both give the hand-worked numbers."""
    rewards = np.array([[1.0], [2.0], [0.0], [3.0]])
    values = np.array([[1.0], [2.0], [4.0], [2.0]])
    term, trunc = np.zeros((4, 1), bool), np.array([[False], [True], [False], [False]])
    valid = np.array([[True], [True], [False], [True]])
    d0, d1, d3 = 1 + 0.5 * 2 - 1, 2 + 0.5 * 4 - 2, 3 + 0.5 * 8 - 2  # 1, 2, 5
    assert [d0 + 0.25 * d1, d1, 0.0, d3] == [1.5, 2.0, 0.0, 5.0]
    rollout = (rewards, values, np.array([8.0]), term, trunc, valid)
    for adv, ret in (reference_gae(*rollout, 0.5, 0.5), production(rollout, 0.5, 0.5)):
        assert adv[:, 0].tolist() == [1.5, 2.0, 0.0, 5.0]
        assert ret[:, 0].tolist() == [2.5, 4.0, 4.0, 7.0]
    # the same end as a termination: no bootstrap, d1 = 2 - 2 = 0
    rollout = (rewards, values, np.array([8.0]), trunc, np.zeros_like(trunc), valid)
    for adv, _ in (reference_gae(*rollout, 0.5, 0.5), production(rollout, 0.5, 0.5)):
        assert adv[:, 0].tolist() == [1.0, 0.0, 0.0, 5.0]


@pytest.mark.parametrize("seed", range(6))
def test_gae_matches_the_per_episode_sum_on_random_rollouts(seed):
    rng = np.random.default_rng(seed)
    T, B = int(rng.integers(1, 24)), int(rng.integers(1, 7))
    gamma, lam = [(0.99, 0.95), (0.9, 0.8), (0.5, 1.0), (0.97, 0.0), (1.0, 1.0), (0.8, 0.3)][seed]
    rollout = random_rollout(rng, T, B)
    adv, ret = production(rollout, gamma, lam)
    ref_adv, ref_ret = reference_gae(*rollout, gamma, lam)
    assert_close(adv, ref_adv, 1e-10)
    assert_close(ret, ref_ret, 1e-10, "returns")
    # float32, as the agents store their buffers
    adv32, ret32 = production(rollout, gamma, lam, dtype=torch.float32)
    assert_close(adv32, ref_adv, 1e-4, "float32 advantages")
    assert_close(ret32, ref_ret, 1e-4, "float32 returns")


def test_gae_on_many_ends_a_long_rollout_and_a_batch_of_columns():
    rng = np.random.default_rng(123)
    rollout = random_rollout(rng, 64, 16, p_end=0.4)
    _, _, _, term, trunc, valid = rollout
    assert term.sum() > 50 and trunc.sum() > 50 and (~valid).sum() > 100  # every kind of row, many times
    for gamma, lam in ((0.99, 0.95), (0.9, 0.5)):
        assert_close(production(rollout, gamma, lam)[0], reference_gae(*rollout, gamma, lam)[0], 1e-10)


def test_advantages_stop_at_every_episode_end_and_autoreset_rows_carry_nothing():
    """Perturbing what lies after an episode's end never changes that episode's advantages; an
    autoreset row's reward changes nothing at all, and its value (the final observation's) only the
    truncated step before it."""
    rng = np.random.default_rng(7)
    gamma, lam = 0.95, 0.9
    rollout = random_rollout(rng, 30, 8, p_end=0.3)
    rewards, values, next_value, term, trunc, valid = rollout
    base, _ = production(rollout, gamma, lam)
    assert (base[~valid] == 0).all()
    checked = {"term": 0, "trunc": 0, "autoreset": 0}
    for b in range(8):
        for t in np.flatnonzero(term[:, b] | trunc[:, b]):
            if t + 1 >= 30:
                continue
            # everything after the end: rewards and values of later rows, and the rollout's next value
            r2, v2, nv2 = rewards.copy(), values.copy(), next_value.copy()
            r2[t + 1 :, b] += rng.normal(size=30 - t - 1)
            v2[t + 2 :, b] += rng.normal(size=30 - t - 2)  # not row t + 1: a truncation's bootstrap
            nv2[b] += 1.0
            r2[~valid] = 0.0  # the agents' loop stores 0 there; the next test checks it would not matter
            adv2, _ = production((r2, v2, nv2, term, trunc, valid), gamma, lam)
            assert_close(
                adv2[: t + 1, b], base[: t + 1, b], 1e-12, "steps up to an end, after a change past it"
            )
            # the value after the end (the final observation's): a truncation bootstraps from it, a
            # termination ignores it
            v3 = values.copy()
            v3[t + 1, b] += 10.0
            adv3, _ = production((rewards, v3, next_value, term, trunc, valid), gamma, lam)
            if term[t, b]:
                assert_close(
                    adv3[: t + 1, b], base[: t + 1, b], 1e-12, "a terminated episode, after V(s') changed"
                )
                checked["term"] += 1
            else:
                ep = t  # the episode's first step: back to the previous end or autoreset row
                while ep > 0 and valid[ep - 1, b] and not (term[ep - 1, b] or trunc[ep - 1, b]):
                    ep -= 1
                expected = base[: t + 1, b].copy()
                expected[ep : t + 1] += 10.0 * gamma * (gamma * lam) ** (t - np.arange(ep, t + 1))
                assert_close(adv3[: t + 1, b], expected, 1e-9, "a truncated episode, after V(s') changed")
                checked["trunc"] += 1
        for t in np.flatnonzero(~valid[:, b]):
            r4 = rewards.copy()
            r4[t, b] = 5.0  # whatever an autoreset row's reward were, it is no transition
            adv4, ret4 = production((r4, values, next_value, term, trunc, valid), gamma, lam)
            assert_close(adv4, base, 1e-12, "after an autoreset row's reward changed")
            assert ret4[t, b] == values[t, b]
            checked["autoreset"] += 1
    assert min(checked.values()) >= 5, checked


def test_the_chain_of_advantages_stops_at_an_end_even_without_an_autoreset_row():
    """``compute_gae`` says the chain stops at every done: that holds by the end itself, not only
    because the autoreset row after it is masked (rollouts where the next row is a new episode's)."""
    rng = np.random.default_rng(11)
    rollout = random_rollout(rng, 40, 6, p_end=0.3, autoreset=False)
    assert rollout[5].all() and (rollout[3] | rollout[4]).sum() > 20
    assert_close(production(rollout, 0.9, 0.9)[0], reference_gae(*rollout, 0.9, 0.9)[0], 1e-10)


def test_without_truncation_bootstrapping_truncations_score_as_terminations():
    rng = np.random.default_rng(5)
    rewards, values, next_value, term, trunc, valid = random_rollout(rng, 25, 5, p_end=0.3)
    t2, tr2 = scored_ends(term, trunc, False)
    got, _ = production((rewards, values, next_value, t2, tr2, valid), 0.9, 0.95)
    ref, _ = reference_gae(rewards, values, next_value, term | trunc, np.zeros_like(trunc), valid, 0.9, 0.95)
    assert_close(got, ref, 1e-10)


# -- the PPO loss on a tiny batch, by hand ------------------------------------------------------------

EPS, C_ENT, C_V = 0.2, 0.01, 0.5
# four samples: ratio r, advantage A, and where each lands
#   0: A = 2 > 0, r = 1.5 above 1 + eps: the clipped term -A (1 + eps) = -2.4 is the larger: no gradient
#   1: A = 1 > 0, r = 0.5 below 1 - eps: the unclipped -A r = -0.5 is the larger
#   2: A = -1 < 0, r = 1.1 inside the clip: -A r = 1.1
#   3: A = -3 < 0, r = 0.7 below 1 - eps: the clipped -A (1 - eps) = 2.4 is the larger: no gradient
RATIO = [1.5, 0.5, 1.1, 0.7]
ADV = [2.0, 1.0, -1.0, -3.0]
OLD_LOGP = [-1.0, -2.0, -0.5, -1.5]
# values (new, old, return): 0 moves +0.5 past the clip: clipped V = 0.7, (0.7 - 2)^2 = 1.69 > (1 - 2)^2;
# 1 and 2 move inside the clip (both terms equal); 3 moves -1 past it: clipped V = -0.2,
# (-0.2 + 0.5)^2 = 0.09 < (-1 + 0.5)^2 = 0.25, so the unclipped term counts
NEW_V, OLD_V, RET = [1.0, 0.0, 0.5, -1.0], [0.5, 0.1, 0.5, 0.0], [2.0, 0.0, 0.0, -0.5]
ENT = [1.0, 2.0, 0.5, 0.5]
PG = (-2.4 - 0.5 + 1.1 + 2.4) / 4  # 0.15
V_CLIPPED = 0.5 * (1.69 + 0.0 + 0.25 + 0.25) / 4  # 0.27375
V_PLAIN = 0.5 * (1.0 + 0.0 + 0.25 + 0.25) / 4  # 0.1875


def _args(norm_adv=False, clip_vloss=True):
    return SimpleNamespace(
        clip_coef=EPS, ent_coef=C_ENT, vf_coef=C_V, norm_adv=norm_adv, clip_vloss=clip_vloss
    )


def _batch(adv=ADV, ratio=RATIO, n=None):
    t = lambda x: torch.tensor(x[:n], dtype=torch.float64)  # noqa: E731
    new_lp = (t(OLD_LOGP) + torch.log(t(ratio))).requires_grad_(True)
    new_v = t(NEW_V).requires_grad_(True)
    ent = t(ENT).requires_grad_(True)
    return new_lp, ent, new_v, t(OLD_LOGP), t(adv), t(RET), t(OLD_V)


@pytest.mark.parametrize("clip_vloss", [True, False])
def test_ppo_loss_on_a_tiny_batch_by_hand(clip_vloss):
    new_lp, ent, new_v, old_lp, adv, ret, old_v = batch = _batch()
    loss, terms = ppo_loss(_args(clip_vloss=clip_vloss), *batch)
    v = V_CLIPPED if clip_vloss else V_PLAIN
    assert terms.pg_loss.item() == pytest.approx(PG, abs=1e-12)
    assert terms.v_loss.item() == pytest.approx(v, abs=1e-12)
    assert terms.entropy_loss.item() == pytest.approx(1.0, abs=1e-12)
    assert loss.item() == pytest.approx(PG - C_ENT * 1.0 + C_V * v, abs=1e-12)  # 0.276875 clipped
    assert terms.clipfrac == pytest.approx(0.75)  # |r - 1| > eps for 0, 1 and 3
    loss.backward()
    # d/d log pi of -A r is -A r where the unclipped term counts, 0 where the clipped one does
    np.testing.assert_allclose(new_lp.grad.numpy(), [0.0, -0.5 / 4, 1.1 / 4, 0.0], atol=1e-12)
    np.testing.assert_allclose(ent.grad.numpy(), [-C_ENT / 4] * 4, atol=1e-12)  # the bonus lowers the loss
    # d/dV of c_v 0.5 mean(...): 2 (V - R) c_v 0.5 / 4 where V moves the counted term; sample 0's counted
    # term is the clipped one, saturated: no gradient (without the clip it is 2 (1 - 2) / 8)
    dv = [0.0, 0.0, 2 * 0.5 * C_V * 0.5 / 4, 2 * (-0.5) * C_V * 0.5 / 4]
    if not clip_vloss:
        dv[0] = 2 * (-1.0) * C_V * 0.5 / 4
    np.testing.assert_allclose(new_v.grad.numpy(), dv, atol=1e-12)


def test_advantage_normalisation_by_hand():
    a = np.array(ADV)
    mean = -0.25
    std = math.sqrt(((a - mean) ** 2).sum() / 3)  # the unbiased std, sqrt(14.75 / 3)
    norm = (a - mean) / (std + 1e-8)
    # the signs are those of ADV, so every sample stays on its side of the clip (see above)
    assert (np.sign(norm) == np.sign(a)).all()
    pg = (-norm[0] * 1.2 - norm[1] * 0.5 - norm[2] * 1.1 - norm[3] * 0.8) / 4
    loss, terms = ppo_loss(_args(norm_adv=True), *_batch())
    assert terms.pg_loss.item() == pytest.approx(pg, abs=1e-12)
    assert loss.item() == pytest.approx(pg - C_ENT * 1.0 + C_V * V_CLIPPED, abs=1e-12)
    # normalised advantages do not depend on the advantages' offset and (positive) scale
    shifted = [3.0 * x + 5.0 for x in ADV]
    loss2, _ = ppo_loss(_args(norm_adv=True), *_batch(adv=shifted))
    assert loss2.item() == pytest.approx(loss.item(), abs=1e-7)
    # without normalisation the same shift moves the loss
    assert ppo_loss(_args(), *_batch(adv=shifted))[0].item() != pytest.approx(loss.item(), abs=1e-3)


def test_a_one_sample_minibatch_is_not_normalised():
    """A minibatch of one sample (PPO-GRU's masked sequences can leave one) has no std: it is used as
    it is, not turned into NaN."""
    loss_n, terms_n = ppo_loss(_args(norm_adv=True), *_batch(n=1))
    loss_p, _ = ppo_loss(_args(norm_adv=False), *_batch(n=1))
    assert math.isfinite(loss_n.item()) and loss_n.item() == pytest.approx(loss_p.item(), abs=1e-12)
    assert terms_n.pg_loss.item() == pytest.approx(-2.4, abs=1e-12)  # sample 0 alone, clipped
