"""Fit the likelihood temperature ``beta`` of a learned filter on held-out walks.

    python -m analysis.calibrate_filter --filter runs/factorized/filter --data data/uncluttered

The learned f_O is trained on single moves, but a filter multiplies 160 of them, and consecutive
readings along one path are correlated given the pixel (the fingers' deflection carries over), so the
product is overconfident: the belief collapses onto a wrong cell and the NLL of the truth explodes.
The tempered update ``bel_t = eta * f_O^beta * f_T(bel_{t-1})`` with one scalar ``beta`` is the cheapest
correction. ``beta`` is chosen on the *validation* episodes of the training split (held-out scenes,
the same split as ``analysis.train_filter``), minimising the mean NLL of the true pixel over the belief
after every action (so the belief is calibrated all along the episode, where a policy reads it, not
only at its end). The chosen value is written into the filter's config together with
``calibration.json`` (the NLL and success at every candidate, and the full command). The new directory is
written beside the filter, reloaded, and only then swapped in file by file with atomic renames (the
config last), so a failure at any point leaves the original filter loadable.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Annotated

import tyro

from tactile_bayes.cli import command_line, require, run


@dataclasses.dataclass
class Args:
    filter: Path
    """pretrained filter directory to calibrate (updated with the chosen beta once the result reloads)"""
    data: Path
    """walks directory the filter was trained on"""
    likelihood_scales: Annotated[tuple[float, ...], tyro.conf.arg(aliases=("--scales",))] = (
        0.03,
        0.05,
        0.08,
        0.12,
        0.18,
        0.25,
        0.35,
        0.5,
        0.7,
        1.0,
    )
    """candidate values of beta, the filter's likelihood_scale (--scales: the old spelling, still read)"""
    episodes: int = 100
    """validation episodes to use (the first ones of the held-out split)"""
    val_fraction: float = 0.1
    """must match the training run's split"""
    seed: int = 0
    """must match the training run's split seed"""
    batch: int = 50
    """episodes per filter batch"""
    threads: int = 1
    """torch intra-op threads"""
    prior_window: int | None = None
    """calibrate under the drawer task's prior: uniform over this odd-sized square window centred on the
    walk's true start pixel (DrawerOpening-v0 uses 11); None: uniform over the image (the tabletop tasks)"""


def window_prior(start, size: int, window: int):
    """``(B, H, W)`` uniform over the ``window x window`` square centred on each ``start`` (clipped to the grid)."""
    import torch

    if window < 1 or window % 2 == 0:
        raise ValueError(f"prior_window: expected an odd size >= 1, got {window}")
    r = torch.arange(size)
    half = window // 2
    rows = (r[None, :] - start[:, :1]).abs() <= half
    cols = (r[None, :] - start[:, 1:]).abs() <= half
    return (rows[:, :, None] & cols[:, None, :]).float()


def evaluate_likelihood_scale(
    filt, walks, episodes, batch: int, prior_window: int | None = None
) -> dict[str, float]:
    """Mean NLL of the truth after every action, and final success, over ``episodes`` (replayed with
    :func:`tactile_bayes.replay_walks`, one ``step`` per move, ``batch`` episodes at a time)."""
    import numpy as np
    import torch

    import tactile_bayes as tb
    from tactile_bayes.actions import MOVES_PER_ACTION

    nll_sum, n_nll, succ = 0.0, 0, []
    for lo in range(0, len(episodes), batch):
        idx = episodes[lo : lo + batch]
        pixels = torch.from_numpy(walks.pixels[idx].astype(np.int64))
        prior = None if prior_window is None else window_prior(pixels[:, 0], walks.image_size, prior_window)
        out = tb.replay_walks(
            filt,
            torch.from_numpy(walks.depth[idx]),
            torch.from_numpy(walks.tactile[idx]),
            torch.from_numpy(walks.actions[idx].astype(np.int64)),
            prior=prior,
            states=pixels,
            metrics=("nll", "success"),
        )
        after_action = (out.moves > 0) & (out.moves % MOVES_PER_ACTION == 0)
        for col in after_action.nonzero().flatten().tolist():  # summed in the order the old loop used
            nll_sum += out.metrics["nll"][:, col].sum().item()
            n_nll += len(idx)
        succ.append(out.metrics["success"][:, -1].numpy())
    return {"mean_nll": nll_sum / n_nll, "final_success": float(np.concatenate(succ).mean())}


