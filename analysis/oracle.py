"""The simulator oracle on recorded walks: fit its noise model, and score the histogram filter that uses it.

    python -m analysis.oracle fit --scene uncluttered --episodes 48 --seed 500000 --max-evaluations 100
    python -m analysis.oracle evaluate --scene uncluttered --episodes 100 --seed 800000

Both record ``--episodes`` random walks from ``--seed`` on (:func:`analysis.walks.generate_walks`) and
sweep the simulator on their own scenes (:class:`envs.oracle.SimulatedObservationModel`). ``fit`` then
fits the oracle's noise model to the walks (:func:`fit_noise_model`) and prints the fitted values;
``evaluate`` replays the walks through ``HistogramFilter(ShiftTransition(0), oracle)`` with the shipped
:data:`envs.oracle.DEFAULT_NOISE`, ``--batch`` episodes per oracle, and prints the filter's scores
(:func:`filter_scores`) as JSON. The shipped noise model's fit and the scores per scene preset are in
REPRODUCTION.md ("The simulator oracle"), next to their commands.

This module imports torch, MuJoCo and the oracle only when it runs, so that ``--help`` answers at once.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Annotated, Literal

import numpy as np
import tyro

from tactile_bayes.cli import require, run

if TYPE_CHECKING:
    from envs.oracle import NoiseModel, SimulatedObservationModel

PROG = "python -m analysis.oracle"
Scene = Literal["uncluttered", "cluttered", "mesh"]
# Where fit_noise_model starts: a loose guess of 0.05 rad/s core, 4 rad/s tails, a quarter of the evidence.
FIT_START = {
    "sigma": 0.05,
    "outlier_weight": 0.05,
    "outlier_sigma": 4.0,
    "move_outlier": 0.05,
    "likelihood_scale": 0.25,
}


# ---------------------------------------------------------------------------------------------------
# Scores of the filter with the oracle


def _walk_arrays(walks: dict, b: int):
    """``depth, pixels, actions, tactile`` tensors of stacked walk records, checked against the batch ``b``."""
    import torch

    need = ("depth", "pixels", "actions", "tactile")
    missing = [k for k in need if k not in walks]
    if missing:
        raise ValueError(f"walks: missing arrays {missing}; expected the stacked records of analysis.walks")
    depth = torch.as_tensor(np.asarray(walks["depth"]), dtype=torch.float32)
    pixels = torch.as_tensor(np.asarray(walks["pixels"]).astype(np.int64))
    actions = torch.as_tensor(np.asarray(walks["actions"]).astype(np.int64))
    tactile = torch.as_tensor(np.asarray(walks["tactile"]), dtype=torch.float32)
    if depth.shape[0] != b or pixels.shape[0] != b or actions.shape[0] != b or tactile.shape[0] != b:
        raise ValueError(f"walks: expected {b} episodes (the oracle's batch), got {depth.shape[0]}")
    if pixels.shape[1] != actions.shape[1] + 1 or tactile.shape[1] != actions.shape[1]:
        raise ValueError("walks: expected pixels (E, T + 1, 2), actions (E, T) and tactile (E, T, tau, 2)")
    return depth, pixels, actions, tactile


def filter_scores(model: SimulatedObservationModel, walks: dict, *, transition_noise: float = 0.0) -> dict:
    """Replay ``walks`` (stacked records of :func:`analysis.walks.generate_walks`, in the model's episode
    order) through ``HistogramFilter(ShiftTransition(transition_noise), model)``; all episodes at once.

    Returns ``mean_nll`` (mean over episodes and moves of ``-log bel_t(s_t)``, the filter's log score),
    ``final_nll``, ``success`` (fraction with the final MAP cell within L1 <= 1), ``coverage`` (for q in
    0.5, 0.9, 0.95, the fraction of all moves whose true cell lies in the belief's q highest-density
    region; q for a calibrated filter, less for an overconfident one), and per-episode arrays
    ``final_l1`` and ``final_nll_per_episode``.
    """
    import torch

    import tactile_bayes as tb

    depth, pixels, actions, tactile = _walk_arrays(walks, model.batch_size)
    device = model.depth.device
    filt = tb.HistogramFilter(tb.ShiftTransition(transition_noise), model, on_degenerate="reset")
    with torch.inference_mode():
        out = tb.replay_walks(
            filt,
            depth.to(device),
            tactile,
            actions,
            states=pixels.to(device),
            metrics=["log_belief_of_truth", "credible_mass", "map"],
        )
    # record 0 is the prior: the scores are of the beliefs after each move
    nll = -out.metrics["log_belief_of_truth"][:, 1:].cpu()
    mass = out.metrics["credible_mass"][:, 1:].cpu()  # belief mass on cells more probable than the truth
    l1 = (out.metrics["map"][:, -1].cpu() - pixels[:, -1]).abs().sum(dim=1)
    return {
        "mean_nll": float(nll.mean()),
        "final_nll": float(nll[:, -1].mean()),
        "success": float((l1 <= 1).float().mean()),
        "coverage": {q: float((mass < q).float().mean()) for q in (0.5, 0.9, 0.95)},
        "final_l1": l1.numpy(),
        "final_nll_per_episode": nll[:, -1].numpy(),
    }


# ---------------------------------------------------------------------------------------------------
# Fitting the noise model on recorded walks


def _to_params(noise: NoiseModel) -> np.ndarray:
    logit = lambda p: math.log(p / (1.0 - p))  # noqa: E731
    return np.array(
        [
            math.log(noise.sigma),
            logit(noise.outlier_weight),
            math.log(noise.outlier_sigma / noise.sigma - 1.0),
            logit(noise.move_outlier),
            math.log(noise.likelihood_scale),
        ]
    )


def _from_params(x: np.ndarray) -> NoiseModel:
    from envs.oracle import NoiseModel

    sig = lambda v: 1.0 / (1.0 + math.exp(-v))  # noqa: E731
    sigma = math.exp(float(np.clip(x[0], -12, 5)))
    return NoiseModel(
        sigma=sigma,
        outlier_weight=float(np.clip(sig(x[1]), 1e-6, 1 - 1e-6)),
        outlier_sigma=sigma * (1.0 + math.exp(float(np.clip(x[2], -12, 12)))),
        move_outlier=float(np.clip(sig(x[3]), 1e-6, 1 - 1e-6)),
        likelihood_scale=math.exp(float(np.clip(x[4], -12, 0.0))),
    )


def fit_noise_model(
    model: SimulatedObservationModel,
    walks: dict,
    *,
    start: NoiseModel | None = None,
    max_evaluations: int = 100,
    verbose: bool = False,
) -> tuple[NoiseModel, dict]:
    """Fit the noise model to recorded walks: minimise the filter's mean log score over all their moves.

        theta* = argmin_theta  1 / (E T) sum_{e, t} -log bel_t^theta(s_{e, t})

    where ``bel^theta`` is the histogram filter with this oracle under noise ``theta`` (sigma, w,
    sigma_w, rho, beta = ``likelihood_scale``; optimised by Nelder-Mead in log / logit coordinates from
    ``start``, default :data:`FIT_START`). The log score is a proper scoring rule, so its minimiser is the
    calibrated filter within the family, which is what a likelihood fitted per sample (ignoring the
    correlation of the samples within and across moves) would not give. ``model`` is left with its own
    noise model. Returns the fitted model and ``{"mean_nll", "final_nll", "success", "evaluations"}``.

    The shipped :data:`envs.oracle.DEFAULT_NOISE` came from ``python -m analysis.oracle fit --scene
    uncluttered --episodes 48 --seed 500000 --max-evaluations 100`` (REPRODUCTION.md has the fit).
    """
    from scipy.optimize import minimize

    from envs.oracle import NoiseModel

    start = NoiseModel(**FIT_START) if start is None else start
    keep = model.noise
    history = []

    def objective(x):
        model.noise = _from_params(x)
        score = filter_scores(model, walks)["mean_nll"]
        history.append(score)
        if verbose:
            print(f"  eval {len(history):3d}: mean NLL {score:8.4f}  {model.noise.as_dict()}", flush=True)
        return score

    x0 = _to_params(start)
    # steps of e^0.7 ~ 2x in every coordinate: the default 5 % simplex explores too little of a log scale
    simplex = np.vstack([x0, x0 + 0.7 * np.eye(len(x0))])
    simplex[-1, -1] = x0[-1] - 0.7  # beta <= 1: step down in log beta
    try:
        res = minimize(
            objective,
            x0,
            method="Nelder-Mead",
            options={
                "maxfev": int(max_evaluations),
                "xatol": 0.02,
                "fatol": 0.005,
                "initial_simplex": simplex,
            },
        )
        fitted = _from_params(res.x)
        model.noise = fitted
        scores = filter_scores(model, walks)
    finally:
        model.noise = keep
    return fitted, {
        "mean_nll": scores["mean_nll"],
        "final_nll": scores["final_nll"],
        "success": scores["success"],
        "evaluations": len(history),
    }


# ---------------------------------------------------------------------------------------------------
# Command line


@dataclasses.dataclass
class WalkArgs:
    scene: Scene = "uncluttered"
    """scene preset of the walks"""
    episodes: int = 48
    """random walks to record (one oracle sweep per walk's scene)"""
    seed: int = 500_000
    """walk i uses the environment seed seed + i"""
    nthread: int | None = None
    """rollout threads of the sweep; None: one per CPU core, at most 8"""


@dataclasses.dataclass
class FitArgs(WalkArgs):
    """Fit the noise model on the walks and print the fitted values."""

    max_evaluations: int = 100
    """Nelder-Mead evaluations of the filter's mean log score"""


@dataclasses.dataclass
class EvaluateArgs(WalkArgs):
    """Print the scores of the filter with the shipped noise model on the walks, as JSON."""

    batch: int = 50
    """episodes per oracle (the sweep's memory grows with it)"""


Command = (
    Annotated[FitArgs, tyro.conf.subcommand("fit")]
    | Annotated[EvaluateArgs, tyro.conf.subcommand("evaluate")]
)


def record_walks(scene: str, episodes: int, seed: int) -> dict:
    """``episodes`` random walks from ``seed`` on, stacked: ``{name: (episodes, ...) array}``."""
    from analysis.walks import generate_walks

    t0 = time.perf_counter()
    recs = list(generate_walks(scene, episodes, seed))
    print(f"{episodes} walks in {time.perf_counter() - t0:.1f} s", flush=True)
    return {k: np.stack([r[k] for r in recs]) for k in recs[0]}


def fit_command(args: FitArgs) -> dict:
    """``fit``: the scores before, the fitted noise model and the scores after, printed as JSON."""
    from envs.oracle import SimulatedObservationModel

    walks = record_walks(args.scene, args.episodes, args.seed)
    model = SimulatedObservationModel.from_seeds(args.scene, walks["seeds"].tolist(), nthread=args.nthread)
    print(f"sweep {model.sweep_seconds:.1f} s ({model.sweep_seconds / args.episodes:.2f} s per scene)")
    before = filter_scores(model, walks)
    fitted, info = fit_noise_model(model, walks, max_evaluations=args.max_evaluations, verbose=True)
    out = {
        "start": {k: before[k] for k in ("mean_nll", "final_nll", "success")},
        "fitted": fitted.as_dict(),
        **info,
    }
    print(json.dumps(out, indent=2))
    return out


def evaluate_command(args: EvaluateArgs) -> dict:
    """``evaluate``: the filter's scores with :data:`envs.oracle.DEFAULT_NOISE`, printed as JSON."""
    from envs.oracle import DEFAULT_NOISE, SimulatedObservationModel

    walks = record_walks(args.scene, args.episodes, args.seed)
    l1, final_nll, nll_sum, sweep = [], [], 0.0, 0.0
    coverage: dict[float, list[float]] = {0.5: [], 0.9: [], 0.95: []}
    for lo in range(0, args.episodes, args.batch):
        part = {k: v[lo : lo + args.batch] for k, v in walks.items()}
        n = len(part["seeds"])
        model = SimulatedObservationModel.from_seeds(args.scene, part["seeds"].tolist(), nthread=args.nthread)
        sweep += model.sweep_seconds
        sc = filter_scores(model, part)
        l1.append(sc["final_l1"])
        final_nll.append(sc["final_nll_per_episode"])
        nll_sum += sc["mean_nll"] * n
        for q, c in sc["coverage"].items():  # weighted by the batch's episodes, as mean_nll
            coverage[q].extend([c] * n)
    l1 = np.concatenate(l1)
    touched = np.abs(walks["tactile"]).max(axis=(1, 2, 3)) > 0.5
    out = {
        "scene": args.scene,
        "episodes": args.episodes,
        "seed": args.seed,
        "noise": DEFAULT_NOISE.as_dict(),
        "success": float((l1 <= 1).mean()),
        "success_touched": float((l1[touched] <= 1).mean()) if touched.any() else None,
        "touched": int(touched.sum()),
        "final_l1": float(l1.mean()),
        "final_nll": float(np.concatenate(final_nll).mean()),
        "mean_nll": nll_sum / args.episodes,
        "coverage": {f"{q:g}": float(np.mean(v)) for q, v in coverage.items()},
        "sweep_seconds_per_scene": sweep / args.episodes,
    }
    print(json.dumps(out, indent=2))
    return out


def command(args: FitArgs | EvaluateArgs) -> dict:
    """Check ``args`` and run its subcommand."""
    require(args.episodes >= 1, f"--episodes: expected an integer >= 1, got {args.episodes}")
    require(args.seed >= 0, f"--seed: expected an integer >= 0, got {args.seed}")
    require(
        args.nthread is None or args.nthread >= 0, f"--nthread: expected an integer >= 0, got {args.nthread}"
    )
    if isinstance(args, FitArgs):
        require(
            args.max_evaluations >= 1,
            f"--max-evaluations: expected an integer >= 1, got {args.max_evaluations}",
        )
    else:
        require(args.batch >= 1, f"--batch: expected an integer >= 1, got {args.batch}")
    import torch

    torch.set_num_threads(1)
    return fit_command(args) if isinstance(args, FitArgs) else evaluate_command(args)


def main(argv: Sequence[str] | None = None) -> dict:
    """The command line (``argv``, default ``sys.argv[1:]``): parse it and run ``fit`` or ``evaluate``."""
    return run(command, Command, prog=PROG, argv=argv, description=__doc__.split("\n\n")[0])


if __name__ == "__main__":
    main()
