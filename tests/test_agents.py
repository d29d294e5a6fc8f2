"""The agents' PPO machinery: learning, exact resume, truncation bootstrapping, GRU resets."""

from __future__ import annotations

from dataclasses import asdict

import numpy as np
import pytest
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv

import envs
from agents import ppo_belief as pb
from agents import ppo_gru

N = 64


class SplitEdgeVectorEnv(VectorEnv):
    """A toy task with the tabletop observation dict and next-step autoreset, learnable in seconds.

    The state is a pixel; the belief is exact (one-hot on it) and the depth blank. Success (reward 1,
    terminated) is reaching row <= 4 from the left half of the image or row >= 59 from the right half;
    leaving the image terminates with 0; ``max_steps`` actions truncate. The right action depends on
    where the belief puts the pixel, so the network must read the belief channel."""

    def __init__(self, num_envs: int, max_steps: int = 12):
        self.num_envs, self.max_steps = num_envs, max_steps
        self.metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP}
        box = spaces.Box(0.0, 1.0, (N, N), np.float32)
        self.single_observation_space = spaces.Dict(
            {"depth": box, "belief": box, "tactile": spaces.Box(-50.0, 50.0, (5, 16, 2), np.float32)}
        )
        self.single_action_space = spaces.Discrete(4)
        self.pixel = np.zeros((num_envs, 2), np.int64)
        self.steps = np.zeros(num_envs, np.int64)
        self.needs_reset = np.zeros(num_envs, bool)

    def _start(self, i):
        self.pixel[i] = [self.rng.integers(24, 40), self.rng.integers(4, 60)]
        self.steps[i] = 0

    def _obs(self):
        belief = np.zeros((self.num_envs, N, N), np.float32)
        inside = ((self.pixel >= 0) & (self.pixel < N)).all(axis=1)
        for i in np.flatnonzero(inside):
            belief[i, self.pixel[i, 0], self.pixel[i, 1]] = 1.0
        belief[~inside] = 1.0 / N**2
        return {
            "depth": np.zeros((self.num_envs, N, N), np.float32),
            "belief": belief,
            "tactile": np.zeros((self.num_envs, 5, 16, 2), np.float32),
        }

    def reset(self, *, seed=None, options=None):
        self.rng = np.random.default_rng(seed)
        for i in range(self.num_envs):
            self._start(i)
        self.needs_reset[:] = False
        return self._obs(), {}

    def step(self, actions):
        moves = np.array([[-5, 0], [5, 0], [0, 5], [0, -5]])
        reward = np.zeros(self.num_envs)
        term, trunc = np.zeros(self.num_envs, bool), np.zeros(self.num_envs, bool)
        success = np.zeros(self.num_envs, bool)
        for i, a in enumerate(actions):
            if self.needs_reset[i]:
                self._start(i)
                self.needs_reset[i] = False
                continue
            left = self.pixel[i, 1] < N // 2
            self.pixel[i] += moves[a]
            self.steps[i] += 1
            r, c = self.pixel[i]
            if not (0 <= r < N and 0 <= c < N):
                term[i] = True
            elif (left and r <= 4) or (not left and r >= N - 5):
                success[i] = term[i] = True
                reward[i] = 1.0
            elif self.steps[i] >= self.max_steps:
                trunc[i] = True
            self.needs_reset[i] = term[i] or trunc[i]
        return self._obs(), reward, term, trunc, {"is_success": success}

    def close(self, **kwargs):
        pass


def toy_env(args, num_envs):
    return SplitEdgeVectorEnv(num_envs)


def test_short_ppo_run_learns_the_toy_task(tmp_path):
    args = pb.Args(
        total_timesteps=12 * 512,
        num_envs=8,
        num_steps=64,
        learning_rate=1e-3,
        seed=3,
        eval_every=0,
        final_eval_episodes=128,
        output_dir=str(tmp_path / "run"),
        progress=False,
    )
    out = pb.train(args, env_fn=toy_env)
    print(out)
    assert out["success_rate"] >= out["random_success_rate"] + 0.3