def check_args(args: Args) -> None:
    """Every argument, before any work (raises :class:`UserError`)."""
    require(len(args.likelihood_scales) > 0, "--likelihood-scales: expected at least one candidate beta")
    bad = [b for b in args.likelihood_scales if not (math.isfinite(b) and b > 0)]
    require(not bad, f"--likelihood-scales: every beta must be a positive finite number, got {bad}")
    for name in ("episodes", "batch", "threads"):
        v = getattr(args, name)
        require(v >= 1, f"--{name}: expected an integer >= 1, got {v}")
    require(
        0.0 < args.val_fraction < 1.0,
        f"--val-fraction: expected a fraction in (0, 1), got {args.val_fraction}",
    )
    w = args.prior_window
    require(w is None or (w >= 1 and w % 2 == 1), f"--prior-window: expected an odd size >= 1, got {w}")
    require(Path(args.filter).is_dir(), f"--filter: {args.filter} is not a directory (a pretrained filter)")
    require(Path(args.data).is_dir(), f"--data: {args.data} is not a directory (a walks collection)")


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def replace_directory_files(new: Path, old: Path, last: str) -> None:
    """Move every file of ``new`` over its namesake in ``old`` with ``os.replace`` (atomic per file),
    ``last`` at the end, skipping files whose bytes are unchanged."""
    names = sorted((p.name for p in new.iterdir() if p.is_file()), key=lambda n: n == last)
    for name in names:
        src, dst = new / name, old / name
        if dst.is_file() and _sha(dst) == _sha(src):
            continue
        os.replace(src, dst)


def main(args: Args) -> dict:
    check_args(args)
    import torch

    import tactile_bayes as tb
    from tactile_bayes.pretrained import CONFIG_NAME, read_config

    from .dataset import load_walks, split_episodes

    torch.set_num_threads(args.threads)
    filt = tb.HistogramFilter.from_pretrained(args.filter)  # a filter that does not load is refused first
    walks = load_walks(args.data, require_complete=False)
    _, val_eps = split_episodes(walks, args.val_fraction, args.seed)
    val_eps = val_eps[: args.episodes]
    table = {}
    with torch.inference_mode():
        for beta in args.likelihood_scales:
            filt.likelihood_scale = float(beta)
            table[f"{beta:g}"] = evaluate_likelihood_scale(
                filt, walks, val_eps, args.batch, args.prior_window
            )
            print(
                f"beta {beta:5.3f}  mean NLL {table[f'{beta:g}']['mean_nll']:6.3f}  "
                f"final success {table[f'{beta:g}']['final_success']:.3f}",
                flush=True,
            )
    best = min(args.likelihood_scales, key=lambda b: table[f"{b:g}"]["mean_nll"])
    filt.likelihood_scale = float(best)
    meta = read_config(args.filter).get("metadata", {})
    meta["likelihood_scale_calibration"] = {
        "episodes": len(val_eps),
        "chosen": best,
        "prior_window": args.prior_window,
    }
    report = {
        "chosen_likelihood_scale": best,
        "validation_episodes": len(val_eps),
        "table": table,
        "command": command_line(),
        "argv": list(sys.argv),
    }
    target = Path(args.filter)
    staging = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}.calibrating-"))
    try:
        for p in target.iterdir():  # files the filter directory holds besides the two pretrained ones
            if p.is_file():
                shutil.copy2(p, staging / p.name)
        filt.save_pretrained(staging, metadata=meta)
        (staging / "calibration.json").write_text(json.dumps(report, indent=2))
        reloaded = tb.HistogramFilter.from_pretrained(staging)
        if reloaded.likelihood_scale != float(best):
            raise RuntimeError(f"calibrated filter reloads with beta {reloaded.likelihood_scale}, not {best}")
        replace_directory_files(staging, target, last=CONFIG_NAME)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    print(f"chose beta = {best}; wrote {args.filter}")
    return report


if __name__ == "__main__":
    run(main, Args, prog="python -m analysis.calibrate_filter")
