"""The sharded update (``agents/shards.py``) against the whole minibatch's gradient, and its bits."""

from __future__ import annotations

import json

import pytest
import torch

from agents import ppo_belief as pb
from agents import ppo_core
from agents.shards import ShardedGradients


def batch(n: int = 24, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, 2, 64, 64, generator=g)
    a = torch.randint(0, 4, (n,), generator=g)
    old = (torch.randn(n, generator=g) - 1.4, torch.randn(n, generator=g), torch.randn(n, generator=g),
           torch.randn(n, generator=g))  # fmt: skip
    return x, a, old


def fresh(seed: int = 0):
    torch.manual_seed(seed)
    model = pb.Agent(2, 4)
    return model, torch.optim.Adam(model.parameters(), lr=1e-3, eps=1e-5)


def whole_batch_gradient(model, x, a, old, args):
    """Brute force: the loss of all samples at once on one module, and its gradient."""
    _, logp, ent, v = model.get_action_and_value(x, a)
    loss, _ = ppo_core.ppo_loss(args, logp, ent, v, *old)
    grads = torch.autograd.grad(loss, list(model.parameters()))
    return loss, grads


@pytest.mark.parametrize("shards", [2, 3])
@pytest.mark.parametrize("n", [24, 7])
def test_sharded_gradient_is_the_whole_minibatch_gradient(shards, n):
    args = pb.Args()
    x, a, old = batch(n)
    model, _ = fresh()
    _, want = whole_batch_gradient(model, x, a, old, args)
    sg = ShardedGradients(model, shards)
    adv = ppo_core.normalised(old[1])

    def loss_fn(net, part):
        _, logp, ent, v = net.get_action_and_value(x[part], a[part])
        return ppo_core.ppo_loss(args, logp, ent, v, old[0][part], adv[part], old[2][part], old[3][part],
                                 normalise=False)  # fmt: skip

    parts = sg.split(n)
    extras = sg.backward(loss_fn, parts, [p.stop - p.start for p in parts])
    sg.close()
    assert len(extras) == min(shards, n)
    for p, g in zip(model.parameters(), want, strict=True):
        torch.testing.assert_close(p.grad, g, rtol=1e-5, atol=1e-6)


def test_split_covers_every_sample_once():
    sg = ShardedGradients(torch.nn.Linear(2, 2), 3)
    for n in range(1, 20):
        parts = sg.split(n)
        assert len(parts) == min(3, n)
        covered = [i for p in parts for i in range(n)[p]]
        assert covered == list(range(n)) and all(p.stop > p.start for p in parts)
    sg.close()


def test_one_shard_step_is_exactly_minibatch_step():
    args = pb.Args()
    x, a, old = batch()
    m1, o1 = fresh()
    _, logp, ent, v = m1.get_action_and_value(x, a)
    t1 = ppo_core.minibatch_step(args, m1, o1, [], logp, ent, v, *old)
    m2, o2 = fresh()
    forward = lambda net, part: net.get_action_and_value(x[part], a[part])[1:]  # noqa: E731
    t2 = ppo_core.sharded_minibatch_step(args, ShardedGradients(m2, 1), o2, [], forward, *old)
    assert all(torch.equal(p, q) for p, q in zip(m1.parameters(), m2.parameters(), strict=True))
    assert torch.equal(t1.pg_loss, t2.pg_loss) and t1.clipfrac == t2.clipfrac


def test_two_shard_step_matches_one_shard_and_repeats_bit_for_bit():
    args = pb.Args()
    x, a, old = batch()

    def step(shards):
        model, opt = fresh()
        sg = ShardedGradients(model, shards)
        terms = ppo_core.sharded_minibatch_step(
            args, sg, opt, [], lambda net, part: net.get_action_and_value(x[part], a[part])[1:], *old
        )
        sg.close()
        return model, terms

    one, t1 = step(1)
    two, t2 = step(2)
    again, _ = step(2)
    for p, q, r in zip(one.parameters(), two.parameters(), again.parameters(), strict=True):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)
        assert torch.equal(q, r)
    for name in ppo_core.LOSS_TENSORS:
        torch.testing.assert_close(getattr(t1, name), getattr(t2, name), rtol=1e-5, atol=1e-6)
    assert t2.clipfrac == pytest.approx(t1.clipfrac)