def _fresh_vs_resumed(tmp_path, module, extra=(), resume_extra=()):
    common = (
        "--total-timesteps 96 --num-envs 2 --num-steps 16 --num-minibatches 2 --checkpoint-every 1 "
        "--eval-every 0 --final-eval-episodes 2 --no-progress --seed 7 --max-steps 6"
    ).split() + list(extra)
    module.main([*common, "--output-dir", str(tmp_path / "a")])
    module.main([*common, "--output-dir", str(tmp_path / "b"), "--stop-after-updates", "1"])
    first = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=True)
    module.main(["--resume", str(tmp_path / "b" / "checkpoint.pt"), "--no-progress", *resume_extra])
    a = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=True)
    b = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=True)
    return first, a, b


@pytest.mark.parametrize(
    "module, extra",
    [(pb, ()), (ppo_gru, ()), (pb, ("--update-threads", "2"))],
    ids=["ppo_belief", "ppo_gru", "ppo_belief-update-threads-2"],
)
def test_resume_continues_bit_exactly(tmp_path, module, extra):
    # --update-threads may change on resume, so the resumed session is given the same value again
    first, a, b = _fresh_vs_resumed(tmp_path, module, extra, resume_extra=extra)
    assert first["update"] == 1 and a["update"] == b["update"] == 3
    assert a["global_step"] == b["global_step"]
    # training moved the weights after the checkpoint, and the resumed run moved them identically
    assert any(not torch.equal(first["model"][k], a["model"][k]) for k in a["model"])
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    sa, sb = a["optimizer"]["state"], b["optimizer"]["state"]
    assert all(torch.equal(sa[i]["exp_avg_sq"], sb[i]["exp_avg_sq"]) for i in sa)
    assert torch.equal(a["torch_rng"], b["torch_rng"]) and a["numpy_rng"] == b["numpy_rng"]


@pytest.mark.parametrize("module", [pb, ppo_gru], ids=["ppo-belief", "ppo-gru"])
def test_a_moved_run_resumes_in_its_new_directory(tmp_path, module):
    import shutil

    flags = "--total-timesteps 64 --num-envs 2 --num-steps 16 --eval-every 0 --final-eval-episodes 1"
    flags += " --num-minibatches 2 --checkpoint-every 1 --stop-after-updates 1 --no-progress"
    module.main([*flags.split(), "--output-dir", str(tmp_path / "old")])
    shutil.move(tmp_path / "old", tmp_path / "new")
    module.main(["--resume", str(tmp_path / "new" / "checkpoint.pt"), "--no-progress"])
    assert not (tmp_path / "old").exists()
    ckpt = torch.load(tmp_path / "new" / "checkpoint.pt", weights_only=True)
    assert ckpt["update"] == 2 and (tmp_path / "new" / "policy" / "config.json").exists()


def test_resume_refuses_another_agents_checkpoint(tmp_path):
    flags = "--total-timesteps 32 --num-envs 2 --num-steps 16 --eval-every 0 --final-eval-episodes 1 --no-progress"
    pb.main([*flags.split(), "--output-dir", str(tmp_path / "a")])
    with pytest.raises(ValueError, match="ppo-belief checkpoint, not ppo-gru"):
        ppo_gru.main(["--resume", str(tmp_path / "a" / "checkpoint.pt")])


# -- GAE: truncation bootstraps, termination does not, the autoreset step carries nothing -----------


