"""How often can *any* agent touch an object? The best blind search, per scene.

    python -m analysis.blind_search --scenes 40 --json results/blind_search/localization_uncluttered.json
    python -m analysis.blind_search --task navigation --scenes 100 \
        --json results/blind_search/navigation_uncluttered.json

Why a search over action sequences bounds every agent. Until the hand first touches an object, every
reading of a noise-free episode is the free-space zero, whatever the start pixel; the episode that goes
on is one whose hand has not left the image. So up to its first touch an agent's inputs (depth image,
belief, readings, goal) are the same for every start pixel that has neither touched nor left: a policy,
however clever, plays one action sequence per episode until it touches (a stochastic policy, a mixture
of such sequences, does no better than the best of them). The share of start pixels that a sequence of
``horizon`` actions touches before it leaves the image therefore bounds the share of episodes in which
any agent touches anything, and localisation seldom succeeds without a touch (``contact`` in
``analysis.evaluate``'s JSON; REPRODUCTION.md has the shares). For navigation a hand that ends a move
within the goal's ``L1 <= 3`` before touching counts too, and the start pixels are weighted by their
probability given the goal (:func:`start_weights`).

Contact here is geometric (:func:`envs.tasks.localization.touching_moves`: a fingertip's straight path
crosses a pixel taller than the fingertips' lowest point), and a start pixel is one whose two fingertip
pixels are not on such a pixel (:func:`free_starts`; the env draws starts until MuJoCo finds both
fingers free), kept ``--start-margin`` pixels from the edges as the env's ``start_margin`` keeps them.
:func:`best_blind_sequence` searches the sequences by beam search over the states ``(displacement,
start pixels neither touched nor left)``: two prefixes in the same state have the same future, so
keeping the one that touched more loses nothing, and with ``width=None`` the search is exact. With a
finite width it finds a sequence, so its share is a lower bound on the best one; the tests check it
against enumerating every sequence, and REPRODUCTION.md records how it moves with the width.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import Literal

import numpy as np

from tactile_bayes.actions import MOVE_DELTAS, MOVES_PER_ACTION
from tactile_bayes.cli import command_line, require, run

PROG = "python -m analysis.blind_search"
Scene = Literal["uncluttered", "cluttered", "mesh"]
# Beam rankings: touched starts + weight x live ones. 0 is greedy in touches; a positive weight keeps
# prefixes that have not yet left the image, which pay off later. The search keeps the better of them.
RANK_WEIGHTS = (0.0, 0.3)
REPORT_STEPS = (4, 8, 12, 16, 24, 32)


@dataclasses.dataclass(frozen=True)
class BlindSearch:
    """The best sequence found: ``share`` of the start pixels it touches within the horizon, its
    ``actions``, and ``by_step[k]``, the share touched within its first ``k + 1`` actions."""

    share: float
    actions: tuple[int, ...]
    by_step: np.ndarray


def free_starts(height: np.ndarray, tip_pixels: np.ndarray, threshold: float) -> np.ndarray:
    """``(H, W)`` bool: hand pixels whose two fingertip pixels (``tip_pixels`` ``(H, W, 2, 2)``, rounded)
    are not on a pixel of ``height`` above ``threshold``: where an episode can start."""
    n = height.shape[0]
    tall = height > threshold
    tips = np.rint(tip_pixels).astype(np.int64).clip(0, n - 1)
    return ~(tall[tips[..., 0, 0], tips[..., 0, 1]] | tall[tips[..., 1, 0], tips[..., 1, 1]])


def _check(touches: np.ndarray, free: np.ndarray, goal, weights) -> None:
    if touches.ndim != 3 or touches.shape[0] != len(MOVE_DELTAS) or touches.shape[1] != touches.shape[2]:
        raise ValueError(f"touches: expected shape ({len(MOVE_DELTAS)}, H, H), got {touches.shape}")
    for name, x in (("free", free), ("goal", goal), ("weights", weights)):
        if x is not None and x.shape != touches.shape[1:]:
            raise ValueError(f"{name}: expected shape {touches.shape[1:]} (the touches' image), got {x.shape}")
    if weights is not None and not (np.isfinite(weights).all() and (weights >= 0).all()):
        raise ValueError("weights: expected finite values >= 0")
    if not (free if weights is None else free & (weights > 0)).any():
        raise ValueError("free: no start pixel (the mask, or its pixels of positive weight, is empty)")


def first_touch(touches: np.ndarray, free: np.ndarray, actions, goal: np.ndarray | None = None) -> np.ndarray:
    """``(H, W)`` int: the action (1-based) at which each start pixel's hand, playing ``actions``,
    first touches (or, with ``goal``, ends a move on a ``goal`` pixel); 0 where it never does (or
    leaves the image first, or is not a start).

    Every start pixel follows its own path: at each action, a hand on the image touches if
    ``touches[a]`` holds at its pixel, else it leaves if the move ends off the image, else it is at the
    goal if the move ends on a pixel of ``goal``. ``touches`` ``(4, H, H)`` bool per (action, hand
    pixel), as ``touching_moves`` gives it.
    """
    _check(touches, free, goal, None)
    n = touches.shape[1]
    step = MOVES_PER_ACTION * np.asarray(MOVE_DELTAS, np.int64)
    rows, cols = np.nonzero(free)
    out = np.zeros(rows.size, np.int64)
    live = np.ones(rows.size, bool)
    for k, a in enumerate(actions, start=1):
        won = live & touches[a, rows.clip(0, n - 1), cols.clip(0, n - 1)]
        rows, cols = rows + step[a, 0], cols + step[a, 1]
        inside = (rows >= 0) & (rows < n) & (cols >= 0) & (cols < n)
        if goal is not None:
            won |= live & inside & goal[rows.clip(0, n - 1), cols.clip(0, n - 1)]
        out[won] = k
        live &= ~won & inside
    result = np.zeros((n, n), np.int64)
    result[np.nonzero(free)] = out
    return result


def best_blind_sequence(
    touches: np.ndarray,
    free: np.ndarray,
    horizon: int = 32,
    width: int | None = 500,
    *,
    goal: np.ndarray | None = None,
    weights: np.ndarray | None = None,
) -> BlindSearch:
    """The action sequence of length ``horizon`` that touches the most start pixels of ``free`` before
    leaving the image, by beam search of ``width`` states per step (``None``: every state, exact).

    With ``goal`` ``(H, W)`` bool, a hand that ends a move on a goal pixel before touching counts as
    well (navigation: it is there without knowing it). With ``weights`` ``(H, W)`` the start pixels
    count by weight (a start distribution; default 1 on each pixel of ``free``), and ``share`` is the
    weight of those touched over the weight of ``free``.

    A state is ``(D, A)``: the hand's displacement ``D`` from its start and the set ``A`` of start pixels
    still on the image and untouched. Action ``a`` touches ``A & touches[a](s + D)`` and keeps
    ``A & ~touched & inside(s + D + 5 d_a)``. Prefixes reaching the same state are merged, keeping the
    most touches (their futures are the same). The beam keeps the ``width`` states ranked highest by
    ``touched + w |A|`` for each ``w`` of :data:`RANK_WEIGHTS`, searched separately; the best wins.
    """
    _check(touches, free, goal, weights)
    require(horizon >= 1, f"horizon: expected an integer >= 1, got {horizon}")
    require(width is None or width >= 1, f"width: expected an integer >= 1 or None, got {width}")
    w = free.astype(np.float64) if weights is None else np.where(free, weights, 0.0).astype(np.float64)
    results = [_beam(touches, free, goal, w, horizon, width, rank) for rank in RANK_WEIGHTS]
    touched, actions = max(results, key=lambda x: x[0])  # the first of equals: deterministic
    total = float(w.sum())
    steps = first_touch(touches, free, actions, goal)
    by_step = np.array([(w * ((steps >= 1) & (steps <= k))).sum() for k in range(1, horizon + 1)]) / total
    return BlindSearch(share=touched / total, actions=tuple(int(a) for a in actions), by_step=by_step)


def _beam(touches, free, goal, weights, horizon, width, rank) -> tuple[float, list[int]]:
    from numpy.lib.stride_tricks import sliding_window_view

    n = touches.shape[1]
    m = MOVES_PER_ACTION * horizon  # no displacement goes further

    def windows(x):  # window[m + dr, m + dc][s] = x[s + (dr, dc)]: x seen from the start pixels, False off it
        padded = np.zeros((n + 2 * m, n + 2 * m), bool)
        padded[m : m + n, m : m + n] = x
        return sliding_window_view(padded, (n, n))

    moves = [windows(touches[a]) for a in range(len(MOVE_DELTAS))]
    inside = windows(np.ones((n, n), bool))
    at_goal = None if goal is None else windows(goal)
    step = MOVES_PER_ACTION * np.asarray(MOVE_DELTAS, np.int64)
    # a start of zero weight cannot add to the score: dropping it makes more prefixes share a state
    start = free & (weights > 0)

    disp = np.zeros((1, 2), np.int64)
    live = start[None].copy()
    touched = np.zeros(1)
    paths: list[list[int]] = [[]]
    best = (0.0, [0] * horizon)
    for _ in range(horizon):
        c_disp, c_live, c_touched, c_paths = [], [], [], []
        for a in range(len(MOVE_DELTAS)):
            won = live & moves[a][m + disp[:, 0], m + disp[:, 1]]
            new = disp + step[a]
            stays = live & ~won & inside[m + new[:, 0], m + new[:, 1]]
            if at_goal is not None:
                reached = stays & at_goal[m + new[:, 0], m + new[:, 1]]
                won, stays = won | reached, stays & ~reached
            c_disp.append(new)
            c_live.append(stays)
            c_touched.append(touched + (won * weights).sum((1, 2)))
            c_paths.extend(p + [a] for p in paths)
        disp, live, touched = np.concatenate(c_disp), np.concatenate(c_live), np.concatenate(c_touched)
        order = np.argsort(-(touched + rank * (live * weights).sum((1, 2))), kind="stable")
        keep, seen = [], set()
        for i in order:
            key = (int(disp[i, 0]), int(disp[i, 1]), live[i].tobytes())
            if key not in seen:
                seen.add(key)
                keep.append(i)
                if width is not None and len(keep) >= width:
                    break
        keep = np.asarray(keep)
        disp, live, touched = disp[keep], live[keep], touched[keep]
        paths = [c_paths[i] for i in keep]
        i = int(np.argmax(touched))
        if touched[i] > best[0]:
            best = (float(touched[i]), paths[i])
    actions = best[1] + [0] * (horizon - len(best[1]))  # after its last touch, any action will do
    return best[0], actions


def start_weights(free: np.ndarray, goal_pixel) -> np.ndarray:
    """``(H, W)``: the probability of each start pixel given a navigation goal ``goal_pixel``, up to a
    constant. The env draws the start uniformly on ``free``, then the goal uniformly from
    ``envs.tasks.navigation.reachable_goals(start)``, a set that depends on the start only through its
    residues mod 5, so ``P(s | g) ~ free(s) [g in R(s)] / |R(s)|``."""
    from envs.tasks.navigation import reachable_goals

    n = free.shape[0]
    k = MOVES_PER_ACTION
    g = int(goal_pixel[0]) * n + int(goal_pixel[1])
    per_class = np.zeros((k, k))
    for r0 in range(k):
        for c0 in range(k):
            reach = reachable_goals((r0, c0), n)
            per_class[r0, c0] = (g in set(reach.tolist())) / len(reach)
    rr, cc = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    return np.where(free, per_class[rr % k, cc % k], 0.0)


def goal_region(goal_pixel, n: int, epsilon: int) -> np.ndarray:
    """``(n, n)`` bool: the pixels within ``L1 <= epsilon`` of ``goal_pixel``."""
    rr, cc = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    return np.abs(rr - int(goal_pixel[0])) + np.abs(cc - int(goal_pixel[1])) <= epsilon


def episode_arrays(env, seed: int, task: str = "localization", start_margin: int = 0):
    """``(touches, free, goal, weights)`` of the episode a one-row vector ``env`` of ``task`` starts at
    ``seed``: from its observed depth image and its fingers' geometry (``free`` kept ``start_margin``
    pixels from every edge, where the env draws its starts), and for navigation the goal's region and
    the start distribution given the goal (``None, None`` for localisation)."""
    from envs.tasks import navigation
    from envs.tasks.localization import touching_moves

    obs, info = env.reset(seed=seed)
    geometry = env.finger_geometry
    tips, threshold = geometry["tip_pixels"], geometry["tip_bottom_norm"]  # the fingertips' lowest point
    depth = obs["depth"][0]
    touches, free = touching_moves(depth, tips, threshold), free_starts(depth, tips, threshold)
    if start_margin:
        n, m = depth.shape[0], start_margin
        square = np.zeros((n, n), bool)
        square[m : n - m, m : n - m] = True
        free &= square
    if task != "navigation":
        return touches, free, None, None
    g = info["goal"][0]
    return touches, free, goal_region(g, depth.shape[0], navigation.EPSILON), start_weights(free, g)


@dataclasses.dataclass
class Args:
    """The best blind search's share of episodes that touch (navigation: or reach the goal) before
    leaving the image, next to random action sequences'."""

    task: Literal["localization", "navigation"] = "localization"
    """task: its scenes, and for navigation its goals (one per scene)"""
    scene: Scene = "uncluttered"
    """scene preset"""
    scenes: int = 40
    """how many episodes' scenes (and goals), drawn by env resets at seeds ``seed .. seed + scenes - 1``"""
    seed: int = 100
    """the first scene's seed"""
    start_margin: int = 0
    """start pixels at least this far from every image edge (envs' ``start_margin``; 0: anywhere)"""
    horizon: int = 32
    """actions per sequence (the task's horizon)"""
    width: int = 500
    """beam width: states kept per step (0: every state, exact, and slow beyond ~10 actions)"""
    random_sequences: int = 100
    """uniformly random action sequences per scene, scored the same way (what random actions touch)"""
    json: str | None = None
    """write the result here (atomically)"""
    progress: bool = True
    """show a progress bar (on a terminal)"""


