"""The PPO agents' shared parts, each once: the policy's input (stacked image channels), the image
encoders, GAE under next-step autoreset, the clipped PPO loss and the gradient step.

``agents/ppo_belief.py`` and ``agents/ppo_gru.py`` both train with these; they live here rather than in
``ppo_belief.py`` because the agents never import each other, and a second copy of GAE or the loss would
drift (both are also importable from ``agents.ppo_belief``, which re-exports them).

Input. The paper's stacked channels: the normalised depth image, the belief, and (navigation) the goal's
one-hot image, as one ``(C, 64, 64)`` tensor. A raw belief starts at 1/4096 per pixel, far below what
a CNN's first layer resolves next to a depth image in [0, 1], so it is rescaled per image: ``max``
divides it by its maximum (the most likely pixel is 1, a uniform belief is all ones); ``log`` maps
``log(b / max b)``, clipped at -20, linearly onto [0, 1], which also shows how many orders of magnitude
the unlikely pixels are down; ``argmax`` (PPO-Predict) is the one-hot image of its most likely pixel.

Encoders. The Nature-DQN CNN (32-64-64 filters, 512 features) and the IMPALA CNN (16-32-32, two
residual blocks per stage, 256 features) the paper used; orthogonal initialisation throughout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn as nn

LOG_FLOOR = 20.0  # the "log" transform's clip, in nats below the belief's maximum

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
# The image encoders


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


class CoordinatePlanes(nn.Module):
    """Appends two fixed planes, each pixel's row and column scaled to [-1, 1] (CoordConv, Liu et al. 2018).

    Why: the inputs locate the hand and the goal by a single bright pixel. A convolution is the same at
    every position, so without these planes a feature can say "a peak is here" only through which unit
    of the flattened map it lands in; with them, a first-layer unit fires with a value that says where."""

    def __init__(self, image_size: int):
        super().__init__()
        axis = torch.linspace(-1.0, 1.0, image_size)
        rows, cols = torch.meshgrid(axis, axis, indexing="ij")
        self.register_buffer("planes", torch.stack([rows, cols])[None], persistent=False)

    def forward(self, x):
        return torch.cat([x, self.planes.expand(x.shape[0], -1, -1, -1).to(x.dtype)], dim=1)


def nature_coord_cnn(in_channels: int, image_size: int) -> tuple[nn.Module, int]:
    net, features = nature_cnn(in_channels + 2, image_size)
    return nn.Sequential(CoordinatePlanes(image_size), *net), features


ENCODERS = {"nature": nature_cnn, "impala": impala_cnn, "nature-coord": nature_coord_cnn}


# ---------------------------------------------------------------------------------------------------
# GAE over a rollout with next-step autoreset, and the PPO objective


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


LOSS_TENSORS = ("pg_loss", "v_loss", "entropy_loss", "approx_kl", "old_approx_kl")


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


def normalised(advantages: torch.Tensor) -> torch.Tensor:
    """``(A - mean A) / (std A + 1e-8)`` over one minibatch; a single sample, which has no std (PPO-GRU's
    masked sequences can leave one), is returned as it is."""
    if len(advantages) < 2:
        return advantages
    return (advantages - advantages.mean()) / (advantages.std() + 1e-8)


def ppo_loss(args, newlogprob, entropy, newvalue, old_logprob, advantages, returns, old_values,
             normalise: bool | None = None):  # fmt: skip
    """``(loss, LossTerms)`` of one minibatch: the clipped surrogate, value and entropy terms.

    With ``r = exp(log pi(a|s) - log pi_old(a|s))`` and the (minibatch-normalised) advantages A:
    ``L = E[max(-A r, -A clip(r, 1 - eps, 1 + eps))] - c_ent E[H] + c_v L_V`` where
    ``L_V = 0.5 E[max((V - R)^2, (V_old + clip(V - V_old, -eps, eps) - R)^2)]`` (``--clip-vloss``) or
    ``0.5 E[(V - R)^2]``. The KL estimates are ``E[-log r]`` and ``E[(r - 1) - log r]``. The advantages
    are normalised first (:func:`normalised`) where ``normalise`` (None: ``args.norm_adv``)."""
    logratio = newlogprob - old_logprob
    ratio = logratio.exp()
    with torch.no_grad():
        old_approx_kl = (-logratio).mean()
        approx_kl = ((ratio - 1) - logratio).mean()
        clipfrac = ((ratio - 1.0).abs() > args.clip_coef).float().mean().item()
    if args.norm_adv if normalise is None else normalise:
        advantages = normalised(advantages)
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


class Rollout:
    """The ``(T, B)`` buffers a PPO rollout fills (actions, log-probabilities, values, rewards, the scored
    ends, the valid mask) and its episodes' running returns and lengths. ``pending[i]``: sub-environment
    ``i``'s last step was a done, so its next step is the autoreset step (no transition)."""

    def __init__(self, T: int, B: int, device):
        self.device = device
        self.actions = torch.zeros((T, B), dtype=torch.long, device=device)
        self.logprobs, self.values, self.rewards = (torch.zeros((T, B), device=device) for _ in range(3))
        self.terms, self.truncs = torch.zeros((T, B), device=device), torch.zeros((T, B), device=device)
        self.valid = torch.zeros((T, B), dtype=torch.bool, device=device)
        self.ep_ret, self.ep_len = np.zeros(B), np.zeros(B, np.int64)
        self.pending = np.zeros(B, bool)

    def restart(self) -> None:
        """After a reset of every sub-environment (a checkpoint boundary)."""
        self.pending[:] = False
        self.ep_ret[:], self.ep_len[:] = 0.0, 0

    def store(self, t: int, r, term, trunc, bootstrap_truncation: bool):
        """Step ``t``'s reward and ends; returns ``(live, done)``: the rows that carried a transition, and
        those whose episode ended on it (``pending`` is the caller's to move on)."""
        live = ~self.pending  # a pending row's step was the autoreset after its done: no transition
        self.valid[t] = torch.as_tensor(live, device=self.device)
        self.rewards[t] = torch.as_tensor(np.where(live, r, 0.0), dtype=torch.float32, device=self.device)
        term, trunc = scored_ends(term, trunc, bootstrap_truncation)
        self.terms[t] = torch.as_tensor(term & live, dtype=torch.float32, device=self.device)
        self.truncs[t] = torch.as_tensor(trunc & live, dtype=torch.float32, device=self.device)
        self.ep_ret += np.where(live, r, 0.0)
        self.ep_len += live
        return live, (term | trunc) & live

    def gae(self, next_value, gamma: float, gae_lambda: float):
        return compute_gae(self.rewards, self.values, next_value, self.terms, self.truncs, self.valid, gamma,
                           gae_lambda)  # fmt: skip


