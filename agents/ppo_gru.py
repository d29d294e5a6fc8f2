"""PPO-GRU: recurrent PPO over the depth image (+ goal) and the raw tactile readings; no belief.

    python agents/ppo_gru.py --task localization --total-timesteps 60000

The paper's recurrent baseline. The same image encoder as PPO-Belief (``--encoder``) encodes the depth
image (and, for navigation, the goal's one-hot image); its features are concatenated with the step's
tactile readings ``(5, tau, 2)`` (the last action's five pixel moves; squashed by
``sign(x) log(1 + |x|)``, since readings run from ~0 in free space to ~15 rad/s off an edge) and the
one-hot of the agent's previous action (none at an episode's start: without it the readings do not say
which way the hand moved, which the belief filter is told), and fed to a GRU whose output drives the
policy and value heads. The environment still runs the belief filter, because the localisation reward
and ``is_success`` are judged on its argmax, but the policy never sees the belief.

Recurrent PPO details:

* The GRU's hidden state is reset to zeros exactly at an episode's first observation. Under gymnasium's
  next-step autoreset a done step returns the final observation; the next step resets that
  sub-environment, ignores its action and returns the new episode's first observation. That autoreset
  step carries no transition (masked out of GAE and the losses, as in ``ppo_belief.py``), and the
  observation after it starts the new episode: ``episode_start`` is True there.
* A rollout keeps the hidden state it started with; each update replays whole sub-environments'
  sequences (minibatches of ``num_envs // num_minibatches`` environments x ``num_steps``) from it.
* Everything else is PPO-Belief's (``agents/ppo_belief.py`` explains it): GAE, the loss, the encoders
  and the input channels from ``agents/ppo_core.py``; the run's folder, logs, checkpoints, resume,
  export and the CPU speed settings ``--torch-threads``, ``--update-threads`` and ``--channels-last``
  (for the encoder) from ``agents/common.py``. The agents never import each other.
* ``--update-shards`` (``agents/shards.py``) splits each minibatch over threads as PPO-Belief does, but
  by whole sequences: each shard replays its own sub-environments from their initial hidden states. It is
  off (1) by default: with two sequences per minibatch, two shards trained slower than one (see
  ``Args.update_shards``); where the time goes was not measured.
"""

from __future__ import annotations

import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

if __package__ in (None, ""):  # run as `python agents/ppo_gru.py`: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.nn as nn  # noqa: E402

from agents import common  # noqa: E402
from agents.ppo_core import (  # noqa: E402
    ENCODERS,
    LossTerms,
    Rollout,
    TrainedPolicy,
    input_channels,
    layer_init,
    obs_to_tensor,
    sharded_minibatch_step,
)
from agents.shards import ShardedGradients  # noqa: E402
from tactile_bayes.cli import ArgumentError, call  # noqa: E402

AGENT_NAME = "ppo-gru"


