"""What every training agent shares, each piece once: the tasks, the vector env, torch's thread settings,
the run's folder, logging, checkpoints and resume, and the exported policy's files.

Nothing here is PPO: the PPO agents' shared maths and networks are in ``agents/ppo_core.py``, the one
episode loop in ``agents/episodes.py``. Every file is written with :func:`tactile_bayes.atomic.atomic_write`
(a crash leaves the old file or the new one). Checkpoints are ``torch.save`` dicts of tensors, numbers and
strings, loaded with ``weights_only=True``; a policy is ``config.json`` + ``model.safetensors``, never
pickled, the config holding the weights' SHA-256.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import math
import os
import time
from collections import deque
from dataclasses import asdict, fields
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load as load_safetensors
from safetensors.torch import save as save_safetensors

from agents.episodes import env_kwargs
from agents.registry import NUM_ACTIONS, TASK_IDS  # noqa: F401  (the agents read them from here)
from tactile_bayes.atomic import atomic_write
from tactile_bayes.cli import ArgumentError, UserError

CHECKPOINT_FORMAT = "tactile-bayes-ppo-checkpoint-1"
POLICY_FORMAT = "tactile-bayes-policy-1"
# the flags a --resume takes from the command line; everything else is the checkpoint's
RESUME_OVERRIDABLE = ("device", "torch_threads", "update_threads", "progress", "resume", "stop_after_updates")
# what a checkpoint written before a field existed ran with (a resume continues the same numerics)
LEGACY_DEFAULTS = {"update_threads": 1, "update_shards": 1, "channels_last": False, "bootstrap_truncation": True}
# flags removed from an agent because it ignored them (PPO-GRU's belief_transform and bench_encoders); an
# older checkpoint's Args may still hold them
REMOVED_FIELDS = ("belief_transform", "bench_encoders")


def make_env(args, num_envs: int):
    """A training run's vector env (``args``: an agent's Args) with gymnasium's next-step autoreset."""
    from gymnasium.vector import AutoresetMode

    import envs

    kwargs = env_kwargs(args.task, args.scene, transition_noise=args.transition_noise,
                        observation_noise=args.observation_noise, max_steps=args.max_steps,
                        env_filter=args.env_filter, belief_boundary=args.belief_boundary,
                        start_margin=args.start_margin)  # fmt: skip
    if getattr(args, "known_start", False):  # PPO-Belief's diagnostic; the GRU does not see the belief
        kwargs["known_start"] = True
    return envs.make_vec(TASK_IDS[args.task], num_envs, autoreset_mode=AutoresetMode.NEXT_STEP, **kwargs)


def check_args(args) -> None:
    """Clear errors for impossible training settings, before any environment is built."""
    positive = ("total_timesteps", "num_envs", "num_steps", "num_minibatches", "update_epochs",
                "checkpoint_every", "eval_episodes", "final_eval_episodes", "torch_threads")  # fmt: skip
    for name in positive:
        v = getattr(args, name)
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ArgumentError(f"--{name.replace('_', '-')}: expected an integer >= 1, got {v!r}")
    v = args.update_threads
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        raise ArgumentError(f"--update-threads: expected an integer >= 0 (0: one per usable core), got {v!r}")
    v = getattr(args, "update_shards", 1)
    if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 64:
        raise ArgumentError(f"--update-shards: expected an integer in [1, 64] (threads of the update), got {v!r}")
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
    if getattr(args, "known_start", False) and args.task == "drawer":
        raise ArgumentError("--known-start: a tabletop diagnostic; the drawer's prior is set by its displacement")
    margin = args.start_margin
    if margin is None:
        return
    if isinstance(margin, bool) or not isinstance(margin, int) or not 0 <= margin <= 31:
        raise ArgumentError(
            f"--start-margin: expected an integer in [0, 31] (pixels from the edge), got {margin!r}"
        )
    if args.task == "drawer":
        raise ArgumentError(
            "--start-margin: a tabletop setting; the drawer's start is set by its displacement"
        )


# ---------------------------------------------------------------------------------------------------
# Torch's process-wide settings


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(name)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ArgumentError(
            f"--device {name}: CUDA is not available on this machine (use --device cpu or auto)"
        )
    return dev


def update_thread_count(args) -> int:
    """``--update-threads`` as a number: 0 is one per CPU core this process may run on."""
    if args.update_threads > 0:
        return args.update_threads
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def set_torch_threads(args) -> tuple[torch.device, int]:
    """A session's torch settings: its device, ``--torch-threads`` and deterministic algorithms; returns
    the device and the update's thread count."""
    device, threads = resolve_device(args.device), update_thread_count(args)
    torch.set_num_threads(args.torch_threads)
    torch.use_deterministic_algorithms(True, warn_only=True)
    return device, threads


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
# Checkpoints and resume


