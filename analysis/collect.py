"""Record random-walk episodes for training the filter's models.

    python -m analysis.collect --scene uncluttered --episodes 4000 --out data/uncluttered

Writes the ``tactile-bayes-walks`` format of :mod:`analysis.dataset`: ``meta.json`` and shards of
``--shard-size`` episodes, each written atomically. Interrupt it at any time and run the same command
again: complete shards are kept and the collection resumes with the next one (episode ``i`` always
comes from seed ``seed + i``, so a resumed collection equals an uninterrupted one). Run it again with a
larger ``--episodes`` and otherwise the same settings to extend a collection (the new episodes go to new
shards). Every argument is checked before anything is written, and nothing is written before the first
shard is complete, so a mistyped command leaves no directory behind to block the corrected one.

(With ``--transition-noise`` > 0, a walk pushed off the image is replaced by the candidate seed
``seed + i + k * episodes``, which depends on ``--episodes``: replaced walks of an extended collection
can differ from those of one collected at the final size in one go. Each walk's seed is in its shard.)
"""

from __future__ import annotations

import dataclasses
import json
import platform
import time
from pathlib import Path

from tactile_bayes.cli import UserError, command_line, require, require_noise_levels, run

SCENES = ("uncluttered", "cluttered", "mesh", "drawer")


@dataclasses.dataclass
class Args:
    out: Path
    """output directory (created with the first shard; an existing collection with the same settings is
    resumed, or extended when --episodes is larger)"""
    scene: str = "uncluttered"
    """scene preset: uncluttered (the paper trains on it only), cluttered, mesh, or drawer (drawer fronts)"""
    episodes: int = 4000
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


def check_args(args: Args) -> None:
    """Every argument, before anything is simulated or written (raises :class:`UserError`)."""
    require(args.scene in SCENES, f"--scene: unknown scene {args.scene!r}; expected one of {list(SCENES)}")
    for name in ("episodes", "actions", "shard_size", "num_envs", "image_size", "tau"):
        v = getattr(args, name)
        require(v >= 1, f"--{name.replace('_', '-')}: expected an integer >= 1, got {v}")
    require(args.seed >= 0, f"--seed: expected an integer >= 0, got {args.seed}")
    require_noise_levels(args.transition_noise, args.observation_noise)
    out = Path(args.out)
    require(not out.exists() or out.is_dir(), f"--out: {out} exists and is not a directory")


def _existing(out: Path, args: Args, settings: dict) -> tuple[dict | None, int, int]:
    """``(meta or None, complete shards, episodes in them)`` of what ``out`` holds; refuses a clash."""
    from .dataset import DatasetError, read_meta, read_shard, shard_paths

    if not (out / "meta.json").exists():
        if out.is_dir() and any(out.iterdir()):
            raise UserError(
                f"--out: {out} is not empty and holds no walks collection (no meta.json); "
                "choose a new or empty directory"
            )
        return None, 0, 0
    meta = read_meta(out)
    clash = {k: (meta.get(k), v) for k, v in settings.items() if k != "episodes" and meta.get(k) != v}
    if clash:
        raise UserError(
            f"{out} holds a collection with other settings (theirs, yours): {clash}; use another --out"
        )
    if args.episodes < meta["episodes"]:
        raise UserError(
            f"{out} holds a collection of {meta['episodes']} episodes; --episodes {args.episodes} would "
            f"shrink it (ask for {meta['episodes']} to resume it, or more to extend it)"
        )
    done_shards, done_eps = 0, 0
    for p in shard_paths(out):
        try:
            done_eps += int(read_shard(p, args.image_size, args.tau)["seeds"].shape[0])
        except DatasetError as err:
            raise UserError(f"{err}\nremove the damaged shard and run again to re-record it") from err
        done_shards += 1
    return meta, done_shards, done_eps


def main(args: Args) -> Path:
    check_args(args)
    import numpy as np
    from tqdm import tqdm

    from .dataset import write_meta, write_shard
    from .walks import generate_walks

    settings = _settings(args)
    out = Path(args.out)
    meta, done_shards, start_ep = _existing(out, args, settings)
    command = command_line()
    new_meta = {**settings, "command": command, "python": platform.python_version()}
    if meta is not None:
        new_meta = {k: v for k, v in meta.items() if k not in ("format", "format_version")}
        if meta["episodes"] != args.episodes:  # extending: record the new total and how it came about
            new_meta["episodes"] = args.episodes
            new_meta["extended"] = [*meta.get("extended", []), {"from": meta["episodes"], "command": command}]
            write_meta(out, new_meta)
    if start_ep >= args.episodes:
        print(f"{out}: complete ({args.episodes} episodes)")
        return out
    if start_ep:
        print(f"{out}: resuming at episode {start_ep} ({done_shards} shards present)")
    t0 = time.perf_counter()
    buffer: list[dict] = []
    shard, recorded = done_shards, start_ep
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
        if len(buffer) == args.shard_size or recorded + len(buffer) == args.episodes:
            if meta is None:  # the collection exists on disk from its first complete shard on
                write_meta(out, new_meta)
                meta = new_meta
            arrays = {k: np.stack([b[k] for b in buffer]) for k in buffer[0]}
            write_shard(out, shard, arrays)
            shard += 1
            recorded += len(buffer)
            buffer = []
    bar.close()
    elapsed = time.perf_counter() - t0
    stats = {"episodes_recorded_this_run": args.episodes - start_ep, "seconds": round(elapsed, 1)}
    print(json.dumps(stats))
    return out


if __name__ == "__main__":
    run(main, Args, prog="python -m analysis.collect")