@dataclass
class Args:
    task: Literal["localization", "navigation", "drawer"] = "localization"
    """which task: TactileLocalization-v0, TactileNavigation-v0 or DrawerOpening-v0 (five actions)"""
    scene: str = "uncluttered"
    """tabletop scene preset (uncluttered, cluttered, mesh); ignored by the drawer task"""
    seed: int = 1
    """seed of everything: network init, action sampling, minibatches, training and evaluation episodes"""
    total_timesteps: int = 120_000
    """environment steps to train for (agent actions summed over the sub-environments)"""
    num_envs: int = 8
    """parallel sub-environments of the vector env"""
    num_steps: int = 64
    """steps per sub-environment per rollout (a rollout is num_envs * num_steps steps)"""
    learning_rate: float = 2.5e-4
    """Adam learning rate at the start"""
    anneal_lr: bool = True
    """decay the learning rate linearly to 0 over the run"""
    gamma: float = 0.99
    """discount factor"""
    gae_lambda: float = 0.95
    """GAE lambda"""
    bootstrap_truncation: bool = False
    """bootstrap the value at the horizon, as an artificial cut (off, the default: the horizon ends the
    return, as ppo_belief.py explains)"""
    num_minibatches: int = 4
    """minibatches per epoch; each holds num_envs // num_minibatches whole environments' sequences"""
    update_epochs: int = 4
    """passes over each rollout"""
    norm_adv: bool = True
    """normalise advantages per minibatch"""
    clip_coef: float = 0.2
    """PPO clipping coefficient (policy ratio and value)"""
    clip_vloss: bool = True
    """clip the value loss around the rollout's values"""
    ent_coef: float = 0.01
    """entropy bonus coefficient"""
    vf_coef: float = 0.5
    """value loss coefficient"""
    max_grad_norm: float = 0.5
    """global gradient norm clip"""
    target_kl: float | None = None
    """stop an update's epochs early when the approximate KL exceeds this (None: never)"""
    encoder: Literal["nature", "impala", "nature-coord"] = "nature"
    """image encoder: the Nature-DQN CNN (fast on CPU), the paper's IMPALA CNN, or Nature with x/y planes"""
    gru_hidden: int = 256
    """GRU hidden units"""
    transition_noise: float = 0.0
    """probability that a pixel move goes in another direction than commanded"""
    observation_noise: float = 0.0
    """standard deviation of Gaussian noise on every tactile reading (rad/s)"""
    max_steps: int | None = None
    """episode horizon in actions (None: the task's, 32 on the tabletop and 16 for the drawer)"""
    env_filter: str | None = None
    """registered belief filter the environments run (None: envs' default)"""
    belief_boundary: Literal["stay", "exit"] = "stay"
    """the belief's rule for a move off the image: the filter's own (stay), or conditioned on staying (exit)"""
    start_margin: int | None = None
    """tabletop: start pixels at least this many pixels from every image edge (None: the env's, 16)"""
    device: str = "auto"
    """torch device for the network: auto (cuda if available, else cpu), cpu, cuda, cuda:1, ..."""
    torch_threads: int = 1
    """torch intra-op threads outside the PPO update (rollout forwards, evaluation)"""
    update_threads: int = 1
    """torch intra-op threads of each update shard, where no env runs (0: one per usable core)"""
    update_shards: int = 1
    """threads the PPO update's minibatches are split over, whole sequences each (``agents/shards.py``).
    1 by default: at 8 envs and 4 minibatches each shard replays one sequence, and 2 shards trained at
    0.83-0.97x the steps/s of 1 (measured side by side, quiet)"""
    channels_last: bool = True
    """keep the encoder's parameters in channels-last memory layout (as ppo_belief.py)"""
    output_dir: str | None = None
    """where logs, checkpoint and policy go (None: runs/<agent>-<task>-s<seed>-<time>)"""
    checkpoint_every: int = 50
    """updates between checkpoint boundaries (checkpoint written, training episodes reseeded)"""
    eval_every: int = 25
    """updates between evaluations on the separately seeded evaluation env (0: only at the end)"""
    eval_episodes: int = 64
    """episodes per periodic evaluation"""
    final_eval_episodes: int = 200
    """episodes of the final learned-vs-random comparison"""
    eval_seed: int | None = None
    """seed of the evaluation episodes (None: seed + 1_000_000, never used by training episodes' seeding)"""
    resume: str | None = None
    """continue from this checkpoint.pt with its Args (as ppo_belief.py); logs go on in its own directory"""
    progress: bool = True
    """show a tqdm progress bar"""
    stop_after_updates: int | None = None
    """end this session at the first checkpoint boundary after that many updates (continue with --resume)"""


# ---------------------------------------------------------------------------------------------------
# The network


def squash_tactile(tactile: torch.Tensor) -> torch.Tensor:
    """``(B, 5, tau, 2)`` rad/s -> ``(B, 5 * tau * 2)``, ``sign(x) log(1 + |x|)``."""
    x = torch.nan_to_num(tactile.float(), nan=0.0).flatten(1)
    return torch.sign(x) * torch.log1p(x.abs())


