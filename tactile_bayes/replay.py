"""Replay recorded walks through a filter: the per-step beliefs, or metrics of them, for a batch at once.

Given a batch of ``B`` recorded sequences (depth image ``I``, prior ``bel_0``, ``T`` readings ``o_t`` and
moves ``a_t``), :func:`replay_walks` runs the filter's recursion

    bel_t(s) = eta_t * f_O(o_t, a_t, I)(s)^beta * f_T(bel_{t-1}, a_t)(s),     t = 1 .. T

(``beta`` the filter's ``likelihood_scale``) over all ``B`` sequences together, ``moves_per_step`` moves
per filter call, and records the belief after every call: ``S + 1`` records at the move counts
``0, K, 2K, ..., T`` (``K = moves_per_step``; the last group may be shorter). It returns either the
recorded log-beliefs ``(B, S + 1, H, W)`` or, with ``metrics``, only each metric of each record (the
beliefs of a long walk need not all be held at once). Evaluation scripts (``analysis.filter_eval``,
``analysis.calibrate_filter``) are thin loops over batches of episodes around it.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import torch

from . import metrics as belief_metrics
from .base import Filter, exp_flush
from .checks import as_tensor, check_image, check_shape

Metric = Callable[[torch.Tensor, torch.Tensor | None], torch.Tensor]
"""``(log_belief (B, H, W), true_cell (B, 2) long or None) -> (B, ...)`` tensor."""


def _truth(state: torch.Tensor | None, name: str) -> torch.Tensor:
    if state is None:
        raise ValueError(f"metric {name!r} needs the true cells: pass states (B, T + 1, 2) to replay_walks()")
    return state


def _map(log_belief: torch.Tensor, state) -> torch.Tensor:
    return belief_metrics.map_estimate(log_belief)


def _success(log_belief: torch.Tensor, state) -> torch.Tensor:
    return belief_metrics.success(belief_metrics.map_estimate(log_belief), _truth(state, "success"))


def _l1_error(log_belief: torch.Tensor, state) -> torch.Tensor:
    return belief_metrics.l1_error(belief_metrics.map_estimate(log_belief), _truth(state, "l1_error"))


def _nll(log_belief: torch.Tensor, state) -> torch.Tensor:
    return belief_metrics.nll(log_belief, _truth(state, "nll"))


def _log_belief_of_truth(log_belief: torch.Tensor, state) -> torch.Tensor:
    s = _truth(state, "log_belief_of_truth").long()
    return log_belief[torch.arange(log_belief.shape[0], device=log_belief.device), s[:, 0], s[:, 1]]


def _entropy(log_belief: torch.Tensor, state) -> torch.Tensor:
    return belief_metrics.entropy(exp_flush(log_belief))


def _credible_mass(log_belief: torch.Tensor, state) -> torch.Tensor:
    return belief_metrics.credible_mass_of_truth(exp_flush(log_belief), _truth(state, "credible_mass"))


METRICS: dict[str, Metric] = {
    "map": _map,
    "success": _success,
    "l1_error": _l1_error,
    "nll": _nll,
    "log_belief_of_truth": _log_belief_of_truth,
    "entropy": _entropy,
    "credible_mass": _credible_mass,
}
"""The metrics :func:`replay_walks` knows by name, each ``(log_belief, true_cell) -> (B, ...)``:

* ``map`` ``(B, 2)`` long: the most probable cell (the first on ties), as ``Filter.map_estimate``;
* ``success`` ``(B,)`` bool: MAP cell within L1 <= 1 of the truth; ``l1_error`` ``(B,)`` long;
* ``nll`` ``(B,)``: ``-log bel(s*)`` capped at 50 nats (:func:`tactile_bayes.metrics.nll`);
  ``log_belief_of_truth`` ``(B,)``: ``log bel(s*)`` uncapped;
* ``entropy`` ``(B,)`` nats; ``credible_mass`` ``(B,)``: the mass of the cells more probable than the
  truth (the truth lies in the level-q credible region exactly when it is < q).