def test_consecutive_steps_track_the_one_shard_run():
    """Each step's replicas start from the model's current weights: three optimiser steps on three batches
    with two shards stay within rounding of three one-shard steps."""
    args = pb.Args()
    runs = []
    for shards in (1, 2):
        model, opt = fresh()
        sg = ShardedGradients(model, shards)
        for k in range(3):
            x, a, old = batch(seed=k)
            ppo_core.sharded_minibatch_step(
                args, sg, opt, [], lambda net, part, x=x, a=a: net.get_action_and_value(x[part], a[part])[1:], *old
            )
        sg.close()
        runs.append(model)
    for p, q in zip(runs[0].parameters(), runs[1].parameters(), strict=True):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)


def test_a_failing_shard_raises_and_the_workers_are_waited_for():
    model, _ = fresh()
    sg = ShardedGradients(model, 2)
    x, a, _ = batch(4)

    def loss_fn(net, part):
        if part.start > 0:
            raise RuntimeError("shard 1 broke")
        return net.get_action_and_value(x[part], a[part])[3].mean(), None

    with pytest.raises(RuntimeError, match="shard 1 broke"):
        sg.backward(loss_fn, sg.split(4), [2, 2])
    sg.close()


@pytest.mark.parametrize("bad", [0, -1, True, 2.0])
def test_bad_shard_counts_are_refused(bad):
    with pytest.raises(ValueError, match="shards: expected an integer >= 1"):
        ShardedGradients(torch.nn.Linear(2, 2), bad)
    with pytest.raises(pb.common.ArgumentError, match="--update-shards"):
        pb.common.check_args(pb.Args(update_shards=bad if bad is not True else 0))


def short_run(tmp_path, name, *extra):
    argv = ("--total-timesteps 64 --num-envs 2 --num-steps 16 --num-minibatches 2 --update-epochs 2 "
            "--eval-every 0 --final-eval-episodes 1 --max-steps 6 --seed 3 --no-progress").split()  # fmt: skip
    pb.main([*argv, *extra, "--output-dir", str(tmp_path / name)])
    return json.loads((tmp_path / name / "policy" / "config.json").read_text())


def test_same_seed_and_shards_give_the_same_bits(tmp_path):
    a, b = short_run(tmp_path, "a"), short_run(tmp_path, "b")
    assert a["args"]["update_shards"] == 2 and a["sha256"] == b["sha256"]


# ---------------------------------------------------------------------------------------------------
# PPO-GRU: shards of whole sequences


def gru_minibatch(steps: int = 6, envs: int = 3, seed: int = 0):
    """A minibatch of ``envs`` sequences of ``steps``, with an episode start mid-sequence and masked
    (autoreset) steps, as ``ppo_gru.train`` holds it: (T, E) buffers."""
    from agents import ppo_gru

    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    model = ppo_gru.GRUAgent(2, 8, 4, hidden=16)
    data = {
        "images": torch.rand(steps, envs, 2, 64, 64, generator=g),
        "tactile": torch.randn(steps, envs, 8, generator=g),
        "prev": torch.randint(0, 5, (steps, envs), generator=g),
        "start": torch.zeros(steps, envs, dtype=torch.bool),
        "actions": torch.randint(0, 4, (steps, envs), generator=g),
        "valid": torch.ones(steps, envs, dtype=torch.bool),
        "h0": torch.randn(1, envs, 16, generator=g),
    }
    data["start"][3, 0] = data["start"][2, 2] = True
    data["valid"][2, 0] = data["valid"][1, 2] = False  # the autoreset steps before those starts
    n = int(data["valid"].sum())
    old = (torch.randn(n, generator=g) - 1.4, torch.randn(n, generator=g), torch.randn(n, generator=g),
           torch.randn(n, generator=g))  # fmt: skip
    return model, data, old


