"""PPO-Belief: PPO over the depth image and the Bayes filter's belief (the paper's agent), in one file.

    python agents/ppo_belief.py --task localization --total-timesteps 60000
    python agents/ppo_belief.py --resume runs/<run>/checkpoint.pt          # continue a stopped run
    tensorboard --logdir runs

Read top to bottom: ``Args``; the network; :func:`train`, whose loop is the rollout with gymnasium's
next-step autoreset, GAE and the PPO update. The input channels, the encoders, GAE and the loss are in
``agents/ppo_core.py`` (shared with PPO-GRU); the run's folder, logs, checkpoints and exported policy in
``agents/common.py``.

Input and network. The depth image, the belief (rescaled per image: ``--belief-transform``, see
``ppo_core``) and, for navigation, the goal's one-hot image, stacked. Policy and value share one encoder
(the paper's choice) with two linear heads: the Nature-DQN CNN by default, or ``--encoder impala``, the
paper's IMPALA CNN, which on this project's 2-core machine does about 11x fewer forward+backward samples
per second (``--bench-encoders`` measures both; BENCHMARKS.md has the numbers).

PPO. GAE(lambda), per-minibatch advantage normalisation, clipped policy and value losses, entropy
bonus, orthogonal initialisation, linear learning-rate annealing, global gradient-norm clipping, and
the approximate KL logged per update (and optionally used for early stopping, ``--target-kl``).

Episode ends. ``terminated`` (success, or the gripper left the image) ends the return. The horizon (32
steps, 16 for the drawer) ends it too by default: the paper's episode "is terminated if ... the maximum
time limit is reached", and its success is judged within it, so a time-out is a failure, not a cut. With
the horizon bootstrapped (``--bootstrap-truncation``, the common reading of a time limit, and the setting
of every run whose config records it true or not at all) the critic values a time-out at gamma V(s_T),
as much as a late success: at the tabletop default its explained variance of the task's return was 0.03
(``analysis.value_check``), and navigation stayed near Random-Belief for 650k steps. (A simulator error's
truncation is scored the same way.) The step *after* a done resets the
sub-environment and ignores its action (reward 0), so it carries no transition: it is masked out of GAE and
of every loss.

Belief boundary and start. ``--belief-boundary stay`` keeps the filter's own rule for a move off the
image (the probability stays on the edge: every shipped policy's setting); ``exit`` drops it, so the
belief is conditioned on the hand still being on the image. ``--start-margin k`` draws the start pixel
at least k pixels from every edge, the belief starting uniform over that square (None: the env's
default); leaving the image ends an episode, which caps how often any agent touches an object
(``analysis.blind_search``).

Speed on a CPU. The rollout's forwards run with ``--torch-threads`` (1: the env's MuJoCo threads need
the other cores). The update splits every minibatch over ``--update-shards`` threads (2), each running
the network on its share with ``--update-threads`` torch threads (1), and sums the gradients in a fixed
order (``agents/shards.py``): on 2 cores 1.5-1.9x faster than one thread when the machine is quiet, no
slower when it is busy (torch's own 2 intra-op threads were 2-2.6x slower than 1 there, spin-waiting),
and the same bits for the same shard count whatever the load. ``--update-shards 1`` is the one-thread
update of runs before the option (a checkpoint without it resumes so). ``--channels-last`` keeps the
CNN's parameters and stored images channels-last: the same network, about a fifth less CPU time per
update, other rounding (so it is recorded; a checkpoint from before it existed resumes in the default
layout).

Reproducibility. ``--seed`` fixes everything on CPU (deterministic algorithms; the thread counts and
the layout are recorded with the run). Training episodes are seeded from ``(seed, update)`` at every
checkpoint boundary (every ``--checkpoint-every`` updates, whether or not a checkpoint is written
there), so ``--resume`` restores model, optimiser, step counters and RNG states and continues the same
curve bit for bit; episodes still running at a boundary are cut there (their last step is
bootstrapped, like a rollout's end). ``--resume`` takes the checkpoint's Args but for ``--device``,
``--torch-threads``, ``--update-threads``, ``--progress``, ``--stop-after-updates`` and (without
learning-rate annealing) ``--total-timesteps``.

Artefacts (atomic): ``checkpoint.pt`` (``torch.load(..., weights_only=True)``), TensorBoard events, and
``policy/config.json`` + ``policy/model.safetensors`` (never pickled; the config holds the weights'
SHA-256, the training steps, wall time and SPS), loadable with ``agents.evaluation.load_policy(path)``.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

if __package__ in (None, ""):  # run as `python agents/ppo_belief.py`: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.nn as nn  # noqa: E402

from agents import common  # noqa: E402
from agents.ppo_core import (  # noqa: E402, F401  (compute_gae, scored_ends, ppo_loss: importable from here)
    ENCODERS,
    LossTerms,
    Rollout,
    TrainedPolicy,
    compute_gae,
    gradient_step,
    input_channels,
    layer_init,
    obs_to_tensor,
    ppo_loss,
    scored_ends,
    sharded_minibatch_step,
)
from agents.shards import ShardedGradients  # noqa: E402
from tactile_bayes.cli import call  # noqa: E402

AGENT_NAME = "ppo-belief"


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
    return, as the paper's episodes end there; see above)"""
    num_minibatches: int = 4
    """minibatches per epoch"""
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
    belief_transform: Literal["max", "log"] = "max"
    """how the belief is scaled for the CNN: divided by its maximum, or clipped log relative to the maximum"""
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
    known_start: bool = False
    """diagnostic, not the paper's task: the belief starts on the true pixel (with --env-filter uniform and
    no transition noise, the belief is the true position's one-hot: the fully observed control)"""
    device: str = "auto"
    """torch device for the network: auto (cuda if available, else cpu), cpu, cuda, cuda:1, ..."""
    torch_threads: int = 1
    """torch intra-op threads outside the PPO update (rollout forwards, evaluation)"""
    update_threads: int = 1
    """torch intra-op threads of each update shard (0: one per usable core)"""
    update_shards: int = 2
    """threads the PPO update's minibatches are split over (``agents/shards.py``; 1: one thread, the
    numerics of runs before this option)"""
    channels_last: bool = True
    """keep the CNN's parameters and the stored rollout images in channels-last memory layout"""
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
    """continue from this checkpoint.pt with its Args (see above); logs go on in its own directory"""
    progress: bool = True
    """show a tqdm progress bar"""
    stop_after_updates: int | None = None
    """end this session at the first checkpoint boundary after that many updates (continue with --resume)"""
    bench_encoders: bool = False
    """only measure the encoders' forward+backward samples/s side by side and exit"""


