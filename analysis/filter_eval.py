"""Run the same random walks through every filter and compare them.

    python -m analysis.filter_eval --scene uncluttered --episodes 200 --json results/filters/filters_uncluttered.json

Each episode is a random walk of 32 actions = 160 one-pixel moves (:mod:`analysis.walks`; random
actions that keep the gripper on the table), recorded once and replayed through every filter, so all
filters see identical readings. Filters:

* ``learned-factorized``, ``learned-unet``: HistogramFilter with the trained ConvTransition and the
  factorized / U-Net observation model (``--factorized`` / ``--unet``: the shipped ``tabletop`` /
  ``tabletop-unet`` by default, or pretrained directories).
* ``particle``, ``kalman``, ``ukf``: the comparators, given the *same* learned observation model (the
  factorized one, tempered by the histogram filter's calibrated ``likelihood_scale``), so the
  comparison isolates the belief representation.
* ``oracle``: HistogramFilter with the exact motion model and :class:`envs.oracle.SimulatedObservationModel`
  (expected readings measured in the simulator on the episode's own scene). Not deployable: an upper
  reference for what image-conditioned models could reach.
* ``uniform``: never updates; the no-information baseline.

Written JSON: ``{"scene", "episodes", "seed", "filters": {NAME: {"success", "l1_error", "nll",
"update_ms", "success_curve", "calibration", "entropy"}}, "command", ...}`` where success = fraction
of episodes whose MAP cell is within L1 <= 1 of the truth after the last move, l1_error = mean final
L1 error (pixels), nll = mean -log belief(true cell) (capped at 50 nats), update_ms = mean wall time of
one batched ``step`` (predict + update) for ``--batch`` episodes at once, success_curve[k] = success
after action k (k = 0 is the prior), calibration = coverage of the 50/90/95 % credible regions.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

import tactile_bayes as tb
from tactile_bayes import metrics
from tactile_bayes.actions import MOVES_PER_ACTION
from tactile_bayes.atomic import atomic_write
from tactile_bayes.cli import UserError, command_line, require, require_noise_levels, run

from .walks import generate_walks

ALL_FILTERS = ("learned-factorized", "learned-unet", "particle", "kalman", "ukf", "oracle", "uniform")


@dataclasses.dataclass
class Args:
    scene: str = "uncluttered"
    """scene preset of the walks: uncluttered, cluttered or mesh"""
    episodes: int = 200
    """number of walks"""
    seed: int = 100_000
    """walk i uses environment seed seed + i (keep it away from the training seeds 0..N)"""
    filters: str = ",".join(ALL_FILTERS)
    """comma-separated filters to run (see the module docstring)"""
    json: Path | None = None
    """write the results here"""
    factorized: str = "tabletop"
    """learned factorized filter: a shipped name (tactile_bayes.available_pretrained()) or a directory"""
    unet: str = "tabletop-unet"
    """learned U-Net filter: a shipped name (the paper's U-Net f_O trained on the uncluttered walks ships as
    tabletop-unet) or a directory"""
    batch: int = 50
    """episodes run through a filter at once (the B of every update)"""
    particles: int = 1000
    """particles per episode for the particle filter"""
    transition_noise: float = 0.0
    """transition noise of the walks (and of the oracle's exact motion model)"""
    observation_noise: float = 0.0
    """std of Gaussian noise on the tactile readings of the walks"""
    actions: int = 32
    """actions per walk (5 pixel moves each)"""
    threads: int = 1
    """torch intra-op threads"""
    merge: bool = False
    """add to (or replace in) an existing --json of the same scene, episodes, seed and noise, so filters can
    be evaluated in separate runs on the same walks (they are regenerated bit for bit from the seeds)"""


def load_filter(name_or_path: str) -> tb.HistogramFilter:
    if name_or_path in tb.available_pretrained():
        return tb.load_pretrained(name_or_path)
    return tb.HistogramFilter.from_pretrained(name_or_path)


def build_filter(name: str, args: Args, walks: dict):
    """A filter, or for the oracle a function ``slice of episodes -> filter``."""
    if name == "learned-factorized":
        return load_filter(args.factorized)
    if name == "learned-unet":
        return load_filter(args.unet)
    if name in ("particle", "kalman", "ukf"):
        learned = load_filter(args.factorized)
        obs = learned.observation_model
        if name == "particle":
            comparator = tb.ParticleFilter(
                obs,
                num_particles=args.particles,
                transition_noise=args.transition_noise,
                generator=torch.Generator().manual_seed(args.seed),
                on_degenerate="reset",
            )
        else:
            cls = tb.KalmanFilter if name == "kalman" else tb.UnscentedKalmanFilter
            comparator = cls(obs, transition_noise=args.transition_noise, on_degenerate="reset")
        # the same (tempered) likelihood the learned histogram filter uses
        comparator.likelihood_scale = learned.likelihood_scale
        return comparator
    if name == "uniform":
        return PriorOnly(tb.ShiftTransition(args.transition_noise), tb.UniformObservation())
    if name == "oracle":
        from envs.oracle import SimulatedObservationModel

        def per_batch(sl: slice) -> tb.Filter:
            # the oracle's likelihood belongs to the episodes' own scenes: one model per batch of walks
            model = SimulatedObservationModel.from_seeds(
                args.scene,
                walks["seeds"][sl].tolist(),
                image_size=walks["depth"].shape[-1],
                tau=walks["tactile"].shape[-2],
                observation_noise=args.observation_noise,
                transition_noise=args.transition_noise,
            )
            # the oracle's noise model carries its own fitted tempering; the filter's stays at 1
            return tb.HistogramFilter(tb.ShiftTransition(args.transition_noise), model, on_degenerate="reset")

        return per_batch
    raise ValueError(f"unknown filter {name!r}; choose from {ALL_FILTERS}")


class PriorOnly(tb.HistogramFilter):
    """The no-information baseline: a histogram filter whose steps leave the belief at its prior."""

    def predict(self, action) -> PriorOnly:
        return self

    def update(self, observation, action) -> PriorOnly:
        return self

    def step(self, observation, action) -> PriorOnly:
        return self

    def step_moves(self, observations, actions, *, active=None) -> PriorOnly:
        return self


def run_filter(name: str, built, walks: dict, args: Args) -> dict:
    """Replay every walk through ``built`` (a filter, or the oracle's ``slice -> filter``) in batches of
    ``args.batch`` with :func:`tactile_bayes.replay_walks`, one action's moves per filter call as the
    environments step them; per-episode final metrics and a success curve. update_ms is the time per move."""
    e, t = walks["actions"].shape
    finals = {
        "success": [],
        "l1": [],
        "nll": [],
        "entropy": [],
        "cal": {q: [] for q in metrics.DEFAULT_LEVELS},
    }
    curve = np.zeros(t // MOVES_PER_ACTION + 1)
    step_times = []
    bar = tqdm(total=e * t, desc=f"{name:18s}", unit="move", leave=False)
    for lo in range(0, e, args.batch):
        sl = slice(lo, min(lo + args.batch, e))
        pixels = torch.from_numpy(walks["pixels"][sl].astype(np.int64))
        filt = built(sl) if callable(built) and not isinstance(built, tb.Filter) else built
        with torch.inference_mode():
            out = tb.replay_walks(
                filt,
                torch.from_numpy(walks["depth"][sl]),
                torch.from_numpy(walks["tactile"][sl]),
                torch.from_numpy(walks["actions"][sl].astype(np.int64)),
                states=pixels,
                metrics=["success"],
                moves_per_step=MOVES_PER_ACTION,
            )
            whole = out.moves % MOVES_PER_ACTION == 0  # records after a whole action (all, for walks)
            succ = out.metrics["success"][:, whole].sum(dim=0).numpy()
            curve[(out.moves[whole] // MOVES_PER_ACTION).numpy()] += succ
            if not isinstance(filt, PriorOnly):  # the no-information baseline makes no updates to time
                step_times.extend((out.seconds / out.moves.diff()).tolist())
            # the filter is left at the walks' final beliefs
            truth = pixels[:, -1]
            est = filt.map_estimate()
            bel, lb = filt.belief, filt.log_belief
            finals["success"].append(metrics.success(est, truth).numpy())
            finals["l1"].append(metrics.l1_error(est, truth).numpy())
            finals["nll"].append(metrics.nll(lb, truth).numpy())
            finals["entropy"].append(metrics.entropy(bel).numpy())
            for q, inside in metrics.calibration(bel, truth).items():
                finals["cal"][q].append(inside.numpy())
        bar.update((sl.stop - sl.start) * t)
    bar.close()
    cat = {k: np.concatenate(v) for k, v in finals.items() if k != "cal"}
    succ = cat["success"].astype(float)
    return {
        "success": float(succ.mean()),
        "success_stderr": float(succ.std(ddof=1) / math.sqrt(len(succ))) if len(succ) > 1 else None,
        "l1_error": float(cat["l1"].mean()),
        "nll": float(cat["nll"].mean()),
        "entropy": float(cat["entropy"].mean()),
        "update_ms": float(np.mean(step_times) * 1e3) if step_times else 0.0,
        "update_batch": args.batch,
        "success_curve": (curve / e).round(4).tolist(),
        "calibration": {f"{q:g}": float(np.concatenate(v).mean()) for q, v in finals["cal"].items()},
    }


def record_walks(args: Args) -> dict:
    recs = list(
        tqdm(
            generate_walks(
                args.scene,
                args.episodes,
                args.seed,
                actions=args.actions,
                transition_noise=args.transition_noise,
                observation_noise=args.observation_noise,
            ),
            total=args.episodes,
            desc=f"walks {args.scene}",
            unit="ep",
        )
    )
    return {k: np.stack([r[k] for r in recs]) for k in recs[0]}


def check_args(args: Args) -> list[str]:
    """The filter names to run, after checking every argument (raises ``ArgumentError``)."""
    names = [n.strip() for n in args.filters.split(",") if n.strip()]
    unknown = [n for n in names if n not in ALL_FILTERS]
    require(not unknown, f"--filters: unknown filters {unknown}; choose from {list(ALL_FILTERS)}")
    require(bool(names), f"--filters: expected at least one of {list(ALL_FILTERS)}")
    scenes = ("uncluttered", "cluttered", "mesh")
    require(args.scene in scenes, f"--scene: unknown scene {args.scene!r}; expected one of {list(scenes)}")
    for name in ("episodes", "batch", "particles", "actions", "threads"):
        v = getattr(args, name)
        require(v >= 1, f"--{name}: expected an integer >= 1, got {v}")
    require_noise_levels(args.transition_noise, args.observation_noise)
    needs = {"factorized": {"learned-factorized", "particle", "kalman", "ukf"}, "unet": {"learned-unet"}}
    for flag, users in needs.items():
        source = getattr(args, flag)
        if users & set(names) and source not in tb.available_pretrained():
            require(
                Path(source).is_dir(),
                f"--{flag}: {source!r} is neither a shipped filter {tb.available_pretrained()} nor a "
                "directory written by save_pretrained",
            )
    return names


def main(args: Args) -> dict:
    names = check_args(args)
    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    walks = record_walks(args)
    walk_s = time.perf_counter() - t0
    result = {
        "scene": args.scene,
        "episodes": args.episodes,
        "seed": args.seed,
        "moves_per_episode": int(walks["actions"].shape[1]),
        "transition_noise": args.transition_noise,
        "observation_noise": args.observation_noise,
        "filters": {},
        "command": command_line(),
        "hardware": {"machine": platform.machine(), "torch_threads": args.threads, "cpus": os.cpu_count()},
        "walk_seconds": round(walk_s, 1),
    }
    if args.merge and args.json and Path(args.json).exists():
        old = json.loads(Path(args.json).read_text())
        same = ("scene", "episodes", "seed", "transition_noise", "observation_noise", "moves_per_episode")
        clash = {k: (old.get(k), result[k]) for k in same if old.get(k) != result[k]}
        if clash:
            raise UserError(f"--merge: {args.json} holds other walks {clash}")
        result["filters"] = old["filters"]
        result["command"] = old["command"] + " ; " + result["command"]
    for name in names:
        t1 = time.perf_counter()
        filt = build_filter(name, args, walks)
        res = run_filter(name, filt, walks, args)
        res["seconds"] = round(time.perf_counter() - t1, 1)
        result["filters"][name] = res
        print(
            f"{args.scene:12s} {name:18s} success {res['success']:.3f}  L1 {res['l1_error']:6.2f}  "
            f"NLL {res['nll']:6.2f}  update {res['update_ms']:7.3f} ms (B={args.batch})",
            flush=True,
        )
        if args.json:
            atomic_write(
                args.json, json.dumps(result, indent=2).encode()
            )  # after every filter: a crash keeps what was measured
    return result


if __name__ == "__main__":
    run(main, Args, prog="python -m analysis.filter_eval")
