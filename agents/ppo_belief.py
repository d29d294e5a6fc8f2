"""PPO-Belief: PPO over the depth image and the Bayes filter's belief (the paper's agent), in one file.

    python agents/ppo_belief.py --task localization --total-timesteps 60000
    python agents/ppo_belief.py --resume runs/<run>/checkpoint.pt          # continue a stopped run
    tensorboard --logdir runs

Read top to bottom: ``Args``; environments (``envs.make_vec``); the policy's input; the network; the
rollout with gymnasium's next-step autoreset; GAE; the PPO update; checkpoints and the exported policy.

Input. The paper's stacked channels: the normalised depth image, the belief, and (navigation) the goal's
one-hot image, as one ``(C, 64, 64)`` tensor. A raw belief starts at 1/4096 per pixel, far below what
a CNN's first layer resolves next to a depth image in [0, 1], so it is rescaled per image:
``--belief-transform max`` (default) divides it by its maximum (the most likely pixel is 1, a uniform
belief is all ones); ``log`` maps ``log(b / max b)``, clipped at -20, linearly onto [0, 1], which also
shows how many orders of magnitude the unlikely pixels are down.

Network. Policy and value share one encoder (the paper's choice) with two linear heads. The default
encoder is the Nature-DQN CNN (32-64-64 filters, 512 features); ``--encoder impala`` is the IMPALA
CNN (16-32-32, two residual blocks per stage, 256 features) the paper used. On this project's 2-core
machine the IMPALA CNN does about 11x fewer forward+backward samples per second than the Nature CNN
(``--bench-encoders`` measures both side by side; BENCHMARKS.md has the numbers), which would cap PPO
well below the environment's speed.

PPO. GAE(lambda), per-minibatch advantage normalisation, clipped policy and value losses, entropy
bonus, orthogonal initialisation, linear learning-rate annealing, global gradient-norm clipping, and
the approximate KL logged per update (and optionally used for early stopping, ``--target-kl``).

Episode ends. ``terminated`` (success, or the gripper left the image) ends the return; ``truncated``
(the 32-step horizon, 16 for the drawer, or a simulator error) is by default not a failure: the last
reward is bootstrapped with the value of the final observation, which gymnasium's next-step autoreset
returns on the done step itself. ``--no-bootstrap-truncation`` scores the horizon as the task's end
instead (the paper's tasks fail there; REPRODUCTION.md has what each choice measured). The step
*after* a done resets the sub-environment and ignores its action (reward 0), so it carries no
transition: it is masked out of GAE and of every loss.

Speed on a CPU. The rollout's forwards run with ``--torch-threads`` (1: the env's MuJoCo threads need
the other cores), the update with ``--update-threads`` (1 by default; give it every core, ``0``, on an
idle machine, best with ``OMP_WAIT_POLICY=PASSIVE`` set before Python starts), and the CNN is kept
channels-last (``--channels-last``), which cuts the update's CPU time most. ``train`` gives the caller's
torch thread count and deterministic mode back when it returns.

Reproducibility. ``--seed`` fixes everything on CPU (deterministic algorithms; the thread counts and
the layout are recorded with the run). Training episodes are seeded from ``(seed, update)`` at every
checkpoint boundary (every ``--checkpoint-every`` updates, whether or not a checkpoint is written
there), so ``--resume`` restores model, optimiser, step counters and RNG states and continues the same
curve bit for bit; episodes still running at a boundary are cut there (their last step is
bootstrapped, like a rollout's end).

Artefacts (atomic: written to a temporary name, checked to load, then renamed): ``checkpoint.pt``
(``torch.load(..., weights_only=True)``), TensorBoard events, and at the end ``policy/config.json`` +
``policy/model.safetensors`` (never pickled; the config holds the weights' SHA-256, the training steps,
wall time and SPS), loadable with ``analysis.evaluate.load_policy(path)``.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import sys
import time
from collections import deque
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Literal

if __package__ in (None, ""):  # run as `python agents/ppo_belief.py`: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.nn as nn  # noqa: E402
from gymnasium.vector import AutoresetMode  # noqa: E402
from safetensors.torch import load as load_safetensors  # noqa: E402
from safetensors.torch import save as save_safetensors  # noqa: E402

import envs  # noqa: E402
from tactile_bayes.cli import ArgumentError, UserError, call  # noqa: E402

TASK_IDS = {
    "localization": "TactileLocalization-v0",
    "navigation": "TactileNavigation-v0",
    "drawer": "DrawerOpening-v0",
}
CHECKPOINT_FORMAT = "tactile-bayes-ppo-checkpoint-1"
POLICY_FORMAT = "tactile-bayes-policy-1"
LOG_FLOOR = 20.0  # the "log" transform's clip, in nats below the belief's maximum
AGENT_NAME = "ppo-belief"


@dataclass
class Args:
    task: Literal["localization", "navigation", "drawer"] = "localization"
    """which task: TactileLocalization-v0, TactileNavigation-v0 or DrawerOpening-v0 (five actions)"""
    scene: str = "uncluttered"
    """tabletop scene preset (uncluttered, cluttered, mesh); ignored by the drawer task"""
    seed: int = 1
    """seed of everything: network init, action sampling, minibatches, training and evaluation episodes"""
    total_timesteps: int = 60_000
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
    bootstrap_truncation: bool = True
    """bootstrap the value where an episode is truncated (the task's horizon, or a simulator error), as for
    an artificial time limit; ``--no-bootstrap-truncation`` scores the horizon as the episode's end, as
    OpenAI baselines' PPO2 does: the task has failed there, and a policy that does not see the step count
    is then not paid V(s) for merely staying on the image until the horizon"""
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
    encoder: Literal["nature", "impala"] = "nature"
    """image encoder: the Nature-DQN CNN (fast on CPU) or the paper's IMPALA CNN"""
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
    """the belief's rule for a pixel move off the image (envs' ``belief_boundary``): "stay" keeps the filter's
    own (the shipped filter keeps the probability on the edge, what every shipped policy was trained
    with); "exit" drops it, so the belief is conditioned on the hand still being on the image, as it is
    while the episode runs. Under "stay" the probability piles up on the border the hand walked towards,
    and the belief's maximum sits there in about half of a random walk's steps"""
    start_margin: int = 0
    """tabletop tasks: draw the start pixel at least this many pixels from every image edge, the belief
    starting uniform over that central square (envs' ``start_margin``; 0, anywhere on the image, is the
    paper's uniform prior and every shipped policy's setting). Leaving the image ends an episode, so
    how far a hand can move blind before it may leave caps how often any agent touches an object
    (``analysis.blind_search``)"""
    device: str = "auto"
    """torch device for the network: auto (cuda if available, else cpu), cpu, cuda, cuda:1, ..."""
    torch_threads: int = 1
    """torch intra-op threads outside the PPO update (rollout forwards, evaluation): 1 leaves the other
    cores to the MuJoCo rollout threads that run inside every env step"""
    update_threads: int = 1
    """torch intra-op threads during the PPO update, where no env runs (0: one per usable core). More
    than 1 pays on an otherwise idle machine; on a busy one, with OpenMP's default spin-waiting, each
    op waits for a descheduled thread (measured on the project's 2-core machine beside a training run:
    an update with 2 threads took about 5x as long as with 1; with OMP_WAIT_POLICY=PASSIVE in the
    environment, about as long). Restored to --torch-threads after each update and recorded in the
    checkpoint and the policy config. There, 1 and 2 threads gave bit-identical updates; other
    machines' kernels may split sums by thread count, so bit-exact resume is promised for the same
    value only"""
    channels_last: bool = True
    """keep the CNN's parameters and the stored rollout images in channels-last memory layout: the same
    network, about a fifth less CPU time per update on this project's CPU (the first conv's weight
    gradient is ~3x cheaper); rounding differs from the default layout, so it is recorded, and a
    checkpoint from before this field existed resumes in the default layout it was trained in"""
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
    """continue from this checkpoint.pt; its Args are used (only --device, --torch-threads,
    --update-threads, --progress and --total-timesteps may change, the last only if learning-rate
    annealing is off); logs, checkpoint and policy go on in the checkpoint's own directory"""
    progress: bool = True
    """show a tqdm progress bar"""
    stop_after_updates: int | None = None
    """end this session at the first checkpoint boundary after that many updates (continue with --resume)"""
    bench_encoders: bool = False
    """only measure the encoders' forward+backward samples/s side by side and exit"""


RESUME_OVERRIDABLE = (
    "device",
    "torch_threads",
    "update_threads",
    "progress",
    "resume",
    "stop_after_updates",
)
# what a checkpoint written before a field existed ran with (a resume continues the same numerics)
LEGACY_DEFAULTS = {"update_threads": 1, "channels_last": False, "bootstrap_truncation": True}


# ---------------------------------------------------------------------------------------------------
# Environments


def make_env(args: Args, num_envs: int) -> envs.TabletopVectorEnv:
    """The task's vector env with gymnasium's next-step autoreset (handled explicitly in the rollout)."""
    kwargs: dict = dict(
        transition_noise=args.transition_noise,
        observation_noise=args.observation_noise,
        autoreset_mode=AutoresetMode.NEXT_STEP,
    )
    if args.task != "drawer":
        kwargs["scene"] = args.scene
    if args.max_steps is not None:
        kwargs["max_steps"] = args.max_steps
    if args.env_filter is not None:
        kwargs["filter"] = args.env_filter
    if args.belief_boundary != "stay":
        kwargs["belief_boundary"] = args.belief_boundary
    if args.start_margin:
        kwargs["start_margin"] = args.start_margin
    return envs.make_vec(TASK_IDS[args.task], num_envs, **kwargs)


def check_args(args: Args) -> None:
    """Clear errors for impossible settings, before any environment is built."""
    positive = (
        "total_timesteps",
        "num_envs",
        "num_steps",
        "num_minibatches",
        "update_epochs",
        "checkpoint_every",
        "eval_episodes",
        "final_eval_episodes",
        "torch_threads",
    )
    for name in positive:
        v = getattr(args, name)
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ArgumentError(f"--{name.replace('_', '-')}: expected an integer >= 1, got {v!r}")
    v = args.update_threads
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        raise ArgumentError(
            f"--update-threads: expected an integer >= 0 (0: one per usable core), got {args.update_threads!r}"
        )
    if args.eval_every < 0:
        raise ArgumentError(
            f"--eval-every: expected an integer >= 0 (0: only at the end), got {args.eval_every}"
        )
    for name in ("gamma", "gae_lambda"):
        if not 0.0 <= getattr(args, name) <= 1.0:
            raise ArgumentError(
                f"--{name.replace('_', '-')}: expected a value in [0, 1], got {getattr(args, name)}"
            )
    if not (args.learning_rate > 0 and args.clip_coef > 0 and args.max_grad_norm > 0):
        raise ArgumentError("--learning-rate, --clip-coef and --max-grad-norm must be > 0")
    if args.task not in TASK_IDS:
        raise ArgumentError(f"--task: expected one of {list(TASK_IDS)}, got {args.task!r}")
    margin = args.start_margin
    if isinstance(margin, bool) or not isinstance(margin, int) or not 0 <= margin <= 31:
        raise ArgumentError(f"--start-margin: expected an integer in [0, 31] (pixels from the edge), got {margin!r}")
    if margin and args.task == "drawer":
        raise ArgumentError("--start-margin: a tabletop setting; the drawer's start is set by its displacement")


def update_thread_count(args: Args) -> int:
    """``--update-threads`` as a number: 0 is one per CPU core this process may run on."""
    if args.update_threads > 0:
        return args.update_threads
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


@contextlib.contextmanager
def restored_torch_settings():
    """Give the caller back its torch thread count and deterministic-algorithms mode on the way out:
    training sets both, and both are process-wide, so a library call must not leave them changed."""
    threads = torch.get_num_threads()
    deterministic = torch.are_deterministic_algorithms_enabled()
    warn_only = torch.is_deterministic_algorithms_warn_only_enabled()
    try:
        yield
    finally:
        torch.set_num_threads(threads)
        torch.use_deterministic_algorithms(deterministic, warn_only=warn_only)


def episode_seed(seed: int, update: int) -> int:
    """The training episodes' seed at the checkpoint boundary before ``update`` (a 31-bit int)."""
    return int(np.random.SeedSequence([seed, update]).generate_state(1)[0] >> 1)


# ---------------------------------------------------------------------------------------------------
# The policy's input: stacked image channels


def belief_image(belief: torch.Tensor, transform: str) -> torch.Tensor:
    """``(B, H, W)`` belief -> ``(B, H, W)`` in [0, 1] (see the module docstring)."""
    b = torch.nan_to_num(belief.float(), nan=0.0).clamp_min(0.0)
    peak = b.amax(dim=(-2, -1), keepdim=True)
    if transform == "max":
        return b / peak.clamp_min(1e-30)
    if transform == "log":
        rel = torch.log(b.clamp_min(1e-30) / peak.clamp_min(1e-30)).clamp_min(-LOG_FLOOR)
        return (rel + LOG_FLOOR) / LOG_FLOOR
    if transform == "argmax":  # PPO-Predict: the one-hot image of the most likely pixel
        flat = b.flatten(1)
        onehot = torch.zeros_like(flat)
        onehot.scatter_(1, flat.argmax(dim=1, keepdim=True), 1.0)
        return onehot.view_as(b)
    raise ValueError(f"belief transform: expected 'max', 'log' or 'argmax', got {transform!r}")


def input_channels(task: str, use_belief: bool = True) -> list[str]:
    """The stacked channels' names, in order."""
    names = ["depth"] + (["belief"] if use_belief else [])
    return names + (["goal"] if task == "navigation" else [])


def obs_to_tensor(obs: dict, channels: list[str], transform: str, device) -> torch.Tensor:
    """A batched observation dict (numpy, ``(B, H, W)`` images) -> ``(B, C, H, W)`` float32 on ``device``."""
    planes = []
    for name in channels:
        x = torch.as_tensor(np.asarray(obs[name]), dtype=torch.float32, device=device)
        planes.append(belief_image(x, transform) if name == "belief" else x)
    return torch.stack(planes, dim=1)


# ---------------------------------------------------------------------------------------------------
# The network


def layer_init(layer: nn.Module, std: float = math.sqrt(2), bias: float = 0.0) -> nn.Module:
    nn.init.orthogonal_(layer.weight, std)
    nn.init.constant_(layer.bias, bias)
    return layer


class ResidualBlock(nn.Module):
    def __init__(self, channels: int):
        super().__init__()
        self.conv0 = layer_init(nn.Conv2d(channels, channels, 3, padding=1))
        self.conv1 = layer_init(nn.Conv2d(channels, channels, 3, padding=1))

    def forward(self, x):
        return x + self.conv1(torch.relu(self.conv0(torch.relu(x))))


def impala_cnn(in_channels: int, image_size: int) -> tuple[nn.Module, int]:
    layers: list[nn.Module] = []
    c, size = in_channels, image_size
    for depth in (16, 32, 32):
        layers += [layer_init(nn.Conv2d(c, depth, 3, padding=1)), nn.MaxPool2d(3, 2, padding=1)]
        layers += [ResidualBlock(depth), ResidualBlock(depth)]
        c, size = depth, (size + 1) // 2
    layers += [nn.Flatten(), nn.ReLU(), layer_init(nn.Linear(c * size * size, 256)), nn.ReLU()]
    return nn.Sequential(*layers), 256


def nature_cnn(in_channels: int, image_size: int) -> tuple[nn.Module, int]:
    size = ((image_size - 8) // 4 + 1 - 4) // 2 + 1 - 2
    net = nn.Sequential(
        layer_init(nn.Conv2d(in_channels, 32, 8, stride=4)),
        nn.ReLU(),
        layer_init(nn.Conv2d(32, 64, 4, stride=2)),
        nn.ReLU(),
        layer_init(nn.Conv2d(64, 64, 3, stride=1)),
        nn.ReLU(),
        nn.Flatten(),
        layer_init(nn.Linear(64 * size * size, 512)),
        nn.ReLU(),
    )
    return net, 512


ENCODERS = {"nature": nature_cnn, "impala": impala_cnn}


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


# ---------------------------------------------------------------------------------------------------
# GAE over a rollout with next-step autoreset


def scored_ends(terminated: np.ndarray, truncated: np.ndarray, bootstrap_truncation: bool):
    """``(terminated, truncated)`` as GAE scores them: unchanged, or, without ``bootstrap_truncation``,
    every truncation turned into a termination (its return ends there: no ``gamma V(s')`` term)."""
    if bootstrap_truncation:
        return terminated, truncated
    return terminated | truncated, np.zeros_like(truncated)


def compute_gae(rewards, values, next_value, terminated, truncated, valid, gamma, gae_lambda):
    """Advantages and returns of a ``(T, B)`` rollout.

    ``values[t]`` is V(obs_t); ``next_value`` is V(obs_T). ``valid[t]`` is False on the step after a
    done (the autoreset step: no transition). On a valid step, the next observation is ``obs_{t+1}`` (on
    a done step, the episode's final observation), so a truncated step bootstraps with ``V(obs_{t+1})``
    and a terminated one with 0; the chain of advantages stops at every done.
    """
    T = rewards.shape[0]
    advantages = torch.zeros_like(rewards)
    lastgaelam = torch.zeros_like(next_value)
    for t in reversed(range(T)):
        nextv = next_value if t == T - 1 else values[t + 1]
        nonterminal = 1.0 - terminated[t]
        delta = rewards[t] + gamma * nextv * nonterminal - values[t]
        cont = (1.0 - terminated[t]) * (1.0 - truncated[t])
        lastgaelam = torch.where(valid[t], delta + gamma * gae_lambda * cont * lastgaelam, 0.0)
        advantages[t] = lastgaelam
    return advantages, advantages + values


# ---------------------------------------------------------------------------------------------------
# The PPO objective, and the bookkeeping every PPO agent's loop shares


@dataclass
class LossTerms:
    """One minibatch's loss terms as logged (tensors, except the clip fraction)."""

    pg_loss: torch.Tensor
    v_loss: torch.Tensor
    entropy_loss: torch.Tensor
    approx_kl: torch.Tensor
    old_approx_kl: torch.Tensor
    clipfrac: float = 0.0

    @classmethod
    def zeros(cls) -> LossTerms:
        z = torch.zeros(())
        return cls(z, z, z, z, z)


def ppo_loss(args: Args, newlogprob, entropy, newvalue, old_logprob, advantages, returns, old_values):
    """``(loss, LossTerms)`` of one minibatch: the clipped surrogate, value and entropy terms.

    With ``r = exp(log pi(a|s) - log pi_old(a|s))`` and the (minibatch-normalised) advantages A:
    ``L = E[max(-A r, -A clip(r, 1 - eps, 1 + eps))] - c_ent E[H] + c_v L_V`` where
    ``L_V = 0.5 E[max((V - R)^2, (V_old + clip(V - V_old, -eps, eps) - R)^2)]`` (``--clip-vloss``) or
    ``0.5 E[(V - R)^2]``. The KL estimates are ``E[-log r]`` and ``E[(r - 1) - log r]``."""
    logratio = newlogprob - old_logprob
    ratio = logratio.exp()
    with torch.no_grad():
        old_approx_kl = (-logratio).mean()
        approx_kl = ((ratio - 1) - logratio).mean()
        clipfrac = ((ratio - 1.0).abs() > args.clip_coef).float().mean().item()
    if args.norm_adv and len(advantages) > 1:
        advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    pg_loss = torch.max(
        -advantages * ratio, -advantages * torch.clamp(ratio, 1 - args.clip_coef, 1 + args.clip_coef)
    ).mean()
    if args.clip_vloss:
        v_unclipped = (newvalue - returns) ** 2
        v_clipped = old_values + torch.clamp(newvalue - old_values, -args.clip_coef, args.clip_coef)
        v_loss = 0.5 * torch.max(v_unclipped, (v_clipped - returns) ** 2).mean()
    else:
        v_loss = 0.5 * ((newvalue - returns) ** 2).mean()
    entropy_loss = entropy.mean()
    loss = pg_loss - args.ent_coef * entropy_loss + args.vf_coef * v_loss
    return loss, LossTerms(pg_loss, v_loss, entropy_loss, approx_kl, old_approx_kl, clipfrac)


def gradient_step(model: nn.Module, optimizer: torch.optim.Optimizer, loss, max_grad_norm: float) -> None:
    """One optimiser step on ``loss`` with the gradients' global norm clipped to ``max_grad_norm``."""
    optimizer.zero_grad()
    loss.backward()
    nn.utils.clip_grad_norm_(model.parameters(), max_grad_norm)
    optimizer.step()


def run_output(args: Args, agent_name: str) -> tuple[Path, int]:
    """The run's folder (``args.output_dir``, by default a new one under ``runs/``, created) and the seed
    of its evaluation episodes."""
    if args.output_dir is None:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        args.output_dir = str(Path("runs") / f"{agent_name}-{args.task}-s{args.seed}-{stamp}")
    out_dir = Path(args.output_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    return out_dir, args.seed + 1_000_000 if args.eval_seed is None else args.eval_seed


def restore_training_state(ckpt: dict | None, model, optimizer, rng) -> tuple[int, int, float]:
    """Load a checkpoint's model, optimiser and RNG states; returns ``(first update, global step, wall
    time so far)`` (``(1, 0, 0.0)`` without a checkpoint)."""
    if ckpt is None:
        return 1, 0, 0.0
    model.load_state_dict(ckpt["model"])
    optimizer.load_state_dict(ckpt["optimizer"])
    torch.set_rng_state(ckpt["torch_rng"])
    rng.bit_generator.state = json.loads(ckpt["numpy_rng"])
    return int(ckpt["update"]) + 1, int(ckpt["global_step"]), float(ckpt["wall_time"])


def record_episode_ends(writer, recent: deque, done, info, ep_ret, ep_len, global_step: int) -> None:
    """Log the training episodes that ended on this step (``done``) and zero their running sums."""
    for i in np.flatnonzero(done):
        success = bool(info["is_success"][i])
        recent.append((ep_ret[i], ep_len[i], success))
        writer.add_scalar("charts/episodic_return", ep_ret[i], global_step)
        writer.add_scalar("charts/episodic_length", ep_len[i], global_step)
        writer.add_scalar("charts/success", float(success), global_step)
        ep_ret[i], ep_len[i] = 0.0, 0


def log_update(writer, optimizer, terms: LossTerms, clipfracs, sps: float, global_step: int) -> None:
    """The per-update scalars: learning rate, the last minibatch's losses and KL, the mean clip fraction, SPS."""
    writer.add_scalar("charts/learning_rate", optimizer.param_groups[0]["lr"], global_step)
    writer.add_scalar("losses/value_loss", terms.v_loss.item(), global_step)
    writer.add_scalar("losses/policy_loss", terms.pg_loss.item(), global_step)
    writer.add_scalar("losses/entropy", terms.entropy_loss.item(), global_step)
    writer.add_scalar("losses/old_approx_kl", terms.old_approx_kl.item(), global_step)
    writer.add_scalar("losses/approx_kl", terms.approx_kl.item(), global_step)
    writer.add_scalar("losses/clipfrac", float(np.mean(clipfracs)) if clipfracs else 0.0, global_step)
    writer.add_scalar("charts/SPS", sps, global_step)


def log_evaluation(writer, res: EvalResult, global_step: int) -> None:
    writer.add_scalar("eval/success", res.success_rate, global_step)
    writer.add_scalar("eval/episodic_return", res.mean_reward, global_step)
    writer.add_scalar("eval/episodic_length", res.mean_length, global_step)


def write_boundary(ckpt_path: Path, agent_name: str, args: Args, model, optimizer, rng, config: dict, *,
                   update: int, num_updates: int, global_step: int, wall: float,
                   update_threads: int) -> None:  # fmt: skip
    """At a checkpoint boundary: the full checkpoint, and (before the last update) a non-final exported
    policy, so that a run stopped for good still leaves a usable one."""
    save_checkpoint(
        ckpt_path,
        {
            "format": CHECKPOINT_FORMAT,
            "agent": agent_name,
            "args": asdict(args),
            "update": update,
            "global_step": global_step,
            "wall_time": wall,
            "model": model.state_dict(),
            "optimizer": optimizer.state_dict(),
            "torch_rng": torch.get_rng_state(),
            "numpy_rng": json.dumps(rng.bit_generator.state),
            "update_threads_used": update_threads,
        },
    )
    if update < num_updates:
        progress = {
            "final": False,
            "global_step": global_step,
            "update": update,
            "wall_time_s": round(wall, 1),
            "sps": round(global_step / max(wall, 1e-9), 1),
        }
        export_policy(model, {**config, **progress}, ckpt_path.parent / "policy")


def stop_run(bar, writer, train_env, eval_env, *, update: int, num_updates: int, global_step: int,
             ckpt_path: Path) -> dict:  # fmt: skip
    """Close a run stopped by ``--stop-after-updates`` and say how to continue it."""
    bar.close()
    writer.close()
    train_env.close()
    eval_env.close()
    print(f"stopped after update {update}/{num_updates}; continue with --resume {ckpt_path}")
    return {"global_step": global_step, "stopped_at_update": update, "checkpoint": str(ckpt_path)}


# ---------------------------------------------------------------------------------------------------
# Policy export (JSON config + safetensors, checksummed) and loading


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def atomic_write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def export_policy(model: nn.Module, config: dict, out_dir: str | os.PathLike) -> Path:
    """Write ``config.json`` + ``model.safetensors`` to ``out_dir``; returns the directory.

    The weights go first and the config (holding their SHA-256) last, so an interrupted export leaves
    either the old pair or a checksum mismatch, never a silently wrong policy."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    blob = save_safetensors(tensors)
    load_safetensors(blob)  # a blob that does not load is never written
    config = {**config, "format": POLICY_FORMAT, "weights": "model.safetensors", "sha256": sha256_bytes(blob)}
    atomic_write_bytes(out / "model.safetensors", blob)
    atomic_write_bytes(out / "config.json", (json.dumps(config, indent=2, sort_keys=True) + "\n").encode())
    return out


def read_policy_files(path: str | os.PathLike) -> tuple[dict, dict[str, torch.Tensor]]:
    """A policy directory (or its config.json) -> (config, state dict), the checksum verified."""
    p = Path(path)
    cfg_path = p / "config.json" if p.is_dir() else p
    if not cfg_path.is_file():
        raise FileNotFoundError(f"policy: no config.json at {cfg_path}")
    try:
        config = json.loads(cfg_path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"policy: {cfg_path} is not valid JSON ({err})") from None
    if not isinstance(config, dict) or config.get("format") != POLICY_FORMAT:
        raise ValueError(f"policy: {cfg_path} is not a {POLICY_FORMAT!r} config")
    weights = cfg_path.parent / config["weights"]
    if not weights.is_file():
        raise FileNotFoundError(f"policy: weights file {weights} (named in {cfg_path}) is missing")
    blob = weights.read_bytes()
    digest = sha256_bytes(blob)
    if digest != config["sha256"]:
        raise ValueError(
            f"policy: {weights} has SHA-256 {digest}, but {cfg_path} expects {config['sha256']}: the files "
            "do not belong together or one is corrupt"
        )
    return config, load_safetensors(blob)


def policy_config(args: Args, num_actions: int, channels: list[str], transform: str, agent: str) -> dict:
    return {
        "agent": agent,
        "task": args.task,
        "env_id": TASK_IDS[args.task],
        "encoder": args.encoder,
        "channels": channels,
        "belief_transform": transform,
        "num_actions": num_actions,
        "image_size": 64,
        "args": asdict(args),
    }


def config_from_args(args: dict, agent: str = AGENT_NAME) -> dict:
    """The policy config of a training checkpoint's Args (to load a ``checkpoint.pt`` as a policy)."""
    a = Args(**args)
    transform = "argmax" if agent == "ppo-predict" else a.belief_transform
    num_actions = 5 if a.task == "drawer" else 4
    return policy_config(a, num_actions, input_channels(a.task), transform, agent)


def build_agent(config: dict) -> Agent:
    return Agent(len(config["channels"]), config["num_actions"], config["encoder"], config["image_size"])


class FeedForwardPolicy:
    """A trained PPO-Belief / PPO-Predict network as a policy: ``reset(num_envs)``, ``act(obs)``.

    ``act`` takes a batched observation dict (``envs.make_vec``) or a single one (``gym.make``) and
    returns actions (an array, or an int for a single observation). ``deterministic=False`` (default)
    samples from the policy with its own seeded generator; ``True`` takes the argmax."""

    recurrent = False

    def __init__(self, model: Agent, config: dict, device="cpu", deterministic: bool = False, seed: int = 0):
        self.model = model.to(device).eval()
        self.config = config
        self.device = torch.device(device)
        self.deterministic = deterministic
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(int(seed))
        self.num_envs = None

    def reset(self, num_envs: int = 1, seed: int | None = None) -> None:
        self.num_envs = int(num_envs)
        if seed is not None:
            self.generator.manual_seed(int(seed))

    @torch.no_grad()
    def act(self, obs: dict, episode_start=None):
        missing = [c for c in self.config["channels"] if c not in obs]
        if missing:
            raise ValueError(
                f"act: the observation has no {missing} (keys {sorted(obs)}); this {self.config['agent']} "
                f"policy was trained on {self.config['task']} ({self.config['env_id']})"
            )
        single = np.asarray(obs["depth"]).ndim == 2
        size = self.config["image_size"]
        if np.asarray(obs["depth"]).shape[-2:] != (size, size):
            raise ValueError(
                f"act: expected {size}x{size} images, got depth of shape {np.asarray(obs['depth']).shape}"
            )
        if single:
            obs = {k: np.asarray(v)[None] for k, v in obs.items()}
        x = obs_to_tensor(obs, self.config["channels"], self.config["belief_transform"], self.device)
        logits = self.model.actor(self.model.encoder(x))
        if self.deterministic:
            a = logits.argmax(dim=-1)
        else:
            a = torch.multinomial(torch.softmax(logits, dim=-1), 1, generator=self.generator).squeeze(-1)
        a = a.cpu().numpy().astype(np.int64)
        return int(a[0]) if single else a


def load_feedforward(path, device="cpu", deterministic: bool = False, seed: int = 0) -> FeedForwardPolicy:
    config, state = read_policy_files(path)
    model = build_agent(config)
    model.load_state_dict(state, strict=True)
    return FeedForwardPolicy(model, config, device=device, deterministic=deterministic, seed=seed)


# ---------------------------------------------------------------------------------------------------
# Checkpoints


class CheckpointError(ValueError, UserError):
    """A ``--resume`` path that is missing, does not load, or belongs to another agent."""


def save_checkpoint(path: Path, payload: dict) -> None:
    """Atomic: a temporary file, loaded back (weights_only) before it replaces the old checkpoint."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    torch.save(payload, tmp)
    try:
        torch.load(tmp, weights_only=True)
    except Exception:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, path)


def load_checkpoint(path: str | os.PathLike) -> dict:
    """A training checkpoint (``weights_only``: tensors, numbers and strings, never arbitrary objects), or a
    :class:`CheckpointError` that says what is wrong with the file."""
    p = Path(path)
    if not p.is_file():
        raise CheckpointError(f"--resume: no checkpoint file at {p}")
    try:
        ckpt = torch.load(p, map_location="cpu", weights_only=True)
    # truncated, damaged or not a torch file: torch's own error comes from deep inside its unpickler
    except Exception as err:
        why = " ".join(str(err).split())  # torch's message spans lines; a user error is one
        why = why if len(why) <= 160 else why[:157] + "..."
        raise CheckpointError(
            f"--resume: {p} does not load as a torch checkpoint ({type(err).__name__}: {why}); expected the "
            "checkpoint.pt a training run writes"
        ) from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"--resume: {p} is not a {CHECKPOINT_FORMAT!r} checkpoint")
    return ckpt


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(name)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ArgumentError(
            f"--device {name}: CUDA is not available on this machine (use --device cpu or auto)"
        )
    return dev


def resumed_args(args: Args, ckpt: dict) -> Args:
    """The checkpoint's Args with the few fields a resume may change taken from the command line."""
    saved = Args(**{**LEGACY_DEFAULTS, **ckpt["args"]})
    for f in fields(Args):
        if f.name in RESUME_OVERRIDABLE:
            setattr(saved, f.name, getattr(args, f.name))
    if args.total_timesteps != saved.total_timesteps and not saved.anneal_lr:
        saved.total_timesteps = args.total_timesteps
    # the run's directory is where its checkpoint is now, so a run moved or cloned elsewhere continues there
    saved.output_dir = str(Path(args.resume).resolve().parent)
    return saved


# ---------------------------------------------------------------------------------------------------
# Evaluation on a separately seeded environment


def random_policy(num_actions: int, seed: int):
    """Uniformly random actions from a seeded generator (the Random-Belief baseline's actions)."""
    rng = np.random.default_rng(seed)

    def act(obs, episode_start=None):
        return rng.integers(0, num_actions, size=len(obs["depth"])).astype(np.int64)

    return act


@dataclass
class EvalResult:
    success_rate: float
    mean_reward: float
    mean_length: float
    episodes: int
    steps_per_s: float
    rewards: list = field(default_factory=list)


def run_episodes(act, vec_env, episodes: int, seed: int, progress=None) -> EvalResult:
    """Exactly ``episodes`` episodes on ``vec_env`` reset with ``seed``; sub-environment ``i`` plays
    ``episodes // n`` (+1 for the first ``episodes % n``), so the set of episodes depends only on the seed.

    ``act(obs, episode_start)`` returns ``(n,)`` actions; ``episode_start`` marks the sub-environments whose
    observation is an episode's first (recurrent policies reset their state there)."""
    n = vec_env.num_envs
    quota = np.array([episodes // n + (i < episodes % n) for i in range(n)])
    done_count = np.zeros(n, np.int64)
    ep_ret, ep_len = np.zeros(n), np.zeros(n, np.int64)
    rewards, lengths, successes = [], [], []
    obs, _ = vec_env.reset(seed=int(seed))
    start = np.ones(n, bool)  # the observation is an episode's first
    pending = np.zeros(n, bool)  # the next step is the autoreset step after a done (action ignored)
    t0, steps = time.perf_counter(), 0
    while (done_count < quota).any():
        actions = act(obs, start)
        obs, r, term, trunc, info = vec_env.step(np.asarray(actions, dtype=np.int64))
        live = ~pending
        steps += int((live & (done_count < quota)).sum())
        ep_ret += np.where(live, r, 0.0)
        ep_len += live
        done = (term | trunc) & live
        for i in np.flatnonzero(done):
            if done_count[i] < quota[i]:
                rewards.append(float(ep_ret[i]))
                lengths.append(int(ep_len[i]))
                successes.append(bool(info["is_success"][i]))
                done_count[i] += 1
                if progress is not None:
                    progress.update(1)
            ep_ret[i], ep_len[i] = 0.0, 0
        start, pending = pending, done
    dt = time.perf_counter() - t0
    return EvalResult(
        success_rate=float(np.mean(successes)),
        mean_reward=float(np.mean(rewards)),
        mean_length=float(np.mean(lengths)),
        episodes=len(rewards),
        steps_per_s=steps / max(dt, 1e-9),
        rewards=rewards,
    )


def evaluate_model(model, config, eval_env, episodes: int, seed: int, device) -> EvalResult:
    """The training network (sampled actions, its own generator) on ``episodes`` seeded eval episodes."""
    policy = FeedForwardPolicy(model, config, device=device, seed=seed)
    was_training = model.training
    with torch.random.fork_rng(devices=[]):  # the training RNG stream must not see evaluation
        result = run_episodes(policy.act, eval_env, episodes, seed)
    model.train(was_training)
    return result


# ---------------------------------------------------------------------------------------------------
# Training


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
        for kind in ("forward", "forward_backward"):
            n, t0 = 0, time.perf_counter()
            while time.perf_counter() - t0 < seconds:
                if kind == "forward":
                    with torch.no_grad():
                        model.get_action_and_value(xb)
                    n += len(xb)
                else:
                    _, logp, ent, v = model.get_action_and_value(x)
                    loss = (logp + ent + v).mean()
                    opt.zero_grad()
                    loss.backward()
                    opt.step()
                    n += len(x)
            rates[kind] = n / (time.perf_counter() - t0)
        out[name] = rates
        print(
            f"{name:>7}: forward {rates['forward']:8.0f} samples/s   forward+backward {rates['forward_backward']:8.0f}"
        )
    return out


def train(args: Args, agent_name: str = AGENT_NAME, belief_transform: str | None = None, env_fn=None) -> dict:
    """Train (or resume) one PPO run; returns a summary dict. ``belief_transform`` overrides
    ``args.belief_transform`` (PPO-Predict passes "argmax"); ``env_fn(args, num_envs)`` replaces
    :func:`make_env` (a vector env with the same observation keys and next-step autoreset). The caller's
    torch thread count and deterministic-algorithms mode are restored on return."""
    with restored_torch_settings():
        return train_session(args, agent_name, belief_transform, env_fn)


def train_session(args: Args, agent_name: str, belief_transform: str | None, env_fn) -> dict:
    """:func:`train`'s body; it sets process-wide torch settings, which :func:`train` restores."""
    ckpt = None
    if args.resume is not None:
        ckpt = load_checkpoint(args.resume)
        if ckpt["agent"] != agent_name:
            raise CheckpointError(
                f"--resume: {args.resume} is a {ckpt['agent']} checkpoint, not {agent_name}"
            )
        args = resumed_args(args, ckpt)
    transform = belief_transform or args.belief_transform
    check_args(args)
    batch_size = args.num_envs * args.num_steps
    num_updates = max(1, args.total_timesteps // batch_size)
    device = resolve_device(args.device)
    update_threads = update_thread_count(args)
    torch.set_num_threads(args.torch_threads)
    torch.use_deterministic_algorithms(True, warn_only=True)
    out_dir, eval_seed = run_output(args, agent_name)

    env_fn = make_env if env_fn is None else env_fn
    train_env = env_fn(args, args.num_envs)
    eval_env = env_fn(args, min(args.num_envs, 8))
    num_actions = int(train_env.single_action_space.n)
    channels = input_channels(args.task, use_belief=True)
    config = policy_config(args, num_actions, channels, transform, agent_name)
    config["update_threads_used"] = update_threads  # what --update-threads 0 meant on this machine

    torch.manual_seed(args.seed)
    model = Agent(len(channels), num_actions, args.encoder).to(device)
    if args.channels_last:  # the parameters' layout only: every conv then runs its channels-last kernel
        model = model.to(memory_format=torch.channels_last)
    # foreach: each step is a few list ops instead of a Python loop over the parameters (the same bits)
    optimizer = torch.optim.Adam(model.parameters(), lr=args.learning_rate, eps=1e-5, foreach=True)
    rng = np.random.default_rng(args.seed)
    start_update, global_step, wall_before = restore_training_state(ckpt, model, optimizer, rng)

    from torch.utils.tensorboard import SummaryWriter
    from tqdm.auto import tqdm

    writer = SummaryWriter(str(out_dir), purge_step=global_step if ckpt is not None else None)
    if ckpt is None:
        table = "\n".join(f"|{k}|{v}|" for k, v in asdict(args).items())
        writer.add_text("hyperparameters", f"|param|value|\n|-|-|\n{table}")

    T, B = args.num_steps, args.num_envs
    if args.channels_last:  # stored as the convs read them: no minibatch is reordered in the update
        obs_buf = torch.zeros((T, B, 64, 64, len(channels)), device=device).permute(0, 1, 4, 2, 3)
    else:
        obs_buf = torch.zeros((T, B, len(channels), 64, 64), device=device)
    actions = torch.zeros((T, B), dtype=torch.long, device=device)
    logprobs, values, rewards = (torch.zeros((T, B), device=device) for _ in range(3))
    terms, truncs = torch.zeros((T, B), device=device), torch.zeros((T, B), device=device)
    valid = torch.zeros((T, B), dtype=torch.bool, device=device)

    ep_ret, ep_len = np.zeros(B), np.zeros(B, np.int64)
    recent = deque(maxlen=100)  # (return, length, success) of the last finished training episodes
    bar = tqdm(
        total=num_updates * batch_size,
        initial=(start_update - 1) * batch_size,
        disable=not args.progress,
        unit="step",
        desc=f"{agent_name} {args.task}",
        dynamic_ncols=True,
    )
    ckpt_path = out_dir / "checkpoint.pt"
    t_start, steps_this_session = time.perf_counter(), 0
    next_obs, pending = None, np.zeros(B, bool)
    last_eval = None
    for update in range(start_update, num_updates + 1):
        if (update - 1) % args.checkpoint_every == 0 or next_obs is None:
            # a checkpoint boundary: training episodes restart from (seed, update), so a resumed run
            # sees exactly the episodes an uninterrupted one does
            obs_np, _ = train_env.reset(seed=episode_seed(args.seed, update))
            next_obs = obs_to_tensor(obs_np, channels, transform, device)
            pending[:] = False
            ep_ret[:], ep_len[:] = 0.0, 0
        if args.anneal_lr:
            optimizer.param_groups[0]["lr"] = (1.0 - (update - 1.0) / num_updates) * args.learning_rate

        for t in range(T):
            obs_buf[t] = next_obs
            valid[t] = torch.as_tensor(~pending, device=device)
            with torch.inference_mode():
                action, logprob, _, value = model.get_action_and_value(next_obs)
            actions[t], logprobs[t], values[t] = action, logprob, value
            obs_np, r, term, trunc, info = train_env.step(action.cpu().numpy())
            live = ~pending
            global_step += int(live.sum())
            steps_this_session += B
            rewards[t] = torch.as_tensor(np.where(live, r, 0.0), dtype=torch.float32, device=device)
            term, trunc = scored_ends(term, trunc, args.bootstrap_truncation)
            terms[t] = torch.as_tensor(term & live, dtype=torch.float32, device=device)
            truncs[t] = torch.as_tensor(trunc & live, dtype=torch.float32, device=device)
            next_obs = obs_to_tensor(obs_np, channels, transform, device)
            ep_ret += np.where(live, r, 0.0)
            ep_len += live
            done = (term | trunc) & live
            record_episode_ends(writer, recent, done, info, ep_ret, ep_len, global_step)
            pending = done

        with torch.inference_mode():
            next_value = model.get_value(next_obs)
        advantages, returns = compute_gae(
            rewards, values, next_value, terms, truncs, valid, args.gamma, args.gae_lambda
        )

        idx_valid = torch.flatten(valid).nonzero().squeeze(-1).cpu().numpy()
        b_obs = obs_buf.reshape((-1, len(channels), 64, 64))
        b_logprobs, b_actions = logprobs.reshape(-1), actions.reshape(-1)
        b_adv, b_ret, b_val = advantages.reshape(-1), returns.reshape(-1), values.reshape(-1)
        clipfracs, loss_terms = [], LossTerms.zeros()
        torch.set_num_threads(update_threads)  # no env runs during the update: it may have the cores
        for _epoch in range(args.update_epochs):
            order = rng.permutation(idx_valid)
            for mb in np.array_split(order, args.num_minibatches):
                if len(mb) == 0:
                    continue
                mb_t = torch.as_tensor(mb, device=device)
                _, newlogprob, entropy, newvalue = model.get_action_and_value(b_obs[mb_t], b_actions[mb_t])
                loss, loss_terms = ppo_loss(args, newlogprob, entropy, newvalue, b_logprobs[mb_t], b_adv[mb_t],
                                       b_ret[mb_t], b_val[mb_t])  # fmt: skip
                clipfracs.append(loss_terms.clipfrac)
                gradient_step(model, optimizer, loss, args.max_grad_norm)
            if args.target_kl is not None and loss_terms.approx_kl > args.target_kl:
                break
        torch.set_num_threads(args.torch_threads)

        y_pred, y_true = b_val[idx_valid].cpu().numpy(), b_ret[idx_valid].cpu().numpy()
        var_y = np.var(y_true)
        explained_var = np.nan if var_y == 0 else 1 - np.var(y_true - y_pred) / var_y
        elapsed = time.perf_counter() - t_start
        sps = steps_this_session / max(elapsed, 1e-9)
        log_update(writer, optimizer, loss_terms, clipfracs, sps, global_step)
        writer.add_scalar("losses/explained_variance", explained_var, global_step)
        bar.update(batch_size)
        if recent:
            bar.set_postfix(success=f"{np.mean([e[2] for e in recent]):.2f}", sps=f"{sps:.0f}")

        if args.eval_every > 0 and update % args.eval_every == 0 and update < num_updates:
            last_eval = evaluate_model(model, config, eval_env, args.eval_episodes, eval_seed, device)
            log_evaluation(writer, last_eval, global_step)
        boundary = update % args.checkpoint_every == 0
        stopping = (
            boundary
            and args.stop_after_updates is not None
            and update - start_update + 1 >= args.stop_after_updates
        )
        if boundary or update == num_updates:
            write_boundary(ckpt_path, agent_name, args, model, optimizer, rng, config, update=update,
                           num_updates=num_updates, global_step=global_step, wall=wall_before + elapsed,
                           update_threads=update_threads)  # fmt: skip
        if stopping and update < num_updates:
            return stop_run(bar, writer, train_env, eval_env, update=update, num_updates=num_updates,
                            global_step=global_step, ckpt_path=ckpt_path)  # fmt: skip
    bar.close()
    wall = wall_before + (time.perf_counter() - t_start)
    sps = steps_this_session / max(time.perf_counter() - t_start, 1e-9)
    return finish_run(
        agent_name, args, model, config, evaluate_model, train_env, eval_env, writer,
        num_updates=num_updates, global_step=global_step, wall=wall, sps=sps, eval_seed=eval_seed,
        device=device, out_dir=out_dir, ckpt_path=ckpt_path, last_eval=last_eval,
    )  # fmt: skip


def finish_run(agent_name, args, model, config, evaluate, train_env, eval_env, writer, *, num_updates,
               global_step, wall, sps, eval_seed, device, out_dir, ckpt_path, last_eval) -> dict:  # fmt: skip
    """The end of a finished run, shared by the PPO agents: the final evaluation next to random actions on
    the same episodes, the exported policy, the report, and ``train``'s result dict. ``evaluate`` is the
    agent's ``evaluate_model(model, config, env, episodes, seed, device)``."""
    num_actions = config["num_actions"]
    final = evaluate(model, config, eval_env, args.final_eval_episodes, eval_seed, device)
    rand = run_episodes(random_policy(num_actions, eval_seed), eval_env, args.final_eval_episodes, eval_seed)
    writer.add_scalar("eval/success", final.success_rate, global_step)
    writer.close()
    config.update(
        {
            "final": True,
            "update": num_updates,
            "global_step": global_step,
            "wall_time_s": round(wall, 1),
            "sps": round(global_step / max(wall, 1e-9), 1),
            "eval": {
                "episodes": final.episodes,
                "seed": eval_seed,
                "success_rate": final.success_rate,
                "random_success_rate": rand.success_rate,
            },
        }
    )
    policy_dir = export_policy(model, config, out_dir / "policy")
    train_env.close()
    eval_env.close()
    print(
        f"\n{agent_name} on {TASK_IDS[args.task]} after {global_step} steps ({wall / 60:.1f} min, {sps:.0f} steps/s):\n"
        f"  success over {final.episodes} evaluation episodes (seed {eval_seed}): learned policy "
        f"{final.success_rate:.3f}   random policy {rand.success_rate:.3f}\n"
        f"  TensorBoard logs: tensorboard --logdir {out_dir}\n"
        f"  checkpoint:       {ckpt_path}\n"
        f"  exported policy:  {policy_dir} (analysis.evaluate.load_policy('{policy_dir}'))"
    )
    return {
        "global_step": global_step,
        "wall_time_s": wall,
        "sps": sps,
        "success_rate": final.success_rate,
        "random_success_rate": rand.success_rate,
        "output_dir": str(out_dir),
        "policy_dir": str(policy_dir),
        "last_eval": last_eval,
    }


def main(argv: list[str] | None = None) -> dict | None:
    import tyro

    args = tyro.cli(Args, args=argv, description=__doc__.split("\n\n")[0])
    if args.bench_encoders:
        bench_encoders(args)
        return None
    return train(args)


if __name__ == "__main__":
    call(main, None, prog="python agents/ppo_belief.py")  # a user's mistake: one line and exit status 2
