"""PPO throughput: PPO-Belief (``agents/ppo_belief.py``) against Stable-Baselines3 PPO, side by side.

    python -m analysis.bench_ppo --json results/bench/bench_ppo.json      # about 4 minutes
    python -m analysis.bench_ppo --quick                             # under a minute

Both train on the same vector env (``envs.make_vec``), with the same network and the same
hyper-parameters, on the CPU, in this one process:

* PPO-Belief is its own ``train`` function, unchanged: its network, rollout (next-step autoreset),
  GAE and PPO update, with its TensorBoard logging; periodic evaluation and intermediate checkpoints
  are switched off (``--eval-every 0``, a checkpoint interval beyond the run).
* SB3 PPO (``MultiInputPolicy``) gets the same env through :class:`SB3VecEnv`, an adapter to SB3's
  ``VecEnv`` (dict observations of the network's channels, same-step autoreset with
  ``terminal_observation`` and ``TimeLimit.truncated`` in the infos), wrapped in SB3's ``VecMonitor``.
  Its network is PPO-Belief's: :class:`BeliefCNNExtractor` stacks the same channels, rescales the belief
  with PPO-Belief's own transform and runs PPO-Belief's own encoder; ``net_arch`` is empty, so the
  actor and the critic are one linear layer each on the shared 512 features, as in PPO-Belief. Both
  start from the same weights (PPO-Belief's initialisation, copied into the SB3 policy) and the first
  episodes have the same seeds.

What is timed: whole training iterations (a rollout of ``num_envs * num_steps`` steps and the update
after it), from the first ``env.step`` of one rollout to the first of the next, by a clock wrapped
around the raw vector env (the same wrapper for both), so set-up and the final evaluation are not
counted. The two agents train in two threads of this process that take turns, one iteration each
(A B A B ...: :class:`Turns`), so an iteration of one is always next in time to one of the other and
a drift of the machine's load weighs on both alike; ``paired_speedups`` are the ratios of neighbours.
Steps/s counts the transitions each agent learns from: SB3's every step; PPO-Belief's steps except
the autoreset step after each episode's end, whose action the env ignores
(``ppo_belief_sps_incl_autoreset`` counts those too). The clock also splits each iteration into the
env's own ``step`` time, the rest of the rollout (policy forward, buffers, info handling) and the
update (everything between two rollouts), and counts the process's CPU time of each iteration (the
other agent's thread is blocked meanwhile), whose ratio ``ppo_vs_sb3_cpu_speedup`` depends less on
how much of the machine other processes take.

Threads and layout: what each agent does by default. SB3 gets the torch thread count a user has by
default, this process's (torch's default: one per core, or ``OMP_NUM_THREADS``), for its whole run
(``--sb3-threads`` to set it). PPO-Belief uses its own thread policy, ``--torch-threads`` for the
rollout's forwards (where the env's MuJoCo threads need the cores) and ``--update-threads`` for the
update (where nothing else runs); its defaults are 1 and 1, and ``--update-threads 0`` gives its update
every core. Its CNN is channels-last (``--channels-last``, its default; ``--no-channels-last`` measures
without). Where PPO-Belief is faster through these, that is its design, not a different network or
different hyper-parameters; the JSON records both agents' settings (``threads``) and the thread counts
seen in each agent's thread at every env step (``threads_seen_in_rollouts``): since the two agents take
turns in threads of one process and torch's thread count is partly process-wide, each agent's setting
is re-applied at the start of each of its turns.

Only ratios of figures measured here mean anything on a shared machine.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import json
import math
import os
import platform
import statistics
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from analysis.bench_report import TARGETS, markdown_lines, thread_sentence  # noqa: F401
from tactile_bayes.cli import UserError, command_line, require, run

SB3_EXTRA = 'pip install -e ".[sb3]"'
TARGET_SPEEDUP = TARGETS["ppo_vs_sb3"]  # issue 26: PPO-Belief at least 2x SB3 PPO (issue 11's was 1.2x)

# the optional benchmark extra, imported (with torch) only when used, so that --help answers at once
SB3_AVAILABLE = importlib.util.find_spec("stable_baselines3") is not None


class SB3MissingError(UserError, ImportError):
    """Stable-Baselines3 is not installed (the optional ``sb3`` extra)."""


def require_sb3() -> None:
    """Raise :class:`SB3MissingError`, naming the extra to install, unless stable_baselines3 imports."""
    if not SB3_AVAILABLE:
        raise SB3MissingError(
            "the PPO throughput benchmark compares against Stable-Baselines3, which is not installed; "
            f"install the optional benchmark extra: {SB3_EXTRA}"
        )


# ---------------------------------------------------------------------------------------------------
# Turns and the clock around the raw vector env (both agents)


class Turns:
    """Lets training loops running in threads of this process go one iteration at a time, in turns
    (A B A B ...): an iteration of one is always next in time to one of the other, so the load of a
    shared machine, which drifts over seconds, weighs on both alike."""

    def __init__(self, names: list[str]):
        self.names = list(names)
        self.turn = self.names[0]
        self.finished: set[str] = set()
        self.cond = threading.Condition()

    def _next(self, name: str) -> str:
        i = self.names.index(name)
        for k in range(1, len(self.names) + 1):
            other = self.names[(i + k) % len(self.names)]
            if other not in self.finished:
                return other
        return name

    def wait(self, name: str) -> None:
        with self.cond:
            self.cond.wait_for(lambda: self.turn == name)

    def pass_on(self, name: str) -> None:
        with self.cond:
            self.turn = self._next(name)
            self.cond.notify_all()

    def finish(self, name: str) -> None:
        with self.cond:
            self.finished.add(name)
            if self.turn == name:
                self.turn = self._next(name)
            self.cond.notify_all()


class IterationClock:
    """Times every ``num_steps`` env steps as one training iteration: its start (its first ``step``),
    the end of its rollout (its last ``step`` returns), its end (the next iteration's first ``step`` is
    called: the update is over), the seconds inside the env's ``step`` and the transitions.

    With ``turns``, each iteration boundary hands the turn to the other loop and waits for it to come
    back; the waiting lies between one iteration's end and the next one's start, outside both. Then
    ``on_turn()`` runs in this loop's thread: torch's thread count is partly process-wide (a thread
    that has not run a parallel op yet takes the last value set anywhere), so each loop re-applies its
    own setting whenever its turn begins, and the other loop's setting never leaks into its turn."""

    def __init__(
        self,
        num_envs: int,
        num_steps: int,
        next_step_autoreset: bool,
        name: str = "",
        turns=None,
        on_turn=None,
    ):
        self.num_envs, self.num_steps = num_envs, num_steps
        self.next_step_autoreset = next_step_autoreset
        self.name, self.turns, self.on_turn = name, turns, on_turn
        self.threads_seen: set[int] = set()  # torch's thread count in this loop's thread at each step
        self.steps = 0
        self.starts: list[float] = []
        self.cpu_starts: list[float] = []
        self.cpu_ends: list[float] = []
        self.cpu_rollout_ends: list[float] = []
        self.env_cpu_s: list[float] = []
        self.rollout_ends: list[float] = []
        self.ends: list[float] = []
        self.env_s: list[float] = []
        self.transitions: list[int] = []
        self.vector_steps: list[int] = []
        self.pending = np.zeros(num_envs, bool)
        self.cpu_t0 = 0.0

    def on_reset(self) -> None:
        self.pending[:] = False

    def before_step(self) -> float:
        now = time.perf_counter()
        if self.steps % self.num_steps == 0:
            if self.steps > 0:
                self.ends.append(now)
                self.cpu_ends.append(time.process_time())
            if self.turns is not None:
                if self.steps > 0:
                    self.turns.pass_on(self.name)
                self.turns.wait(self.name)
                if self.on_turn is not None:
                    self.on_turn()
                now = time.perf_counter()
            self.starts.append(now)
            self.cpu_starts.append(time.process_time())
            self.env_s.append(0.0)
            self.env_cpu_s.append(0.0)
            self.transitions.append(0)
            self.vector_steps.append(0)
        if self.turns is not None:
            import torch

            self.threads_seen.add(torch.get_num_threads())
        self.cpu_t0 = time.process_time()
        return now

    def after_step(self, t0: float, terminated, truncated) -> None:
        now = time.perf_counter()
        cpu = time.process_time()
        self.env_s[-1] += now - t0
        self.env_cpu_s[-1] += cpu - self.cpu_t0
        if self.next_step_autoreset:
            live = ~self.pending
            self.pending = (np.asarray(terminated) | np.asarray(truncated)) & live
            self.transitions[-1] += int(live.sum())
        else:
            self.transitions[-1] += self.num_envs
        self.vector_steps[-1] += self.num_envs
        self.steps += 1
        if self.steps % self.num_steps == 0:
            self.rollout_ends.append(now)
            self.cpu_rollout_ends.append(cpu)

    def iterations(self, warmup: int) -> list[dict]:
        """The complete iterations after the first ``warmup``, one dict each."""
        out = []
        for k in range(warmup, len(self.ends)):
            wall = self.ends[k] - self.starts[k]
            rollout = self.rollout_ends[k] - self.starts[k]
            cpu = self.cpu_ends[k] - self.cpu_starts[k]
            cpu_rollout = self.cpu_rollout_ends[k] - self.cpu_starts[k]
            out.append(
                {
                    "seconds": wall,
                    "transitions": self.transitions[k],
                    "sps": self.transitions[k] / wall,
                    "sps_incl_autoreset": self.vector_steps[k] / wall,
                    "cpu_s": cpu,
                    "cpu_sps": self.transitions[k] / cpu,
                    "env_cpu_s": self.env_cpu_s[k],
                    "rollout_other_cpu_s": cpu_rollout - self.env_cpu_s[k],
                    "update_cpu_s": cpu - cpu_rollout,
                    "env_s": self.env_s[k],
                    "rollout_other_s": rollout - self.env_s[k],
                    "update_s": wall - rollout,
                }
            )
        return out


