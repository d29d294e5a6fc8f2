"""Record random-walk episodes for training the filter's models.

    python -m analysis.collect --scene uncluttered --episodes 2000 --out data/uncluttered

Writes the ``tactile-bayes-walks`` format of :mod:`analysis.dataset`: ``meta.json`` and shards of
``--shard-size`` episodes, each written atomically. Interrupt it at any time and run the same command
again: complete shards are kept and the collection resumes with the next one (episode ``i`` always
comes from seed ``seed + i``, so a resumed collection equals an uninterrupted one).
"""

from __future__ import annotations

import dataclasses
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
import tyro
from tqdm import tqdm

from .dataset import DatasetError, read_meta, read_shard, shard_paths, write_meta, write_shard
from .walks import generate_walks


@dataclasses.dataclass
class Args:
    out: Path
    """output directory (created; an existing collection with the same settings is resumed)"""
    scene: str = "uncluttered"
    """scene preset: uncluttered (the paper trains on it only), cluttered, mesh, or drawer (drawer fronts)"""
    episodes: int = 2000
    """episodes to record in total"""
    seed: int = 0
    """episode i uses environment seed seed + i"""
    actions: int = 32
    """agent actions per episode (5 pixel moves each)"""
    shard_size: int = 100
    """episodes per shard file"""
    num_envs: int = 8
    """episodes simulated at once (batched MuJoCo rollout)"""
    transition_noise: float = 0.0
    """probability that a pixel move goes in another direction than commanded"""
    observation_noise: float = 0.0
    """std of Gaussian noise added to every tactile reading (rad/s)"""
    image_size: int = 64
    """depth image side in pixels"""
    tau: int = 16
    """samples per finger and pixel move"""


def _settings(args: Args) -> dict:
    return {
        "scene": args.scene,
        "episodes": args.episodes,
        "seed": args.seed,
        "actions_per_episode": args.actions,
        "shard_size": args.shard_size,
        "transition_noise": args.transition_noise,
        "observation_noise": args.observation_noise,
        "image_size": args.image_size,
        "tau": args.tau,
    }


def main(args: Args) -> Path:
    if args.episodes < 1 or args.shard_size < 1:
        raise SystemExit("--episodes and --shard-size must be >= 1")
    settings = _settings(args)
    out = Path(args.out)
    done_shards = 0
    if (out / "meta.json").exists():
        meta = read_meta(out)
        clash = {k: (meta.get(k), v) for k, v in settings.items() if meta.get(k) != v}
        if clash:
            raise SystemExit(f"{out} holds a collection with other settings {clash}; use another --out")
        for p in shard_paths(out):
            try:
                read_shard(p, args.image_size, args.tau)
            except DatasetError as err:
                raise SystemExit(f"{err}\nremove the damaged shard and run again to re-record it") from err
            done_shards += 1
    else:
        write_meta(out, {**settings, "command": " ".join(sys.argv), "python": platform.python_version()})
    start_ep = done_shards * args.shard_size
    if start_ep >= args.episodes:
        print(f"{out}: complete ({args.episodes} episodes)")
        return out
    if start_ep:
        print(f"{out}: resuming at episode {start_ep} ({done_shards} shards present)")
    t0 = time.perf_counter()
    buffer: list[dict] = []
    shard = done_shards
    bar = tqdm(total=args.episodes, initial=start_ep, unit="ep", desc=f"collect {args.scene}")
    for rec in generate_walks(
        args.scene,
        args.episodes,
        args.seed,
        actions=args.actions,
        num_envs=args.num_envs,
        transition_noise=args.transition_noise,
        observation_noise=args.observation_noise,
        image_size=args.image_size,
        tau=args.tau,
        first_episode=start_ep,
    ):
        buffer.append(rec)
        bar.update(1)
        if (
            len(buffer) == args.shard_size
            or start_ep + (shard - done_shards) * args.shard_size + len(buffer) == args.episodes
        ):
            arrays = {k: np.stack([b[k] for b in buffer]) for k in buffer[0]}
            write_shard(out, shard, arrays)
            shard += 1
            buffer = []
    bar.close()
    elapsed = time.perf_counter() - t0
    stats = {"episodes_recorded_this_run": args.episodes - start_ep, "seconds": round(elapsed, 1)}
    print(json.dumps(stats))
    return out


if __name__ == "__main__":
    main(tyro.cli(Args))