class ResetGRUSequence(torch.autograd.Function):
    """``nn.GRU``'s recurrence over ``T`` steps with hidden-state resets, forward and backward by hand.

    With ``gi_t = W_ih x_t + b_ih`` given (split into r, z, n parts like every ``3H`` vector below),
    ``h'_{t-1} = keep_t * h_{t-1}`` (``keep_t = 0`` where step ``t`` starts an episode) and
    ``gh_t = W_hh h'_{t-1} + b_hh``::

        r_t = sigmoid(gi_r + gh_r)      z_t = sigmoid(gi_z + gh_z)
        n_t = tanh(gi_n + r_t * gh_n)   h_t = (1 - z_t) * n_t + z_t * h'_{t-1}

    ``forward(gi (T, B, 3H), h0 (B, H), keep (T, B, 1), W_hh (3H, H), b_hh (3H,)) -> h (T, B, H)``. The
    backward runs the same steps in reverse (back-propagation through time) and gets ``dW_hh`` and
    ``db_hh`` from all steps in one product. ``tests/test_agents.py`` checks outputs and gradients
    against stepping ``nn.GRU`` under autograd, in float64."""

    @staticmethod
    def forward(ctx, gi, h0, keep, w_hh, b_hh):
        steps, hid = gi.shape[0], h0.shape[1]
        prev = gi.new_empty((steps, *h0.shape))  # h'_{t-1}
        hs, r, z, n, gh_n = (torch.empty_like(prev) for _ in range(5))
        h = h0
        for t in range(steps):
            hp = torch.mul(h, keep[t], out=prev[t])
            gh = torch.addmm(b_hh, hp, w_hh.t())
            torch.sigmoid(gi[t, :, :hid] + gh[:, :hid], out=r[t])
            torch.sigmoid(gi[t, :, hid : 2 * hid] + gh[:, hid : 2 * hid], out=z[t])
            gh_n[t] = gh[:, 2 * hid :]
            torch.tanh(torch.addcmul(gi[t, :, 2 * hid :], r[t], gh_n[t]), out=n[t])
            h = torch.addcmul(n[t], z[t], hp - n[t], out=hs[t])
        ctx.save_for_backward(keep, w_hh, prev, r, z, n, gh_n)
        return hs

    @staticmethod
    def backward(ctx, d_hs):
        keep, w_hh, prev, r, z, n, gh_n = ctx.saved_tensors
        steps, batch, hid = prev.shape
        d_gi = d_hs.new_empty((steps, batch, 3 * hid))
        d_gh = torch.empty_like(d_gi)
        dh = torch.zeros_like(d_hs[0])
        for t in range(steps - 1, -1, -1):
            dh = dh + d_hs[t]
            d_an = dh * (1 - z[t]) * (1 - n[t] * n[t])  # through n_t's tanh
            d_gi[t, :, :hid] = d_gh[t, :, :hid] = d_an * gh_n[t] * r[t] * (1 - r[t])
            d_gi[t, :, hid : 2 * hid] = d_gh[t, :, hid : 2 * hid] = dh * (prev[t] - n[t]) * z[t] * (1 - z[t])
            d_gi[t, :, 2 * hid :] = d_an
            d_gh[t, :, 2 * hid :] = d_an * r[t]
            dh = (dh * z[t] + d_gh[t] @ w_hh) * keep[t]
        flat = d_gh.reshape(-1, 3 * hid)
        return d_gi, dh, None, flat.t() @ prev.reshape(-1, hid), flat.sum(0)


