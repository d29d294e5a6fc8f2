"""Train the learned histogram filter (f_O and f_T) on recorded random walks, self-supervised.

    python -m analysis.train_filter --model factorized --data runs/walks_uncluttered --out runs/filter_fact

Observation model f_O: for each recorded pixel move (depth image I, reading o, commanded move a, true pixel
s' after the move) minimise the cross-entropy of the per-pixel softmax of the log-likelihood map,

    loss_O = -log softmax_s(f_O(o, a, I))[s'] = -f_O(o, a, I)[s'] + logsumexp_s f_O(o, a, I)[s],

i.e. fit the single-move posterior under a uniform prior. Batches group moves by episode (``G`` episodes,
``M`` moves of each), so ``encode_image`` runs once per image per batch.

Transition model f_T (``ConvTransition``): maximum likelihood of the recorded motion,
``loss_T = -log p_T(s' | s, a)`` with :meth:`ConvTransition.log_prob`. The two losses touch disjoint
parameters, so summing them trains the models independently, as in the paper.

Each epoch ends with a validation on held-out episodes whose scenes never appear in training (split by
distinct depth image, ``analysis.dataset.split_episodes``): mean NLL of the true pixel, top-1 accuracy and
within-1-pixel (L1 <= 1) accuracy of the per-move map's argmax, and f_T's NLL.

Outputs under ``--out``: ``tb/`` (TensorBoard), ``checkpoint.json`` + ``checkpoint-<step>.safetensors``
(see :func:`save_checkpoint`), ``filter/`` (the best epoch's filter by validation NLL, written with
``HistogramFilter.save_pretrained``) and ``train_summary.json``. ``--resume`` continues bit for bit (same
machine and thread count): the epoch's batch order is a function of (seed, epoch), the augmentation
generator's state and the optimizer state are checkpointed, and the learning rate is a function of the step.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np

from tactile_bayes.atomic import atomic_write
from tactile_bayes.cli import ArgumentError, UserError, command_line, run

if TYPE_CHECKING:  # torch and the models are imported where they are used, so --help needs neither
    import torch
    from torch import nn

    from analysis.dataset import MoveDataset, Walks
    from tactile_bayes.transitions import ConvTransition

CHECKPOINT_FORMAT = "tactile-bayes-train-checkpoint"
CHECKPOINT_VERSION = 1
CHECKPOINT_JSON = "checkpoint.json"
# Arguments that may change on --resume without changing the result.
RESUMABLE_OVERRIDES = ("resume", "max_minutes", "stop_after_steps", "progress", "threads")


@dataclass
class Args:
    data: Path
    """walks directory written by analysis.collect (format in analysis/dataset.py)"""
    out: Path
    """output directory: tb/, checkpoint.json, filter/, train_summary.json"""
    model: Literal["factorized", "unet"] = "factorized"
    """observation model: 'factorized' (ours, per-pixel features . reading embedding) or 'unet' (the paper's)"""
    seed: int = 0
    """seed of the model initialisation, the train/validation split, the batch order and the augmentation"""
    epochs: int = 10
    """passes over the training moves"""
    lr: float = 1e-3
    """AdamW learning rate of f_O (linear warm-up, then cosine decay to 0 over all epochs)"""
    transition_lr: float = 1e-2
    """AdamW learning rate of f_T (same schedule)"""
    weight_decay: float = 0.0
    """AdamW weight decay of f_O"""
    grad_clip: float = 1.0
    """clip f_O's gradient norm to this (0 disables)"""
    warmup_steps: int = 100
    """steps of linear learning-rate warm-up"""
    groups_per_batch: int = 8
    """episodes (depth images) per batch; each image is encoded once per batch"""
    moves_per_group: int = 16
    """moves of each episode per batch (batch size = groups_per_batch * moves_per_group)"""
    val_fraction: float = 0.1
    """fraction of the scenes held out for validation"""
    val_max_episodes: int | None = None
    """validate on at most this many held-out episodes (the first ones), None = all"""
    train_max_episodes: int | None = None
    """train on at most this many of the training episodes (the first ones), None = all; for a model too
    slow to see the whole collection in the time budget"""
    obs_noise: float = 0.0
    """augmentation: add N(0, obs_noise^2) to every training reading (validation readings stay clean)"""
    kernel_size: int = 3
    """ConvTransition kernel size (odd, >= 3 so a one-pixel move fits)"""
    feature_dim: int = 16
    """factorized model: feature dimension d"""
    base_channels: int = 8
    """U-Net channels at full resolution (both models)"""
    depth: int = 3
    """U-Net down-samplings (both models); 2^depth must divide the image size"""
    obs_dim: int = 32
    """unet model: size of the observation code concatenated at the bottleneck"""
    hidden: int = 64
    """width of the reading MLP (both models)"""
    checkpoint_every: int = 500
    """also checkpoint every this many steps within an epoch"""
    log_every: int = 20
    """TensorBoard training scalars every this many steps"""
    max_minutes: float | None = None
    """stop (checkpoint, write the best filter so far) after this many minutes of this invocation"""
    stop_after_steps: int | None = None
    """stop like max_minutes after this many optimizer steps of this invocation"""
    resume: bool = False
    """continue from OUT/checkpoint.json (the other arguments must match the checkpointed run)"""
    require_complete: bool = True
    """refuse a dataset whose shards hold fewer episodes than meta.json promises"""
    threads: int | None = None
    """torch.set_num_threads (None: torch's default); bit-exact resume needs the same value"""
    progress: bool = True
    """show a tqdm progress bar"""


class CheckpointError(ValueError, UserError):
    """A checkpoint that is missing, corrupt or belongs to a different run."""


class OutputExistsError(FileExistsError, UserError):
    """``--out`` already holds a run, and ``--resume`` was not given."""


# -- models ---------------------------------------------------------------------------------------
def build_models(args: Args, image_size: int, tau: int, obs_scale: float) -> tuple[nn.Module, ConvTransition]:
    from tactile_bayes.models import FactorizedObservationModel, UNetObservationModel
    from tactile_bayes.transitions import ConvTransition

    if args.kernel_size < 3 or args.kernel_size % 2 == 0:
        raise ValueError(
            f"kernel_size: expected an odd integer >= 3 (a one-pixel move must fit), got {args.kernel_size}"
        )
    common = {
        "image_size": image_size,
        "tau": tau,
        "base_channels": args.base_channels,
        "depth": args.depth,
        "hidden": args.hidden,
        "obs_scale": obs_scale,
    }
    if args.model == "factorized":
        model = FactorizedObservationModel(feature_dim=args.feature_dim, **common)
    elif args.model == "unet":
        model = UNetObservationModel(obs_dim=args.obs_dim, **common)
    else:
        raise ValueError(f"model: expected 'factorized' or 'unet', got {args.model!r}")
    return model, ConvTransition(kernel_size=args.kernel_size)


def reading_scale(walks: Walks, episodes: np.ndarray) -> float:
    """RMS of the training readings (float64), the ``obs_scale`` of ``asinh(o / obs_scale)``; 1 if all zero."""
    rms = float(np.sqrt(np.mean(np.square(walks.tactile[episodes].astype(np.float64)))))
    return rms if rms > 0 and math.isfinite(rms) else 1.0


def learning_rate(base: float, step: int, total: int, warmup: int) -> float:
    """``base * min(1, (step + 1) / warmup) * (1 + cos(pi step / total)) / 2``: a function of the step only."""
    warm = min(1.0, (step + 1) / warmup) if warmup > 0 else 1.0
    return base * warm * 0.5 * (1.0 + math.cos(math.pi * min(step, total) / max(total, 1)))


def _target_index(next_pixel: torch.Tensor, width: int) -> torch.Tensor:
    return next_pixel[..., 0] * width + next_pixel[..., 1]


def losses(
    model,
    transition: ConvTransition,
    batch: dict,
    grid: tuple[int, int],
    noise: float = 0.0,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean ``loss_O`` and ``loss_T`` (module docstring) over a grouped batch."""
    import torch
    import torch.nn.functional as F

    tactile = batch["tactile"]
    if noise > 0:
        tactile = tactile + noise * torch.randn(tactile.shape, generator=generator, dtype=tactile.dtype)
    enc = model.encode_image(batch["depth"])
    ll = model.log_likelihood(tactile, batch["action"], enc)  # (G, M, H, W)
    target = _target_index(batch["next_pixel"], grid[1]).flatten()
    obs = F.cross_entropy(ll.flatten(2).flatten(0, 1), target)
    lp = transition.log_prob(
        batch["pixel"].flatten(0, 1), batch["action"].flatten(), batch["next_pixel"].flatten(0, 1), grid
    )
    return obs, -lp.mean()


def validate(
    model, transition: ConvTransition, data: MoveDataset, grid: tuple[int, int], groups: int, moves: int
) -> dict[str, float]:
    """Validation metrics over every move of ``data``: ``nll`` (mean -log softmax f_O at the true pixel),
    ``top1`` (argmax is the true pixel), ``within1`` (argmax within L1 <= 1), ``transition_nll``."""
    import torch

    with torch.inference_mode():
        return _validate(model, transition, data, grid, groups, moves)


def _validate(model, transition, data, grid: tuple[int, int], groups: int, moves: int) -> dict[str, float]:
    import torch

    h, w = grid
    tot = {"nll": 0.0, "top1": 0.0, "within1": 0.0, "transition_nll": 0.0}
    n = 0
    for batch in data.grouped_batches(groups, moves, shuffle=False):
        enc = model.encode_image(batch["depth"])
        ll = model.log_likelihood(batch["tactile"], batch["action"], enc).flatten(2)  # (G, M, HW)
        target = _target_index(batch["next_pixel"], w)
        logp = torch.log_softmax(ll.double(), dim=-1)
        tot["nll"] -= float(logp.gather(-1, target[..., None]).sum())
        arg = ll.argmax(dim=-1)
        tot["top1"] += float((arg == target).sum())
        l1 = (arg // w - batch["next_pixel"][..., 0]).abs() + (arg % w - batch["next_pixel"][..., 1]).abs()
        tot["within1"] += float((l1 <= 1).sum())
        lp = transition.log_prob(
            batch["pixel"].flatten(0, 1), batch["action"].flatten(), batch["next_pixel"].flatten(0, 1), grid
        )
        tot["transition_nll"] -= float(lp.double().sum())
        n += target.numel()
    if n == 0:
        raise ValueError("validation set is empty")
    return {k: v / n for k, v in tot.items()}


# -- checkpoints ------------------------------------------------------------------------------------
def _optimizer_tensors(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    """Flatten an optimizer state dict: tensors (``optim.<param>.<key>``) and JSON (hyper-parameters and
    non-tensor state), so a checkpoint needs no pickle."""
    import torch

    sd = opt.state_dict()
    tensors, scalars = {}, {}
    for pid, state in sd["state"].items():
        for k, v in state.items():
            if isinstance(v, torch.Tensor):
                tensors[f"optim.{pid}.{k}"] = v.detach().clone().contiguous()
            else:
                scalars[f"{pid}.{k}"] = v
    return tensors, {"param_groups": sd["param_groups"], "scalars": scalars}


def _optimizer_state(tensors: dict[str, torch.Tensor], meta: dict) -> dict:
    state: dict[int, dict] = {}
    for name, v in tensors.items():
        if name.startswith("optim."):
            _, pid, key = name.split(".", 2)
            state.setdefault(int(pid), {})[key] = v
    for name, v in meta["scalars"].items():
        pid, key = name.split(".", 1)
        state.setdefault(int(pid), {})[key] = v
    return {"state": state, "param_groups": meta["param_groups"]}


def _args_json(args: Args) -> dict:
    return {k: (str(v) if isinstance(v, Path) else v) for k, v in dataclasses.asdict(args).items()}


def save_checkpoint(out: Path, tensors: dict[str, torch.Tensor], state: dict) -> Path:
    """Write ``checkpoint-<step>.safetensors`` then repoint ``checkpoint.json`` at it (both atomically), then
    delete the previous tensors file. A crash at any point leaves ``checkpoint.json`` naming a complete
    tensors file whose SHA-256 it records; loading reads tensors with safetensors and the rest as JSON, so
    nothing is unpickled."""
    from safetensors.torch import save

    blob = save({k: v.contiguous() for k, v in tensors.items()})
    name = f"checkpoint-{state['step']:09d}.safetensors"
    atomic_write(out / name, blob)
    state = {
        "format": CHECKPOINT_FORMAT,
        "format_version": CHECKPOINT_VERSION,
        **state,
        "weights": name,
        "weights_sha256": hashlib.sha256(blob).hexdigest(),
    }
    text = json.dumps(state, indent=2, sort_keys=True).encode()
    atomic_write(out / CHECKPOINT_JSON, text)
    for old in out.glob("checkpoint-*.safetensors"):
        if old.name != name:
            old.unlink()
    return out / CHECKPOINT_JSON


def load_checkpoint(out: Path) -> tuple[dict[str, torch.Tensor], dict]:
    """``(tensors, state)`` of ``out/checkpoint.json``; clear errors on a missing or corrupt checkpoint."""
    from safetensors.torch import load

    path = out / CHECKPOINT_JSON
    if not path.is_file():
        raise CheckpointError(f"{out}: no {CHECKPOINT_JSON} to resume from")
    try:
        state = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise CheckpointError(f"{path}: not valid JSON ({err})") from err
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: not a train_filter checkpoint")
    if state.get("format_version") != CHECKPOINT_VERSION:
        raise CheckpointError(
            f"{path}: checkpoint version {state.get('format_version')!r}, expected {CHECKPOINT_VERSION}"
        )
    w_path = out / str(state.get("weights"))
    if not w_path.is_file():
        raise CheckpointError(f"{path}: its tensors file {w_path.name} is missing")
    blob = w_path.read_bytes()
    if hashlib.sha256(blob).hexdigest() != state.get("weights_sha256"):
        raise CheckpointError(f"{w_path}: checksum mismatch (truncated or corrupt)")
    try:
        return load(blob), state
    except Exception as err:  # safetensors raises its own error types on malformed files
        raise CheckpointError(f"{w_path}: unreadable safetensors file ({err})") from err


def _prefixed(prefix: str, module: nn.Module) -> dict[str, torch.Tensor]:
    return {f"{prefix}.{k}": v.detach().clone() for k, v in module.state_dict().items()}


def _unprefixed(prefix: str, tensors: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {k[len(prefix) + 1 :]: v for k, v in tensors.items() if k.startswith(prefix + ".")}


def _seed_of(*words: int) -> int:
    """A 63-bit seed derived from integers (numpy SeedSequence), independent streams per purpose/epoch."""
    return int(np.random.SeedSequence(list(words)).generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))


def _hardware() -> dict:
    import torch

    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "cpu_count": os.cpu_count(),
    }


def _check_args(args: Args) -> None:
    positive = (
        "epochs",
        "groups_per_batch",
        "moves_per_group",
        "warmup_steps",
        "checkpoint_every",
        "log_every",
    )
    for k in positive:
        v = getattr(args, k)
        if v < (0 if k == "warmup_steps" else 1):
            raise ArgumentError(f"{k}: expected a positive integer, got {v}")
    for k in ("lr", "transition_lr"):
        if not getattr(args, k) > 0:
            raise ArgumentError(f"{k}: expected a positive learning rate, got {getattr(args, k)}")
    if not args.obs_noise >= 0 or not math.isfinite(args.obs_noise):
        raise ArgumentError(f"obs_noise: expected a nonnegative standard deviation, got {args.obs_noise}")
    if args.max_minutes is not None and not args.max_minutes > 0:
        raise ArgumentError(f"max_minutes: expected a positive budget, got {args.max_minutes}")
    if args.stop_after_steps is not None and args.stop_after_steps < 0:
        raise ArgumentError(f"stop_after_steps: expected >= 0, got {args.stop_after_steps}")
    if args.kernel_size < 3 or args.kernel_size % 2 == 0:
        raise ArgumentError(
            f"kernel_size: expected an odd integer >= 3 (a one-pixel move must fit), got {args.kernel_size}"
        )
    if not 0.0 < args.val_fraction < 1.0:
        raise ArgumentError(f"val_fraction: expected a fraction in (0, 1), got {args.val_fraction}")
    for k in ("feature_dim", "base_channels", "depth", "obs_dim", "hidden"):
        if getattr(args, k) < 1:
            raise ArgumentError(f"{k}: expected a positive integer, got {getattr(args, k)}")
    for k in ("val_max_episodes", "train_max_episodes", "threads"):
        if getattr(args, k) is not None and getattr(args, k) < 1:
            raise ArgumentError(f"{k}: expected a positive integer or None, got {getattr(args, k)}")
    if Path(args.out).exists() and not Path(args.out).is_dir():
        raise ArgumentError(f"out: {args.out} exists and is not a directory")


# -- the run -------------------------------------------------------------------------------------------
def main(args: Args) -> dict:
    """Train, checkpoint, write ``filter/`` and ``train_summary.json``; returns the summary."""
    _check_args(args)
    import torch
    from torch import nn
    from torch.utils.tensorboard import SummaryWriter
    from tqdm import tqdm

    from analysis.dataset import MoveDataset, load_walks, split_episodes
    from tactile_bayes.histogram import HistogramFilter

    t_start = time.perf_counter()
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    torch.use_deterministic_algorithms(True)
    out = Path(args.out)
    if (out / CHECKPOINT_JSON).exists() and not args.resume:
        raise OutputExistsError(
            f"{out} already holds a checkpoint: pass --resume to continue it, or choose another --out"
        )

    walks = load_walks(args.data, require_complete=args.require_complete)
    grid = (walks.image_size, walks.image_size)
    train_eps, val_eps = split_episodes(walks, args.val_fraction, args.seed)
    if args.val_max_episodes is not None:
        val_eps = val_eps[: args.val_max_episodes]
    if args.train_max_episodes is not None:
        train_eps = train_eps[: args.train_max_episodes]
    train_ds, val_ds = MoveDataset(walks, train_eps), MoveDataset(walks, val_eps)
    m = min(args.moves_per_group, walks.moves_per_episode)
    if m < 1:
        raise ValueError(f"{args.data}: episodes have no moves")
    steps_per_epoch = (walks.moves_per_episode // m) * math.ceil(len(train_eps) / args.groups_per_batch)
    total_steps = steps_per_epoch * args.epochs

    torch.manual_seed(args.seed)
    model, transition = build_models(args, walks.image_size, walks.tau, reading_scale(walks, train_eps))
    opt = torch.optim.AdamW(
        [
            {"params": list(model.parameters()), "lr": args.lr, "weight_decay": args.weight_decay},
            {"params": list(transition.parameters()), "lr": args.transition_lr, "weight_decay": 0.0},
        ]
    )
    aug_gen = torch.Generator().manual_seed(_seed_of(args.seed, 1))
    step, epoch, batch_in_epoch, elapsed_before = 0, 0, 0, 0.0
    commands: list = []  # every invocation of this run (the first one, then each --resume)
    best, history = None, []
    best_tensors: dict[str, torch.Tensor] = {}

    if args.resume:
        tensors, state = load_checkpoint(out)
        saved = {k: v for k, v in state["args"].items() if k not in RESUMABLE_OVERRIDES}
        now = {k: v for k, v in _args_json(args).items() if k not in RESUMABLE_OVERRIDES}
        if saved != now:
            diff = {
                k: (saved.get(k), now.get(k)) for k in set(saved) | set(now) if saved.get(k) != now.get(k)
            }
            raise CheckpointError(f"{out}: --resume with different arguments (checkpoint, now): {diff}")
        if state["model_config"] != model.config:
            raise CheckpointError(
                f"{out}: checkpointed model config {state['model_config']} differs from "
                f"{model.config} (different data?)"
            )
        if state["torch_threads"] != torch.get_num_threads():
            print(
                f"warning: checkpoint ran with {state['torch_threads']} torch threads, now "
                f"{torch.get_num_threads()}: the continuation will not be bit-identical",
                file=sys.stderr,
            )
        model.load_state_dict(_unprefixed("model", tensors))
        transition.load_state_dict(_unprefixed("transition", tensors))
        opt.load_state_dict(_optimizer_state(tensors, state["optimizer"]))
        aug_gen.set_state(tensors["rng.aug"])
        torch.set_rng_state(tensors["rng.torch"])
        best_tensors = {k: v for k, v in tensors.items() if k.startswith("best.")}
        step, epoch, batch_in_epoch = state["step"], state["epoch"], state["batch_in_epoch"]
        elapsed_before, best, history = state["elapsed_s"], state["best"], state["history"]
        commands = state["commands"]
    # the command line when run as `python -m analysis.train_filter`; the Args when called from Python
    launched_as_script = sys.argv[0].endswith("train_filter.py")
    commands.append(command_line() if launched_as_script else _args_json(args))

    def checkpoint() -> None:
        opt_tensors, opt_meta = _optimizer_tensors(opt)
        tensors = {
            **_prefixed("model", model),
            **_prefixed("transition", transition),
            **opt_tensors,
            **best_tensors,
            "rng.aug": aug_gen.get_state(),
            "rng.torch": torch.get_rng_state(),
        }
        save_checkpoint(
            out,
            tensors,
            {
                "args": _args_json(args),
                "step": step,
                "epoch": epoch,
                "batch_in_epoch": batch_in_epoch,
                "steps_per_epoch": steps_per_epoch,
                "elapsed_s": elapsed_before + time.perf_counter() - t_start,
                "best": best,
                "history": history,
                "commands": commands,
                "optimizer": opt_meta,
                "model_config": model.config,
                "transition_config": transition.config,
                "torch_threads": torch.get_num_threads(),
            },
        )

    out.mkdir(parents=True, exist_ok=True)  # only now: a run refused above leaves no empty --out behind
    writer = SummaryWriter(str(out / "tb"), purge_step=step if args.resume else None)
    bar = tqdm(
        total=total_steps,
        initial=step,
        disable=not args.progress,
        desc=f"train {args.model}",
        dynamic_ncols=True,
    )
    steps_this_run, stopped = 0, None
    val_groups = max(1, 128 // m)
    try:
        while epoch < args.epochs:
            plan = train_ds.plan(
                args.groups_per_batch, m, torch.Generator().manual_seed(_seed_of(args.seed, 2, epoch))
            )
            model.train()
            while batch_in_epoch < len(plan):
                if args.stop_after_steps is not None and steps_this_run >= args.stop_after_steps:
                    stopped = "stop_after_steps"
                elif args.max_minutes is not None and time.perf_counter() - t_start > 60 * args.max_minutes:
                    stopped = "max_minutes"
                if stopped:
                    break
                for group, base in zip(opt.param_groups, (args.lr, args.transition_lr), strict=True):
                    group["lr"] = learning_rate(base, step, total_steps, args.warmup_steps)
                obs_loss, trans_loss = losses(
                    model, transition, train_ds.batch(*plan[batch_in_epoch]), grid, args.obs_noise, aug_gen
                )
                opt.zero_grad(set_to_none=True)
                (obs_loss + trans_loss).backward()
                if args.grad_clip > 0:
                    nn.utils.clip_grad_norm_(model.parameters(), args.grad_clip)
                opt.step()
                step, batch_in_epoch, steps_this_run = step + 1, batch_in_epoch + 1, steps_this_run + 1
                bar.update(1)
                if step % args.log_every == 0:
                    writer.add_scalar("train/obs_nll", float(obs_loss.detach()), step)
                    writer.add_scalar("train/transition_nll", float(trans_loss.detach()), step)
                    writer.add_scalar("train/lr", opt.param_groups[0]["lr"], step)
                    bar.set_postfix(obs_nll=f"{float(obs_loss.detach()):.3f}", epoch=epoch)
                if step % args.checkpoint_every == 0 and batch_in_epoch < len(plan):
                    checkpoint()
            if stopped:
                break
            model.eval()
            val = validate(model, transition, val_ds, grid, val_groups, m)
            for k, v in val.items():
                writer.add_scalar(f"val/{k}", v, step)
            history.append({"epoch": epoch, "step": step, **val})
            if best is None or val["nll"] < best["nll"]:
                best = {"epoch": epoch, "step": step, **val}
                best_tensors = {**_prefixed("best.model", model), **_prefixed("best.transition", transition)}
            bar.write(
                f"epoch {epoch}: val nll {val['nll']:.4f} top1 {val['top1']:.3f} within1 {val['within1']:.3f} "
                f"transition nll {val['transition_nll']:.4f} (uniform nll {math.log(grid[0] * grid[1]):.4f})"
            )
            epoch, batch_in_epoch = epoch + 1, 0
            checkpoint()
        if stopped:
            checkpoint()
    finally:
        bar.close()
        writer.close()

    # the filter: the best epoch by validation NLL, else (stopped before any epoch ended) the current weights
    final_val = best
    if best_tensors:
        model.load_state_dict(_unprefixed("best.model", best_tensors))
        transition.load_state_dict(_unprefixed("best.transition", best_tensors))
    else:
        model.eval()
        final_val = {
            "epoch": epoch,
            "step": step,
            "partial_epoch": True,
            **validate(model, transition, val_ds, grid, val_groups, m),
        }
    summary = {
        "commands": commands,
        "args": _args_json(args),
        "completed": stopped is None,
        "stopped": stopped,
        "data": {
            "path": str(args.data),
            "scene": walks.meta.get("scene"),
            "episodes": walks.num_episodes,
            "train_episodes": int(len(train_eps)),
            "val_episodes": int(len(val_eps)),
            "moves_per_episode": walks.moves_per_episode,
            "train_moves": len(train_ds),
            "val_moves": len(val_ds),
            "image_size": walks.image_size,
            "tau": walks.tau,
            "transition_noise": walks.meta.get("transition_noise"),
            "observation_noise": walks.meta.get("observation_noise"),
        },
        "epochs": epoch,
        "steps": step,
        "steps_per_epoch": steps_per_epoch,
        "wall_time_s": elapsed_before + time.perf_counter() - t_start,
        "hardware": _hardware(),
        "model": {
            "type": type(model).__name__,
            "config": model.config,
            "parameters": sum(p.numel() for p in model.parameters()),
        },
        "transition": {"type": type(transition).__name__, "config": transition.config},
        "uniform_nll": math.log(grid[0] * grid[1]),
        "val": final_val,
        "history": history,
    }
    HistogramFilter(transition.eval(), model.eval()).save_pretrained(
        out / "filter",
        metadata={
            "trained_by": "analysis.train_filter",
            "data": summary["data"],
            "val": final_val,
            "epochs": epoch,
            "steps": step,
            "wall_time_s": summary["wall_time_s"],
            "hardware": summary["hardware"],
        },
    )
    text = json.dumps(summary, indent=2, sort_keys=True).encode()
    atomic_write(out / "train_summary.json", text)
    return summary


if __name__ == "__main__":
    run(main, Args, prog="python -m analysis.train_filter")
