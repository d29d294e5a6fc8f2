"""How much of the task's return a trained PPO-Belief / PPO-Predict critic predicts, by episode step.

    python -m analysis.value_check --checkpoint results/sweep-margin16/train/ppo-belief/localization/s1/policy \
        --episodes 300 --seed 777 --json /tmp/value.json

Plays the policy (sampled actions, the tables' choice) on its own task and start margin, records the
critic's ``V(s_t)`` and the return the task paid from there, ``G_t = sum_k gamma^k r_{t+k}`` with the
policy's gamma, where the horizon ends the return (the paper's episodes end there: a time-out earns 0).
Reports the explained variance ``1 - Var(G - V) / Var(G)`` over all steps and per bin of steps
``[lo, hi)``, with the mean ``V`` and ``G`` of each bin.

What it is for: a critic trained with the horizon bootstrapped (``--bootstrap-truncation``) is taught
that a time-out is worth ``gamma V(s_T)``, so it cannot tell an episode that will succeed in time from
one that will run out of it; its explained variance of the task's return stays near 0 and its mean
``V`` stays flat while ``G`` falls late in the episode.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tactile_bayes.cli import require, run

BINS = (0, 1, 5, 10, 20, 33)


def discounted_returns(rewards: Sequence[float], gamma: float) -> np.ndarray:
    """``G_t = sum_{k >= 0} gamma^k r_{t+k}`` of one finished episode's rewards (the end earns nothing)."""
    out = np.zeros(len(rewards))
    g = 0.0
    for t in range(len(rewards) - 1, -1, -1):
        g = float(rewards[t]) + gamma * g
        out[t] = g
    return out


def explained_variance(returns: np.ndarray, values: np.ndarray) -> float | None:
    """``1 - Var(G - V) / Var(G)``; None where ``G`` does not vary (nothing to explain)."""
    var = float(np.var(returns))
    return None if len(returns) < 2 or var == 0 else 1.0 - float(np.var(returns - values)) / var


def binned(steps: np.ndarray, returns: np.ndarray, values: np.ndarray, bins=BINS) -> list[dict]:
    """Per bin ``[lo, hi)`` of episode steps: its sample count, explained variance, mean V and mean G."""
    rows = []
    for lo, hi in zip(bins[:-1], bins[1:], strict=True):
        m = (steps >= lo) & (steps < hi)
        if m.any():
            rows.append({"steps": [int(lo), int(hi)], "n": int(m.sum()),
                         "explained_variance": explained_variance(returns[m], values[m]),
                         "mean_value": float(values[m].mean()), "mean_return": float(returns[m].mean())})  # fmt: skip
    return rows


def play(policy, episodes: int, seed: int, num_envs: int = 8):
    """``(steps, returns, values)`` over ``episodes`` finished episodes of ``policy`` (a feed-forward PPO
    policy from ``agents.evaluation.load_policy``) on its own task and start margin."""
    import torch
    from gymnasium.vector import AutoresetMode

    import envs
    from agents.episodes import env_kwargs
    from agents.evaluation import TASK_IDS
    from agents.ppo_core import obs_to_tensor

    cfg = policy.config
    args = cfg.get("args", {})
    task = cfg["task"]
    kwargs = env_kwargs(task, args.get("scene", "uncluttered"), start_margin=args.get("start_margin"),
                        belief_boundary=args.get("belief_boundary", "stay"))  # fmt: skip
    env = envs.make_vec(TASK_IDS[task], num_envs, autoreset_mode=AutoresetMode.SAME_STEP, **kwargs)
    gamma = float(args.get("gamma", 0.99))
    obs, _ = env.reset(seed=seed)
    policy.reset(num_envs, seed=seed)
    vals, rews = [[] for _ in range(num_envs)], [[] for _ in range(num_envs)]
    steps, returns, values = [], [], []
    done = 0
    while done < episodes:
        x = obs_to_tensor(obs, cfg["channels"], cfg["belief_transform"], policy.device)
        with torch.no_grad():
            v = policy.model.get_value(x).cpu().numpy()
        obs, r, term, trunc, _ = env.step(policy.act(obs))
        for i in range(num_envs):
            vals[i].append(float(v[i]))
            rews[i].append(float(r[i]))
            if (term[i] or trunc[i]) and done < episodes:
                values += vals[i]
                returns += list(discounted_returns(rews[i], gamma))
                steps += range(len(rews[i]))
                done += 1
            if term[i] or trunc[i]:
                vals[i], rews[i] = [], []
    env.close()
    return np.asarray(steps), np.asarray(returns), np.asarray(values)


@dataclass
class Args:
    """The critic's explained variance of the task's return, by episode step (see the module docstring)."""

    checkpoint: str
    """a PPO-Belief or PPO-Predict policy: an exported directory, its config.json or a checkpoint.pt"""
    episodes: int = 300
    """finished episodes to play"""
    seed: int = 777
    """seed of the episodes and of the policy's action sampling"""
    json: str | None = None
    """write the report here (atomically)"""


def value_check(a: Args) -> dict:
    from agents.episodes import write_json_atomic
    from agents.evaluation import load_policy

    require(a.episodes >= 2, f"--episodes: expected an integer >= 2, got {a.episodes}")
    policy = load_policy(a.checkpoint, seed=a.seed)
    require(not getattr(policy, "recurrent", False),
            f"--checkpoint: {a.checkpoint} is a recurrent policy; expected PPO-Belief or PPO-Predict")  # fmt: skip
    steps, returns, values = play(policy, a.episodes, a.seed)
    report = {
        "checkpoint": a.checkpoint, "agent": policy.config["agent"], "task": policy.config["task"],
        "bootstrap_truncation": policy.config.get("args", {}).get("bootstrap_truncation", True),
        "episodes": a.episodes, "seed": a.seed, "samples": int(len(steps)),
        "explained_variance": explained_variance(returns, values),
        "mean_value": float(values.mean()), "mean_return": float(returns.mean()),
        "by_step": binned(steps, returns, values),
    }  # fmt: skip
    print(f"{report['agent']} {report['task']} (bootstrap_truncation={report['bootstrap_truncation']}): "
          f"explained variance {report['explained_variance']:.3f} over {len(steps)} steps")  # fmt: skip
    for row in report["by_step"]:
        ev = "—" if row["explained_variance"] is None else f"{row['explained_variance']:6.3f}"
        print(f"  steps {row['steps'][0]:>2}-{row['steps'][1] - 1:<2} n={row['n']:>5}  EV {ev}  "
              f"mean V {row['mean_value']:.3f}  mean G {row['mean_return']:.3f}")  # fmt: skip
    if a.json:
        write_json_atomic(a.json, report)
    return report


def main(argv: Sequence[str] | None = None) -> dict:
    return run(value_check, Args, prog="python -m analysis.value_check", argv=argv,
               description=__doc__.split("\n\n")[0])  # fmt: skip


if __name__ == "__main__":
    main()