class Agent(nn.Module):
    """Shared encoder, a policy head (orthogonal init, gain 0.01) and a value head (gain 1)."""

    def __init__(self, in_channels: int, num_actions: int, encoder: str = "nature", image_size: int = 64):
        super().__init__()
        if encoder not in ENCODERS:
            raise ValueError(f"encoder: expected one of {sorted(ENCODERS)}, got {encoder!r}")
        self.encoder, features = ENCODERS[encoder](in_channels, image_size)
        self.actor = layer_init(nn.Linear(features, num_actions), std=0.01)
        self.critic = layer_init(nn.Linear(features, 1), std=1.0)

    def get_value(self, x):
        return self.critic(self.encoder(x)).squeeze(-1)

    def get_action_and_value(self, x, action=None, generator: torch.Generator | None = None):
        hidden = self.encoder(x)
        logits = self.actor(hidden)
        # logits from a linear layer are valid by construction: checking them is overhead in the rollout's loop
        dist = torch.distributions.Categorical(logits=logits, validate_args=False)
        if action is None:
            action = torch.multinomial(dist.probs, 1, generator=generator).squeeze(-1)
        return action, dist.log_prob(action), dist.entropy(), self.critic(hidden).squeeze(-1)


def config_from_args(args: dict, agent: str = AGENT_NAME) -> dict:
    """The policy config of a training checkpoint's Args (to load a ``checkpoint.pt`` as a policy)."""
    a = Args(**args)
    transform = "argmax" if agent == "ppo-predict" else a.belief_transform
    num_actions = common.NUM_ACTIONS[a.task]
    return common.policy_config(a, num_actions, input_channels(a.task), transform, agent)


def build_agent(config: dict) -> Agent:
    return Agent(len(config["channels"]), config["num_actions"], config["encoder"], config["image_size"])