The belief they see is ``exp_flush(log_belief)``, as ``Filter.belief`` gives it.
"""


class Replay(NamedTuple):
    """What :func:`replay_walks` returns (``S + 1`` records: the prior and the belief after each filter call)."""

    moves: torch.Tensor
    """``(S + 1,)`` long: the moves made before each record, ``0, K, 2K, ..., T``."""
    log_beliefs: torch.Tensor | None
    """``(B, S + 1, H, W)`` log-beliefs at the records; None when ``metrics`` were asked for instead."""
    metrics: dict[str, torch.Tensor]
    """metric name -> ``(B, S + 1, ...)``: the metric of every record (empty without ``metrics``)."""
    seconds: torch.Tensor
    """``(S,)`` float64: wall time of each filter call (its ``step`` or ``step_moves``), for timing."""


def _metric_table(metrics) -> dict[str, Metric]:
    if metrics is None:
        return {}
    if isinstance(metrics, str):
        metrics = [metrics]
    if isinstance(metrics, Mapping):
        table = dict(metrics)
    elif isinstance(metrics, Sequence):
        unknown = [m for m in metrics if m not in METRICS]
        if unknown:
            raise ValueError(f"metrics: unknown metric name(s) {unknown}; known: {sorted(METRICS)}")
        table = {m: METRICS[m] for m in metrics}
    else:
        raise TypeError(
            "metrics: expected None, a sequence of metric names or a mapping name -> "
            f"callable(log_belief, true_cell), got {type(metrics).__name__}"
        )
    if not table:
        raise ValueError(f"metrics: expected at least one metric (known names: {sorted(METRICS)}), got none")
    bad = [k for k, f in table.items() if not isinstance(k, str) or not callable(f)]
    if bad:
        raise TypeError(f"metrics: expected str names mapped to callables, got bad entries for {bad}")
    return table


def _check_inputs(filt, image, observations, actions, states, moves_per_step):
    if not isinstance(filt, Filter):
        raise TypeError(f"filt: expected a tactile_bayes Filter, got {type(filt).__name__}")
    if isinstance(moves_per_step, bool) or not isinstance(moves_per_step, int) or moves_per_step < 1:
        raise ValueError(f"moves_per_step: expected an integer >= 1, got {moves_per_step!r}")
    image = check_image(image)
    b, h, w = image.shape
    acts = as_tensor(actions, "actions")
    if acts.dtype == torch.bool or torch.is_floating_point(acts) or torch.is_complex(acts):
        raise TypeError(f"actions: expected integer moves of shape (B, T), got dtype {acts.dtype}")
    check_shape(acts, "actions", (b, None), f"(B, T) with B = {b} (one row per image)")
    t = acts.shape[1]
    obs = as_tensor(observations, "observations")
    if obs.dim() < 2 or tuple(obs.shape[:2]) != (b, t):
        raise ValueError(
            f"observations: expected shape (B, T, ...) = ({b}, {t}, ...), one reading per move, "
            f"got {tuple(obs.shape)}"
        )
    if states is not None:
        states = as_tensor(states, "states")
        if torch.is_floating_point(states) or states.dtype == torch.bool:
            raise TypeError(f"states: expected integer (row, col) cells, got dtype {states.dtype}")
        check_shape(
            states, "states", (b, t + 1, 2), f"(B, T + 1, 2) = ({b}, {t + 1}, 2): the start and every move"
        )
        if states.numel() and (
            states.min() < 0 or (states[..., 0] >= h).any() or (states[..., 1] >= w).any()
        ):
            raise ValueError(f"states: expected cells inside the {h}x{w} grid")
        states = states.long()
    return image, obs, acts.long(), states


def replay_walks(
    filt: Filter,
    image: torch.Tensor,
    observations: torch.Tensor,
    actions: torch.Tensor,
    *,
    prior: torch.Tensor | None = None,
    states: torch.Tensor | None = None,
    metrics: Sequence[str] | Mapping[str, Metric] | None = None,
    moves_per_step: int = 1,
) -> Replay:
    """Run ``filt`` over ``B`` recorded sequences at once and return its beliefs or their metrics.

        bel_0 = prior,   bel_t = eta_t f_O(o_t, a_t, I)^beta f_T(bel_{t-1}, a_t)   (t = 1 .. T)

    Args:
        filt: any :class:`~tactile_bayes.Filter`; it is reset on ``image`` (and ``prior``) and left
            holding the final beliefs. Its own settings apply (``likelihood_scale``, ``on_degenerate``).
        image: ``(B, H, W)`` depth images, one per sequence.
        observations: ``(B, T, ...)`` readings, move ``t``'s at ``[:, t]`` (tactile: ``(B, T, tau, 2)``).
        actions: ``(B, T)`` integer moves (NORTH, SOUTH, EAST, WEST).
        prior: ``(B, H, W)`` probabilities (normalised by the filter), or None for uniform.
        states: ``(B, T + 1, 2)`` true cells ``(row, col)``, the start then after each move; the metrics
            get ``states[:, moves[j]]`` with record ``j``.
        metrics: None to return the log-beliefs; names from :data:`METRICS`, or a mapping of names to
            your own ``(log_belief (B, H, W), true_cell (B, 2) or None) -> (B, ...)`` functions.
        moves_per_step: ``K``, moves per filter call: 1 calls ``filt.step`` per move; ``K > 1`` calls
            ``filt.step_moves`` on ``K`` moves at once (an environment action is 5), which scores their
            readings in one model call where the model allows it.

    Returns:
        A :class:`Replay`: ``moves`` ``(S + 1,)``, ``log_beliefs`` ``(B, S + 1, H, W)`` or
        ``metrics[name]`` ``(B, S + 1, ...)``, and ``seconds`` ``(S,)`` per filter call.

    Run it under ``torch.inference_mode()`` to evaluate a filter (no autograd graph is needed).
    Example::

        out = tb.replay_walks(tb.load_pretrained("tabletop"), depth, tactile, actions, states=pixels,
                     metrics=["success", "nll"], moves_per_step=5)
        out.metrics["nll"][:, -1]   # (B,) NLL of the truth after the last move
    """
    image, obs, acts, states = _check_inputs(filt, image, observations, actions, states, moves_per_step)
    table = _metric_table(metrics)
    t = acts.shape[1]
    bounds = list(range(0, t, moves_per_step)) + [t]
    records: list[Any] = []
    seconds: list[float] = []

    def record(k: int) -> None:
        lb = filt.log_belief
        if not table:
            records.append(lb.clone())
            return
        state = None if states is None else states[:, k]
        records.append({name: fn(lb, state) for name, fn in table.items()})

    filt.reset(image, prior)
    record(0)
    for k0, k1 in zip(bounds[:-1], bounds[1:], strict=True):
        start = time.perf_counter()
        if moves_per_step == 1:
            filt.step(obs[:, k0], acts[:, k0])
        else:
            filt.step_moves(obs[:, k0:k1], acts[:, k0:k1])
        seconds.append(time.perf_counter() - start)
        record(k1)
    moves = torch.tensor(bounds, dtype=torch.long)
    secs = torch.tensor(seconds, dtype=torch.float64)
    if not table:
        return Replay(moves, torch.stack(records, dim=1), {}, secs)
    stacked = {name: torch.stack([r[name] for r in records], dim=1) for name in table}
    return Replay(moves, None, stacked, secs)


__all__ = ["METRICS", "Metric", "Replay", "replay_walks"]