def main_args(a: Args) -> dict:
    require(a.scenes >= 1, f"--scenes: expected an integer >= 1, got {a.scenes}")
    require(a.horizon >= 1, f"--horizon: expected an integer >= 1, got {a.horizon}")
    require(a.width >= 0, f"--width: expected an integer >= 0 (0: exact), got {a.width}")
    require(0 <= a.start_margin <= 31, f"--start-margin: expected pixels in [0, 31], got {a.start_margin}")
    require(a.random_sequences >= 0, f"--random-sequences: expected an integer >= 0, got {a.random_sequences}")
    from tqdm.auto import tqdm

    import envs
    from analysis import evaluate as ev

    env_id = {"localization": "TactileLocalization-v0", "navigation": "TactileNavigation-v0"}[a.task]
    env = envs.make_vec(env_id, 1, filter="uniform", scene=a.scene, start_margin=a.start_margin)
    rng = np.random.default_rng(a.seed)
    best, random_share, by_step, sequences = [], [], [], []
    for seed in tqdm(range(a.seed, a.seed + a.scenes), desc="scenes", disable=not (a.progress and sys.stderr.isatty())):
        touches, free, goal, weights = episode_arrays(env, seed, a.task, a.start_margin)
        found = best_blind_sequence(touches, free, a.horizon, a.width or None, goal=goal, weights=weights)
        best.append(found.share)
        by_step.append(found.by_step)
        sequences.append(list(found.actions))
        w = free if weights is None else weights
        rand = [(w * (first_touch(touches, free, rng.integers(0, 4, a.horizon), goal) > 0)).sum() / w.sum()
                for _ in range(a.random_sequences)]  # fmt: skip
        random_share.append(float(np.mean(rand)) if rand else None)
    env.close()

    def mean_se(x) -> dict:
        x = np.asarray(x, float)
        return {"mean": float(x.mean()), "se": float(x.std(ddof=1) / math.sqrt(len(x))) if len(x) > 1 else None}

    curve = np.mean(by_step, 0)
    out = {
        "command": command_line(), "task": a.task, "scene": a.scene, "scenes": a.scenes, "seed": a.seed,
        "start_margin": a.start_margin, "horizon": a.horizon, "width": a.width, "random_sequences": a.random_sequences,
        "best_share": mean_se(best),
        "best_share_by_step": {str(k): float(curve[k - 1]) for k in REPORT_STEPS if k <= a.horizon},
        "random_share": mean_se(random_share) if a.random_sequences else None,
        "per_scene": {"best_share": best, "random_share": random_share, "actions": sequences},
    }  # fmt: skip
    if a.json is not None:
        ev.write_json_atomic(Path(a.json), out)
    print(json.dumps({k: v for k, v in out.items() if k != "per_scene"}, indent=2))
    return out


def main(argv=None) -> dict:
    return run(main_args, Args, prog=PROG, argv=argv)


if __name__ == "__main__":
    main()