def test_gae_bootstraps_truncation_and_masks_the_autoreset_step():
    g, lam = 0.9, 0.8
    # one env, steps: 0 (live), 1 (live, done), 2 (autoreset step: no transition), 3 (new episode, live)
    rewards = torch.tensor([[0.0], [1.0], [0.0], [0.5]])
    values = torch.tensor([[0.2], [0.4], [0.7], [0.3]])  # V(o_2) is the final observation's value
    next_value = torch.tensor([0.6])
    valid = torch.tensor([[True], [True], [False], [True]])
    zero = torch.zeros(4, 1)
    done_at_1 = torch.tensor([[0.0], [1.0], [0.0], [0.0]])
    adv_trunc, ret_trunc = pb.compute_gae(rewards, values, next_value, zero, done_at_1, valid, g, lam)
    adv_term, _ = pb.compute_gae(rewards, values, next_value, done_at_1, zero, valid, g, lam)
    d3 = 0.5 + g * 0.6 - 0.3
    d1_trunc, d1_term = 1.0 + g * 0.7 - 0.4, 1.0 - 0.4
    expected_trunc = [0.0 + g * 0.4 - 0.2 + g * lam * d1_trunc, d1_trunc, 0.0, d3]
    expected_term = [0.0 + g * 0.4 - 0.2 + g * lam * d1_term, d1_term, 0.0, d3]
    assert adv_trunc[:, 0].tolist() == pytest.approx(expected_trunc, abs=1e-6)
    assert adv_term[:, 0].tolist() == pytest.approx(expected_term, abs=1e-6)
    assert torch.allclose(ret_trunc, adv_trunc + values)


def test_without_bootstrap_truncation_the_horizon_is_scored_like_a_termination():
    term = np.array([True, False, False, False])
    trunc = np.array([False, True, False, True])
    assert pb.scored_ends(term, trunc, True) == (term, trunc)
    t2, tr2 = pb.scored_ends(term, trunc, False)
    assert t2.tolist() == [True, True, False, True] and not tr2.any()
    # through GAE: a truncated last step then carries r - V(s), no gamma V(s') term
    rewards, values, valid = torch.zeros(1, 1), torch.tensor([[0.3]]), torch.ones(1, 1, dtype=torch.bool)
    as_float = lambda a: torch.as_tensor(a[None, :1], dtype=torch.float32)  # noqa: E731
    for boot, expected in ((True, 0.9 * 0.6 - 0.3), (False, -0.3)):
        t, tr = pb.scored_ends(np.array([False]), np.array([True]), boot)
        adv, _ = pb.compute_gae(
            rewards, values, torch.tensor([0.6]), as_float(t), as_float(tr), valid, 0.9, 0.95
        )
        assert adv.item() == pytest.approx(expected, abs=1e-6)
    assert not pb.Args().bootstrap_truncation  # the default: the horizon ends the return, as the paper's


# -- the PPO objective, sample by sample ------------------------------------------------------------