class FeedForwardPolicy(TrainedPolicy):
    """A trained PPO-Belief / PPO-Predict network as a policy: ``reset(num_envs)``, ``act(obs)``.

    ``act`` takes a batched observation dict (``envs.make_vec``) or a single one (``gym.make``) and
    returns actions (an array, or an int for a single observation). ``deterministic=False`` (default)
    samples from the policy with its own seeded generator; ``True`` takes the argmax."""

    recurrent = False
    num_envs = None

    def reset(self, num_envs: int = 1, seed: int | None = None) -> None:
        self.num_envs = int(num_envs)
        if seed is not None:
            self.generator.manual_seed(int(seed))

    @torch.no_grad()
    def act(self, obs: dict, episode_start=None):
        self.check_keys(obs, self.config["channels"])
        single = np.asarray(obs["depth"]).ndim == 2
        size = self.config["image_size"]
        if np.asarray(obs["depth"]).shape[-2:] != (size, size):
            raise ValueError(
                f"act: expected {size}x{size} images, got depth of shape {np.asarray(obs['depth']).shape}"
            )
        if single:
            obs = {k: np.asarray(v)[None] for k, v in obs.items()}
        x = obs_to_tensor(obs, self.config["channels"], self.config["belief_transform"], self.device)
        a = self.choose(self.model.actor(self.model.encoder(x))).cpu().numpy().astype(np.int64)
        return int(a[0]) if single else a


def bench_encoders(args: Args, seconds: float = 3.0) -> dict[str, dict[str, float]]:
    """Forward (batch num_envs) and forward+backward+Adam (minibatch size) samples/s of each encoder,
    measured one after the other in this process on random inputs of the task's shape."""
    torch.set_num_threads(args.torch_threads)
    channels = len(input_channels(args.task))
    mb = args.num_envs * args.num_steps // args.num_minibatches
    out = {}
    for name in ENCODERS:
        torch.manual_seed(0)
        model = Agent(channels, 5, name)
        opt = torch.optim.Adam(model.parameters(), lr=1e-4)
        x, xb = torch.rand(mb, channels, 64, 64), torch.rand(args.num_envs, channels, 64, 64)
        rates = {}
        for kind, batch in (("forward", xb), ("forward_backward", x)):
            n, t0 = 0, time.perf_counter()
            while time.perf_counter() - t0 < seconds:
                if kind == "forward":
                    with torch.no_grad():
                        model.get_action_and_value(batch)
                else:
                    _, logp, ent, v = model.get_action_and_value(batch)
                    opt.zero_grad()
                    (logp + ent + v).mean().backward()
                    opt.step()
                n += len(batch)
            rates[kind] = n / (time.perf_counter() - t0)
        out[name] = rates
        print(
            f"{name:>7}: forward {rates['forward']:8.0f} samples/s   forward+backward {rates['forward_backward']:8.0f}"
        )
    return out


