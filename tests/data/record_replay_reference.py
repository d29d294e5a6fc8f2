"""Record what the replay loops gave before :func:`tactile_bayes.replay_walks` replaced them (issue 8).

``replay_reference.json`` was written by this script run against the tree as it was before the change::

    PYTHONPATH=<old tree> python tests/data/record_replay_reference.py --out tests/data/replay_reference.json

On the walk recorded in ``fast_filter_reference.npz`` (2 episodes, 20 moves) it stores: the metrics of
``analysis.filter_eval.run_filter`` for every filter but the oracle (timings left out), the table of
``analysis.calibrate_filter.evaluate_scale`` at three temperatures with and without the drawer prior,
and SHA-256 digests of the log-beliefs after every action of the two loops those scripts ran (five
moves per ``step_moves`` call; one ``step`` per move), so ``tests/test_replay.py`` can check the new
function bit for bit.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import tempfile
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import torch

WALK = Path(__file__).parent / "fast_filter_reference.npz"
FILTERS = ("learned-factorized", "learned-unet", "particle", "kalman", "ukf", "uniform")
SCALES = (0.1, 0.35, 1.0)
PRIOR_WINDOWS = (None, 11)
TIMINGS = ("update_ms", "seconds")


def digest(t: torch.Tensor) -> str:
    a = np.ascontiguousarray(t.detach().cpu().numpy())
    return hashlib.sha256(str(a.dtype).encode() + str(a.shape).encode() + a.tobytes()).hexdigest()


def load_walk() -> dict[str, np.ndarray]:
    with np.load(WALK) as z:
        return {k: z[f"walk/{k}"] for k in ("depth", "actions", "tactile", "pixels")}


def eval_args(batch: int):
    from analysis import filter_eval

    # the particle filter's generator is seeded from args.seed; the walk itself is given
    return filter_eval.Args(batch=batch, particles=64, seed=11)


def walks_view(walk: dict[str, np.ndarray]) -> SimpleNamespace:
    """What ``evaluate_scale`` reads of a ``analysis.dataset`` walks collection."""
    return SimpleNamespace(
        depth=walk["depth"],
        pixels=walk["pixels"],
        actions=walk["actions"],
        tactile=walk["tactile"],
        moves_per_episode=walk["actions"].shape[1],
        image_size=walk["depth"].shape[-1],
    )


def loop_digests(filt, walk: dict[str, np.ndarray], per_move: bool) -> list[str]:
    depth = torch.from_numpy(walk["depth"])
    acts = torch.from_numpy(walk["actions"].astype(np.int64))
    tact = torch.from_numpy(walk["tactile"])
    out = []
    with torch.inference_mode():
        filt.reset(depth)
        out.append(digest(filt.log_belief))
        for k in range(0, acts.shape[1], 5):
            if per_move:
                for j in range(k, k + 5):
                    filt.step(tact[:, j], acts[:, j])
            else:
                filt.step_moves(tact[:, k : k + 5], acts[:, k : k + 5])
            out.append(digest(filt.log_belief))
    return out


def record() -> dict:
    import tactile_bayes as tb
    from analysis import calibrate_filter, filter_eval

    torch.set_num_threads(1)
    walk = load_walk()
    ref: dict = {"filter_eval": {}, "calibrate": {}, "digests": {}}
    for batch in (1, 2):
        args = eval_args(batch)
        for name in FILTERS:
            res = filter_eval.run_filter(name, filter_eval.build_filter(name, args, walk), walk, args)
            ref["filter_eval"][f"{name}/batch{batch}"] = {k: v for k, v in res.items() if k not in TIMINGS}
    view = walks_view(walk)
    episodes = np.arange(walk["depth"].shape[0])
    for window in PRIOR_WINDOWS:
        filt = tb.load_pretrained("tabletop")
        with torch.inference_mode():
            for beta in SCALES:
                filt.likelihood_scale = beta
                got = calibrate_filter.evaluate_scale(filt, view, episodes, 1, window)
                ref["calibrate"][f"{beta:g}/window{window}"] = got
    for per_move in (False, True):
        for name in ("tabletop", "tabletop-unet"):
            key = f"{name}/{'step' if per_move else 'step_moves'}"
            ref["digests"][key] = loop_digests(tb.load_pretrained(name), walk, per_move)
    return ref


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path(__file__).parent / "replay_reference.json")
    out = p.parse_args().out
    blob = json.dumps(record(), indent=1, sort_keys=True).encode()
    fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.")
    with os.fdopen(fd, "wb") as f:
        f.write(blob)
    os.replace(tmp, out)
    print(f"wrote {out} ({len(blob) / 1e3:.1f} kB)")


if __name__ == "__main__":
    main()
