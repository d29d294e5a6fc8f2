"""What the belief's boundary rule does to a localisation episode: the ``"stay"`` and ``"exit"`` rules
of ``envs``' ``belief_boundary``, side by side on the same random-action episodes.

    python -m analysis.belief_boundary --episodes 2000 --json results/belief_boundary/random_actions.json

Under ``"stay"`` (the shipped filter's rule) a pixel move that would leave the image keeps its
probability on the edge, so after a few moves towards an edge the probability of every start that would
have left piles up on the border row or column; under ``"exit"`` it is dropped, which conditions the
belief on the hand still being on the image (leaving ends the episode). For each rule this reports, over
the steps of random-action episodes where the hand is at least :data:`INSIDE` pixels from every edge,
the share whose belief maximum lies on the image border (what a policy that reads the belief divided by
its maximum sees as the brightest pixel), and the episodes' success (``analysis.evaluate``). Both rules
play the same episodes: the same seed, and random actions from a generator of their own.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from tactile_bayes.cli import command_line, require, run

INSIDE = 5  # pixels from every edge: a hand this far in is not on the border


def border_share(boundary: str, steps: int, seed: int, num_envs: int = 8) -> tuple[float, int]:
    """``(share, n)``: of the ``n`` in-episode steps of random actions (hand ``>= INSIDE`` pixels in),
    the share whose belief maximum lies on the image border."""
    import envs

    # the whole-image variant: the border rule matters where starts and prior reach the edges
    env = envs.make_vec("TactileLocalization-v0", num_envs, belief_boundary=boundary, start_margin=0)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    n_img = obs["belief"].shape[-1]
    on_border, counted, pending = 0, 0, np.zeros(num_envs, bool)
    for _ in range(steps):
        obs, _, term, trunc, info = env.step(rng.integers(0, 4, num_envs))
        live = ~pending & ~(term | trunc)  # a step of an episode that goes on (not an end, not an autoreset)
        r, c = np.divmod(obs["belief"].reshape(num_envs, -1).argmax(1), n_img)
        border = (r == 0) | (r == n_img - 1) | (c == 0) | (c == n_img - 1)
        p = info["pixel"]
        inside = np.minimum.reduce([p[:, 0], n_img - 1 - p[:, 0], p[:, 1], n_img - 1 - p[:, 1]]) >= INSIDE
        on_border += int((border & inside & live).sum())
        counted += int((inside & live).sum())
        pending = term | trunc
    env.close()
    return on_border / max(counted, 1), counted


@dataclasses.dataclass
class Args:
    """The two boundary rules side by side on random-action localisation episodes."""

    episodes: int = 2000
    """random-action episodes per rule for the success rate"""
    steps: int = 400
    """vector steps (of 8 environments) per rule for the border share"""
    seed: int = 3_000_000_000
    """seed of the episodes (the sweep's evaluation seed by default)"""
    json: str | None = None
    """write the result here (atomically)"""


def main_args(a: Args) -> dict:
    require(a.episodes >= 1, f"--episodes: expected an integer >= 1, got {a.episodes}")
    require(a.steps >= 1, f"--steps: expected an integer >= 1, got {a.steps}")
    import envs
    from analysis import evaluate as ev
    from tactile_bayes.transitions import BOUNDARIES

    out: dict = {"command": command_line(), "seed": a.seed, "inside_px": INSIDE, "rules": {}}
    for rule in BOUNDARIES:  # the rules, in the order the transitions define them
        share, n = border_share(rule, a.steps, a.seed)
        env = envs.make_vec("TactileLocalization-v0", 8, belief_boundary=rule, start_margin=0)
        policy = ev.RandomBeliefPolicy(4, seed=a.seed, task="localization")
        res = ev.evaluate(policy, env, a.episodes, a.seed, progress=sys.stderr.isatty())
        env.close()
        out["rules"][rule] = {"border_share": share, "steps_counted": n,
                              **{k: res[k] for k in ("episodes", "success_rate", "mean_reward", "reward_se",
                                                     "mean_length", "end_frequency")}}  # fmt: skip
    if a.json is not None:
        ev.write_json_atomic(Path(a.json), out)
    print(json.dumps(out, indent=2))
    return out


def main(argv=None) -> dict:
    return run(main_args, Args, prog="python -m analysis.belief_boundary", argv=argv)


if __name__ == "__main__":
    main()