class CheckpointError(ValueError, UserError):
    """A ``--resume`` path that is missing, does not load, or belongs to another agent."""


def save_checkpoint(path: Path, payload: dict) -> None:
    """Atomic, and loaded back (weights_only) before it replaces the old checkpoint."""
    buf = io.BytesIO()
    torch.save(payload, buf)
    data = buf.getvalue()
    torch.load(io.BytesIO(data), weights_only=True)
    atomic_write(path, data)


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


def resumed_args(args, ckpt: dict):
    """The checkpoint's Args (of ``type(args)``) with the few fields a resume may change taken from the
    command line; ``--total-timesteps`` too where the learning rate is not annealed."""
    known = {f.name for f in fields(args)}
    stored = {k: v for k, v in ckpt["args"].items() if k in known or k not in REMOVED_FIELDS}
    legacy = {k: v for k, v in LEGACY_DEFAULTS.items() if k in known}
    saved = type(args)(**{**legacy, **stored})
    for f in fields(saved):
        if f.name in RESUME_OVERRIDABLE:
            setattr(saved, f.name, getattr(args, f.name))
    if args.total_timesteps != saved.total_timesteps and not saved.anneal_lr:
        saved.total_timesteps = args.total_timesteps
    # the run's directory is where its checkpoint is now, so a run moved or cloned elsewhere continues there
    saved.output_dir = str(Path(args.resume).resolve().parent)
    return saved


def session_args(args, agent_name: str):
    """``(args, checkpoint)`` of a session: with ``--resume``, the checkpoint's Args and contents (a
    :class:`CheckpointError` if it belongs to another agent), else ``(args, None)``; checked, and with the
    run's folder filled in (by default a new one under ``runs/``)."""
    ckpt = None
    if args.resume is not None:
        ckpt = load_checkpoint(args.resume)
        if ckpt["agent"] != agent_name:
            raise CheckpointError(
                f"--resume: {args.resume} is a {ckpt['agent']} checkpoint, not {agent_name}"
            )
        args = resumed_args(args, ckpt)
    check_args(args)
    if args.start_margin is None and args.task != "drawer":
        from envs.tasks.tabletop import DEFAULT_START_MARGIN

        # recorded as the number, so the policy's config says where it learned whatever the default becomes
        args.start_margin = DEFAULT_START_MARGIN
    if args.output_dir is None:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        args.output_dir = str(Path("runs") / f"{agent_name}-{args.task}-s{args.seed}-{stamp}")
    return args, ckpt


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


def training_state(args, agent_name: str, ckpt: dict | None, build_model, device, *, num_updates: int,
                   batch_size: int):  # fmt: skip
    """``(model, optimizer, rng, session)`` of a training session: the network ``build_model()`` made under
    ``torch.manual_seed(args.seed)`` on ``device`` (its parameters channels-last with ``--channels-last``:
    every conv then runs its channels-last kernel), its Adam optimiser, the numpy generator of the
    minibatches, all three restored from ``ckpt`` where resuming, and the :class:`Session`."""
    torch.manual_seed(args.seed)
    model = build_model().to(device)
    if args.channels_last:
        model = model.to(memory_format=torch.channels_last)
    # foreach: each step is a few list ops instead of a Python loop over the parameters (the same bits)
    optimizer = torch.optim.Adam(model.parameters(), lr=args.learning_rate, eps=1e-5, foreach=True)
    rng = np.random.default_rng(args.seed)
    start_update, global_step, wall_before = restore_training_state(ckpt, model, optimizer, rng)
    run = Session(args, agent_name, ckpt, num_updates=num_updates, batch_size=batch_size,
                  start_update=start_update, global_step=global_step, wall_before=wall_before)  # fmt: skip
    return model, optimizer, rng, run


# ---------------------------------------------------------------------------------------------------
# The exported policy: JSON config + safetensors, checksummed


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def policy_config(args, num_actions: int, channels: list[str], transform: str, agent: str) -> dict:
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


def export_policy(model: torch.nn.Module, config: dict, out_dir: str | os.PathLike) -> Path:
    """Write ``config.json`` + ``model.safetensors`` to ``out_dir``; returns the directory.

    The weights go first and the config (holding their SHA-256) last, so an interrupted export leaves
    either the old pair or a checksum mismatch, never a silently wrong policy."""
    out = Path(out_dir)
    tensors = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    blob = save_safetensors(tensors)
    load_safetensors(blob)  # a blob that does not load is never written
    config = {**config, "format": POLICY_FORMAT, "weights": "model.safetensors", "sha256": sha256_bytes(blob)}
    atomic_write(out / "model.safetensors", blob)
    atomic_write(out / "config.json", (json.dumps(config, indent=2, sort_keys=True) + "\n").encode())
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