def clocked(vec_env, clock: IterationClock):
    """``vec_env`` (a gymnasium ``VectorEnv``) with every ``step`` timed by ``clock``. Its ``close`` does
    nothing (the benchmark closes the env itself: ``.env.close()``)."""
    from gymnasium.vector import VectorWrapper

    class Clocked(VectorWrapper):
        def reset(self, **kwargs):
            clock.on_reset()
            return self.env.reset(**kwargs)

        def step(self, actions):
            t0 = clock.before_step()
            out = self.env.step(actions)
            clock.after_step(t0, out[2], out[3])
            return out

        def close(self, **kwargs):
            pass

    return Clocked(vec_env)


# ---------------------------------------------------------------------------------------------------
# SB3: the VecEnv adapter and PPO-Belief's network as a features extractor


def info_row(infos: dict, i: int) -> dict:
    """Sub-environment ``i``'s entries of a gymnasium vector-env info dict (``_key`` masks honoured,
    nested dicts such as ``final_info`` unbatched the same way)."""
    row = {}
    for key, value in infos.items():
        if key.startswith("_"):
            continue
        mask = infos.get("_" + key)
        if mask is not None and not mask[i]:
            continue
        row[key] = info_row(value, i) if isinstance(value, dict) else value[i]
    return row


SB3_CLASSES = ("SB3VecEnv", "BeliefCNNExtractor")


