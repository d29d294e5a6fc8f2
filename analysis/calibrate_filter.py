"""Fit the likelihood temperature ``beta`` of a learned filter on held-out walks.

    python -m analysis.calibrate_filter --filter runs/factorized/filter --data data/uncluttered

The learned f_O is trained on single moves, but a filter multiplies 160 of them, and consecutive
readings along one path are correlated given the pixel (the fingers' deflection carries over), so the
product is overconfident: the belief collapses onto a wrong cell and the NLL of the truth explodes.
The tempered update ``bel_t = eta * f_O^beta * f_T(bel_{t-1})`` with one scalar ``beta`` is the cheapest
correction. ``beta`` is chosen on the *validation* episodes of the training split (held-out scenes,
the same split as ``analysis.train_filter``), minimising the mean NLL of the true pixel over the belief
after every action (so the belief is calibrated all along the episode, where a policy reads it, not
only at its end). The chosen value is written into the filter's config (atomically) together with
``calibration.json``: the NLL and success at every candidate.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import torch
import tyro

import tactile_bayes as tb
from tactile_bayes import metrics
from tactile_bayes._io import atomic_write

from .dataset import load_walks, split_episodes
from .walks import MOVES_PER_ACTION


@dataclasses.dataclass
class Args:
    filter: Path
    """pretrained filter directory to calibrate (rewritten in place with the chosen beta)"""
    data: Path
    """walks directory the filter was trained on"""
    scales: tuple[float, ...] = (0.03, 0.05, 0.08, 0.12, 0.18, 0.25, 0.35, 0.5, 0.7, 1.0)
    """candidate values of beta"""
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


def window_prior(start: torch.Tensor, size: int, window: int) -> torch.Tensor:
    """``(B, H, W)`` uniform over the ``window x window`` square centred on each ``start`` (clipped to the grid)."""
    if window < 1 or window % 2 == 0:
        raise ValueError(f"prior_window: expected an odd size >= 1, got {window}")
    r = torch.arange(size)
    half = window // 2
    rows = (r[None, :] - start[:, :1]).abs() <= half
    cols = (r[None, :] - start[:, 1:]).abs() <= half
    return (rows[:, :, None] & cols[:, None, :]).float()


def evaluate_scale(
    filt: tb.HistogramFilter, walks, episodes: np.ndarray, batch: int, prior_window: int | None = None
) -> dict[str, float]:
    """Mean NLL of the truth after every action, and final success, over ``episodes``."""
    nll_sum, n_nll, succ = 0.0, 0, []
    t = walks.moves_per_episode
    for lo in range(0, len(episodes), batch):
        idx = episodes[lo : lo + batch]
        pixels = torch.from_numpy(walks.pixels[idx].astype(np.int64))
        acts = torch.from_numpy(walks.actions[idx].astype(np.int64))
        tact = torch.from_numpy(walks.tactile[idx])
        prior = None if prior_window is None else window_prior(pixels[:, 0], walks.image_size, prior_window)
        filt.reset(torch.from_numpy(walks.depth[idx]), prior=prior)
        for k in range(t):
            filt.step(tact[:, k], acts[:, k])
            if (k + 1) % MOVES_PER_ACTION == 0:
                nll_sum += metrics.nll(filt.log_belief, pixels[:, k + 1]).sum().item()
                n_nll += len(idx)
        succ.append(metrics.success(filt.map_estimate(), pixels[:, -1]).numpy())
    return {"mean_nll": nll_sum / n_nll, "final_success": float(np.concatenate(succ).mean())}


def main(args: Args) -> dict:
    torch.set_num_threads(args.threads)
    walks = load_walks(args.data, require_complete=False)
    _, val_eps = split_episodes(walks, args.val_fraction, args.seed)
    val_eps = val_eps[: args.episodes]
    filt = tb.HistogramFilter.from_pretrained(args.filter)
    table = {}
    with torch.inference_mode():
        for beta in args.scales:
            filt.likelihood_scale = float(beta)
            table[f"{beta:g}"] = evaluate_scale(filt, walks, val_eps, args.batch, args.prior_window)
            print(
                f"beta {beta:5.3f}  mean NLL {table[f'{beta:g}']['mean_nll']:6.3f}  "
                f"final success {table[f'{beta:g}']['final_success']:.3f}",
                flush=True,
            )
    best = min(args.scales, key=lambda b: table[f"{b:g}"]["mean_nll"])
    filt.likelihood_scale = float(best)
    from tactile_bayes.pretrained import read_config

    meta = read_config(args.filter).get("metadata", {})
    meta["likelihood_scale_calibration"] = {
        "episodes": len(val_eps),
        "chosen": best,
        "prior_window": args.prior_window,
    }
    filt.save_pretrained(args.filter, metadata=meta)
    report = {
        "chosen_likelihood_scale": best,
        "validation_episodes": len(val_eps),
        "table": table,
        "command": "python -m analysis.calibrate_filter " + f"--filter {args.filter} --data {args.data}",
    }
    atomic_write(Path(args.filter) / "calibration.json", json.dumps(report, indent=2).encode())
    print(f"chose beta = {best}; wrote {args.filter}")
    return report


if __name__ == "__main__":
    main(tyro.cli(Args))