# ---------------------------------------------------------------------------------------------------
# One training session's folder, logs, progress bar, checkpoint boundaries and end


class Session:
    """The bookkeeping of one training session (a run, or its continuation after ``--resume``).

    Holds the run's folder (``args.output_dir``, made), the seed of its
    evaluation episodes, the TensorBoard writer, the tqdm bar and the last 100 training episodes; writes
    the checkpoint (and a non-final policy) at every boundary and the final policy at the end."""

    def __init__(self, args, agent_name: str, ckpt: dict | None, *, num_updates: int, batch_size: int,
                 start_update: int, global_step: int, wall_before: float):  # fmt: skip
        from torch.utils.tensorboard import SummaryWriter
        from tqdm.auto import tqdm

        self.out_dir = Path(args.output_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.ckpt_path = self.out_dir / "checkpoint.pt"
        self.eval_seed = args.seed + 1_000_000 if args.eval_seed is None else args.eval_seed
        self.args, self.agent_name, self.num_updates, self.batch_size = (
            args,
            agent_name,
            num_updates,
            batch_size,
        )
        self.start_update, self.global_step, self.wall_before = start_update, global_step, wall_before
        self.writer = SummaryWriter(str(self.out_dir), purge_step=global_step if ckpt is not None else None)
        if ckpt is None:
            table = "\n".join(f"|{k}|{v}|" for k, v in asdict(args).items())
            self.writer.add_text("hyperparameters", f"|param|value|\n|-|-|\n{table}")
        self.bar = tqdm(total=num_updates * batch_size, initial=(start_update - 1) * batch_size,
                        disable=not args.progress, unit="step", desc=f"{agent_name} {args.task}",
                        dynamic_ncols=True)  # fmt: skip
        self.recent = deque(maxlen=100)  # (return, length, success) of the last finished training episodes
        self.t_start, self.steps = time.perf_counter(), 0
        self.last_eval = None

    def elapsed(self) -> float:
        return time.perf_counter() - self.t_start

    def episode_ends(self, done, info, ep_ret, ep_len) -> None:
        """Log the training episodes that ended on this step (``done``) and zero their running sums."""
        for i in np.flatnonzero(done):
            success = bool(info["is_success"][i])
            self.recent.append((ep_ret[i], ep_len[i], success))
            self.writer.add_scalar("charts/episodic_return", ep_ret[i], self.global_step)
            self.writer.add_scalar("charts/episodic_length", ep_len[i], self.global_step)
            self.writer.add_scalar("charts/success", float(success), self.global_step)
            ep_ret[i], ep_len[i] = 0.0, 0

    def log_update(self, optimizer, terms, clipfracs) -> None:
        """The per-update scalars: learning rate, the last minibatch's losses and KL, the mean clip
        fraction, SPS; and the progress bar."""
        step, w = self.global_step, self.writer
        sps = self.steps / max(self.elapsed(), 1e-9)
        w.add_scalar("charts/learning_rate", optimizer.param_groups[0]["lr"], step)
        w.add_scalar("losses/value_loss", terms.v_loss.item(), step)
        w.add_scalar("losses/policy_loss", terms.pg_loss.item(), step)
        w.add_scalar("losses/entropy", terms.entropy_loss.item(), step)
        w.add_scalar("losses/old_approx_kl", terms.old_approx_kl.item(), step)
        w.add_scalar("losses/approx_kl", terms.approx_kl.item(), step)
        w.add_scalar("losses/clipfrac", float(np.mean(clipfracs)) if clipfracs else 0.0, step)
        w.add_scalar("charts/SPS", sps, step)
        self.bar.update(self.batch_size)
        if self.recent:
            self.bar.set_postfix(success=f"{np.mean([e[2] for e in self.recent]):.2f}", sps=f"{sps:.0f}")

    def evaluate(self, model, policy, env, episodes: int) -> dict:
        """``policy`` (built on the training ``model``) on ``episodes`` evaluation episodes
        (:func:`agents.episodes.evaluate`); the training RNG stream and the model's mode are untouched."""
        from agents.episodes import evaluate

        was_training = model.training
        with torch.random.fork_rng(devices=[]):
            res = evaluate(policy, env, episodes, self.eval_seed, progress=False)
        model.train(was_training)
        return res

    def maybe_evaluate(self, update: int, model, make_policy, env) -> None:
        """Every ``--eval-every`` updates before the last: ``make_policy(seed)`` evaluated, logged."""
        a = self.args
        if a.eval_every > 0 and update % a.eval_every == 0 and update < self.num_updates:
            self.last_eval = res = self.evaluate(model, make_policy(self.eval_seed), env, a.eval_episodes)
            self.writer.add_scalar("eval/success", res["success_rate"], self.global_step)
            self.writer.add_scalar("eval/episodic_return", res["mean_reward"] / 100.0, self.global_step)
            self.writer.add_scalar("eval/episodic_length", res["mean_length"], self.global_step)

    def boundary(self, update: int, model, optimizer, rng, config: dict, update_threads: int) -> bool:
        """After ``update``: at a checkpoint boundary (and after the last update) the full checkpoint and,
        before the last update, a non-final exported policy, so that a run stopped for good still leaves a
        usable one. True where ``--stop-after-updates`` ends the session here."""
        a, wall = self.args, self.wall_before + self.elapsed()
        boundary = update % a.checkpoint_every == 0
        if boundary or update == self.num_updates:
            payload = {"format": CHECKPOINT_FORMAT, "agent": self.agent_name, "args": asdict(a), "update": update,
                       "global_step": self.global_step, "wall_time": wall, "model": model.state_dict(),
                       "optimizer": optimizer.state_dict(), "torch_rng": torch.get_rng_state(),
                       "numpy_rng": json.dumps(rng.bit_generator.state),
                       "update_threads_used": update_threads}  # fmt: skip
            save_checkpoint(self.ckpt_path, payload)
            if update < self.num_updates:
                sps = round(self.global_step / max(wall, 1e-9), 1)
                progress = {"final": False, "global_step": self.global_step, "update": update,
                            "wall_time_s": round(wall, 1), "sps": sps}  # fmt: skip
                export_policy(model, {**config, **progress}, self.out_dir / "policy")
        stop = a.stop_after_updates is not None and update - self.start_update + 1 >= a.stop_after_updates
        return boundary and stop and update < self.num_updates

    def stop(self, update: int, *env_list) -> dict:
        """Close a session stopped by ``--stop-after-updates`` and say how to continue it."""
        self.bar.close()
        self.writer.close()
        for env in env_list:
            env.close()
        print(f"stopped after update {update}/{self.num_updates}; continue with --resume {self.ckpt_path}")
        return {
            "global_step": self.global_step,
            "stopped_at_update": update,
            "checkpoint": str(self.ckpt_path),
        }

    def finish(self, model, config: dict, make_policy, train_env, eval_env) -> dict:
        """The end of a finished run: the final evaluation of ``make_policy(seed)`` next to random actions
        on the same episodes, the exported policy, the report, and ``train``'s result dict."""
        from agents.episodes import RandomBeliefPolicy

        self.bar.close()
        a, step = self.args, self.global_step
        wall = self.wall_before + self.elapsed()
        sps = self.steps / max(self.elapsed(), 1e-9)
        final = self.evaluate(model, make_policy(self.eval_seed), eval_env, a.final_eval_episodes)
        rand = self.evaluate(model, RandomBeliefPolicy(config["num_actions"], self.eval_seed), eval_env,
                             a.final_eval_episodes)  # fmt: skip
        self.writer.add_scalar("eval/success", final["success_rate"], step)
        self.writer.close()
        ev = {"episodes": final["episodes"], "seed": self.eval_seed, "success_rate": final["success_rate"],
              "random_success_rate": rand["success_rate"]}  # fmt: skip
        config.update({"final": True, "update": self.num_updates, "global_step": step,
                       "wall_time_s": round(wall, 1), "sps": round(step / max(wall, 1e-9), 1), "eval": ev})  # fmt: skip
        policy_dir = export_policy(model, config, self.out_dir / "policy")
        train_env.close()
        eval_env.close()
        print(
            f"\n{self.agent_name} on {TASK_IDS[a.task]} after {step} steps ({wall / 60:.1f} min, {sps:.0f} steps/s):\n"
            f"  success over {final['episodes']} evaluation episodes (seed {self.eval_seed}), with its standard "
            f"error: learned policy {_with_se(final)}   random policy {_with_se(rand)}\n"
            f"  TensorBoard logs: tensorboard --logdir {self.out_dir}\n"
            f"  checkpoint:       {self.ckpt_path}\n"
            f"  exported policy:  {policy_dir} (agents.evaluation.load_policy('{policy_dir}'))"
        )
        return {"global_step": step, "wall_time_s": wall, "sps": sps, "success_rate": final["success_rate"],
                "random_success_rate": rand["success_rate"], "output_dir": str(self.out_dir),
                "policy_dir": str(policy_dir), "last_eval": self.last_eval}  # fmt: skip


def _with_se(result: dict) -> str:
    """``"p ± se"`` of an evaluation's success rate (a binomial proportion over its episodes)."""
    p, n = result["success_rate"], result["episodes"]
    return f"{p:.3f} ± {math.sqrt(p * (1 - p) / n):.3f}"