def sb3_classes() -> dict[str, type]:
    """``{"SB3VecEnv": ..., "BeliefCNNExtractor": ...}``, defined on first use (they subclass SB3's
    classes); also reachable as ``analysis.bench_ppo.SB3VecEnv`` and ``.BeliefCNNExtractor``."""
    require_sb3()
    if "SB3VecEnv" not in globals():
        try:
            classes = define_sb3_classes()
        except ImportError as err:
            raise SB3MissingError(
                f"Stable-Baselines3 is installed but does not import ({err}); reinstall the optional "
                f"benchmark extra: {SB3_EXTRA}"
            ) from err
        globals().update(classes)
    return {name: globals()[name] for name in SB3_CLASSES}


def __getattr__(name: str):
    if name in SB3_CLASSES:
        return sb3_classes()[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def define_sb3_classes() -> dict[str, type]:
    import gymnasium as gym
    import torch
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
    from stable_baselines3.common.vec_env import VecEnv

    class SB3VecEnv(VecEnv):
        """A gymnasium vector env with same-step autoreset (``envs.make_vec(...,
        autoreset_mode="same_step")``) as an SB3 ``VecEnv``.

        Observations are dicts of the keys in ``keys`` (the channels the network reads; the rollout
        buffer stores nothing else, as PPO-Belief's stores only its stacked channels). On a step that
        ends an episode, the returned observation is the next episode's first, and the sub-environment's
        info holds the finished episode's info, ``terminal_observation`` and ``TimeLimit.truncated``
        (truncated and not terminated: SB3 then bootstraps with the value of the final observation)."""

        def __init__(self, vec_env, keys: list[str]):
            mode = getattr(vec_env, "metadata", {}).get("autoreset_mode")
            if mode is None or getattr(mode, "name", str(mode)).upper() != "SAME_STEP":
                raise ValueError(
                    f"SB3VecEnv: expected a vector env with same-step autoreset (SB3's semantics), got "
                    f"autoreset_mode {mode!r}; build it with autoreset_mode='same_step'"
                )
            single = vec_env.single_observation_space
            missing = [k for k in keys if k not in single.spaces]
            if missing:
                raise ValueError(f"SB3VecEnv: the env has no observation {missing} (it has {list(single)})")
            self.env = vec_env
            self.keys = list(keys)
            space = gym.spaces.Dict({k: single[k] for k in self.keys})
            super().__init__(vec_env.num_envs, space, vec_env.single_action_space)
            self._actions = None

        def _obs(self, obs: dict) -> dict:
            return {k: obs[k] for k in self.keys}

        def reset(self):
            if any(self._options):
                raise ValueError(f"SB3VecEnv.reset: options are not supported, got {self._options}")
            seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
            obs, infos = self.env.reset(seed=seeds)
            self._reset_seeds()
            self._reset_options()
            self.reset_infos = [info_row(infos, i) for i in range(self.num_envs)]
            return self._obs(obs)

        def step_async(self, actions) -> None:
            self._actions = np.asarray(actions, dtype=np.int64).reshape(self.num_envs)

        def step_wait(self):
            obs, rewards, terminated, truncated, infos = self.env.step(self._actions)
            dones = np.asarray(terminated) | np.asarray(truncated)
            final_obs, final_info = infos.get("final_obs"), infos.get("final_info")
            rows = []
            for i in range(self.num_envs):
                if dones[i]:
                    row = info_row(final_info, i) if final_info is not None else info_row(infos, i)
                    last = final_obs[i] if not isinstance(final_obs, dict) else info_row(final_obs, i)
                    row["terminal_observation"] = {k: last[k] for k in self.keys}
                    row["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
                else:
                    row = info_row(infos, i)
                rows.append(row)
            return self._obs(obs), np.asarray(rewards, dtype=np.float32), dones, rows

        def close(self) -> None:
            self.env.close()

        def get_attr(self, attr_name: str, indices=None) -> list:
            return [getattr(self.env, attr_name) for _ in self._get_indices(indices)]

        def set_attr(self, attr_name: str, value, indices=None) -> None:
            raise AttributeError(
                f"SB3VecEnv.set_attr({attr_name!r}): the sub-environments of a batched vector env "
                "have no attributes of their own"
            )

        def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list:
            method = getattr(self.env, method_name)
            return [method(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

        def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
            return [False for _ in self._get_indices(indices)]

        def get_images(self):
            return [None for _ in range(self.num_envs)]

    class BeliefCNNExtractor(BaseFeaturesExtractor):
        """PPO-Belief's input and encoder as an SB3 features extractor: the ``channels`` stacked in
        order, the belief rescaled by PPO-Belief's ``belief_image``, then PPO-Belief's encoder."""

        def __init__(
            self,
            observation_space,
            channels: list[str],
            belief_transform: str = "max",
            encoder: str = "nature",
            image_size: int = 64,
        ):
            from agents import ppo_core

            net, features = ppo_core.ENCODERS[encoder](len(channels), image_size)
            super().__init__(observation_space, features)
            self.channels, self.belief_transform = list(channels), belief_transform
            self.belief_image = ppo_core.belief_image
            self.cnn = net

        def forward(self, observations: dict) -> torch.Tensor:
            planes = [
                self.belief_image(observations[c], self.belief_transform)
                if c == "belief"
                else observations[c]
                for c in self.channels
            ]
            return self.cnn(torch.stack(planes, dim=1))

    classes = {"SB3VecEnv": SB3VecEnv, "BeliefCNNExtractor": BeliefCNNExtractor}
    for name, cls in classes.items():  # pickled by reference to this module (its __getattr__)
        cls.__qualname__ = name
        cls.__module__ = __name__
    return classes


def sb3_policy_kwargs(channels: list[str], belief_transform: str, encoder: str) -> dict:
    """SB3 ``policy_kwargs`` that make PPO-Belief's network: its extractor, shared by actor and critic,
    no hidden layers after it, orthogonal init (gains sqrt 2 / 0.01 / 1 as PPO-Belief's), Adam eps 1e-5."""
    return {
        "features_extractor_class": sb3_classes()["BeliefCNNExtractor"],
        "features_extractor_kwargs": {
            "channels": list(channels),
            "belief_transform": belief_transform,
            "encoder": encoder,
        },
        "net_arch": {"pi": [], "vf": []},
        "share_features_extractor": True,
        "ortho_init": True,
        "normalize_images": False,
        "optimizer_kwargs": {"eps": 1e-5},
    }


def make_sb3_policy(observation_space, action_space, channels, belief_transform="max", encoder="nature"):
    """A stand-alone SB3 ``MultiInputActorCriticPolicy`` with PPO-Belief's network (for comparing them)."""
    require_sb3()
    from stable_baselines3.common.policies import MultiInputActorCriticPolicy

    return MultiInputActorCriticPolicy(
        observation_space,
        action_space,
        lambda _: 2.5e-4,
        **sb3_policy_kwargs(channels, belief_transform, encoder),
    )


def copy_agent_into_sb3(agent, policy) -> None:
    """Load a PPO-Belief ``Agent``'s weights into an SB3 policy from :func:`make_sb3_policy` (or
    ``PPO.policy``): encoder -> features extractor, actor -> ``action_net``, critic -> ``value_net``."""
    policy.features_extractor.cnn.load_state_dict(agent.encoder.state_dict(), strict=True)
    policy.action_net.load_state_dict(agent.actor.state_dict(), strict=True)
    policy.value_net.load_state_dict(agent.critic.state_dict(), strict=True)


def parameter_count(module) -> int:
    return sum(p.numel() for p in module.parameters())


# ---------------------------------------------------------------------------------------------------
# The benchmark


def ppo_args(task: str, scene: str, seed: int, **overrides):
    """PPO-Belief's ``Args`` for a benchmark block (its defaults unless overridden)."""
    from agents import ppo_belief

    # SB3's PPO bootstraps the value at a time limit: PPO-Belief does the same work here
    overrides.setdefault("bootstrap_truncation", True)
    return ppo_belief.Args(task=task, scene=scene, seed=seed, device="cpu", progress=False, **overrides)


def hyperparameters(a) -> dict:
    """The shared hyper-parameters, from PPO-Belief's ``Args``."""
    return {
        "num_envs": a.num_envs,
        "num_steps": a.num_steps,
        "rollout_size": a.num_envs * a.num_steps,
        "num_minibatches": a.num_minibatches,
        "minibatch_size": a.num_envs * a.num_steps // a.num_minibatches,
        "update_epochs": a.update_epochs,
        "learning_rate": a.learning_rate,
        "anneal_lr": a.anneal_lr,
        "gamma": a.gamma,
        "gae_lambda": a.gae_lambda,
        "clip_coef": a.clip_coef,
        "clip_vloss": a.clip_vloss,
        "ent_coef": a.ent_coef,
        "vf_coef": a.vf_coef,
        "max_grad_norm": a.max_grad_norm,
        "norm_adv": a.norm_adv,
        "target_kl": a.target_kl,
        "adam_eps": 1e-5,
        "encoder": a.encoder,
        "belief_transform": a.belief_transform,
    }


def sb3_ppo_kwargs(a) -> dict:
    """SB3 ``PPO(...)`` keyword arguments with PPO-Belief's hyper-parameters."""
    lr = a.learning_rate

    def schedule(progress_remaining: float) -> float:
        # PPO-Belief anneals linearly to 0 over the run; progress_remaining goes 1 -> 0 the same way
        return progress_remaining * lr if a.anneal_lr else lr

    return {
        "learning_rate": schedule,
        "n_steps": a.num_steps,
        "batch_size": a.num_envs * a.num_steps // a.num_minibatches,
        "n_epochs": a.update_epochs,
        "gamma": a.gamma,
        "gae_lambda": a.gae_lambda,
        "clip_range": a.clip_coef,
        "clip_range_vf": a.clip_coef if a.clip_vloss else None,
        "normalize_advantage": a.norm_adv,
        "ent_coef": a.ent_coef,
        "vf_coef": a.vf_coef,
        "max_grad_norm": a.max_grad_norm,
        "target_kl": a.target_kl,
        "device": "cpu",
        "verbose": 0,
    }


def sb3_hyperparameters(model) -> dict:
    """The hyper-parameters an SB3 PPO model actually holds, in :func:`hyperparameters`' names."""
    n_envs = model.n_envs
    return {
        "num_envs": n_envs,
        "num_steps": model.n_steps,
        "rollout_size": n_envs * model.n_steps,
        "num_minibatches": n_envs * model.n_steps // model.batch_size,
        "minibatch_size": model.batch_size,
        "update_epochs": model.n_epochs,
        "learning_rate": model.lr_schedule(1.0),
        "anneal_lr": model.lr_schedule(0.5) != model.lr_schedule(1.0),
        "gamma": model.gamma,
        "gae_lambda": model.gae_lambda,
        "clip_coef": model.clip_range(1.0),
        "clip_vloss": model.clip_range_vf is not None,
        "ent_coef": model.ent_coef,
        "vf_coef": model.vf_coef,
        "max_grad_norm": model.max_grad_norm,
        "norm_adv": model.normalize_advantage,
        "target_kl": model.target_kl,
        "adam_eps": model.policy.optimizer.defaults["eps"],
    }


# what differs between the two and is inherent to each library (stated in the JSON)
DIFFERENCES = [
    "autoreset: PPO-Belief uses gymnasium's next-step autoreset (the step after an episode's end resets "
    "it, carries no transition and is not counted in ppo_belief_sps); SB3 needs same-step autoreset",
    "truncation: PPO-Belief bootstraps inside its batched GAE; SB3 runs one extra value forward per "
    "truncated episode in the rollout",
    "value clipping: PPO-Belief (CleanRL) takes the max of the clipped and unclipped squared errors; SB3 "
    "clips the prediction (clip_range_vf) and takes one squared error",
    "minibatches: PPO-Belief splits the valid steps into num_minibatches; SB3 splits the whole rollout "
    "into minibatches of batch_size",
    "learning-rate annealing: PPO-Belief sets the rate before each rollout, SB3 after it (one iteration "
    "later)",
    "belief rescaling: PPO-Belief rescales once when it stores a step; SB3's extractor rescales at every "
    "forward (the update's minibatches too)",
    "memory layout: PPO-Belief keeps its CNN's parameters channels-last (its --channels-last default; "
    "same network and outputs up to rounding); SB3 keeps torch's default layout",
    "optimiser: PPO-Belief's Adam steps all parameters at once (foreach=True, the same numbers); SB3's Adam "
    "loops over them (torch's CPU default)",
    "threads: PPO-Belief runs its rollout with --torch-threads and its update, where no env runs, with "
    "--update-threads (see 'threads'); SB3 runs with one setting throughout, the process's default "
    "unless --sb3-threads says otherwise",
]


def machine(threads: int) -> dict:
    import torch

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    affinity = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    return {
        "cpu": cpu,
        "cpus": os.cpu_count(),
        "cpus_usable": affinity,
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "torch": torch.__version__,
        "stable_baselines3": sb3_version(),
        "torch_threads": threads,
        "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS"),
        "device": "cpu",
    }


def sb3_version() -> str | None:
    if not SB3_AVAILABLE:
        return None
    import stable_baselines3

    return stable_baselines3.__version__


def load_average() -> list[float] | None:
    return [round(x, 2) for x in os.getloadavg()] if hasattr(os, "getloadavg") else None


def compare_networks(
    task: str = "localization", encoder: str = "nature", belief_transform: str = "max"
) -> dict:
    """Parameter counts of PPO-Belief's ``Agent`` and of the SB3 policy, and whether, with the
    Agent's weights copied in, the SB3 policy gives the same logits and values on the same input."""
    require_sb3()
    import gymnasium as gym
    import torch

    from agents import ppo_belief

    channels = ppo_belief.input_channels(task)
    num_actions = 5 if task == "drawer" else 4
    space = gym.spaces.Dict({c: gym.spaces.Box(0.0, 1.0, (64, 64), np.float32) for c in channels})
    torch.manual_seed(0)
    agent = ppo_belief.Agent(len(channels), num_actions, encoder)
    policy = make_sb3_policy(space, gym.spaces.Discrete(num_actions), channels, belief_transform, encoder)
    copy_agent_into_sb3(agent, policy)
    gen = torch.Generator().manual_seed(1)
    obs = {c: torch.rand(5, 64, 64, generator=gen) for c in channels}
    obs["belief"] = obs["belief"] / obs["belief"].sum(dim=(1, 2), keepdim=True)
    with torch.no_grad():
        x = ppo_belief.obs_to_tensor(obs, channels, belief_transform, "cpu")
        hidden = agent.encoder(x)
        ours = (agent.actor(hidden), agent.get_value(x))
        theirs = (policy.get_distribution(obs).distribution.logits, policy.predict_values(obs))
    logits_equal = torch.allclose(torch.log_softmax(ours[0], -1), theirs[0], atol=1e-6)
    values_equal = torch.allclose(ours[1], theirs[1].squeeze(-1), atol=1e-6)
    return {
        "ppo_belief_parameters": parameter_count(agent),
        "sb3_parameters": parameter_count(policy),
        "ppo_belief_logits_shape": list(ours[0].shape),
        "sb3_logits_shape": list(theirs[0].shape),
        "ppo_belief_value_shape": list(ours[1].shape),
        "sb3_value_shape": list(theirs[1].shape),
        "same_outputs_with_same_weights": bool(logits_equal and values_equal),
        "channels": channels,
        "encoder": encoder,
        "belief_transform": belief_transform,
    }


# PPO-Belief's Args that ppo_throughput may change, for both agents
SHARED_SETTINGS = (
    "num_envs",
    "num_steps",
    "learning_rate",
    "anneal_lr",
    "gamma",
    "gae_lambda",
    "num_minibatches",
    "update_epochs",
    "norm_adv",
    "clip_coef",
    "clip_vloss",
    "ent_coef",
    "vf_coef",
    "max_grad_norm",
    "target_kl",
    "encoder",
    "belief_transform",
    "transition_noise",
    "observation_noise",
)


def ppo_throughput(
    task: str = "localization",
    scene: str = "uncluttered",
    updates: int = 18,
    warmup: int = 1,
    seed: int = 1,
    torch_threads: int | None = None,
    update_threads: int | None = None,
    channels_last: bool | None = None,
    sb3_threads: int | None = None,
    update_shards: int | None = None,
    log=print,
    **ppo_overrides,
) -> dict:
    """PPO-Belief's and SB3 PPO's training steps/s, measured in turns in this process.

    Each agent trains ``warmup`` + ``updates`` + 1 iterations in a thread of its own; the two threads
    take turns, one iteration each (A B A B ...), and the ``updates`` iterations after the warm-up are
    timed (the last one only starts, closing the window). ``ppo_overrides`` go to PPO-Belief's
    ``Args`` (``num_envs``, ``num_steps``, ``num_minibatches``, ...) and from there to SB3's PPO.
    ``torch_threads``, ``update_threads`` and ``channels_last`` are PPO-Belief's own settings (None: its
    defaults); ``sb3_threads`` is SB3's torch thread count for its whole run (None: this process's
    current count, torch's default unless the caller changed it: what an SB3 user gets). Returns a
    JSON-able dict (see the module docstring)."""
    require_sb3()
    for name, v, low in (
        ("updates", updates, 1),
        ("torch_threads", torch_threads, 1),
        ("update_threads", update_threads, 0),
        ("sb3_threads", sb3_threads, 1),
        ("update_shards", update_shards, 1),
    ):
        require(
            (v is None and name != "updates")
            or (isinstance(v, int) and not isinstance(v, bool) and v >= low),
            f"{name}: expected an integer >= {low}, got {v!r}",
        )
    require(isinstance(warmup, int) and warmup >= 0, f"warmup: expected an integer >= 0, got {warmup!r}")
    import torch
    from gymnasium.vector import AutoresetMode
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    import envs
    from agents import common, ppo_belief

    require(task in common.TASK_IDS, f"task: expected one of {list(common.TASK_IDS)}, got {task!r}")
    unknown = sorted(set(ppo_overrides) - set(SHARED_SETTINGS))
    require(
        not unknown, f"ppo_throughput: unknown settings {unknown}; expected some of {list(SHARED_SETTINGS)}"
    )
    iterations = warmup + updates + 1
    own = {  # PPO-Belief's settings that SB3 has no counterpart of
        k: v
        for k, v in (
            ("torch_threads", torch_threads),
            ("update_threads", update_threads),
            ("update_shards", update_shards),
            ("channels_last", channels_last),
        )
        if v is not None
    }
    base = ppo_args(task, scene, seed, **own, **ppo_overrides)
    common.check_args(base)
    thread_counts = {
        "ppo_belief_rollout": base.torch_threads,
        "ppo_belief_update": common.update_thread_count(base),
        "ppo_belief_update_shards": base.update_shards,
        "sb3": torch.get_num_threads() if sb3_threads is None else sb3_threads,
        "process_default": torch.get_num_threads(),
    }
    T, B = base.num_steps, base.num_envs
    channels = ppo_belief.input_channels(task)
    env_id = common.TASK_IDS[task]
    env_kwargs = {"transition_noise": base.transition_noise, "observation_noise": base.observation_noise}
    if task != "drawer":
        env_kwargs["scene"] = scene

    threads_before = torch.get_num_threads()
    deterministic_before = torch.are_deterministic_algorithms_enabled()
    # PPO-Belief's train() switches this on for the process: on for both from the start
    torch.use_deterministic_algorithms(True, warn_only=True)

    net = compare_networks(task, base.encoder, base.belief_transform)
    log(
        f"parameters: PPO-Belief {net['ppo_belief_parameters']:,}   SB3 policy {net['sb3_parameters']:,}   "
        f"same outputs with the same weights: {net['same_outputs_with_same_weights']}"
    )
    if net["ppo_belief_parameters"] != net["sb3_parameters"] or not net["same_outputs_with_same_weights"]:
        raise RuntimeError(f"the SB3 policy is not PPO-Belief's network: {net}")

    names = ["ppo_belief", "sb3"] if seed % 2 else ["sb3", "ppo_belief"]
    turns = Turns(names)
    # each agent's thread setting holds during its own turns only (see IterationClock): a turn starts
    # inside PPO-Belief's rollout, which runs with its --torch-threads (its update sets its own)
    clock_a = IterationClock(
        B,
        T,
        next_step_autoreset=True,
        name="ppo_belief",
        turns=turns,
        on_turn=lambda: torch.set_num_threads(thread_counts["ppo_belief_rollout"]),
    )
    clock_b = IterationClock(
        B,
        T,
        next_step_autoreset=False,
        name="sb3",
        turns=turns,
        on_turn=lambda: torch.set_num_threads(thread_counts["sb3"]),
    )
    env_a = clocked(envs.make_vec(env_id, B, autoreset_mode=AutoresetMode.NEXT_STEP, **env_kwargs), clock_a)
    eval_a = clocked(
        envs.make_vec(env_id, 1, autoreset_mode=AutoresetMode.NEXT_STEP, **env_kwargs),
        IterationClock(1, T, next_step_autoreset=True),
    )
    env_b = clocked(envs.make_vec(env_id, B, autoreset_mode=AutoresetMode.SAME_STEP, **env_kwargs), clock_b)
    adapter = sb3_classes()["SB3VecEnv"](env_b, channels)
    sb3_hp: dict = {}
    errors: list[BaseException] = []

    def train_ppo_belief(out_dir: str) -> None:
        a = ppo_args(
            task,
            scene,
            seed,
            **own,
            total_timesteps=iterations * T * B,
            eval_every=0,
            final_eval_episodes=1,
            checkpoint_every=10**9,
            output_dir=out_dir,
            **ppo_overrides,
        )
        built: list[int] = []

        def env_fn(args, num_envs):  # train() asks for its training env first, then its evaluation env
            built.append(num_envs)
            return env_a if len(built) == 1 else eval_a

        ppo_belief.train(a, env_fn=env_fn)

    def train_sb3() -> None:
        torch.set_num_threads(thread_counts["sb3"])
        model = PPO(
            "MultiInputPolicy",
            VecMonitor(adapter),
            seed=common.episode_seed(seed, 1),  # the env seeds of PPO-Belief's first episodes
            policy_kwargs=sb3_policy_kwargs(channels, base.belief_transform, base.encoder),
            **sb3_ppo_kwargs(base),
        )
        torch.manual_seed(seed)  # PPO-Belief's initial weights, made as its train() makes them
        agent = ppo_belief.Agent(len(channels), int(adapter.action_space.n), base.encoder)
        copy_agent_into_sb3(agent, model.policy)
        sb3_hp.update(sb3_hyperparameters(model))
        model.learn(total_timesteps=iterations * T * B, progress_bar=False)

    def worker(name: str, fn, *fn_args) -> None:
        try:
            fn(*fn_args)
        except BaseException as err:  # re-raised in the calling thread
            errors.append(err)
        finally:
            turns.finish(name)

    log(f"training both for {iterations} iterations of {T * B} steps, in turns ({' '.join(names)} ...)")
    t_start = time.perf_counter()
    load_start = load_average()
    try:
        with (
            tempfile.TemporaryDirectory(prefix="bench_ppo-") as tmp,
            contextlib.redirect_stdout(io.StringIO()),
        ):
            threads = [
                threading.Thread(target=worker, args=("ppo_belief", train_ppo_belief, tmp), daemon=True),
                threading.Thread(target=worker, args=("sb3", train_sb3), daemon=True),
            ]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
    finally:
        env_a.env.close()
        eval_a.env.close()
        env_b.env.close()
        torch.set_num_threads(threads_before)
        torch.use_deterministic_algorithms(deterministic_before)
    if errors:
        raise errors[0]

    per = {"ppo_belief": clock_a.iterations(warmup), "sb3": clock_b.iterations(warmup)}
    for name, its in per.items():
        if len(its) != updates:
            raise RuntimeError(f"{name}: timed {len(its)} iterations, expected {updates}")
    for k in range(updates):
        a, b = per["ppo_belief"][k], per["sb3"][k]
        log(
            f"iteration {k + 1:3d}: PPO-Belief {a['sps']:6.1f} steps/s (env {a['env_s']:.2f} s, rest of rollout "
            f"{a['rollout_other_s']:.2f} s, update {a['update_s']:.2f} s)   SB3 {b['sps']:6.1f} steps/s (env "
            f"{b['env_s']:.2f} s, rest {b['rollout_other_s']:.2f} s, update {b['update_s']:.2f} s)"
        )

    def median(name: str, key: str) -> float:
        return statistics.median(it[key] for it in per[name])

    paired = [a["sps"] / b["sps"] for a, b in zip(per["ppo_belief"], per["sb3"], strict=True)]
    ours, theirs = median("ppo_belief", "sps"), median("sb3", "sps")
    cpu_ours, cpu_theirs = median("ppo_belief", "cpu_sps"), median("sb3", "cpu_sps")
    hp = hyperparameters(base)
    hp_match = all(
        math.isclose(sb3_hp[k], hp[k]) if isinstance(hp[k], float) else sb3_hp[k] == hp[k] for k in sb3_hp
    )
    profile = {
        name: {
            key: round(median(name, key), 4)
            for key in (
                "env_s",
                "rollout_other_s",
                "update_s",
                "seconds",
                "env_cpu_s",
                "rollout_other_cpu_s",
                "update_cpu_s",
                "cpu_s",
            )
        }
        for name in per
    }
    speedup = ours / theirs
    return {
        "benchmark": "ppo_throughput",
        "env_id": env_id,
        "task": task,
        "scene": scene,
        "ppo_belief_sps": round(ours, 2),
        "sb3_ppo_sps": round(theirs, 2),
        "ppo_vs_sb3_speedup": round(speedup, 4),
        "median_paired_speedup": round(statistics.median(paired), 4),
        "paired_speedups": [round(x, 4) for x in paired],
        "target_speedup": TARGET_SPEEDUP,
        "meets_target": bool(speedup >= TARGET_SPEEDUP),
        "ppo_belief_sps_incl_autoreset": round(median("ppo_belief", "sps_incl_autoreset"), 2),
        "ppo_belief_cpu_sps": round(cpu_ours, 2),
        "sb3_ppo_cpu_sps": round(cpu_theirs, 2),
        "ppo_vs_sb3_cpu_speedup": round(cpu_ours / cpu_theirs, 4),
        "profile_median_s_per_iteration": profile,
        "hyperparameters": hp,
        "sb3_hyperparameters": sb3_hp,
        "hyperparameters_match": bool(hp_match),
        "network": net,
        "updates": updates,
        "warmup": warmup,
        "order": names,
        "seed": seed,
        "iterations": {
            name: [{k: (round(v, 4) if isinstance(v, float) else v) for k, v in it.items()} for it in its]
            for name, its in per.items()
        },
        "threads": thread_counts,
        "threads_seen_in_rollouts": {
            "ppo_belief": sorted(clock_a.threads_seen),
            "sb3": sorted(clock_b.threads_seen),
        },
        "ppo_belief_channels_last": base.channels_last,
        "differences": DIFFERENCES,
        "machine": machine(thread_counts["process_default"]),
        "load_average_start": load_start,
        "load_average_end": load_average(),
        "seconds": round(time.perf_counter() - t_start, 1),
    }


# ---------------------------------------------------------------------------------------------------
# For analysis.bench (``--sb3``) and BENCHMARKS.md


def bench_section(quick: bool = False, log=print) -> dict:
    """What ``analysis.bench`` records: :func:`ppo_throughput` (2 timed iterations each with ``quick``, else
    18) once per SB3 torch thread count (1 and one per CPU core), kept for the count at which SB3 was
    faster (SB3 at its better setting), with every count's SB3 steps/s in ``sb3_sps_by_threads``; then
    once more with PPO-Belief's one-thread update (``--update-shards 1``, the update before the shards)
    against SB3 at that count, in ``one_shard``; or ``{"skipped": why}`` where Stable-Baselines3 is not
    installed."""
    counts = sorted({1, os.cpu_count() or 1})
    updates = 2 if quick else 18
    try:
        runs = {n: ppo_throughput(updates=updates, sb3_threads=n, log=log) for n in counts}
    except SB3MissingError as err:
        log(f"PPO-Belief vs SB3 PPO: skipped ({err})")
        return {"skipped": str(err)}
    best = max(counts, key=lambda n: runs[n]["sb3_ppo_sps"])
    one = ppo_throughput(updates=updates, sb3_threads=best, update_shards=1, log=log)
    return {
        **runs[best],
        "sb3_sps_by_threads": {str(n): runs[n]["sb3_ppo_sps"] for n in counts},
        "ppo_belief_sps_by_sb3_threads": {str(n): runs[n]["ppo_belief_sps"] for n in counts},
        "one_shard": {k: one[k] for k in ("ppo_belief_sps", "sb3_ppo_sps", "ppo_vs_sb3_speedup",
                                          "profile_median_s_per_iteration")},  # fmt: skip
    }


# ---------------------------------------------------------------------------------------------------
# Command line


@dataclass
class Args:
    """PPO-Belief's training steps/s against Stable-Baselines3 PPO's, side by side in one run."""

    task: Literal["localization", "navigation", "drawer"] = "localization"
    """which task's vector env both agents train on"""
    scene: str = "uncluttered"
    """tabletop scene preset (uncluttered, cluttered, mesh)"""
    updates: int = 18
    """timed training iterations of each agent (they alternate, one iteration each)"""
    warmup: int = 1
    """untimed training iterations of each agent at the start"""
    num_envs: int = 8
    """sub-environments of the vector env (PPO-Belief's default)"""
    num_steps: int = 64
    """steps per sub-environment per rollout (PPO-Belief's default)"""
    torch_threads: int | None = None
    """PPO-Belief's --torch-threads, its rollout's torch threads (None: its default)"""
    update_threads: int | None = None
    """PPO-Belief's --update-threads, its update's torch threads (None: its default; 0: every usable core)"""
    channels_last: bool = True
    """PPO-Belief's --channels-last, its default (--no-channels-last: measure it without)"""
    sb3_threads: int | None = None
    """SB3's torch threads for its whole run (None: this process's, torch's default: what an SB3 user gets)"""
    seed: int = 1
    """seed of both runs' networks and first episodes (odd: PPO-Belief goes first, even: SB3)"""
    quick: bool = False
    """2 timed iterations each (under a minute; for checking the benchmark, not for its numbers)"""
    json: Path | None = None
    """write the results here (atomically)"""


def main(args: Args) -> dict:
    if args.quick:
        args.updates = 2
    require(args.num_envs >= 1 and args.num_steps >= 1, "--num-envs and --num-steps: expected integers >= 1")
    result = ppo_throughput(
        task=args.task,
        scene=args.scene,
        updates=args.updates,
        warmup=args.warmup,
        seed=args.seed,
        torch_threads=args.torch_threads,
        update_threads=args.update_threads,
        channels_last=args.channels_last,
        sb3_threads=args.sb3_threads,
        num_envs=args.num_envs,
        num_steps=args.num_steps,
    )
    result["command"] = command_line()
    result["quick"] = args.quick
    profile = result["profile_median_s_per_iteration"]
    print(
        f"PPO-Belief {result['ppo_belief_sps']:.1f} steps/s   SB3 PPO {result['sb3_ppo_sps']:.1f} steps/s   "
        f"speedup {result['ppo_vs_sb3_speedup']:.3f}x (median of the paired ratios "
        f"{result['median_paired_speedup']:.3f}x; target {TARGET_SPEEDUP}x: "
        f"{'met' if result['meets_target'] else 'NOT met'})\n"
        f"per CPU second (process time): PPO-Belief {result['ppo_belief_cpu_sps']:.1f}, SB3 "
        f"{result['sb3_ppo_cpu_sps']:.1f} steps, speedup {result['ppo_vs_sb3_cpu_speedup']:.3f}x\n"
        f"{thread_sentence(result)}\n"
        f"median seconds per iteration: {profile}\nload average {result['load_average_start']} -> "
        f"{result['load_average_end']}"
    )
    if args.json is not None:
        from tactile_bayes.atomic import atomic_write

        text = json.dumps(result, indent=2) + "\n"
        json.loads(text)
        atomic_write(args.json, text.encode())
        print(f"wrote {args.json}")
    return result


if __name__ == "__main__":
    run(main, Args, prog="python -m analysis.bench_ppo")