class GRUAgent(nn.Module):
    """Image encoder -> [features, tactile, previous action] -> GRU -> policy and value heads."""

    def __init__(
        self,
        in_channels: int,
        tactile_dim: int,
        num_actions: int,
        encoder: str = "nature",
        hidden: int = 256,
        image_size: int = 64,
    ):
        super().__init__()
        if encoder not in ENCODERS:
            raise ValueError(f"encoder: expected one of {sorted(ENCODERS)}, got {encoder!r}")
        self.num_actions = num_actions
        self.encoder, features = ENCODERS[encoder](in_channels, image_size)
        self.gru = nn.GRU(features + tactile_dim + num_actions + 1, hidden)
        for name, param in self.gru.named_parameters():
            if "bias" in name:
                nn.init.constant_(param, 0)
            elif "weight" in name:
                nn.init.orthogonal_(param, 1.0)
        self.actor = layer_init(nn.Linear(hidden, num_actions), std=0.01)
        self.critic = layer_init(nn.Linear(hidden, 1), std=1.0)

    def step_inputs(self, images, tactile, prev_action):
        """Per-step GRU inputs ``(N, D)``; ``prev_action`` is ``num_actions`` for "none"."""
        onehot = nn.functional.one_hot(prev_action, self.num_actions + 1).float()
        return torch.cat([self.encoder(images), squash_tactile(tactile), onehot], dim=1)

    def recur(self, inputs, hidden, episode_start):
        """``inputs`` (T * B, D) in time-major order, ``hidden`` (1, B, H), ``episode_start`` (T * B,):
        the hidden state is zeroed before every step that starts an episode. Returns (T * B, H), hidden.

        One step at a time (the rollout, evaluation) goes through ``nn.GRU``. A whole sequence under
        autograd (the update replaying a rollout) goes through :class:`ResetGRUSequence`, the same
        equations with the input projection done for all steps at once and a hand-written backward:
        stepping ``nn.GRU`` 64 times put ~130 autograd nodes per step into the update's backward pass."""
        batch = hidden.shape[1]
        inputs = inputs.reshape((-1, batch, inputs.shape[-1]))
        keep = 1.0 - episode_start.reshape((-1, batch, 1)).to(hidden.dtype)
        if inputs.shape[0] > 1 and torch.is_grad_enabled():
            g = self.gru
            gi = torch.addmm(g.bias_ih_l0, inputs.flatten(0, 1), g.weight_ih_l0.t()).view(
                *inputs.shape[:2], -1
            )
            out = ResetGRUSequence.apply(gi, hidden[0], keep, g.weight_hh_l0, g.bias_hh_l0)
            return torch.flatten(out, 0, 1), out[-1:]
        outs = []
        for x, k in zip(inputs, keep, strict=True):
            hidden = hidden * k.view(1, -1, 1)
            out, hidden = self.gru(x.unsqueeze(0), hidden)
            outs.append(out)
        return torch.flatten(torch.cat(outs), 0, 1), hidden

    def get_value(self, images, tactile, prev_action, hidden, episode_start):
        out, _ = self.recur(self.step_inputs(images, tactile, prev_action), hidden, episode_start)
        return self.critic(out).squeeze(-1)

    def get_action_and_value(self, images, tactile, prev_action, hidden, episode_start, action=None):
        out, hidden = self.recur(self.step_inputs(images, tactile, prev_action), hidden, episode_start)
        logits = self.actor(out)
        dist = torch.distributions.Categorical(logits=logits, validate_args=False)  # as in ppo_belief
        if action is None:
            action = torch.multinomial(dist.probs, 1).squeeze(-1)
        return action, dist.log_prob(action), dist.entropy(), self.critic(out).squeeze(-1), hidden


def sequence_parts(shards: ShardedGradients, valid: torch.Tensor) -> list[tuple[slice, torch.Tensor]]:
    """A minibatch of whole sequences, ``valid`` ``(T, E)``, cut for ``shards``: ``[(group, index), ...]``,
    one per shard with a valid step, where ``group`` slices the ``E`` sequences and ``index`` holds the
    positions of its sequences' valid steps among the minibatch's valid steps in time-major order (the
    order of the minibatch's losses)."""
    steps, envs = valid.shape
    seq = torch.arange(envs, device=valid.device).repeat(steps)[valid.reshape(-1)]
    parts = [(g, ((seq >= g.start) & (seq < g.stop)).nonzero().squeeze(-1)) for g in shards.split(envs)]
    return [(g, i) for g, i in parts if len(i)]


def config_from_args(args: dict, agent: str = AGENT_NAME) -> dict:
    """The policy config of a training checkpoint's Args."""
    a = Args(**{k: v for k, v in args.items() if k not in common.REMOVED_FIELDS})
    num_actions = common.NUM_ACTIONS[a.task]
    config = common.policy_config(a, num_actions, input_channels(a.task, use_belief=False), "none", agent)
    config.update({"gru_hidden": a.gru_hidden, "tactile_shape": [5, 16, 2]})
    return config


def build_agent(config: dict) -> GRUAgent:
    c, tactile_dim = config, int(np.prod(config["tactile_shape"]))
    return GRUAgent(
        len(c["channels"]), tactile_dim, c["num_actions"], c["encoder"], c["gru_hidden"], c["image_size"]
    )