@pytest.mark.parametrize("norm_adv", [False, True])
@pytest.mark.parametrize("clip_vloss", [False, True])
def test_ppo_loss_matches_the_clipped_objective_written_sample_by_sample(norm_adv, clip_vloss):
    eps, c_ent, c_v = 0.2, 0.01, 0.5
    args = pb.Args(clip_coef=eps, ent_coef=c_ent, vf_coef=c_v, norm_adv=norm_adv, clip_vloss=clip_vloss)
    # ratios inside and on both sides of the clip, with advantages of both signs; values moved inside
    # and beyond the value clip
    ratio = [1.0, 1.5, 0.6, 1.1, 0.5, 1.3]
    adv = [0.7, 1.2, -0.4, -2.0, 0.9, -0.3]
    old_lp = [-1.2, -0.3, -2.0, -0.7, -1.0, -1.6]
    new_v, old_v, ret = (
        [0.5, 1.0, -0.2, 0.3, 0.0, 0.8],
        [0.4, 0.1, 0.3, 0.35, -0.5, 0.9],
        [1.0, 0.2, 0.1, 0.3, 0.4, 0.0],
    )
    ent = [1.3, 1.1, 0.9, 1.2, 1.0, 1.38]
    n = len(ratio)
    a = np.array(adv, np.float64)
    if norm_adv:
        a = (a - a.mean()) / (a.std(ddof=1) + 1e-8)
    pg = vf = 0.0
    for i in range(n):
        r = ratio[i]
        pg += max(-a[i] * r, -a[i] * min(max(r, 1 - eps), 1 + eps)) / n
        unclipped = (new_v[i] - ret[i]) ** 2
        moved = old_v[i] + min(max(new_v[i] - old_v[i], -eps), eps)
        vf += 0.5 * (max(unclipped, (moved - ret[i]) ** 2) if clip_vloss else unclipped) / n
    expected = pg - c_ent * np.mean(ent) + c_v * vf
    t = lambda x: torch.tensor(x, dtype=torch.float64)  # noqa: E731
    new_lp = t(old_lp) + torch.log(t(ratio))
    new_lp.requires_grad_(True)
    loss, terms = pb.ppo_loss(args, new_lp, t(ent), t(new_v), t(old_lp), t(adv), t(ret), t(old_v))
    assert loss.item() == pytest.approx(expected, abs=1e-12)
    assert terms.pg_loss.item() == pytest.approx(pg, abs=1e-12)
    assert terms.v_loss.item() == pytest.approx(vf, abs=1e-12)
    assert terms.clipfrac == pytest.approx(np.mean([abs(r - 1) > eps for r in ratio]))
    logr = np.log(ratio)
    assert terms.approx_kl.item() == pytest.approx(
        np.mean([(r - 1) - lr for r, lr in zip(ratio, logr, strict=True)]), abs=1e-12
    )
    assert terms.old_approx_kl.item() == pytest.approx(-logr.mean(), abs=1e-12)
    # the clipped side carries no policy gradient: a sample whose ratio is past the clip in the
    # direction its advantage pushes gets none
    loss.backward()
    grad = new_lp.grad.numpy()
    for i in range(n):
        pushed_past = (a[i] > 0 and ratio[i] > 1 + eps) or (a[i] < 0 and ratio[i] < 1 - eps)
        assert (grad[i] == 0.0) == pushed_past, i


def test_real_env_truncation_returns_the_final_observation_then_an_autoreset_step():
    """What the rollout's bootstrapping relies on: on the truncating step the env returns the episode's
    final observation (its value is the bootstrap), and the next step is a reset with reward 0."""
    env = envs.make_vec("TactileLocalization-v0", 2, filter="uniform", max_steps=2)
    obs, _ = env.reset(seed=0)
    for k in range(2):
        obs, r, term, trunc, info = env.step(np.array([0, 1]) if k == 0 else np.array([1, 0]))
    truncated = trunc & ~term
    assert truncated.any()
    i = int(np.flatnonzero(truncated)[0])
    assert obs["tactile"][i].any()  # the final observation carries the last move's readings
    obs, r, term, trunc, _ = env.step(np.array([2, 2]))
    assert r[i] == 0 and not term[i] and not trunc[i] and not obs["tactile"][i].any()


# -- GRU: hidden states reset exactly at episode starts --------------------------------------------


def test_gru_recur_resets_exactly_at_episode_starts():
    torch.manual_seed(0)
    model = ppo_gru.GRUAgent(1, 160, 4, hidden=16)
    T, B = 7, 2
    inputs = torch.randn(T * B, model.gru.input_size)
    starts = torch.zeros(T, B, dtype=torch.bool)
    starts[0] = True
    starts[3, 0] = starts[5, 1] = True
    h0 = torch.randn(1, B, 16)
    out, _ = model.recur(inputs, h0, starts.reshape(-1))
    out = out.reshape(T, B, 16)
    x = inputs.reshape(T, B, -1)
    for b, cuts in ((0, [0, 3, T]), (1, [0, 5, T])):
        for lo, hi in zip(cuts[:-1], cuts[1:], strict=True):
            ref, _ = model.gru(x[lo:hi, b : b + 1], torch.zeros(1, 1, 16))
            assert torch.allclose(out[lo:hi, b], ref[:, 0], atol=1e-6), (b, lo)