def minibatch_step(args, model, optimizer, clipfracs: list, newlogprob, entropy, newvalue, *old) -> LossTerms:
    """One minibatch's :func:`ppo_loss` (``old``: its old log-probabilities, advantages, returns, old values)
    and gradient step; its clip fraction is appended to ``clipfracs``."""
    loss, terms = ppo_loss(args, newlogprob, entropy, newvalue, *old)
    clipfracs.append(terms.clipfrac)
    gradient_step(model, optimizer, loss, args.max_grad_norm)
    return terms


def sharded_minibatch_step(args, shards, optimizer, clipfracs: list, forward, *old, parts=None) -> LossTerms:
    """:func:`minibatch_step` with the forward and backward split over ``shards`` (an
    ``agents.shards.ShardedGradients``). ``old`` are the minibatch's old log-probabilities, advantages,
    returns and old values. ``parts`` is ``[(handle, index), ...]``: ``forward(module, handle)`` returns
    ``module``'s ``(newlogprob, entropy, newvalue)`` for the minibatch's samples ``index`` (a slice or an
    index tensor into ``old``), in that order; by default one contiguous slice per shard, which is also
    the handle. PPO-GRU passes groups of whole sequences, since a recurrence cannot be cut at any sample.
    The advantages are normalised over the whole minibatch first; each part's loss is the mean over its
    samples, and the parts' gradients and loss terms are combined weighted by their sizes. With one
    part this is exactly :func:`minibatch_step`."""
    old_logprob, advantages, returns, old_values = old
    if args.norm_adv:
        advantages = normalised(advantages)
    n = len(advantages)
    if parts is None:
        parts = [(s, s) for s in shards.split(n)]
    sizes = [len(range(n)[i]) if isinstance(i, slice) else int(i.numel()) for _, i in parts]

    def loss_fn(module, part):
        handle, i = part
        return ppo_loss(args, *forward(module, handle), old_logprob[i], advantages[i], returns[i],
                        old_values[i], normalise=False)  # fmt: skip

    terms = shards.backward(loss_fn, parts, sizes)
    if len(terms) == 1:
        combined = terms[0]
    else:
        w = [size / sum(sizes) for size in sizes]
        combined = LossTerms(
            *(sum(wk * getattr(t, name) for wk, t in zip(w, terms, strict=True)) for name in LOSS_TENSORS),
            clipfrac=sum(wk * t.clipfrac for wk, t in zip(w, terms, strict=True)),
        )
    clipfracs.append(combined.clipfrac)
    nn.utils.clip_grad_norm_(shards.model.parameters(), args.max_grad_norm)
    optimizer.step()
    return combined


# ---------------------------------------------------------------------------------------------------
# What a trained PPO network needs to act as a policy


class TrainedPolicy:
    """The PPO agents' policies' common part: the network in eval mode on ``device``, and actions sampled
    with the policy's own seeded generator (``deterministic=False``, default) or the argmax."""

    def __init__(
        self, model: nn.Module, config: dict, device="cpu", deterministic: bool = False, seed: int = 0
    ):
        self.model = model.to(device).eval()
        self.config = config
        self.device = torch.device(device)
        self.deterministic = deterministic
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(int(seed))

    def check_keys(self, obs: dict, keys: list[str]) -> None:
        missing = [c for c in keys if c not in obs]
        if missing:
            raise ValueError(
                f"act: the observation has no {missing} (keys {sorted(obs)}); this {self.config['agent']} "
                f"policy was trained on {self.config['task']} ({self.config['env_id']})"
            )

    def choose(self, logits: torch.Tensor) -> torch.Tensor:
        if self.deterministic:
            return logits.argmax(dim=-1)
        return torch.multinomial(torch.softmax(logits, dim=-1), 1, generator=self.generator).squeeze(-1)
