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