def test_gru_sequence_backward_matches_stepping_nn_gru_under_autograd():
    """The update's hand-written recurrence (``ResetGRUSequence``) against stepping ``nn.GRU`` one step at a
    time under autograd, in float64: the outputs and the gradients of the inputs, the initial hidden state
    and every GRU weight agree to rounding, with resets mid-sequence and a carried-in hidden state."""
    torch.manual_seed(3)
    model = ppo_gru.GRUAgent(1, 160, 4, hidden=6).double()
    T, B = 9, 3
    starts = torch.zeros(T, B, dtype=torch.bool)
    starts[2, 0] = starts[5, 0] = starts[0, 1] = starts[8, 2] = True  # row 2 carries h0 for 8 steps
    inputs = torch.randn(T * B, model.gru.input_size, dtype=torch.float64, requires_grad=True)
    h0 = torch.randn(1, B, 6, dtype=torch.float64, requires_grad=True)
    weights = [model.gru.weight_ih_l0, model.gru.weight_hh_l0, model.gru.bias_ih_l0, model.gru.bias_hh_l0]
    upstream = torch.randn(T * B, 6, dtype=torch.float64)

    def grads(out):
        return torch.autograd.grad((out * upstream).sum(), [inputs, h0, *weights])

    fused, last = model.recur(inputs, h0, starts.reshape(-1))
    hidden, steps = h0, []
    for x, s in zip(inputs.reshape(T, B, -1), starts, strict=True):
        hidden = hidden * (~s).double().view(1, -1, 1)
        o, hidden = model.gru(x[None], hidden)
        steps.append(o[0])
    stepped = torch.cat(steps)
    assert torch.allclose(fused, stepped, rtol=0, atol=1e-12)
    assert torch.allclose(last, hidden, rtol=0, atol=1e-12)
    for g_fused, g_ref in zip(grads(fused), grads(stepped), strict=True):
        assert torch.allclose(g_fused, g_ref, rtol=0, atol=1e-10)


def _tiny_gru_policy():
    torch.manual_seed(1)
    args = ppo_gru.Args(gru_hidden=8)
    config = ppo_gru.config_from_args(asdict(args))
    return ppo_gru.RecurrentPolicy(ppo_gru.build_agent(config), config, deterministic=True)


def test_gru_policy_resets_hidden_state_at_next_step_autoreset_episode_starts():
    """Batched through analysis.evaluate's loop under next-step autoreset, every episode's hidden states
    equal those of a fresh single-environment policy fed that episode alone."""
    from analysis.evaluate import evaluate

    env = envs.make_vec("TactileLocalization-v0", 2, filter="uniform", max_steps=3)
    policy = _tiny_gru_policy()
    log = []  # per act call: (obs, episode_start, hidden after)
    act = policy.act

    def recording_act(obs, episode_start=None):
        a = act(obs, episode_start=episode_start)
        log.append(({k: v.copy() for k, v in obs.items()}, np.array(episode_start), policy.hidden[0].clone()))
        return a

    policy.act = recording_act
    evaluate(policy, env, episodes=6, seed=11, progress=False)
    assert sum(s.sum() for _, s, _ in log) >= 6
    for obs, start, _ in log:  # an episode's first observation is the only one without readings
        assert start.tolist() == [not obs["tactile"][i].any() for i in range(2)]
    fresh = _tiny_gru_policy()
    checked = 0
    for i in range(2):
        episode_rows = []
        for obs, start, hidden in log:
            if start[i]:
                episode_rows = []
                fresh.reset(1)
            episode_rows.append(hidden[i])
            ref = None
            fresh_obs = {k: v[i : i + 1] for k, v in obs.items()}
            fresh.act(fresh_obs)
            ref = fresh.hidden[0, 0]
            assert torch.allclose(hidden[i], ref, atol=1e-6)
            checked += 1
    assert checked == 2 * len(log)