class RecurrentPolicy(TrainedPolicy):
    """A trained PPO-GRU network as a policy: ``reset(num_envs)``, ``act(obs, episode_start=None)``.

    Keeps each sub-environment's hidden state and previous action; ``episode_start`` (bool per
    sub-environment) zeroes them where an episode begins (``reset`` zeroes them all: call it, or pass
    ``episode_start``, at every new episode of a single environment). Samples actions by default."""

    recurrent = True

    def __init__(self, model: GRUAgent, config: dict, **kwargs):
        super().__init__(model, config, **kwargs)
        self.reset(1)

    def reset(self, num_envs: int = 1, seed: int | None = None) -> None:
        self.num_envs = int(num_envs)
        self.hidden = torch.zeros((1, self.num_envs, self.config["gru_hidden"]), device=self.device)
        self.prev_action = torch.full((self.num_envs,), self.config["num_actions"], device=self.device)
        self.fresh = torch.ones(self.num_envs, dtype=torch.bool, device=self.device)
        if seed is not None:
            self.generator.manual_seed(int(seed))

    @torch.no_grad()
    def act(self, obs: dict, episode_start=None):
        self.check_keys(obs, self.config["channels"] + ["tactile"])
        single = np.asarray(obs["depth"]).ndim == 2
        if single:
            obs = {k: np.asarray(v)[None] for k, v in obs.items()}
        n = len(obs["depth"])
        if n != self.num_envs:
            raise ValueError(f"act: got {n} observations after reset({self.num_envs}); call reset({n}) first")
        start = self.fresh.clone()
        if episode_start is not None:
            start |= torch.as_tensor(np.asarray(episode_start, bool).reshape(n), device=self.device)
        self.prev_action = torch.where(start, self.config["num_actions"], self.prev_action)
        images = obs_to_tensor(obs, self.config["channels"], "max", self.device)
        tactile = torch.as_tensor(np.asarray(obs["tactile"]), dtype=torch.float32, device=self.device)
        inputs = self.model.step_inputs(images, tactile, self.prev_action.long())
        out, self.hidden = self.model.recur(inputs, self.hidden, start)
        self.prev_action = a = self.choose(self.model.actor(out))
        self.fresh[:] = False
        a = a.cpu().numpy().astype(np.int64)
        return int(a[0]) if single else a


# ---------------------------------------------------------------------------------------------------
# Training


