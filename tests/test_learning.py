"""PPO learns: a short run on a small fully observed navigation setting beats the random policy.

This is the test that fails if learning breaks (a sign error in the loss, advantages that do not reach
the update, a broken autoreset mask...), which the unit tests of the pieces cannot see. The setting is
the navigation ladder's first rung made small: the belief is the hand's true one-hot (``--env-filter
uniform --known-start``), starts and goals lie in the 12 x 12 px square 26 px inside the image, and
episodes last 8 actions, so about a minute and a half of CPU is enough to learn to walk to the goal.
"""

from __future__ import annotations

import math

from agents import ppo_belief

# a larger learning rate and 16-step rollouts (128 transitions per update) than the paper's agents use,
# so that ~24,000 transitions are ~190 updates: measured learned 0.803 +- 0.023 against random 0.400 +-
# 0.028 in 1.5 min (seed 1); 20,000 steps at the defaults had not learned (0.387 against 0.400)
ARGV = (
    "--task navigation --env-filter uniform --known-start --start-margin 26 --max-steps 8 "
    "--learning-rate 1e-3 --num-steps 16 --total-timesteps 30000 --eval-every 0 --final-eval-episodes 300 "
    "--no-progress --seed 1"
).split()


def test_short_fully_observed_navigation_run_beats_random(tmp_path):
    summary = ppo_belief.main([*ARGV, "--output-dir", str(tmp_path / "run")])
    learned, random = summary["success_rate"], summary["random_success_rate"]
    n = 300
    se = math.sqrt(learned * (1 - learned) / n + random * (1 - random) / n)
    # both on the same 300 evaluation episodes (seed 1000001), never used by training
    assert learned - random > 4 * se, (learned, random)