def train(args: Args, agent_name: str = AGENT_NAME, belief_transform: str | None = None, env_fn=None) -> dict:
    """Train (or resume) one PPO run; returns a summary dict. ``belief_transform`` overrides
    ``args.belief_transform`` (PPO-Predict passes "argmax"); ``env_fn(args, num_envs)`` replaces
    ``common.make_env`` (a vector env with the same observation keys and next-step autoreset). The caller's
    torch thread count and deterministic-algorithms mode are restored on return."""
    with common.restored_torch_settings():
        args, ckpt = common.session_args(args, agent_name)
        transform = belief_transform or args.belief_transform
        T, B = args.num_steps, args.num_envs
        num_updates = max(1, args.total_timesteps // (T * B))
        device, update_threads = common.set_torch_threads(args)

        env_fn = common.make_env if env_fn is None else env_fn
        train_env, eval_env = env_fn(args, B), env_fn(args, min(B, 8))
        num_actions = int(train_env.single_action_space.n)
        channels = input_channels(args.task, use_belief=True)
        config = common.policy_config(args, num_actions, channels, transform, agent_name)
        config["update_threads_used"] = update_threads  # what --update-threads 0 meant on this machine

        model, optimizer, rng, run = common.training_state(
            args,
            agent_name,
            ckpt,
            lambda: Agent(len(channels), num_actions, args.encoder),
            device,
            num_updates=num_updates,
            batch_size=T * B,
        )

        def make_policy(seed):
            return FeedForwardPolicy(model, config, device=device, seed=seed)

        shards = ShardedGradients(model, args.update_shards, update_threads)

        if args.channels_last:  # stored as the convs read them: no minibatch is reordered in the update
            obs_buf = torch.zeros((T, B, 64, 64, len(channels)), device=device).permute(0, 1, 4, 2, 3)
        else:
            obs_buf = torch.zeros((T, B, len(channels), 64, 64), device=device)
        buf, next_obs = Rollout(T, B, device), None

        for update in range(run.start_update, num_updates + 1):
            if (update - 1) % args.checkpoint_every == 0 or next_obs is None:
                # a checkpoint boundary: training episodes restart from (seed, update), so a resumed run
                # sees exactly the episodes an uninterrupted one does
                obs_np, _ = train_env.reset(seed=common.episode_seed(args.seed, update))
                next_obs = obs_to_tensor(obs_np, channels, transform, device)
                buf.restart()
            if args.anneal_lr:
                optimizer.param_groups[0]["lr"] = (1.0 - (update - 1.0) / num_updates) * args.learning_rate

            # the rollout: T steps of every sub-environment
            for t in range(T):
                obs_buf[t] = next_obs
                with torch.inference_mode():
                    action, logprob, _, value = model.get_action_and_value(next_obs)
                buf.actions[t], buf.logprobs[t], buf.values[t] = action, logprob, value
                obs_np, r, term, trunc, info = train_env.step(action.cpu().numpy())
                next_obs = obs_to_tensor(obs_np, channels, transform, device)
                live, buf.pending = buf.store(t, r, term, trunc, args.bootstrap_truncation)
                run.global_step, run.steps = run.global_step + int(live.sum()), run.steps + B
                run.episode_ends(buf.pending, info, buf.ep_ret, buf.ep_len)

            # GAE
            with torch.inference_mode():
                next_value = model.get_value(next_obs)
            advantages, returns = buf.gae(next_value, args.gamma, args.gae_lambda)

            # the PPO update: epochs of shuffled minibatches over the rollout's valid steps
            idx_valid = torch.flatten(buf.valid).nonzero().squeeze(-1).cpu().numpy()
            b_obs = obs_buf.reshape((-1, len(channels), 64, 64))
            b_logprobs, b_actions = buf.logprobs.reshape(-1), buf.actions.reshape(-1)
            b_adv, b_ret, b_val = advantages.reshape(-1), returns.reshape(-1), buf.values.reshape(-1)
            clipfracs, loss_terms = [], LossTerms.zeros()
            torch.set_num_threads(update_threads)  # no env runs during the update: it may have the cores
            for _epoch in range(args.update_epochs):
                order = rng.permutation(idx_valid)
                for mb in np.array_split(order, args.num_minibatches):
                    if len(mb) == 0:
                        continue
                    mb_t = torch.as_tensor(mb, device=device)

                    def forward(net, part, idx=mb_t, obs=b_obs, act=b_actions):  # on one shard's thread
                        return net.get_action_and_value(obs[idx[part]], act[idx[part]])[1:]

                    loss_terms = sharded_minibatch_step(args, shards, optimizer, clipfracs, forward, b_logprobs[mb_t],
                                                        b_adv[mb_t], b_ret[mb_t], b_val[mb_t])  # fmt: skip
                if args.target_kl is not None and loss_terms.approx_kl > args.target_kl:
                    break
            torch.set_num_threads(args.torch_threads)

            y_pred, y_true = b_val[idx_valid].cpu().numpy(), b_ret[idx_valid].cpu().numpy()
            var_y = np.var(y_true)
            explained_var = np.nan if var_y == 0 else 1 - np.var(y_true - y_pred) / var_y
            run.log_update(optimizer, loss_terms, clipfracs)
            run.writer.add_scalar("losses/explained_variance", explained_var, run.global_step)
            run.maybe_evaluate(update, model, make_policy, eval_env)
            if run.boundary(update, model, optimizer, rng, config, update_threads):
                shards.close()
                return run.stop(update, train_env, eval_env)
        shards.close()
        return run.finish(model, config, make_policy, train_env, eval_env)


def main(argv: list[str] | None = None) -> dict | None:
    import tyro

    args = tyro.cli(Args, args=argv, description=__doc__.split("\n\n")[0])
    if args.bench_encoders:
        bench_encoders(args)
        return None
    return train(args)


if __name__ == "__main__":
    call(main, None, prog="python agents/ppo_belief.py")  # a user's mistake: one line and exit status 2