def train(args: Args) -> dict:
    """Train (or resume) one PPO-GRU run; returns a summary dict. The caller's torch thread count and
    deterministic-algorithms mode are restored on return."""
    with common.restored_torch_settings():
        args, ckpt = common.session_args(args, AGENT_NAME)
        if args.num_envs % args.num_minibatches != 0:
            raise ArgumentError(
                f"--num-envs ({args.num_envs}) must be a multiple of --num-minibatches ({args.num_minibatches}): "
                "a minibatch holds whole environments' sequences"
            )
        T, B = args.num_steps, args.num_envs
        num_updates = max(1, args.total_timesteps // (T * B))
        device, update_threads = common.set_torch_threads(args)

        train_env, eval_env = common.make_env(args, B), common.make_env(args, min(B, 8))
        num_actions = int(train_env.single_action_space.n)
        config = config_from_args(asdict(args))
        channels = config["channels"]
        tactile_shape = tuple(train_env.single_observation_space["tactile"].shape)
        config["tactile_shape"] = list(tactile_shape)
        config["update_threads_used"] = update_threads  # what --update-threads 0 meant on this machine

        model, optimizer, rng, run = common.training_state(
            args,
            AGENT_NAME,
            ckpt,
            lambda: build_agent(config),
            device,
            num_updates=num_updates,
            batch_size=T * B,
        )

        def make_policy(seed):
            return RecurrentPolicy(model, config, device=device, seed=seed)

        shards = ShardedGradients(model, args.update_shards, update_threads)

        obs_buf = torch.zeros((T, B, len(channels), 64, 64), device=device)
        tac_buf = torch.zeros((T, B, *tactile_shape), device=device)
        prev_buf = torch.zeros((T, B), dtype=torch.long, device=device)
        start_buf = torch.zeros((T, B), dtype=torch.bool, device=device)
        buf, obs_np = Rollout(T, B, device), None

        for update in range(run.start_update, num_updates + 1):
            if (update - 1) % args.checkpoint_every == 0 or obs_np is None:
                # a checkpoint boundary: training episodes restart from (seed, update), the GRU from zeros
                obs_np, _ = train_env.reset(seed=common.episode_seed(args.seed, update))
                buf.restart()
                hidden = torch.zeros((1, B, args.gru_hidden), device=device)
                prev_action = torch.full((B,), num_actions, dtype=torch.long, device=device)
                episode_start = torch.ones(B, dtype=torch.bool, device=device)
            if args.anneal_lr:
                optimizer.param_groups[0]["lr"] = (1.0 - (update - 1.0) / num_updates) * args.learning_rate
            initial_hidden = hidden.clone()

            # the rollout: T steps of every sub-environment, the hidden state carried along
            for t in range(T):
                images = obs_to_tensor(obs_np, channels, "max", device)
                tactile = torch.as_tensor(obs_np["tactile"], dtype=torch.float32, device=device)
                prev_action = torch.where(episode_start, num_actions, prev_action)
                obs_buf[t], tac_buf[t], prev_buf[t], start_buf[t] = (
                    images,
                    tactile,
                    prev_action,
                    episode_start,
                )
                with torch.inference_mode():
                    action, logprob, _, value, hidden = model.get_action_and_value(
                        images, tactile, prev_action, hidden, episode_start
                    )
                buf.actions[t], buf.logprobs[t], buf.values[t] = action, logprob, value
                obs_np, r, term, trunc, info = train_env.step(action.cpu().numpy())
                live, done = buf.store(t, r, term, trunc, args.bootstrap_truncation)
                run.global_step, run.steps = run.global_step + int(live.sum()), run.steps + B
                run.episode_ends(done, info, buf.ep_ret, buf.ep_len)
                # the observation after an autoreset step is the first of a new episode
                episode_start = torch.as_tensor(buf.pending, device=device)
                prev_action, buf.pending = action, done

            # GAE
            with torch.inference_mode():
                images = obs_to_tensor(obs_np, channels, "max", device)
                tactile = torch.as_tensor(obs_np["tactile"], dtype=torch.float32, device=device)
                nxt_prev = torch.where(episode_start, num_actions, prev_action)
                next_value = model.get_value(images, tactile, nxt_prev, hidden, episode_start)
            advantages, returns = buf.gae(next_value, args.gamma, args.gae_lambda)

            # the PPO update: minibatches of whole environments' sequences, replayed from initial_hidden
            envs_per_mb = B // args.num_minibatches
            clipfracs, loss_terms = [], LossTerms.zeros()
            torch.set_num_threads(update_threads)  # no env runs during the update: it may have the cores
            for _epoch in range(args.update_epochs):
                env_order = rng.permutation(B)
                for k in range(args.num_minibatches):
                    mb_envs = torch.as_tensor(
                        env_order[k * envs_per_mb : (k + 1) * envs_per_mb], device=device
                    )
                    m = buf.valid[:, mb_envs].reshape(-1)
                    if not m.any():
                        continue

                    # one shard's part, on its thread: a group of whole sequences
                    def forward(net, group, envs=mb_envs, h0=initial_hidden):
                        e = envs[group]
                        _, newlogprob, entropy, newvalue, _ = net.get_action_and_value(
                            obs_buf[:, e].reshape((-1, len(channels), 64, 64)),
                            tac_buf[:, e].reshape((-1, *tactile_shape)),
                            prev_buf[:, e].reshape(-1),
                            h0[:, e],
                            start_buf[:, e].reshape(-1),
                            buf.actions[:, e].reshape(-1),
                        )
                        keep = buf.valid[:, e].reshape(-1)  # (T, B) buffers -> the group's valid steps
                        return newlogprob[keep], entropy[keep], newvalue[keep]

                    old_logp, adv, ret, old_val = (
                        x[:, mb_envs].reshape(-1)[m] for x in (buf.logprobs, advantages, returns, buf.values)
                    )
                    parts = sequence_parts(shards, buf.valid[:, mb_envs])
                    loss_terms = sharded_minibatch_step(args, shards, optimizer, clipfracs, forward, old_logp,
                                                        adv, ret, old_val, parts=parts)  # fmt: skip
                if args.target_kl is not None and loss_terms.approx_kl > args.target_kl:
                    break
            torch.set_num_threads(args.torch_threads)

            run.log_update(optimizer, loss_terms, clipfracs)
            run.maybe_evaluate(update, model, make_policy, eval_env)
            if run.boundary(update, model, optimizer, rng, config, update_threads):
                shards.close()
                return run.stop(update, train_env, eval_env)
        shards.close()
        return run.finish(model, config, make_policy, train_env, eval_env)


def main(argv: list[str] | None = None) -> dict | None:
    import tyro

    args = tyro.cli(Args, args=argv, description=__doc__.split("\n\n")[0])
    return train(args)


if __name__ == "__main__":
    call(main, None, prog="python agents/ppo_gru.py")  # a user's mistake: one line and exit status 2
