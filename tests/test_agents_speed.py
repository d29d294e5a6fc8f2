"""The agents' speed settings: --update-threads, --channels-last, and torch's process-wide state.

What is tested is that the settings are what they say and cost nothing in reproducibility: each phase
runs with its own thread count, the caller's torch settings come back, the same seed and settings give
the same bits, and a checkpoint written before the settings existed resumes with the numerics it had.
Speed itself is measured by ``analysis.bench_ppo`` (BENCHMARKS.md), not asserted."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv

from agents import common as shared
from agents import ppo_belief as pb
from agents import ppo_gru
from agents.evaluation import load_policy


class CoinVectorEnv(VectorEnv):
    """Tabletop-shaped observations with random images, next-step autoreset, reward 1 for action 0 on
    an odd step count: enough to drive a few real PPO updates, and it records torch's thread count in
    the rollout (the thread count the caller's env step runs in)."""

    def __init__(self, num_envs: int, threads_seen: list[int] | None = None):
        self.num_envs = num_envs
        self.metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP}
        box = spaces.Box(0.0, 1.0, (64, 64), np.float32)
        self.single_observation_space = spaces.Dict(
            {"depth": box, "belief": box, "tactile": spaces.Box(-50.0, 50.0, (5, 16, 2), np.float32)}
        )
        self.single_action_space = spaces.Discrete(4)
        self.threads_seen = threads_seen
        self.t = np.zeros(num_envs, np.int64)

    def _obs(self):
        belief = self.rng.random((self.num_envs, 64, 64)).astype(np.float32)
        return {
            "depth": self.rng.random((self.num_envs, 64, 64)).astype(np.float32),
            "belief": belief / belief.sum(axis=(1, 2), keepdims=True),
            "tactile": self.rng.normal(size=(self.num_envs, 5, 16, 2)).astype(np.float32),
        }

    def reset(self, *, seed=None, options=None):
        self.rng = np.random.default_rng(seed)
        self.t[:] = 0
        return self._obs(), {}

    def step(self, actions):
        if self.threads_seen is not None:
            self.threads_seen.append(torch.get_num_threads())
        self.t += 1
        reward = ((np.asarray(actions) == 0) & (self.t % 2 == 1)).astype(np.float64)
        trunc = self.t % 5 == 0
        self.t[trunc] = 0
        return self._obs(), reward, np.zeros(self.num_envs, bool), trunc, {"is_success": reward > 0}

    def close(self, **kwargs):
        pass


def short_args(tmp_path, name, **kw):
    base = dict(
        total_timesteps=2 * 32,
        num_envs=4,
        num_steps=8,
        num_minibatches=2,
        update_epochs=2,
        seed=5,
        eval_every=0,
        final_eval_episodes=4,
        progress=False,
        output_dir=str(tmp_path / name),
    )
    return pb.Args(**{**base, **kw})


def weights(tmp_path, name):
    return torch.load(tmp_path / name / "checkpoint.pt", weights_only=True)["model"]


def test_each_phase_runs_with_its_own_thread_count_and_the_callers_settings_come_back(tmp_path, monkeypatch):
    """Rollout steps and rollout forwards run with --torch-threads, the update's forwards with
    --update-threads (in every shard's thread); afterwards the caller has its own thread count and
    deterministic mode again."""
    rollout_threads: list[int] = []
    forwards: list[tuple[bool, int]] = []  # (inside inference mode: a rollout forward, threads)
    forward = pb.Agent.get_action_and_value

    def recording(self, x, action=None, generator=None):
        forwards.append((torch.is_inference_mode_enabled(), torch.get_num_threads()))
        return forward(self, x, action, generator)

    monkeypatch.setattr(pb.Agent, "get_action_and_value", recording)
    before = torch.get_num_threads()
    was_deterministic = torch.are_deterministic_algorithms_enabled()
    torch.use_deterministic_algorithms(False)
    try:
        args = short_args(tmp_path, "a", torch_threads=1, update_threads=2)
        pb.train(args, env_fn=lambda a, n: CoinVectorEnv(n, rollout_threads))
        assert torch.get_num_threads() == before
        assert not torch.are_deterministic_algorithms_enabled()
    finally:
        torch.use_deterministic_algorithms(was_deterministic, warn_only=True)
    assert set(rollout_threads) == {1}
    rollout = {n for inference, n in forwards if inference}
    update = {n for inference, n in forwards if not inference}
    assert rollout == {1} and update == {2}
    # 2 updates x 2 epochs x 2 minibatches x 2 shards (agents/shards.py: one forward per shard's thread)
    assert sum(not inference for inference, _ in forwards) == 16