def gru_forward(net, envs, d):
    """``net``'s outputs on sequences ``envs``' valid steps, time-major (ppo_gru.train's forward)."""
    _, logp, ent, v, _ = net.get_action_and_value(
        d["images"][:, envs].reshape(-1, 2, 64, 64), d["tactile"][:, envs].reshape(-1, 8),
        d["prev"][:, envs].reshape(-1), d["h0"][:, envs], d["start"][:, envs].reshape(-1),
        d["actions"][:, envs].reshape(-1),
    )  # fmt: skip
    keep = d["valid"][:, envs].reshape(-1)
    return logp[keep], ent[keep], v[keep]


def test_sequence_parts_cover_the_valid_steps_once_in_the_losses_order():
    from agents import ppo_gru

    valid = torch.tensor([[1, 1, 0], [1, 0, 1], [0, 1, 1], [1, 1, 1]], dtype=torch.bool)
    sg = ShardedGradients(torch.nn.Linear(2, 2), 2)
    parts = ppo_gru.sequence_parts(sg, valid)
    sg.close()
    # valid steps time-major: (t0: e0 e1) (t1: e0 e2) (t2: e1 e2) (t3: e0 e1 e2); sequences {0, 1} and {2}
    assert [g for g, _ in parts] == [slice(0, 2), slice(2, 3)]
    assert parts[0][1].tolist() == [0, 1, 2, 4, 6, 7] and parts[1][1].tolist() == [3, 5, 8]
    one = ShardedGradients(torch.nn.Linear(2, 2), 1)
    assert [(g, i.tolist()) for g, i in ppo_gru.sequence_parts(one, valid)] == [(slice(0, 3), list(range(9)))]
    one.close()


@pytest.mark.parametrize("shards", [2, 3])
def test_gru_sharded_gradient_is_the_whole_minibatch_gradient(shards):
    """Brute force: every sequence replayed on one module, one loss over all valid steps."""
    from agents import ppo_gru

    args = ppo_gru.Args()
    model, d, old = gru_minibatch()
    everything = torch.arange(3)
    loss, _ = ppo_core.ppo_loss(args, *gru_forward(model, everything, d), *old)
    want = torch.autograd.grad(loss, list(model.parameters()))
    sg = ShardedGradients(model, shards)
    parts = ppo_gru.sequence_parts(sg, d["valid"])
    adv = ppo_core.normalised(old[1])

    def loss_fn(net, part):
        group, i = part
        return ppo_core.ppo_loss(args, *gru_forward(net, everything[group], d), old[0][i], adv[i], old[2][i],
                                 old[3][i], normalise=False)  # fmt: skip

    sg.backward(loss_fn, parts, [len(i) for _, i in parts])
    sg.close()
    for p, g in zip(model.parameters(), want, strict=True):
        torch.testing.assert_close(p.grad, g, rtol=1e-5, atol=1e-6)


def test_gru_one_shard_step_is_exactly_minibatch_step_and_two_shards_repeat():
    from agents import ppo_gru

    args = ppo_gru.Args()
    everything = torch.arange(3)

    def step(shards):
        model, d, old = gru_minibatch()
        opt = torch.optim.Adam(model.parameters(), lr=1e-3, eps=1e-5)
        if shards == 0:  # the update before --update-shards
            ppo_core.minibatch_step(args, model, opt, [], *gru_forward(model, everything, d), *old)
            return model
        sg = ShardedGradients(model, shards)
        ppo_core.sharded_minibatch_step(args, sg, opt, [], lambda net, g: gru_forward(net, everything[g], d),
                                        *old, parts=ppo_gru.sequence_parts(sg, d["valid"]))  # fmt: skip
        sg.close()
        return model

    before, one, two, again = step(0), step(1), step(2), step(2)
    for p, q, r, s in zip(before.parameters(), one.parameters(), two.parameters(), again.parameters(),
                          strict=True):  # fmt: skip
        assert torch.equal(p, q) and torch.equal(r, s)
