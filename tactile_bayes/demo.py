"""Localisation on a synthetic grid with a known likelihood: ``python -m tactile_bayes.demo``.

A probe that cannot see itself walks over a synthetic 64x64 "depth image" (a flat table with a few
boxes and discs on it) and reads the height under it with Gaussian noise, once per pixel move. A
:class:`~tactile_bayes.HistogramFilter` with the exact motion model and the exact likelihood starts
from a uniform belief; the demo prints how the belief collapses and writes a belief-sequence PNG.
No simulator and no trained weights are needed: it checks that the library works end to end.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import torch

from . import HistogramFilter, ShiftTransition, metrics
from .actions import MOVE_DELTAS
from .base import torch_threads
from .cli import run
from .observation import GaussianHeightObservation


@dataclasses.dataclass
class Args:
    steps: int = 32
    """agent actions; each is 5 one-pixel moves with a filter update after every move (the paper's setting)"""
    size: int = 64
    """grid side in pixels"""
    sigma: float = 0.05
    """standard deviation of the height reading (the image is in [0, 1])"""
    transition_noise: float = 0.05
    """probability that a pixel move goes in one of the three other directions"""
    seed: int = 0
    """seed of the scene, the walk and the readings"""
    out: Path = Path("demo_belief.png")
    """where to write the belief-sequence figure"""
    frames: int = 8
    """how many beliefs the figure shows"""
    threads: int | None = 1
    """torch intra-op threads while the filter runs, restored afterwards (None: torch's setting); one is
    fastest for these small tensors (see tactile_bayes.base.torch_threads)"""


def synthetic_scene(size: int, rng: np.random.Generator) -> np.ndarray:
    """A table (0) with 10-14 boxes and discs of distinct heights 0.2-1.0, as a float32 image in [0, 1]."""
    img = np.zeros((size, size), dtype=np.float32)
    rr, cc = np.mgrid[0:size, 0:size]
    for h in rng.permutation(np.linspace(0.2, 1.0, rng.integers(10, 15))):
        r0, c0 = rng.uniform(0.1, 0.9, 2) * size
        half = rng.uniform(0.06, 0.16, 2) * size
        if rng.random() < 0.5:
            mask = (np.abs(rr - r0) <= half[0]) & (np.abs(cc - c0) <= half[1])
        else:
            mask = (rr - r0) ** 2 + (cc - c0) ** 2 <= half[0] ** 2
        img[mask] = np.maximum(img[mask], h)
    return img


def main(args: Args) -> dict:
    rng = np.random.default_rng(args.seed)
    image = synthetic_scene(args.size, rng)
    pixel = rng.integers(0, args.size, 2)
    filt = HistogramFilter(ShiftTransition(args.transition_noise), GaussianHeightObservation(args.sigma))
    filt.reset(torch.from_numpy(image)[None])
    frames_at = set(np.linspace(0, args.steps, args.frames).round().astype(int).tolist())
    beliefs, truths, estimates, titles = [], [], [], []

    def snapshot(t: int) -> None:
        beliefs.append(filt.belief[0].numpy().copy())
        truths.append(pixel.copy())
        estimates.append(filt.map_estimate()[0].numpy())
        titles.append(f"step {t}  H={filt.entropy()[0]:.2f}")

    snapshot(0)
    start = time.perf_counter()
    with torch.inference_mode(), torch_threads(args.threads):
        for t in range(1, args.steps + 1):
            action = int(rng.integers(0, 4))
            for _ in range(5):
                moved = (
                    action
                    if rng.random() >= args.transition_noise
                    else int(rng.choice([b for b in range(4) if b != action]))
                )
                nxt = pixel + MOVE_DELTAS[moved]
                if (0 <= nxt).all() and (nxt < args.size).all():  # off-grid moves stay put
                    pixel = nxt
                reading = image[pixel[0], pixel[1]] + rng.normal(0.0, args.sigma)
                filt.step(torch.tensor([reading], dtype=torch.float32), torch.tensor([action]))
            err = metrics.l1_error(filt.map_estimate(), torch.from_numpy(pixel)[None].long()).item()
            print(f"step {t:3d}  entropy {filt.entropy()[0]:6.3f} nats  MAP L1 error {err:3d} px", flush=True)
            if t in frames_at:
                snapshot(t)
    elapsed = time.perf_counter() - start
    from .plotting import plot_belief_sequence

    plot_belief_sequence(
        np.stack(beliefs),
        image,
        np.stack(truths),
        np.stack(estimates),
        titles=titles,
        ncols=min(4, len(beliefs)),
        path=args.out,
        suptitle="Histogram filter on a synthetic grid (green: truth, cyan: MAP)",
    )
    summary = metrics.summarise(filt.belief, filt.log_belief, torch.from_numpy(pixel)[None].long())
    print(
        f"final: success(eps=1)={summary['success']:.0f}  L1={summary['l1_error']:.0f} px  "
        f"NLL={summary['nll']:.2f}  ({5 * args.steps / elapsed:.0f} filter updates/s)"
    )
    print(f"wrote {args.out}")
    return summary


if __name__ == "__main__":
    run(main, Args, prog="python -m tactile_bayes.demo")