@pytest.mark.parametrize("settings", [dict(update_threads=2), dict(channels_last=False)], ids=str)
def test_same_seed_and_settings_give_the_same_bits(tmp_path, settings):
    for name in ("a", "b"):
        pb.train(short_args(tmp_path, name, **settings), env_fn=lambda a, n: CoinVectorEnv(n))
    a, b = weights(tmp_path, "a"), weights(tmp_path, "b")
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_channels_last_is_the_same_network_up_to_rounding(tmp_path):
    """The layout changes the kernels' summation order, not the model: after two updates from the same
    initial weights on the same data the two runs' weights agree to float32 rounding."""
    pb.train(short_args(tmp_path, "cl", channels_last=True), env_fn=lambda a, n: CoinVectorEnv(n))
    pb.train(short_args(tmp_path, "nchw", channels_last=False), env_fn=lambda a, n: CoinVectorEnv(n))
    a, b = weights(tmp_path, "cl"), weights(tmp_path, "nchw")
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-3, atol=1e-4)
    assert any(not torch.equal(a[k], b[k]) for k in a)  # two layouts really ran
    # the exported policy is layout-free: it loads into the default-layout network that evaluation builds
    policy = load_policy(tmp_path / "cl" / "policy")
    assert all(p.is_contiguous() for p in policy.model.parameters())


@pytest.mark.parametrize("module", [pb, ppo_gru], ids=["ppo_belief", "ppo_gru"])
def test_a_checkpoint_from_before_the_speed_settings_resumes_with_its_own_numerics(tmp_path, module):
    """A checkpoint whose Args lack update_threads, update_shards and channels_last (written before they existed) is
    resumed in the layout it was trained in: it continues exactly as an uninterrupted run with
    --no-channels-last does."""
    common = (
        "--total-timesteps 96 --num-envs 2 --num-steps 16 --num-minibatches 2 --checkpoint-every 1 "
        "--eval-every 0 --final-eval-episodes 2 --no-progress --seed 7 --max-steps 6 --no-channels-last"
    ).split()
    # what a checkpoint from before those fields ran: a one-thread update, the horizon bootstrapped
    common.extend(["--update-shards", "1", "--bootstrap-truncation"])
    module.main([*common, "--output-dir", str(tmp_path / "a")])
    module.main([*common, "--output-dir", str(tmp_path / "b"), "--stop-after-updates", "1"])
    path = tmp_path / "b" / "checkpoint.pt"
    ckpt = torch.load(path, weights_only=True)
    for name in shared.LEGACY_DEFAULTS:
        ckpt["args"].pop(name, None)
    torch.save(ckpt, path)
    if module is pb:
        assert shared.resumed_args(pb.Args(resume=str(path)), ckpt).channels_last is False
    module.main(["--resume", str(path), "--no-progress"])
    a = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=True)
    b = torch.load(path, weights_only=True)
    assert a["update"] == b["update"] == 3
    assert all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])
    assert b["args"]["channels_last"] is False


def test_bad_update_threads_are_refused(tmp_path):
    with pytest.raises(ValueError, match="--update-threads: expected an integer >= 0"):
        pb.main(["--update-threads", "-1", "--output-dir", str(tmp_path / "x")])
    assert shared.update_thread_count(pb.Args(update_threads=0)) >= 1
    assert shared.update_thread_count(pb.Args(update_threads=3)) == 3