def test_gru_training_rollout_marks_episode_starts_exactly(tmp_path, monkeypatch):
    """In ppo_gru's rollout and its minibatch replay, ``episode_start`` is True exactly on an episode's first
    observation (the one after the autoreset step, the only one whose tactile readings are all zero)."""
    seen = []
    build = ppo_gru.build_agent

    def recording_build(config):
        model = build(config)
        forward = model.get_action_and_value

        def wrapped(images, tactile, prev_action, hidden, episode_start, action=None):
            seen.append((tactile.flatten(1).abs().sum(1) == 0, episode_start.clone(), prev_action.clone()))
            return forward(images, tactile, prev_action, hidden, episode_start, action)

        model.get_action_and_value = wrapped
        return model

    monkeypatch.setattr(ppo_gru, "build_agent", recording_build)
    flags = (
        "--total-timesteps 32 --num-envs 2 --num-minibatches 1 --num-steps 16 --max-steps 2 --eval-every 0 "
        "--final-eval-episodes 1 --update-epochs 1 --no-progress --env-filter uniform"
        " --update-shards 1"  # one replay of the whole minibatch; the shards' replays are test_shards.py's
    )
    ppo_gru.main([*flags.split(), "--output-dir", str(tmp_path / "g")])
    rollout, replay = seen[:16], seen[16]
    starts = torch.stack([s for _, s, _ in rollout])
    assert starts.sum() >= 6  # with a horizon of 2, several episodes begin in 16 steps
    for no_reading, start, prev in rollout:
        assert torch.equal(no_reading, start)
        assert torch.equal(prev == 4, start)  # "no previous action" exactly at a start
    assert torch.equal(replay[1], starts.reshape(-1))


# -- navigation goals ------------------------------------------------------------------------------


def test_navigation_goals_are_reachable_on_the_five_pixel_lattice_and_otherwise_uniform():
    """Every goal is within L1 <= 3 of a cell start + 5k inside the image (brute force over the lattice),
    and all 21 reachable residue pairs of (goal - start) mod 5 occur; the 4 unreachable ones never do."""
    env = envs.make_vec("TactileNavigation-v0", 8, filter="uniform")
    k = np.arange(-13, 14)
    offsets = 5 * np.stack(np.meshgrid(k, k, indexing="ij"), -1).reshape(-1, 2)
    residues = set()
    for r in range(25):
        _, info = env.reset(seed=1000 * r)
        for s, g in zip(info["pixel"], info["goal"], strict=True):
            cells = s + offsets
            cells = cells[((cells >= 0) & (cells < 64)).all(axis=1)]
            assert np.abs(cells - g).sum(axis=1).min() <= 3, (s, g)
            residues.add(tuple(((g - s) % 5).tolist()))
    unreachable = {(2, 2), (2, 3), (3, 2), (3, 3)}
    assert not residues & unreachable and len(residues) == 21


@pytest.mark.parametrize(
    "flag, value, message",
    [
        ("--checkpoint-every", "0", "--checkpoint-every"),
        ("--gamma", "1.5", "--gamma"),
        ("--num-envs", "0", "--num-envs"),
    ],
)
def test_impossible_settings_are_refused_before_training(flag, value, message, tmp_path):
    with pytest.raises(ValueError, match=message):
        pb.main([flag, value, "--output-dir", str(tmp_path / "x")])


@pytest.mark.parametrize("flag", ["--bench-encoders", "--belief-transform=log"])
def test_ppo_gru_has_no_flag_it_would_ignore(flag, capsys):
    """PPO-GRU has its own Args: PPO-Belief's encoder benchmark and belief transform are not its flags."""
    with pytest.raises(SystemExit) as exit_info:
        ppo_gru.main([flag])
    assert exit_info.value.code == 2
